"""Neural-variable-structure consensus controller (SPEC 5-6, paper (15)-(22), (38)-(41), (61)-(64)).

One implementation, vectorised over vehicles: the in-process simulation calls it for the
whole platoon, a bus controller node for a single vehicle (``n = 1``). The per-tick work is a
numba kernel looping over vehicles; :func:`design` does the one-off algebra (CARE, ``G_i``).

Per follower ``i`` at a control tick, with ``E = X - X_0 - delta``, ``th = tanh(P E / phi)``::

    fhat  = sum_{l,k} eta[l,k] tanh((x_l - c_lk) / s_l)                       (9)
    ubar  = B_f (f_0 - fhat) - K_u th - (A - A_0) X_0 - A delta                 (19)
    u_d   = eps G ubar,  G = (B B^T + eps)^-1                                   (18)
    uhat  = -K_o tanh(P (X - Xhat) / phi)                                        (22)
    u     = -1/2 B^T P sum_j alpha_ij (E - th * E_j + K_C th * Ebar_j)
            + g_o . uhat + B^T G ubar                                           (16)
    eta'  = K_eta^-1 phi(X) (P E)_3                                             (20)
    Xhat' = A Xhat + B u_applied + u_d - uhat + B_f fhat(Xhat)                  (21)

``phi`` is the boundary layer of the switching terms (1 = the paper). ``g_o`` is ``B^T G``
(regularised observer injection, the default) or ``B^T`` (the paper's literal (16)).
While the plant reports that the link is attacked (its hold flag), ``eta`` and the ``uhat``
of the command are frozen at their values at ``t_k``, the tick of the last command the plant
accepted ((41), (63), (64)); they resume with fresh values when the link returns. The
observer itself keeps running on the measurements and the applied (held) input.

The observer is propagated over the *previous* period at each tick, with the measured
state interpolated linearly between the two samples and ``n_obs`` Euler sub-steps: the
observer gain is high (``K_o P``) and a single Euler step of the control period would be
unstable, while holding the sample would pull ``Xhat`` towards a stale position.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_continuous_are

from nvsc.errors import ConfigError, DesignError
from nvsc.jit import njit
from nvsc.libm import tanh
from nvsc.registry import Registry

#: Controller variants: functions that adjust an :class:`NvscConfig`.
CONTROLLERS: Registry[Callable[[NvscConfig], NvscConfig]] = Registry("controller")
register_controller = CONTROLLERS.register

#: Cap of the automatic observer sub-stepping (a cost bound for very stiff gains).
MAX_OBSERVER_SUBSTEPS = 1000
#: Target of ``h * K_o * lambda_max(P) / phi`` for the explicit observer step.
OBSERVER_STEP_TARGET = 0.5
#: Time constant of the model mismatch a stale state's prediction uses (s).
LUMP_FILTER_S = 0.05
#: A late own sample up to this many periods old, predicted to the tick, is the measurement
#: for the observer and the adaptation; an older one's prediction only feeds the control law,
#: the adaptation frozen (3 periods taken so diverged on paper-dos: docs/safety.md).
LATE_ADAPT_PERIODS = 2


@dataclass(frozen=True)
class NvscConfig:
    """Gains and switches of the controller (same for every vehicle unless arrays are given).

    Parameters
    ----------
    psi
        ARE weight ``psi_i`` of (17) (-).
    k_u, k_o, k_c
        Diagonals of ``K_u`` (m/s^3), ``K_o`` (state units/s) and ``K_C`` (-), length 3.
    varrho
        Shape of ``Ebar = E tanh(varrho E)`` (1/state unit); the paper needs ``> 1``.
    k_eta
        ``K_eta`` of (20) (scalar diagonal); learning rate is ``1/k_eta``.
    eps
        Diagonal of ``eps`` in ``G = (B B^T + eps)^-1``, length 3.
    boundary_layer
        ``phi`` in ``tanh(P E / phi)`` of every switching term (1 = the paper).
    neurons
        Number ``m`` of neurons per state component.
    activation
        ``"spread"``: ``tanh((x_l - c_lk)/s_l)`` with centres spread over ``centres_range``;
        ``"literal"``: ``tanh(x_l)`` for every k, the paper's (7).
    centres_range
        Per state component ``(low, high)`` of the neuron centres (m, m/s, m/s^2).
    estimator, observer, variable_structure
        Switch off the neural estimator, the disturbance observer, or the tanh-based terms
        (``K_u``, the ``th * E_j`` and ``K_C`` consensus terms).
    freeze_on_attack
        Freeze ``eta`` and ``uhat`` while the plant reports an attacked link.
    observer_injection
        ``"regularised"`` (``B^T G uhat``) or ``"paper"`` (``B^T uhat``).
    observer_substeps
        Least number of Euler sub-steps of the observer per control period; the controller
        raises it (up to :data:`MAX_OBSERVER_SUBSTEPS`) until the explicit step of the
        observer injection is stable, ``h K_o lambda_max(P) / phi <= 0.5``.
    leakage
        sigma-modification of (20), ``eta' -= leakage * eta`` (1/s); 0 is the paper.
    stale_rule
        Apply the stale-measurement rule (Remark 4 on state updates, beyond Algorithm 1):
        a stale own state is predicted open loop with the adaptation frozen, a stale
        neighbour is dead-reckoned, then left out of the consensus terms.
    stale_state_periods
        A measurement older than this many control periods is stale (>= 1).
    neighbour_timeout_s
        How long a stale neighbour is dead-reckoned before it is left out (s).
    stale_return_s
        Time constant over which the tracking error moves from the predicted to the fresh
        own state when measurements return (s); 0: at once.
    period_scaling
        At control periods longer than ``design_period_s``, scale ``K_eta`` with the period,
        so that the adaptive law's gain per tick stays what it was tuned for (the sampled
        estimator is what runs away at long periods: nvsc/sampling.py).
    design_period_s
        The control period the gains were tuned at (s).
    """

    psi: float = 10.0
    k_u: tuple[float, float, float] = (300.0, 300.0, 300.0)
    k_o: tuple[float, float, float] = (300.0, 300.0, 300.0)
    k_c: tuple[float, float, float] = (2.0, 2.0, 2.0)
    varrho: float = 2.0
    k_eta: float = 0.1
    eps: tuple[float, float, float] = (0.5, 0.5, 0.5)
    boundary_layer: float = 30.0
    neurons: int = 25
    activation: str = "spread"
    centres_range: tuple[tuple[float, float], ...] = ((0.0, 1000.0), (0.0, 40.0), (-8.0, 8.0))
    estimator: bool = True
    observer: bool = True
    variable_structure: bool = True
    freeze_on_attack: bool = True
    observer_injection: str = "regularised"
    observer_substeps: int = 10
    leakage: float = 0.0
    stale_rule: bool = True
    stale_state_periods: int = 1
    neighbour_timeout_s: float = 0.3
    stale_return_s: float = 0.1
    period_scaling: bool = True
    design_period_s: float = 0.01


@register_controller("nvsc")
def _nvsc(cfg: NvscConfig) -> NvscConfig:
    return cfg


@register_controller("zim")
def _zim(cfg: NvscConfig) -> NvscConfig:
    # The Fig. 9 comparison as far as the paper describes it: no freezing on attack; the
    # plant side zeroes the input on timeout (plant.timeout_action = "zero").
    return replace(cfg, freeze_on_attack=False)


@register_controller("linear")
def _linear(cfg: NvscConfig) -> NvscConfig:
    # The ARE term alone plus the leader feed-forward of (19): no estimator, no observer,
    # no switching terms.
    return replace(cfg, estimator=False, observer=False, variable_structure=False)


@dataclass(frozen=True)
class NvscDesign:
    """Everything computed once per platoon; arrays have a leading vehicle axis ``n``.

    Attributes
    ----------
    a, a0
        Plant matrices ``A_i`` (n, 3, 3) and leader ``A_0`` (3, 3).
    b
        ``B_i`` as vectors (n, 3).
    p
        ARE solutions ``P_i`` (n, 3, 3).
    s
        In-degrees ``s_i`` (n,).
    btp
        ``B_i^T P_i`` (n, 3).
    g_ubar, g_obs
        Row vectors applied to ``ubar`` and ``uhat`` in (16) (n, 3).
    eps_g
        ``eps G_i`` (n, 3, 3).
    delta
        Formation offsets ``delta_i`` (n, 3).
    centres, inv_scales
        Neuron centres (3, m) and inverse scales (3, m).
    """

    config: NvscConfig
    a: NDArray[np.float64]
    a0: NDArray[np.float64]
    b: NDArray[np.float64]
    p: NDArray[np.float64]
    s: NDArray[np.float64]
    btp: NDArray[np.float64]
    g_ubar: NDArray[np.float64]
    g_obs: NDArray[np.float64]
    eps_g: NDArray[np.float64]
    delta: NDArray[np.float64]
    centres: NDArray[np.float64]
    inv_scales: NDArray[np.float64]
    k_u: NDArray[np.float64]
    k_o: NDArray[np.float64]
    k_c: NDArray[np.float64]

    @property
    def n(self) -> int:
        """Number of vehicles this design controls."""
        return int(self.s.shape[0])

    def select(self, idx: list[int]) -> NvscDesign:
        """The design restricted to vehicles ``idx`` (0-based), for a single-vehicle node."""
        take = {
            k: getattr(self, k)[idx]
            for k in ("a", "b", "p", "s", "btp", "g_ubar", "g_obs", "eps_g", "delta")
        }
        return replace(self, **take)


def cav_matrices(tau: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``A_i`` and ``B_i`` of (77) for drivetrain constant ``tau`` (s)."""
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
    b = np.array([0.0, 0.0, 1.0 / tau])
    return a, b


