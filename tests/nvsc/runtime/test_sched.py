"""The node bodies' drivers: one scheduler thread for many bodies, or a blocking driver for
one; both give a body the same outcomes for the same frames."""

from __future__ import annotations

import select
import threading
import time
import uuid
from collections.abc import Generator
from typing import Any

import pytest

from nvsc.errors import TransportError
from nvsc.runtime.busspec import free_port
from nvsc.runtime.sched import (
    Body,
    Op,
    Recv,
    RecvAny,
    Scheduler,
    Sleep,
    Stopped,
    drive,
    sleep_until,
)
from transport.base import RawFrame, Transport
from transport.can_bus import CanTransport

FAR_NS = 60_000_000_000  # a deadline no test may reach: a missed wake-up fails it


def _channel() -> str:
    return f"sched-{uuid.uuid4().hex[:8]}"


def ping(port: Transport, n: int, got: list[int]) -> Body:
    """Send 0x100+k, wait for the answer 0x200+k, n times."""
    for k in range(n):
        port.send(0x100, bytes([k]))
        while True:
            f = yield Recv(port, time.monotonic_ns() + FAR_NS)
            assert f is not None
            if f.can_id == 0x200:
                got.append(f.data[0])
                break


def pong(port: Transport, n: int) -> Body:
    for _ in range(n):
        f = yield Recv(port, time.monotonic_ns() + FAR_NS)
        assert f is not None and f.can_id == 0x100
        port.send(0x200, f.data)


def test_one_scheduler_runs_a_ping_pong_of_bodies_on_a_virtual_bus() -> None:
    ch = _channel()
    a, b = CanTransport("virtual", ch), CanTransport("virtual", ch)
    got: list[int] = []
    s = Scheduler()
    ta = s.add("ping", ping(a, 50, got))
    tb = s.add("pong", pong(b, 50))
    s.run()
    a.close()
    b.close()
    assert got == list(range(50))
    assert ta.done and tb.done and ta.error is None and tb.error is None
    assert ta.cpu_ns > 0


def test_the_blocking_driver_gives_the_same_outcome() -> None:
    ch = _channel()
    a, b = CanTransport("virtual", ch), CanTransport("virtual", ch)
    got: list[int] = []
    t = threading.Thread(target=drive, args=(pong(b, 50),))
    t.start()
    drive(ping(a, 50, got))
    t.join()
    a.close()
    b.close()
    assert got == list(range(50))


def test_a_deadline_ends_a_wait_with_none_and_sleep_reports_its_lateness() -> None:
    ch = _channel()
    a = CanTransport("virtual", ch)
    out: list[Any] = []

    def body() -> Body:
        f = yield Recv(a, time.monotonic_ns() + 1_000_000)
        out.append(f)
        late = yield from sleep_until(time.monotonic_ns() - 5_000_000)  # already past
        out.append(late)

    for run in (lambda b: drive(b), lambda b: _on_scheduler(b)):
        out.clear()
        run(body())
        assert out[0] is None
        assert out[1] >= 5_000_000
    a.close()


def _on_scheduler(body: Body) -> None:
    s = Scheduler()
    s.add("b", body)
    s.run()


def test_a_stop_request_ends_every_wait_at_once() -> None:
    """A wait that would block raises :class:`Stopped` in the body (it must not run its next
    tick early); a poll, or a wait whose deadline is past, still returns what is there."""
    ch = _channel()
    a, tx = CanTransport("virtual", ch), CanTransport("virtual", ch)
    stop = threading.Event()
    seen: list[str] = []

    def sleeper() -> Body:
        try:
            yield Sleep(time.monotonic_ns() + FAR_NS)
            seen.append("slept")
        except Stopped:
            seen.append("sleep stopped")

    def waiter() -> Body:
        try:
            yield Recv(a, time.monotonic_ns() + FAR_NS)
            seen.append("received")
        except Stopped:
            seen.append("recv stopped")
        f = yield Recv(a, None)  # a poll after the stop does not raise
        seen.append(f"then {f}")

    s = Scheduler()
    t1 = s.add("sleeper", sleeper(), stop)
    t2 = s.add("waiter", waiter(), stop)
    s.start()
    assert s.went_idle.wait(30)  # both bodies are waiting
    stop.set()
    assert t1.wait(30) and t2.wait(30)
    assert sorted(seen) == ["recv stopped", "sleep stopped", "then None"]
    assert t1.error is None and t2.error is None
    a.close()
    tx.close()


