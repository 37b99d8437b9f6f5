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
from nvsc.jit import njit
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
    are compared, so a vehicle that passes another is caught whatever their indices
    (:func:`stream_tick` does it tick by tick).
    """
    n = x.shape[1]
    st = Stream.start(n, (0, -1))
    _stream_rows(st.arrays, np.ascontiguousarray(t_ns, np.int64),
                 np.ascontiguousarray(x0, np.float64), np.ascontiguousarray(x, np.float64),
                 setup.delta, setup.lengths, np.zeros((len(t_ns), n)), np.zeros((0, n)), 0, -1)  # fmt: skip
    return _pairs(st.arrays[9], t_ns)


def _pairs(pair_k: NDArray[np.int64], t_ns: NDArray[np.int64]) -> list[dict[str, Any]]:
    out = [{"t": float(t_ns[pair_k[i, j]] / NS), "i": int(i), "j": int(j)}
           for i, j in np.argwhere(pair_k >= 0)]  # fmt: skip
    return sorted(out, key=lambda c: (c["t"], c["i"], c["j"]))


def window_ns(setup: RunSetup) -> tuple[int, int]:
    """The evaluation window ``[t0, t1]`` (ns) a whole run is evaluated over (default: the
    second half of the run)."""
    w = setup.scenario.metrics.window_s
    dur = setup.n_ticks * setup.period_ns
    if w:
        return round(w[0] * NS), round(w[1] * NS)
    return dur // 2, dur


def window_mask(setup: RunSetup, t_ns: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Samples inside the evaluation window (default: the second half of the run).

    A run cut short (a bus run whose plant died) that ends before the window holds two
    samples is evaluated over the second half of what it logged, at least its last two
    samples (``evaluation_window_s`` says so): a rate of change needs two.
    """
    t0, t1 = window_ns(setup)
    mask = (t_ns >= t0) & (t_ns <= t1)
    if mask.sum() < 2 and len(t_ns):
        mask = t_ns >= t_ns[max(0, min(len(t_ns) // 2, len(t_ns) - 2))]
    return mask


def chattering_index(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """``RMS(u[k+1] - u[k]) / RMS(u - mean(u))`` per column; ~1.4 white noise, ~0 smooth;
    NaN with fewer than two samples (a run that ran away at once: undefined)."""
    shape = u.shape[1:]
    u = np.ascontiguousarray(u, np.float64).reshape(u.shape[0], -1)
    n = u.shape[1]
    mean, m2, du2, last = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(u.shape[0]):
        _chatter_update(k + 1, u[k], last, mean, m2, du2)
    return _chatter_ratio(u.shape[0], du2, m2).reshape(shape)


@njit(cache=True)
def _chatter_update(m, u, u_last, u_mean, u_m2, du2):  # pragma: no cover - jitted
    """Take the ``m``-th command ``u`` (N,) of a window into the chattering sums: the
    squared change from the last (``du2``) and Welford's running mean and squared
    deviations (``u_mean``, ``u_m2``; no cancellation for a command with a large mean)."""
    for i in range(u.shape[0]):
        ui = u[i]
        if m > 1:
            d = ui - u_last[i]
            du2[i] += d * d
        u_last[i] = ui
        dev = ui - u_mean[i]
        u_mean[i] += dev / m
        u_m2[i] += dev * (ui - u_mean[i])


def _chatter_ratio(
    m: int, du2: NDArray[np.float64], u_m2: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The chattering index of ``m`` samples from their sums; 0 for a constant command."""
    if m < 2:
        return np.full(du2.shape, np.nan)
    num = np.sqrt(du2 / (m - 1))
    den = np.sqrt(u_m2 / m)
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
class Stream:
    """What the metrics keep of a run as it goes (:func:`stream_tick`), instead of its
    histories; the same for a history read afterwards (:func:`stream_of`).

    ``arrays`` holds, in this order: counts ``[ticks, window ticks, first and last window
    tick's time (ns)]``; per follower (N,): the sum of squared spacing errors in the window,
    the largest ``|e|`` in it (N, 3), the window commands' running mean and sum of squared
    deviations (Welford), the sum of squared differences of consecutive window commands, the
    last window command, the smallest gap and the first tick with a negative gap (-1:
    none); the first tick at which each pair of bodies overlapped, leader first
    (N+1, N+1; -1: never), and two scratch arrays. ``window_ns`` is the window it was taken
    over.
    """

    arrays: tuple[NDArray[Any], ...]
    window_ns: tuple[int, int]

    @classmethod
    def start(cls, n: int, window: tuple[int, int]) -> Stream:
        """An empty stream of ``n`` followers over the window ``[t0, t1]`` (ns)."""
        return cls(
            (np.array([0, 0, -1, -1], np.int64), np.zeros(n), np.zeros((n, 3)), np.zeros(n),
             np.zeros(n), np.zeros(n), np.zeros(n), np.full(n, np.inf),
             np.full(n, -1, np.int64), np.full((n + 1, n + 1), -1, np.int64), np.empty(n + 1),
             np.empty(n + 1)),
            (int(window[0]), int(window[1])),
        )  # fmt: skip

    @property
    def ticks(self) -> int:
        return int(self.arrays[0][0])

    @property
    def window_ticks(self) -> int:
        return int(self.arrays[0][1])


@njit(cache=True)
def stream_tick(acc, k, t, x0, x, delta, lengths, u, gap_min, w0, w1):  # pragma: no cover - jitted
    """Take tick ``k`` (time ``t``, ns) into the stream ``acc`` (:attr:`Stream.arrays`):
    the leader's state ``x0`` (3,), the followers' ``x`` (N, 3) sampled at ``t``, their
    formation offsets ``delta`` (N, 3), every body's length ``lengths`` (N+1, leader first),
    the commands ``u`` (N,) computed from ``x``, and the smallest gaps over the period's plant
    steps ``gap_min`` (N,; empty: gaps at the ticks only); ``[w0, w1]`` is the window.
    Finite values only: a run stops at its first non-finite state (a bus run's merge cuts
    its history there), so no NaN reaches the largest and smallest values kept here."""
    cnt, sum_ep2, max_e, u_mean, u_m2, du2, u_last, gmin, first_neg, pair_k, p, neg = acc
    n = x.shape[0]
    cnt[0] += 1
    if w0 <= t <= w1:
        cnt[1] += 1
        m = cnt[1]
        if m == 1:
            cnt[2] = t
        cnt[3] = t
        for i in range(n):
            for r in range(3):
                e = x[i, r] - x0[r] - delta[i, r]
                if r == 0:
                    sum_ep2[i] += e * e
                if abs(e) > max_e[i, r]:
                    max_e[i, r] = abs(e)
        _chatter_update(m, u, u_last, u_mean, u_m2, du2)
    # Bumper-to-bumper gaps to the predecessor, at the tick and over the period's steps.
    p[0] = x0[0]
    for i in range(n):
        p[i + 1] = x[i, 0]
    has_gm = gap_min.shape[0] == n
    for i in range(n):
        g = p[i] - lengths[i] - p[i + 1]
        if has_gm and gap_min[i] < g:
            g = gap_min[i]
        if g < gmin[i]:
            gmin[i] = g
        if g < 0.0 and first_neg[i] < 0:
            first_neg[i] = k
    # Overlaps of bodies [p - L, p] neighbouring in the order of their fronts (a vehicle
    # that passed another is caught whatever their indices); ties keep the index order.
    in_order = True
    for i in range(n):
        if p[i + 1] > p[i]:
            in_order = False
            break
    if in_order:
        for a in range(n):
            if p[a] - lengths[a] < p[a + 1] and pair_k[a, a + 1] < 0:
                pair_k[a, a + 1] = k
    else:
        for i in range(n + 1):
            neg[i] = -p[i]
        order = np.argsort(neg, kind="mergesort")
        for s in range(n):
            a, b = order[s], order[s + 1]
            if p[a] - lengths[a] < p[b]:
                lo, hi = min(a, b), max(a, b)
                if pair_k[lo, hi] < 0:
                    pair_k[lo, hi] = k


@njit(cache=True)
def _stream_rows(acc, t_ns, x0, x, delta, lengths, u, gap_min, w0, w1):  # pragma: no cover
    none = np.zeros(0)
    for k in range(t_ns.shape[0]):
        gm = gap_min[k] if gap_min.shape[0] == t_ns.shape[0] else none
        stream_tick(acc, k, t_ns[k], x0[k], x[k], delta, lengths, u[k], gm, w0, w1)


def stream_of(setup: RunSetup, hist: History) -> Stream:
    """The :class:`Stream` of a whole history, over :func:`window_mask`'s window (that of a
    run cut short before its window too)."""
    t_ns = np.ascontiguousarray(hist.t_ns, np.int64)
    win = np.flatnonzero(window_mask(setup, t_ns))  # a run of consecutive ticks
    t0, t1 = (int(t_ns[win[0]]), int(t_ns[win[-1]])) if len(win) else (0, -1)
    st = Stream.start(setup.n, (t0, t1))
    gm = hist.gap_min
    gm = np.zeros((0, setup.n)) if gm is None else np.ascontiguousarray(gm, np.float64)
    _stream_rows(st.arrays, t_ns, np.ascontiguousarray(hist.x0, np.float64),
                 np.ascontiguousarray(hist.x, np.float64), setup.delta, setup.lengths,
                 np.ascontiguousarray(hist.u_cmd, np.float64), gm, t0, t1)  # fmt: skip
    return st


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
        """The history of a :class:`nvsc.sim.SimResult` (one made with its histories)."""
        if res.x is None:
            raise ValueError("a run made without histories has none (its metrics: stream)")
        div = res.diverged.as_dict() if res.diverged is not None else None
        return cls(res.t_ns, res.x0, res.x, res.u_cmd, res.hold, res.gap_min, res.contact_ns,
                   div)  # fmt: skip


def result_metrics(res: Any) -> dict[str, Any]:
    """:func:`compute_metrics` of a :class:`nvsc.sim.SimResult` (from its stream, for a
    run made without histories)."""
    if res.stream is not None:
        div = res.diverged.as_dict() if res.diverged is not None else None
        return stream_metrics(res.setup, res.stream, res.t_ns, res.hold, res.contact_ns, div,
                              res.wall_s)  # fmt: skip
    return compute_metrics(res.setup, History.of(res), res.wall_s)


def _per_vehicle(values: NDArray[np.float64], ndigits: int = 6) -> dict[str, float]:
    return {str(i + 1): round(float(v), ndigits) for i, v in enumerate(values)}


def compute_metrics(setup: RunSetup, hist: History, wall_s: float | None = None) -> dict[str, Any]:
    """All SPEC 10 metrics of a run as a JSON-ready dictionary."""
    return stream_metrics(setup, stream_of(setup, hist), hist.t_ns, hist.hold, hist.contact_ns,
                          hist.diverged, wall_s)  # fmt: skip


def stream_metrics(
    setup: RunSetup,
    stream: Stream,
    t_ns: NDArray[np.int64],
    hold: NDArray[np.bool_],
    contact_ns: NDArray[np.int64] | None,
    diverged: dict[str, Any] | None,
    wall_s: float | None = None,
) -> dict[str, Any]:
    """:func:`compute_metrics` of a run's :class:`Stream`; ``t_ns`` and ``hold`` (K, N) are
    the ticks it ran and its plants' timeout flags (for the detection latencies)."""
    sc = setup.scenario
    (cnt, sum_ep2, max_e, _, u_m2, du2, _, gmin, first_neg, pair_k, _, _) = stream.arrays
    m = int(cnt[1])
    if m == 0:
        raise ValueError("no tick in the evaluation window")
    first = {(c["i"], c["j"]): c for c in _pairs(pair_k, t_ns)}
    # A follower and its predecessor: the first plant step (or tick) with a negative gap.
    for i in range(setup.n):
        t_touch = None
        if contact_ns is not None and contact_ns[i] >= 0:
            t_touch = float(contact_ns[i] / NS)
        elif first_neg[i] >= 0:
            t_touch = float(t_ns[first_neg[i]] / NS)
        if t_touch is None:
            continue
        c = first.get((i, i + 1))
        if c is None:
            first[(i, i + 1)] = {"t": t_touch, "i": i, "j": i + 1}
        elif t_touch < c["t"]:
            c["t"] = t_touch
    cols = sorted(first.values(), key=lambda c: (c["t"], c["i"], c["j"]))
    chat = _chatter_ratio(m, du2, u_m2)
    sim_s = int(cnt[0]) * setup.period_ns / NS
    dur_ns = setup.n_ticks * setup.period_ns
    dos_out = []
    for link in setup.links:
        s = dos.summarize(link.schedule, 0, dur_ns) if link.schedule.n_windows else None
        a1 = dos.check_assumption1(link.schedule, sc.dos.n0, sc.dos.tau_d_s)
        a2 = dos.check_assumption2(link.schedule, sc.dos.T, sc.dos.kappa_s)
        tau = setup.lemma1_tau(link.vehicle)
        bound = dos.lemma1_bound_s(cav_a(tau), sc.dos.gamma1)
        if link.link == "command":
            lat, undetected = detection_latencies(link.schedule, t_ns, hold[:, link.vehicle - 1])
        else:  # a plant cannot see an attack on its outgoing state frames
            lat, undetected = [], 0
        dos_out.append(
            {
                "vehicle": link.vehicle,
                "link": link.link,
                **({"receiver": link.receiver} if link.receiver else {}),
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
        "diverged": diverged,
        "min_gap_m": _per_vehicle(gmin, 4),
        "rms_spacing_error_m": _per_vehicle(np.sqrt(sum_ep2 / m)),
        "max_abs_spacing_error_m": _per_vehicle(max_e[:, 0]),
        "max_abs_velocity_error_mps": _per_vehicle(max_e[:, 1]),
        "max_abs_accel_error_mps2": _per_vehicle(max_e[:, 2]),
        "chattering_index": _per_vehicle(chat, 4),
        "evaluation_window_s": [round(int(cnt[2]) / NS, 6), round(int(cnt[3]) / NS, 6)],
        "dos": dos_out,
        "sim_s": sim_s,
    }
    if wall_s is not None:
        out["wall_s"] = round(wall_s, 4)
        out["real_time_factor"] = round(sim_s / wall_s, 2) if wall_s > 0 else None
    return out
