"""The run set-up's memo of the ARE (17): the same controllers, solved once."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

import nvsc.setup as setup_mod
from controllers.nvsc import cav_matrices
from nvsc.setup import build_setup
from scenarios import load_scenario


def test_a_sweep_over_seeds_solves_each_vehicles_are_once(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real = setup_mod.solve_are

    def counted(a, b, psi, s):
        calls.append((psi, s))
        return real(a, b, psi, s)

    monkeypatch.setattr(setup_mod, "solve_are", counted)
    setup_mod._ARE.clear()
    first = build_setup(load_scenario("paper-dos", [], 0, env={}))
    assert len(calls) == first.n  # five drivetrain constants: five AREs
    again = [build_setup(load_scenario("paper-dos", [], k, env={})) for k in (1, 2)]
    assert len(calls) == first.n
    for s in again:
        assert np.array_equal(s.design.p, first.design.p)  # bit for bit
    # another gain is another ARE, solved
    other = build_setup(load_scenario("paper-dos", ["controller.psi=3.0"], 0, env={}))
    assert len(calls) == 2 * first.n
    assert not np.allclose(other.design.p, first.design.p)
    # what the memo hands out is the solution of (17), and a copy: changing it changes no
    # later set-up
    for i in range(first.n):
        tau = 1.0 / -first.design.a[i, 2, 2]
        a, b = cav_matrices(tau)
        s_i = first.design.s[i]
        ref = solve_continuous_are(a, b.reshape(3, 1), first.design.config.psi * np.eye(3),
                                   np.array([[1.0 / s_i]]))  # fmt: skip
        np.testing.assert_allclose(first.design.p[i], ref, rtol=1e-10, atol=1e-12)
    first.design.p[:] = 0.0
    assert np.array_equal(build_setup(load_scenario("paper-dos", [], 3, env={})).design.p,
                          again[0].design.p)  # fmt: skip
    setup_mod._ARE.clear()
