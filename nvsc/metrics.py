"""Run metrics with the names of SPEC 10 (used by every report and by ``--json``).

Per-vehicle metrics are dictionaries keyed by the follower number as a string
(``"1"`` .. ``"N"``), so that JSON consumers never have to guess an index base.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nvsc import dos
from nvsc.setup import RunSetup, cav_a

NS = 1_000_000_000


def positions_all(x0: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Front positions, leader first, shape ``(K, N+1)``."""
    return np.concatenate([x0[:, None, 0], x[:, :, 0]], axis=1)


def gaps(setup: RunSetup, x0: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bumper-to-bumper gap of each follower to its predecessor (m), shape ``(K, N)``."""
    p = positions_all(x0, x)
    return p[:, :-1] - setup.lengths[None, :-1] - p[:, 1:]


def collisions(
    setup: RunSetup, t_ns: NDArray[np.int64], x0: NDArray[np.float64], x: NDArray[np.float64]
) -> list[dict[str, Any]]:
    """First overlap time of each pair of bodies ``[p - L, p]`` (leader = 0).

    At each sample the bodies are sorted by front position and neighbours in that order
    are compared, so a vehicle that passes another is caught whatever their indices.
    """
    p = positions_all(x0, x)
    order = np.argsort(-p, axis=1, kind="stable")
    ps = np.take_along_axis(p, order, axis=1)
    rear = ps - setup.lengths[order]
    overlap = rear[:, :-1] < ps[:, 1:]
    first: dict[tuple[int, int], int] = {}
    for k, slot in zip(*np.nonzero(overlap), strict=True):
        i, j = int(order[k, slot]), int(order[k, slot + 1])
        pair = (min(i, j), max(i, j))
        if pair not in first:
            first[pair] = int(k)
    out = [{"t": float(t_ns[k] / NS), "i": i, "j": j} for (i, j), k in first.items()]
    return sorted(out, key=lambda c: (c["t"], c["i"], c["j"]))


def window_mask(setup: RunSetup, t_ns: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Samples inside the evaluation window (default: the second half of the run).

    A run cut short (a bus run whose plant died) that ends before the window holds two
    samples is evaluated over the second half of what it logged, at least its last two
    samples (``evaluation_window_s`` says so): a rate of change needs two.
    """
    w = setup.scenario.metrics.window_s
    dur = setup.n_ticks * setup.period_ns
    if w:
        t0, t1 = round(w[0] * NS), round(w[1] * NS)
    else:
        t0, t1 = dur // 2, dur
    mask = (t_ns >= t0) & (t_ns <= t1)
    if mask.sum() < 2 and len(t_ns):
        mask = t_ns >= t_ns[max(0, min(len(t_ns) // 2, len(t_ns) - 2))]
    return mask


def chattering_index(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """``RMS(u[k+1] - u[k]) / RMS(u - mean(u))`` per column; ~1.4 white noise, ~0 smooth;
    NaN with fewer than two samples (a run that ran away at once: undefined)."""
    if u.shape[0] < 2:
        return np.full(u.shape[1:], np.nan)
    du = np.diff(u, axis=0)
    num = np.sqrt(np.mean(du**2, axis=0))
    den = np.sqrt(np.mean((u - u.mean(axis=0)) ** 2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def detection_latencies(
    schedule: dos.Schedule, t_ns: NDArray[np.int64], hold: NDArray[np.bool_]
) -> tuple[list[float], int]:
    """Plant timeout time minus attack start, per window that was detected.

    Returns the latencies (s) and the number of windows that ended before a timeout.
    """
    out = []
    undetected = 0
    rising = np.flatnonzero(hold & ~np.concatenate([[False], hold[:-1]]))
    t_rise = t_ns[rising]
    for start, end in schedule.windows_ns:
        j = np.searchsorted(t_rise, start)
        if j < len(t_rise) and t_rise[j] <= end:
            out.append(float((t_rise[j] - start) / NS))
        else:
            undetected += 1
    return out, undetected


@dataclass(frozen=True)
class History:
    """The arrays the metrics need, from a simulation or a bus log.

    ``gap_min`` (K, N) is the smallest gap over each period's plant steps and
    ``contact_ns`` (N,) the first plant step at which each follower touched its predecessor
    (-1: never); without them gaps and collisions are taken at the ticks. ``diverged`` is the
    ``diverged`` metric (``None``: healthy).
    """

    t_ns: NDArray[np.int64]
    x0: NDArray[np.float64]
    x: NDArray[np.float64]
    u_cmd: NDArray[np.float64]
    hold: NDArray[np.bool_]
    gap_min: NDArray[np.float64] | None = None
    contact_ns: NDArray[np.int64] | None = None
    diverged: dict[str, Any] | None = None

    @classmethod
    def of(cls, res: Any) -> History:
        """The history of a :class:`nvsc.sim.SimResult`."""
        div = res.diverged.as_dict() if res.diverged is not None else None
        return cls(res.t_ns, res.x0, res.x, res.u_cmd, res.hold, res.gap_min, res.contact_ns,
                   div)  # fmt: skip


def result_metrics(res: Any) -> dict[str, Any]:
    """:func:`compute_metrics` of a :class:`nvsc.sim.SimResult`."""
    return compute_metrics(res.setup, History.of(res), res.wall_s)


def _per_vehicle(values: NDArray[np.float64], ndigits: int = 6) -> dict[str, float]:
    return {str(i + 1): round(float(v), ndigits) for i, v in enumerate(values)}


def compute_metrics(setup: RunSetup, hist: History, wall_s: float | None = None) -> dict[str, Any]:
    """All SPEC 10 metrics of a run as a JSON-ready dictionary."""
    sc = setup.scenario
    t_ns = hist.t_ns
    e = hist.x - hist.x0[:, None, :] - setup.delta[None]
    win = window_mask(setup, t_ns)
    ew = e[win]
    g = gaps(setup, hist.x0, hist.x)
    if hist.gap_min is not None and len(hist.gap_min) == len(g):
        g = np.minimum(g, hist.gap_min)
    cols = collisions(setup, t_ns, hist.x0, hist.x)
    # A follower and its predecessor: the first plant step (or tick) with a negative gap.
    first = {(c["i"], c["j"]): c for c in cols}
    for i in range(setup.n):
        t_touch = None
        if hist.contact_ns is not None and hist.contact_ns[i] >= 0:
            t_touch = float(hist.contact_ns[i] / NS)
        elif len(g) and g[:, i].min() < 0:
            t_touch = float(t_ns[int(np.argmax(g[:, i] < 0))] / NS)
        if t_touch is None:
            continue
        c = first.get((i, i + 1))
        if c is None:
            first[(i, i + 1)] = {"t": t_touch, "i": i, "j": i + 1}
        elif t_touch < c["t"]:
            c["t"] = t_touch
    cols = sorted(first.values(), key=lambda c: (c["t"], c["i"], c["j"]))
    sim_s = len(t_ns) * setup.period_ns / NS
    dur_ns = setup.n_ticks * setup.period_ns
    dos_out = []
    for link in setup.links:
        s = dos.summarize(link.schedule, 0, dur_ns) if link.schedule.n_windows else None
        a1 = dos.check_assumption1(link.schedule, sc.dos.n0, sc.dos.tau_d_s)
        a2 = dos.check_assumption2(link.schedule, sc.dos.T, sc.dos.kappa_s)
        tau = float(setup.platoon.tau[link.vehicle - 1])
        bound = dos.lemma1_bound_s(cav_a(tau), sc.dos.gamma1)
        if link.link == "command":
            lat, undetected = detection_latencies(
                link.schedule, t_ns, hist.hold[:, link.vehicle - 1]
            )
        else:  # a plant cannot see an attack on its outgoing state frames
            lat, undetected = [], 0
        dos_out.append(
            {
                "vehicle": link.vehicle,
                "link": link.link,
                "attacked_fraction": round(s.attacked_fraction, 6) if s else 0.0,
                "n_windows": s.n_windows if s else 0,
                "longest_window_s": round(s.longest_window_s, 6) if s else 0.0,
                "assumption1_holds": a1.holds,
                "assumption1_n0_required": round(a1.n0_required, 6),
                "assumption2_holds": a2.holds,
                "assumption2_kappa_required_s": round(a2.kappa_required_s, 6),
                "lemma1_bound_s": round(bound, 6),
                "lemma1_violations": len(dos.lemma1_violations(link.schedule, bound)),
                "detection_latency_s": {
                    "max": round(max(lat), 6) if lat else None,
                    "mean": round(float(np.mean(lat)), 6) if lat else None,
                    "detected": len(lat),
                    "undetected": undetected,
                },
            }
        )
    out: dict[str, Any] = {
        "scenario": sc.scenario.name,
        "seed": sc.scenario.seed,
        "controller": sc.controller.kind,
        "timeout_action": sc.plant.timeout_action,
        "collided": bool(cols),
        "collisions": cols,
        "diverged": hist.diverged,
        "min_gap_m": _per_vehicle(g.min(axis=0), 4),
        "rms_spacing_error_m": _per_vehicle(np.sqrt(np.mean(ew[:, :, 0] ** 2, axis=0))),
        "max_abs_spacing_error_m": _per_vehicle(np.abs(ew[:, :, 0]).max(axis=0)),
        "max_abs_velocity_error_mps": _per_vehicle(np.abs(ew[:, :, 1]).max(axis=0)),
        "max_abs_accel_error_mps2": _per_vehicle(np.abs(ew[:, :, 2]).max(axis=0)),
        "chattering_index": _per_vehicle(chattering_index(hist.u_cmd[win]), 4),
        "evaluation_window_s": [
            round(float(t_ns[win][0] / NS), 6),
            round(float(t_ns[win][-1] / NS), 6),
        ],
        "dos": dos_out,
        "sim_s": sim_s,
    }
    if wall_s is not None:
        out["wall_s"] = round(wall_s, 4)
        out["real_time_factor"] = round(sim_s / wall_s, 2) if wall_s > 0 else None
    return out
