"""No datagram kills an endpoint: whatever a foreign sender puts on a udp_multicast group or a
zenoh key (bytes that do not unpack, extended or out-of-range identifiers, remote or error
frames, oversize payloads, foreign keys) is dropped and counted, and the next good frame still
arrives intact."""

from __future__ import annotations

import socket
import time
import uuid
from collections.abc import Iterator

import can
import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from transport.base import open_transport
from transport.can_bus import CanTransport
from transport.zenoh_bus import ZenohTransport

GOOD = (0x101, bytes(range(8)))


def _port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def udp() -> Iterator[tuple[CanTransport, CanTransport, can.BusABC]]:
    group = f"ff11:7080::{int(uuid.uuid4().hex[:4], 16):x}"
    cfg = {"interface": "udp_multicast", "channel": group, "port": _port(socket.SOCK_DGRAM),
           "hop_limit": 0}  # fmt: skip
    rx, tx = open_transport("can", **cfg), open_transport("can", **cfg)
    foreign = can.Bus(interface="udp_multicast", channel=group, port=cfg["port"], hop_limit=0)
    try:
        yield rx, tx, foreign  # type: ignore[misc]
    finally:
        foreign.shutdown()
        rx.close()
        tx.close()


def _next_good(rx: CanTransport, tx: CanTransport) -> None:
    tx.send(*GOOD)
    got = rx.recv(2.0)
    assert got is not None and (got.can_id, got.data) == GOOD


def _message(
    arb: int, ext: bool, data: bytes, remote: bool, error: bool, fd: bool
) -> dict[str, object]:
    return {"timestamp": 0.0, "arbitration_id": arb, "is_extended_id": ext,
            "is_remote_frame": remote, "is_error_frame": error, "channel": None,
            "dlc": len(data), "data": data, "is_fd": fd, "bitrate_switch": False,
            "error_state_indicator": False}  # fmt: skip


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.binary(min_size=0, max_size=3000))
def test_random_datagrams_are_counted_not_fatal(udp, raw: bytes) -> None:  # type: ignore[no-untyped-def]
    rx, tx, foreign = udp
    before = rx.rx_malformed
    foreign._multicast.send(raw)  # a datagram of anyone's bytes on the run's group
    _next_good(rx, tx)
    assert rx.rx_malformed - before <= 1


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    arb=st.one_of(st.integers(0, 0x7FF), st.integers(0x800, 2**32)),
    ext=st.booleans(), data=st.binary(max_size=70), remote=st.booleans(),
    error=st.booleans(), fd=st.booleans(),
)  # fmt: skip
def test_unpackable_but_foreign_frames_never_reach_the_node(
    udp, arb, ext, data, remote, error, fd
) -> None:  # type: ignore[no-untyped-def]
    rx, tx, foreign = udp
    while rx.recv(0.0) is not None:  # what an earlier (failing) example left
        pass
    classic = not (ext or remote or error or fd) and arb <= 0x7FF and len(data) <= 8
    before = rx.rx_malformed
    foreign._multicast.send(msgpack.packb(_message(arb, ext, data, remote, error, fd),
                                          use_bin_type=True))  # fmt: skip
    if classic:
        got = rx.recv(2.0)
        assert got is not None and (got.can_id, got.data) == (arb, data)
    else:
        _next_good(rx, tx)
        assert rx.rx_malformed == before + 1


def test_the_datagram_that_once_killed_every_plant(udp) -> None:  # type: ignore[no-untyped-def]
    # CAN id 0x800 as a standard frame: python-can's check refuses it while unpacking.
    rx, tx, foreign = udp
    before = rx.rx_malformed
    foreign._multicast.send(msgpack.packb(_message(0x800, False, b"\0" * 8, False, False, False),
                                          use_bin_type=True))  # fmt: skip
    _next_good(rx, tx)
    assert rx.rx_malformed == before + 1


def test_zenoh_foreign_keys_and_oversize_payloads_are_counted() -> None:
    port = _port(socket.SOCK_STREAM)
    prefix = f"nvsc/test-{uuid.uuid4().hex[:8]}"
    rx = ZenohTransport(prefix=prefix, listen=[f"tcp/127.0.0.1:{port}"])
    tx = ZenohTransport(prefix=prefix, connect=[f"tcp/127.0.0.1:{port}"])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    foreign = zenoh.open(conf)
    try:
        _next_good(rx, tx)  # the sessions are connected
        for key, payload in (
            (f"{prefix}/can/zzz", b"x"),
            (f"{prefix}/can/fff", b"x"),
            (f"{prefix}/leader/ref", b"\0" * 64),
            (f"{prefix}/junk", b""),
        ):
            foreign.put(key, payload)
        give_up = time.monotonic() + 10.0  # a bound, not a wait: zenoh delivers in ms
        while rx.rx_malformed < 4 and time.monotonic() < give_up:
            assert rx.recv(0.05) is None  # nothing of it is delivered
        assert rx.rx_malformed == 4
        _next_good(rx, tx)
    finally:
        foreign.close()
        rx.close()
        tx.close()


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_python_can_and_nvsc_endpoints_read_each_others_frames(udp, can_id: int, data: bytes):  # type: ignore[no-untyped-def]
    """nvsc's endpoints read and write python-can's udp_multicast socket themselves: what one
    sends, the other reads, identifier and payload alike."""
    rx, tx, foreign = udp
    while True:  # what earlier tests left (their junk is junk to python-can too)
        try:
            if foreign.recv(0.0) is None:
                break
        except can.CanOperationError:
            continue
    while rx.recv(0.0) is not None:
        pass
    tx.send(can_id, data)
    m = foreign.recv(2.0)
    assert m is not None and (m.arbitration_id, bytes(m.data)) == (can_id, data)
    assert not m.is_extended_id and not m.is_fd and not m.is_remote_frame
    mine = rx.recv(2.0)  # tx's frame reaches the other nvsc endpoint too
    assert mine is not None and (mine.can_id, mine.data) == (can_id, data)
    foreign.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
    got = rx.recv(2.0)
    assert got is not None and (got.can_id, got.data) == (can_id, data)
    assert rx.recv(0.0) is None


def test_a_udp_frame_carries_its_arrival_time_not_its_read_time(udp) -> None:  # type: ignore[no-untyped-def]
    """The kernel's receive stamp: a node that reads late (a busy host) still sees when the
    frame came, so the DoS proxy judges it by that and latency starts there."""
    rx, tx, _ = udp
    while rx.recv(0.0) is not None:
        pass
    t_send = time.monotonic_ns()
    tx.send(*GOOD)
    # Not a wait for anything: the reader is late on purpose. The claim below is an order
    # (the stamp lies between the send and the read), not a speed.
    time.sleep(0.05)
    t_read = time.monotonic_ns()
    f = rx.recv(1.0)
    assert f is not None and (f.can_id, f.data) == GOOD
    assert t_send - 1_000_000 <= f.t_ns <= t_read, (f.t_ns - t_send, t_read - t_send)
