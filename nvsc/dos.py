"""DoS attack schedules for one link and the paper's checks on them.

A DoS attack blocks a link during a union of half-open windows ``Xi(tau, t)``.  A
:class:`Schedule` holds those windows as integer nanoseconds; constructors build one from
explicit windows, a rectangular wave with a random duty cycle, or an alternating on/off
renewal process.

The paper constrains an attack by

* Assumption 1 (frequency): the number of onsets ``n(tau, t)`` in ``[tau, t)`` satisfies
  ``n(tau, t) <= n0 + (t - tau) / tau_D`` for all ``tau < t``;
* Assumption 2 (energy): the attacked time ``|Xi(tau, t)|`` in ``[tau, t)`` satisfies
  ``|Xi(tau, t)| <= kappa + (t - tau) / T`` for all ``tau < t``.  The paper writes it with
  ``kappa = 0``, which no non-empty schedule meets for ``T > 1``, so the checker takes
  ``kappa`` (default 0, the literal form) and reports the smallest one that would do;
* Lemma 1: every window is no longer than ``Delta = ln(1 + gamma1 ||A||) / ||A||``.

Both assumption checks are exact suprema over all intervals, computed in O(k) for ``k``
windows with a running maximum.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import NDArray

from nvsc.errors import ScheduleError

_NS_PER_S = 1_000_000_000
#: Draws per batch in :func:`random_onoff`; fixed so a seed always yields the same schedule.
_ONOFF_BATCH = 1024
#: Slack on the ``holds`` comparisons of both assumption checks.
_HOLDS_TOL = 1e-12


def _finite(name: str, value: float) -> float:
    """Return ``value`` as a float, or raise :class:`ScheduleError` naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ScheduleError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(x):
        raise ScheduleError(f"{name} must be finite, got {x!r}")
    return x


def _positive(name: str, value: float) -> float:
    x = _finite(name, value)
    if x <= 0.0:
        raise ScheduleError(f"{name} must be > 0, got {x!r}")
    return x


def _non_negative(name: str, value: float) -> float:
    x = _finite(name, value)
    if x < 0.0:
        raise ScheduleError(f"{name} must be >= 0, got {x!r}")
    return x


