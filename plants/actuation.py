"""What a plant applies after its deadline monitor: on-board fallback, actuator limits.

Beyond the paper (SPEC 6, "beyond the paper, for realism"), all vectorised over vehicles and
stepped once per control period, in the simulation and in the bus plant nodes alike:

- ``fallback`` timeout action: on a command timeout the vehicle drives on its own range
  sensor with a constant-time-gap ACC (as cooperative ACC degrades to ACC when its link is
  lost) until commands return. The radar model (:class:`Radar`) has a range limit, Gaussian
  noise and a latency in control periods. The ACC's desired acceleration is realised through
  the vehicle's own drivetrain model: ``u = a_des + d_hat``, where ``d_hat`` estimates
  ``-tau f(X)`` (the input that holds the acceleration against the resistance) from the
  vehicle's own measurements, ``u - a - tau a'``, low-pass filtered, all the time.
- **Bumpless switching**: at every switch between commands and the fallback the difference
  of the two inputs is carried over and decays with ``handback_s``.
- **Limits**: the applied input is clipped to ``[min, max]`` and its rate to the jerk limit.

"No reversing" is a property of the vehicle's dynamics (:mod:`plants.vehicle`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nvsc.jit import njit


@dataclass(frozen=True)
class RadarCfg:
    """Range sensor of the fallback.

    Parameters
    ----------
    latency_periods
        Age of a measurement, in control periods.
    range_m
        Largest gap it sees a target at (m); farther, no target.
    gap_noise_m, rate_noise_mps
        Standard deviations of the gap (m) and closing-speed (m/s) noise.
    """

    latency_periods: int
    range_m: float = 150.0
    gap_noise_m: float = 0.1
    rate_noise_mps: float = 0.05


@dataclass(frozen=True)
class FallbackCfg:
    """The on-board constant-time-gap ACC.

    Parameters
    ----------
    standstill_gap_m, time_gap_s
        Desired gap ``standstill_gap_m + time_gap_s * v`` (m, s).
    k_gap, k_rate
        Gains on the gap error (1/s^2) and on the closing speed (1/s).
    accel_min_mps2, accel_max_mps2
        Bounds of the desired acceleration (m/s^2).
    handback_s
        Time constant of the bumpless switch between commands and the fallback (s).
    estimator_s
        Time constant of the low-pass estimates: the resistance input ``d_hat`` and the
        predecessor's acceleration (own acceleration plus the derivative of the closing
        speed) (s).
    k_accel
        Feed-forward gain on the estimated predecessor acceleration (-).
    response_s
        Time constant at which the vehicle's acceleration follows the desired one (s): a
        drivetrain slower than this gets the gain ``tau / response_s`` on the acceleration
        error, one faster is driven by the desired acceleration alone. 0: no lag compensation.
    """

    standstill_gap_m: float
    time_gap_s: float = 0.15
    k_gap: float = 0.5
    k_rate: float = 2.0
    accel_min_mps2: float = -8.0
    accel_max_mps2: float = 2.0
    handback_s: float = 0.3
    estimator_s: float = 0.2
    k_accel: float = 1.0
    response_s: float = 0.25


@dataclass(frozen=True)
class Limits:
    """Actuator limits (``-inf``/``inf``/``inf`` for none).

    Parameters
    ----------
    lo, hi
        Bounds of the applied input (m/s^2).
    jerk
        Bound of its rate of change (m/s^3).
    """

    lo: float = -math.inf
    hi: float = math.inf
    jerk: float = math.inf

    @property
    def active(self) -> bool:
        """Whether any limit is finite."""
        return math.isfinite(self.lo) or math.isfinite(self.hi) or math.isfinite(self.jerk)


@dataclass
class Radar:
    """The range sensors of ``n`` vehicles: a latency line and noise.

    ``noise[k, i]`` holds the standard-normal draws of tick ``k`` for vehicle ``i``
    (gap, rate), drawn per vehicle from its own seeded stream, so that a bus plant node draws
    what the simulation draws.
    """

    cfg: RadarCfg
    noise: NDArray[np.float64]  # (K, n, 2)
    line: NDArray[np.float64]  # (latency + 1, n, 2) truths of the last ticks
    filled: int = 0

    @classmethod
    def start(cls, cfg: RadarCfg, noise: NDArray[np.float64]) -> Radar:
        """Sensors before the first tick; ``noise`` has shape ``(K, n, 2)``."""
        n = noise.shape[1]
        return cls(cfg, noise, np.zeros((cfg.latency_periods + 1, n, 2)))

    def measure(
        self, k: int, gap_m: NDArray[np.float64], rate_mps: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Measurements at tick ``k`` from the true gap and closing speed at ``k``.

        Returns the gap (m), the closing speed ``v_pred - v`` (m/s) and whether a target is
        seen; before the latency line has filled, the oldest truth stands in.
        """
        n = self.line.shape[1]
        gap, rate, seen = np.empty(n), np.empty(n), np.empty(n, np.bool_)
        c = self.cfg
        self.filled = radar_measure(
            k, np.asarray(gap_m, np.float64), np.asarray(rate_mps, np.float64), self.line,
            self.filled, self.noise, c.latency_periods, c.range_m, c.gap_noise_m,
            c.rate_noise_mps, gap, rate, seen,
        )  # fmt: skip
        return gap, rate, seen


