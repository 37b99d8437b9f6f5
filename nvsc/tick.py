"""The tick core: what one control period computes, for the vehicles one process hosts.

``nvsc simulate`` runs it over every follower at once, with its in-memory bus (the DBC's
rounding with ``bus.quantise``, drops by the schedule); a bus node runs it for its own
vehicle between receiving and sending. Each behaviour of the closed loop (what a controller
makes of what it heard, how a command is rounded, what a plant applies after its deadline
monitor, how it integrates) exists here once; ``tests/nvsc/test_tick.py`` runs the per-vehicle
cores over DBC frames against the vectorised simulation, bit for bit.

Pure: no I/O, no clocks; all state is in the objects.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.nvsc import (
    NvscController,
    NvscState,
    TickInputs,
    TickOutputs,
    heard_view,
    neighbour_sums,
    sparse_rows,
    view_sums,
)
from nvsc.setup import RunSetup
from plants.actuation import Actuation, Radar, range_truth
from transport import quant


@dataclass(frozen=True)
class Sums:
    """What the controllers use of what they heard, after the stale-measurement rule.

    Attributes
    ----------
    nbr_e, nbr_ebar
        ``sum_j alpha_ij E_j`` and ``sum_j alpha_ij Ebar_j`` per controlled vehicle (n, 3).
    own_fresh
        Whether each controlled vehicle's own measurement is fresh (n,).
    own_age
        Periods since each controlled vehicle's own measurement was sampled (n,).
    x0
        The leader's state used (m, m/s, m/s^2) (3,).
    """

    nbr_e: NDArray[np.float64]
    nbr_ebar: NDArray[np.float64]
    own_fresh: NDArray[np.bool_]
    own_age: NDArray[np.int64]
    x0: NDArray[np.float64]


def _all(rows: Sequence[int], n: int) -> bool:
    return len(rows) == n and all(r == i for i, r in enumerate(rows))


class ControllerTick:
    """The NVSC controllers of the followers ``own`` (1-based numbers).

    Parameters
    ----------
    setup
        The run.
    own
        The followers controlled, in row order.
    quantise
        Round each command to the ``Command`` frame's resolution (a bus always does; the
        simulation with ``bus.quantise``); otherwise commands are only limited by
        ``setup.u_limits``.
    """

    def __init__(self, setup: RunSetup, own: Sequence[int], quantise: bool) -> None:
        rows = [i - 1 for i in own]
        design = setup.design if _all(rows, setup.n) else setup.design.select(rows)
        period = setup.period_ns * 1e-9
        self.ctrl = NvscController(design, period, ring=setup.scenario.plant.deadline_periods + 8,
                                   u_limits=setup.u_limits)  # fmt: skip
        self.cfg = setup.design.config
        self.own = np.asarray(own, dtype=np.int64)
        self.alpha_rows = np.ascontiguousarray(setup.topology.alpha[self.own])
        self._rows = sparse_rows(self.alpha_rows)
        self.delta = setup.delta
        self.varrho = self.cfg.varrho
        self.period_s = period
        self.quantise = quantise
        self._ones = np.ones(len(own), np.bool_)
        self._zeros = np.zeros(len(own), np.int64)
        self._e_all = np.zeros((setup.n + 1, 3))

    def initial_state(self, x_own: NDArray[np.float64]) -> NvscState:
        """The controllers' state before the first tick, from the vehicles' states (n, 3)."""
        return self.ctrl.initial_state(x_own)

    def sums(self, x_heard: NDArray[np.float64], age: NDArray[np.int64] | None) -> Sums:
        """What is used of the states last heard (leader first, (N+1, 3)) of the given ages
        in periods (``None``: all of this tick)."""
        if age is None or not age.any():
            # Every state of this tick: the stale rule changes nothing (bit for bit).
            self._e_all[1:] = x_heard[1:] - x_heard[0] - self.delta
            e, eb = neighbour_sums(self.alpha_rows, self._e_all, self.varrho, self._rows)
            return Sums(e, eb, self._ones, self._zeros, x_heard[0])
        view = heard_view(self.cfg, self.alpha_rows, self.own, x_heard, age, self.period_s)
        e, eb = view_sums(view, self.delta, self.varrho)
        return Sums(e, eb, view.own_fresh, view.own_age, view.x[0])

    def step(
        self,
        state: NvscState,
        k: int,
        x_own: NDArray[np.float64],
        f0: float,
        sums: Sums,
        hold: NDArray[np.bool_],
        last_seq: NDArray[np.int64],
        u_applied: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], TickOutputs]:
        """One tick: the commands to send (m/s^2) (n,) and the controller's outputs.

        ``x_own`` is each controlled vehicle's measured state (n, 3); ``hold``, ``last_seq``
        and ``u_applied`` what its plant last reported (timeout flag, the tick of the last
        command it accepted, the input it applied)."""
        out = self.ctrl.step(
            state,
            TickInputs(x_own, sums.x0, f0, sums.nbr_e, sums.nbr_ebar, hold, last_seq,
                       u_applied, k, sums.own_fresh, sums.own_age),
        )  # fmt: skip
        return (quant.command(out.u) if self.quantise else out.u), out


class PlantTick:
    """The vehicles ``rows`` (0-based) after their deadline monitor: the on-board limits and
    fallback (with its range sensor), and the integration over one period.

    Parameters
    ----------
    setup
        The run.
    rows
        The vehicles hosted, in row order.
    """

    def __init__(self, setup: RunSetup, rows: Sequence[int]) -> None:
        rows = list(rows)
        whole = _all(rows, setup.n)
        self.platoon = setup.platoon if whole else setup.platoon.select(rows)
        dist = setup.disturbance
        self.dist = dist if (dist is None or whole) else dist.select(rows)
        self.act = None
        if setup.limits.active or setup.fallback is not None:
            tau = setup.platoon.tau if whole else setup.platoon.tau[rows]
            self.act = Actuation.start(tau, setup.period_ns * 1e-9, setup.limits, setup.fallback)
        self.radar = (
            Radar.start(setup.radar, setup.radar_noise(rows)) if setup.radar is not None else None
        )
        self.lengths_ahead = np.ascontiguousarray(setup.lengths[rows])
        self.h_s = setup.h_ns * 1e-9
        self.sub_t = np.arange(setup.n_sub) * self.h_s
        self._zeros_w = np.zeros((setup.n_sub, len(rows)))

    def actuate(
        self,
        k: int,
        u: NDArray[np.float64],
        timed_out: NDArray[np.bool_],
        x: NDArray[np.float64],
        ahead: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """What the vehicles apply (m/s^2) over tick ``k`` given what their deadline monitors
        decided (``u``, ``timed_out``), their states ``x`` and the states of the vehicles
        ahead (``ahead``, (n, 3): the range sensor's truth)."""
        if self.act is None:
            return u
        meas = None
        if self.radar is not None:
            meas = self.radar.measure(k, *range_truth(ahead, x, self.lengths_ahead))
        return self.act.apply(u, timed_out, x, meas)

    def advance(
        self,
        x: NDArray[np.float64],
        u: NDArray[np.float64],
        t_ns: int,
        p_sub: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """The states one period after ``t_ns`` with ``u`` held (``p_sub``: filled with the
        positions after each plant step, (n_sub, n))."""
        w = self.dist(t_ns * 1e-9 + self.sub_t) if self.dist is not None else self._zeros_w
        return self.platoon.advance(x, u, w, self.h_s, p_sub)


__all__ = ["ControllerTick", "PlantTick", "Sums"]