def _as_int(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ScheduleError(f"{name} must be an integer number of ns, got {value!r}")
    return int(value)


def _interval(t0_ns: int, t1_ns: int) -> tuple[int, int]:
    t0 = _as_int("t0_ns", t0_ns)
    t1 = _as_int("t1_ns", t1_ns)
    if t1 < t0:
        raise ScheduleError(f"t1_ns must be >= t0_ns, got [{t0}, {t1})")
    return t0, t1


def seconds_to_ns(t_s: float) -> int:
    """Convert a time to integer nanoseconds, rounding to the nearest one.

    Parameters
    ----------
    t_s
        Time (s); must be finite.

    Returns
    -------
    int
        Time (ns).
    """
    return round(_finite("t_s", t_s) * _NS_PER_S)


def _merge_touching(windows: NDArray[np.int64]) -> NDArray[np.int64]:
    """Merge sorted, non-overlapping windows that touch (``end_i == start_{i+1}``)."""
    if windows.shape[0] < 2:
        return windows
    # A row opens a new merged window unless it starts exactly where the previous one ended.
    opens = np.ones(windows.shape[0], dtype=np.bool_)
    opens[1:] = windows[1:, 0] != windows[:-1, 1]
    first = np.flatnonzero(opens)
    last = np.append(first[1:] - 1, windows.shape[0] - 1)
    return np.column_stack((windows[first, 0], windows[last, 1])).astype(np.int64)


@dataclass(frozen=True, eq=False)
class Schedule:
    """DoS windows on one link.

    Parameters
    ----------
    windows_ns
        Shape ``(k, 2)`` int64 array of half-open windows ``[start_ns, end_ns)`` (ns), sorted,
        each with ``start < end``, neither overlapping nor touching (constructors merge
        touching windows).  The instance keeps a read-only copy.

    Raises
    ------
    ScheduleError
        If ``windows_ns`` is not such an array.
    """

    windows_ns: NDArray[np.int64]

    def __post_init__(self) -> None:
        w = self.windows_ns
        if not isinstance(w, np.ndarray) or w.dtype != np.int64:
            kind = w.dtype if isinstance(w, np.ndarray) else type(w).__name__
            raise ScheduleError(f"windows_ns must be an int64 numpy array, got {kind}")
        if w.ndim != 2 or w.shape[1] != 2:
            raise ScheduleError(f"windows_ns must have shape (k, 2), got {w.shape}")
        bad = np.flatnonzero(w[:, 0] >= w[:, 1])
        if bad.size:
            i = int(bad[0])
            raise ScheduleError(f"window {i} [{w[i, 0]}, {w[i, 1]}) ns must have start < end")
        clash = np.flatnonzero(w[1:, 0] <= w[:-1, 1])
        if clash.size:
            i = int(clash[0])
            raise ScheduleError(
                f"window {i + 1} [{w[i + 1, 0]}, {w[i + 1, 1]}) ns must start after window "
                f"{i} [{w[i, 0]}, {w[i, 1]}) ns ends (windows must be sorted, disjoint and "
                "not touching)"
            )
        # A private copy, so the caller's array can neither be frozen nor mutate us later.
        frozen = w.copy()
        frozen.flags.writeable = False
        object.__setattr__(self, "windows_ns", frozen)

    @classmethod
    def empty(cls) -> Schedule:
        """Return the schedule with no attack."""
        return cls(np.empty((0, 2), dtype=np.int64))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Schedule):
            return NotImplemented
        return np.array_equal(self.windows_ns, other.windows_ns)

    def __hash__(self) -> int:
        return hash(self.windows_ns.tobytes())

    @property
    def n_windows(self) -> int:
        """Number of windows."""
        return int(self.windows_ns.shape[0])

    @property
    def longest_ns(self) -> int:
        """Duration of the longest window (ns); 0 if there is none."""
        if self.n_windows == 0:
            return 0
        return int(np.max(self.windows_ns[:, 1] - self.windows_ns[:, 0]))

    def onsets_ns(self) -> NDArray[np.int64]:
        """Return the window starts (ns), ascending, as a read-only view."""
        return self.windows_ns[:, 0]

    @overload
    def active(self, t_ns: int) -> bool: ...

    @overload
    def active(self, t_ns: NDArray[np.int64]) -> NDArray[np.bool_]: ...

    def active(self, t_ns: NDArray[np.int64] | int) -> NDArray[np.bool_] | bool:
        """Tell whether the link is attacked at the given times.

        Parameters
        ----------
        t_ns
            Time or array of times (ns).

        Returns
        -------
        bool or NDArray[np.bool_]
            True where ``start <= t < end`` for some window; a bool for a scalar input,
            otherwise an array of the input's shape.
        """
        t = np.asarray(t_ns, dtype=np.int64)
        idx = np.searchsorted(self.windows_ns[:, 0], t, side="right") - 1
        if self.n_windows == 0:
            hit = np.zeros(t.shape, dtype=np.bool_)
        else:
            # idx == -1 (before the first window) reads the last end; the mask discards it.
            hit = (idx >= 0) & (t < self.windows_ns[idx, 1])
        if t.ndim == 0:
            return bool(hit)
        return hit

    def _slice(self, t0: int, t1: int) -> NDArray[np.int64]:
        """Windows intersected with ``[t0, t1)``, empty ones dropped (``t0 <= t1``)."""
        if t0 == t1:
            return np.empty((0, 2), dtype=np.int64)
        i0 = int(np.searchsorted(self.windows_ns[:, 1], t0, side="right"))
        i1 = int(np.searchsorted(self.windows_ns[:, 0], t1, side="left"))
        part = self.windows_ns[i0:i1].copy()
        if part.shape[0]:
            part[:, 0] = np.maximum(part[:, 0], t0)
            part[:, 1] = np.minimum(part[:, 1], t1)
        return part

    def attacked_ns(self, t0_ns: int, t1_ns: int) -> int:
        """Total attacked time inside ``[t0_ns, t1_ns)``.

        Parameters
        ----------
        t0_ns, t1_ns
            Interval bounds (ns), ``t0_ns <= t1_ns``.

        Returns
        -------
        int
            Attacked time (ns).

        Raises
        ------
        ScheduleError
            If the bounds are not integers or ``t1_ns < t0_ns``.
        """
        t0, t1 = _interval(t0_ns, t1_ns)
        part = self._slice(t0, t1)
        return int(np.sum(part[:, 1] - part[:, 0]))

    def clipped(self, t0_ns: int, t1_ns: int) -> Schedule:
        """Return the windows intersected with ``[t0_ns, t1_ns)``.

        Parameters
        ----------
        t0_ns, t1_ns
            Interval bounds (ns), ``t0_ns <= t1_ns``.

        Returns
        -------
        Schedule
            The clipped schedule; empty when ``t0_ns == t1_ns``.

        Raises
        ------
        ScheduleError
            If the bounds are not integers or ``t1_ns < t0_ns``.
        """
        t0, t1 = _interval(t0_ns, t1_ns)
        return Schedule(self._slice(t0, t1))