@njit(cache=True)
def radar_measure(
    k, gap_m, rate_mps, line, filled, noise, latency, range_m, gap_noise_m, rate_noise_mps,
    gap, rate, seen,
):  # pragma: no cover - jitted  # fmt: skip
    """:meth:`Radar.measure` on its arrays (``line`` updated in place, the measurements
    written to ``gap``, ``rate``, ``seen``); returns the new ``filled``. A whole-run kernel
    calls it directly."""
    n_line = line.shape[0]
    n = line.shape[1]
    slot = k % n_line
    for i in range(n):
        line[slot, i, 0] = gap_m[i]
        line[slot, i, 1] = rate_mps[i]
    if filled == 0:
        for j in range(n_line):
            for i in range(n):
                line[j, i, 0] = line[slot, i, 0]
                line[j, i, 1] = line[slot, i, 1]
    filled = min(filled + 1, n_line)
    old = (k - latency) % n_line
    kn = min(k, noise.shape[0] - 1)
    for i in range(n):
        g = line[old, i, 0]
        gap[i] = g + gap_noise_m * noise[kn, i, 0]
        rate[i] = line[old, i, 1] + rate_noise_mps * noise[kn, i, 1]
        seen[i] = g <= range_m and g > -1e3
    return filled


def range_truth(
    x_ahead: NDArray[np.float64], x_own: NDArray[np.float64], length_ahead: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """What a range sensor measures, before its latency and noise.

    Parameters
    ----------
    x_ahead, x_own
        States of the vehicles ahead and of the sensing vehicles, shape ``(n, 3)``.
    length_ahead
        Lengths of the vehicles ahead (m), shape ``(n,)``.

    Returns
    -------
    tuple
        The bumper-to-bumper gap (m) and the closing speed ``v_ahead - v`` (m/s).
    """
    return x_ahead[:, 0] - length_ahead - x_own[:, 0], x_ahead[:, 1] - x_own[:, 1]


def acc_accel(
    cfg: FallbackCfg,
    gap_m: NDArray[np.float64],
    rate_mps: NDArray[np.float64],
    seen: NDArray[np.bool_],
    v_mps: NDArray[np.float64],
    v_set_mps: NDArray[np.float64],
    a_pred_mps2: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Desired acceleration of the constant-time-gap ACC (m/s^2).

    With a target: ``k_gap (gap - d_0 - h v) + k_rate (v_pred - v) + k_accel a_pred``
    (``a_pred`` estimated from the radar); without one, speed control to ``v_set``. Clipped
    to the ACC's bounds.
    """
    p = fallback_params(cfg)
    out = np.empty(len(gap_m))
    for i in range(len(out)):
        out[i] = _acc_one(p, float(gap_m[i]), float(rate_mps[i]), bool(seen[i]),
                          float(v_mps[i]), float(v_set_mps[i]), float(a_pred_mps2[i]))  # fmt: skip
    return out


def fallback_params(fb: FallbackCfg) -> NDArray[np.float64]:
    """The fallback's numbers as :func:`actuate` takes them."""
    return np.array([fb.standstill_gap_m, fb.time_gap_s, fb.k_gap, fb.k_rate,
                     fb.accel_min_mps2, fb.accel_max_mps2, fb.handback_s, fb.estimator_s,
                     fb.k_accel, fb.response_s], np.float64)  # fmt: skip


@dataclass
class Actuation:
    """State of what ``n`` plants apply after their deadline monitors.

    Parameters
    ----------
    tau
        Drivetrain constants (s), shape ``(n,)``.
    period_s
        Control period (s).
    limits
        Actuator limits.
    fallback
        The fallback ACC, or ``None`` when the timeout action is not ``fallback``.
    """

    tau: NDArray[np.float64]
    period_s: float
    limits: Limits
    fallback: FallbackCfg | None
    u_prev: NDArray[np.float64]
    a_prev: NDArray[np.float64]
    d_hat: NDArray[np.float64]
    in_fallback: NDArray[np.bool_]
    offset: NDArray[np.float64]
    v_set: NDArray[np.float64]
    rate_prev: NDArray[np.float64]
    a_pred: NDArray[np.float64]
    started: bool = False

    @classmethod
    def start(
        cls,
        tau: NDArray[np.float64],
        period_s: float,
        limits: Limits,
        fallback: FallbackCfg | None,
    ) -> Actuation:
        """Plants before the first tick."""
        n = len(tau)
        z = np.zeros(n)
        return cls(
            np.asarray(tau, np.float64), float(period_s), limits, fallback, z.copy(), z.copy(),
            z.copy(), np.zeros(n, np.bool_), z.copy(), z.copy(), z.copy(), z.copy(),
        )  # fmt: skip

    @property
    def needs_radar(self) -> bool:
        """Whether :meth:`apply` uses range measurements."""
        return self.fallback is not None

    def apply(
        self,
        u_monitor: NDArray[np.float64],
        timed_out: NDArray[np.bool_],
        x: NDArray[np.float64],
        radar: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]] | None = None,
    ) -> NDArray[np.float64]:
        """The input applied over the coming period (m/s^2).

        Parameters
        ----------
        u_monitor
            What the deadline monitor gives (m/s^2), shape ``(n,)``.
        timed_out
            The monitors' timeout flags, shape ``(n,)``.
        x
            The vehicles' own measured states at the tick, shape ``(n, 3)``.
        radar
            ``(gap, closing speed, seen)`` from :meth:`Radar.measure`, with a fallback.
        """
        if self.fallback is not None and radar is None:
            raise ValueError("the fallback needs range measurements")
        n = len(self.tau)
        gap, rate, seen = radar if radar is not None else (self.u_prev, self.u_prev,
                                                           np.zeros(n, np.bool_))  # fmt: skip
        u = np.empty(n)
        actuate(
            np.asarray(u_monitor, np.float64), np.asarray(timed_out, np.bool_),
            np.asarray(x, np.float64), np.asarray(gap, np.float64),
            np.asarray(rate, np.float64), np.asarray(seen, np.bool_), self.tau, self.period_s,
            self.limit_args(), self.fallback_args(), self.arrays(), self.started, u,
        )  # fmt: skip
        self.started = True
        return u

    def limit_args(self) -> tuple[bool, float, float, float]:
        """``(active, lo, hi, jerk)`` of the limits, as :func:`actuate` takes them."""
        lim = self.limits
        return (lim.active, float(lim.lo), float(lim.hi), float(lim.jerk))

    def fallback_args(self) -> tuple[bool, NDArray[np.float64]]:
        """``(on, parameters)`` of the fallback, as :func:`actuate` takes them."""
        fb = self.fallback
        return (False, np.zeros(10)) if fb is None else (True, fallback_params(fb))

    def arrays(self) -> tuple[NDArray[np.float64], ...]:
        """The state arrays :func:`actuate` updates in place."""
        return (self.u_prev, self.a_prev, self.d_hat, self.in_fallback, self.offset,
                self.v_set, self.rate_prev, self.a_pred)  # fmt: skip


