"""Run time for the nodes: a shared zero, absolute-deadline pacing and ``--speed``.

The supervisor broadcasts run time zero as Unix time (ns); each node converts it once to its
own monotonic clock and paces every tick against an absolute deadline ``t0 + t / speed``, so
lateness never accumulates. All times are integer nanoseconds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass(frozen=True)
class RunClock:
    """Maps run time to this host's monotonic clock.

    Parameters
    ----------
    t0_unix_ns
        Run time zero (Unix time, ns), from the supervisor's ``RunStart`` frame.
    speed
        Run time per wall time (1 = real time, 4 = four times faster).
    t0_mono_ns
        Run time zero on ``time.monotonic_ns()`` (computed by :meth:`start`).
    """

    t0_unix_ns: int
    speed: float
    t0_mono_ns: int

    @classmethod
    def start(cls, t0_unix_ns: int, speed: float) -> RunClock:
        """The clock of a run starting at ``t0_unix_ns``."""
        offset = time.time_ns() - time.monotonic_ns()
        return cls(int(t0_unix_ns), float(speed), int(t0_unix_ns) - offset)

    def mono_of(self, run_ns: int) -> int:
        """Monotonic time (ns) at which run time ``run_ns`` is reached."""
        return self.t0_mono_ns + round(run_ns / self.speed)

    def run_of(self, mono_ns: int) -> int:
        """Run time (ns) of monotonic time ``mono_ns``."""
        return round((mono_ns - self.t0_mono_ns) * self.speed)

    def now_run_ns(self) -> int:
        """The current run time (ns)."""
        return self.run_of(time.monotonic_ns())

    def sleep_until(self, run_ns: int) -> int:
        """Sleep until run time ``run_ns``; returns the lateness of the wake-up (wall ns)."""
        target = self.mono_of(run_ns)
        while True:
            left = target - time.monotonic_ns()
            if left <= 0:
                return -left
            time.sleep(left / 1e9)

    def remaining_s(self, run_ns: int) -> float:
        """Wall seconds until run time ``run_ns`` (0 if past)."""
        return max(0.0, (self.mono_of(run_ns) - time.monotonic_ns()) / 1e9)
