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
