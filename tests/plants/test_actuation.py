"""The plant-side fallback and limits."""

from __future__ import annotations

import math

import numpy as np

from plants.actuation import Actuation, FallbackCfg, Limits, Radar, RadarCfg, acc_accel


def test_limits_clip_value_and_rate() -> None:
    act = Actuation.start(np.array([0.5]), 0.01, Limits(-8.0, 4.0, 100.0), None)
    x = np.zeros((1, 3))
    assert act.apply(np.array([50.0]), np.zeros(1, bool), x)[0] == 4.0
    assert act.apply(np.array([-50.0]), np.zeros(1, bool), x)[0] == 3.0  # 100 m/s^3 * 10 ms


def test_switches_to_and_from_the_fallback_are_bumpless() -> None:
    fb = FallbackCfg(standstill_gap_m=7.0)
    act = Actuation.start(np.array([0.5]), 0.01, Limits(), fb)
    x = np.array([[0.0, 20.0, 0.0]])
    meas = (np.array([40.0]), np.array([0.0]), np.array([True]))
    u0 = act.apply(np.array([1.5]), np.zeros(1, bool), x, meas)[0]
    u1 = act.apply(np.array([1.5]), np.ones(1, bool), x, meas)[0]
    assert u1 == u0  # the first fallback tick carries the last input over
    for _ in range(200):
        u = act.apply(np.array([1.5]), np.ones(1, bool), x, meas)[0]
    assert abs(u - u0) > 0.5  # then the ACC's own value
    back = act.apply(np.array([-2.0]), np.zeros(1, bool), x, meas)[0]
    assert back == u  # the hand-back is bumpless too
    for _ in range(300):
        back = act.apply(np.array([-2.0]), np.zeros(1, bool), x, meas)[0]
    assert math.isclose(back, -2.0, abs_tol=1e-3)


def test_acc_brakes_when_closing_and_cruises_without_a_target() -> None:
    cfg = FallbackCfg(standstill_gap_m=7.0)
    v = np.array([20.0, 20.0])
    a = acc_accel(cfg, np.array([5.0, 500.0]), np.array([-3.0, 0.0]), np.array([True, False]),
                  v, np.array([20.0, 22.0]), np.zeros(2))  # fmt: skip
    assert a[0] < -3.0 and a[1] > 0.0


def test_radar_latency_and_range() -> None:
    r = Radar.start(RadarCfg(range_m=100.0, gap_noise_m=0.0, rate_noise_mps=0.0,
                             latency_periods=2), np.zeros((10, 1, 2)))  # fmt: skip
    seen = [r.measure(k, np.array([10.0 + k]), np.array([0.0]))[0][0] for k in range(5)]
    assert seen == [10.0, 10.0, 10.0, 11.0, 12.0]
    r.measure(5, np.array([500.0]), np.array([0.0]))
    r.measure(6, np.array([500.0]), np.array([0.0]))
    assert not r.measure(7, np.array([500.0]), np.array([0.0]))[2][0]  # out of range


# --- The compiled actuation against the vectorised form it replaced ------------------------
# (a transcription of plants/actuation.py at e9e86c2: Radar.measure and Actuation.apply in
# numpy, whole arrays at a time). The compiled form runs element by element in the whole-run
# kernel and in the bus plant nodes; it must give the same bits, NaN and signed zeros too.


class _RefRadar:
    def __init__(self, cfg: RadarCfg, noise: np.ndarray) -> None:
        self.cfg, self.noise = cfg, noise
        self.line = np.zeros((cfg.latency_periods + 1, noise.shape[1], 2))
        self.filled = 0

    def measure(self, k, gap_m, rate_mps):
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


def _ref_acc(cfg, gap_m, rate_mps, seen, v_mps, v_set_mps, a_pred_mps2):
    follow = cfg.k_gap * (gap_m - cfg.standstill_gap_m - cfg.time_gap_s * v_mps) + (
        cfg.k_rate * rate_mps + cfg.k_accel * a_pred_mps2
    )
    cruise = cfg.k_rate * (v_set_mps - v_mps)
    a = np.where(seen, np.minimum(follow, cruise), cruise)
    return np.clip(a, cfg.accel_min_mps2, cfg.accel_max_mps2)