def explicit_windows(windows_s: Sequence[Sequence[float]]) -> Schedule:
    """Build a schedule from explicit windows.

    Parameters
    ----------
    windows_s
        ``[start_s, end_s]`` pairs (s), in any order; each must have ``0 <= start < end``.
        Touching windows are merged; overlapping ones are an error.

    Returns
    -------
    Schedule
        The windows, rounded to the nearest ns and sorted.

    Raises
    ------
    ScheduleError
        If a window is malformed, negative, empty (also after rounding) or overlaps another;
        the message names the window's index in ``windows_s`` and its values.
    """
    rows: list[tuple[int, int]] = []
    for i, win in enumerate(windows_s):
        if isinstance(win, str | bytes) or len(win) != 2:
            raise ScheduleError(f"window {i} must be a [start_s, end_s] pair, got {win!r}")
        start_s = _finite(f"window {i} start_s", win[0])
        end_s = _finite(f"window {i} end_s", win[1])
        if start_s < 0.0:
            raise ScheduleError(f"window {i} [{start_s}, {end_s}] s starts before 0")
        start_ns, end_ns = seconds_to_ns(start_s), seconds_to_ns(end_s)
        if start_ns >= end_ns:
            raise ScheduleError(
                f"window {i} [{start_s}, {end_s}] s must have start < end (at 1 ns resolution)"
            )
        rows.append((start_ns, end_ns))
    if not rows:
        return Schedule.empty()
    arr = np.array(rows, dtype=np.int64)
    order = np.argsort(arr[:, 0], kind="stable")
    arr = arr[order]
    clash = np.flatnonzero(arr[1:, 0] < arr[:-1, 1])
    if clash.size:
        j = int(clash[0])
        a, b = int(order[j]), int(order[j + 1])
        wa, wb = windows_s[a], windows_s[b]
        raise ScheduleError(
            f"window {b} [{float(wb[0])}, {float(wb[1])}] s overlaps "
            f"window {a} [{float(wa[0])}, {float(wa[1])}] s"
        )
    return Schedule(_merge_touching(arr))


def _check_span(start_s: float, end_s: float) -> tuple[int, int]:
    start = _non_negative("start_s", start_s)
    end = _finite("end_s", end_s)
    if end < start:
        raise ScheduleError(f"end_s must be >= start_s, got start_s={start}, end_s={end}")
    return seconds_to_ns(start), seconds_to_ns(end)