@njit(cache=True)
def _nmin(a, b):  # pragma: no cover - jitted
    # np.minimum: a NaN wins, and of equal values (0 and -0) the second.
    return a if (a < b or a != a) else b


@njit(cache=True)
def _nmax(a, b):  # pragma: no cover - jitted
    # np.maximum: a NaN wins, and of equal values the second.
    return a if (a > b or a != a) else b


@njit(cache=True)
def _clip(x, lo, hi, tie_keeps_x=True):  # pragma: no cover - jitted
    # np.clip: a NaN anywhere wins and lo > hi gives hi; on a tie (0 and -0) its loop for
    # scalar bounds keeps x, its loop for array bounds gives the bound.
    if x != x or lo != lo:
        return x if x != x else lo
    if hi != hi:
        return hi
    if tie_keeps_x:
        y = lo if lo > x else x
        return hi if hi < y else y
    y = x if x > lo else lo
    return y if y < hi else hi


@njit(cache=True)
def _acc_one(fp, gap, rate, seen, v, v_set, a_pred):  # pragma: no cover - jitted
    """:func:`acc_accel` of one vehicle (``fp``: :func:`fallback_params`)."""
    follow = fp[2] * (gap - fp[0] - fp[1] * v) + (fp[3] * rate + fp[8] * a_pred)
    cruise = fp[3] * (v_set - v)
    return _clip(_nmin(follow, cruise) if seen else cruise, fp[4], fp[5])


