"""Metric definitions of SPEC 10 on hand-made signals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nvsc import dos
from nvsc.metrics import chattering_index, collisions, detection_latencies, gaps
from nvsc.setup import build_setup
from scenarios import load_scenario


def test_chattering_index_white_noise_and_smooth():
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(200_000, 1))
    assert chattering_index(noise)[0] == pytest.approx(np.sqrt(2), rel=0.01)
    t = np.linspace(0, 20, 2001)[:, None]
    assert chattering_index(np.sin(t))[0] < 0.02
    alt = np.where(np.arange(1000) % 2, 1.0, -1.0)[:, None]
    assert chattering_index(alt)[0] == pytest.approx(2.0, rel=1e-3)


@pytest.fixture(scope="module")
def setup3():
    return build_setup(
        load_scenario(
            "paper-nodos",
            [
                "platoon.n_followers=3",
                "platoon.initial_position_error_m=[]",
                "platoon.initial_velocity_error_mps=[]",
            ],
            env={},
        )
    )


def test_gaps_and_collisions(setup3):
    # Leader at 100, followers 11 m apart minus offsets: gaps 7 m; then vehicle 2 overtakes 1.
    t = np.array([0, 10, 20], dtype=np.int64) * 10**8
    x0 = np.array([[100.0, 0, 0]] * 3)
    x = np.zeros((3, 3, 3))
    x[:, :, 0] = [[89.0, 78.0, 67.0], [89.0, 86.0, 67.0], [89.0, 90.0, 67.0]]
    g = gaps(setup3, x0, x)
    assert g[0].tolist() == [7.0, 7.0, 7.0]
    assert g[1, 1] == pytest.approx(-1.0)
    cols = collisions(setup3, t, x0, x)
    assert cols[0] == {"t": 1.0, "i": 1, "j": 2}
    assert all(c["t"] >= 1.0 for c in cols)


def test_detection_latency():
    sch = dos.explicit_windows([[0.1, 0.5], [1.0, 1.02]])
    t = np.arange(200, dtype=np.int64) * 10_000_000
    hold = (t >= 130_000_000) & (t < 510_000_000)
    lat, undetected = detection_latencies(sch, t, hold)
    assert lat == [pytest.approx(0.03)]
    assert undetected == 1


def test_window_defaults_to_second_half(setup3):
    from nvsc.metrics import window_mask

    sc = setup3.scenario
    s2 = dataclasses.replace(
        setup3,
        scenario=dataclasses.replace(sc, metrics=dataclasses.replace(sc.metrics, window_s=[])),
    )
    m = window_mask(s2, s2.tick_ns)
    assert m.sum() == s2.n_ticks // 2


@pytest.mark.parametrize("logged", [1, 2, 5, 200, 201])
def test_a_run_cut_short_is_evaluated_over_two_samples_at_least(setup3, logged):
    # A bus run whose plant died at the window's start logged one sample inside it: the
    # chattering index of one sample is undefined, and a NaN has no JSON form in the log.
    from nvsc.metrics import window_mask

    t = setup3.tick_ns[:logged]
    m = window_mask(setup3, t)
    assert m.sum() >= min(2, logged)
    assert m[-1]
    inside = t >= setup3.tick_ns[setup3.n_ticks // 2]
    if inside.sum() >= 2:
        assert (m == inside).all()
    u = np.random.default_rng(0).normal(size=(logged, 3))
    assert np.isfinite(chattering_index(u[m])).all() == (logged >= 2)
