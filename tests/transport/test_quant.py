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
       st.floats(1e-300, 1e3), st.sampled_from([0.01, 0.001, 0.5]))  # fmt: skip
def test_the_compiled_rounding_is_numpys_formula(x, lo, hi, step):
    # The transcription of transport/quant.py at e9e86c2 (numpy whole arrays at a time): the
    # compiled form (which the whole-run kernel calls) gives its bits, NaN and signed zeros too.
    def ref(v, lo, hi, step):
        return np.round(np.minimum(np.maximum(v, lo), hi) / step) * step

    # (a bound of exactly zero would differ in the sign of a clipped zero; no frame has one)
    for b in (*quant.STATE_LO, *quant.STATE_HI, *quant.COMMAND_LIMITS, *quant.APPLIED_LIMITS):
        assert b != 0
    out = np.empty(x.size)
    q = (np.array([lo]), np.array([hi]), np.array([step]))
    quant.round_to(x.reshape(-1), *q, out)
    assert _same(out.reshape(x.shape), ref(x, lo, hi, step))
    assert _same(quant.state(x), ref(x, quant.STATE_LO, quant.STATE_HI, quant.STATE_STEP))
    for fn, qq in ((quant.command, quant.COMMAND_Q), (quant.applied, quant.APPLIED_Q)):
        assert _same(fn(x[:, 0]), ref(x[:, 0], qq[0][0], qq[1][0], qq[2][0]))
    assert _same(np.array([quant.f0(float(x[0, 0]))]),
                 np.array([float(ref(x[0, 0], *(v[0] for v in quant.F0_Q)))]))  # fmt: skip


@settings(max_examples=500)
@given(arrays(np.float64, (4, 3), elements=_any))
def test_state_and_command_rounding_equal_the_clip_round_formula(x):
    lo, hi = quant.COMMAND_LIMITS
    step = quant._CMD.scale
    assert _same(quant.state(x),
                 np.round(np.clip(x, quant.STATE_LO, quant.STATE_HI) / quant.STATE_STEP)
                 * quant.STATE_STEP)  # fmt: skip
    assert _same(quant.command(x[:, 0]), np.round(np.clip(x[:, 0], lo, hi) / step) * step)


def test_the_rounding_keeps_the_shape_it_is_given():
    # (a 0-d array came back 1-d once, and float() of it failed in the bus tests)
    for shape in ((), (1,), (2, 3), (4, 1, 3)):
        x = np.full(shape, 0.123456)
        assert quant.command(x).shape == shape and quant.applied(x).shape == shape
    assert quant.state(np.zeros((2, 3))).shape == (2, 3)
    assert float(quant.command(np.array(0.123456))) == 0.12
