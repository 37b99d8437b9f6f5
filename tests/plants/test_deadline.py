"""Deadline monitoring: hold, zero and substitute on timeout."""

from __future__ import annotations

import numpy as np
import pytest

from plants.deadline import DeadlineMonitor

P = 10_000_000  # 10 ms


@pytest.mark.parametrize("action,expect", [("hold", 3.0), ("zero", 0.0), ("substitute", -1.5)])
def test_timeout_after_deadline_then_recovery(action, expect):
    m = DeadlineMonitor.start(1, 0, 3 * P, action, substitute=-1.5)
    assert m.update(0, np.array([True]), np.array([3.0]), 0)[0] == 3.0
    for k in (1, 2):  # missed, but within the deadline: the last value applies
        assert m.update(k * P, np.array([False]), np.array([9.0]), k)[0] == 3.0
        assert not m.timed_out[0]
    out = m.update(3 * P, np.array([False]), np.array([9.0]), 3)
    assert m.timed_out[0] and m.timeout_since_ns[0] == 3 * P
    assert out[0] == expect
    assert m.last_seq[0] == 0
    out = m.update(4 * P, np.array([True]), np.array([4.0]), 4)
    assert not m.timed_out[0] and out[0] == 4.0 and m.last_seq[0] == 4


def test_first_timeout_at_start_up():
    m = DeadlineMonitor.start(2, 0, 3 * P, "zero")
    for k in range(4):
        m.update(k * P, np.array([False, True]), np.array([1.0, 1.0]), k)
    assert m.timed_out.tolist() == [True, False]
    assert m.applied().tolist() == [0.0, 1.0]
