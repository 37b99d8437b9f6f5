"""Leader command generator (SPEC 2, paper (4) and Remark 1).

The leader is a known exosystem ``X_0' = A_0 X_0 + B_f f_0`` with ``A_0`` the CAV matrix of
``tau_0``. A driving profile gives a reference acceleration ``a_ref(t)``; it is realised by

    f_0 = (a_ref - a_0)/tau_a + a_0/tau_0,   so that   a_0' = (a_ref - a_0)/tau_a.

Profiles are vectorised functions of time built from acceleration segments whose edges
are smoothed by a raised-cosine ramp (a step in ``a_ref`` would be an infinite jerk).
A ramp shifts both edges of a segment equally, so a segment of ``a`` over ``[t0, t1)``
still changes the speed by exactly ``a (t1 - t0)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from nvsc.jit import njit
from nvsc.registry import Registry

PROFILES: Registry[Callable[..., Profile]] = Registry("profile")
register_profile = PROFILES.register


@dataclass(frozen=True)
class Profile:
    """A reference-acceleration profile.

    Parameters
    ----------
    name
        Registered name.
    segments
        Rows ``(t_start_s, t_end_s, accel_mps2)``; outside every segment ``a_ref = 0``.
    ramp_s
        Duration of the raised-cosine edge (s); 0 gives steps.
    sine
        Optional ``(amplitude_mps2, period_s, t_start_s)`` added on top.
    """

    name: str
    segments: tuple[tuple[float, float, float], ...] = ()
    ramp_s: float = 1.0
    sine: tuple[float, float, float] | None = None

    def a_ref(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Reference acceleration (m/s^2) at times ``t`` (s)."""
        t = np.asarray(t, dtype=np.float64)
        out = np.zeros_like(t)
        for t0, t1, acc in self.segments:
            out += acc * (_edge(t - t0, self.ramp_s) - _edge(t - t1, self.ramp_s))
        if self.sine is not None:
            amp, period, ts = self.sine
            out += np.where(t >= ts, amp * np.sin(2.0 * np.pi * (t - ts) / period), 0.0)
        return out


def _edge(x: NDArray[np.float64], ramp: float) -> NDArray[np.float64]:
    """Smooth unit step: 0 for ``x <= 0``, 1 for ``x >= ramp``, raised cosine between."""
    if ramp <= 0.0:
        return (x >= 0.0).astype(np.float64)
    s = np.clip(x / ramp, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


@register_profile("accel-cruise-brake")
def accel_cruise_brake(
    accel_mps2: float = 1.0, decel_mps2: float = 2.0, ramp_s: float = 1.0, **_: float
) -> Profile:
    """Default: cruise 5 s, accelerate 7 s, cruise 13 s, brake 6 s, cruise (about 40 s)."""
    return Profile(
        "accel-cruise-brake",
        ((5.0, 12.0, accel_mps2), (25.0, 31.0, -decel_mps2)),
        ramp_s,
    )


@register_profile("sinusoidal")
def sinusoidal(
    amplitude_mps2: float = 1.0, period_s: float = 10.0, start_s: float = 2.0, **_: float
) -> Profile:
    """Sinusoidal acceleration of ``amplitude_mps2`` and ``period_s`` from ``start_s``."""
    return Profile("sinusoidal", (), 0.0, (amplitude_mps2, period_s, start_s))


@register_profile("emergency-braking")
def emergency_braking(
    initial_speed_mps: float = 20.0,
    brake_time_s: float = 10.0,
    decel_mps2: float = 6.0,
    ramp_s: float = 0.3,
    **_: float,
) -> Profile:
    """Cruise, then brake at ``decel_mps2`` from ``brake_time_s`` to a standstill."""
    duration = initial_speed_mps / decel_mps2
    return Profile(
        "emergency-braking", ((brake_time_s, brake_time_s + duration, -decel_mps2),), ramp_s
    )


@register_profile("constant")
def constant(**_: float) -> Profile:
    """Cruise at the initial speed."""
    return Profile("constant")


@register_profile("piecewise")
def piecewise(
    segments: list[list[float]] | None = None, ramp_s: float = 1.0, **_: float
) -> Profile:
    """User segments ``[[t_start_s, t_end_s, accel_mps2], ...]``."""
    segs = tuple((float(a), float(b), float(c)) for a, b, c in (segments or []))
    return Profile("piecewise", segs, ramp_s)


def leader_matrices(
    tau0: float, tau_a: float, h: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact ZOH discretisation of ``[p, v, a]`` driven by ``a_ref`` through ``tau_a``.

    Returns ``(Ad, Bd)`` with ``X[k+1] = Ad X[k] + Bd a_ref[k]``; ``tau0`` does not enter
    because ``f_0`` cancels it by construction.
    """
    del tau0
    m = np.zeros((4, 4))
    m[0, 1] = 1.0
    m[1, 2] = 1.0
    m[2, 2] = -1.0 / tau_a
    m[2, 3] = 1.0 / tau_a
    e = expm(m * h)
    return e[:3, :3].copy(), e[:3, 3].copy()


@njit(cache=True)
def _linear_recurrence(ad, bd, x0, u):  # pragma: no cover - jitted
    n = u.shape[0]
    out = np.empty((n + 1, 3))
    out[0] = x0
    x = x0.copy()
    for k in range(n):
        y0 = ad[0, 0] * x[0] + ad[0, 1] * x[1] + ad[0, 2] * x[2] + bd[0] * u[k]
        y1 = ad[1, 0] * x[0] + ad[1, 1] * x[1] + ad[1, 2] * x[2] + bd[1] * u[k]
        y2 = ad[2, 0] * x[0] + ad[2, 1] * x[1] + ad[2, 2] * x[2] + bd[2] * u[k]
        x[0] = y0
        x[1] = y1
        x[2] = y2
        out[k + 1] = x
    return out


@dataclass(frozen=True)
class LeaderTrajectory:
    """The leader sampled on the plant grid.

    Attributes
    ----------
    t_ns
        Sample times (ns), shape ``(K+1,)``.
    x
        States ``[p, v, a]`` (m, m/s, m/s^2), shape ``(K+1, 3)``.
    a_ref
        Reference acceleration (m/s^2) held over each step, shape ``(K+1,)``.
    f0
        The broadcast ``f_0`` (m/s^3), shape ``(K+1,)``.
    """

    t_ns: NDArray[np.int64]
    x: NDArray[np.float64]
    a_ref: NDArray[np.float64]
    f0: NDArray[np.float64]


def leader_trajectory(
    profile: Profile,
    x0: NDArray[np.float64],
    tau0: float,
    tau_a: float,
    h_ns: int,
    n_steps: int,
) -> LeaderTrajectory:
    """Integrate the leader exactly over ``n_steps`` steps of ``h_ns`` nanoseconds."""
    h = h_ns * 1e-9
    t_ns = np.arange(n_steps + 1, dtype=np.int64) * h_ns
    a_ref = profile.a_ref(t_ns * 1e-9)
    ad, bd = leader_matrices(tau0, tau_a, h)
    x = _linear_recurrence(ad, bd, np.asarray(x0, dtype=np.float64), a_ref[:-1].copy())
    f0 = (a_ref - x[:, 2]) / tau_a + x[:, 2] / tau0
    return LeaderTrajectory(t_ns, x, a_ref, f0)