def periodic_random_duty(
    period_s: float,
    duty_min: float,
    duty_max: float,
    start_s: float,
    end_s: float,
    rng: np.random.Generator,
) -> Schedule:
    """Rectangular wave with a variable random duty cycle.

    Periods are ``[start_s + k period_s, start_s + (k+1) period_s)`` for every ``k`` whose
    period starts before ``end_s``.  In each, the attack is on for the first
    ``duty * period_s`` seconds with ``duty ~ U(duty_min, duty_max)`` drawn once per period.
    The last window is clipped at ``end_s``; a duty of 0 gives no window; full periods in a
    row merge into one window.

    Parameters
    ----------
    period_s
        Period (s), > 0 and at least 1 ns.
    duty_min, duty_max
        Duty-cycle bounds (-), ``0 <= duty_min <= duty_max <= 1``.
    start_s, end_s
        Span of the wave (s), ``0 <= start_s <= end_s``.
    rng
        Source of the duties.

    Returns
    -------
    Schedule
        The attack windows.

    Raises
    ------
    ScheduleError
        If a parameter is out of range.
    """
    period_ns = seconds_to_ns(_positive("period_s", period_s))
    if period_ns < 1:
        raise ScheduleError(f"period_s must be at least 1 ns, got {float(period_s)!r}")
    lo = _finite("duty_min", duty_min)
    hi = _finite("duty_max", duty_max)
    if not 0.0 <= lo <= hi <= 1.0:
        raise ScheduleError(
            f"duty bounds must satisfy 0 <= duty_min <= duty_max <= 1, "
            f"got duty_min={lo}, duty_max={hi}"
        )
    start_ns, end_ns = _check_span(start_s, end_s)
    n_periods = -(-(end_ns - start_ns) // period_ns)
    duty = rng.uniform(lo, hi, size=n_periods)
    begins = start_ns + period_ns * np.arange(n_periods, dtype=np.int64)
    on_ns = np.rint(duty * period_ns).astype(np.int64)
    ends = np.minimum(begins + on_ns, end_ns)
    keep = ends > begins
    return Schedule(_merge_touching(np.column_stack((begins[keep], ends[keep]))))


def random_onoff(
    mean_off_s: float,
    on_min_s: float,
    on_max_s: float,
    start_s: float,
    end_s: float,
    rng: np.random.Generator,
    off_min_s: float = 0.0,
) -> Schedule:
    """Alternating on/off renewal process, starting in the off state at ``start_s``.

    Off durations are ``off_min_s + Exp(mean_off_s - off_min_s)`` (constant ``off_min_s``
    when ``mean_off_s <= off_min_s``), on durations ``U(on_min_s, on_max_s)``; cycles repeat
    until ``end_s`` and the last window is clipped there.  Durations are rounded to the
    nearest ns; a window rounded to zero length is dropped and an off time rounded to zero
    merges two windows.

    Parameters
    ----------
    mean_off_s
        Mean off duration (s), > 0.
    on_min_s, on_max_s
        On-duration bounds (s), ``0 <= on_min_s <= on_max_s``.
    start_s, end_s
        Span of the process (s), ``0 <= start_s <= end_s``.
    rng
        Source of the durations.
    off_min_s
        Minimum off duration (s), >= 0.

    Returns
    -------
    Schedule
        The attack windows.

    Raises
    ------
    ScheduleError
        If a parameter is out of range or the mean on+off cycle is under 1 ns.
    """
    mean_off = _positive("mean_off_s", mean_off_s)
    off_min = _non_negative("off_min_s", off_min_s)
    on_min = _non_negative("on_min_s", on_min_s)
    on_max = _finite("on_max_s", on_max_s)
    if on_max < on_min:
        raise ScheduleError(
            f"on_max_s must be >= on_min_s, got on_min_s={on_min}, on_max_s={on_max}"
        )
    start_ns, end_ns = _check_span(start_s, end_s)
    if on_max == 0.0 or end_ns == start_ns:
        return Schedule.empty()
    mean_cycle_s = max(mean_off, off_min) + 0.5 * (on_min + on_max)
    if mean_cycle_s * _NS_PER_S < 1.0:
        raise ScheduleError(f"mean on+off cycle must be at least 1 ns, got {mean_cycle_s!r} s")
    exp_scale = mean_off - off_min
    chunks: list[NDArray[np.int64]] = []
    t = start_ns
    while t < end_ns:
        if exp_scale > 0.0:
            off_s = off_min + rng.exponential(exp_scale, size=_ONOFF_BATCH)
        else:
            off_s = np.full(_ONOFF_BATCH, off_min)
        on_s = rng.uniform(on_min, on_max, size=_ONOFF_BATCH)
        off_ns = np.rint(off_s * _NS_PER_S).astype(np.int64)
        on_ns = np.rint(on_s * _NS_PER_S).astype(np.int64)
        cycle_end = t + np.cumsum(off_ns + on_ns)
        begins = cycle_end - on_ns
        chunks.append(np.column_stack((begins, cycle_end)))
        t = int(cycle_end[-1])
    arr = np.concatenate(chunks)
    arr = arr[arr[:, 0] < end_ns]
    arr[:, 1] = np.minimum(arr[:, 1], end_ns)
    arr = arr[arr[:, 1] > arr[:, 0]]
    return Schedule(_merge_touching(arr))


@dataclass(frozen=True)
class Assumption1Report:
    """Outcome of :func:`check_assumption1`.

    Parameters
    ----------
    holds
        Whether ``n(tau, t) <= n0 + (t - tau) / tau_D`` for all ``tau < t``.
    n0
        Onset allowance checked (-).
    tau_d_s
        Average dwell time ``tau_D`` checked (s).
    n0_required
        Smallest ``n0`` that makes the assumption hold for this ``tau_D`` (-); 0.0 for an
        empty schedule, otherwise at least 1.
    worst_interval_s
        ``(tau, t)`` (s) attaining ``n0_required``: ``tau`` is an onset and ``t`` is the
        supremum's limit ``t -> s_b+`` just after onset ``s_b`` (so ``tau == t`` when one
        window alone is worst).  None for an empty schedule.
    """

    holds: bool
    n0: float
    tau_d_s: float
    n0_required: float
    worst_interval_s: tuple[float, float] | None


@dataclass(frozen=True)
class Assumption2Report:
    """Outcome of :func:`check_assumption2`.

    Parameters
    ----------
    holds
        Whether ``|Xi(tau, t)| <= kappa + (t - tau) / T`` for all ``tau < t``.
    T
        Energy ratio ``T`` checked (-).
    kappa_s
        Attacked-time allowance ``kappa`` checked (s).
    kappa_required_s
        Smallest ``kappa`` making the assumption hold (s), >= 0.
    worst_interval_s
        ``[tau, t)`` (s), from a window start to a window end, attaining the supremum of
        ``|Xi(tau, t)| - (t - tau) / T`` (which may be <= 0 when ``kappa_required_s`` is 0).
        None for an empty schedule.
    """

    holds: bool
    T: float
    kappa_s: float
    kappa_required_s: float
    worst_interval_s: tuple[float, float] | None


def check_assumption1(schedule: Schedule, n0: float, tau_d_s: float) -> Assumption1Report:
    """Check Assumption 1 (DoS frequency) exactly.

    The supremum of ``n(tau, t) - (t - tau) / tau_D`` is approached with ``tau`` at an onset
    ``s_a`` and ``t`` just after an onset ``s_b`` (``a <= b``), giving
    ``n0_required = max_{a<=b} (b - a + 1 - (s_b - s_a) / tau_D)``, found in O(k) as
    ``max_b [(b + 1 - s_b / tau_D) + max_{a<=b} (s_a / tau_D - a)]``.

    Parameters
    ----------
    schedule
        Attack windows.
    n0
        Onset allowance (-), >= 0.
    tau_d_s
        Average dwell time ``tau_D`` (s), > 0.

    Returns
    -------
    Assumption1Report
        ``holds`` is ``n0 >= n0_required - 1e-12``.

    Raises
    ------
    ScheduleError
        If ``n0`` or ``tau_d_s`` is out of range.
    """
    n0_f = _non_negative("n0", n0)
    tau_d = _positive("tau_d_s", tau_d_s)
    s = schedule.onsets_ns()
    if s.size == 0:
        return Assumption1Report(True, n0_f, tau_d, 0.0, None)
    tau_d_ns = tau_d * _NS_PER_S
    # Offsets from the first onset keep the floats small however late the schedule runs.
    rel = (s - s[0]).astype(np.float64) / tau_d_ns
    idx = np.arange(s.size, dtype=np.float64)
    g = rel - idx
    best_a = np.maximum.accumulate(g)
    b = int(np.argmax((idx + 1.0 - rel) + best_a))
    a = int(np.argmax(g[: b + 1]))
    # Recomputed from integer ns so e.g. a lone window gives exactly 1.
    required = float(b - a + 1) - float(s[b] - s[a]) / tau_d_ns
    return Assumption1Report(
        holds=n0_f >= required - _HOLDS_TOL,
        n0=n0_f,
        tau_d_s=tau_d,
        n0_required=required,
        worst_interval_s=(float(s[a]) / _NS_PER_S, float(s[b]) / _NS_PER_S),
    )


def check_assumption2(schedule: Schedule, T: float, kappa_s: float = 0.0) -> Assumption2Report:
    """Check Assumption 2 (DoS energy) exactly.

    Since ``T >= 1``, the attacked time grows at least as fast as ``(t - tau) / T`` inside a
    window and slower outside, so the worst interval runs from a window start ``start_a`` to
    a window end ``end_b`` (``a <= b``):
    ``kappa_required = max(0, max_{a<=b} sum_{a..b} d_i - (end_b - start_a) / T)``, found in
    O(k) with cumulative sums and a running maximum.

    Parameters
    ----------
    schedule
        Attack windows.
    T
        Energy ratio (-), >= 1 (the paper takes an integer).
    kappa_s
        Attacked-time allowance (s), >= 0; 0 is the paper's literal form.

    Returns
    -------
    Assumption2Report
        ``holds`` is ``kappa_s >= kappa_required_s - 1e-12``.

    Raises
    ------
    ScheduleError
        If ``T < 1`` or ``kappa_s`` is out of range.
    """
    t_ratio = _finite("T", T)
    if t_ratio < 1.0:
        raise ScheduleError(f"T must be >= 1, got {t_ratio!r}")
    kappa = _non_negative("kappa_s", kappa_s)
    w = schedule.windows_ns
    if w.shape[0] == 0:
        return Assumption2Report(
            T=t_ratio, holds=True, kappa_s=kappa, kappa_required_s=0.0, worst_interval_s=None
        )
    dur = w[:, 1] - w[:, 0]
    cum = np.cumsum(dur)
    cum_before = cum - dur
    origin = w[0, 0]
    rel_start = (w[:, 0] - origin).astype(np.float64)
    rel_end = (w[:, 1] - origin).astype(np.float64)
    h = rel_start / t_ratio - cum_before.astype(np.float64)
    best_a = np.maximum.accumulate(h)
    b = int(np.argmax((cum.astype(np.float64) - rel_end / t_ratio) + best_a))
    a = int(np.argmax(h[: b + 1]))
    excess_ns = float(cum[b] - cum_before[a]) - float(w[b, 1] - w[a, 0]) / t_ratio
    required = max(0.0, excess_ns / _NS_PER_S)
    return Assumption2Report(
        T=t_ratio,
        holds=kappa >= required - _HOLDS_TOL,
        kappa_s=kappa,
        kappa_required_s=required,
        worst_interval_s=(float(w[a, 0]) / _NS_PER_S, float(w[b, 1]) / _NS_PER_S),
    )


def lemma1_bound_s(a_matrix: NDArray[np.float64], gamma1: float) -> float:
    """Longest admissible attack window of Lemma 1.

    Parameters
    ----------
    a_matrix
        Plant matrix ``A`` (1/s), square (3x3 in the paper), finite.
    gamma1
        Lemma 1 constant ``gamma1`` (s), > 0.

    Returns
    -------
    float
        ``Delta = ln(1 + gamma1 ||A||_2) / ||A||_2`` (s); ``gamma1``, its limit, when
        ``||A||_2 == 0``.

    Raises
    ------
    ScheduleError
        If ``gamma1 <= 0`` or ``a_matrix`` is not a finite square matrix.
    """
    g1 = _positive("gamma1", gamma1)
    a = np.asarray(a_matrix, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ScheduleError(f"a_matrix must be a non-empty square matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ScheduleError("a_matrix must be finite")
    norm = float(np.linalg.norm(a, 2))
    if norm == 0.0:
        return g1
    return math.log1p(g1 * norm) / norm


def lemma1_violations(schedule: Schedule, bound_s: float) -> list[tuple[float, float]]:
    """Windows longer than the Lemma 1 bound.

    Parameters
    ----------
    schedule
        Attack windows.
    bound_s
        Longest admissible window (s), >= 0, e.g. from :func:`lemma1_bound_s`.

    Returns
    -------
    list[tuple[float, float]]
        ``(start_s, end_s)`` (s) of every window strictly longer than ``bound_s``, in order.

    Raises
    ------
    ScheduleError
        If ``bound_s`` is negative or not finite.
    """
    bound = _non_negative("bound_s", bound_s)
    w = schedule.windows_ns
    long_rows = w[(w[:, 1] - w[:, 0]) / _NS_PER_S > bound]
    return [(float(s) / _NS_PER_S, float(e) / _NS_PER_S) for s, e in long_rows]


@dataclass(frozen=True)
class ScheduleSummary:
    """Headline numbers of a schedule over an interval.

    Parameters
    ----------
    attacked_fraction
        Attacked time over interval length (-), in ``[0, 1]``.
    n_windows
        Windows intersecting the interval.
    longest_window_s
        Longest window after clipping to the interval (s); 0.0 if none.
    """

    attacked_fraction: float
    n_windows: int
    longest_window_s: float


def summarize(schedule: Schedule, t0_ns: int, t1_ns: int) -> ScheduleSummary:
    """Summarise ``schedule`` over ``[t0_ns, t1_ns)``.

    Parameters
    ----------
    schedule
        Attack windows.
    t0_ns, t1_ns
        Interval bounds (ns), ``t0_ns < t1_ns``.

    Returns
    -------
    ScheduleSummary
        The summary.

    Raises
    ------
    ScheduleError
        If the interval is empty or reversed.
    """
    t0, t1 = _interval(t0_ns, t1_ns)
    if t1 == t0:
        raise ScheduleError(f"summary interval must be non-empty, got [{t0}, {t1}) ns")
    part = schedule.clipped(t0, t1)
    return ScheduleSummary(
        attacked_fraction=part.attacked_ns(t0, t1) / (t1 - t0),
        n_windows=part.n_windows,
        longest_window_s=part.longest_ns / _NS_PER_S,
    )
