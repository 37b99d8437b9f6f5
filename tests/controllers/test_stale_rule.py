"""The stale-measurement rule's pieces: dead reckoning and the re-normalised weights."""

from __future__ import annotations

import numpy as np

from controllers.nvsc import NvscConfig, consensus_weights, heard_view, predict_heard


def test_predict_heard_is_constant_acceleration_then_constant_velocity() -> None:
    x = np.array([[0.0, 20.0, 2.0], [5.0, 10.0, -1.0]])
    out = predict_heard(x, np.array([0, 10]), 0.01, 5)
    np.testing.assert_array_equal(out[0], x[0])  # fresh: untouched
    t_a, t = 0.05, 0.1
    v_end = 10.0 - 1.0 * t_a
    assert out[1, 0] == np.float64(5.0 + 10.0 * t_a - 0.5 * t_a**2 + v_end * (t - t_a))
    assert out[1, 1] == v_end and out[1, 2] == 0.0


def test_weights_keep_the_in_degree_and_fall_back_to_the_leader() -> None:
    alpha = np.array([[1.0, 0.0, 1.0, 1.0], [0.0, 0.0, 2.0, 0.0]])
    keep = np.array([True, True, False, True])
    w = consensus_weights(alpha, keep)
    np.testing.assert_allclose(w.sum(axis=1), alpha.sum(axis=1))
    np.testing.assert_allclose(w[0], [1.5, 0.0, 0.0, 1.5])
    np.testing.assert_allclose(w[1], [2.0, 0.0, 0.0, 0.0])  # only the leader is left
    assert consensus_weights(alpha, np.ones(4, bool)) is alpha


def test_heard_view_times_out_neighbours_and_flags_the_own_state() -> None:
    cfg = NvscConfig(neighbour_timeout_s=0.05)
    alpha = np.array([[1.0, 0.0, 1.0]])
    x = np.zeros((3, 3))
    v = heard_view(cfg, alpha, np.array([1]), x, np.array([0, 1, 6]), 0.01)
    assert not v.own_fresh[0]
    np.testing.assert_allclose(v.weights, [[2.0, 0.0, 0.0]])
    v = heard_view(cfg, alpha, np.array([1]), x, np.array([0, 0, 5]), 0.01)
    assert v.own_fresh[0] and v.weights is alpha


# --- The compiled pieces against the numpy forms they replaced -----------------------------
# (transcriptions of controllers/nvsc.py at e9e86c2; the whole-run kernel calls the compiled
# ones, so a state-attacked run must add in numpy's order: its pairwise sums included.)


def _ref_predict(x, age_ticks, period_s, horizon_ticks):
    out = np.array(x, dtype=np.float64, copy=True)
    old = age_ticks > 0
    if not old.any():
        return out
    t = age_ticks[old] * period_s
    ta = np.minimum(age_ticks[old], horizon_ticks) * period_s
    p, v, a = x[old, 0], x[old, 1], x[old, 2]
    v_end = v + a * ta
    out[old, 0] = p + v * ta + 0.5 * a * ta * ta + v_end * (t - ta)
    out[old, 1] = v_end
    out[old, 2] = np.where(age_ticks[old] > horizon_ticks, 0.0, a)
    return out


def _ref_weights(alpha_rows, keep):
    if keep[1:].all():
        return alpha_rows
    mask = keep.copy()
    mask[0] = True
    s = alpha_rows.sum(axis=1)
    w = alpha_rows * mask[None, :]
    kept = w.sum(axis=1)
    out = w * np.where(kept > 0, s / np.where(kept > 0, kept, 1.0), 0.0)[:, None]
    empty = kept <= 0
    out[empty, 0] = s[empty]
    return out


from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402


@given(data=st.data(), n=st.integers(1, 4),
       # up to 1100 columns: rows past 128 and 256 entries take numpy's halving
       m=st.one_of(st.integers(1, 20), st.integers(120, 140), st.integers(250, 1100)))  # fmt: skip
