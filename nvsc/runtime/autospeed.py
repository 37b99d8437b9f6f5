"""``nvsc run --speed auto``: probe for the fastest speed at which a run holds real time.

Each probe is the run itself, shortened to :data:`PROBE_S` of run time (process faults left
out: a probe must not be judged by a kill), at the speeds of :data:`SPEEDS` in turn; the first
whose deadline misses and skipped ticks stay within ``bus.max_miss_rate`` is chosen.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from nvsc.runtime.supervisor import RunOutcome

#: Speeds tried, fastest first (run time per wall time).
SPEEDS = (1.0, 0.5, 0.25, 0.1)
#: Run time of one probe (s).
PROBE_S = 3.0


@dataclass(frozen=True)
class Probe:
    """One probe: its speed, whether it held real time, and why not (one line)."""

    speed: float
    held: bool
    why: str | None


def probe_sets(duration_s: float) -> tuple[str, ...]:
    """The ``--set`` overrides that turn a run into a probe of it."""
    d = min(PROBE_S, duration_s)
    return (f"scenario.duration_s={d:g}", f"metrics.window_s=[{d / 2:g},{d:g}]", "kills=[]")


def choose_speed(
    run_at: Callable[[float], RunOutcome], speeds: tuple[float, ...] = SPEEDS
) -> tuple[float | None, list[Probe]]:
    """Probe ``speeds`` in turn with ``run_at(speed)`` (a probe run); returns the first speed
    that held real time (``None`` if none did) and every probe made."""
    probes = []
    for sp in speeds:
        out = run_at(sp)
        if out.interrupted:
            break
        rt = out.merged.bus["real_time"] if out.merged is not None else None
        if out.dead:
            why: str | None = "a node died: " + ", ".join(d.name for d in out.dead)
        elif rt is None:
            why = "the probe logged nothing"
        else:
            why = rt["why"]
        probes.append(Probe(sp, why is None, why))
        if why is None:
            return sp, probes
    return None, probes