def solve_are(
    a: NDArray[np.float64], b: NDArray[np.float64], psi: float, s: float
) -> NDArray[np.float64]:
    """``P`` of (17): ``A^T P + P A - s P B B^T P + psi I = 0`` (CARE with ``R = 1/s``).

    The same bits whatever BLAS kernels the CPU gets: scipy's solver runs on OpenBLAS,
    whose kernels are chosen by the CPU and round differently (P moved by a few ulps
    between OpenBLAS's Haswell, SkylakeX and Prescott kernels), and a run that diverges
    (``paper-dos-zim``) amplifies that into a different outcome. So ``P`` comes from
    Newton-Kleinman iterations in compiled scalar arithmetic (:func:`_kleinman`, no BLAS),
    started from a gain that depends on ``A`` and ``B`` alone, and is kept if it solves
    (17) to 1e-10 of the size of its terms and is positive definite (it is within 2e-15
    of a 90-digit solution where scipy's is off by up to 1e-10). Only where the iterations
    do not settle (200 of them) or fail that check does scipy's solver answer, and its
    failure is the error naming psi and s.
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    with np.errstate(all="ignore"):
        p = _kleinman(a, b, float(psi), float(s))
        if np.all(np.isfinite(p)):
            pb = p @ b
            terms = np.abs(a.T @ p) + np.abs(p @ a) + s * np.abs(np.outer(pb, pb)) + psi
            res = a.T @ p + p @ a - s * np.outer(pb, pb) + psi * np.eye(3)
            if np.all(np.abs(res) <= 1e-10 * terms) and np.all(np.linalg.eigvalsh(p) > 0):
                return p
    try:
        with np.errstate(all="ignore"):  # gains that overflow: the non-finite P says it
            ref = solve_continuous_are(a, b.reshape(3, 1), psi * np.eye(3), np.array([[1.0 / s]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"the ARE (17) has no finite solution for psi = {psi:g}, "
                          f"s = {s:g} ({exc})") from exc  # fmt: skip
    if not np.all(np.isfinite(ref)):
        raise DesignError(f"the ARE (17) has no finite solution for psi = {psi:g}, s = {s:g}")
    return 0.5 * (ref + ref.T)


@njit(cache=True)
def _solve_into(m, rhs):  # pragma: no cover - jitted
    """Solve ``m x = rhs`` in place (Gaussian elimination, partial pivoting); False if
    singular. Plain scalar loops: the same operations in the same order on any CPU."""
    n = rhs.shape[0]
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[piv, c]):
                piv = r
        if m[piv, c] == 0.0:
            return False
        if piv != c:
            for k in range(n):
                m[c, k], m[piv, k] = m[piv, k], m[c, k]
            rhs[c], rhs[piv] = rhs[piv], rhs[c]
        for r in range(c + 1, n):
            f = m[r, c] / m[c, c]
            for k in range(c, n):
                m[r, k] -= f * m[c, k]
            rhs[r] -= f * rhs[c]
    for c in range(n - 1, -1, -1):
        acc = rhs[c]
        for k in range(c + 1, n):
            acc -= m[c, k] * rhs[k]
        rhs[c] = acc / m[c, c]
    return True


@njit(cache=True)
def _lyap_sym(ak, q, out):  # pragma: no cover - jitted
    """``X`` of ``ak^T X + X ak + q = 0`` (``q`` symmetric) into ``out``, solved for the
    upper triangle of ``X``; False if singular."""
    n = ak.shape[0]
    nu = n * (n + 1) // 2
    idx = np.empty((n, n), dtype=np.int64)
    u = 0
    for i in range(n):
        for j in range(i, n):
            idx[i, j] = u
            idx[j, i] = u
            u += 1
    m = np.zeros((nu, nu))
    rhs = np.empty(nu)
    for i in range(n):
        for j in range(i, n):
            e = idx[i, j]
            rhs[e] = -q[i, j]
            for k in range(n):
                m[e, idx[k, j]] += ak[k, i]  # (ak^T X)_ij
                m[e, idx[i, k]] += ak[k, j]  # (X ak)_ij
    if not _solve_into(m, rhs):
        return False
    for i in range(n):
        for j in range(n):
            out[i, j] = rhs[idx[i, j]]
    return True


@njit(cache=True)
def _kleinman(a, b, psi, s):  # pragma: no cover - jitted
    """The stabilising solution of the CARE (17) by Newton-Kleinman iterations.

    Start: the gain ``K_0`` placing all three poles of ``A - B K_0`` at -1 1/s (Ackermann's
    formula), then ``P_k`` solves ``(A - B K)^T P + P (A - B K) + psi I + K^T K / s = 0``
    with ``K = s B^T P_{k-1}``; stops three iterations after the step falls below 1e-13 of
    ``P`` (or when it is zero). NaN where it breaks down or has not settled after 200.
    """
    n = 3
    out = np.full((n, n), np.nan)
    # controllability matrix C = [b, A b, A^2 b]; q^T = e_3^T C^-1 solves C^T q = e_3
    c = np.empty((n, n))
    for i in range(n):
        c[i, 0] = b[i]
    for col in range(1, n):
        for i in range(n):
            acc = 0.0
            for k in range(n):
                acc += a[i, k] * c[k, col - 1]
            c[i, col] = acc
    ct = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            ct[i, j] = c[j, i]
    q = np.zeros(n)
    q[n - 1] = 1.0
    if not _solve_into(ct, q):
        return out
    # phi(A) = (A + I)^3
    ai = a.copy()
    for i in range(n):
        ai[i, i] += 1.0
    phi = np.eye(n)
    for _ in range(n):
        nxt = np.zeros((n, n))
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += phi[i, k] * ai[k, j]
                nxt[i, j] = acc
        phi = nxt
    gain = np.zeros(n)
    for j in range(n):
        acc = 0.0
        for k in range(n):
            acc += q[k] * phi[k, j]
        gain[j] = acc
    p = np.zeros((n, n))
    ak = np.empty((n, n))
    rhs = np.empty((n, n))
    settled = -1
    for _ in range(200):
        for i in range(n):
            for j in range(n):
                ak[i, j] = a[i, j] - b[i] * gain[j]
                rhs[i, j] = gain[i] * gain[j] / s
            rhs[i, i] += psi
        nxt = np.empty((n, n))
        if not _lyap_sym(ak, rhs, nxt):
            return out
        step = 0.0
        big = 0.0
        for i in range(n):
            for j in range(n):
                step = max(step, abs(nxt[i, j] - p[i, j]))
                big = max(big, abs(nxt[i, j]))
        p = nxt
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += b[k] * p[k, j]
            gain[j] = s * acc
        if not (step == step) or not (big == big):
            return out
        if step == 0.0:
            return p
        if settled < 0 and step <= 1e-13 * big:
            settled = 0
        if settled >= 0:
            settled += 1
            if settled > 3:
                return p
    return out  # not settled


def design(
    cfg: NvscConfig,
    taus: NDArray[np.float64],
    tau0: float,
    in_degree: NDArray[np.float64],
    delta: NDArray[np.float64],
    are: Callable[[NDArray[np.float64], NDArray[np.float64], float, float], NDArray[np.float64]]
    | None = None,
) -> NvscDesign:
    """Compute the per-vehicle matrices of the controller.

    Parameters
    ----------
    cfg
        Gains and switches.
    taus
        Follower drivetrain constants (s), shape ``(n,)``.
    tau0
        Leader drivetrain constant (s).
    in_degree
        ``s_i`` per follower, shape ``(n,)``; all must be > 0.
    delta
        Formation offsets ``delta_i`` (m, m/s, m/s^2), shape ``(n, 3)``.
    are
        Solver of the ARE (17) with :func:`solve_are`'s signature (default: it); a caller
        that designs the same controllers many times may pass a memo of it.
    """
    are = solve_are if are is None else are
    n = len(taus)
    if np.any(in_degree <= 0):
        raise ConfigError("topology", "", "every follower needs at least one neighbour (s_i > 0)")
    a = np.empty((n, 3, 3))
    b = np.empty((n, 3))
    p = np.empty((n, 3, 3))
    eps_g = np.empty((n, 3, 3))
    g_ubar = np.empty((n, 3))
    g_obs = np.empty((n, 3))
    eps = np.diag(np.asarray(cfg.eps, dtype=np.float64))
    for i, tau in enumerate(taus):
        a[i], b[i] = cav_matrices(float(tau))
        p[i] = are(a[i], b[i], cfg.psi, float(in_degree[i]))
        g = np.linalg.inv(np.outer(b[i], b[i]) + eps)
        eps_g[i] = eps @ g
        g_ubar[i] = b[i] @ g
        g_obs[i] = g_ubar[i] if cfg.observer_injection == "regularised" else b[i]
    a0, _ = cav_matrices(tau0)
    m = cfg.neurons
    centres = np.empty((3, m))
    inv_scales = np.empty((3, m))
    for l_, (lo, hi) in enumerate(cfg.centres_range):
        if cfg.activation == "literal":
            centres[l_] = 0.0
            inv_scales[l_] = 1.0
        else:
            centres[l_] = np.linspace(lo, hi, m) if m > 1 else 0.5 * (lo + hi)
            width = (hi - lo) / max(m - 1, 1)
            inv_scales[l_] = 1.0 / width
    return NvscDesign(
        config=cfg,
        a=a,
        a0=a0,
        b=b,
        p=p,
        s=np.asarray(in_degree, dtype=np.float64).copy(),
        btp=np.einsum("ni,nij->nj", b, p),
        g_ubar=g_ubar,
        g_obs=g_obs,
        eps_g=eps_g,
        delta=np.asarray(delta, dtype=np.float64).copy(),
        centres=centres,
        inv_scales=inv_scales,
        k_u=np.asarray(cfg.k_u, dtype=np.float64),
        k_o=np.asarray(cfg.k_o, dtype=np.float64),
        k_c=np.asarray(cfg.k_c, dtype=np.float64),
    )


def neighbour_sums(
    alpha_rows: NDArray[np.float64],
    e_all: NDArray[np.float64],
    varrho: float,
    rows: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``sum_j alpha_ij E_j`` and ``sum_j alpha_ij Ebar_j`` for the rows ``alpha_rows``.

    Parameters
    ----------
    alpha_rows
        Rows of the adjacency for the controlled vehicles, shape ``(n, N+1)``.
    e_all
        Errors of every node, leader first (its error is zero), shape ``(N+1, 3)``.
    varrho
        Shape parameter of ``Ebar``.
    rows
        ``sparse_rows(alpha_rows)``, for a caller that sums over the same rows every tick.
    """
    ptr, cols, vals = sparse_rows(alpha_rows) if rows is None else rows
    out_e = np.empty((len(ptr) - 1, 3))
    out_eb = np.empty((len(ptr) - 1, 3))
    sparse_neighbour_sums(ptr, cols, vals, np.ascontiguousarray(e_all, dtype=np.float64),
                          float(varrho), out_e, out_eb)  # fmt: skip
    return out_e, out_eb


