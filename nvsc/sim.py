"""The deterministic in-process reference simulation (``nvsc simulate``).

Sampled-data closed loop: every control period the controller reads the states (ZOH
sensors), computes every follower's command, the DoS schedule drops the attacked ones, the
plant's deadline monitor decides what to apply, and the plants integrate ``n_sub`` RK4
steps with the applied input held. The same deadline logic runs in the bus plant nodes,
so a simulation and a bus run of a scenario are comparable.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controllers.nvsc import (
    NvscConfig,
    _predict_into,
    _tick,
    _weights_into,
    compress_rows,
    heard_view,
    sparse_neighbour_sums,
    sparse_rows,
    view_sums,
)
from nvsc.jit import njit
from nvsc.metrics import Stream, stream_tick, window_ns
from nvsc.setup import RunSetup
from nvsc.tick import ControllerTick, PlantTick, Sums
from plants import deadline
from plants.actuation import Actuation, Limits, actuate, radar_measure
from plants.deadline import DeadlineMonitor
from plants.disturbance import multisine
from plants.vehicle import rk4_advance
from transport import quant
from transport.quant import round_one


@dataclass(frozen=True)
class Divergence:
    """Where a run left physical bounds (it stops there).

    Attributes
    ----------
    t_s
        Time of the tick at which it was seen (s).
    vehicle
        Follower (1-based).
    reason
        What left its bound, with the value.
    """

    t_s: float
    vehicle: int
    reason: str

    def as_dict(self) -> dict[str, object]:
        """The ``diverged`` metric."""
        return {"t_s": round(self.t_s, 6), "vehicle": self.vehicle, "reason": self.reason}


@dataclass(frozen=True)
class SimResult:
    """Histories at the control ticks (index ``k`` is time ``t_ns[k]``).

    Shapes: ``K`` ticks, ``N`` followers. ``x[k]`` is the state sampled at ``t_ns[k]``;
    ``u_cmd[k]`` the command computed from it; ``u_applied[k]`` what the plant applied over
    ``[t_k, t_k+1)``; ``hold[k]`` its timeout flag; ``dropped[k]`` whether the command was
    blocked by the attack; ``predicted[k]`` whether the controller predicted the vehicle's
    own state (stale measurement); ``gap_min[k]`` the smallest gap to the predecessor over
    the plant steps of ``[t_k, t_k+1)``; ``contact_ns[i]`` the first plant step at which
    vehicle ``i`` touched its predecessor (-1: never). A run that diverged stops at the
    tick after which it was seen (``diverged``; ``K`` is then shorter than the setup's).
    The controller's internals (``e`` to ``f_true``) are ``None`` for a run made without
    them (``simulate(..., internals=False)``: what the metrics need, a third of the memory).
    """

    setup: RunSetup
    t_ns: NDArray[np.int64]
    x0: NDArray[np.float64]  # (K, 3)
    f0: NDArray[np.float64]  # (K,)
    x: NDArray[np.float64] | None  # (K, N, 3); None without histories (also u_cmd to frozen)
    u_cmd: NDArray[np.float64] | None  # (K, N)
    u_applied: NDArray[np.float64] | None  # (K, N)
    hold: NDArray[np.bool_]  # (K, N)
    dropped: NDArray[np.bool_]  # (K, N)
    frozen: NDArray[np.bool_] | None  # (K, N)
    e: NDArray[np.float64] | None  # (K, N, 3)
    eo: NDArray[np.float64] | None  # (K, N, 3)
    fhat: NDArray[np.float64] | None  # (K, N)
    uhat: NDArray[np.float64] | None  # (K, N, 3)
    u_d: NDArray[np.float64] | None  # (K, N, 3)
    eta_norm: NDArray[np.float64] | None  # (K, N) norm of the estimator weights
    f_true: NDArray[np.float64] | None  # (K, N) the unknown f_i at the samples, for the report
    wall_s: float
    predicted: NDArray[np.bool_] | None = None  # (K, N)
    gap_min: NDArray[np.float64] | None = None  # (K, N)
    contact_ns: NDArray[np.int64] | None = None  # (N,)
    diverged: Divergence | None = None
    kernel: bool = False  # every tick ran in one compiled call (:func:`_run_kernel`)
    #: The metrics taken tick by tick, for a run without histories (``x`` to ``frozen``
    #: and ``predicted``, ``gap_min`` are then ``None``: ``simulate(..., histories=False)``).
    stream: Stream | None = None


#: ``advance(x, u, t0_s) -> x`` integrates the plants over one control period.
Advance = Callable[[NDArray[np.float64], NDArray[np.float64], float], NDArray[np.float64]]


def divergence(
    setup: RunSetup,
    t_ns: int,
    x: NDArray[np.float64],
    u: NDArray[np.float64],
    gap_min: NDArray[np.float64] | None = None,
    first_vehicle: int = 1,
) -> Divergence | None:
    """The first bound a tick's outcome leaves, if any (``[metrics]`` bounds).

    Checked in this order over all vehicles: a non-finite value, a gap below minus the
    follower's length, the acceleration bound, the input bound.

    Parameters
    ----------
    setup
        The run.
    t_ns
        The tick's time (ns).
    x
        States at the end of the tick's period (n, 3).
    u
        Inputs applied over it (m/s^2) (n,).
    gap_min
        Smallest gap to the predecessor over its plant steps (m) (n,); ``None``: not known
        (a plant node sees only its own state), not checked.
    first_vehicle
        Follower number of the first row (a plant node's own number).
    """
    mc = setup.scenario.metrics
    gaps = _NO_GAPS if gap_min is None else np.ascontiguousarray(gap_min, dtype=np.float64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    u = np.ascontiguousarray(u, dtype=np.float64)
    lengths = setup.lengths[first_vehicle : first_vehicle + len(u)]
    code, i = _first_bound(x, u, gaps, lengths, mc.diverged_accel_mps2, mc.diverged_input_mps2)
    return _divergence(setup, t_ns, code, i, x, u, gaps, first_vehicle)


def _divergence(
    setup: RunSetup,
    t_ns: int,
    code: int,
    i: int,
    x: NDArray[np.float64],
    u: NDArray[np.float64],
    gaps: NDArray[np.float64],
    first_vehicle: int,
) -> Divergence | None:
    """The :class:`Divergence` of :func:`_first_bound`'s ``(code, row)``."""
    if code == 0:
        return None
    mc = setup.scenario.metrics
    msg = (
        "non-finite state or input",
        f"gap {gaps[i] if len(gaps) else 0.0:.3g} m below minus a car length",
        f"acceleration {x[i, 2]:.4g} m/s^2 beyond +-{mc.diverged_accel_mps2:g}",
        f"applied input {u[i]:.4g} m/s^2 beyond +-{mc.diverged_input_mps2:g}",
    )[code - 1]
    return Divergence(t_ns * 1e-9, first_vehicle + i, msg)


_NO_GAPS = np.zeros(0)


@njit(cache=True)
def _first_bound(x, u, gaps, lengths, a_max, u_max):  # pragma: no cover - jitted
    """``(code, row)`` of the first bound left: 1 non-finite, 2 gap, 3 acceleration,
    4 input; ``(0, -1)`` when none."""
    n = u.shape[0]
    has_gaps = gaps.shape[0] == n
    for i in range(n):
        if not (np.isfinite(x[i, 0]) and np.isfinite(x[i, 1]) and np.isfinite(x[i, 2])
                and np.isfinite(u[i]) and (not has_gaps or np.isfinite(gaps[i]))):  # fmt: skip
            return 1, i
    if has_gaps:
        for i in range(n):
            if gaps[i] < -lengths[i]:
                return 2, i
    for i in range(n):
        if abs(x[i, 2]) > a_max:
            return 3, i
    for i in range(n):
        if abs(u[i]) > u_max:
            return 4, i
    return 0, -1


@njit(cache=True)
def _step_gaps(lead, p_sub, lengths_ahead, gap_out, first_neg_out):  # pragma: no cover - jitted
    """Smallest gap of each follower to its predecessor over one period's plant steps, and
    the first step with a negative gap (-1: none).

    ``lead`` holds the leader's positions after each step (n_sub,), ``p_sub`` the
    followers' (n_sub, n), ``lengths_ahead`` the predecessors' lengths (n,).
    """
    n_sub, n = p_sub.shape
    for i in range(n):
        g_min = np.inf
        first = -1
        for j in range(n_sub):
            ahead = lead[j] if i == 0 else p_sub[j, i - 1]
            g = ahead - lengths_ahead[i] - p_sub[j, i]
            if g < g_min:
                g_min = g
            if g < 0.0 and first < 0:
                first = j
        gap_out[i] = g_min
        first_neg_out[i] = first


@njit(cache=True)
def _eta_norms(eta, out):  # pragma: no cover - jitted
    """The norm of each vehicle's estimator weights ``eta`` (n, 3, m), written to ``out``."""
    for i in range(eta.shape[0]):
        acc = 0.0
        for r in range(eta.shape[1]):
            for c in range(eta.shape[2]):
                acc += eta[i, r, c] * eta[i, r, c]
        out[i] = np.sqrt(acc)


def kernel_unsupported(setup: RunSetup) -> str | None:
    """Why ``setup`` runs tick by tick in Python rather than in the whole-run kernel
    (``None``: it runs in the kernel)."""
    if setup.state_blocked_for():
        return "state links attacked towards one controller (dos.links.N.receiver)"
    return None


@njit(cache=True)
def _run_kernel(
    t_ns, lx, lf0, lead_sub, x, attacked, ptr, cols, vals, delta, varrho, params, st,
    mon, action, substitute, dist, sub_t, plant, h, h_ns, lengths_ahead, lengths_own,
    a_max, u_max, act, radar, heard, q_state, q_cmd, q_app,
    xs, u_cmd, u_app, hold, frozen, predicted, es, eos, fhat, uhat, u_d, eta_norm,
    gap_min, contact_ns, acc, lengths_all, w0, w1, stream,
):  # pragma: no cover - jitted  # fmt: skip
    """The closed loop of :func:`simulate` for every tick in one call (Python out of the
    loop): the same tick functions in the same order, for the runs
    :func:`kernel_unsupported` admits. Returns ``(ticks run, bound code, row)`` of
    :func:`_first_bound` (code 0: ran to the end). With one row in ``xs`` (a run without
    histories) each tick's row is written over and taken into the metrics' stream ``acc``
    (:func:`nvsc.metrics.stream_tick`) over the window ``[w0, w1]``."""
    n = x.shape[0]
    n_sub = sub_t.shape[0]
    deadline_ns, last_rx, u_last, last_seq, timed_out, since = mon
    no_rev, tau, k_drag, k_mech, f_roll, gp, gr = plant
    use_dist, amp, omega, phase, namp, nomega, nphase = dist
    # The plants' limits and fallback (PlantTick.actuate): on, its arguments, its state.
    act_on, act_tau, act_period_s, act_limits, act_fallback, act_st = act
    radar_on, line, filled, noise, latency, range_m, gap_noise, rate_noise = radar
    act_started = False
    gap_t = np.empty(n)
    rate_t = np.empty(n)
    gap_m = np.zeros(n)
    rate_m = np.zeros(n)
    seen = np.zeros(n, np.bool_)
    # State links attacked (what the controllers hear of the plants: the tick loop's
    # x_seen, hold_seen, seq_seen, u_prev_seen, and the stale-measurement rule's view).
    # (bus.quantise: what the controllers hear is rounded as the DBC rounds, the leader's
    # states and f_0 in lx_c and lf0_c)
    st_on, src, stale_rule, horizon, stale_periods, period_s, alpha = heard[:7]
    quantise, lx_c, lf0_c, x_seen0, lead_tick, n_ring = heard[7:]
    s_lo, s_hi, s_step = q_state
    x_seen = x_seen0.copy()
    hold_seen = np.zeros(n, np.bool_)
    seq_seen = np.full(n, -1, np.int64)
    u_prev_seen = np.zeros(n)
    # Each plant's broadcast of the last n_ring ticks, as sent (a late pair is used when
    # it comes: src names its tick).
    ring_x = np.empty((n_ring, n, 3))
    ring_hold = np.zeros((n_ring, n), np.bool_)
    ring_seq = np.empty((n_ring, n), np.int64)
    ring_u = np.empty((n_ring, n))
    heard_tick = np.zeros(n + 1, np.int64)
    age = np.zeros(n + 1, np.int64)
    x_view = np.empty((n + 1, 3))
    keep = np.ones(n + 1, np.bool_)
    w_view = np.empty(alpha.shape)
    ptr_v = np.empty(n + 1, np.int64)  # the re-normalised weights' compressed rows
    cols_v = np.empty(alpha.size, np.int64)
    vals_v = np.empty(alpha.size)
    e_all = np.zeros((n + 1, 3))
    nbr_e = np.empty((n, 3))
    nbr_eb = np.empty((n, 3))
    fresh = np.ones(n, np.bool_)
    own_age = np.zeros(n, np.int64)
    u_prev = np.zeros(n)
    received = np.empty(n, np.bool_)
    seqs = np.empty(n, np.int64)
    w = np.zeros((n_sub, n))
    tt = np.empty(n_sub)
    p_sub = np.empty((n_sub, n))
    first_neg = np.empty(n, np.int64)
    st_frozen = st[2]
    st_eta = st[1]
    for k in range(t_ns.shape[0]):
        x0 = lx_c[k]
        kr = 0 if stream else k
        if not st_on:
            for i in range(n):
                for r in range(3):
                    e_all[i + 1, r] = x[i, r] - x0[r] - delta[i, r]
            sparse_neighbour_sums(ptr, cols, vals, e_all, varrho, nbr_e, nbr_eb)
            x_in, hold_in, seq_in, u_in = x, timed_out, last_seq, u_prev
            x_lead = x0
        else:
            # The leader's broadcast as heard (lx_c, lf0_c: the last one, if it was attacked).
            heard_tick[0] = lead_tick[k]
            age[0] = k - heard_tick[0]
            stale = age[0] != 0
            slot = k % n_ring
            for i in range(n):
                for r in range(3):
                    ring_x[slot, i, r] = (round_one(x[i, r], s_lo[r], s_hi[r], s_step[r])
                                          if quantise else x[i, r])  # fmt: skip
                ring_hold[slot, i] = timed_out[i]
                ring_seq[slot, i] = last_seq[i]
                ring_u[slot, i] = (round_one(u_prev[i], q_app[0][0], q_app[1][0], q_app[2][0])
                                   if quantise else u_prev[i])  # fmt: skip
                j = src[k, i]
                if j >= 0:
                    sj = j % n_ring
                    for r in range(3):
                        x_seen[i, r] = ring_x[sj, i, r]
                    hold_seen[i] = ring_hold[sj, i]
                    seq_seen[i] = ring_seq[sj, i]
                    u_prev_seen[i] = ring_u[sj, i]
                    heard_tick[i + 1] = j
                age[i + 1] = k - heard_tick[i + 1]
                stale = stale or age[i + 1] != 0
            for r in range(3):
                x_view[0, r] = x0[r]
            for i in range(n):
                for r in range(3):
                    x_view[i + 1, r] = x_seen[i, r]
                fresh[i] = True
                own_age[i] = age[i + 1]
            reweighted = False
            if stale and stale_rule:  # heard_view (ControllerTick.sums with stale states)
                _predict_into(age, period_s, horizon, x_view)
                for j in range(n + 1):
                    keep[j] = age[j] <= horizon
                    reweighted = reweighted or (j > 0 and not keep[j])
                if reweighted:
                    _weights_into(alpha, keep, w_view)
                    compress_rows(w_view, ptr_v, cols_v, vals_v)
                for i in range(n):
                    fresh[i] = age[i + 1] < stale_periods
            for i in range(n):
                for r in range(3):
                    e_all[i + 1, r] = x_view[i + 1, r] - x_view[0, r] - delta[i, r]
            if reweighted:
                sparse_neighbour_sums(ptr_v, cols_v, vals_v, e_all, varrho, nbr_e, nbr_eb)
            else:  # the graph's own rows (all kept: its weights unchanged)
                sparse_neighbour_sums(ptr, cols, vals, e_all, varrho, nbr_e, nbr_eb)
            x_in, hold_in, seq_in, u_in = x_seen, hold_seen, seq_seen, u_prev_seen
            # The leader's state used: as heard, dead-reckoned by the rule if it is stale
            # (ControllerTick.sums: the view's first row).
            x_lead = x_view[0]
        xs[kr] = x
        ki = k if es.shape[0] > 1 else 0  # one row: the run keeps no internals
        _tick(x_in, x_lead, lf0_c[k], nbr_e, nbr_eb, hold_in, seq_in, u_in, k, k > 0, fresh,
              own_age, params, st, u_cmd[kr], es[ki], eos[ki], fhat[ki], uhat[ki], u_d[ki],
              predicted[kr])  # fmt: skip
        if quantise:  # the command as its frame carries it (ControllerTick.step)
            for i in range(n):
                u_cmd[kr, i] = round_one(u_cmd[kr, i], q_cmd[0][0], q_cmd[1][0], q_cmd[2][0])
        x0 = lx[k]  # (the true leader for the range sensor and the metrics)
        for i in range(n):
            received[i] = not attacked[k, i]
            seqs[i] = k
        deadline.update(t_ns[k], received, u_cmd[kr], seqs, deadline_ns, action, substitute,
                        last_rx, u_last, last_seq, timed_out, since, u_app[kr])  # fmt: skip
        if act_on:
            # The range sensor's truth: the vehicle ahead (the leader for the first) now.
            for i in range(n):
                ahead = x0 if i == 0 else x[i - 1]
                gap_t[i] = ahead[0] - lengths_ahead[i] - x[i, 0]
                rate_t[i] = ahead[1] - x[i, 1]
            if radar_on:
                filled = radar_measure(k, gap_t, rate_t, line, filled, noise, latency, range_m,
                                       gap_noise, rate_noise, gap_m, rate_m, seen)  # fmt: skip
            actuate(u_app[kr], timed_out, x, gap_m, rate_m, seen, act_tau, act_period_s,
                    act_limits, act_fallback, act_st, act_started, u_app[kr])  # fmt: skip
            act_started = True
        for i in range(n):
            hold[k, i] = timed_out[i]
            frozen[kr, i] = st_frozen[i] or predicted[kr, i]
        if es.shape[0] > 1:  # kept only with the internals
            _eta_norms(st_eta, eta_norm[k])
        if use_dist:
            for j in range(n_sub):
                tt[j] = t_ns[k] * 1e-9 + sub_t[j]
            w = multisine(tt, amp, omega, phase, namp, nomega, nphase)
        rk4_advance(x, p_sub, no_rev, u_app[kr], w, h, tau, k_drag, k_mech, f_roll, gp, gr)
        _step_gaps(lead_sub[k], p_sub, lengths_ahead, gap_min[kr], first_neg)
        for i in range(n):
            if first_neg[i] >= 0 and contact_ns[i] < 0:
                contact_ns[i] = t_ns[k] + (first_neg[i] + 1) * h_ns
            u_prev[i] = u_app[kr, i]
        if stream:
            stream_tick(acc, k, t_ns[k], x0, xs[0], delta, lengths_all, u_cmd[0], gap_min[0],
                        w0, w1)  # fmt: skip
        code, row = _first_bound(x, u_app[kr], gap_min[kr], lengths_own, a_max, u_max)
        if code != 0:
            return k + 1, code, row
    return t_ns.shape[0], 0, -1


def simulate(
    setup: RunSetup,
    advance: Advance | None = None,
    kernel: bool | None = None,
    internals: bool = True,
    histories: bool = True,
) -> SimResult:
    """Run the closed loop of ``setup`` over its whole duration, or until it diverges.

    Parameters
    ----------
    setup
        From :func:`nvsc.setup.build_setup`.
    advance
        Replaces the fixed-step RK4 plant integration over each control period (the
        benchmark passes scipy's ``solve_ivp`` here); ``None`` for the default. Gaps are
        then checked at the control ticks only.
    kernel
        Run every tick in one compiled call (:func:`_run_kernel`); ``None``: wherever
        :func:`kernel_unsupported` allows it; ``False``: tick by tick from Python (the same
        tick functions: the results are equal bit for bit); ``True`` where it is not
        supported is a ValueError.
    internals
        Keep the histories of the controller's internals (errors, observer, estimator),
        which a log and ``nvsc check`` need; without them a run keeps what its metrics use.
    histories
        Keep the states' and inputs' histories; without them (a sweep's runs) the metrics
        are taken tick by tick (:attr:`SimResult.stream`) and only the timeout flags are
        kept (the detection latencies), so memory does not grow with the platoon times the
        run's length. Implies ``internals=False``. A run that ended before its evaluation
        window held two ticks (it ran away) is run again with its histories, which the
        metrics of a run cut short need.
    """
    if not histories:
        internals = False
    n, k_ticks, n_sub = setup.n, setup.n_ticks, setup.n_sub
    pc = setup.scenario.plant
    core = ControllerTick(setup, range(1, n + 1), quantise=setup.scenario.bus.quantise)
    plant = PlantTick(setup, range(n))
    attacked = setup.command_attacked()
    if any(f.cfg.simulated and f.link == "command" for f in setup.faults):
        from nvsc.runtime.faults import commands_delayed_past_the_wait

        attacked = attacked | commands_delayed_past_the_wait(setup)
    # The tick of each plant's broadcast the controllers take as its newest (-1: none new).
    src = setup.state_heard()
    ticks = np.arange(k_ticks, dtype=np.int64)
    # ... and of what a controller hears on a V2V link attacked apart: (receiver, vehicle).
    src_for = setup.state_heard_for()
    every = np.column_stack([src, *src_for.values()])
    n_ring = 1 + int(np.where(every >= 0, ticks[:, None] - every, 0).max(initial=0))
    any_blocked = bool((src != ticks[:, None]).any()) or bool(src_for)
    quantise = setup.scenario.bus.quantise
    monitor = DeadlineMonitor.start(
        n, 0, pc.deadline_periods * setup.period_ns, pc.timeout_action, pc.substitute_value_mps2
    )
    lx_full = setup.leader.x
    lx = lx_full[::n_sub][:k_ticks]
    lf0 = setup.leader.f0[::n_sub][:k_ticks]
    lx_seen, lf0_seen = lx, lf0
    if quantise:
        lx_seen = quant.state(lx)
        lf0_seen = np.array([quant.f0(v) for v in lf0])
    lead_blocked = setup.leader_blocked()[:k_ticks]
    # The tick of the leader's broadcast each controller tick uses (0 before any was heard).
    lead_tick = np.arange(k_ticks, dtype=np.int64)
    if lead_blocked.any():
        lx_seen, lf0_seen, lead_tick = leader_heard(lx_seen, lf0_seen, lead_blocked)
        any_blocked = True

    t_ns = setup.tick_ns
    k_h = k_ticks if histories else 1  # without histories, one row written over and over
    xs = np.empty((k_h, n, 3))
    u_cmd = np.empty((k_h, n))
    u_app = np.empty((k_h, n))
    hold = np.empty((k_ticks, n), np.bool_)
    frozen = np.empty((k_h, n), np.bool_)
    predicted = np.zeros((k_h, n), np.bool_)
    k_in = k_ticks if internals else 1  # without internals, one row written over and over
    es = np.empty((k_in, n, 3))
    eos = np.empty((k_in, n, 3))
    fhat = np.empty((k_in, n))
    uhat = np.empty((k_in, n, 3))
    u_d = np.empty((k_in, n, 3))
    eta_norm = np.empty((k_in, n))
    gap_min = np.empty((k_h, n))
    contact_ns = np.full(n, -1, np.int64)
    # (A run with its histories passes the kernel an empty stream: it reduces them after.)
    stream = Stream.start(n if not histories else 0, window_ns(setup))

    x = setup.x_init.copy()
    x_seen = quant.state(x) if quantise else x.copy()
    state = core.initial_state(x_seen)
    u_prev = np.zeros(n)
    # What the controllers last heard from each plant (differs only under a state attack),
    # leader first in the tick record.
    hold_seen = np.zeros(n, np.bool_)
    seq_seen = np.full(n, -1, np.int64)
    u_prev_seen = np.zeros(n)
    heard_tick = np.zeros(n + 1, np.int64)
    x_heard = np.zeros((n + 1, 3))
    x_heard[1:] = x_seen
    one_receiver = _OneReceiverLinks.start(setup, src_for, x_heard) if src_for else None
    p_sub = np.empty((n_sub, n))
    first_neg = np.empty(n, np.int64)
    lengths_ahead = np.ascontiguousarray(setup.lengths[:-1])
    # The leader's positions after each plant step of each period, (K, n_sub).
    lead_sub = np.empty((k_ticks, n_sub))
    steps = lx_full[1:, 0]
    lead_sub.reshape(-1)[: len(steps)] = steps[: k_ticks * n_sub]
    lead_sub.reshape(-1)[len(steps) :] = lx_full[-1, 0]
    div: Divergence | None = None
    k_end = k_ticks
    why_not = "a custom integrator (advance)" if advance is not None else kernel_unsupported(setup)
    if kernel and why_not is not None:
        raise ValueError(f"the whole-run kernel does not run {why_not}")
    use_kernel = why_not is None and kernel is not False
    wall0 = time.perf_counter()
    if use_kernel:
        mc = setup.scenario.metrics
        dist = setup.disturbance
        z = np.zeros((n, 1))
        dist_args = (
            (True, dist.amplitude, float(dist.omega), dist.phase, dist.noise_amp,
             dist.noise_omega, dist.noise_phase)
            if dist is not None
            else (False, np.zeros(n), 0.0, np.zeros(n), z, z, z)
        )  # fmt: skip
        pl = setup.platoon
        k_end, code, row = _run_kernel(
            t_ns, np.ascontiguousarray(lx), np.ascontiguousarray(lf0), lead_sub, x,
            np.ascontiguousarray(attacked), *sparse_rows(core.alpha_rows), setup.delta,
            float(core.varrho), core.ctrl.params, state.arrays(),
            (int(monitor.deadline_ns), monitor.last_rx_ns, monitor.u_last, monitor.last_seq,
             monitor.timed_out, monitor.timeout_since_ns),
            deadline.ACTIONS.index(monitor.action), float(monitor.substitute), dist_args,
            plant.sub_t, (bool(pl.no_reverse), pl.tau, pl.k_drag, pl.k_mech, pl.f_roll,
                          pl.road.positions_m, pl.road.grades_rad),
            float(plant.h_s), int(setup.h_ns), lengths_ahead,
            np.ascontiguousarray(setup.lengths[1 : n + 1]),
            float(mc.diverged_accel_mps2), float(mc.diverged_input_mps2),
            _act_args(plant, n), _radar_args(plant, n),
            _heard_args(setup, core, src, n_ring, x_seen, lx_seen, lf0_seen, lead_tick,
                        any_blocked),
            quant.STATE_Q, quant.COMMAND_Q, quant.APPLIED_Q, xs,
            u_cmd, u_app, hold, frozen, predicted, es, eos, fhat, uhat, u_d, eta_norm, gap_min,
            contact_ns, stream.arrays, setup.lengths, *stream.window_ns, not histories,
        )  # fmt: skip
        if code:
            last = k_end - 1 if histories else 0
            div = _divergence(setup, int(t_ns[k_end - 1]), code, row, x, u_app[last],
                              gap_min[last], 1)  # fmt: skip
    else:
        ring = _Broadcasts.start(n_ring, n)
        for k in range(k_ticks):
            x0 = lx_seen[k]
            if any_blocked or quantise:
                heard = src[k] >= 0 if any_blocked else slice(None)
                ring.put(k, quant.state(x) if quantise else x, monitor.timed_out,
                         monitor.last_seq, quant.applied(u_prev) if quantise else u_prev)  # fmt: skip
                ring.take(src[k] if any_blocked else k, heard, x_seen, hold_seen, seq_seen,
                          u_prev_seen)  # fmt: skip
                inp = (x_seen, hold_seen, seq_seen, u_prev_seen)
            else:  # the controllers hear exactly the plants: no copies in the common case
                inp = (x, monitor.timed_out, monitor.last_seq, u_prev)
            x_heard[0] = x0
            x_heard[1:] = inp[0]
            age = None
            if any_blocked:
                heard_tick[1:][heard] = src[k][heard]
                heard_tick[0] = lead_tick[k]
                age = k - heard_tick
            sums = core.sums(x_heard, age)
            if one_receiver is not None:
                inp, sums = one_receiver.apply(k, heard_tick, x_heard, inp, sums, ring)
            u_sent, out = core.step(state, k, inp[0], lf0_seen[k], sums, inp[1], inp[2], inp[3])
            applied = monitor.update(int(t_ns[k]), ~attacked[k], u_sent, k)
            if plant.act is not None:
                ahead = np.concatenate([lx[k : k + 1], x[:-1]])
                applied = plant.actuate(k, applied, monitor.timed_out, x, ahead)
            kr = k if histories else 0
            xs[kr] = x
            u_cmd[kr] = u_sent
            u_app[kr] = applied
            hold[k] = monitor.timed_out
            frozen[kr] = out.frozen
            predicted[kr] = out.predicted
            ki = k if internals else 0
            es[ki] = out.e
            eos[ki] = out.eo
            fhat[ki] = out.fhat
            uhat[ki] = out.uhat
            u_d[ki] = out.u_d
            if internals:
                _eta_norms(state.eta, eta_norm[k])
            if advance is None:
                x = plant.advance(x, applied, int(t_ns[k]), p_sub)
                # The plant steps of (t_k, t_k+1]; t_k itself closed the period before.
                _step_gaps(lead_sub[k], p_sub, lengths_ahead, gap_min[kr], first_neg)
            else:
                x = advance(x, applied, t_ns[k] * 1e-9)
                _step_gaps(lead_sub[k, -1:], x[None, :, 0], lengths_ahead, gap_min[kr], first_neg)
            touch = (first_neg >= 0) & (contact_ns < 0)
            if touch.any():
                contact_ns[touch] = t_ns[k] + (first_neg[touch] + 1) * setup.h_ns
            u_prev = applied
            if not histories:
                stream_tick(stream.arrays, k, t_ns[k], lx[k], xs[0], setup.delta, setup.lengths,
                            u_cmd[0], gap_min[0], *stream.window_ns)  # fmt: skip
            div = divergence(setup, int(t_ns[k]), x, applied, gap_min[kr])
            if div is not None:
                k_end = k + 1
                break
    wall = time.perf_counter() - wall0
    cut = slice(0, k_end)
    if not histories:
        if stream.window_ticks < 2:  # it ran away before its window: the metrics need it all
            return simulate(setup, advance, kernel, internals=False)
        return SimResult(
            setup=setup, t_ns=t_ns[cut], x0=lx[cut], f0=lf0[cut], x=None, u_cmd=None,
            u_applied=None, hold=hold[cut], dropped=attacked[cut], frozen=None, e=None, eo=None,
            fhat=None, uhat=None, u_d=None, eta_norm=None, f_true=None, wall_s=wall,
            contact_ns=contact_ns, diverged=div, kernel=use_kernel, stream=stream,
        )  # fmt: skip
    xs_c = xs[cut]
    # The gap at t = 0, which no period's plant steps cover.
    if k_end and n:
        g0 = np.concatenate([lx[:1, 0], xs[0, :-1, 0]]) - lengths_ahead - xs[0, :, 0]
        gap_min[0] = np.minimum(gap_min[0], g0)
    f_true = setup.platoon.nonlinearity(xs_c) if internals else None
    return SimResult(
        setup=setup,
        t_ns=t_ns[cut],
        x0=lx[cut],
        f0=lf0[cut],
        x=xs_c,
        u_cmd=u_cmd[cut],
        u_applied=u_app[cut],
        hold=hold[cut],
        dropped=attacked[cut],
        frozen=frozen[cut],
        e=es[cut] if internals else None,
        eo=eos[cut] if internals else None,
        fhat=fhat[cut] if internals else None,
        uhat=uhat[cut] if internals else None,
        u_d=u_d[cut] if internals else None,
        eta_norm=eta_norm[cut] if internals else None,
        f_true=f_true,
        wall_s=wall,
        predicted=predicted[cut],
        gap_min=gap_min[cut],
        contact_ns=contact_ns,
        diverged=div,
        kernel=use_kernel,
    )


def _heard_args(setup: RunSetup, core: ControllerTick, src: NDArray[np.int64], n_ring: int,
                x_seen: NDArray[np.float64], lx_seen: NDArray[np.float64],
                lf0_seen: NDArray[np.float64], lead_tick: NDArray[np.int64],
                attacked: bool) -> tuple:  # fmt: skip
    """The kernel's ``heard``: whether the controllers hear other than the plants' states
    (state links or the leader's broadcast attacked or delayed, or ``bus.quantise``), the
    tick of each plant's broadcast each tick takes as its newest (K, n; -1: none new,
    :meth:`nvsc.setup.RunSetup.state_heard`), the stale-measurement rule's numbers
    (heard_view's), ``bus.quantise``, the leader's states and ``f_0`` as heard, the plants'
    first states as heard, the tick of the leader's broadcast each tick uses
    (:func:`leader_heard`), and how many ticks of broadcasts to keep (the largest lag + 1)."""
    cfg = core.cfg
    period_s = setup.period_ns * 1e-9
    horizon = max(1, round(cfg.neighbour_timeout_s / period_s))
    q = bool(setup.scenario.bus.quantise)
    return (attacked or q, np.ascontiguousarray(src, np.int64), bool(cfg.stale_rule),
            horizon, int(cfg.stale_state_periods), period_s,
            np.ascontiguousarray(core.alpha_rows), q, np.ascontiguousarray(lx_seen),
            np.ascontiguousarray(lf0_seen, np.float64), np.ascontiguousarray(x_seen),
            np.ascontiguousarray(lead_tick, np.int64), int(n_ring))  # fmt: skip


def leader_heard(
    lx: NDArray[np.float64], lf0: NDArray[np.float64], blocked: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """What the controllers hear of the leader when its broadcast is attacked.

    A bus controller keeps the last ``LeaderState`` and ``LeaderRef`` it heard; before the
    first it has the scenario's initial state and ``f_0 = 0``, counted as of tick 0.

    Parameters
    ----------
    lx, lf0
        The leader's state (m, m/s, m/s^2) and ``f_0`` (m/s^3) as sent each tick, ``(K, 3)``
        and ``(K,)``.
    blocked
        Whether each tick's broadcast is dropped, ``(K,)``.

    Returns
    -------
    x, f0, tick
        The state and ``f_0`` each tick uses, and the tick they are of (for their age).
    """
    k_all = len(blocked)
    heard = np.nonzero(~blocked)[0]
    # The newest tick heard at or before each k (-1: none yet).
    idx = np.searchsorted(heard, np.arange(k_all), side="right") - 1
    last = np.where(idx >= 0, heard[np.maximum(idx, 0)] if len(heard) else 0, -1)
    tick = np.maximum(last, 0).astype(np.int64)
    x = lx[tick].copy()
    f0 = np.where(last >= 0, lf0[tick], 0.0)
    return x, f0, tick


def _act_args(plant: PlantTick, n: int) -> tuple[Any, ...]:
    """The kernel's ``act``: whether the plants have limits or a fallback, and
    :func:`plants.actuation.actuate`'s arguments (its state updated in place by the run)."""
    act = plant.act
    if act is None:
        z = np.zeros(n)
        off = Actuation.start(z, 1.0, Limits(), None)
        return (False, z, 1.0, off.limit_args(), off.fallback_args(), off.arrays())
    return (True, act.tau, act.period_s, act.limit_args(), act.fallback_args(), act.arrays())


def _radar_args(plant: PlantTick, n: int) -> tuple[Any, ...]:
    """The kernel's ``radar``: whether there is one, and :func:`plants.actuation.radar_measure`'s
    arguments."""
    r = plant.radar
    if r is None:
        return (False, np.zeros((1, n, 2)), 0, np.zeros((1, n, 2)), 0, 0.0, 0.0, 0.0)
    c = r.cfg
    return (True, r.line, r.filled, np.ascontiguousarray(r.noise), c.latency_periods,
            float(c.range_m), float(c.gap_noise_m), float(c.rate_noise_mps))  # fmt: skip


@dataclass
class _Broadcasts:
    """The plants' broadcasts of the last ticks as sent (state, hold, last sequence, applied
    input), so that a late pair is used when it comes (the kernel's ring)."""

    x: NDArray[np.float64]
    hold: NDArray[np.bool_]
    seq: NDArray[np.int64]
    u: NDArray[np.float64]

    @classmethod
    def start(cls, ticks: int, n: int) -> _Broadcasts:
        return cls(np.empty((ticks, n, 3)), np.zeros((ticks, n), np.bool_),
                   np.empty((ticks, n), np.int64), np.empty((ticks, n)))  # fmt: skip

    def put(self, k: int, x: NDArray[np.float64], hold: NDArray[np.bool_],
            seq: NDArray[np.int64], u: NDArray[np.float64]) -> None:  # fmt: skip
        """Tick ``k``'s broadcasts."""
        s = k % len(self.x)
        self.x[s], self.hold[s], self.seq[s], self.u[s] = x, hold, seq, u

    def take(self, src: NDArray[np.int64] | int, heard: Any, x: NDArray[np.float64],
             hold: NDArray[np.bool_], seq: NDArray[np.int64], u: NDArray[np.float64]) -> None:  # fmt: skip
        """Write the broadcasts of ticks ``src`` (per plant) into the ``heard`` rows of the
        controllers' view."""
        s = np.asarray(src) % len(self.x)
        cols = np.arange(self.x.shape[1])
        x[heard], hold[heard] = self.x[s, cols][heard], self.hold[s, cols][heard]
        seq[heard], u[heard] = self.seq[s, cols][heard], self.u[s, cols][heard]


@dataclass
class _OneReceiverLinks:
    """State links attacked towards one controller alone (``dos.links.N.receiver``): what
    that controller last heard of the attacked vehicle, and its own view of the platoon.

    Keys are ``(receiver, vehicle)``, 1-based; ``status`` only for a controller's own vehicle.
    """

    src: dict[tuple[int, int], NDArray[np.int64]]
    cfg: NvscConfig
    alpha_rows: NDArray[np.float64]
    delta: NDArray[np.float64]
    varrho: float
    period_s: float
    tick: dict[tuple[int, int], int]
    x: dict[tuple[int, int], NDArray[np.float64]]
    status: dict[tuple[int, int], tuple[bool, int, float]]

    @classmethod
    def start(
        cls,
        setup: RunSetup,
        src: dict[tuple[int, int], NDArray[np.int64]],
        x_heard: NDArray[np.float64],
    ) -> _OneReceiverLinks:
        """The links ``src`` (:meth:`RunSetup.state_heard_for`: the tick of the vehicle's
        pair the receiver takes as its newest each tick) before the first tick (every state
        known from the start)."""
        return cls(
            src, setup.design.config, np.ascontiguousarray(setup.topology.alpha[1:]),
            setup.delta, setup.design.config.varrho, setup.period_ns * 1e-9,
            dict.fromkeys(src, 0), {key: x_heard[key[1]].copy() for key in src},
            {key: (False, -1, 0.0) for key in src if key[0] == key[1]},
        )  # fmt: skip

    def apply(
        self,
        k: int,
        heard_tick: NDArray[np.int64],
        x_heard: NDArray[np.float64],
        inp: tuple[NDArray[Any], ...],
        sums: Sums,
        ring: _Broadcasts,
    ) -> tuple[tuple[NDArray[Any], ...], Sums]:
        """The controller inputs ``inp`` and the sums of the broadcast view, with the rows of
        the controllers that hear a vehicle apart replaced (the broadcasts in ``ring``)."""
        nbr_e, nbr_ebar, own_fresh, own_age = (
            np.array(a, copy=True) for a in (sums.nbr_e, sums.nbr_ebar, sums.own_fresh, sums.own_age)
        )  # fmt: skip
        x_in, hold_in, seq_in, u_in = (np.array(a, copy=True) for a in inp)
        rows: dict[int, list[tuple[int, int]]] = {}
        n_ring = len(ring.x)
        for (r, v), src in self.src.items():
            j = int(src[k])
            if j >= 0:  # a newer pair: the one of tick j, as its plant sent it
                s, c = j % n_ring, v - 1
                self.tick[(r, v)] = j
                self.x[(r, v)] = ring.x[s, c].copy()
                if r == v:
                    self.status[(r, v)] = (bool(ring.hold[s, c]), int(ring.seq[s, c]),
                                           float(ring.u[s, c]))  # fmt: skip
            rows.setdefault(r, []).append((r, v))
        for r, keys in rows.items():
            xh = x_heard.copy()
            age = k - heard_tick
            for key in keys:
                v = key[1]
                xh[v] = self.x[key]
                age[v] = k - self.tick[key]
                if r == v:
                    x_in[r - 1] = self.x[key]
                    hold_in[r - 1], seq_in[r - 1], u_in[r - 1] = self.status[key]
            row = self.alpha_rows[r - 1 : r]
            view = heard_view(self.cfg, row, np.array([r]), xh, age, self.period_s)
            ne, neb = view_sums(view, self.delta, self.varrho)
            nbr_e[r - 1], nbr_ebar[r - 1] = ne[0], neb[0]
            own_fresh[r - 1] = view.own_fresh[0]
            own_age[r - 1] = view.own_age[0]
        return (x_in, hold_in, seq_in, u_in), Sums(nbr_e, nbr_ebar, own_fresh, own_age, sums.x0)
