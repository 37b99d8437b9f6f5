"""``nvsc check``: the ARE solutions, closed-loop eigenvalues and the theorem conditions.

Static conditions come from the design alone; the run-dependent ones (Theorem 1's observer
condition (25), the ``K_u`` condition of Theorem 2 with assumption (29)) need the signals of
a run, measured on the scenario's own simulation. Unknown constants of the paper
(``eta*``, ``xi``) are replaced by measured or stated values, and every row says so.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers.nvsc import OBSERVER_STEP_TARGET, observer_stiffness, observer_substeps
from nvsc import dos
from nvsc.setup import RunSetup, cav_a, periods_late
from nvsc.sim import SimResult


def _cond(name: str, holds: bool, lhs: float, rhs: float, note: str) -> dict[str, Any]:
    return {
        "condition": name,
        "holds": bool(holds),
        "lhs": float(lhs),
        "rhs": float(rhs),
        "note": note,
    }


def fault_summary(setup: RunSetup, i: int) -> dict[str, Any]:
    """What ``[[faults]]`` entry ``i`` does, as far as its settings tell: for a delay, how
    late its frames come against the waits of the bus (``bus.command_wait``,
    ``bus.sensor_wait``) and whether they can still be used (``nvsc.runtime.faults``
    models it in the simulation; a run measures it)."""
    f = setup.faults[i]
    c = f.cfg
    sch = f.schedule
    out: dict[str, Any] = {
        "index": i, "vehicle": f.vehicle, "link": f.link, "mode": f.mode,
        "windows": sch.n_windows, "longest_window_s": sch.longest_ns / 1e9,
        "simulated": bool(c.simulated),
    }  # fmt: skip
    if f.mode != "delay":
        out["verdict"] = "acts in bus runs only (nvsc run)"
        return out
    bus, p = setup.scenario.bus, setup.period_ns
    lo, hi = round(c.delay_s * 1e9), round((c.delay_s + c.jitter_s) * 1e9)
    out |= {"delay_s": c.delay_s, "jitter_s": c.jitter_s}
    if f.link == "command":
        wait = round(bus.command_wait * p)
        out["plant_wait_s"] = wait / 1e9
        if lo >= wait:
            why = "every command in a window comes after the plant's wait: lost, a jam of the link"
        elif hi >= wait:
            why = "commands that come after the plant's wait are lost: some do"
        else:
            why = "every command comes within the plant's wait"
        out["verdict"] = why
        return out
    wait, late_max = round(bus.sensor_wait * p), setup.max_delta
    a, b = periods_late(lo, wait, p), periods_late(hi, wait, p)
    out |= {"controller_wait_s": wait / 1e9, "periods_late": [a, b], "max_late": late_max}
    if a > late_max:
        why = (f"every pair comes more than {late_max} periods late, too old to use: a jam of "
               "the link")  # fmt: skip
    elif b > late_max:
        why = f"pairs more than {late_max} periods late are never used: some are"
    elif b == 0:
        why = "every pair comes within the controllers' wait"
    else:
        why = (f"pairs read {a if a == b else f'{a}-{b}'} period{'s' if b > 1 else ''} late, "
               "each used when it comes if it is the newest")  # fmt: skip
        if b >= late_max:
            why += (f"; the first fresh pair after a window may jump the alive counter past "
                    f"MaxDeltaCounter ({late_max}) and be refused, with the link invalid a while")  # fmt: skip
    out["verdict"] = why
    return out


def check(setup: RunSetup, result: SimResult | None) -> dict[str, Any]:
    """All checks of a scenario; ``result`` adds the run-dependent ones."""
    d = setup.design
    cfg = d.config
    sc = setup.scenario
    vehicles = []
    for i in range(d.n):
        p = d.p[i]
        a, b = d.a[i], d.b[i]
        s = d.s[i]
        bbt = np.outer(b, b)
        residual = a.T @ p + p @ a - s * p @ bbt @ p + cfg.psi * np.eye(3)
        eig_p = np.linalg.eigvalsh(p)
        cl_half = np.linalg.eigvals(a - 0.5 * s * bbt @ p)
        cl_full = np.linalg.eigvals(a - s * bbt @ p)
        conds = [
            _cond(
                "P_i > 0 (17)",
                eig_p.min() > 0,
                float(eig_p.min()),
                0.0,
                "smallest eigenvalue of P_i",
            ),
            _cond("K_C > 1 (16)", min(cfg.k_c) > 1, min(cfg.k_c), 1.0, "smallest diagonal entry"),
            _cond("varrho > 1 (16)", cfg.varrho > 1, cfg.varrho, 1.0, ""),
            _cond(
                "linear part Hurwitz",
                bool(np.all(cl_half.real < 0)),
                float(cl_half.real.max()),
                0.0,
                "max Re eig(A_i - s_i/2 B B^T P_i), the linear part of (18)",
            ),
        ]
        one = d.select([i])
        period = setup.period_ns / 1e9
        n_obs = observer_substeps(one, period)
        step = period / n_obs * observer_stiffness(one)
        conds.append(
            _cond(
                "observer step stable",
                step <= OBSERVER_STEP_TARGET,
                step,
                OBSERVER_STEP_TARGET,
                f"h K_o lambda_max(P)/phi with {n_obs} sub-steps per period (numerics, not the paper)",
            )
        )
        row: dict[str, Any] = {
            "vehicle": i + 1,
            "tau_s": float(setup.platoon.tau[i]),
            "s_i": float(s),
            "P": p.round(6).tolist(),
            "P_eigenvalues": eig_p.round(6).tolist(),
            "are_residual": float(np.abs(residual).max()),
            "closed_loop_eig_half": [complex(z) for z in cl_half],
            "closed_loop_eig_are": [complex(z) for z in cl_full],
            "conditions": conds,
        }
        if result is not None and result.uhat is not None and result.u_d is not None:
            # (29) with the injection actually used: the plant sees B (g_o . uhat).
            inj = np.outer(b, d.g_obs[i])
            resid = result.uhat[:, i] @ inj.T - result.u_d[:, i]
            u_d_star = float(np.linalg.norm(resid, axis=1).max())
            sigma_d = float(np.linalg.norm(result.u_d[:, i], axis=1).max())
            w_star = float(setup.disturbance.bound[i]) if setup.disturbance is not None else 0.0
            ku = float(np.linalg.norm(np.diag(cfg.k_u), 2))
            conds.append(
                _cond(
                    "min K_o > sup||u_d|| (25, xi = 1, eta* = 0)",
                    min(cfg.k_o) > sigma_d,
                    min(cfg.k_o),
                    sigma_d,
                    "sigma_d* measured on the run; eta* is unknown: necessary, not sufficient",
                )
            )
            conds.append(
                _cond(
                    "||K_u|| >= ||B_w|| w* + u_d* (19), (29)",
                    ku >= w_star + u_d_star,
                    ku,
                    w_star + u_d_star,
                    "u_d* = sup||B B^T G uhat - u_d|| measured on the run",
                )
            )
        vehicles.append(row)
    links = []
    for link in setup.links:
        tau = setup.lemma1_tau(link.vehicle)
        bound = dos.lemma1_bound_s(cav_a(tau), sc.dos.gamma1)
        a1 = dos.check_assumption1(link.schedule, sc.dos.n0, sc.dos.tau_d_s)
        a2 = dos.check_assumption2(link.schedule, sc.dos.T, sc.dos.kappa_s)
        links.append(
            {
                "vehicle": link.vehicle,
                "link": link.link,
                **({"receiver": link.receiver} if link.receiver else {}),
                "windows": link.schedule.n_windows,
                "longest_window_s": link.schedule.longest_ns / 1e9,
                "assumption1": {
                    "holds": a1.holds,
                    "n0": a1.n0,
                    "tau_d_s": a1.tau_d_s,
                    "n0_required": a1.n0_required,
                },
                "assumption2": {
                    "holds": a2.holds,
                    "T": a2.T,
                    "kappa_s": a2.kappa_s,
                    "kappa_required_s": a2.kappa_required_s,
                },
                "lemma1": {
                    "gamma1": sc.dos.gamma1,
                    "norm_A": float(np.linalg.norm(cav_a(tau), 2)),
                    "bound_s": bound,
                    "windows_exceeding": dos.lemma1_violations(link.schedule, bound),
                },
            }
        )
    # The sampled loop (nvsc/sampling.py): the largest stable period per vehicle, and the
    # current period's spectral radius.
    from nvsc.sampling import largest_stable_period, loop_classes, period_stability

    h = setup.h_ns / 1e9
    period = setup.period_ns / 1e9
    per_vehicle = {}
    for group in loop_classes(d, setup.platoon).values():
        top = largest_stable_period(d, setup.platoon, group[0], h)
        rad = period_stability(d, setup.platoon, group[0], period, h).radius
        per_vehicle.update(dict.fromkeys(group, (top, rad)))
    tops = []
    for row in vehicles:
        top, rad = per_vehicle[row["vehicle"]]
        row["largest_stable_period_s"] = top
        row["sampled_radius"] = rad
        row["conditions"].append(
            _cond(
                "sampled loop stable",
                rad < 1.0,
                rad,
                1.0,
                f"spectral radius of the linearised one-period map at {period:g} s; "
                f"stable up to {top:g} s",
            )
        )
        tops.append(top)
    return {
        "scenario": sc.scenario.name,
        "seed": sc.scenario.seed,
        "vehicles": vehicles,
        "dos": links,
        "faults": [fault_summary(setup, i) for i in range(len(setup.faults))],
        "sampling": {
            "control_period_s": period,
            "largest_stable_period_s": min(tops) if tops else None,
        },
    }
