"""Stability of the sampled closed loop against the control period (beyond the paper).

The paper's analysis is in continuous time. nvsc runs the law once per control period with
the input held (ZOH), and a high-gain variable-structure law sampled too slowly runs away.
This module linearises the *code's own* one-period map of one follower's closed loop (the
NVSC kernel, then the plant's RK4 steps with the held input) by central differences, around
the formation (``E = 0``, ``E_o = 0``), where every ``tanh`` has its largest slope: the
most demanding point. Neighbour terms vanish to first order there (they are products of
``tanh(P E)`` and ``E_j``), so each follower's loop is checked alone.

The state of the map is the plant state, the observer state, the previous measurement, the
previous virtual disturbance, the previous applied input and the estimator's weights along
their activation vector at the point (14 numbers). The adaptive law (20), with
``1/K_eta = 10``, is an integrator with a high gain: leaving it out made every period look
stable. The other weight directions do not move to first order and would only add
eigenvalues of exactly 1. The loop is stable at a period when the spectral radius of that
Jacobian is below 1.
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.nvsc import NvscController, NvscDesign, TickInputs
from plants.vehicle import Platoon

#: Spectral radius below which a period counts as stable.
STABLE_RADIUS = 1.0
#: Periods searched (s): the control period is a multiple of the plant step.
MAX_PERIOD_S = 0.5


@dataclass(frozen=True)
class PeriodStability:
    """The sampled loop of one follower at one control period.

    Attributes
    ----------
    vehicle
        Follower (1-based).
    period_s
        Control period (s).
    radius
        Spectral radius of the linearised one-period map (stable when < 1).
    """

    vehicle: int
    period_s: float
    radius: float

    @property
    def stable(self) -> bool:
        """Whether the linearised sampled loop is stable."""
        return self.radius < STABLE_RADIUS


def _period_jacobian(
    design: NvscDesign, plant: Platoon, period_s: float, h_s: float, speed_mps: float
) -> NDArray[np.float64]:
    """The Jacobian of one period's map at the formation point."""
    d = design
    ctrl = NvscController(d, period_s)
    nz = 14
    n_sub = max(1, round(period_s / h_s))
    delta = d.delta[0]
    x0 = np.array([0.0, speed_mps, 0.0])
    zeros = np.zeros((1, 3))

    def step(z: NDArray[np.float64]) -> NDArray[np.float64]:
        x = z[0:3].reshape(1, 3)
        st = ctrl.initial_state(x)
        st.xhat[0] = z[3:6]
        st.x_prev[0] = z[6:9]
        st.u_d_prev[0] = z[9:12]
        st.eta[0] = (z[13] * direction).reshape(st.eta[0].shape)
        st.started = True
        out = ctrl.step(
            st,
            TickInputs(x, x0, 0.0, zeros, zeros, np.zeros(1, np.bool_), np.full(1, -1, np.int64),
                       np.array([z[12]]), 0),
        )  # fmt: skip
        xn = plant.advance(x, out.u, np.zeros((n_sub, 1)), period_s / n_sub)
        # The leader moves on too: keep the map in coordinates relative to it.
        shift = np.array([speed_mps * period_s, 0.0, 0.0])
        return np.concatenate(
            [xn[0] - shift, st.xhat[0] - shift, x[0] - shift, out.u_d[0], out.u,
             [float(st.eta[0].ravel() @ direction)]]
        )  # fmt: skip

    xf = x0 + delta
    act = np.tanh((xf[:, None] - d.centres) * d.inv_scales).ravel()
    norm = float(np.linalg.norm(act))
    direction = act / norm if norm > 0 else act
    z0 = np.concatenate([xf, xf, xf - [speed_mps * period_s, 0.0, 0.0], np.zeros(3), [0.0], [0.0]])
    # The input that holds the formation against the resistance, so the point is a cruise.
    z0[12] = step(z0)[12]
    jac = np.empty((nz, nz))
    for c in range(nz):
        dz = np.zeros(nz)
        dz[c] = 1e-6 * max(1.0, abs(z0[c]))
        jac[:, c] = (step(z0 + dz) - step(z0 - dz)) / (2 * dz[c])
    return jac


