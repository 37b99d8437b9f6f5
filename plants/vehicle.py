"""Heterogeneous connected automated vehicle (SPEC 1, paper (1)-(5), (76)-(77)).

State ``X = [p, v, a]`` (m, m/s, m/s^2), input ``u`` a commanded acceleration (m/s^2)::

    p' = v,   v' = a,   a' = -a/tau + u/tau + f(X) + w(t)

with the unknown resistance nonlinearity (m/s^3)::

    F_res = 0.5 sigma S C_d v|v| + d_m + M g (f_r cos(rho) + sin(rho))
    f(X)  = -F_res / (M tau)

The road grade ``rho`` is a constant or a piecewise-linear function of position.
Integration is classic fixed-step RK4 with ``u`` and ``w`` held over each step (ZOH);
the loop over sub-steps is compiled with numba because it is the simulation's hot path.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from nvsc.jit import njit
from plants.registry import register_plant

G = 9.81  # m/s^2


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of one vehicle (Table 1 symbols).

    Parameters
    ----------
    tau
        Drivetrain time constant (s).
    mass
        Mass ``M`` (kg).
    d_m
        Mechanical drag (N).
    air_density
        ``sigma`` (kg/m^3).
    frontal_area
        ``S`` (m^2).
    c_d
        Aerodynamic drag coefficient (-).
    f_roll
        Rolling-resistance coefficient ``f`` (-).
    length
        Vehicle length ``L`` (m).
    """

    tau: float
    mass: float
    d_m: float
    air_density: float
    frontal_area: float
    c_d: float
    f_roll: float
    length: float = 4.0


#: Table 1, leader column first, then Veh1..Veh5.
TABLE1: tuple[VehicleParams, ...] = tuple(
    VehicleParams(tau=t, mass=m, d_m=d, air_density=s, frontal_area=a, c_d=c, f_roll=f)
    for t, m, d, s, a, c, f in zip(
        (0.1, 0.1, 0.3, 0.5, 0.7, 0.9),
        (1500, 1500, 2000, 2500, 3000, 3500),
        (5, 5, 7, 9, 11, 13),
        (1.2, 1.2, 1.5, 1.8, 2.1, 2.4),
        (2.2, 2.2, 4.2, 6.2, 8.2, 10.2),
        (0.35, 0.35, 0.4, 0.45, 0.5, 0.55),
        (0.02, 0.02, 0.04, 0.06, 0.08, 0.1),
        strict=True,
    )
)


