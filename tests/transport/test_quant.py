"""The DBC's rounding as array functions: its clip equals numpy's, NaN and signed zeros too."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from transport import quant

_any = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return np.array_equal(a, b, equal_nan=True) and np.array_equal(np.signbit(a), np.signbit(b))


@settings(max_examples=500)
@given(arrays(np.float64, (5, 3), elements=_any), st.floats(-1e3, -1e-300),
       st.floats(1e-300, 1e3))  # fmt: skip
def test_clip_is_numpys_clip(x, lo, hi):
    # (a bound of exactly zero would differ in the sign of a clipped zero; no frame has one)
    for b in (*quant.STATE_LO, *quant.STATE_HI, *quant.COMMAND_LIMITS, *quant.APPLIED_LIMITS):
        assert b != 0
    assert _same(quant._clip(x, lo, hi), np.clip(x, lo, hi))
    assert _same(quant._clip(x, quant.STATE_LO, quant.STATE_HI),
                 np.clip(x, quant.STATE_LO, quant.STATE_HI))  # fmt: skip


@settings(max_examples=500)
@given(arrays(np.float64, (4, 3), elements=_any))
def test_state_and_command_rounding_equal_the_clip_round_formula(x):
    lo, hi = quant.COMMAND_LIMITS
    step = quant._CMD.scale
    assert _same(quant.state(x),
                 np.round(np.clip(x, quant.STATE_LO, quant.STATE_HI) / quant.STATE_STEP)
                 * quant.STATE_STEP)  # fmt: skip
    assert _same(quant.command(x[:, 0]), np.round(np.clip(x[:, 0], lo, hi) / step) * step)
