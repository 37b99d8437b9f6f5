"""The NVSC kernel against a literal numpy transcription of SPEC 5-6, and the CARE."""

from __future__ import annotations

import ast
import dataclasses
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.nvsc import (
    CONTROLLERS,
    NvscConfig,
    NvscController,
    TickInputs,
    _kleinman,
    cav_matrices,
    design,
    neighbour_sums,
    solve_are,
)


def hamiltonian_care(a, b, q, r):
    """Independent CARE solution from the stable invariant subspace of the Hamiltonian."""
    n = a.shape[0]
    h = np.block([[a, -b @ np.linalg.inv(r) @ b.T], [-q, -a.T]])
    w, v = np.linalg.eig(h)
    stable = v[:, w.real < 0]
    x1, x2 = stable[:n], stable[n:]
    return np.real(x2 @ np.linalg.inv(x1))


@pytest.mark.parametrize("tau", [0.1, 0.3, 0.9])
@pytest.mark.parametrize("psi,s", [(10.0, 1.0), (1000.0, 2.0), (1.0, 3.0)])
def test_are_matches_scipy_and_hamiltonian(tau, psi, s):
    a, b = cav_matrices(tau)
    p = solve_are(a, b, psi, s)
    ref = scipy.linalg.solve_continuous_are(a, b[:, None], psi * np.eye(3), np.array([[1 / s]]))
    np.testing.assert_allclose(p, ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        p, hamiltonian_care(a, b[:, None], psi * np.eye(3), np.array([[1 / s]])), rtol=1e-6
    )
    residual = a.T @ p + p @ a - s * p @ np.outer(b, b) @ p + psi * np.eye(3)
    assert np.abs(residual).max() < 1e-8 * max(1.0, np.abs(p).max())
    assert np.all(np.linalg.eigvalsh(p) > 0)


def _care_residual(a, b, p, psi, s):
    """The CARE (17) residual relative to the size of its terms, entry by entry (largest)."""
    pb = p @ b
    terms = np.abs(a.T @ p) + np.abs(p @ a) + s * np.abs(np.outer(pb, pb)) + psi
    res = a.T @ p + p @ a - s * np.outer(pb, pb) + psi * np.eye(3)
    return float(np.max(np.abs(res) / terms))


@settings(max_examples=300, deadline=None)
@given(
    tau=st.floats(0.01, 5.0),
    psi=st.floats(1e-3, 1e6),
    s=st.floats(0.1, 10.0),
)
def test_the_kleinman_solution_solves_the_care_and_is_what_solve_are_returns(
    tau: float, psi: float, s: float
) -> None:
    a, b = cav_matrices(tau)
    p = _kleinman(a, b, psi, s)
    assert _care_residual(a, b, p, psi, s) < 1e-13
    assert np.array_equal(p, p.T) and np.all(np.linalg.eigvalsh(p) > 0)
    # scipy's own solution is off by up to about 1e-11 of P in this range (a 90-digit one
    # agrees with Kleinman's to 2e-15)
    ref = scipy.linalg.solve_continuous_are(a, b[:, None], psi * np.eye(3), np.array([[1 / s]]))
    assert np.abs(p - ref).max() <= 1e-9 * np.abs(ref).max()
    assert np.array_equal(solve_are(a, b, psi, s), p)


def test_a_care_scipys_solver_fails_on_some_cpus_is_solved() -> None:
    # With OpenBLAS's Haswell, Zen and Prescott kernels scipy raises "Reordering of (A, B)
    # failed" here (SkylakeX's return a P): the design must not depend on the CPU.
    tau, psi, s = 0.05172903743004122, 4.160630291633621e-05, 0.06063718085610688
    a, b = cav_matrices(tau)
    p = solve_are(a, b, psi, s)
    assert _care_residual(a, b, p, psi, s) < 1e-13
    assert np.array_equal(p, _kleinman(a, b, psi, s))


