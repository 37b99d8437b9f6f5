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

import numpy as np
from numpy.typing import NDArray

from controllers.nvsc import NvscController, TickInputs, neighbour_sums
from nvsc.errors import SimulationError
from nvsc.setup import RunSetup
from plants.deadline import DeadlineMonitor
from transport import quant


@dataclass(frozen=True)
class SimResult:
    """Histories at the control ticks (index ``k`` is time ``t_ns[k]``).

    Shapes: ``K`` ticks, ``N`` followers. ``x[k]`` is the state sampled at ``t_ns[k]``;
    ``u_cmd[k]`` the command computed from it; ``u_applied[k]`` what the plant applied over
    ``[t_k, t_k+1)``; ``hold[k]`` its timeout flag; ``dropped[k]`` whether the command was
    blocked by the attack.
    """

    setup: RunSetup
    t_ns: NDArray[np.int64]
    x0: NDArray[np.float64]  # (K, 3)
    f0: NDArray[np.float64]  # (K,)
    x: NDArray[np.float64]  # (K, N, 3)
    u_cmd: NDArray[np.float64]  # (K, N)
    u_applied: NDArray[np.float64]  # (K, N)
    hold: NDArray[np.bool_]  # (K, N)
    dropped: NDArray[np.bool_]  # (K, N)
    frozen: NDArray[np.bool_]  # (K, N)
    e: NDArray[np.float64]  # (K, N, 3)
    eo: NDArray[np.float64]  # (K, N, 3)
    fhat: NDArray[np.float64]  # (K, N)
    uhat: NDArray[np.float64]  # (K, N, 3)
    u_d: NDArray[np.float64]  # (K, N, 3)
    eta_norm: NDArray[np.float64]  # (K, N) norm of the estimator weights
    f_true: NDArray[np.float64]  # (K, N) the unknown f_i at the samples, for the report
    wall_s: float


#: ``advance(x, u, t0_s) -> x`` integrates the plants over one control period.
Advance = Callable[[NDArray[np.float64], NDArray[np.float64], float], NDArray[np.float64]]


def simulate(setup: RunSetup, advance: Advance | None = None) -> SimResult:
    """Run the closed loop of ``setup`` over its whole duration.

    Parameters
    ----------
    setup
        From :func:`nvsc.setup.build_setup`.
    advance
        Replaces the fixed-step RK4 plant integration over each control period (the
        benchmark passes scipy's ``solve_ivp`` here); ``None`` for the default.
    """
    n, k_ticks, n_sub = setup.n, setup.n_ticks, setup.n_sub
    h = setup.h_ns * 1e-9
    period = setup.period_ns * 1e-9
    pc = setup.scenario.plant
    ctrl = NvscController(setup.design, period, ring=pc.deadline_periods + 8)
    varrho = setup.design.config.varrho
    alpha_rows = np.ascontiguousarray(setup.topology.alpha[1:])
    delta = setup.delta
    attacked = setup.command_attacked()
    blocked = setup.state_blocked()
    any_blocked = bool(blocked.any())
    quantise = setup.scenario.bus.quantise
    monitor = DeadlineMonitor.start(
        n, 0, pc.deadline_periods * setup.period_ns, pc.timeout_action, pc.substitute_value_mps2
    )
    lx = setup.leader.x[::n_sub][:k_ticks]
    lf0 = setup.leader.f0[::n_sub][:k_ticks]
    lx_seen, lf0_seen = lx, lf0
    if quantise:
        lx_seen = quant.state(lx)
        lf0_seen = np.array([quant.f0(v) for v in lf0])

    t_ns = setup.tick_ns
    xs = np.empty((k_ticks, n, 3))
    u_cmd = np.empty((k_ticks, n))
    u_app = np.empty((k_ticks, n))
    hold = np.empty((k_ticks, n), np.bool_)
    frozen = np.empty((k_ticks, n), np.bool_)
    es = np.empty((k_ticks, n, 3))
    eos = np.empty((k_ticks, n, 3))
    fhat = np.empty((k_ticks, n))
    uhat = np.empty((k_ticks, n, 3))
    u_d = np.empty((k_ticks, n, 3))
    eta_norm = np.empty((k_ticks, n))

    x = setup.x_init.copy()
    x_seen = quant.state(x) if quantise else x.copy()
    state = ctrl.initial_state(x_seen)
    e_all = np.zeros((n + 1, 3))
    u_prev = np.zeros(n)
    # What the controllers last heard from each plant (differs only under a state attack).
    hold_seen = np.zeros(n, np.bool_)
    seq_seen = np.full(n, -1, np.int64)
    u_prev_seen = np.zeros(n)
    sub_t = np.arange(n_sub) * h
    dist = setup.disturbance
    zeros_w = np.zeros((n_sub, n))
    wall0 = time.perf_counter()
    for k in range(k_ticks):
        x0 = lx_seen[k]
        if any_blocked or quantise:
            heard = ~blocked[k] if any_blocked else slice(None)
            x_seen[heard] = quant.state(x[heard]) if quantise else x[heard]
            hold_seen[heard] = monitor.timed_out[heard]
            seq_seen[heard] = monitor.last_seq[heard]
            u_prev_seen[heard] = quant.applied(u_prev[heard]) if quantise else u_prev[heard]
            inp = (x_seen, hold_seen, seq_seen, u_prev_seen)
        else:  # the controllers hear exactly the plants: no copies in the common case
            inp = (x, monitor.timed_out, monitor.last_seq, u_prev)
        e_all[1:] = inp[0] - x0 - delta
        nbr_e, nbr_ebar = neighbour_sums(alpha_rows, e_all, varrho)
        out = ctrl.step(
            state,
            TickInputs(inp[0], x0, lf0_seen[k], nbr_e, nbr_ebar, inp[1], inp[2], inp[3], k),
        )
        u_sent = quant.command(out.u) if quantise else out.u
        applied = monitor.update(int(t_ns[k]), ~attacked[k], u_sent, k)
        xs[k] = x
        u_cmd[k] = u_sent
        u_app[k] = applied
        hold[k] = monitor.timed_out
        frozen[k] = out.frozen
        es[k] = out.e
        eos[k] = out.eo
        fhat[k] = out.fhat
        uhat[k] = out.uhat
        u_d[k] = out.u_d
        eta_norm[k] = np.sqrt(np.einsum("nlm,nlm->n", state.eta, state.eta))
        if advance is None:
            w = dist(t_ns[k] * 1e-9 + sub_t) if dist is not None else zeros_w
            x = setup.platoon.advance(x, applied, w, h)
        else:
            x = advance(x, applied, t_ns[k] * 1e-9)
        u_prev = applied
        if k % 256 == 0 and not np.all(np.isfinite(x)):
            raise SimulationError(f"state became non-finite at t = {t_ns[k] * 1e-9:.3f} s")
    wall = time.perf_counter() - wall0
    if not np.all(np.isfinite(xs)):
        bad = int(np.argmax(~np.all(np.isfinite(xs), axis=(1, 2))))
        raise SimulationError(f"state became non-finite at t = {t_ns[bad] * 1e-9:.3f} s")
    f_true = setup.platoon.nonlinearity(xs)
    return SimResult(
        setup=setup,
        t_ns=t_ns,
        x0=lx,
        f0=lf0,
        x=xs,
        u_cmd=u_cmd,
        u_applied=u_app,
        hold=hold,
        dropped=attacked,
        frozen=frozen,
        e=es,
        eo=eos,
        fhat=fhat,
        uhat=uhat,
        u_d=u_d,
        eta_norm=eta_norm,
        f_true=f_true,
        wall_s=wall,
    )
