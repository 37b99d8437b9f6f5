"""The CAV model: Table 1 nonlinearity, RK4 accuracy, linearisation against scipy.signal."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from plants.vehicle import TABLE1, G, Platoon, Road


def platoon(grade_deg=30.0):
    return Platoon.from_params(list(TABLE1[1:]), Road.constant(grade_deg))


def test_nonlinearity_matches_table1_by_hand():
    pl = platoon()
    v = 20.0
    x = np.tile([0.0, v, 0.0], (5, 1))
    f = pl.nonlinearity(x)
    veh = TABLE1[3]  # Veh3
    rho = np.deg2rad(30.0)
    f_res = 0.5 * veh.air_density * veh.frontal_area * veh.c_d * v * v + veh.d_m
    f_res += veh.mass * G * (veh.f_roll * np.cos(rho) + np.sin(rho))
    assert f[2] == pytest.approx(-f_res / (veh.mass * veh.tau), rel=1e-12)
    # Drag opposes motion in both directions.
    xr = x.copy()
    xr[:, 1] = -v
    fr = pl.nonlinearity(xr)
    assert np.all(fr > f)


def test_balancing_input_keeps_cruise():
    pl = platoon()
    x = np.tile([0.0, 20.0, 0.0], (5, 1))
    u = -pl.nonlinearity(x) * pl.tau  # a' = (u - a)/tau + f = 0
    out = pl.advance(x, u, np.zeros((1000, 5)), 1e-3)
    np.testing.assert_allclose(out[:, 1], 20.0, atol=1e-9)
    np.testing.assert_allclose(out[:, 0], 20.0, atol=1e-9)


def test_rk4_is_fourth_order():
    pl = platoon()
    x = np.tile([0.0, 20.0, 1.0], (5, 1))
    u = np.full(5, 8.0)
    t_end = 0.5
    ref = pl.advance(x, u, np.zeros((4000, 5)), t_end / 4000)
    errs = []
    for n in (25, 50):
        errs.append(np.abs(pl.advance(x, u, np.zeros((n, 5)), t_end / n) - ref).max())
    assert errs[0] / errs[1] == pytest.approx(16.0, rel=0.25)


def test_derivative_agrees_with_integrator_for_one_tiny_step():
    pl = platoon()
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(0, 100, 5), rng.uniform(5, 30, 5), rng.uniform(-2, 2, 5)])
    u = rng.uniform(-3, 8, 5)
    w = rng.uniform(-0.3, 0.3, 5)
    h = 1e-6
    num = (pl.advance(x, u, w[None, :], h) - x) / h
    # Forward difference: error h/2 * X'', about 1e-4 here.
    np.testing.assert_allclose(num, pl.derivative(x, u, w), rtol=1e-4, atol=2e-4)


@pytest.mark.parametrize("grade", [30.0, 0.0])
def test_linearised_plant_matches_scipy_signal(grade):
    """Small deviations around cruise follow the Jacobian model simulated by scipy.signal."""
    pl = platoon(grade)
    v_star = 20.0
    x_star = np.tile([0.0, v_star, 0.0], (5, 1))
    u_star = -pl.nonlinearity(x_star) * pl.tau
    a_lin, b_lin = pl.linearise(x_star)
    h, steps = 1e-3, 3000
    t = np.arange(steps + 1) * h
    du = 0.05 * np.sin(2 * np.pi * 0.7 * t)  # small input deviation, m/s^2
    x = x_star.copy()
    traj = [x.copy()]
    for k in range(steps):
        x = pl.advance(x, u_star + du[k], np.zeros((1, 5)), h)
        traj.append(x.copy())
    traj = np.array(traj)
    for i in range(5):
        sys = scipy.signal.StateSpace(a_lin[i], b_lin[i], np.eye(3), np.zeros((3, 1)))
        _, y, _ = scipy.signal.lsim(sys, du, t, interp=False)
        dev = (
            traj[:, i]
            - x_star[i]
            - np.column_stack([v_star * t, np.zeros_like(t), np.zeros_like(t)])
        )
        scale = np.abs(y).max(axis=0)
        # Second-order terms of a 0.05 m/s^2 excitation are far below 1 % of the response.
        np.testing.assert_allclose(dev[:, 1:], y[:, 1:], atol=0.01 * scale[1:].max())


def test_road_profile_interpolates_grade():
    road = Road(np.array([0.0, 100.0]), np.deg2rad([0.0, 10.0]))
    assert road.grade(np.array([50.0]))[0] == pytest.approx(np.deg2rad(5.0))
    pl = Platoon.from_params(list(TABLE1[1:2]), road)
    x = np.array([[50.0, 10.0, 0.0]])
    out = pl.advance(x, np.zeros(1), np.zeros((1, 1)), 1e-4)
    assert out[0, 2] < 0  # the grade pulls back