_BITS = """
import hashlib
import numpy as np
from controllers.nvsc import cav_matrices, solve_are
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario
out = []
for tau, psi, s in ((0.5, 1.0, 1.0), (0.1, 1000.0, 2.0), (0.9, 10.0, 3.0)):
    a, b = cav_matrices(tau)
    out.append(solve_are(a, b, psi, s).tobytes().hex())
for name, seed in (("paper-dos", 0), ("paper-dos-zim", 6)):
    res = simulate(build_setup(load_scenario(name, [], seed, env={})))
    h = hashlib.sha256()
    for arr in (res.x, res.u_cmd, res.u_applied, res.x0, res.gap_min):
        h.update(np.ascontiguousarray(arr).tobytes())
    out.append((name, len(res.t_ns), h.hexdigest()))
print(repr(out))
"""


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                    reason="OpenBLAS's x86-64 kernel names")  # fmt: skip
def test_the_are_solution_is_the_same_bits_whichever_blas_kernels_the_cpu_picks() -> None:
    # OpenBLAS picks its kernels by the CPU; Prescott (SSE3) runs on every x86-64 CPU, so
    # the default choice against it is what two machines would compute. scipy's own CARE
    # solution differs between the two in its last bits (seen on a Zen and a SkylakeX
    # CPU), and so did paper-dos-zim seed 6's ending (a collision or a divergence).
    runs = []
    for core in (None, "Prescott"):
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
        if core:
            env["OPENBLAS_CORETYPE"] = core
        r = subprocess.run([sys.executable, "-c", _BITS], env=env, capture_output=True,
                           text=True, check=True, cwd=Path(__file__).resolve().parents[2])  # fmt: skip
        runs.append(ast.literal_eval(r.stdout.strip().splitlines()[-1]))
    assert runs[0] == runs[1]


def make(cfg=None, n=3, s=None):
    cfg = cfg or NvscConfig(neurons=4, centres_range=((0.0, 100.0), (0.0, 40.0), (-5.0, 5.0)))
    taus = np.array([0.1, 0.3, 0.5])[:n]
    s = np.array([1.0, 2.0, 2.0])[:n] if s is None else s
    delta = np.zeros((n, 3))
    delta[:, 0] = -11.0 * np.arange(1, n + 1)
    return design(cfg, taus, 0.1, s, delta)


def reference_tick(d, x, x0, f0, ne, neb, xhat, eta, x_prev, u_app, u_d_prev, period, n_obs):
    """Literal numpy transcription of (9), (16), (19)-(22); no freezing."""
    cfg = d.config
    phi = cfg.boundary_layer
    out = {"u": [], "xhat": [], "eta": [], "fhat": [], "uhat": [], "u_d": []}
    for i in range(d.n):
        a, b, p = d.a[i], d.b[i][:, None], d.p[i]
        eps = np.diag(cfg.eps)
        g = np.linalg.inv(b @ b.T + eps)
        bf = np.array([[0.0], [0.0], [1.0]])
        act = lambda z: np.tanh((z[:, None] - d.centres) * d.inv_scales)  # noqa: E731
        fhat = lambda z, i=i, act=act: float(np.sum(eta[i] * act(z)))  # noqa: E731
        # observer over the previous period
        xh = xhat[i].copy()
        fo = fhat(xh)
        h = period / n_obs
        for k in range(n_obs):
            xi = x_prev[i] + (x[i] - x_prev[i]) * k / n_obs
            uh = -np.asarray(cfg.k_o) * np.tanh(p @ (xi - xh) / phi)
            xh = xh + h * (a @ xh + b[:, 0] * u_app[i] + u_d_prev[i] - uh + bf[:, 0] * fo)
        e = x[i] - x0 - d.delta[i]
        th = np.tanh(p @ e / phi)
        fh = fhat(x[i])
        ubar = bf[:, 0] * (f0 - fh) - np.asarray(cfg.k_u) * th - (a - d.a0) @ x0 - a @ d.delta[i]
        u_d = (eps @ g @ ubar[:, None])[:, 0]
        uhat = -np.asarray(cfg.k_o) * np.tanh(p @ (x[i] - xh) / phi)
        kc = np.asarray(cfg.k_c)
        u = (
            -0.5 * (b.T @ p @ (d.s[i] * e - th * ne[i]))[0]
            - 0.5 * (b.T @ p @ (kc * th * neb[i]))[0]
            + (b.T @ g @ uhat)[0]
            + (b.T @ g @ ubar)[0]
        )
        pe3 = (e @ p @ bf)[0]
        eta_new = eta[i] + period / cfg.k_eta * act(x[i]) * pe3
        for k_, v in (
            ("u", u),
            ("xhat", xh),
            ("eta", eta_new),
            ("fhat", fh),
            ("uhat", uhat),
            ("u_d", u_d),
        ):
            out[k_].append(v)
    return {k: np.array(v) for k, v in out.items()}