@dataclass(frozen=True)
class Road:
    """Road grade as a function of position.

    Parameters
    ----------
    positions_m
        Breakpoints (m), increasing; a single breakpoint means a constant grade.
    grades_rad
        Grade at each breakpoint (rad); linear in between, constant outside.
    """

    positions_m: NDArray[np.float64] = field(default_factory=lambda: np.array([0.0]))
    grades_rad: NDArray[np.float64] = field(default_factory=lambda: np.array([np.deg2rad(30.0)]))

    @classmethod
    def constant(cls, grade_deg: float) -> Road:
        """A road of constant grade ``grade_deg`` (degrees)."""
        return cls(np.array([0.0]), np.array([np.deg2rad(grade_deg)]))

    def grade(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Grade (rad) at positions ``p`` (m)."""
        return np.interp(p, self.positions_m, self.grades_rad)


@dataclass(frozen=True)
class Platoon:
    """The followers of a platoon as arrays over vehicles (index 0 = vehicle 1).

    All arrays have shape ``(N,)``; the coefficients are those of the nonlinearity,
    precomputed so that ``f = -(k_drag v|v| + k_mech + k_grav (f_roll cos rho + sin rho))/tau``.
    With ``no_reverse`` a vehicle never rolls backwards: at each step a negative speed is set
    to 0 and a negative acceleration with it (the brakes hold a stopped vehicle), so it moves
    off only when its input overcomes the resistance (beyond the paper's model).
    """

    tau: NDArray[np.float64]
    length: NDArray[np.float64]
    k_drag: NDArray[np.float64]  # 0.5 sigma S C_d / M   (1/m)
    k_mech: NDArray[np.float64]  # d_m / M               (m/s^2)
    f_roll: NDArray[np.float64]
    road: Road
    no_reverse: bool = False

    @classmethod
    def from_params(
        cls, vehicles: list[VehicleParams], road: Road, no_reverse: bool = False
    ) -> Platoon:
        """Build the array form from per-vehicle parameters."""
        arr = {
            k: np.array([getattr(v, k) for v in vehicles], float)
            for k in VehicleParams.__dataclass_fields__
        }
        return cls(
            tau=arr["tau"],
            length=arr["length"],
            k_drag=0.5 * arr["air_density"] * arr["frontal_area"] * arr["c_d"] / arr["mass"],
            k_mech=arr["d_m"] / arr["mass"],
            f_roll=arr["f_roll"],
            road=road,
            no_reverse=no_reverse,
        )

    @property
    def n(self) -> int:
        """Number of followers."""
        return int(self.tau.shape[0])

    def select(self, idx: NDArray[np.int64] | list[int]) -> Platoon:
        """The sub-platoon of followers ``idx`` (0-based), e.g. one vehicle for a bus node."""
        ix = np.asarray(idx, dtype=np.int64)
        return Platoon(
            self.tau[ix],
            self.length[ix],
            self.k_drag[ix],
            self.k_mech[ix],
            self.f_roll[ix],
            self.road,
            self.no_reverse,
        )

    def nonlinearity(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The unknown term ``f_i(X_i)`` (m/s^3) for states ``x`` of shape ``(..., N, 3)``."""
        p, v = x[..., 0], x[..., 1]
        rho = self.road.grade(p)
        f_res = (
            self.k_drag * v * np.abs(v)
            + self.k_mech
            + G * (self.f_roll * np.cos(rho) + np.sin(rho))
        )
        return -f_res / self.tau

    def derivative(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``X'`` for states ``x`` (N, 3), inputs ``u`` (N,) m/s^2, disturbance ``w`` (N,) m/s^3."""
        dx = np.empty_like(x)
        dx[:, 0] = x[:, 1]
        dx[:, 1] = x[:, 2]
        dx[:, 2] = (-x[:, 2] + u) / self.tau + self.nonlinearity(x) + w
        return dx

    def advance(
        self,
        x: NDArray[np.float64],
        u: NDArray[np.float64],
        w: NDArray[np.float64],
        h: float,
        p_sub: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Integrate ``len(w)`` RK4 steps of ``h`` seconds with ``u`` held.

        Parameters
        ----------
        x
            States at the start, shape ``(N, 3)``; not modified.
        u
            Applied inputs (m/s^2), shape ``(N,)``, held over all steps.
        w
            Disturbance per step (m/s^3), shape ``(n_steps, N)``, held over each step.
        h
            Step (s).
        p_sub
            If given, shape ``(n_steps, N)``: filled with the positions after each step (m),
            so that gaps and collisions are seen at the plant step.

        Returns
        -------
        NDArray[np.float64]
            States after ``n_steps`` steps, shape ``(N, 3)``.
        """
        out = np.array(x, dtype=np.float64, copy=True)
        if p_sub is None:
            p_sub = _NO_SUB
        rk4_advance(
            out,
            p_sub,
            self.no_reverse,
            np.ascontiguousarray(u, dtype=np.float64),
            np.ascontiguousarray(w, dtype=np.float64),
            h,
            self.tau,
            self.k_drag,
            self.k_mech,
            self.f_roll,
            self.road.positions_m,
            self.road.grades_rad,
        )
        return out

    def linearise(
        self, x_op: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Jacobians ``(A, B)`` of the plant at operating states ``x_op`` (N, 3).

        Returns arrays of shape ``(N, 3, 3)`` and ``(N, 3, 1)``; the grade's position
        derivative is included (zero on a constant grade).
        """
        n = self.n
        a = np.zeros((n, 3, 3))
        a[:, 0, 1] = 1.0
        a[:, 1, 2] = 1.0
        a[:, 2, 2] = -1.0 / self.tau
        p, v = x_op[:, 0], x_op[:, 1]
        a[:, 2, 1] = -2.0 * self.k_drag * np.abs(v) / self.tau
        dp = 1e-3
        rho_p = (self.road.grade(p + dp) - self.road.grade(p - dp)) / (2 * dp)
        rho = self.road.grade(p)
        a[:, 2, 0] = -G * (-self.f_roll * np.sin(rho) + np.cos(rho)) * rho_p / self.tau
        b = np.zeros((n, 3, 1))
        b[:, 2, 0] = 1.0 / self.tau
        return a, b


@njit(cache=True, fastmath=False)
def _grav_at(p, f_roll, gp, gr):  # pragma: no cover - jitted
    """The gravity and rolling term (m/s^2) at position ``p`` (m) of a graded road."""
    rho = np.interp(p, gp, gr)
    return G * (f_roll * np.cos(rho) + np.sin(rho))


@njit(cache=True, fastmath=False)
def _accel_rate(v, a, u, w, tau, k_drag, k_mech, grav):  # pragma: no cover - jitted
    # Scalars only: an array argument costs an atomic reference count per call, four calls
    # per RK4 step (a quarter of the whole-run kernel's time before).
    f_res = k_drag * v * abs(v) + k_mech + grav
    return (-a + u) / tau - f_res / tau + w


_NO_SUB = np.zeros((0, 0))


@njit(cache=True, fastmath=False)
def rk4_advance(x, p_sub, no_rev, u, w, h, tau, k_drag, k_mech, f_roll, gp, gr):  # pragma: no cover
    """:meth:`Platoon.advance` on arrays: ``x`` (N, 3) is advanced in place by ``w.shape[0]``
    steps of ``h`` s; ``p_sub`` (steps, N), if of that shape, gets the positions."""
    n_steps = w.shape[0]
    n = x.shape[0]
    keep = p_sub.shape[0] == n_steps and p_sub.shape[1] == n
    for i in range(n):
        p = x[i, 0]
        v = x[i, 1]
        a = x[i, 2]
        ti = tau[i]
        kd = k_drag[i]
        km = k_mech[i]
        fr = f_roll[i]
        ui = u[i]
        # On a constant grade the gravity term is a per-vehicle constant.
        grav = G * (fr * np.cos(gr[0]) + np.sin(gr[0]))
        graded = gp.shape[0] > 1
        for k in range(n_steps):
            wi = w[k, i]
            k1p = v
            k1v = a
            g1 = _grav_at(p, fr, gp, gr) if graded else grav
            k1a = _accel_rate(v, a, ui, wi, ti, kd, km, g1)
            p2 = p + 0.5 * h * k1p
            v2 = v + 0.5 * h * k1v
            a2 = a + 0.5 * h * k1a
            g2 = _grav_at(p2, fr, gp, gr) if graded else grav
            k2a = _accel_rate(v2, a2, ui, wi, ti, kd, km, g2)
            p3 = p + 0.5 * h * v2
            v3 = v + 0.5 * h * a2
            a3 = a + 0.5 * h * k2a
            g3 = _grav_at(p3, fr, gp, gr) if graded else grav
            k3a = _accel_rate(v3, a3, ui, wi, ti, kd, km, g3)
            p4 = p + h * v3
            v4 = v + h * a3
            a4 = a + h * k3a
            g4 = _grav_at(p4, fr, gp, gr) if graded else grav
            k4a = _accel_rate(v4, a4, ui, wi, ti, kd, km, g4)
            p = p + h / 6.0 * (k1p + 2.0 * v2 + 2.0 * v3 + v4)
            v = v + h / 6.0 * (k1v + 2.0 * a2 + 2.0 * a3 + a4)
            a = a + h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
            if no_rev and v < 0.0:
                v = 0.0
                if a < 0.0:
                    a = 0.0
            if keep:
                p_sub[k, i] = p
        x[i, 0] = p
        x[i, 1] = v
        x[i, 2] = a


@register_plant("cav")
def make_cav_platoon(vehicles: list[VehicleParams], road: Road) -> Platoon:
    """Factory of the CAV follower model (registered as ``"cav"``)."""
    return Platoon.from_params(vehicles, road)