class _RefActuation:
    def __init__(self, tau, period_s, limits, fallback) -> None:
        n = len(tau)
        self.tau, self.period_s, self.limits, self.fallback = tau, period_s, limits, fallback
        z = np.zeros(n)
        self.u_prev, self.a_prev, self.d_hat = z.copy(), z.copy(), z.copy()
        self.in_fallback = np.zeros(n, np.bool_)
        self.offset, self.v_set, self.rate_prev, self.a_pred = (
            z.copy(),
            z.copy(),
            z.copy(),
            z.copy(),
        )
        self.started = False

    def apply(self, u_monitor, timed_out, x, radar=None):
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
            gap, rate, seen = radar
            if not self.started:
                self.rate_prev, self.a_pred = rate.copy(), a.copy()
            a_raw = a + (rate - self.rate_prev) / t
            self.a_pred = self.a_pred + alpha * (a_raw - self.a_pred)
            self.rate_prev = rate.copy()
            a_ff = np.where(seen, self.a_pred, 0.0)
            a_des = _ref_acc(fb, gap, rate, seen, x[:, 1], self.v_set, a_ff)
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


from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

# Values that reach the bounds exactly (ties), signed zeros, NaN and infinities among
# ordinary ones.
_VALUES = st.one_of(
    st.floats(-30.0, 30.0), st.sampled_from([0.0, -0.0, 4.0, -8.0, 2.0, 7.0, math.nan,
                                             math.inf, -math.inf, 1e300]),
)  # fmt: skip


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit, signed zeros included; a NaN equals a NaN (its sign bit is the
    arithmetic's, and a NaN stops a run wherever it appears)."""
    if a.dtype == np.bool_:
        return np.array_equal(a, b)
    nan = np.isnan(a)
    return (np.array_equal(nan, np.isnan(b)) and np.array_equal(a[~nan], b[~nan])
            and np.array_equal(np.signbit(a[~nan]), np.signbit(b[~nan])))  # fmt: skip


@given(
    n=st.integers(1, 4),
    ticks=st.integers(1, 12),
    data=st.data(),
    fallback=st.booleans(),
    limits=st.sampled_from([Limits(), Limits(-8.0, 4.0), Limits(-8.0, 4.0, 100.0),
                            Limits(jerk=5.0), Limits(-0.0, 0.0)]),
    latency=st.integers(0, 3),
    response=st.sampled_from([0.0, 0.25, 2.0]),
    handback=st.sampled_from([0.0, 0.3]),
)  # fmt: skip
def test_the_compiled_actuation_equals_the_vectorised_form_bit_for_bit(
    n, ticks, data, fallback, limits, latency, response, handback
) -> None:
    tau = np.array(data.draw(st.lists(st.sampled_from([0.1, 0.5, 0.9]), min_size=n, max_size=n)))
    fb = FallbackCfg(standstill_gap_m=7.0, response_s=response, handback_s=handback,
                     accel_max_mps2=2.0) if fallback else None  # fmt: skip
    cfg = RadarCfg(latency_periods=latency, range_m=50.0)
    noise = np.array(data.draw(st.lists(st.floats(-3, 3), min_size=ticks * n * 2,
                                        max_size=ticks * n * 2))).reshape(ticks, n, 2)  # fmt: skip
    new, ref = Actuation.start(tau, 0.01, limits, fb), _RefActuation(tau, 0.01, limits, fb)
    r_new, r_ref = Radar.start(cfg, noise), _RefRadar(cfg, noise)

    def vec(strategy=_VALUES):
        return np.array(data.draw(st.lists(strategy, min_size=n, max_size=n)), np.float64)

    for k in range(ticks):
        with np.errstate(all="ignore"):  # (inf - inf in the reference: NaN, as compiled)
            _one_tick(data, vec, k, n, new, ref, r_new, r_ref)


def _one_tick(data, vec, k, n, new, ref, r_new, r_ref) -> None:
    """One tick of both forms on drawn inputs; every output and state equal."""
    x = np.stack([vec(), vec(), vec()], axis=1)
    u, gap, rate = vec(), vec(), vec()
    out = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    m_new, m_ref = r_new.measure(k, gap, rate), r_ref.measure(k, gap, rate)
    for a, b in zip(m_new, m_ref, strict=True):
        assert _same(a, b), (k, a, b)
    got, want = new.apply(u, out, x, m_new), ref.apply(u, out, x, m_ref)
    assert _same(got, want), (k, got, want)
    for name in ("d_hat", "offset", "v_set", "a_pred", "rate_prev", "in_fallback"):
        g, w = getattr(new, name), getattr(ref, name)
        assert _same(g, w), (name, k, g, w)
