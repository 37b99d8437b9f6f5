"""Safety outside the paper's narrow case: stale measurements, the fallback, limits, the
sample rate and runaways (closed-loop outcomes against numbers)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from nvsc.metrics import result_metrics
from nvsc.sampling import largest_stable_period, period_stability
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario


def run(name: str, sets: tuple[str, ...] = (), seed: int | None = None):
    res = simulate(build_setup(load_scenario(name, sets, seed, env={})))
    return res, result_metrics(res)


@pytest.mark.parametrize("vehicle", [1, 3, 5])
def test_paper_dos_schedule_on_state_links_is_safe(vehicle: int) -> None:
    sets = ("dos.links.0.link=state", f"dos.links.0.vehicle={vehicle}")
    for seed in range(10):
        _, m = run("paper-dos", sets, seed)
        assert not m["collided"] and m["diverged"] is None, (seed, m["collisions"])
        assert min(m["min_gap_m"].values()) > 2.0, seed
        assert max(m["chattering_index"].values()) < 0.2, (seed, m["chattering_index"])


def test_without_the_rule_the_same_attack_runs_away() -> None:
    # The reason for the rule: the same schedule on vehicle 3 with the rule off.
    sets = ("dos.links.0.link=state", "dos.links.0.vehicle=3", "controller.stale_rule=false")
    _, m = run("paper-dos", sets)
    assert m["diverged"] is not None


@pytest.mark.parametrize("period,duty", [(0.2, (0.05, 0.2)), (0.5, (0.05, 0.2))])
def test_short_state_link_windows_keep_the_input_smooth(period, duty) -> None:
    for vehicle in (1, 3, 5):
        sets = ("dos.links.0.link=state", f"dos.links.0.vehicle={vehicle}",
                f"dos.links.0.period_s={period}", f"dos.links.0.duty_min={duty[0]}",
                f"dos.links.0.duty_max={duty[1]}")  # fmt: skip
        _, m = run("paper-dos", sets)
        assert not m["collided"]
        assert max(m["chattering_index"].values()) < 0.2, (vehicle, m["chattering_index"])


def test_state_frames_lost_every_few_ticks() -> None:
    # One- and two-tick gaps over and over (a loaded bus): the prediction must not feed the
    # observer's high-gain injection back into itself (it ran away before the mismatch was
    # low-passed and the observer held its error while predicting).
    for vehicle in (1, 3, 5):
        sets = ("dos.links.0.link=state", f"dos.links.0.vehicle={vehicle}",
                "dos.links.0.period_s=0.03", "dos.links.0.duty_min=0.3",
                "dos.links.0.duty_max=0.4")  # fmt: skip
        _, m = run("paper-dos", sets)
        assert not m["collided"] and m["diverged"] is None, vehicle
        assert max(m["max_abs_spacing_error_m"].values()) < 0.5, vehicle


def test_one_receiver_state_attack_drops_the_neighbour_then_takes_it_back() -> None:
    # Vehicle 2's controller alone misses vehicle 1's frames (PF: vehicle 1 is its only
    # follower neighbour, so it leans on the leader while vehicle 1 is left out).
    sets = ("topology.kind=PF", "dos.links.0.link=state", "dos.links.0.vehicle=1",
            "dos.links.0.receiver=2")  # fmt: skip
    res, m = run("paper-dos", sets)
    assert not m["collided"] and m["diverged"] is None
    assert not res.predicted.any()  # no controller lost its own state
    assert min(m["min_gap_m"].values()) > 2.0


@pytest.mark.parametrize("vehicle", [1, 3, 5])
def test_fallback_survives_long_jams_and_a_jam_at_braking(vehicle: int) -> None:
    on = (f"dos.links.0.vehicle={vehicle}", f"dos.links.1.vehicle={vehicle}")
    gaps = {}
    for action in ("hold", "zero", "fallback"):
        out = []
        for seed in range(5):
            _, m = run("highway-fallback", (*on, f"plant.timeout_action={action}"), seed)
            out.append((m["collided"], min(m["min_gap_m"].values())))
        gaps[action] = out
    assert not any(c for c, _ in gaps["fallback"]), gaps["fallback"]
    assert min(g for _, g in gaps["fallback"]) > 2.0
    # What the fallback is for: holding the throttle into the emergency stop collides on
    # every seed tried; coasting does too, but for the last vehicle (its jams open the gap).
    assert all(c for c, _ in gaps["hold"])
    if vehicle != 5:
        assert all(c for c, _ in gaps["zero"])


def test_fallback_without_lag_compensation_is_too_late_for_a_slow_drivetrain() -> None:
    # Vehicle 5 (tau = 0.9 s) following a_des at its drivetrain's own pace brakes too late
    # for the emergency stop 7 m behind vehicle 4: why plant.fallback.response_s exists.
    on = ("dos.links.0.vehicle=5", "dos.links.1.vehicle=5", "plant.fallback.response_s=0")
    _, m = run("highway-fallback", on)
    assert m["collided"]


def test_emergency_braking_with_actuator_limits() -> None:
    res, m = run("emergency-braking-dos", ("plant.accel_limits_mps2=[-8, 4]",))
    assert res.u_applied.min() >= -8.0 - 1e-12 and res.u_applied.max() <= 4.0 + 1e-12
    assert res.x[:, :, 1].min() >= 0.0
    assert not m["collided"] and m["diverged"] is None


def test_jerk_limit_bounds_the_rate_of_the_applied_input() -> None:
    res, _ = run("highway-fallback", ("plant.jerk_limit_mps3=20",))
    du = np.abs(np.diff(res.u_applied, axis=0))
    assert du.max() <= 20.0 * 0.01 + 1e-9


def test_runaways_end_the_run_and_healthy_runs_do_not() -> None:
    res, m = run("paper-dos-zim")
    assert m["diverged"] is not None and m["collided"]
    assert len(res.t_ns) < res.setup.n_ticks  # stopped there
    _, m = run("paper-dos")
    assert m["diverged"] is None and not m["collided"]


def test_a_negative_gap_is_a_collision() -> None:
    _, m = run("paper-dos-zim")
    negative = [v for v, g in m["min_gap_m"].items() if g < 0]
    assert negative
    hit = {str(c["j"]) for c in m["collisions"] if c["j"] == c["i"] + 1}
    assert set(negative) <= hit


def test_fifty_ms_control_period_works() -> None:
    _, m = run("paper-nodos", ("timing.control_period_s=0.05",))
    assert not m["collided"] and m["diverged"] is None
    assert max(m["max_abs_spacing_error_m"].values()) < 0.5


def test_the_period_check_is_remembered_by_everything_it_depends_on() -> None:
    from nvsc import sampling

    setup = build_setup(load_scenario("paper-nodos", env={}))
    raw = build_setup(load_scenario("paper-nodos", ("controller.period_scaling=false",), env={}))
    sampling._RADII.clear()
    a = period_stability(setup.design, setup.platoon, 5, 0.1, 1e-3)
    assert len(sampling._RADII) == 1
    assert period_stability(setup.design, setup.platoon, 5, 0.1, 1e-3) == a
    assert len(sampling._RADII) == 1
    # Another period, vehicle or gain is another loop.
    b = period_stability(setup.design, setup.platoon, 5, 0.2, 1e-3)
    c = period_stability(setup.design, setup.platoon, 1, 0.1, 1e-3)
    d = period_stability(raw.design, raw.platoon, 5, 0.1, 1e-3)
    assert len(sampling._RADII) == 4
    assert len({a.radius, b.radius, c.radius, d.radius}) == 4
    sampling._RADII.clear()
    assert period_stability(raw.design, raw.platoon, 5, 0.1, 1e-3) == d


def test_sampled_loop_bound_against_runs() -> None:
    setup = build_setup(load_scenario("paper-nodos", env={}))
    top = min(largest_stable_period(setup.design, setup.platoon, v, 1e-3) for v in (1, 5))
    assert 0.05 < top < 0.5
    # Beyond the bound the loop is unstable and the run shows it.
    assert not period_stability(setup.design, setup.platoon, 5, 0.2, 1e-3).stable
    res = simulate(build_setup(load_scenario(
        "paper-nodos", ("timing.control_period_s=0.2", "timing.check_sampling=false"), env={}
    )))  # fmt: skip
    assert res.diverged is not None
    # Without the period scaling of K_eta the bound is the 30-40 ms the issue reported.
    raw = build_setup(load_scenario("paper-nodos", ("controller.period_scaling=false",), env={}))
    top_raw = largest_stable_period(raw.design, raw.platoon, 5, 1e-3)
    assert 0.02 < top_raw < 0.04


def test_plant_period_map_matches_scipy_zoh() -> None:
    # The RK4 plant over one period on a flat road, linearised, against scipy's exact ZOH.
    setup = build_setup(load_scenario("paper-nodos", ("platoon.grade_deg=0",), env={}))
    pl = setup.platoon.select([2])
    x = np.array([[0.0, 20.0, 0.0]])
    a, b = pl.linearise(x)
    ad, bd, *_ = scipy.signal.cont2discrete((a[0], b[0], np.eye(3), np.zeros((3, 1))), 0.01)
    jac = np.empty((3, 4))
    for c in range(4):
        d = np.zeros(4)
        d[c] = 1e-5
        up = pl.advance(x + d[:3], np.array([d[3]]), np.zeros((10, 1)), 1e-3)
        dn = pl.advance(x - d[:3], np.array([-d[3]]), np.zeros((10, 1)), 1e-3)
        jac[:, c] = (up - dn)[0] / 2e-5
    np.testing.assert_allclose(jac[:, :3], ad, atol=1e-6)
    np.testing.assert_allclose(jac[:, 3], bd[:, 0], atol=1e-6)
