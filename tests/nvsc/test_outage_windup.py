"""No wind-up across a command outage: what the controller integrates while its plant holds
an input is what that plant applies, so the first command after the outage is the control
law at the state the outage left, computed with the estimator of the moment it began.

Before the observer took the held command's virtual disturbance (it integrated the ones of
commands never applied), its error at the return of a 3 s outage was 4.0-5.4 m against
0.015 m before it, and the injection entered the next command saturated at K_o.
"""

from __future__ import annotations

import numpy as np
import pytest

from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios.loader import load_scenario


def _outage(onset_s: float, length_s: float):  # type: ignore[no-untyped-def]
    link = (f"dos.links=[{{vehicle=2, link='command', schedule='windows', "
            f"windows=[[{onset_s}, {onset_s + length_s}]]}}]")  # fmt: skip
    return simulate(build_setup(load_scenario("paper-dos", sets=[link])))


@pytest.mark.parametrize(("onset_s", "length_s"), [(5.0, 1.0), (12.0, 3.0), (25.0, 3.0)])
def test_first_command_after_an_outage_is_not_wound_up(onset_s: float, length_s: float) -> None:
    r = _outage(onset_s, length_s)
    assert r.diverged is None
    k_on, k_off = round(onset_s * 100), round((onset_s + length_s) * 100)
    frozen = [k for k in range(k_on, k_off) if r.frozen[k, 1]]
    assert frozen and not r.frozen[k_on - 1, 1]
    k_z = frozen[0]
    k_ret = next(k for k in range(k_off, k_off + 50) if not r.hold[k, 1])
    # The estimator and the disturbance estimate of the first command are the freeze's.
    assert r.eta_norm[k_ret, 1] == r.eta_norm[k_z, 1]
    assert np.array_equal(r.uhat[k_ret, 1], r.uhat[k_z, 1])
    # The observer followed the held input: its error at the return is of the order of the
    # model mismatch over the outage, not the wound-up metres of the old reading.
    before = float(np.abs(r.eo[k_on - 1, 1]).max())
    at_return = float(np.abs(r.eo[k_ret, 1]).max())
    assert before < 0.02
    assert at_return < 0.4, at_return
    # The vehicles not attacked never freeze.
    assert not r.frozen[:, [0, 2, 3, 4]].any()
