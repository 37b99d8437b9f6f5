"""The DBC's quantisation as array functions, so the simulation can model a bus run's rounding.

The steps and ranges come from the signal layouts of :mod:`transport.dbcgen` (the source of
the DBC); cantools rounds to the nearest step when it encodes, and so do these.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from nvsc.jit import njit
from transport.dbcgen import LAYOUTS, STATE, Sig, limits
from transport.ids import COMMAND, LEADER_REF, PLANT_STATUS


def _sig(layout: tuple[Sig, ...], name: str) -> Sig:
    return next(s for s in layout if s.name == name)


STATE_STEP = np.array([s.scale for s in STATE])
STATE_LO = np.array([limits(s)[0] for s in STATE])
STATE_HI = np.array([limits(s)[1] for s in STATE])
_F0 = _sig(LAYOUTS[LEADER_REF.name], "f0_mps3")
_CMD = _sig(LAYOUTS[COMMAND.name], "u_mps2")
_APPLIED = _sig(LAYOUTS[PLANT_STATUS.name], "u_applied_mps2")
#: Range of a command frame (m/s^2); a controller saturates its command to it.
COMMAND_LIMITS = limits(_CMD)
APPLIED_LIMITS = limits(_APPLIED)


#: ``(lo, hi, step)`` of a command, of an applied input and of ``f_0``, as :func:`round_to`
#: takes them (arrays of one).
COMMAND_Q = tuple(np.array([v], np.float64) for v in (*COMMAND_LIMITS, _CMD.scale))
APPLIED_Q = tuple(np.array([v], np.float64) for v in (*APPLIED_LIMITS, _APPLIED.scale))
F0_Q = tuple(np.array([v], np.float64) for v in (*limits(_F0), _F0.scale))


@njit(cache=True)
def round_one(x, lo, hi, step):  # pragma: no cover - jitted
    """One value saturated to ``[lo, hi]`` and rounded to the nearest ``step`` (half to
    even), as numpy's ``round(minimum(maximum(x, lo), hi) / step) * step``: a NaN stays
    NaN, a tie with a bound gives the bound. A whole-run kernel calls it directly."""
    y = x if (x > lo or x != x) else lo
    y = y if (y < hi or y != y) else hi
    return np.rint(y / step) * step


@njit(cache=True)
def round_to(x, lo, hi, step, out):  # pragma: no cover - jitted
    """:func:`round_one` of every value of the flat ``x`` into ``out``; value ``i`` takes
    the bounds and step ``i % len(step)`` (a state's three components)."""
    m = step.shape[0]
    for i in range(x.shape[0]):
        c = i % m
        out[i] = round_one(x[i], lo[c], hi[c], step[c])


def _rounded(x: Any, q: tuple[NDArray[np.float64], ...]) -> NDArray[np.float64]:
    a = np.asarray(x, np.float64)
    out = np.empty(a.shape)  # (of x's shape: a 0-d array stays one, as numpy's formula kept it)
    round_to(np.ascontiguousarray(a).reshape(-1), q[0], q[1], q[2], out.reshape(-1))
    return out


#: ``(lo, hi, step)`` of a state's three components, as :func:`round_to` takes them.
STATE_Q = (STATE_LO, STATE_HI, STATE_STEP)


def state(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """States ``(..., 3)`` (m, m/s, m/s^2) as a state frame carries them."""
    return _rounded(x, STATE_Q)


def f0(v: float) -> float:
    """``f_0`` (m/s^3) as a ``LeaderRef`` frame carries it."""
    return float(_rounded(np.array([v]), F0_Q)[0])


def command(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Commands (m/s^2) saturated to the frame's range and rounded to its step."""
    return _rounded(u, COMMAND_Q)


def applied(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Applied inputs (m/s^2) as a ``PlantStatus`` frame reports them."""
    return _rounded(u, APPLIED_Q)
