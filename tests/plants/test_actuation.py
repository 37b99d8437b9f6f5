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