def period_stability(
    design: NvscDesign,
    platoon: Platoon,
    vehicle: int,
    period_s: float,
    plant_step_s: float,
    speed_mps: float = 20.0,
) -> PeriodStability:
    """Stability of follower ``vehicle``'s sampled loop at ``period_s``.

    Parameters
    ----------
    design, platoon
        The run's controller design and plants.
    vehicle
        Follower (1-based).
    period_s, plant_step_s
        Control period and plant step (s).
    speed_mps
        Cruise speed of the linearisation point (m/s).
    """
    i = vehicle - 1
    d1, p1 = design.select([i]), platoon.select([i])
    key = hashlib.sha256(pickle.dumps((d1, p1, period_s, plant_step_s, speed_mps))).digest()
    radius = _RADII.get(key)
    if radius is None:
        radius = _spectral_radius(_period_jacobian(d1, p1, period_s, plant_step_s, speed_mps))
        if len(_RADII) >= _RADII_MAX:
            _RADII.clear()
        _RADII[key] = radius
    return PeriodStability(vehicle, period_s, radius)


#: Spectral radii of :func:`period_stability` by a digest of everything it depends on: a
#: sweep over seeds builds the same loops run after run (this check was 12 of the 20 ms of
#: a paper-dos set-up). A cache of a pure function, bounded.
_RADII: dict[bytes, float] = {}
_RADII_MAX = 4096


def _spectral_radius(jac: NDArray[np.float64]) -> float:
    """The spectral radius of the period map's Jacobian over the states that move."""
    # States that a switched-off part never moves (weights without the estimator, the
    # observer state without the observer) map to themselves alone: eigenvalues of exactly 1
    # that say nothing about stability.
    eye = np.eye(len(jac))
    live = [
        c for c in range(len(jac))
        if not (np.allclose(jac[:, c], eye[:, c], atol=1e-9)
                and np.allclose(jac[c, :], eye[c, :], atol=1e-9))
    ]  # fmt: skip
    radius = float(np.abs(np.linalg.eigvals(jac[np.ix_(live, live)])).max())
    return radius if np.isfinite(radius) else float("inf")


def largest_stable_period(
    design: NvscDesign, platoon: Platoon, vehicle: int, plant_step_s: float
) -> float:
    """The largest control period (s, a multiple of the plant step) up to which the sampled
    loop of ``vehicle`` is stable, found on a grid then refined by bisection; 0 if none."""
    grid = np.unique(np.round(np.geomspace(plant_step_s, MAX_PERIOD_S, 24) / plant_step_s))
    last_ok = 0
    for m in grid:
        if period_stability(design, platoon, vehicle, m * plant_step_s, plant_step_s).stable:
            last_ok = int(m)
        else:
            break
    else:
        return float(last_ok * plant_step_s)
    lo, hi = last_ok, int(m)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if period_stability(design, platoon, vehicle, mid * plant_step_s, plant_step_s).stable:
            lo = mid
        else:
            hi = mid
    return float(lo * plant_step_s)


def loop_classes(design: NvscDesign, platoon: Platoon) -> dict[tuple[float, ...], list[int]]:
    """Followers (1-based) grouped by what their sampled loop depends on: drivetrain,
    resistance and in-degree (the formation offset only shifts the neuron activations of the
    position component), so that one check serves a whole group."""
    out: dict[tuple[float, ...], list[int]] = {}
    for i in range(design.n):
        key = (float(platoon.tau[i]), float(design.s[i]), float(platoon.k_drag[i]),
               float(platoon.k_mech[i]), float(platoon.f_roll[i]))  # fmt: skip
        out.setdefault(key, []).append(i + 1)
    return out


def unstable_vehicles(
    design: NvscDesign, platoon: Platoon, period_s: float, plant_step_s: float
) -> list[PeriodStability]:
    """Followers whose linearised sampled loop is unstable at ``period_s``."""
    out = []
    for group in loop_classes(design, platoon).values():
        r = period_stability(design, platoon, group[0], period_s, plant_step_s)
        if not r.stable:
            out.extend(PeriodStability(v, period_s, r.radius) for v in group)
    return sorted(out, key=lambda r: r.vehicle)
