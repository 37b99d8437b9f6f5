"""nvsc.libm: the jitted ``tanh`` is glibc's FMA build to the bit, on every machine, and a
loop of it compiles to packed (vectorised) code; the intrinsics behind it are exact."""

from __future__ import annotations

import math
import re
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nvsc.jit import as_float64, as_int64, fdiv, fma, njit
from nvsc.libm import tanh

#: (x, tanh(x)) from glibc 2.36 on x86-64 with FMA: a value in every branch of fdlibm's
#: tanh and expm1 (zero, subnormal, |x| < 2^-55, expm1's k = 0, -1, -2, -3 and 3..64, the
#: k >= 20 and k > 56 reconstructions, |x| >= 22, huge, infinite).
TABLE = [
    ("0x0.0p+0", "0x0.0p+0"),
    ("-0x0.0p+0", "-0x0.0p+0"),
    ("0x0.0000000000001p-1022", "0x0.0000000000001p-1022"),
    ("-0x1.ac9a7b3b7302fp-996", "-0x1.ac9a7b3b7302fp-996"),
    ("0x1.0000000000000p-56", "0x1.0000000000000p-56"),
    ("-0x1.0000000000000p-55", "-0x1.0000000000000p-55"),
    ("0x1.b7cdfd9d7bdbbp-34", "0x1.b7cdfd9d7bdbbp-34"),
    ("0x1.47ae147ae147bp-7", "0x1.47ab48ae4595ep-7"),
    ("-0x1.999999999999ap-4", "-0x1.983d7795f413ap-4"),
    ("0x1.62b6ae7d566cfp-3", "0x1.5f356ed0db0e2p-3"),
    ("0x1.62eb1c432ca58p-3", "0x1.5f6851a72a671p-3"),
    ("0x1.0000000000000p-2", "0x1.f597ea69a1c86p-3"),
    ("-0x1.3333333333333p-2", "-0x1.2a4dda7d914fap-2"),
    ("0x1.09ba5e353f7cfp-1", "0x1.e85fc59c34475p-2"),
    ("0x1.0a3d70a3d70a4p-1", "0x1.e92a312640003p-2"),
    ("-0x1.8000000000000p-1", "-0x1.45323e552f228p-1"),
    ("0x1.fffffffffffffp-1", "0x1.85efab514f394p-1"),
    ("-0x1.0000000000000p+0", "-0x1.85efab514f394p-1"),
    ("0x1.0000000000001p+0", "0x1.85efab514f395p-1"),
    ("0x1.8000000000000p+0", "0x1.cf6f9786df577p-1"),
    ("-0x1.a666666666666p+1", "-0x1.fe9bdf44f7c03p-1"),
    ("0x1.4000000000000p+2", "0x1.fff419668df11p-1"),
    ("0x1.3000000000000p+3", "0x1.ffffff9fbea41p-1"),
    ("0x1.b99999999999ap+3", "0x1.fffffffffb76ap-1"),
    ("0x1.3800000000000p+4", "0x1.0000000000000p+0"),
    ("-0x1.5fd70a3d70a3dp+4", "-0x1.0000000000000p+0"),
    ("0x1.6000000000000p+4", "0x1.0000000000000p+0"),
    ("0x1.6300000000000p+9", "0x1.0000000000000p+0"),
    ("-0x1.7e43c8800759cp+996", "-0x1.0000000000000p+0"),
    ("inf", "0x1.0000000000000p+0"),
    ("-inf", "-0x1.0000000000000p+0"),
]
#: Where glibc's FMA ``expm1`` and its generic one round apart (the generic result in the
#: comment; found over 800,000 random arguments, 0.13 % of them differ).
FMA_ONLY = [
    ("0x1.d6ce2d03245fcp-1", "0x1.738c66da8571ep-1"),  # generic: 0x1.738c66da85720p-1
    ("-0x1.f2aaa30157b78p-2", "-0x1.cea8b6154db44p-2"),  # generic: -0x1.cea8b6154db45p-2
    ("-0x1.c1062b5079598p-3", "-0x1.b9f700ad1b38ep-3"),  # generic: -0x1.b9f700ad1b38fp-3
    ("-0x1.940437bdf3b9cp-3", "-0x1.8edb13f1dfca6p-3"),  # generic: -0x1.8edb13f1dfca4p-3
    ("-0x1.c49a89ea1d16ap-4", "-0x1.c2c540ce78c99p-4"),  # generic: -0x1.c2c540ce78c9ap-4
    ("0x1.7a250633449c8p-4", "0x1.7912eeef7da7dp-4"),  # generic: 0x1.7912eeef7da7cp-4
    ("0x1.f57b5dd00f488p-5", "0x1.f4db3e496d75dp-5"),  # generic: 0x1.f4db3e496d75cp-5
]
#: This process's C library computes tanh as glibc's FMA build does (checked, not assumed).
LIBM_IS_GLIBC_FMA = all(math.tanh(float.fromhex(x)) == float.fromhex(y) for x, y in FMA_ONLY)
needs_glibc_fma = pytest.mark.skipif(
    not LIBM_IS_GLIBC_FMA, reason="this C library's tanh is not glibc's FMA build"
)


@njit
def _tanh_all(xs, out):
    for j in range(xs.shape[0]):
        out[j] = tanh(xs[j])


