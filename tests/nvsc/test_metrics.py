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


# -- the metrics taken tick by tick against a transcription over whole histories ----------


def _reference(setup, hist) -> dict:
    """The per-vehicle metrics of SPEC 10 transcribed over whole histories with numpy, as
    nvsc computed them before they were taken tick by tick (two-pass statistics, a sort of
    every tick's positions, masks over the histories)."""
    from nvsc.metrics import window_mask

    t_ns = hist.t_ns
    e = hist.x - hist.x0[:, None, :] - setup.delta[None]
    win = window_mask(setup, t_ns)
    ew = e[win]
    g = gaps(setup, hist.x0, hist.x)
    if hist.gap_min is not None and len(hist.gap_min) == len(g):
        g = np.minimum(g, hist.gap_min)
    p = np.concatenate([hist.x0[:, None, 0], hist.x[:, :, 0]], axis=1)
    order = np.argsort(-p, axis=1, kind="stable")
    ps = np.take_along_axis(p, order, axis=1)
    overlap = (ps - setup.lengths[order])[:, :-1] < ps[:, 1:]
    first: dict[tuple[int, int], float] = {}
    for k, slot in zip(*np.nonzero(overlap), strict=True):
        i, j = int(order[k, slot]), int(order[k, slot + 1])
        first.setdefault((min(i, j), max(i, j)), float(t_ns[k] / 1e9))
    for i in range(setup.n):
        t_touch = None
        if hist.contact_ns is not None and hist.contact_ns[i] >= 0:
            t_touch = float(hist.contact_ns[i] / 1e9)
        elif g[:, i].min() < 0:
            t_touch = float(t_ns[int(np.argmax(g[:, i] < 0))] / 1e9)
        if t_touch is not None:
            first[(i, i + 1)] = min(first.get((i, i + 1), np.inf), t_touch)
    u = hist.u_cmd[win]
    du = np.diff(u, axis=0)
    num = np.sqrt(np.mean(du**2, axis=0))
    den = np.sqrt(np.mean((u - u.mean(axis=0)) ** 2, axis=0))
    chat = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    return {
        "collisions": sorted((t, i, j) for (i, j), t in first.items()),
        "min_gap_m": g.min(axis=0),
        "rms_spacing_error_m": np.sqrt(np.mean(ew[:, :, 0] ** 2, axis=0)),
        "max_abs": np.abs(ew).max(axis=0),
        "chattering_index": chat,
        "window": (float(t_ns[win][0] / 1e9), float(t_ns[win][-1] / 1e9)),
    }


def _stream_cases() -> list[tuple[str, int, tuple[str, ...]]]:
    from scenarios import SCENARIOS

    big = ("platoon.n_followers=40", "topology.kind=TPF", "platoon.initial_position_error_m=[]",
           "platoon.initial_velocity_error_mps=[]")  # fmt: skip
    return [(name, 0, ()) for name in sorted(SCENARIOS)] + [
        ("paper-dos-zim", 5, ()),  # runs away inside its window (at 24 s): streamed
        ("paper-dos-zim", 9, ()),  # runs away before it (14.8 s): run again with histories
        ("paper-dos", 1, ("bus.quantise=true",)),  # the tick loop, not the kernel
        ("paper-dos", 0, big),
    ]


@pytest.mark.parametrize("name,seed,sets", _stream_cases())
def test_metrics_taken_tick_by_tick_equal_a_transcription_over_the_histories(name, seed, sets):
    from nvsc.metrics import History, compute_metrics
    from nvsc.sim import simulate

    setup = build_setup(load_scenario(name, sets, seed, env={}))
    res = simulate(setup, internals=False)
    hist = History.of(res)
    m = compute_metrics(setup, hist)
    ref = _reference(setup, hist)
    got = [(c["t"], c["i"], c["j"]) for c in m["collisions"]]
    assert got == ref["collisions"] and m["collided"] == bool(ref["collisions"])
    for key, want, nd in (("min_gap_m", ref["min_gap_m"], 4),
                          ("rms_spacing_error_m", ref["rms_spacing_error_m"], 6),
                          ("max_abs_spacing_error_m", ref["max_abs"][:, 0], 6),
                          ("max_abs_velocity_error_mps", ref["max_abs"][:, 1], 6),
                          ("max_abs_accel_error_mps2", ref["max_abs"][:, 2], 6),
                          ("chattering_index", ref["chattering_index"], 4)):  # fmt: skip
        vals = np.array([m[key][str(i + 1)] for i in range(setup.n)])
        # Rounded as the metrics are: a last digit may round the other way at the boundary.
        assert np.abs(vals - np.round(want, nd)).max() <= 1.01 * 10.0**-nd, key
        assert np.abs(vals - want).max() <= 0.51 * 10.0**-nd + 1e-9, key
    assert tuple(m["evaluation_window_s"]) == pytest.approx(ref["window"], abs=1e-9)
    # A run without histories (a sweep's) gives the same metrics, from its stream.
    lean = simulate(setup, histories=False)
    if lean.stream is not None:
        assert lean.x is None and lean.u_cmd is None and lean.gap_min is None
        assert lean.stream.ticks == len(lean.t_ns)
    drop = {"wall_s", "real_time_factor"}
    mine = {k: v for k, v in result_metrics_of(lean).items() if k not in drop}
    assert mine == {k: v for k, v in m.items() if k not in drop}
    if (name, seed) == ("paper-dos-zim", 9):
        assert lean.stream is None and lean.x is not None  # it stopped before its window


def result_metrics_of(res) -> dict:
    from nvsc.metrics import result_metrics

    return result_metrics(res)


def test_a_run_without_histories_keeps_one_row_and_refuses_to_be_a_history():
    from nvsc.metrics import History
    from nvsc.sim import simulate

    setup = build_setup(load_scenario("paper-dos", ("scenario.duration_s=2",
                                                    "metrics.window_s=[1,2]"), env={}))  # fmt: skip
    res = simulate(setup, histories=False)
    assert res.stream is not None and res.stream.ticks == setup.n_ticks
    assert res.stream.window_ticks == 100  # ticks 1.00 s .. 1.99 s (the run ends at 2 s)
    assert res.hold.shape == (setup.n_ticks, setup.n)
    with pytest.raises(ValueError, match="without histories"):
        History.of(res)
