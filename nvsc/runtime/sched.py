"""How node code waits, and the two ways of running it: alone, or many nodes on one thread.

A node's body is a generator that yields what it waits for (:class:`Sleep`, :class:`Recv`,
:class:`RecvAny`) and receives the outcome. The body is written once; two drivers run it:

- :func:`drive` performs each wait by blocking (a node alone in its process, ``nvsc node``);
- :class:`Scheduler` runs many bodies on one thread, cooperatively: it resumes whichever
  body's wait is satisfied (a frame arrived, a deadline passed) and otherwise sleeps until
  the earliest deadline. On python-can's ``virtual`` bus every frame is sent by one of the
  bodies, so between two resumptions nothing can arrive unseen; nodes no longer contend for
  the GIL as threads do (the reason a threaded virtual-bus run missed most deadlines).

Times are ``time.monotonic_ns()`` of this host.
"""

from __future__ import annotations

import collections
import contextlib
import os
import queue
import select
import threading
import time
import traceback
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any

from nvsc.errors import NvscError, TransportError
from transport.base import RawFrame, Transport


@dataclass(frozen=True)
class Sleep:
    """Wait until monotonic time ``until_ns`` (the outcome is ``None``)."""

    until_ns: int


@dataclass(frozen=True)
class Recv:
    """The next frame of ``port``, or ``None`` once monotonic time ``until_ns`` has passed
    (``until_ns=None``: whatever is already there, without waiting)."""

    port: Transport
    until_ns: int | None


@dataclass(frozen=True)
class RecvAny:
    """The next frame of any of ``ports`` as ``(side, frame)``, or ``None`` once monotonic
    time ``until_ns`` has passed."""

    ports: tuple[tuple[str, Transport], ...]
    until_ns: int


Op = Sleep | Recv | RecvAny


class Stopped(Exception):
    """Raised in a body at a wait that would block while its stop is set (the scheduler's
    way of ending a body at once: it must not run a tick early)."""


#: A node's body.
Body = Generator[Op, Any, None]


def sleep_until(until_ns: int) -> Generator[Op, Any, int]:
    """Wait until monotonic ``until_ns``; returns how late the wake-up was (ns)."""
    if time.monotonic_ns() < until_ns:
        yield Sleep(until_ns)
    return max(0, time.monotonic_ns() - until_ns)


class _Mux:
    """Reader threads that put the frames of several ports in one queue (the blocking
    driver's :class:`RecvAny`)."""

    def __init__(self, ports: tuple[tuple[str, Transport], ...]) -> None:
        self.ports = ports
        self.q: queue.SimpleQueue[tuple[str, RawFrame] | BaseException] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._read, args=(side, p), daemon=True) for side, p in ports
        ]
        for t in self._threads:
            t.start()

    def _read(self, side: str, port: Transport) -> None:
        while not self._stop.is_set():
            try:
                f = port.recv(0.05)
            except BaseException as exc:  # handed to the body, which owns the error
                if not self._stop.is_set():
                    self.q.put(exc)
                return
            if f is not None:
                self.q.put((side, f))

    def get(self, until_ns: int) -> tuple[str, RawFrame] | None:
        left = (until_ns - time.monotonic_ns()) / 1e9
        try:
            got = self.q.get(timeout=left) if left > 0 else self.q.get_nowait()
        except queue.Empty:
            return None
        if isinstance(got, BaseException):
            raise got
        return got

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)