class _Broken(Transport):
    name = "broken"

    def send(self, can_id: int, data: bytes) -> None:
        pass

    def recv(self, timeout_s: float | None = None) -> RawFrame | None:
        raise TransportError("the endpoint failed")

    def _close(self) -> None:
        pass


@pytest.mark.parametrize("driver", ["blocking", "scheduler"])
def test_a_receive_error_is_raised_in_the_body_where_it_waited(driver: str) -> None:
    caught: list[str] = []

    def body() -> Body:
        try:
            yield Recv(_Broken(), time.monotonic_ns() + FAR_NS)
        except TransportError as exc:
            caught.append(str(exc))

    if driver == "blocking":
        drive(body())
    else:
        _on_scheduler(body())
    assert caught == ["the endpoint failed"]


def test_a_body_that_fails_is_reported_with_its_traceback_and_the_others_go_on() -> None:
    def bad() -> Body:
        yield Sleep(0)
        raise ValueError("boom")

    def good(out: list[int]) -> Generator[Op, Any, None]:
        for k in range(3):
            yield Sleep(0)
            out.append(k)

    out: list[int] = []
    s = Scheduler()
    tb = s.add("bad", bad())
    tg = s.add("good", good(out))
    s.run()
    assert tb.error is not None and "ValueError: boom" in tb.error
    assert tg.error is None and out == [0, 1, 2]


def test_recv_any_says_which_side_a_frame_came_from() -> None:
    c1, c2 = _channel(), _channel()
    ctrl, plant = CanTransport("virtual", c1), CanTransport("virtual", c2)
    tx1, tx2 = CanTransport("virtual", c1), CanTransport("virtual", c2)
    got: list[tuple[str, int]] = []

    def body() -> Body:
        while len(got) < 2:
            r = yield RecvAny((("ctrl", ctrl), ("plant", plant)), time.monotonic_ns() + FAR_NS)
            assert r is not None
            got.append((r[0], r[1].can_id))

    for run in (drive, _on_scheduler):
        got.clear()
        tx2.send(0x300, b"")
        tx1.send(0x301, b"")
        run(body())
        assert sorted(got) == [("ctrl", 0x301), ("plant", 0x300)]
    for t in (ctrl, plant, tx1, tx2):
        t.close()


def test_an_external_scheduler_wakes_for_a_udp_multicast_frame() -> None:
    """Frames from another process (here: thread) wake an idle scheduler through the
    socket's file descriptor, long before its deadline."""
    group = f"ff11::4e56:{uuid.uuid4().hex[:4]}:1"
    port_no = free_port()
    rx = CanTransport("udp_multicast", group, port=port_no, hop_limit=0)
    tx = CanTransport("udp_multicast", group, port=port_no, hop_limit=0)
    assert rx.fileno() is not None
    got: list[RawFrame | None] = []

    def body() -> Body:
        got.append((yield Recv(rx, time.monotonic_ns() + FAR_NS)))

    s = Scheduler(external=True)
    task = s.add("rx", body())
    s.start()
    assert s.went_idle.wait(30)  # the scheduler went idle: the frame must wake it
    tx.send(0x123, b"\x01")
    assert task.wait(FAR_NS / 2e9)
    assert got[0] is not None and got[0].can_id == 0x123
    rx.close()
    tx.close()


