"""The zenoh endpoint's receive buffer is bounded: a reader that falls behind loses the
oldest frames, counted, and keeps the newest (memory does not grow with the backlog)."""

from __future__ import annotations

import socket
import time
import uuid

import pytest

from nvsc.errors import TransportError
from transport import ids
from transport.base import open_transport


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_full_buffer_drops_the_oldest_and_counts_them() -> None:
    ep = f"tcp/127.0.0.1:{_port()}"
    prefix = f"nvsc/test-{uuid.uuid4().hex[:8]}"
    a = open_transport("zenoh", prefix=prefix, listen=[ep])
    b = open_transport("zenoh", prefix=prefix, connect=[ep], rx_capacity=10)
    try:
        cid = ids.COMMAND.can_id(1)
        deadline = time.monotonic() + 10.0
        while b.recv(0.1) is None:  # connected once a probe gets through
            a.send(cid, b"\xff" * 8)
            assert time.monotonic() < deadline, "never connected"
        while b.recv(0.2) is not None:
            pass
        b.rx_overruns = 0
        for k in range(50):
            a.send(cid, k.to_bytes(8, "little"))
        deadline = time.monotonic() + 5.0
        while b.rx_overruns < 40 and time.monotonic() < deadline:
            time.sleep(0.01)
        got = []
        while (f := b.recv(0.3)) is not None:
            got.append(int.from_bytes(f.data, "little"))
        assert b.rx_overruns == 40 and got == list(range(40, 50)), (b.rx_overruns, got)
    finally:
        b.close()
        a.close()


def test_the_capacity_must_be_positive() -> None:
    with pytest.raises(TransportError, match="rx_capacity"):
        open_transport("zenoh", prefix="nvsc/x", rx_capacity=0)