def sparse_rows(
    alpha_rows: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """The nonzero entries of adjacency rows ``(n, N+1)`` as compressed rows
    ``(row pointers (n+1,), columns, weights)``, columns ascending."""
    a = np.ascontiguousarray(alpha_rows, np.float64)
    ptr = np.empty(a.shape[0] + 1, np.int64)
    cols = np.empty(a.size, np.int64)
    vals = np.empty(a.size)
    q = compress_rows(a, ptr, cols, vals)
    return ptr, cols[:q].copy(), vals[:q].copy()


@njit(cache=True)
def compress_rows(rows, ptr, cols, vals):  # pragma: no cover - jitted
    """:func:`sparse_rows` into ``ptr`` (n+1,), ``cols`` and ``vals`` (room for every
    entry); returns the number of nonzero entries. The whole-run kernel calls it for the
    re-normalised weights of a tick with a timed-out neighbour."""
    q = 0
    for i in range(rows.shape[0]):
        ptr[i] = q
        for j in range(rows.shape[1]):
            w = rows[i, j]
            if w != 0.0:  # (as np.nonzero: -0 is zero, NaN is not)
                cols[q] = j
                vals[q] = w
                q += 1
    ptr[rows.shape[0]] = q
    return q


@njit(cache=True)
def sparse_neighbour_sums(ptr, cols, vals, e_all, varrho, out_e, out_eb):  # pragma: no cover
    """:func:`neighbour_sums` over compressed rows (:func:`sparse_rows`), written to
    ``out_e`` and ``out_eb`` (n, 3): a sparse graph of N followers costs O(edges), and the
    simulation and the whole-run kernel add in the same order (bit for bit)."""
    for i in range(ptr.shape[0] - 1):
        for r in range(3):
            acc_e = 0.0
            acc_b = 0.0
            for q in range(ptr[i], ptr[i + 1]):
                v = e_all[cols[q], r]
                acc_e += vals[q] * v
                acc_b += vals[q] * (v * tanh(varrho * v))
            out_e[i, r] = acc_e
            out_eb[i, r] = acc_b


def predict_heard(
    x: NDArray[np.float64], age_ticks: NDArray[np.int64], period_s: float, horizon_ticks: int
) -> NDArray[np.float64]:
    """Dead-reckon last-heard states ``x`` (rows ``(p, v, a)``) by their age.

    Constant acceleration for up to ``horizon_ticks`` periods, constant velocity after;
    rows of age 0 are returned untouched (bit for bit).

    Parameters
    ----------
    x
        Last heard states, shape ``(M, 3)`` (m, m/s, m/s^2).
    age_ticks
        Age of each in control periods, shape ``(M,)``.
    period_s
        Control period (s).
    horizon_ticks
        Periods over which the acceleration is extrapolated.
    """
    out = np.array(x, dtype=np.float64, copy=True)
    _predict_into(np.ascontiguousarray(age_ticks, np.int64), float(period_s), int(horizon_ticks),
                  out)  # fmt: skip
    return out


@njit(cache=True)
def _predict_into(age_ticks, period_s, horizon_ticks, x):  # pragma: no cover - jitted
    """:func:`predict_heard` in place (the whole-run kernel calls it directly)."""
    for j in range(x.shape[0]):
        age = age_ticks[j]
        if age <= 0:
            continue
        t = age * period_s
        ta = min(age, horizon_ticks) * period_s
        p, v, a = x[j, 0], x[j, 1], x[j, 2]
        v_end = v + a * ta
        x[j, 0] = p + v * ta + 0.5 * a * ta * ta + v_end * (t - ta)
        x[j, 1] = v_end
        x[j, 2] = 0.0 if age > horizon_ticks else a


def consensus_weights(
    alpha_rows: NDArray[np.float64], keep: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """Adjacency rows with the sources not in ``keep`` left out, re-normalised.

    Each row keeps its in-degree ``s_i`` (the ARE of (17) was solved for it): the kept
    weights are scaled up to it, and a row left with no source puts it all on the leader
    (column 0), whose broadcast keeps the graph rooted.

    Parameters
    ----------
    alpha_rows
        Rows of the adjacency, shape ``(n, N+1)``, leader first.
    keep
        Which sources are used, shape ``(N+1,)`` (the leader's entry is ignored: always kept).
    """
    if keep[1:].all():
        return alpha_rows
    out = np.empty(alpha_rows.shape)
    _weights_into(np.ascontiguousarray(alpha_rows, np.float64),
                  np.ascontiguousarray(keep, np.bool_), out)  # fmt: skip
    return out


@njit(cache=True)
def _pairwise_leaf(a, i, start, m):  # pragma: no cover - jitted
    # numpy's pairwise summation of a[i, start:start + m] for m <= 128: its order, its bits.
    if m < 8:
        res = -0.0
        for q in range(start, start + m):
            res += a[i, q]
        return res
    r0, r1, r2, r3 = a[i, start], a[i, start + 1], a[i, start + 2], a[i, start + 3]
    r4, r5, r6, r7 = a[i, start + 4], a[i, start + 5], a[i, start + 6], a[i, start + 7]
    q = 8
    while q < m - (m % 8):
        b = start + q
        r0 += a[i, b]
        r1 += a[i, b + 1]
        r2 += a[i, b + 2]
        r3 += a[i, b + 3]
        r4 += a[i, b + 4]
        r5 += a[i, b + 5]
        r6 += a[i, b + 6]
        r7 += a[i, b + 7]
        q += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while q < m:
        res += a[i, start + q]
        q += 1
    return res


@njit(cache=True)
def _row_sum(a, i):  # pragma: no cover - jitted
    """``a[i].sum()`` in numpy's order (its reduction along the last axis is pairwise: blocks
    of at most 128 summed eight ways, halves of larger ones added), so equal bit for bit.
    The halving is walked with a stack (a recursive jitted function does not cache)."""
    m = a.shape[1]
    if m <= 128:
        return _pairwise_leaf(a, i, 0, m)
    starts = np.empty(64, np.int64)
    sizes = np.empty(64, np.int64)
    phase = np.zeros(64, np.int64)
    vals = np.empty(64)
    starts[0], sizes[0], top, nv = 0, m, 1, 0
    while top > 0:
        t = top - 1
        mm = sizes[t]
        if mm <= 128:
            vals[nv] = _pairwise_leaf(a, i, starts[t], mm)
            nv += 1
            top -= 1
            continue
        n2 = mm // 2
        n2 -= n2 % 8
        if phase[t] == 0:  # the first half
            phase[t] = 1
            starts[top], sizes[top], phase[top] = starts[t], n2, 0
            top += 1
        elif phase[t] == 1:  # the second
            phase[t] = 2
            starts[top], sizes[top], phase[top] = starts[t] + n2, mm - n2, 0
            top += 1
        else:  # both done: their sum
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
    return vals[0]


@njit(cache=True)
def _weights_into(alpha_rows, keep, out):  # pragma: no cover - jitted
    """:func:`consensus_weights` (some source left out) written to ``out``; the whole-run
    kernel calls it directly."""
    n, m = alpha_rows.shape
    for i in range(n):
        s = _row_sum(alpha_rows, i)
        for j in range(m):
            out[i, j] = alpha_rows[i, j] * (1.0 if (keep[j] or j == 0) else 0.0)
        kept = _row_sum(out, i)
        f = s / kept if kept > 0 else 0.0
        for j in range(m):
            out[i, j] = out[i, j] * f
        if kept <= 0:
            out[i, 0] = s


@dataclass(frozen=True)
class HeardView:
    """What a controller uses of the frames it heard, after the stale-measurement rule.

    Attributes
    ----------
    x
        States used, leader first: fresh ones as heard, stale ones dead-reckoned (N+1, 3).
    weights
        Adjacency rows with timed-out neighbours left out, re-normalised (n, N+1).
    own_fresh
        Whether each controlled vehicle's own measurement is fresh (n,).
    own_age
        Periods since each controlled vehicle's own measurement was sampled (n,).
    """

    x: NDArray[np.float64]
    weights: NDArray[np.float64]
    own_fresh: NDArray[np.bool_]
    own_age: NDArray[np.int64]


def heard_view(
    cfg: NvscConfig,
    alpha_rows: NDArray[np.float64],
    own: NDArray[np.int64],
    x_heard: NDArray[np.float64],
    age_ticks: NDArray[np.int64],
    period_s: float,
) -> HeardView:
    """Apply the stale-measurement rule to what the controllers of ``own`` heard.

    Parameters
    ----------
    cfg
        The controller's configuration (``stale_rule``, ``stale_state_periods``,
        ``neighbour_timeout_s``).
    alpha_rows
        Adjacency rows of the controlled vehicles, shape ``(n, N+1)``.
    own
        Node index (1-based follower number) of each controlled vehicle, shape ``(n,)``.
    x_heard
        Last heard states, leader first, shape ``(N+1, 3)``.
    age_ticks
        Periods since each was sampled (0 = this tick's), shape ``(N+1,)``.
    period_s
        Control period (s).
    """
    own_age = np.asarray(age_ticks, np.int64)[own]
    if not cfg.stale_rule:
        return HeardView(x_heard, alpha_rows, np.ones(len(own), np.bool_), own_age)
    timeout = max(1, round(cfg.neighbour_timeout_s / period_s))
    x = predict_heard(x_heard, age_ticks, period_s, timeout)
    keep = age_ticks <= timeout
    return HeardView(x, consensus_weights(alpha_rows, keep),
                     own_age < cfg.stale_state_periods, own_age)  # fmt: skip


def view_sums(
    view: HeardView, delta: NDArray[np.float64], varrho: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`neighbour_sums` of the states a :class:`HeardView` uses.

    Parameters
    ----------
    view
        From :func:`heard_view`; its first row is the leader's state used.
    delta
        Formation offsets of every follower, shape ``(N, 3)``.
    varrho
        Shape parameter of ``Ebar``.
    """
    e_all = np.zeros((len(view.x), 3))
    e_all[1:] = view.x[1:] - view.x[0] - delta
    return neighbour_sums(view.weights, e_all, varrho)


@dataclass
class NvscState:
    """Mutable controller state (one row per vehicle); owned by one controller.

    Attributes
    ----------
    xhat
        Observer state (n, 3).
    eta
        Estimator weights (n, 3, m).
    frozen
        Whether the vehicle's adaptation is frozen (n,).
    uhat_frozen
        ``uhat`` held while frozen (n, 3).
    x_prev, u_d_prev
        Previous tick's state used (the measurement, its prediction, or the blend between
        them) and virtual disturbance.
    ring_eta, ring_uhat, ring_ud, ring_seq
        Snapshots of the last ticks by command counter, for the roll-back to ``t_k``.
    stale
        Consecutive ticks up to the last one at which the own state was predicted (its
        measurement stale); 0 after a fresh one.
    lump, lump_n
        The acceleration's mismatch beyond the model and ``fhat`` (m/s^3), from pairs of
        fresh samples, low-passed (:data:`LUMP_FILTER_S`; the first one taken as it is), and
        how many were taken (n,). The prediction of a stale state adds it to ``a'``;
        position and speed follow the exact kinematics ``p' = v``, ``v' = a``.
    uh_cmd_last
        The ``uhat`` that entered the last command computed from a fresh measurement (n, 3).
    u_cmd_prev
        The previous tick's command (m/s^2) (n,).
    eo_hold
        Observer error at the last tick with a fresh measurement, kept while predicting
        (n, 3).
    x_meas
        The measurement chain: the last sample, or its prediction while stale (n, 3).
    ret_off
        Predicted minus measured state, decaying after a return from a prediction (n, 3).
    ret_decay
        Its decay per tick, set at each return from the outage's length (n,).
    act_x, act
        The state at which the estimator's activations were last evaluated (n, 3) and those
        activations (n, 3, m): the mismatch of the next tick evaluates ``fhat`` at that very
        state (bit for bit the same tanh values, a third of a tick's cost).
    anchor
        The tick of the newest sample the measurement chain starts from (n,): the last
        fresh one, or a late one that came while the state was stale; -1 before any.
    ring_up
        The input the plant was taken to apply over the period ending at each of the last
        ticks, by tick (ring, n): a late sample's prediction runs over them.
    started
        False until the first tick.
    """

    xhat: NDArray[np.float64]
    eta: NDArray[np.float64]
    frozen: NDArray[np.bool_]
    uhat_frozen: NDArray[np.float64]
    x_prev: NDArray[np.float64]
    u_d_prev: NDArray[np.float64]
    ring_eta: NDArray[np.float64]
    ring_uhat: NDArray[np.float64]
    ring_ud: NDArray[np.float64]
    ring_seq: NDArray[np.int64]
    stale: NDArray[np.int64]
    lump: NDArray[np.float64]
    lump_n: NDArray[np.int64]
    uh_cmd_last: NDArray[np.float64]
    u_cmd_prev: NDArray[np.float64]
    eo_hold: NDArray[np.float64]
    x_meas: NDArray[np.float64]
    ret_off: NDArray[np.float64]
    ret_decay: NDArray[np.float64]
    act_x: NDArray[np.float64]
    act: NDArray[np.float64]
    anchor: NDArray[np.int64]
    ring_up: NDArray[np.float64]
    started: bool = False

    def arrays(self) -> tuple[NDArray[Any], ...]:
        """The arrays in the order :func:`_tick` takes them (the same objects: updated in
        place)."""
        return (
            self.xhat, self.eta, self.frozen, self.uhat_frozen, self.x_prev, self.u_d_prev,
            self.ring_eta, self.ring_uhat, self.ring_ud, self.ring_seq, self.stale, self.lump,
            self.uh_cmd_last, self.u_cmd_prev, self.eo_hold, self.x_meas, self.ret_off,
            self.ret_decay, self.lump_n, self.act_x, self.act, self.anchor, self.ring_up,
        )  # fmt: skip


@dataclass(frozen=True)
class TickInputs:
    """What a controller knows at a tick.

    Attributes
    ----------
    x
        Own measured states (n, 3).
    x0
        Leader state (3,).
    f0
        Leader ``f_0`` (m/s^3).
    nbr_e, nbr_ebar
        Neighbour sums from :func:`neighbour_sums` (n, 3).
    attacked
        Plant-reported hold flags: link attacked (n,).
    last_accepted
        Counter of the last command the plant accepted (n,), -1 for none.
    u_applied
        Input the plant applied over the previous period (m/s^2) (n,).
    seq
        Counter of the command computed at this tick.
    own_fresh
        Whether each vehicle's own measurement is fresh (younger than the state deadline);
        ``None``: all fresh. A stale one is not used as it is: the state is predicted open
        loop, the observer holds and the adaptation is frozen (the stale-measurement rule,
        docs/design.md), but for a late sample up to :data:`LATE_ADAPT_PERIODS` old.
    own_age
        Periods since each vehicle's own measurement was sampled (n,); ``None``: all of this
        tick. A stale sample newer than the one the prediction started from (it came late)
        starts the prediction again, over the periods since it was sampled.
    """

    x: NDArray[np.float64]
    x0: NDArray[np.float64]
    f0: float
    nbr_e: NDArray[np.float64]
    nbr_ebar: NDArray[np.float64]
    attacked: NDArray[np.bool_]
    last_accepted: NDArray[np.int64]
    u_applied: NDArray[np.float64]
    seq: int
    own_fresh: NDArray[np.bool_] | None = None
    own_age: NDArray[np.int64] | None = None


@dataclass(frozen=True)
class TickOutputs:
    """Command and internals of one tick (arrays over vehicles).

    Attributes
    ----------
    u
        Command (m/s^2) (n,).
    e
        Tracking error ``E`` (n, 3).
    eo
        Observer error ``X - Xhat`` (n, 3).
    fhat
        Estimate of ``f_i`` (m/s^3) (n,).
    uhat, u_d
        Disturbance estimate and virtual disturbance (n, 3).
    frozen
        Adaptation frozen at this tick (n,).
    predicted
        The own state was predicted open loop at this tick (stale measurement) (n,).
    """

    u: NDArray[np.float64]
    e: NDArray[np.float64]
    eo: NDArray[np.float64]
    fhat: NDArray[np.float64]
    uhat: NDArray[np.float64]
    u_d: NDArray[np.float64]
    frozen: NDArray[np.bool_]
    predicted: NDArray[np.bool_]


def observer_stiffness(d: NvscDesign) -> float:
    """Largest rate ``K_o lambda_max(P) / phi`` (1/s) of the observer injection."""
    pmax = float(np.linalg.eigvalsh(d.p).max()) if d.n else 0.0
    return float(np.max(d.k_o)) * pmax / d.config.boundary_layer


def observer_substeps(d: NvscDesign, period_s: float) -> int:
    """Euler sub-steps per period that keep the observer step stable (capped)."""
    need = int(np.ceil(period_s * observer_stiffness(d) / OBSERVER_STEP_TARGET))
    return int(min(max(d.config.observer_substeps, need), MAX_OBSERVER_SUBSTEPS))


class NvscController:
    """The controller of ``design.n`` vehicles, stepped once per control period.

    Parameters
    ----------
    design
        From :func:`design` (or ``design.select([i])`` for one vehicle).
    period_s
        Control period (s).
    ring
        Number of past ticks kept for the roll-back to ``t_k``; must exceed the plant's
        deadline in periods.
    u_limits
        ``(min, max)`` of the input the plant applies (m/s^2), ``None`` for none: the
        open-loop prediction uses the clipped command, and the adaptive law stops while the
        command is saturated in the direction it would push (conditional integration, the
        estimator's anti-windup).
    """

    def __init__(
        self,
        design: NvscDesign,
        period_s: float,
        ring: int = 16,
        u_limits: tuple[float, float] | None = None,
    ) -> None:
        self.design = design
        self.period_s = float(period_s)
        self.ring = int(ring)
        lo, hi = u_limits if u_limits is not None else (-np.inf, np.inf)
        self.u_lo, self.u_hi = float(lo), float(hi)
        cfg = design.config
        scale = self.period_s / cfg.design_period_s if cfg.period_scaling else 1.0
        self.k_eta = cfg.k_eta * max(1.0, scale)
        self.lump_gain = self.period_s / (LUMP_FILTER_S + self.period_s)
        self.observer_substeps = observer_substeps(design, self.period_s)
        self._all_fresh = np.ones(design.n, np.bool_)
        self._no_age = np.zeros(design.n, np.int64)
        flags = np.array(
            [cfg.estimator, cfg.observer, cfg.variable_structure, cfg.freeze_on_attack],
            dtype=np.bool_,
        )
        d = design
        #: The constants of :func:`_tick`, in its order (a whole-run kernel passes them on).
        self.params = (
            self.u_lo, self.u_hi,
            d.a, d.a0, d.b, d.p, d.s, d.btp, d.g_ubar, d.g_obs, d.eps_g, d.delta,
            d.centres, d.inv_scales, d.k_u, d.k_o, d.k_c,
            1.0 / self.k_eta, float(cfg.leakage), 1.0 / cfg.boundary_layer, self.period_s,
            int(self.observer_substeps), flags, float(cfg.stale_return_s), float(self.lump_gain),
        )  # fmt: skip

    def initial_state(self, x: NDArray[np.float64]) -> NvscState:
        """State before the first tick: observer at the first measurement, weights zero."""
        n, m = self.design.n, self.design.config.neurons
        return NvscState(
            xhat=np.array(x, dtype=np.float64, copy=True),
            eta=np.zeros((n, 3, m)),
            frozen=np.zeros(n, np.bool_),
            uhat_frozen=np.zeros((n, 3)),
            x_prev=np.array(x, dtype=np.float64, copy=True),
            u_d_prev=np.zeros((n, 3)),
            ring_eta=np.zeros((self.ring, n, 3, m)),
            ring_uhat=np.zeros((self.ring, n, 3)),
            ring_ud=np.zeros((self.ring, n, 3)),
            ring_seq=np.full((self.ring, n), -1, np.int64),
            stale=np.zeros(n, np.int64),
            lump=np.zeros(n),
            lump_n=np.zeros(n, np.int64),
            uh_cmd_last=np.zeros((n, 3)),
            u_cmd_prev=np.zeros(n),
            eo_hold=np.zeros((n, 3)),
            x_meas=np.array(x, dtype=np.float64, copy=True),
            ret_off=np.zeros((n, 3)),
            ret_decay=np.zeros(n),
            act_x=np.full((n, 3), np.nan),
            act=np.zeros((n, 3, m)),
            anchor=np.full(n, -1, np.int64),
            ring_up=np.zeros((self.ring, n)),
        )

    def step(self, state: NvscState, inp: TickInputs) -> TickOutputs:
        """Compute this tick's command and advance ``state`` in place."""
        n = self.design.n
        u = np.empty(n)
        e = np.empty((n, 3))
        eo = np.empty((n, 3))
        fhat = np.empty(n)
        uhat = np.empty((n, 3))
        u_d = np.empty((n, 3))
        predicted = np.empty(n, np.bool_)
        fresh = self._all_fresh if inp.own_fresh is None else inp.own_fresh
        age = self._no_age if inp.own_age is None else inp.own_age
        _tick(
            inp.x, inp.x0, float(inp.f0), inp.nbr_e, inp.nbr_ebar,
            inp.attacked, inp.last_accepted, inp.u_applied, int(inp.seq), bool(state.started),
            fresh, age, self.params, state.arrays(), u, e, eo, fhat, uhat, u_d, predicted,
        )  # fmt: skip
        state.started = True
        return TickOutputs(u, e, eo, fhat, uhat, u_d, state.frozen | predicted, predicted)


@njit(inline="always")
def _neuron_row(xl, l_, centres, inv_scales, act):  # pragma: no cover - jitted
    """``act[l, k] = tanh((x_l - c_lk) / s_l)`` for every neuron ``k`` of state component
    ``l`` at ``x_l = xl``."""
    # A loop of nothing but exact tanh (nvsc.libm) over a row: LLVM vectorises it. The sums
    # that use the activations run apart, in their own order.
    for k in range(centres.shape[1]):
        act[l_, k] = tanh((xl - centres[l_, k]) * inv_scales[l_, k])


@njit(cache=True)
def _fhat(x, i, eta, centres, inv_scales, act):  # pragma: no cover - jitted
    """``fhat`` of vehicle ``i`` at its state ``x[i]`` with its weights ``eta[i]``; ``act``
    (3 x m) is scratch and holds the activations after the call."""
    # Rows by index, not as views: a view costs two atomic reference counts.
    for l_ in range(3):
        _neuron_row(x[i, l_], l_, centres, inv_scales, act)
    acc = 0.0
    m = centres.shape[1]
    for l_ in range(3):
        for k in range(m):
            acc += eta[i, l_, k] * act[l_, k]
    return acc


@njit(cache=True)
def _tick(
    x, x0, f0, nbr_e, nbr_ebar, attacked, last_accepted, u_applied, seq, started,
    own_fresh, own_age, params, st,
    u_out, e_out, eo_out, fhat_out, uhat_out, u_d_out, predicted_out,
):  # pragma: no cover - jitted  # fmt: skip
    """One tick of the controllers of ``x.shape[0]`` vehicles; ``params`` is
    :attr:`NvscController.params`, ``st`` is :meth:`NvscState.arrays` (updated in place)."""
    (u_lo, u_hi, a, a0, b, p, s, btp, g_ubar, g_obs, eps_g, delta, centres, inv_scales,
     k_u, k_o, k_c, inv_k_eta, leakage, inv_phi, period, n_obs, flags, ret_tau,
     lump_gain) = params  # fmt: skip
    (xhat, eta, frozen, uhat_frozen, x_prev, u_d_prev, ring_eta, ring_uhat, ring_ud, ring_seq,
     stale, lump, uh_cmd_last, u_cmd_prev, eo_hold, x_meas, ret_off, ret_decay,
     lump_n, act_x, act_c, anchor, ring_up) = st  # fmt: skip
    use_est, use_obs, use_vs, use_freeze = flags[0], flags[1], flags[2], flags[3]
    n = x.shape[0]
    m = centres.shape[1]
    ring = ring_seq.shape[0]
    e = np.empty(3)
    pe = np.empty(3)
    th = np.empty(3)
    ubar = np.empty(3)
    eo = np.empty(3)
    uh = np.empty(3)
    xi = np.empty(3)
    dx = np.empty(3)
    # The activations at the state used; also _fhat's scratch, whose calls all come
    # before a vehicle's own activations overwrite it.
    act = np.empty((3, m))
    xm = np.empty(3)
    xc = np.empty(3)
    for i in range(n):
        pred = not own_fresh[i]
        # A stale sample that came late, newer than the one the chain ran from: the chain
        # starts again from it (below); up to LATE_ADAPT_PERIODS old, its prediction is
        # the measurement for the observer and the adaptation (``hard``: they hold).
        s_tick = seq - own_age[i]
        late = pred and started and use_obs and own_age[i] < ring and s_tick > anchor[i]
        hard = pred and not (late and own_age[i] <= LATE_ADAPT_PERIODS)
        # Reliability rule: freeze at t_k when the plant reports a held input.
        if use_freeze and attacked[i]:
            if not frozen[i]:
                frozen[i] = True
                la = last_accepted[i]
                slot = la % ring if la >= 0 else 0
                if la >= 0 and ring_seq[slot, i] == la:
                    eta[i] = ring_eta[slot, i]
                    uhat_frozen[i] = ring_uhat[slot, i]
                    # The observer models the input the plant applies: the held command's
                    # virtual disturbance, not the ones computed since (never applied: with
                    # them the injection wound up to K_o over a long outage and entered the
                    # first command after it).
                    u_d_prev[i] = ring_ud[slot, i]
                else:
                    for r in range(3):
                        uhat_frozen[i, r] = -k_o[r] * tanh(
                            inv_phi * (p[i, r, 0] * (x_prev[i, 0] - xhat[i, 0])
                                       + p[i, r, 1] * (x_prev[i, 1] - xhat[i, 1])
                                       + p[i, r, 2] * (x_prev[i, 2] - xhat[i, 2]))
                        )  # fmt: skip
        else:
            frozen[i] = False
        # Stale-measurement rule: the uhat of the command is held at its last fresh value.
        if hard and stale[i] == 0 and not frozen[i]:
            for r in range(3):
                uhat_frozen[i, r] = uh_cmd_last[i, r]
        fr = frozen[i] or hard

        # The stale-measurement rule. ``x_meas`` is the measurement chain: the sample when
        # fresh; when stale, the chain's prediction over the last period with the model, the
        # input the plant is taken to apply (the held one while it reports a timeout, else
        # this controller's last command clipped to the plant's limits) and the mismatch
        # captured over the last fully fresh period. The control law uses ``xm``, the chain
        # plus ``ret_off``: where the chain jumps (a fresh sample after a prediction) the jump
        # goes into ``ret_off``, which decays with the time constant of the return blend.
        was_stale = stale[i] > 0
        for r in range(3):
            xc[r] = x[i, r]
        if started and not pred and anchor[i] == seq - 1 and use_obs:
            # The acceleration's mismatch over a period with samples at both ends, from the
            # samples themselves (the exact solution of a' = (u - a)/tau + c with u and c
            # held), less the estimate fhat that the prediction adds: what a prediction
            # must add. Independent of the observer: its high-gain injection must not feed
            # back into itself through the predictions.
            ed = np.exp(period * a[i, 2, 2])
            c = ((x[i, 2] - ed * x_meas[i, 2]) / (1.0 - ed) - u_applied[i]) * -a[i, 2, 2]
            fp = 0.0
            if use_est and (act_x[i, 0] == x_meas[i, 0] and act_x[i, 1] == x_meas[i, 1]
                            and act_x[i, 2] == x_meas[i, 2]):  # fmt: skip
                for l_ in range(3):  # _fhat at the state of the last activations
                    for k in range(m):
                        fp += eta[i, l_, k] * act_c[i, l_, k]
            elif use_est:
                fp = _fhat(x_meas, i, eta, centres, inv_scales, act)
            g = 1.0 if lump_n[i] == 0 else lump_gain
            lump[i] += g * (c - fp - lump[i])
            lump_n[i] += 1
        ring_up[seq % ring, i] = (u_applied[i] if attacked[i]
                                  else min(max(u_cmd_prev[i], u_lo), u_hi))  # fmt: skip
        if (pred or was_stale) and started and use_obs:
            h = period / n_obs
            fo = _fhat(x_meas, i, eta, centres, inv_scales, act) if use_est else 0.0
            first = seq  # the prediction runs over the periods ending at ticks first..seq
            if late:
                # A sample newer than the chain's (it came late, e.g. held by the network):
                # the chain starts again from it, over the periods since it was sampled.
                first = s_tick + 1
                anchor[i] = s_tick
                for r in range(3):
                    xi[r] = x[i, r]
            else:
                for r in range(3):
                    xi[r] = x_meas[i, r]
            for t in range(first, seq + 1):
                up = ring_up[t % ring, i]
                for _ in range(n_obs):
                    for r in range(3):
                        dx[r] = (
                            a[i, r, 0] * xi[0] + a[i, r, 1] * xi[1] + a[i, r, 2] * xi[2]
                            + b[i, r] * up
                        )  # fmt: skip
                    dx[2] += fo + lump[i]
                    for r in range(3):
                        xi[r] += h * dx[r]
            for r in range(3):
                if pred:
                    xc[r] = xi[r]
                else:
                    ret_off[i, r] += xi[r] - x[i, r]
            if not pred:
                # A short outage's small jump fades fast; a long one's over the blend's
                # time constant (a fixed one let the jumps of frequent one-tick gaps pile up).
                tau_r = min(ret_tau, stale[i] * period)
                ret_decay[i] = np.exp(-period / tau_r) if tau_r > 0 else 0.0
        for r in range(3):
            x_meas[i, r] = xc[r]
            xm[r] = xc[r] + ret_off[i, r]
            ret_off[i, r] *= ret_decay[i]
        stale[i] = stale[i] + 1 if hard else 0
        if not pred:
            anchor[i] = seq
        predicted_out[i] = pred

        # Observer (21) over the previous period, measurement interpolated linearly. The
        # estimate term B_f fhat(Xhat) is evaluated once per period: it is smooth in Xhat and
        # its activations dominate the cost. Over a period without a sample at both ends
        # the observer keeps the error it last had, at the chain: its injection must not act
        # on a prediction made from its own mismatch (a loop of gain about h K_o P / phi),
        # and it must not jump when samples return.
        if hard and use_obs and started:
            for r in range(3):
                xhat[i, r] = xm[r] - eo_hold[i, r]
        elif use_obs and started:
            h = period / n_obs
            fo = _fhat(xhat, i, eta, centres, inv_scales, act) if use_est else 0.0
            for k in range(n_obs):
                frac = k / n_obs
                for r in range(3):
                    xi[r] = x_prev[i, r] + (xm[r] - x_prev[i, r]) * frac
                    eo[r] = xi[r] - xhat[i, r]
                # The observer's own injection stays live while attacked: only the uhat
                # that enters the command is frozen (63); the measurements still arrive.
                for r in range(3):
                    uh[r] = -k_o[r] * tanh(
                        inv_phi * (p[i, r, 0] * eo[0] + p[i, r, 1] * eo[1] + p[i, r, 2] * eo[2])
                    )
                for r in range(3):
                    dx[r] = (
                        a[i, r, 0] * xhat[i, 0] + a[i, r, 1] * xhat[i, 1] + a[i, r, 2] * xhat[i, 2]
                        + b[i, r] * u_applied[i] + u_d_prev[i, r] - uh[r]
                    )  # fmt: skip
                dx[2] += fo
                for r in range(3):
                    xhat[i, r] += h * dx[r]

        # Tracking error and switching terms.
        for r in range(3):
            e[r] = xm[r] - x0[r] - delta[i, r]
        for r in range(3):
            pe[r] = p[i, r, 0] * e[0] + p[i, r, 1] * e[1] + p[i, r, 2] * e[2]
            th[r] = tanh(inv_phi * pe[r]) if use_vs else 0.0

        fh = 0.0
        if use_est:
            for l_ in range(3):
                _neuron_row(xm[l_], l_, centres, inv_scales, act)
            for l_ in range(3):
                for k in range(m):
                    fh += eta[i, l_, k] * act[l_, k]
                    act_c[i, l_, k] = act[l_, k]
            for r in range(3):
                act_x[i, r] = xm[r]

        # Exogenous vector (19): B_f (f0 - fhat) - K_u th - (A - A0) X0 - A delta.
        for r in range(3):
            acc = -k_u[r] * th[r]
            for c in range(3):
                acc -= (a[i, r, c] - a0[r, c]) * x0[c] + a[i, r, c] * delta[i, c]
            ubar[r] = acc
        ubar[2] += f0 - fh
        for r in range(3):
            u_d_out[i, r] = (
                eps_g[i, r, 0] * ubar[0] + eps_g[i, r, 1] * ubar[1] + eps_g[i, r, 2] * ubar[2]
            )

        # Disturbance estimate (22) or its frozen value (63).
        for r in range(3):
            eo[r] = xm[r] - xhat[i, r]
            if not hard:
                eo_hold[i, r] = eo[r]
        for r in range(3):
            if not use_obs:
                uh[r] = 0.0
            elif fr:
                uh[r] = uhat_frozen[i, r]
            else:
                uh[r] = -k_o[r] * tanh(
                    inv_phi * (p[i, r, 0] * eo[0] + p[i, r, 1] * eo[1] + p[i, r, 2] * eo[2])
                )

        # Control law (16).
        uc = 0.0
        for r in range(3):
            v = s[i] * e[r] - th[r] * nbr_e[i, r] + k_c[r] * th[r] * nbr_ebar[i, r]
            uc += btp[i, r] * v
        ui = -0.5 * uc
        for r in range(3):
            ui += g_ubar[i, r] * ubar[r] + g_obs[i, r] * uh[r]

        # Snapshot for the roll-back, then the adaptive law (20) / (64).
        slot = seq % ring
        ring_seq[slot, i] = seq
        for l_ in range(3):
            for k in range(m):
                ring_eta[slot, i, l_, k] = eta[i, l_, k]
        for r in range(3):
            ring_uhat[slot, i, r] = uh[r]
            ring_ud[slot, i, r] = u_d_out[i, r]
        if not fr:
            for r in range(3):
                uh_cmd_last[i, r] = uh[r]
        g3 = period * inv_k_eta * pe[2]
        # Anti-windup: no update that pushes a saturated command further out (fhat enters
        # the command with the factor -g_ubar[2]).
        push = -g_ubar[i, 2] * g3
        windup = (ui > u_hi and push > 0.0) or (ui < u_lo and push < 0.0)
        if use_est and not fr and not windup:
            decay = 1.0 - period * leakage
            for l_ in range(3):
                for k in range(m):
                    eta[i, l_, k] = decay * eta[i, l_, k] + g3 * act[l_, k]

        for r in range(3):
            x_prev[i, r] = xm[r]
            if not frozen[i]:  # frozen: the held command's, from the roll-back
                u_d_prev[i, r] = u_d_out[i, r]
            e_out[i, r] = e[r]
            eo_out[i, r] = eo[r]
            uhat_out[i, r] = uh[r]
        u_out[i] = ui
        u_cmd_prev[i] = ui
        fhat_out[i] = fh