def test_the_blocking_driver_waits_on_udp_endpoints_fairly_and_keeps_its_deadline() -> None:
    """`nvsc node` on several udp_multicast channels: one poll for all of them, a flooded
    channel starves no other, and frames an endpoint filters out cannot hold a wait past
    its deadline."""
    group = f"ff11::4e56:{uuid.uuid4().hex[:4]}:2"
    p1, p2 = free_port(), free_port()
    filt = [{"can_id": 0x300, "can_mask": 0x7FF, "extended": False}]
    rx1 = CanTransport("udp_multicast", group, port=p1, hop_limit=0, can_filters=filt)
    rx2 = CanTransport("udp_multicast", group, port=p2, hop_limit=0, can_filters=filt)
    tx1 = CanTransport("udp_multicast", group, port=p1, hop_limit=0)
    tx2 = CanTransport("udp_multicast", group, port=p2, hop_limit=0)
    flooding = threading.Event()
    stop = threading.Event()

    def flood() -> None:  # junk on channel 1 that rx1 filters out, until told to stop
        while not stop.is_set():
            tx1.send(0x001, bytes(8))
            flooding.set()

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    assert flooding.wait(30)
    got: list[Any] = []

    def body() -> Body:
        got.append((yield RecvAny((("a", rx1), ("b", rx2)), time.monotonic_ns() + 50_000_000)))
        tx2.send(0x300, b"\x07")
        got.append((yield RecvAny((("a", rx1), ("b", rx2)), time.monotonic_ns() + FAR_NS)))

    try:
        drive(body())
        assert th.is_alive()  # the deadline ended the first wait while the flood went on
        assert got[0] is None
        assert got[1] is not None and got[1][0] == "b" and got[1][1].data == b"\x07"
    finally:
        stop.set()
        th.join(10)
        for t in (rx1, rx2, tx1, tx2):
            t.close()


def test_the_blocking_driver_hands_out_a_rounds_frames_in_turn_and_loses_none() -> None:
    """A round reads one frame of every readable endpoint (one poll for all of them): with
    frames queued on two channels, the body gets them alternately, each channel's in its
    order, and the ones read ahead before anything queued after them."""
    group = f"ff11::4e56:{uuid.uuid4().hex[:4]}:3"
    p1, p2 = free_port(), free_port()
    rx1 = CanTransport("udp_multicast", group, port=p1, hop_limit=0)
    rx2 = CanTransport("udp_multicast", group, port=p2, hop_limit=0)
    tx1 = CanTransport("udp_multicast", group, port=p1, hop_limit=0)
    tx2 = CanTransport("udp_multicast", group, port=p2, hop_limit=0)
    got: list[Any] = []
    ports = (("a", rx1), ("b", rx2))

    def body() -> Body:
        for k in range(4):
            tx1.send(0x100, bytes([k]))
        for k in range(2):
            tx2.send(0x200, bytes([k]))
        # both channels readable before the first wait (an event, not a delay)
        readable, _, _ = select.select([rx1.fileno(), rx2.fileno()], [], [], 60)
        while len(readable) < 2:
            readable, _, _ = select.select([rx1.fileno(), rx2.fileno()], [], [], 60)
        for _ in range(6):
            got.append((yield RecvAny(ports, time.monotonic_ns() + FAR_NS)))
        tx2.send(0x200, b"\x09")
        got.append((yield RecvAny(ports, time.monotonic_ns() + FAR_NS)))
        got.append((yield RecvAny(ports, time.monotonic_ns())))  # nothing left: None

    try:
        drive(body())
    finally:
        for t in (rx1, rx2, tx1, tx2):
            t.close()
    seen = [(side, f.data[0]) for side, f in got[:7]]
    assert sorted(seen) == [("a", 0), ("a", 1), ("a", 2), ("a", 3), ("b", 0), ("b", 1), ("b", 9)]
    for side in "ab":  # a channel's frames in their order
        mine = [d for s, d in seen if s == side]
        assert mine == sorted(mine)
    # the first round, with both readable, took one frame of each
    assert {seen[0][0], seen[1][0]} == {"a", "b"}
    assert seen[6] == ("b", 9) and got[7] is None
