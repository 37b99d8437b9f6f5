"""The DBC's quantisation as array functions, so the simulation can model a bus run's rounding.

The steps and ranges come from the signal layouts of :mod:`transport.dbcgen` (the source of
the DBC); cantools rounds to the nearest step when it encodes, and so do these.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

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


def _clip(x: Any, lo: Any, hi: Any) -> Any:
    """``np.clip`` (a NaN stays NaN), without its dispatch: a bus node rounds a frame's
    worth of values per call, where ``np.clip`` took most of the time."""
    return np.minimum(np.maximum(x, lo), hi)


def state(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """States ``(..., 3)`` (m, m/s, m/s^2) as a state frame carries them."""
    return np.round(_clip(x, STATE_LO, STATE_HI) / STATE_STEP) * STATE_STEP


def f0(v: float) -> float:
    """``f_0`` (m/s^3) as a ``LeaderRef`` frame carries it."""
    lo, hi = limits(_F0)
    return float(np.round(_clip(v, lo, hi) / _F0.scale) * _F0.scale)


def command(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Commands (m/s^2) saturated to the frame's range and rounded to its step."""
    lo, hi = COMMAND_LIMITS
    return np.round(_clip(u, lo, hi) / _CMD.scale) * _CMD.scale


def applied(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Applied inputs (m/s^2) as a ``PlantStatus`` frame reports them."""
    lo, hi = APPLIED_LIMITS
    return np.round(_clip(u, lo, hi) / _APPLIED.scale) * _APPLIED.scale