class _Select:
    """The blocking driver's :class:`RecvAny` without reader threads: every endpoint has a
    file descriptor (udp_multicast) or a waker (zenoh), so one wait covers them all and each
    is read on this thread. With descriptors, a ``poll`` says which are readable (no
    ``FD_SETSIZE`` limit) and only those are read, starting with a different one each time
    (a flooded channel starves no other); a round takes one frame from every readable one
    (one ``poll`` for them all, not one per frame) and hands them out in turn; the deadline is
    checked after every round, so frames an endpoint filters out cannot hold the wait past
    it."""

    def __init__(self, ports: tuple[tuple[str, Transport], ...]) -> None:
        self.ports = ports
        fds = [p.fileno() for _, p in ports]
        # endpoints of one process on one channel share a socket
        self.by_fd: dict[int, list[tuple[str, Transport]]] = {}
        for fd, sp in zip(fds, ports, strict=True):
            if fd is not None:
                self.by_fd.setdefault(fd, []).append(sp)
        self.event = threading.Event()
        self._next = 0
        self._pending: collections.deque[tuple[str, RawFrame]] = collections.deque()
        # The ports that gave a frame in the last round: the only ones that can hold frames
        # read ahead (:meth:`Transport.pending`), as a driver's one node has each of its
        # channels on a socket of its own, so only a port's own reads queue frames for it.
        self._gave: list[tuple[str, Transport]] = []
        self._waked: list[Transport] = []
        self._poll = select.poll()
        for fd in self.by_fd:
            self._poll.register(fd, select.POLLIN)
        self._fds = list(self.by_fd)
        self._fds_small = all(fd < 1024 for fd in self._fds)  # FD_SETSIZE
        if any(fd is None for fd in fds):
            for _, p in ports:
                if not p.set_waker(self.event.set):
                    self.close()
                    raise ValueError("an endpoint can neither be selected nor wake")
                self._waked.append(p)

    def _round(self, candidates: list[tuple[str, Transport]]) -> tuple[str, RawFrame] | None:
        k = len(candidates)
        if not k:
            return None
        start = self._next % k
        self._next += 1
        pending = self._pending
        gave = []
        for side, p in candidates[start:] + candidates[:start]:
            f = p.recv(0.0)
            if f is not None:
                pending.append((side, f))
                gave.append((side, p))
        self._gave = gave
        return pending.popleft() if pending else None

    def _wait(self, timeout_ms: int) -> list[tuple[str, Transport]]:
        """The ports with something to read: queued already (:meth:`Transport.pending`, then
        without waiting) or, after waiting up to ``timeout_ms``, readable."""
        queued = [sp for sp in self._gave if sp[1].pending()]
        if queued:
            timeout_ms = 0
        try:
            ready = [sp for fd, _ in self._poll.poll(timeout_ms) for sp in self.by_fd[fd]]
        except InterruptedError:
            return queued
        except (OSError, ValueError) as exc:
            raise TransportError(f"waiting for frames failed: {exc}") from exc
        if not queued:
            return ready
        hit = {id(p) for _, p in (*queued, *ready)}
        return [sp for sp in self.ports if id(sp[1]) in hit]

    def get(self, until_ns: int) -> tuple[str, RawFrame] | None:
        if self._pending:  # read in an earlier round: older than anything still queued
            return self._pending.popleft()
        if self._waked:
            while True:
                self.event.clear()  # before the poll: a frame after it sets it again
                got = self._round(list(self.ports))
                left = until_ns - time.monotonic_ns()
                if got is not None or left <= 0:
                    return got
                self.event.wait(left / 1e9)
        while True:
            got = self._round(self._wait(0))
            if got is not None:
                return got
            left = until_ns - time.monotonic_ns()
            if left <= 0:
                return None
            if self._fds_small:  # select's timeout is in us, poll's in ms
                try:
                    select.select(self._fds, [], [], left / 1e9)
                except InterruptedError:
                    pass
                except (OSError, ValueError) as exc:
                    raise TransportError(f"waiting for frames failed: {exc}") from exc
            else:
                self._wait(max(1, -(-left // 1_000_000)))

    def close(self) -> None:
        for p in self._waked:
            with contextlib.suppress(NvscError):
                p.set_waker(None)
        self._waked.clear()


def drive(body: Body) -> None:
    """Run ``body`` on this thread, performing each wait by blocking."""
    muxes = _Muxes()
    value: Any = None
    error: BaseException | None = None
    try:
        while True:
            try:
                op = body.throw(error) if error is not None else body.send(value)
            except StopIteration:
                return
            value, error = None, None
            try:
                value = _perform(op, muxes)
            except NvscError as exc:  # raised inside the body, where the wait was
                error = exc
    finally:
        body.close()
        for m in muxes.values():
            m.close()


class _Muxes:
    """The blocking driver's muxes, one per set of ports waited on together."""

    def __init__(self) -> None:
        self.by_key: dict[tuple[int, ...], _Mux | _Select] = {}
        # A body waits on the same tuple of ports wait after wait (a node's channels): the
        # last one is found by identity, without building its key.
        self._last: tuple[tuple[tuple[str, Transport], ...], _Mux | _Select] | None = None

    def get(self, ports: tuple[tuple[str, Transport], ...]) -> _Mux | _Select:
        last = self._last
        if last is not None and last[0] is ports:
            return last[1]
        key = tuple(id(p) for _, p in ports)
        mux = self.by_key.get(key)
        if mux is None:
            try:
                mux = _Select(ports)
            except ValueError:  # e.g. python-can virtual: a reader thread per endpoint
                mux = _Mux(ports)
            self.by_key[key] = mux
        self._last = (ports, mux)
        return mux

    def values(self) -> list[_Mux | _Select]:
        return list(self.by_key.values())


def _perform(op: Op, muxes: _Muxes) -> Any:
    if isinstance(op, Sleep):
        while (left := op.until_ns - time.monotonic_ns()) > 0:
            time.sleep(left / 1e9)
        return None
    if isinstance(op, Recv):
        if op.until_ns is None:
            return op.port.recv(0.0)
        left = (op.until_ns - time.monotonic_ns()) / 1e9
        # Late: what is already queued came in time (the scheduler delivers it too).
        return op.port.recv(max(left, 0.0))
    return muxes.get(op.ports).get(op.until_ns)


@dataclass(eq=False)
class Task:
    """One body on a :class:`Scheduler`.

    Attributes
    ----------
    name
        The node's name.
    stop
        When set, every wait of the body ends at once (a sleep returns, a receive gets
        ``None``), so that the body sees the request and ends.
    done
        The body ended (normally or with ``error``).
    error
        The traceback of the exception that ended it, else ``None``.
    cpu_ns
        Thread CPU time spent in this body (ns).
    """

    name: str
    body: Body
    stop: threading.Event
    on_done: Callable[[Task], None] | None = None
    done: bool = False
    error: str | None = None
    cpu_ns: int = 0
    background: bool = False
    _op: Op | None = None
    _turn: int = 0
    _started: bool = False
    _finished: threading.Event = field(default_factory=threading.Event)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the body ended; ``False`` on timeout."""
        return self._finished.wait(timeout_s)


@dataclass(frozen=True)
class _Raise:
    exc: BaseException


#: Frames a body may take in a row before the others get their turn (a flooded endpoint
#: must not starve the rest of the process).
BURST = 32
#: Ports tuples whose endpoints a scheduler remembers (a node waits on one for its life).
WAITS_KEPT = 1024
#: The longest a scheduler sleeps without looking at its bodies' stop events (ns).
IDLE_NS = 20_000_000


class Scheduler:
    """Runs many bodies on one thread.

    Parameters
    ----------
    external
        Whether frames can come from outside this scheduler's bodies (udp_multicast, zenoh:
        other processes and hosts). Then an idle scheduler waits on the endpoints' file
        descriptors and wakers (:meth:`Transport.fileno`, :meth:`Transport.set_waker`), so a
        frame wakes it at once; an endpoint with neither is polled every ``poll_ns``.
        ``False`` (python-can ``virtual``): every frame is sent by one of the bodies, so
        nothing can arrive while the scheduler sleeps until its next deadline.
    poll_ns
        Polling period for endpoints that can neither be waited on nor wake the scheduler.
    """

    def __init__(self, external: bool = False, poll_ns: int = 1_000_000) -> None:
        self.external = external
        self.poll_ns = poll_ns
        self.tasks: list[Task] = []
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        #: Passes that resumed at least one body, and sleeps (for the benchmarks).
        self.passes = 0
        self.sleeps = 0
        #: Set the first time every body waits and the scheduler sleeps.
        self.went_idle = threading.Event()
        self._fds: dict[int, int | None] = {}  # id(port) -> fd, None: waker or polled
        self._polled: set[int] = set()
        self._quiet: set[int] = set()  # ports with nothing to read at this pass's start
        self._by_fd: dict[int, list[Transport]] = {}  # this pass's waited-on ports by fd
        self._drained: set[int] = set()  # ports whose socket a poll emptied since a resume
        # RecvAny ports tuple (by id, with the tuple kept) -> its endpoints, with their fds
        self._waits: dict[int, tuple[Any, ...]] = {}
        self._waked: list[Transport] = []
        self._pipe: tuple[int, int] | None = None
        if external:
            r, w = os.pipe()
            os.set_blocking(r, False)
            os.set_blocking(w, False)
            self._pipe = (r, w)

    def _wake(self) -> None:
        pipe = self._pipe  # a transport's thread may call this as the scheduler closes
        if pipe is None:
            return
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(pipe[1], b"w")

    def _fd_of(self, port: Transport) -> int | None:
        key = id(port)
        if key not in self._fds:
            fd = port.fileno()
            if fd is None:
                if port.set_waker(self._wake):
                    self._waked.append(port)
                else:
                    self._polled.add(key)
            self._fds[key] = fd
        return self._fds[key]

    def _ports_of(self, op: Recv | RecvAny) -> tuple[Transport, ...]:
        """The endpoints a receive waits on (found once per ports tuple: a node waits on
        the same one every time)."""
        if isinstance(op, Recv):
            return (op.port,)
        got = self._waits.get(id(op.ports))
        if got is None or got[0] is not op.ports:
            if len(self._waits) >= WAITS_KEPT:  # bodies that build a tuple per wait
                self._waits.clear()
            got = self._waits[id(op.ports)] = (op.ports, tuple(p for _, p in op.ports), None)
        return got[1]

    def _fds_of(self, op: Recv | RecvAny) -> tuple[tuple[int, Transport], ...]:
        """The endpoints a receive waits on that have a file descriptor, with it."""
        if isinstance(op, Recv):
            fd = self._fd_of(op.port)
            return () if fd is None else ((fd, op.port),)
        ports = self._ports_of(op)
        got = self._waits[id(op.ports)]
        if got[2] is None:
            fds = tuple((fd, p) for p in ports if (fd := self._fd_of(p)) is not None)
            got = self._waits[id(op.ports)] = (got[0], ports, fds)
        return got[2]

    def _idle(self, until_ns: int, ports: list[Transport]) -> None:
        """Wait until ``until_ns`` or, with external senders, a frame on ``ports``."""
        left = until_ns - time.monotonic_ns()
        if left <= 0:
            return
        if any(p.pending() for p in ports):
            return  # frames read ahead for a waiting body by another endpoint of its socket
        self.sleeps += 1
        self.went_idle.set()
        if self._pipe is None:
            time.sleep(left / 1e9)
            return
        fds = [self._pipe[0]]
        polled = False
        for p in ports:
            fd = self._fd_of(p)
            if fd is not None:
                fds.append(fd)
            elif id(p) in self._polled:
                polled = True
        if polled:
            left = min(left, self.poll_ns)
        try:
            select.select(fds, [], [], left / 1e9)
        except (OSError, ValueError):  # a port closed meanwhile: its body sees it next pass
            time.sleep(min(left, self.poll_ns) / 1e9)
        with contextlib.suppress(BlockingIOError, OSError):
            os.read(self._pipe[0], 4096)

    def close(self) -> None:
        """Stop the endpoints' wakers. The wake pipe stays open for the life of the process:
        a transport thread may be inside a wake as this runs, and a closed descriptor's
        number may already be a journal's."""
        for p in self._waked:
            with contextlib.suppress(NvscError):
                p.set_waker(None)
        self._waked.clear()

    def add(
        self,
        name: str,
        body: Body,
        stop: threading.Event | None = None,
        on_done: Callable[[Task], None] | None = None,
        background: bool = False,
    ) -> Task:
        """Host ``body``; it starts at the next pass (or when :meth:`start` is called).

        A ``background`` body (the logger) is resumed only in a pass where no other body
        could be: it never delays a tick's chain of frames, and catches up between ticks.
        """
        t = Task(name, body, stop or threading.Event(), on_done, background=background)
        with self._lock:
            self.tasks.append(t)
        return t

    def start(self, name: str = "nodes") -> threading.Thread:
        """Run the bodies on a new thread until every one has ended."""
        self._thread = threading.Thread(target=self.run, name=name, daemon=True)
        self._thread.start()
        return self._thread

    def run(self) -> None:
        """Run the bodies on this thread until every one has ended."""
        while True:
            with self._lock:
                live = [t for t in self.tasks if not t.done]
            if not live:
                self.close()
                return
            if self._pipe is not None:
                self._find_quiet(live)
            now = time.monotonic_ns()
            progressed = False
            for background in (False, True):
                if background and progressed:
                    break
                for t in live:
                    if t.background != background:
                        continue
                    for _ in range(BURST):
                        ready, value = self._ready(t, now)
                        if not ready:
                            break
                        self._resume(t, value)
                        progressed = True
                        now = time.monotonic_ns()
                        if t.done:
                            break
            if progressed:
                self.passes += 1
                continue
            # Nothing could be resumed: every body waits, as it did when it was last looked at.
            wake = now + IDLE_NS
            waiting_ports: list[Transport] = []
            for t in live:
                if t.done:
                    continue
                op = t._op
                until = getattr(op, "until_ns", None)
                if until is not None:
                    wake = min(wake, until)
                if isinstance(op, Recv | RecvAny):
                    waiting_ports.extend(self._ports_of(op))
            self._idle(wake, waiting_ports)

    def _find_quiet(self, live: list[Task]) -> None:
        """Which waited-on endpoints have nothing to read: one ``select`` for all of them,
        rather than a receive call each (a udp_multicast poll costs 10 us)."""
        by_fd: dict[int, list[Transport]] = {}  # endpoints of one process may share a socket
        for t in live:
            op = t._op
            if isinstance(op, Recv | RecvAny):
                for fd, p in self._fds_of(op):
                    if not p.pending():  # queued frames: not quiet
                        by_fd.setdefault(fd, []).append(p)
        self._quiet = set()
        self._drained.clear()
        self._by_fd = by_fd
        if not by_fd:
            return
        try:
            readable, _, _ = select.select(list(by_fd), [], [], 0)
        except (OSError, ValueError):  # a port closed meanwhile: poll them all
            return
        self._quiet = {id(p) for fd, ps in by_fd.items() if fd not in readable for p in ps}

    def _poll(self, port: Transport) -> RawFrame | None:
        if id(port) in self._quiet or id(port) in self._drained:
            return None
        f = port.recv(0.0)
        if f is None:
            # The poll read the socket until it was empty: what it held for the other
            # endpoints on it is in their queues now, and the rest of them need not read
            # the empty socket again (a system call apiece) until a body runs, which may
            # send to one of them.
            fd = self._fds.get(id(port))
            if fd is not None:
                for p in self._by_fd.get(fd, ()):
                    if not p.pending():
                        self._drained.add(id(p))
        return f

    def _ready(self, t: Task, now: int) -> tuple[bool, Any]:
        """Whether ``t`` can be resumed, and with what (a receive's error is raised in the
        body, where it waited; so is :class:`Stopped`, for a wait that would block while the
        body's stop is set)."""
        if not t._started:
            return True, None
        op = t._op
        try:
            if isinstance(op, Sleep):
                if now >= op.until_ns:
                    return True, None
                return (True, _Raise(Stopped())) if t.stop.is_set() else (False, None)
            if isinstance(op, Recv):
                f = self._poll(op.port)
                if f is not None:
                    return True, f
                if op.until_ns is None or now >= op.until_ns:
                    return True, None
                return (True, _Raise(Stopped())) if t.stop.is_set() else (False, None)
            assert isinstance(op, RecvAny)
            ports = op.ports
            start = t._turn % len(ports)
            t._turn += 1  # each side polled first in turn: a flooded side starves no other
            for side, port in ports[start:] + ports[:start]:
                f = self._poll(port)
                if f is not None:
                    return True, (side, f)
        except NvscError as exc:
            return True, _Raise(exc)
        if now >= op.until_ns:
            return True, None
        return (True, _Raise(Stopped())) if t.stop.is_set() else (False, None)

    def _resume(self, t: Task, value: Any) -> None:
        self._drained.clear()  # the body may send to an endpoint of this process
        c0 = time.thread_time_ns()
        try:
            if not t._started:
                t._started = True
                t._op = next(t.body)
            elif isinstance(value, _Raise):
                t._op = t.body.throw(value.exc)
            else:
                t._op = t.body.send(value)
        except StopIteration:
            self._end(t, None)
        except BaseException:  # a node's failure is reported by the supervisor, not here
            self._end(t, traceback.format_exc())
        finally:
            t.cpu_ns += time.thread_time_ns() - c0

    def _end(self, t: Task, error: str | None) -> None:
        t.error, t._op = error, None
        t.body.close()
        if t.on_done is not None:
            try:
                t.on_done(t)
            except Exception:  # the host's bookkeeping failed: the body's end still counts
                t.error = (t.error or "") + traceback.format_exc()
        # Done only now: whoever watches ``done`` sees what ``on_done`` recorded.
        t.done = True
        t._finished.set()


__all__ = [
    "Body", "Op", "Recv", "RecvAny", "Scheduler", "Sleep", "Stopped", "Task", "drive",
    "sleep_until",
]  # fmt: skip
