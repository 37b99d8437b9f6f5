"""Pure parts of the bus nodes."""

from __future__ import annotations

import bisect

from hypothesis import given
from hypothesis import strategies as st

from nvsc.runtime.nodes import _disjoint

windows = st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 10_000)), max_size=12)


@given(windows, st.lists(st.integers(-10, 10_010), min_size=1, max_size=40))
def test_the_proxys_spans_hold_a_time_iff_some_window_does(
    ws: list[tuple[int, int]], times: list[int]
) -> None:
    starts, ends = _disjoint(ws)
    assert starts == sorted(starts) and all(a < b for a, b in zip(starts, ends, strict=True))
    assert all(e < s for e, s in zip(ends, starts[1:], strict=False))  # disjoint, not touching
    for t in times:
        i = bisect.bisect_right(starts, t) - 1
        assert (i >= 0 and t < ends[i]) == any(a <= t < b for a, b in ws)
