"""``nvsc log replay``: put a log's frames back on a bus with their original timing.

Pacing is against absolute deadlines from the first frame (``t0 + (t - t_first) / rate``), so
errors never accumulate; the timing error of every frame (actual send time minus its
deadline) is measured and reported.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from transport.base import Transport

_END = object()


def _prefetched(
    it: Iterable[tuple[int, int, bytes]], stop: threading.Event, depth: int = 8192
) -> Iterator[tuple[int, int, bytes]]:
    """Read and encode frames in a thread ahead of the sender, so decoding the log never
    delays a frame past its deadline."""
    q: queue.Queue[Any] = queue.Queue(depth)
    err: list[BaseException] = []

    def produce() -> None:
        try:
            for item in it:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
        except BaseException as exc:  # re-raised in the sender's thread
            err.append(exc)
        finally:
            q.put(_END)

    th = threading.Thread(target=produce, daemon=True)
    th.start()
    # Let the reader get ahead before the first frame is timed.
    t_fill = time.monotonic() + 0.5
    while q.qsize() < depth // 2 and th.is_alive() and time.monotonic() < t_fill:
        time.sleep(0.01)
    while True:
        item = q.get()
        if item is _END:
            break
        yield item
    if err:
        raise err[0]


@dataclass(frozen=True)
class ReplayReport:
    """What a replay did."""

    frames: int
    loops: int
    wall_s: float
    error_us: dict[str, float | None]
    interrupted: bool


def replay(
    port: Transport,
    frames_of: Callable[[], Iterable[tuple[int, int, bytes]]],
    rate: float = 1.0,
    loops: int = 1,
    ignore_timestamps: bool = False,
    stop: threading.Event | None = None,
    progress: Callable[[int], None] | None = None,
) -> ReplayReport:
    """Send every frame of ``frames_of()`` on ``port``, ``loops`` times, at ``rate`` x."""
    stop = stop or threading.Event()
    # The reader thread is CPU-bound: without a short switch interval the sender would wait
    # up to CPython's 5 ms for the GIL after each sleep.
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(5e-5)
    try:
        return _replay(port, frames_of, rate, loops, ignore_timestamps, stop, progress)
    finally:
        sys.setswitchinterval(old_switch)


def _replay(
    port: Transport,
    frames_of: Callable[[], Iterable[tuple[int, int, bytes]]],
    rate: float,
    loops: int,
    ignore_timestamps: bool,
    stop: threading.Event,
    progress: Callable[[int], None] | None,
) -> ReplayReport:
    errors: list[int] = []
    n = 0
    t_start = time.monotonic_ns()
    done_loops = 0
    for _ in range(loops):
        first = None
        base = 0
        for t_ns, cid, data in _prefetched(frames_of(), stop):
            if stop.is_set():
                break
            if first is None:
                first = t_ns
                base = time.monotonic_ns()
            if not ignore_timestamps:
                due = base + round((t_ns - first) / rate)
                while True:
                    left = due - time.monotonic_ns()
                    if left <= 0:
                        break
                    # Sleep most of the way, then spin the last 200 us for sub-ms accuracy.
                    if left > 300_000:
                        time.sleep((left - 200_000) / 1e9)
                port.send(cid, data)
                errors.append(time.monotonic_ns() - due)
            else:
                port.send(cid, data)
            n += 1
            if progress is not None and n % 256 == 0:
                progress(n)
        if stop.is_set():
            break
        done_loops += 1
    e = np.asarray(errors, dtype=np.float64) / 1e3
    err = (
        {"p50": round(float(np.percentile(e, 50)), 1), "p99": round(float(np.percentile(e, 99)), 1),
         "max": round(float(e.max()), 1)}
        if e.size else {"p50": None, "p99": None, "max": None}
    )  # fmt: skip
    return ReplayReport(n, done_loops, (time.monotonic_ns() - t_start) / 1e9, err, stop.is_set())
