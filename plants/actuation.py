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
        slot = k % len(self.line)
        self.line[slot, :, 0] = gap_m
        self.line[slot, :, 1] = rate_mps
        if self.filled == 0:
            self.line[:] = self.line[slot]
        self.filled = min(self.filled + 1, len(self.line))
        old = self.line[(k - self.cfg.latency_periods) % len(self.line)]
        nz = self.noise[min(k, len(self.noise) - 1)]
        gap = old[:, 0] + self.cfg.gap_noise_m * nz[:, 0]
        rate = old[:, 1] + self.cfg.rate_noise_mps * nz[:, 1]
        return gap, rate, (old[:, 0] <= self.cfg.range_m) & (old[:, 0] > -1e3)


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
    follow = cfg.k_gap * (gap_m - cfg.standstill_gap_m - cfg.time_gap_s * v_mps) + (
        cfg.k_rate * rate_mps + cfg.k_accel * a_pred_mps2
    )
    cruise = cfg.k_rate * (v_set_mps - v_mps)
    a = np.where(seen, np.minimum(follow, cruise), cruise)
    return np.clip(a, cfg.accel_min_mps2, cfg.accel_max_mps2)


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
        t = self.period_s
        a = x[:, 2]
        if self.started:
            raw = self.u_prev - a - self.tau * (a - self.a_prev) / t
        else:
            raw = self.u_prev - a
        u = np.array(u_monitor, dtype=np.float64, copy=True)
        fb = self.fallback
        if fb is not None:
            alpha = t / (fb.estimator_s + t)
            self.d_hat = self.d_hat + alpha * (raw - self.d_hat) if self.started else raw
            now = np.array(timed_out, dtype=np.bool_, copy=True)
            onset = now & ~self.in_fallback
            self.v_set[onset] = x[onset, 1]
            if radar is None:
                raise ValueError("the fallback needs range measurements")
            gap, rate, seen = radar
            if not self.started:
                self.rate_prev, self.a_pred = rate.copy(), a.copy()
            a_raw = a + (rate - self.rate_prev) / t
            self.a_pred = self.a_pred + alpha * (a_raw - self.a_pred)
            self.rate_prev = rate.copy()
            a_ff = np.where(seen, self.a_pred, 0.0)
            a_des = acc_accel(fb, gap, rate, seen, x[:, 1], self.v_set, a_ff)
            # tau a' + a = u + tau f: with u = d_hat + a + g (a_des - a) the acceleration
            # follows a_des with time constant tau / g. A 0.9 s drivetrain left to follow
            # a_des at its own pace braked 0.5 s too late for an emergency stop 7 m behind.
            g = np.maximum(1.0, self.tau / fb.response_s) if fb.response_s > 0 else 1.0
            u = np.where(now, self.d_hat + a + g * (a_des - a), u)
            switched = now != self.in_fallback
            if self.started:
                self.offset[switched] = self.u_prev[switched] - u[switched]
            self.in_fallback = now
            u = u + self.offset
            self.offset *= math.exp(-t / fb.handback_s) if fb.handback_s > 0 else 0.0
        lim = self.limits
        if lim.active:
            u = np.clip(u, lim.lo, lim.hi)
            if math.isfinite(lim.jerk) and self.started:
                step = lim.jerk * t
                u = np.clip(u, self.u_prev - step, self.u_prev + step)
        self.u_prev = u
        self.a_prev = a.copy()
        self.started = True
        return u
