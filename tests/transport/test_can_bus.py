"""udp_multicast endpoints of one process on one channel share its socket: each still hears
what the others send (not its own frames), through its own filters, queue and counters."""

from __future__ import annotations

import select
import uuid

import pytest

from nvsc.runtime.busspec import free_port
from transport import can_bus
from transport.can_bus import CanTransport


def _wait_readable(t: CanTransport) -> None:
    """Until the socket has a datagram (an event, not a delay)."""
    fd = t.fileno()
    assert fd is not None
    while not select.select([fd], [], [], 60)[0]:
        pass


def test_endpoints_of_one_process_share_a_socket_and_keep_their_own_view() -> None:
    group, port = f"ff11::4e56:{uuid.uuid4().hex[:4]}:5", free_port()
    a = CanTransport("udp_multicast", group, port=port, hop_limit=0)
    b = CanTransport("udp_multicast", group, port=port, hop_limit=0,
                     can_filters=[{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}])  # fmt: skip
    c = CanTransport("udp_multicast", group, port=port, hop_limit=0)
    try:
        assert a.fileno() == b.fileno() == c.fileno()  # one socket
        a.send(0x123, b"\x01")
        a.send(0x200, b"\x02")
        _wait_readable(a)
        got_b = b.recv(60)  # reads what came, for all three: b's filter takes 0x123 alone
        assert got_b is not None and (got_b.can_id, got_b.data) == (0x123, b"\x01")
        # the other frame may still be in flight; once both came, c has both queued and a
        # (the sender) none
        while len(c._inbox) < 2:
            _wait_readable(c)
            b.recv(0.0)
        assert c.pending() and not a.pending()
        seen = [c.recv(0.0), c.recv(0.0)]
        assert [(f.can_id, f.data) for f in seen if f] == [(0x123, b"\x01"), (0x200, b"\x02")]
        assert c.recv(0.0) is None and a.recv(0.0) is None and b.recv(0.0) is None
        # a closed endpoint leaves the socket to the others
        a.close()
        c.send(0x123, b"\x03")
        got = b.recv(60)
        assert got is not None and got.data == b"\x03"
    finally:
        for t in (a, b, c):
            t.close()
    assert not [k for k in can_bus._SHARED if k[0] == group]  # the last one closed it


def test_a_full_queue_drops_its_oldest_frame_and_counts_an_overrun(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(can_bus, "INBOX_FRAMES", 3)
    group, port = f"ff11::4e56:{uuid.uuid4().hex[:4]}:6", free_port()
    tx = CanTransport("udp_multicast", group, port=port, hop_limit=0)
    slow = CanTransport("udp_multicast", group, port=port, hop_limit=0)
    try:
        for k in range(5):
            tx.send(0x100, bytes([k]))
        while len(slow._inbox) + slow.rx_overruns < 5:  # tx's reads fill slow's queue
            _wait_readable(tx)
            assert tx.recv(0.0) is None  # its own frames: never handed back to it
        assert slow.rx_overruns == 2
        assert [slow.recv(0.0).data for _ in range(3)] == [b"\x02", b"\x03", b"\x04"]
    finally:
        tx.close()
        slow.close()