def test_the_compiled_weights_equal_numpys_bit_for_bit(data, n, m) -> None:
    from controllers.nvsc import _row_sum

    scale = data.draw(st.sampled_from([1e-3, 1.0, 7.0, 1e3]))
    alpha = data.draw(arrays(np.float64, (n, m), elements=st.floats(0, 1))) * scale
    alpha *= data.draw(arrays(np.bool_, (n, m)))
    keep = data.draw(arrays(np.bool_, m))
    with np.errstate(all="ignore"):  # (a denormal weight kept alone: inf and NaN, both ways)
        got, want = consensus_weights(alpha, keep), _ref_weights(alpha, keep)
    num = ~np.isnan(want)
    assert np.array_equal(got, want, equal_nan=True)
    assert np.array_equal(np.signbit(got[num]), np.signbit(want[num]))
    sums = alpha.sum(axis=1)
    assert all(_row_sum(alpha, i) == sums[i] for i in range(n))


@given(x=arrays(np.float64, (6, 3), elements=st.floats(-1e4, 1e4)),
       age=arrays(np.int64, 6, elements=st.integers(0, 200)),
       period=st.sampled_from([0.01, 0.02, 0.05]), horizon=st.integers(1, 60))  # fmt: skip
def test_the_compiled_prediction_equals_numpys_bit_for_bit(x, age, period, horizon) -> None:
    got, want = predict_heard(x, age, period, horizon), _ref_predict(x, age, period, horizon)
    assert np.array_equal(got, want, equal_nan=True)
    num = ~np.isnan(want)
    assert np.array_equal(np.signbit(got[num]), np.signbit(want[num]))


def test_a_late_own_sample_starts_the_prediction_again_from_it() -> None:
    """A stale own state is predicted from the newest sample the controller has: a sample
    that comes late (newer than the one the prediction ran from) replaces the chain, one
    period's prediction from it; without one (a drop) the chain goes on from itself."""
    import copy

    from controllers.nvsc import NvscController, TickInputs, design

    cfg = NvscConfig(neurons=4, centres_range=((0.0, 100.0), (0.0, 40.0), (-5.0, 5.0)))
    d = design(cfg, np.array([0.3]), 0.1, np.array([1.0]), np.array([[-11.0, 0.0, 0.0]]))
    ctrl = NvscController(d, 0.01)
    x0 = np.array([0.0, 20.0, 0.0])
    st = ctrl.initial_state(np.array([[-11.0, 20.0, 0.0]]))

    def step(state, k, x, age):
        fresh = np.array([age == 0])
        ctrl.step(state, TickInputs(np.array([x]), x0 + np.array([20.0 * 0.01 * k, 0, 0]), 0.0,
                                    np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, bool),
                                    np.full(1, k - 1), np.zeros(1), k, fresh,
                                    np.array([age], np.int64)))  # fmt: skip

    xs = [np.array([-11.0 + 20.0 * 0.01 * k, 20.0, 0.0]) for k in range(7)]
    for k in range(5):
        step(st, k, xs[k], 0)
    assert st.anchor[0] == 4
    step(st, 5, xs[4], 1)  # tick 5's sample does not come: tick 4's, one period old
    assert st.anchor[0] == 4  # nothing newer: the chain went on from itself
    chain5 = st.x_meas[0].copy()
    late, dropped = st, copy.deepcopy(st)
    sample = chain5 + np.array(
        [1.0, 0.0, 0.0]
    )  # tick 5's sample comes at tick 6, 1 m ahead of the chain
    step(late, 6, sample, 1)
    step(dropped, 6, xs[4], 2)
    assert late.anchor[0] == 5 and dropped.anchor[0] == 4
    # A position offset is carried unchanged by the kinematics: the chains differ by it.
    assert abs((late.x_meas[0, 0] - dropped.x_meas[0, 0]) - 1.0) < 1e-9
    np.testing.assert_allclose(late.x_meas[0, 1:], dropped.x_meas[0, 1:], atol=1e-9)