def random_inputs(rng, d):
    n = d.n
    x0 = np.array([120.0, 21.0, 0.4])
    x = np.stack([x0 + d.delta[i] + rng.normal(0, [0.5, 0.3, 0.2]) for i in range(n)])
    e_all = np.vstack([np.zeros(3), x - x0 - d.delta])
    alpha = np.array([[0, 0, 0, 0], [1, 0, 0, 0], [1, 1, 0, 0], [1, 0, 1, 0]], float)[
        : n + 1, : n + 1
    ]
    ne, neb = neighbour_sums(alpha[1:], e_all, d.config.varrho)
    return x, x0, ne, neb


def test_kernel_matches_reference_transcription():
    rng = np.random.default_rng(1)
    d = make()
    ctrl = NvscController(d, 0.01)
    x, x0, ne, neb = random_inputs(rng, d)
    st = ctrl.initial_state(x)
    # Put the controller in a non-trivial state: first tick, then perturb.
    st.started = True
    st.eta[:] = rng.normal(0, 0.5, st.eta.shape)
    st.xhat[:] = x + rng.normal(0, 0.05, x.shape)
    st.x_prev[:] = x - np.array([0.2, 0.004, 0.0])
    st.u_d_prev[:] = rng.normal(0, 1.0, (d.n, 3))
    u_app = rng.normal(5.0, 0.5, d.n)
    ref = reference_tick(
        d,
        x,
        x0,
        -3.0,
        ne,
        neb,
        st.xhat.copy(),
        st.eta.copy(),
        st.x_prev.copy(),
        u_app,
        st.u_d_prev.copy(),
        0.01,
        d.config.observer_substeps,
    )
    out = ctrl.step(
        st, TickInputs(x, x0, -3.0, ne, neb, np.zeros(d.n, bool), np.full(d.n, -1), u_app, 7)
    )
    np.testing.assert_allclose(out.u, ref["u"], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(out.fhat, ref["fhat"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out.uhat, ref["uhat"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out.u_d, ref["u_d"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(st.xhat, ref["xhat"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(st.eta, ref["eta"], rtol=1e-12, atol=1e-12)


def test_single_vehicle_selection_gives_the_same_command():
    rng = np.random.default_rng(2)
    d = make()
    x, x0, ne, neb = random_inputs(rng, d)
    full = NvscController(d, 0.01)
    st = full.initial_state(x)
    out = full.step(
        st, TickInputs(x, x0, 1.0, ne, neb, np.zeros(3, bool), np.full(3, -1), np.zeros(3), 0)
    )
    for i in range(3):
        one = NvscController(d.select([i]), 0.01)
        s1 = one.initial_state(x[[i]])
        o1 = one.step(
            s1,
            TickInputs(
                x[[i]],
                x0,
                1.0,
                ne[[i]],
                neb[[i]],
                np.zeros(1, bool),
                np.full(1, -1),
                np.zeros(1),
                0,
            ),
        )
        assert o1.u[0] == pytest.approx(out.u[i], rel=1e-12)


def test_linear_baseline_is_the_are_term_plus_feedforward():
    cfg = CONTROLLERS["linear"](NvscConfig(neurons=3))
    d = make(cfg)
    rng = np.random.default_rng(3)
    x, x0, ne, neb = random_inputs(rng, d)
    ctrl = NvscController(d, 0.01)
    out = ctrl.step(
        ctrl.initial_state(x),
        TickInputs(x, x0, 2.0, ne, neb, np.zeros(3, bool), np.full(3, -1), np.zeros(3), 0),
    )
    for i in range(3):
        e = x[i] - x0 - d.delta[i]
        ff = np.array([0.0, 0.0, 2.0]) - (d.a[i] - d.a0) @ x0 - d.a[i] @ d.delta[i]
        assert out.u[i] == pytest.approx(-0.5 * d.s[i] * d.btp[i] @ e + d.g_ubar[i] @ ff, rel=1e-12)


def test_freezing_rolls_back_to_tk_and_holds_until_the_link_returns():
    d = make(n=1, s=np.array([1.0]))
    ctrl = NvscController(d, 0.01, ring=8)
    rng = np.random.default_rng(4)
    x0 = np.array([0.0, 20.0, 0.0])
    x = np.array([[-11.0 + 0.3, 20.1, 0.0]])
    st = ctrl.initial_state(x)
    z = np.zeros((1, 3))
    etas, uhats = [], []
    for k in range(6):
        xk = x + rng.normal(0, 0.05, (1, 3))
        etas.append(st.eta.copy())
        out = ctrl.step(
            st, TickInputs(xk, x0, 0.0, z, z, np.zeros(1, bool), np.array([k - 1]), np.zeros(1), k)
        )
        uhats.append(out.uhat.copy())
    # The plant accepted command 2 last and now reports a hold: roll back to t_k = tick 2.
    out = ctrl.step(
        st, TickInputs(x, x0, 0.0, z, z, np.ones(1, bool), np.array([2]), np.zeros(1), 6)
    )
    assert out.frozen[0]
    np.testing.assert_array_equal(st.eta, etas[2])
    np.testing.assert_array_equal(out.uhat, uhats[2])
    for k in range(7, 10):
        out = ctrl.step(
            st,
            TickInputs(x + 0.1 * k, x0, 0.0, z, z, np.ones(1, bool), np.array([2]), np.zeros(1), k),
        )
        np.testing.assert_array_equal(st.eta, etas[2])
        np.testing.assert_array_equal(out.uhat, uhats[2])
    out = ctrl.step(
        st, TickInputs(x, x0, 0.0, z, z, np.zeros(1, bool), np.array([9]), np.zeros(1), 10)
    )
    assert not out.frozen[0]
    assert not np.array_equal(st.eta, etas[2])


def test_zim_does_not_freeze():
    cfg = CONTROLLERS["zim"](NvscConfig(neurons=3))
    assert not cfg.freeze_on_attack
    d = make(cfg, n=1, s=np.array([1.0]))
    ctrl = NvscController(d, 0.01)
    x = np.array([[-11.0 + 0.3, 20.1, 0.0]])
    st = ctrl.initial_state(x)
    z = np.zeros((1, 3))
    before = st.eta.copy()
    out = ctrl.step(
        st,
        TickInputs(
            x,
            np.array([0.0, 20.0, 0.0]),
            0.0,
            z,
            z,
            np.ones(1, bool),
            np.array([0]),
            np.zeros(1),
            1,
        ),
    )
    assert not out.frozen[0]
    assert not np.array_equal(st.eta, before)


def test_paper_injection_uses_b_transpose():
    cfg = dataclasses.replace(NvscConfig(neurons=3), observer_injection="paper")
    d = make(cfg)
    np.testing.assert_allclose(d.g_obs, d.b)
    d2 = make(NvscConfig(neurons=3))
    np.testing.assert_allclose(d2.g_obs, d2.g_ubar)


def test_literal_activation_is_tanh_of_the_state():
    cfg = NvscConfig(neurons=5, activation="literal")
    d = make(cfg)
    assert np.all(d.centres == 0) and np.all(d.inv_scales == 1)


def test_observer_substeps_keep_the_explicit_step_stable():
    from controllers.nvsc import OBSERVER_STEP_TARGET, observer_stiffness, observer_substeps

    for k_o, phi in ((10.0, 1.0), (200.0, 1.0), (200.0, 10.0)):
        d = make(NvscConfig(neurons=3, k_o=(k_o,) * 3, boundary_layer=phi))
        n = observer_substeps(d, 0.01)
        assert n >= d.config.observer_substeps
        assert 0.01 / n * observer_stiffness(d) <= OBSERVER_STEP_TARGET
    # Very stiff gains hit the cost cap; `nvsc check` reports the resulting step.
    d = make(NvscConfig(neurons=3, psi=1000.0, k_o=(1000.0,) * 3))
    assert observer_substeps(d, 0.01) == 1000