def _bits(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


def _ours(xs) -> np.ndarray:
    xs = np.asarray(xs, dtype=np.float64)
    out = np.empty_like(xs)
    _tanh_all(xs, out)
    return out


@pytest.mark.parametrize("table", [TABLE, FMA_ONLY], ids=["branches", "fma-only"])
def test_tanh_equals_glibcs_fma_build_on_a_table_on_any_machine(table):
    xs = [float.fromhex(x) for x, _ in table]
    want = [float.fromhex(y) for _, y in table]
    assert _bits(_ours(xs)).tolist() == _bits(want).tolist()


def test_tanh_of_nan_is_nan():
    assert math.isnan(_ours([math.nan])[0])


@needs_glibc_fma
def test_tanh_equals_the_c_library_bit_for_bit_over_every_branch():
    rng = np.random.default_rng(2026)
    n = 400_000
    signs = rng.choice([-1.0, 1.0], n)
    xs = np.concatenate([
        rng.uniform(-1.0, 1.0, n),  # expm1(-2|x|): k = 0, -1, -2, -3
        rng.uniform(-22.0, 22.0, n),  # expm1(2|x|): k = 3 .. 64
        rng.uniform(-0.2, 0.2, n),  # around 0.5 ln 2 / 2
        signs * 10.0 ** rng.uniform(-30.0, 3.0, n),  # every scale, tiny to saturated
        rng.integers(-(2**63), 2**63 - 1, n, dtype=np.int64).view(np.float64),  # any bits
    ])  # fmt: skip
    xs = xs[np.isfinite(xs)]
    want = np.array([math.tanh(x) for x in xs.tolist()])
    got = _ours(xs)
    bad = np.nonzero(_bits(got) != _bits(want))[0]
    assert bad.size == 0, [(float(xs[j]).hex(), float(got[j]).hex()) for j in bad[:5]]


@needs_glibc_fma
@given(st.floats(allow_nan=False, allow_infinity=True, allow_subnormal=True))
def test_tanh_equals_the_c_library_for_any_double(x):
    assert _bits(_ours([x]))[0] == _bits([math.tanh(x)])[0]


@given(st.floats(allow_nan=False, allow_infinity=True, allow_subnormal=True))
def test_tanh_is_odd_bounded_and_within_an_ulp_of_the_c_library(x):
    y, my = _ours([x, -x])
    assert _bits([my])[0] == _bits([-y])[0]
    assert -1.0 <= y <= 1.0
    assert abs(y - math.tanh(x)) <= math.ulp(math.tanh(x))


def test_a_loop_of_tanh_compiles_to_packed_code():
    # What the port is for: a branch LLVM cannot turn into a select (a call, numba's
    # ZeroDivisionError test) would leave only scalar division (divsd) in the loop.
    # Compiled anew (inspection is off for cached code).
    from numba import njit as plain_njit

    @plain_njit
    def loop(xs, out):
        for j in range(xs.shape[0]):
            out[j] = tanh(xs[j])

    loop(np.zeros(4), np.zeros(4))
    asm = "\n".join(loop.inspect_asm().values())
    assert re.search(r"\bv?divpd\b", asm), "the loop of tanh was not vectorised"
    assert not re.search(r"call.*tanh", asm)


@njit
def _ops(a, b, c):
    return fma(a, b, c), fdiv(a, b), as_float64(as_int64(a) + 1), as_int64(a)


@given(st.floats(-1e100, 1e100), st.floats(-1e100, 1e100), st.floats(-1e100, 1e100))
def test_fma_rounds_once_and_the_bit_casts_invert(a, b, c):
    f, _, nxt, bits = _ops(a, b, c)
    exact = Fraction(a) * Fraction(b) + Fraction(c)
    # The double nearest the exact value: no double lies strictly closer to it.
    assert abs(Fraction(f) - exact) <= min(
        abs(Fraction(math.nextafter(f, math.inf)) - exact),
        abs(Fraction(math.nextafter(f, -math.inf)) - exact),
    )
    assert bits == np.float64(a).view(np.int64)
    if math.copysign(1.0, a) > 0.0 and a != math.inf:
        assert nxt == math.nextafter(a, math.inf)


def test_fdiv_by_zero_is_ieee_and_raises_nothing():
    _, q, _, _ = _ops(1.0, 0.0, 0.0)
    assert q == math.inf
    _, q, _, _ = _ops(-1.0, 0.0, 0.0)
    assert q == -math.inf
    _, q, _, _ = _ops(0.0, 0.0, 0.0)
    assert math.isnan(q)


def test_no_jitted_code_of_nvsc_calls_the_c_librarys_tanh():
    # np.tanh or math.tanh in compiled code would be the C library's again: slower (a call
    # per value, no vectorised loop) and its bits the machine's.
    import ast
    from pathlib import Path

    from nvsc import jit

    root = Path(jit.__file__).resolve().parent.parent
    offenders = []
    for pkg in jit.PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            for fn in ast.walk(ast.parse(path.read_text())):
                if not isinstance(fn, ast.FunctionDef):
                    continue
                jitted = any(
                    (d.func if isinstance(d, ast.Call) else d).id == "njit"
                    for d in fn.decorator_list
                    if isinstance(d.func if isinstance(d, ast.Call) else d, ast.Name)
                )
                offenders += [
                    f"{path.relative_to(root)}:{node.lineno}"
                    for node in ast.walk(fn) if jitted
                    and isinstance(node, ast.Attribute) and node.attr == "tanh"
                ]  # fmt: skip
    assert offenders == []
