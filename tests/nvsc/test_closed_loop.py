"""Acceptance of the default preset on the shipped scenarios (issue: core).

These are closed-loop outcomes, not fitted numbers: each threshold is the issue's.
"""

from __future__ import annotations

import numpy as np
import pytest

from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario

SEEDS = range(10)


def test_paper_nodos_tracks_within_the_issue_bounds(metrics_of):
    m = metrics_of("paper-nodos")
    assert m["evaluation_window_s"][0] == pytest.approx(20.0)
    assert not m["collided"]
    assert max(m["max_abs_spacing_error_m"].values()) < 0.1
    assert max(m["max_abs_velocity_error_mps"].values()) < 0.05
    assert max(m["chattering_index"].values()) < 0.2


@pytest.mark.parametrize("seed", SEEDS)
def test_paper_dos_hold_input_never_collides(metrics_of, seed):
    m = metrics_of("paper-dos", seed)
    assert m["dos"][0]["n_windows"] > 5  # the attack really happens
    assert not m["collided"], m["collisions"]
    assert max(m["chattering_index"].values()) < 0.2


def test_paper_dos_zim_is_worse_in_at_least_8_of_10_seeds(metrics_of):
    worse = 0
    for seed in SEEDS:
        z = metrics_of("paper-dos-zim", seed)
        h = metrics_of("paper-dos", seed)
        if z["collided"] or min(z["min_gap_m"].values()) < min(h["min_gap_m"].values()):
            worse += 1
    assert worse >= 8


def test_neural_estimator_reduces_vehicle1_steady_error(metrics_of):
    on = metrics_of("paper-nodos")["rms_spacing_error_m"]["1"]
    off = metrics_of("paper-nodos", 0, ("controller.estimator=false",))["rms_spacing_error_m"]["1"]
    assert off > 5 * on


def test_simulation_is_deterministic():
    a = simulate(build_setup(load_scenario("paper-dos", seed=3, env={})))
    b = simulate(build_setup(load_scenario("paper-dos", seed=3, env={})))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u_cmd, b.u_cmd)
    c = simulate(build_setup(load_scenario("paper-dos", seed=4, env={})))
    assert not np.array_equal(a.dropped, c.dropped)


def test_hold_flags_follow_the_schedule_within_the_deadline():
    setup = build_setup(load_scenario("paper-dos", seed=1, env={}))
    res = simulate(setup)
    dl = setup.scenario.plant.deadline_periods
    sch = setup.links[0].schedule
    for start, end in sch.windows_ns:
        k0 = int(np.ceil(start / setup.period_ns))
        k1 = int(np.ceil(end / setup.period_ns))
        if k1 - k0 >= dl:
            # The deadline runs from the last accepted command, at tick k0 - 1.
            assert not res.hold[k0 + dl - 2, 0]
            assert res.hold[k0 + dl - 1 : k1, 0].all()
            # Frozen from the tick after the plant's report, until the link returns.
            assert res.frozen[k0 + dl : k1, 0].all()
        assert not res.hold[k1, 0]
    assert not res.hold[:, 1:].any()
