"""One contract suite over every registered transport (SocketCAN skips where AF_CAN is missing)."""

from __future__ import annotations

import socket
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from nvsc.errors import TransportError
from transport import frames, ids
from transport.base import TRANSPORTS, Transport, open_transport


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoints(name: str) -> tuple[Transport, Transport]:
    tag = uuid.uuid4().hex[:8]
    if name == "can-virtual":
        cfg = {"interface": "virtual", "channel": f"nvsc-{tag}"}
        return open_transport("can", **cfg), open_transport("can", **cfg)
    if name == "can-udp_multicast":
        group = f"ff11:7079::{int(tag[:4], 16):x}"
        cfg = {
            "interface": "udp_multicast",
            "channel": group,
            "port": free_port(socket.SOCK_DGRAM),
            "hop_limit": 0,
        }
        return open_transport("can", **cfg), open_transport("can", **cfg)
    if name == "can-socketcan":
        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        except (AttributeError, OSError):
            pytest.skip("SocketCAN (AF_CAN) is not available in this kernel")
        if not Path("/sys/class/net/vcan0").exists():
            pytest.skip("no vcan0 interface (ip link add dev vcan0 type vcan)")
        cfg = {"interface": "socketcan", "channel": "vcan0"}
        return open_transport("can", **cfg), open_transport("can", **cfg)
    port = free_port(socket.SOCK_STREAM)
    prefix = f"nvsc/test-{tag}"
    a = open_transport("zenoh", prefix=prefix, listen=[f"tcp/127.0.0.1:{port}"])
    b = open_transport("zenoh", prefix=prefix, connect=[f"tcp/127.0.0.1:{port}"])
    return a, b


CASES = ["can-virtual", "can-udp_multicast", "can-socketcan", "zenoh"]
PROBE = ids.LEADER_REF.can_id()


def drain(t: Transport) -> None:
    while t.recv(0.05) is not None:
        pass


def connect(a: Transport, b: Transport) -> None:
    """Send probes until one direction works (zenoh needs a moment to connect), bounded."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        a.send(PROBE, bytes(8))
        if b.recv(0.2) is not None:
            b.send(PROBE, bytes(8))
            if a.recv(1.0) is not None:
                drain(a)
                drain(b)
                return
    raise AssertionError("endpoints never heard each other")


@pytest.fixture(params=CASES)
def pair(request) -> Iterator[tuple[Transport, Transport]]:
    a, b = endpoints(request.param)
    try:
        connect(a, b)
        yield a, b
    finally:
        a.close()
        b.close()


def collect(t: Transport, n: int, timeout_s: float = 5.0) -> list[tuple[int, bytes]]:
    """Up to ``n`` frames received on ``t`` within ``timeout_s``."""
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        f = t.recv(0.5)
        if f is not None:
            got.append((f.can_id, f.data))
    return got


def test_frames_arrive_in_order_with_their_payload(pair):
    a, b = pair
    sent = [frames.encode(frames.Command(3, k, 0.01 * k, k % 16)) for k in range(60)]
    for cid, data in sent:
        a.send(cid, data)
    got = collect(b, len(sent))
    assert got == sent
    assert frames.decode(*got[-1]) == frames.decode(*sent[-1])


def test_no_echo_of_own_frames_and_timeout(pair):
    a, b = pair
    a.send(ids.VEHICLE_STATE.can_id(1), bytes(8))
    assert b.recv(2.0) is not None
    t0 = time.monotonic()
    assert a.recv(0.2) is None
    assert 0.15 <= time.monotonic() - t0 < 2.0


def test_both_directions_and_send_frame(pair):
    a, b = pair
    state, status = frames.VehicleState(2, 12.5, 3.0, -0.5), frames.PlantStatus(2, True, 17, 1.5)
    b.send_pair(state, status)
    fs, ft = a.recv(2.0), a.recv(2.0)
    assert fs is not None and ft is not None
    assert frames.decode(ft.can_id, ft.data, companion=fs.data) == status
    assert frames.decode(fs.can_id, fs.data) == state
    assert fs.t_ns > 0


def test_frames_outside_the_dbc_are_carried_too(pair):
    """A gateway must pass any 11-bit frame (the proxy's flood injects id 0x001)."""
    a, b = pair
    sent = [(0x001, bytes(range(8))), (0x7FF, b"\x01"), (0x555, b"")]
    for cid, data in sent:
        a.send(cid, data)
    assert collect(b, len(sent)) == sent


def test_close_is_idempotent():
    a, b = endpoints("can-virtual")
    with a, b:
        pass
    a.close()
    b.close()


def test_registry_and_unknown_transport():
    assert {"can", "zenoh"} <= set(TRANSPORTS)
    with pytest.raises(TransportError, match="unknown transport 'tcp'"):
        open_transport("tcp")


@pytest.mark.parametrize(
    "cfg,needle",
    [
        ({"channel": "ff0e::7079:1", "hop_limit": 0}, "not an interface-local"),  # global scope
        ({"channel": "239.1.2.3", "hop_limit": 0}, "not an interface-local"),  # IPv4
        ({"channel": "ff11:7079::1", "hop_limit": 1}, "hop_limit=0"),
        ({"channel": "ff11:7079::1"}, "hop_limit=0"),
    ],
)
def test_udp_multicast_must_stay_on_this_host(cfg, needle):
    with pytest.raises(TransportError, match=needle):
        open_transport("can", interface="udp_multicast", **cfg)
