"""Exact ``tanh`` for jitted loops: glibc's result bit for bit, in a form LLVM vectorises.

The controller's tick is bound by ``tanh`` (186 evaluations per follower and tick, most of
them the 3 x 25 neuron activations; docs/performance.md). numba calls the C library's
``tanh`` one value at a time, about 19 ns each on the development machine. Cheaper
approximations change every number a run produces (and the ends of the diverging zero-input
runs with them), so they are not an option.

:func:`tanh` is instead the C library's own algorithm, fdlibm's ``tanh`` over ``expm1``, as
glibc (2.28 and later) builds it for x86-64 CPUs with FMA (its ``__expm1_fma`` variant, which
its ``expm1`` selects at load time on such CPUs). It is written out with the same operations
in the same order, the products glibc's compiler fused written as :func:`nvsc.jit.fma`, so each
result is the same double. Every branch of the original is computed and the one that applies
is selected, and the divisions cannot raise: the code has no control flow LLVM cannot turn
into selects, so a loop over neurons becomes AVX2/AVX-512 code (about 4 ns per value on the
development machine, 4.4x faster than the library call).

Results are therefore independent of the machine's ``libm``: on a CPU without FMA glibc's
generic ``expm1`` rounds differently in the last bits, while this function gives the same
doubles everywhere (``llvm.fma`` is exact on every target). tests/nvsc/test_libm.py checks it
bit for bit against the C library where that is glibc's FMA variant, and against a table of
that library's results everywhere.

References: fdlibm 5.3 ``s_tanh.c``, ``s_expm1.c``; glibc ``sysdeps/ieee754/dbl-64/s_tanh.c``,
``s_expm1.c`` (the polynomial in Estrin's order), ``sysdeps/x86_64/fpu/multiarch/s_expm1-fma.c``.
The fusions were read from glibc 2.36's compiled ``__expm1_fma``. The algorithm and constants
are fdlibm's, under its notice:

    Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.

    Developed at SunPro, a Sun Microsystems, Inc. business.
    Permission to use, copy, modify, and distribute this
    software is freely granted, provided that this notice
    is preserved.

``sin`` is not ported: glibc's (IBM's accurate library, table-driven) is LGPL code, and
fdlibm's rounds differently (docs/performance.md).
"""

from __future__ import annotations

import numpy as np

from nvsc.jit import as_float64, as_int64, fdiv, fma, njit

__all__ = ["tanh"]

# fdlibm's constants (the bits in the comments are those of s_expm1.c).
_LN2_HI = 6.93147180369123816490e-01  # 0x3fe62e42 fee00000
_LN2_LO = 1.90821492927058770002e-10  # 0x3dea39ef 35793c76
_INVLN2 = 1.44269504088896338700e00  # 0x3ff71547 652b82fe
_Q1 = -3.33333333333331316428e-02  # 0xbfa11111 111110f4
_Q2 = 1.58730158725481460165e-03  # 0x3f5a01a0 19fe5585
_Q3 = -7.93650757867487942473e-05  # 0xbf14ce19 9eaadbb7
_Q4 = 4.00821782732936239552e-06  # 0x3ed0cfca 86e65239
_Q5 = -2.01099218183624371326e-07  # 0xbe8afdb7 6e09c32d


@njit(inline="always")
def tanh(x: float) -> float:  # pragma: no cover - jitted
    """``tanh(x)``, the same double as glibc's ``tanh`` with its FMA ``expm1``.

    Parameters
    ----------
    x : float
        Any double (signed zeros, subnormals, infinities and NaN included).

    Returns
    -------
    float
        ``tanh(x)``, within 1 ulp (fdlibm's bound), odd in ``x``.
    """
    bits = as_int64(x)
    ix = (bits >> 32) & 0x7FFFFFFF  # high word of |x|
    ax = abs(x)
    big = ix >= 0x3FF00000  # |x| >= 1: 1 - 2 / (expm1(2|x|) + 2), else -t / (t + 2)
    y = ax + ax if big else ax * -2.0
    hy = (as_int64(y) >> 32) & 0x7FFFFFFF
    # expm1(y) for |y| < 44 (beyond, |x| >= 22 and tanh is 1). Argument reduction
    # y = k ln2 + r: the general k, or k = +-1 or 0 by the size of |y|; the general formula
    # with t = k is exact in those cases too.
    kr = _INVLN2 * y + (0.5 if y > 0.0 else -0.5)
    kg = np.int64(kr) if hy < 0x40800000 else np.int64(0)  # (no overflow in unused lanes)
    if hy >= 0x3FF0A2B2:  # |y| >= 1.5 ln2
        k = kg
    elif hy > 0x3FD62E42:  # |y| > 0.5 ln2
        k = np.int64(1) if y > 0.0 else np.int64(-1)
    else:
        k = np.int64(0)
    t = float(k)
    hi = fma(-t, _LN2_HI, y)
    lo = t * _LN2_LO
    r = hi - lo
    c = (hi - r) - lo
    # expm1(r) on the primary range: fdlibm's rational form, glibc's Estrin order and fusions.
    hfx = 0.5 * r
    hxs = r * hfx
    r2 = fma(hxs, _Q3, _Q2)
    r3 = fma(hxs, _Q5, _Q4)
    h2 = hxs * hxs
    r1 = fma(hxs, _Q1, 1.0)
    h4 = h2 * h2
    r1 = fma(h4, r3, fma(h2, r2, r1))
    tt = fma(-r1, hfx, 3.0)
    e = hxs * fdiv(r1 - tt, fma(-r, tt, 6.0))
    # Reconstruction, every case of s_expm1.c.
    e2 = fma(r, e - c, -c) - hxs
    ksh = k << 52  # k added to the exponent (the high word's bits 20..30)
    kl = min(max(k, np.int64(1)), np.int64(19))
    kh = min(max(k, np.int64(20)), np.int64(1023))
    if k == 0:
        em = r - fma(e, r, -hxs)
    elif k == -1:
        em = fma(0.5, r - e2, -0.5)
    elif k == 1:
        em = -2.0 * (e2 - (r + 0.5)) if r < -0.25 else fma(r - e2, 2.0, 1.0)
    elif k <= -2 or k > 56:
        em = as_float64(as_int64(1.0 - (e2 - r)) + ksh) - 1.0
    elif k < 20:
        t_lo = as_float64((np.int64(0x3FF00000) - (np.int64(0x200000) >> kl)) << 32)  # 1-2^-k
        em = as_float64(as_int64(t_lo - (e2 - r)) + ksh)
    else:
        t_hi = as_float64((np.int64(0x3FF) - kh) << 52)  # 2^-k
        em = as_float64(as_int64((r - (e2 + t_hi)) + 1.0) + ksh)
    q = fdiv(2.0 if big else -em, em + 2.0)
    z = 1.0 - q if big else q
    if ix >= 0x40360000:  # |x| >= 22 (and infinities): 1 - tiny
        z = 1.0
    if ix < 0x3C800000:  # |x| < 2^-55 (and zeros): x (1 + x)
        z = ax * (1.0 + ax)
    if x != x:
        z = x
    return z if bits >= 0 else -z