@njit(cache=True)
def actuate(
    u_monitor, timed_out, x, gap, rate, seen, tau, period_s, limits, fallback, st, started, out,
):  # pragma: no cover - jitted  # fmt: skip
    """:meth:`Actuation.apply` on its arrays: the state ``st`` (:meth:`Actuation.arrays`)
    updated in place, the applied input written to ``out`` (which may be ``u_monitor``).
    ``limits`` and ``fallback`` as :meth:`Actuation.limit_args` and
    :meth:`Actuation.fallback_args`; ``gap``, ``rate``, ``seen`` the radar's (read with a
    fallback only). The same operations in the same order as the vectorised form this
    replaced, element by element (equal bit for bit: tests/plants/test_actuation.py). A
    whole-run kernel calls it directly."""
    u_prev, a_prev, d_hat, in_fallback, offset, v_set, rate_prev, a_pred = st
    lim_on, lo, hi, jerk = limits
    fb_on, fp = fallback
    t = period_s
    handback, response = fp[6], fp[9]
    alpha = t / (fp[7] + t)  # the estimates' low-pass (estimator_s)
    decay = math.exp(-t / handback) if handback > 0 else 0.0
    for i in range(tau.shape[0]):
        a = x[i, 2]
        if started:
            raw = u_prev[i] - a - tau[i] * (a - a_prev[i]) / t
        else:
            raw = u_prev[i] - a
        u = u_monitor[i]
        if fb_on:
            d_hat[i] = d_hat[i] + alpha * (raw - d_hat[i]) if started else raw
            now = timed_out[i]
            if now and not in_fallback[i]:
                v_set[i] = x[i, 1]
            r = rate[i]
            if not started:
                rate_prev[i] = r
                a_pred[i] = a
            a_raw = a + (r - rate_prev[i]) / t
            a_pred[i] = a_pred[i] + alpha * (a_raw - a_pred[i])
            rate_prev[i] = r
            a_ff = a_pred[i] if seen[i] else 0.0
            a_des = _acc_one(fp, gap[i], r, seen[i], x[i, 1], v_set[i], a_ff)
            # tau a' + a = u + tau f: with u = d_hat + a + g (a_des - a) the acceleration
            # follows a_des with time constant tau / g. A 0.9 s drivetrain left to follow
            # a_des at its own pace braked 0.5 s too late for an emergency stop 7 m behind.
            g = _nmax(1.0, tau[i] / response) if response > 0 else 1.0
            if now:
                u = d_hat[i] + a + g * (a_des - a)
            if started and now != in_fallback[i]:
                offset[i] = u_prev[i] - u
            in_fallback[i] = now
            u = u + offset[i]
            offset[i] *= decay
        if lim_on:
            u = _clip(u, lo, hi)
            if math.isfinite(jerk) and started:
                step = jerk * t
                u = _clip(u, u_prev[i] - step, u_prev[i] + step, False)
        u_prev[i] = u
        a_prev[i] = a
        out[i] = u
