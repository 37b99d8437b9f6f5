"""Leader command generator: profiles, exact integration, consistency of f_0."""

from __future__ import annotations

import numpy as np
import pytest

from plants.leader import PROFILES, leader_trajectory


def run(profile, v0=20.0, seconds=40.0, h_ns=1_000_000):
    n = int(seconds * 1e9) // h_ns
    return leader_trajectory(profile, np.array([0.0, v0, 0.0]), 0.1, 0.05, h_ns, n)


def test_default_profile_speed_changes_by_the_segment_areas():
    prof = PROFILES["accel-cruise-brake"]()
    tr = run(prof)
    t = tr.t_ns * 1e-9
    v = tr.x[:, 1]
    assert v[np.searchsorted(t, 4.0)] == pytest.approx(20.0, abs=1e-9)
    assert v[np.searchsorted(t, 20.0)] == pytest.approx(27.0, abs=1e-6)
    assert v[-1] == pytest.approx(27.0 - 12.0, abs=1e-6)


def test_f0_realises_the_exosystem():
    tr = run(PROFILES["sinusoidal"](), seconds=10.0)
    h = 1e-3
    a = tr.x[:, 2]
    # a0' = -a0/tau0 + f0 with tau0 = 0.1, checked by central differences.
    da = (a[2:] - a[:-2]) / (2 * h)
    # a_ref is held over each step, so the central difference is off by ~h/(2 tau_a) da_ref.
    np.testing.assert_allclose(da, -a[1:-1] / 0.1 + tr.f0[1:-1], atol=1e-2)
    # p' = v exactly (up to the integration).
    np.testing.assert_allclose(
        np.diff(tr.x[:, 0]) / h, 0.5 * (tr.x[1:, 1] + tr.x[:-1, 1]), atol=1e-5
    )


def test_emergency_braking_stops_without_reversing():
    prof = PROFILES["emergency-braking"](initial_speed_mps=20.0, brake_time_s=5.0, decel_mps2=6.0)
    tr = run(prof, seconds=15.0)
    v = tr.x[:, 1]
    assert v.min() > -1e-3
    assert v[-1] == pytest.approx(0.0, abs=1e-3)
    assert tr.x[:, 2].min() == pytest.approx(-6.0, abs=0.05)


def test_piecewise_and_constant_profiles():
    tr = run(PROFILES["piecewise"](segments=[[1.0, 3.0, 2.0]], ramp_s=0.5), seconds=6.0)
    assert tr.x[-1, 1] == pytest.approx(24.0, abs=1e-6)
    tr = run(PROFILES["constant"](), seconds=2.0)
    np.testing.assert_allclose(tr.x[:, 1], 20.0)
