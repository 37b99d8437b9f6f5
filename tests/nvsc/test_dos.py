"""Tests of nvsc.dos: schedules, constructors and the paper's Assumption 1/2 and Lemma 1."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from nvsc.dos import (
    Schedule,
    check_assumption1,
    check_assumption2,
    explicit_windows,
    lemma1_bound_s,
    lemma1_violations,
    periodic_random_duty,
    random_onoff,
    seconds_to_ns,
    summarize,
)
from nvsc.errors import NvscError, ScheduleError

NS = 1_000_000_000
FAST = settings(max_examples=100, deadline=None)


@st.composite
def windows_ns(draw: st.DrawFn, max_k: int = 12) -> NDArray[np.int64]:
    """Sorted, disjoint, non-touching windows (ns) on a 1 ms grid with a random origin."""
    k = draw(st.integers(0, max_k))
    gaps = draw(st.lists(st.integers(1, 3000), min_size=k, max_size=k))
    durs = draw(st.lists(st.integers(1, 2000), min_size=k, max_size=k))
    t = draw(st.integers(0, 10_000)) * 1_000_000
    rows = []
    for gap, dur in zip(gaps, durs, strict=True):
        t += gap * 1_000_000
        rows.append((t, t + dur * 1_000_000))
        t += dur * 1_000_000
    return np.array(rows, dtype=np.int64).reshape(-1, 2)


# --- Schedule ----------------------------------------------------------------------------


def test_schedule_rejects_malformed_arrays() -> None:
    with pytest.raises(ScheduleError, match="int64"):
        Schedule(np.array([[0.0, 1.0]]))
    with pytest.raises(ScheduleError, match=r"shape \(k, 2\)"):
        Schedule(np.zeros((2, 3), dtype=np.int64))
    with pytest.raises(ScheduleError, match=r"window 0 \[5, 5\)"):
        Schedule(np.array([[5, 5]], dtype=np.int64))
    with pytest.raises(ScheduleError, match="window 1"):
        Schedule(np.array([[0, 10], [5, 20]], dtype=np.int64))  # overlap
    with pytest.raises(ScheduleError, match="window 1"):
        Schedule(np.array([[0, 10], [10, 20]], dtype=np.int64))  # touching
    with pytest.raises(ScheduleError, match="window 1"):
        Schedule(np.array([[30, 40], [0, 10]], dtype=np.int64))  # unsorted
    assert issubclass(ScheduleError, NvscError)


def test_schedule_is_immutable_and_copies_input() -> None:
    src = np.array([[0, 10], [20, 30]], dtype=np.int64)
    sched = Schedule(src)
    src[0, 0] = 5
    assert sched.windows_ns[0, 0] == 0
    assert src.flags.writeable
    with pytest.raises(ValueError):
        sched.windows_ns[0, 0] = 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        sched.windows_ns = src  # type: ignore[misc]
    assert sched == Schedule(np.array([[0, 10], [20, 30]], dtype=np.int64))
    assert hash(sched) == hash(Schedule(np.array([[0, 10], [20, 30]], dtype=np.int64)))


def test_schedule_basics() -> None:
    sched = Schedule(np.array([[10, 20], [30, 35]], dtype=np.int64))
    assert sched.n_windows == 2
    assert sched.longest_ns == 10
    np.testing.assert_array_equal(sched.onsets_ns(), [10, 30])
    assert sched.active(10) is True
    assert sched.active(20) is False
    assert sched.active(9) is False
    assert sched.active(np.int64(34)) is True
    np.testing.assert_array_equal(
        sched.active(np.array([[0, 10], [19, 20]], dtype=np.int64)),
        [[False, True], [True, False]],
    )
    assert sched.attacked_ns(15, 32) == 7
    assert sched.attacked_ns(0, 100) == 15
    assert sched.attacked_ns(20, 30) == 0
    assert sched.attacked_ns(12, 12) == 0
    np.testing.assert_array_equal(sched.clipped(15, 32).windows_ns, [[15, 20], [30, 32]])
    assert sched.clipped(20, 30).n_windows == 0
    with pytest.raises(ScheduleError, match="t1_ns must be >= t0_ns"):
        sched.attacked_ns(5, 4)
    empty = Schedule.empty()
    assert empty.n_windows == 0
    assert empty.longest_ns == 0
    assert empty.active(3) is False
    assert empty.active(np.arange(4, dtype=np.int64)).shape == (4,)
    assert empty.attacked_ns(0, 10) == 0


def _brute_attacked(w: NDArray[np.int64], t0: int, t1: int) -> int:
    return sum(max(0, min(int(e), t1) - max(int(s), t0)) for s, e in w)


@FAST
@given(w=windows_ns(), data=st.data())
def test_active_and_attacked_match_brute_force(w: NDArray[np.int64], data: st.DataObject) -> None:
    sched = Schedule(w)
    lo = int(w[0, 0]) - 5_000_000 if len(w) else 0
    hi = int(w[-1, 1]) + 5_000_000 if len(w) else 10_000_000
    pts = set(data.draw(st.lists(st.integers(lo, hi), max_size=30)))
    pts.update(int(x) + d for x in w.ravel() for d in (-1, 0, 1))
    t = np.array(sorted(pts), dtype=np.int64)
    expected = np.array([any(s <= x < e for s, e in w) for x in t], dtype=np.bool_)
    np.testing.assert_array_equal(sched.active(t), expected)
    for x, exp in zip(t[:10], expected[:10], strict=True):
        assert sched.active(int(x)) is bool(exp)
    t0 = data.draw(st.integers(lo, hi))
    t1 = data.draw(st.integers(t0, hi))
    assert sched.attacked_ns(t0, t1) == _brute_attacked(w, t0, t1)
    clip = sched.clipped(t0, t1)
    assert clip.attacked_ns(lo, hi) == _brute_attacked(w, t0, t1)
    assert np.all(clip.windows_ns >= t0) and np.all(clip.windows_ns <= t1)


# --- explicit_windows --------------------------------------------------------------------


def test_explicit_windows_sorts_and_merges() -> None:
    sched = explicit_windows([[3.0, 4.0], [0.5, 1.0], [1.0, 1.5]])
    np.testing.assert_array_equal(sched.windows_ns, [[NS // 2, 3 * NS // 2], [3 * NS, 4 * NS]])
    assert explicit_windows([]) == Schedule.empty()


def test_explicit_windows_errors_name_the_window() -> None:
    with pytest.raises(ScheduleError, match=r"window 2 \[1\.5, 3\.0\] s overlaps window 0"):
        explicit_windows([[1.0, 2.0], [5.0, 6.0], [1.5, 3.0]])
    with pytest.raises(ScheduleError, match=r"window 1 \[2\.0, 2\.0\] s must have start < end"):
        explicit_windows([[0.0, 1.0], [2.0, 2.0]])
    with pytest.raises(ScheduleError, match=r"window 0 \[3\.0, 1\.0\]"):
        explicit_windows([[3.0, 1.0]])
    with pytest.raises(ScheduleError, match=r"window 0 \[-1\.0, 1\.0\] s starts before 0"):
        explicit_windows([[-1.0, 1.0]])
    with pytest.raises(ScheduleError, match="window 0 end_s must be finite"):
        explicit_windows([[0.0, math.inf]])
    with pytest.raises(ScheduleError, match="pair"):
        explicit_windows([[0.0, 1.0, 2.0]])


def test_seconds_to_ns() -> None:
    assert seconds_to_ns(0.1) == 100_000_000
    assert seconds_to_ns(1.0000000004) == 1_000_000_000
    assert seconds_to_ns(1.0000000006) == 1_000_000_001
    assert isinstance(seconds_to_ns(2.5), int)
    with pytest.raises(ScheduleError, match="t_s must be finite"):
        seconds_to_ns(math.nan)


# --- periodic_random_duty ----------------------------------------------------------------


@FAST
@given(
    period=st.floats(0.05, 2.0),
    d=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)).map(sorted),
    start=st.floats(0.0, 5.0),
    span=st.floats(0.0, 20.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_periodic_random_duty_properties(
    period: float, d: list[float], start: float, span: float, seed: int
) -> None:
    duty_min, duty_max = d
    end = start + span
    sched = periodic_random_duty(
        period, duty_min, duty_max, start, end, np.random.default_rng(seed)
    )
    again = periodic_random_duty(
        period, duty_min, duty_max, start, end, np.random.default_rng(seed)
    )
    assert sched == again
    p_ns, s_ns, e_ns = seconds_to_ns(period), seconds_to_ns(start), seconds_to_ns(end)
    w = sched.windows_ns
    assert np.all(w >= s_ns) and np.all(w <= e_ns)
    assert np.all((w[:, 0] - s_ns) % p_ns == 0)
    for k in range(-(-(e_ns - s_ns) // p_ns)):
        p0 = s_ns + k * p_ns
        p1 = min(p0 + p_ns, e_ns)
        on = sched.attacked_ns(p0, p1)
        # The on time is a prefix of the period ...
        assert sched.attacked_ns(p0, p0 + on) == on
        if p1 - p0 == p_ns:
            # ... of duty * period, to 1 ns, for every unclipped period.
            assert duty_min * p_ns - 1 <= on <= duty_max * p_ns + 1
        else:
            assert on <= duty_max * p_ns + 1


def test_periodic_random_duty_seeds_and_edge_duties() -> None:
    a = periodic_random_duty(1.0, 0.1, 0.9, 0.0, 50.0, np.random.default_rng(1))
    b = periodic_random_duty(1.0, 0.1, 0.9, 0.0, 50.0, np.random.default_rng(2))
    assert a != b
    assert a.n_windows == 50
    full = periodic_random_duty(1.0, 1.0, 1.0, 2.0, 7.5, np.random.default_rng(0))
    np.testing.assert_array_equal(full.windows_ns, [[2 * NS, 15 * NS // 2]])
    assert periodic_random_duty(1.0, 0.0, 0.0, 0.0, 10.0, np.random.default_rng(0)).n_windows == 0
    fixed = periodic_random_duty(2.0, 0.25, 0.25, 1.0, 6.0, np.random.default_rng(0))
    np.testing.assert_array_equal(
        fixed.windows_ns, [[1 * NS, 3 * NS // 2], [3 * NS, 7 * NS // 2], [5 * NS, 11 * NS // 2]]
    )
    assert periodic_random_duty(1.0, 0.5, 0.5, 3.0, 3.0, np.random.default_rng(0)).n_windows == 0


def test_periodic_random_duty_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ScheduleError, match=r"period_s must be > 0, got -1\.0"):
        periodic_random_duty(-1.0, 0.1, 0.2, 0.0, 1.0, rng)
    with pytest.raises(ScheduleError, match=r"duty_min=0\.5, duty_max=0\.2"):
        periodic_random_duty(1.0, 0.5, 0.2, 0.0, 1.0, rng)
    with pytest.raises(ScheduleError, match=r"duty_max=1\.5"):
        periodic_random_duty(1.0, 0.5, 1.5, 0.0, 1.0, rng)
    with pytest.raises(ScheduleError, match=r"duty_min=-0\.1"):
        periodic_random_duty(1.0, -0.1, 0.5, 0.0, 1.0, rng)
    with pytest.raises(ScheduleError, match=r"end_s must be >= start_s, got start_s=2\.0"):
        periodic_random_duty(1.0, 0.1, 0.2, 2.0, 1.0, rng)
    with pytest.raises(ScheduleError, match="start_s must be >= 0"):
        periodic_random_duty(1.0, 0.1, 0.2, -2.0, 1.0, rng)
    with pytest.raises(ScheduleError, match="period_s must be finite"):
        periodic_random_duty(math.inf, 0.1, 0.2, 0.0, 1.0, rng)


# --- random_onoff ------------------------------------------------------------------------


@FAST
@given(
    mean_off=st.floats(0.01, 3.0),
    off_min=st.floats(0.0, 1.0),
    on=st.tuples(st.floats(0.001, 2.0), st.floats(0.001, 2.0)).map(sorted),
    start=st.floats(0.0, 5.0),
    span=st.floats(0.0, 30.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_random_onoff_properties(
    mean_off: float, off_min: float, on: list[float], start: float, span: float, seed: int
) -> None:
    on_min, on_max = on
    end = start + span
    args = (mean_off, on_min, on_max, start, end)
    sched = random_onoff(*args, np.random.default_rng(seed), off_min_s=off_min)
    assert sched == random_onoff(*args, np.random.default_rng(seed), off_min_s=off_min)
    s_ns, e_ns = seconds_to_ns(start), seconds_to_ns(end)
    w = sched.windows_ns
    assert np.all(w >= s_ns) and np.all(w <= e_ns)
    dur = w[:, 1] - w[:, 0]
    unclipped = dur if sched.n_windows == 0 or w[-1, 1] < e_ns else dur[:-1]
    assert np.all(unclipped >= seconds_to_ns(on_min) - 1)
    assert np.all(dur <= seconds_to_ns(on_max) + 1)
    if sched.n_windows:
        # Starts in the off state: the first onset is at least off_min after start.
        assert w[0, 0] - s_ns >= seconds_to_ns(off_min) - 1
        gaps = w[1:, 0] - w[:-1, 1]
        assert np.all(gaps >= seconds_to_ns(off_min) - 1)


def test_random_onoff_constant_off_and_seeds() -> None:
    # mean_off <= off_min: constant off of 1 s, on of exactly 0.5 s.
    sched = random_onoff(0.5, 0.5, 0.5, 0.0, 4.0, np.random.default_rng(3), off_min_s=1.0)
    np.testing.assert_array_equal(sched.windows_ns, [[NS, 3 * NS // 2], [5 * NS // 2, 3 * NS]])
    a = random_onoff(1.0, 0.1, 0.5, 0.0, 100.0, np.random.default_rng(1))
    b = random_onoff(1.0, 0.1, 0.5, 0.0, 100.0, np.random.default_rng(2))
    assert a != b
    # Many windows exercise the batch loop; mean cycle is 1.3 s.
    long = random_onoff(1.0, 0.1, 0.5, 0.0, 3000.0, np.random.default_rng(4))
    assert 2000 < long.n_windows < 2600
    assert random_onoff(1.0, 0.1, 0.5, 2.0, 2.0, np.random.default_rng(0)).n_windows == 0


def test_random_onoff_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ScheduleError, match=r"mean_off_s must be > 0, got 0\.0"):
        random_onoff(0.0, 0.1, 0.2, 0.0, 1.0, rng)
    with pytest.raises(ScheduleError, match=r"on_min_s=0\.3, on_max_s=0\.2"):
        random_onoff(1.0, 0.3, 0.2, 0.0, 1.0, rng)
    with pytest.raises(ScheduleError, match=r"off_min_s must be >= 0, got -1\.0"):
        random_onoff(1.0, 0.1, 0.2, 0.0, 1.0, rng, off_min_s=-1.0)
    with pytest.raises(ScheduleError, match="end_s must be >= start_s"):
        random_onoff(1.0, 0.1, 0.2, 3.0, 1.0, rng)


# --- Assumption 1 ------------------------------------------------------------------------


def test_assumption1_hand_computed() -> None:
    spread = explicit_windows([[0.0, 0.1], [1.0, 1.1], [2.0, 2.1]])
    rep = check_assumption1(spread, n0=1.0, tau_d_s=0.5)
    # All three: 3 - 2/0.5 = -1; any pair: 2 - 1/0.5 = 0; one window alone: 1.
    assert rep.n0_required == pytest.approx(1.0)
    assert rep.holds
    assert rep.worst_interval_s == (0.0, 0.0)
    assert not check_assumption1(spread, n0=0.5, tau_d_s=0.5).holds

    burst = explicit_windows([[0.0, 0.05], [0.1, 0.15], [0.3, 0.35], [10.0, 10.1]])
    rep = check_assumption1(burst, n0=2.0, tau_d_s=1.0)
    assert rep.n0_required == pytest.approx(3.0 - 0.3)
    assert rep.worst_interval_s == pytest.approx((0.0, 0.3))
    assert not rep.holds
    assert check_assumption1(burst, n0=2.7, tau_d_s=1.0).holds
    assert (rep.n0, rep.tau_d_s) == (2.0, 1.0)

    empty = check_assumption1(Schedule.empty(), n0=0.0, tau_d_s=1.0)
    assert empty.holds and empty.n0_required == 0.0 and empty.worst_interval_s is None


def test_assumption1_errors() -> None:
    with pytest.raises(ScheduleError, match=r"tau_d_s must be > 0, got 0\.0"):
        check_assumption1(Schedule.empty(), n0=1.0, tau_d_s=0.0)
    with pytest.raises(ScheduleError, match=r"n0 must be >= 0, got -1\.0"):
        check_assumption1(Schedule.empty(), n0=-1.0, tau_d_s=1.0)


def _a1_pairs(onsets: NDArray[np.int64], tau_d_ns: float) -> float:
    """max over a<=b of (onsets counted in [s_a, s_b]) - (s_b - s_a) / tau_D, by counting."""
    best = 0.0
    for i, sa in enumerate(onsets):
        for sb in onsets[i:]:
            count = int(np.sum((onsets >= sa) & (onsets <= sb)))
            best = max(best, count - float(sb - sa) / tau_d_ns)
    return best


@FAST
@given(w=windows_ns(), tau_d=st.floats(0.01, 20.0), data=st.data())
def test_assumption1_matches_brute_force(
    w: NDArray[np.int64], tau_d: float, data: st.DataObject
) -> None:
    sched = Schedule(w)
    rep = check_assumption1(sched, n0=0.0, tau_d_s=tau_d)
    onsets = w[:, 0]
    tau_d_ns = tau_d * NS
    assert rep.n0_required == pytest.approx(_a1_pairs(onsets, tau_d_ns), abs=1e-9)
    if len(w) == 0:
        return
    tau_s, t_s = rep.worst_interval_s  # type: ignore[misc]
    tau_ns, t_ns = seconds_to_ns(tau_s), seconds_to_ns(t_s)
    count = int(np.sum((onsets >= tau_ns) & (onsets <= t_ns)))
    assert count - (t_ns - tau_ns) / tau_d_ns == pytest.approx(rep.n0_required, abs=1e-9)
    # No real interval [tau, t) on a grid exceeds the supremum.
    lo, hi = int(w[0, 0]) - 10_000_000, int(w[-1, 1]) + 10_000_000
    grid = np.unique(np.concatenate([onsets, onsets + 1, onsets - 1, np.linspace(lo, hi, 25)]))
    grid = grid.astype(np.int64)
    n_before = np.searchsorted(onsets, grid, side="left")  # onsets < x
    n = n_before[None, :] - n_before[:, None]  # onsets in [tau, t)
    length = (grid[None, :] - grid[:, None]) / tau_d_ns
    mask = grid[None, :] > grid[:, None]
    assert np.all((n - length)[mask] <= rep.n0_required + 1e-9)
    # With n0 = n0_required the check holds; a little less fails.
    assert check_assumption1(sched, rep.n0_required, tau_d).holds
    assert not check_assumption1(sched, max(0.0, rep.n0_required - 1e-6), tau_d).holds


def test_assumption1_large_schedule_matches_quadratic() -> None:
    sched = random_onoff(0.2, 0.01, 0.05, 0.0, 700.0, np.random.default_rng(7))
    assert sched.n_windows > 2500
    s = sched.onsets_ns().astype(np.float64)
    tau_d_ns = 0.3 * NS
    k = np.arange(s.size)
    val = (k[None, :] - k[:, None] + 1) - (s[None, :] - s[:, None]) / tau_d_ns
    expected = float(np.max(np.where(k[None, :] >= k[:, None], val, -np.inf)))
    assert check_assumption1(sched, 0.0, 0.3).n0_required == pytest.approx(expected, abs=1e-9)


# --- Assumption 2 ------------------------------------------------------------------------


def test_assumption2_hand_computed() -> None:
    sched = explicit_windows([[0.0, 1.0], [2.0, 3.0]])
    rep = check_assumption2(sched, T=2.0)
    # Single window: 1 - 1/2; both: 2 - 3/2; either way 0.5 s.
    assert rep.kappa_required_s == pytest.approx(0.5)
    assert not rep.holds  # the paper's literal kappa = 0
    assert rep.worst_interval_s == (0.0, 1.0)
    assert (rep.T, rep.kappa_s) == (2.0, 0.0)
    assert check_assumption2(sched, T=2.0, kappa_s=0.5).holds
    assert not check_assumption2(sched, T=2.0, kappa_s=0.49).holds
    one = check_assumption2(sched, T=1.0)
    assert one.holds and one.kappa_required_s == 0.0

    # Close windows: the pair beats each single window: 1.5 - 1.6/4 = 1.1 > 0.75.
    close = explicit_windows([[0.0, 1.0], [1.1, 1.6], [9.0, 9.2]])
    rep = check_assumption2(close, T=4.0)
    assert rep.kappa_required_s == pytest.approx(1.1)
    assert rep.worst_interval_s == pytest.approx((0.0, 1.6))

    empty = check_assumption2(Schedule.empty(), T=3.0)
    assert empty.holds and empty.kappa_required_s == 0.0 and empty.worst_interval_s is None


def test_assumption2_errors() -> None:
    with pytest.raises(ScheduleError, match=r"T must be >= 1, got 0\.5"):
        check_assumption2(Schedule.empty(), T=0.5)
    with pytest.raises(ScheduleError, match=r"kappa_s must be >= 0, got -0\.1"):
        check_assumption2(Schedule.empty(), T=2.0, kappa_s=-0.1)
    with pytest.raises(ScheduleError, match="T must be finite"):
        check_assumption2(Schedule.empty(), T=math.inf)


@FAST
@given(w=windows_ns(), t_ratio=st.floats(1.0, 10.0), data=st.data())
def test_assumption2_matches_brute_force(
    w: NDArray[np.int64], t_ratio: float, data: st.DataObject
) -> None:
    sched = Schedule(w)
    rep = check_assumption2(sched, T=t_ratio)
    best = 0.0
    for i in range(len(w)):
        for j in range(i, len(w)):
            t0, t1 = int(w[i, 0]), int(w[j, 1])
            best = max(best, (_brute_attacked(w, t0, t1) - (t1 - t0) / t_ratio) / NS)
    assert rep.kappa_required_s == pytest.approx(best, abs=1e-9)
    if len(w) == 0:
        return
    tau_s, t_s = rep.worst_interval_s  # type: ignore[misc]
    t0, t1 = seconds_to_ns(tau_s), seconds_to_ns(t_s)
    worst = (_brute_attacked(w, t0, t1) - (t1 - t0) / t_ratio) / NS
    assert max(0.0, worst) == pytest.approx(rep.kappa_required_s, abs=1e-9)
    # Arbitrary grid intervals never exceed the supremum.
    lo, hi = int(w[0, 0]) - 10_000_000, int(w[-1, 1]) + 10_000_000
    pts = data.draw(st.lists(st.integers(lo, hi), min_size=2, max_size=12, unique=True))
    for t0 in pts:
        for t1 in pts:
            if t1 > t0:
                val = (_brute_attacked(w, t0, t1) - (t1 - t0) / t_ratio) / NS
                assert val <= rep.kappa_required_s + 1e-9
    assert check_assumption2(sched, t_ratio, rep.kappa_required_s).holds


def test_assumption2_large_schedule_matches_quadratic() -> None:
    sched = random_onoff(0.2, 0.01, 0.05, 0.0, 700.0, np.random.default_rng(8))
    w = sched.windows_ns.astype(np.float64)
    cum = np.concatenate([[0.0], np.cumsum(w[:, 1] - w[:, 0])])
    attacked = cum[None, 1:] - cum[:-1, None]  # [a, b]
    length = w[None, :, 1] - w[:, None, 0]
    upper = np.triu(np.ones((len(w), len(w)), dtype=np.bool_))
    expected = max(0.0, float(np.max((attacked - length / 5.0)[upper])) / NS)
    rep = check_assumption2(sched, T=5.0)
    assert rep.kappa_required_s == pytest.approx(expected, abs=1e-9)


# --- Lemma 1 and summary -----------------------------------------------------------------


def test_lemma1_bound_and_violations() -> None:
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -10.0]])
    norm = np.linalg.norm(a, 2)
    bound = lemma1_bound_s(a, 1.0)
    assert bound == pytest.approx(np.log(1.0 + norm) / norm, rel=1e-12)
    assert lemma1_bound_s(a, 0.5) == pytest.approx(np.log(1.0 + 0.5 * norm) / norm, rel=1e-12)
    assert lemma1_bound_s(np.zeros((3, 3)), 0.7) == 0.7
    sched = explicit_windows(
        [[0.0, bound / 2], [1.0, 1.0 + 2 * bound], [5.0, 5.0 + bound * 0.99], [9.0, 10.0]]
    )
    assert lemma1_violations(sched, bound) == [
        pytest.approx((1.0, 1.0 + 2 * bound)),
        (9.0, 10.0),
    ]
    assert lemma1_violations(Schedule.empty(), bound) == []
    with pytest.raises(ScheduleError, match=r"gamma1 must be > 0, got 0\.0"):
        lemma1_bound_s(a, 0.0)
    with pytest.raises(ScheduleError, match="square"):
        lemma1_bound_s(np.zeros((2, 3)), 1.0)
    with pytest.raises(ScheduleError, match="bound_s must be >= 0"):
        lemma1_violations(sched, -1.0)


def test_summarize() -> None:
    sched = explicit_windows([[1.0, 2.0], [3.0, 6.0], [8.0, 8.5]])
    s = summarize(sched, 0, 5 * NS)
    assert s.attacked_fraction == pytest.approx(3.0 / 5.0)
    assert s.n_windows == 2
    assert s.longest_window_s == pytest.approx(2.0)
    s = summarize(sched, 0, 10 * NS)
    assert (s.attacked_fraction, s.n_windows, s.longest_window_s) == (0.45, 3, 3.0)
    assert summarize(Schedule.empty(), 0, NS).attacked_fraction == 0.0
    with pytest.raises(ScheduleError, match="non-empty"):
        summarize(sched, NS, NS)
