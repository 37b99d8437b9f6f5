"""Reproducible gain sweep of the NVSC controller; writes ``docs/tuning.md`` and its figures.

Usage::

    OPENBLAS_NUM_THREADS=1 python scripts/tune.py --out docs           # the full sweep
    OPENBLAS_NUM_THREADS=1 python scripts/tune.py --out /tmp/t --quick  # a tiny grid

Every candidate sets all the swept controller keys explicitly (``--set controller.KEY=...``)
so that the sweep does not depend on what the ``default`` preset happens to be. The grid,
the seeds and the selection rule are fixed: the same code gives the same document. One
simulation runs at a time (single process).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nvsc.checks import check
from nvsc.errors import SimulationError
from nvsc.metrics import History, compute_metrics
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario

#: The preset the sweep starts from (the default preset when the sweep was written).
BASE: dict[str, Any] = {
    "psi": 10.0,
    "k_u": 100.0,
    "k_o": 10.0,
    "k_c": 2.0,
    "varrho": 2.0,
    "k_eta": 0.1,
    "eps": 0.5,
    "boundary_layer": 1.0,
    "neurons": 25,
}
VECTOR_KEYS = ("k_u", "k_o", "k_c", "eps")
#: One-at-a-time values around ``BASE``.
OAT: dict[str, list[float]] = {
    "psi": [1.0, 3.0, 10.0, 30.0, 100.0],
    "k_u": [10.0, 30.0, 100.0, 300.0],
    "k_o": [10.0, 30.0, 100.0, 300.0, 1000.0],
    "boundary_layer": [0.3, 1.0, 3.0, 10.0],
    "k_eta": [0.01, 0.1, 1.0, 10.0, 1000.0],
}
OAT_QUICK: dict[str, list[float]] = {"k_o": [10.0, 300.0], "boundary_layer": [1.0, 10.0]}

SEEDS = tuple(range(10))
SEEDS_QUICK = (0, 1)

# Acceptance thresholds (the objective of the sweep).
MAX_SPACING_M = 0.1
MAX_VELOCITY_MPS = 0.05
MAX_CHATTER = 0.2
ZIM_WORSE_MIN = 8  # of 10 seeds (scaled for --quick)

TARGETS = ("T1", "T2", "T3", "T4", "T6")


def log(msg: str) -> None:
    """Progress on stderr (the script's only console output)."""
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def fmt_num(v: float) -> str:
    """A gain value as TOML (integers without the trailing .0)."""
    return str(int(v)) if float(v).is_integer() else repr(float(v))


def controller_sets(params: dict[str, Any]) -> list[str]:
    """``--set`` strings for every swept controller key."""
    out = []
    for k, v in params.items():
        if k in VECTOR_KEYS:
            s = fmt_num(v)
            out.append(f"controller.{k}=[{s},{s},{s}]")
        else:
            out.append(f"controller.{k}={fmt_num(v)}")
    return out


def label_of(params: dict[str, Any]) -> str:
    """Short label: the keys that differ from ``BASE``."""
    diff = [f"{k}={fmt_num(v)}" for k, v in params.items() if BASE.get(k) != v]
    return ", ".join(diff) if diff else "base (default)"


@dataclass
class Run:
    """One simulation: metrics, theorem conditions, and (optionally) the result."""

    metrics: dict[str, Any] | None
    conditions: list[list[dict[str, Any]]] | None  # per vehicle
    error: str | None = None
    result: Any = None
    wall_s: float = 0.0


def run_one(
    scenario: str,
    sets: Sequence[str],
    seed: int = 0,
    with_check: bool = True,
    keep: bool = False,
) -> Run:
    """Simulate one scenario with overrides; never raises on a diverging run."""
    t0 = time.perf_counter()
    sc = load_scenario(scenario, sets=list(sets), seed=seed)
    setup = build_setup(sc)
    try:
        res = simulate(setup)
    except SimulationError as exc:
        return Run(None, None, error=str(exc), wall_s=time.perf_counter() - t0)
    m = compute_metrics(setup, History(res.t_ns, res.x0, res.x, res.u_cmd, res.hold), res.wall_s)
    conds = None
    if with_check:
        conds = [v["conditions"] for v in check(setup, res)["vehicles"]]
    return Run(m, conds, result=res if keep else None, wall_s=time.perf_counter() - t0)


def vmax(d: dict[str, float]) -> float:
    """Largest per-vehicle value (NaN-safe: NaN counts as infinite)."""
    vals = [float(x) for x in d.values()]
    return max(math.inf if not math.isfinite(x) else x for x in vals)


def min_gap(m: dict[str, Any] | None) -> float:
    """Smallest bumper-to-bumper gap over the platoon (m); -inf for a diverged run."""
    if m is None:
        return -math.inf
    return min(float(x) for x in m["min_gap_m"].values())


@dataclass
class Candidate:
    """A gain set and everything measured on it."""

    name: str
    stage: str
    params: dict[str, Any]
    extra_sets: list[str] = field(default_factory=list)
    preset: str | None = None  # a named preset instead of explicit keys (paper-table2)
    nodos: dict[str, Any] | None = None
    dos: dict[int, dict[str, Any] | None] = field(default_factory=dict)
    zim: dict[int, dict[str, Any] | None] = field(default_factory=dict)
    noest_rms1: float | None = None
    cond_rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    targets: dict[str, bool | None] = field(default_factory=dict)
    full: bool = False
    errors: list[str] = field(default_factory=list)
    wall_s: float = 0.0

    def sets(self) -> list[str]:
        base = [f"controller.preset={self.preset}"] if self.preset else []
        return base + controller_sets(self.params) + self.extra_sets


def merge_conditions(cand: Candidate, conds: list[list[dict[str, Any]]] | None, tag: str) -> None:
    """Fold one run's conditions into ``cand.cond_rows`` (holds = holds in every run)."""
    if conds is None:
        return
    for i, rows in enumerate(conds):
        for c in rows:
            key = f"{i + 1}|{c['condition']}"
            r = cand.cond_rows.setdefault(
                key,
                {
                    "vehicle": i + 1,
                    "condition": c["condition"],
                    "holds": True,
                    "lhs": c["lhs"],
                    "rhs": c["rhs"],
                    "worst_margin": math.inf,
                    "runs": [],
                },
            )
            margin = c["lhs"] - c["rhs"]
            r["holds"] = r["holds"] and bool(c["holds"])
            if margin < r["worst_margin"]:
                r["worst_margin"] = margin
                r["lhs"], r["rhs"] = c["lhs"], c["rhs"]
                r["worst_run"] = tag
            r["runs"].append(tag)


def evaluate(cand: Candidate, seeds: Sequence[int]) -> Candidate:
    """Targets 1, 4 first; 2, 3, 6 (and 4 on every DoS seed) only if 1 and 4 pass."""
    t0 = time.perf_counter()
    sets = cand.sets()
    r = run_one("paper-nodos", sets)
    cand.nodos = r.metrics
    merge_conditions(cand, r.conditions, "nodos")
    if r.error:
        cand.errors.append(f"paper-nodos: {r.error}")
    d0 = run_one("paper-dos", sets, seed=seeds[0])
    cand.dos[seeds[0]] = d0.metrics
    merge_conditions(cand, d0.conditions, f"dos s{seeds[0]}")
    if d0.error:
        cand.errors.append(f"paper-dos seed {seeds[0]}: {d0.error}")

    m = cand.nodos
    t1 = bool(
        m is not None
        and not m["collided"]
        and vmax(m["max_abs_spacing_error_m"]) < MAX_SPACING_M
        and vmax(m["max_abs_velocity_error_mps"]) < MAX_VELOCITY_MPS
    )
    t4_quick = bool(
        m is not None
        and vmax(m["chattering_index"]) < MAX_CHATTER
        and d0.metrics is not None
        and vmax(d0.metrics["chattering_index"]) < MAX_CHATTER
    )
    cand.targets = {"T1": t1, "T2": None, "T3": None, "T4": t4_quick, "T6": None}
    if t1 and t4_quick:
        cand.full = True
        for s in seeds[1:]:
            d = run_one("paper-dos", sets, seed=s)
            cand.dos[s] = d.metrics
            merge_conditions(cand, d.conditions, f"dos s{s}")
            if d.error:
                cand.errors.append(f"paper-dos seed {s}: {d.error}")
        for s in seeds:
            z = run_one("paper-dos-zim", sets, seed=s, with_check=False)
            cand.zim[s] = z.metrics  # None = diverged (counts as worse)
        ne = run_one("paper-nodos", [*sets, "controller.estimator=false"], with_check=False)
        cand.noest_rms1 = (
            math.inf if ne.metrics is None else float(ne.metrics["rms_spacing_error_m"]["1"])
        )
        dos_ok = [cand.dos[s] for s in seeds]
        cand.targets["T2"] = all(d is not None and not d["collided"] for d in dos_ok)
        cand.targets["T4"] = all(
            d is not None and vmax(d["chattering_index"]) < MAX_CHATTER for d in dos_ok
        )
        cand.targets["T3"] = zim_worse_count(cand, seeds) >= math.ceil(
            ZIM_WORSE_MIN * len(seeds) / 10
        )
        cand.targets["T6"] = cand.noest_rms1 > float(m["rms_spacing_error_m"]["1"])
    cand.wall_s = time.perf_counter() - t0
    return cand


def zim_worse(cand: Candidate, s: int) -> bool | None:
    """Zero-input run of seed ``s`` collided or came closer than hold-input."""
    if s not in cand.zim:
        return None
    z, d = cand.zim[s], cand.dos.get(s)
    if z is None:
        return True
    return bool(z["collided"] or min_gap(z) < min_gap(d))


def zim_worse_count(cand: Candidate, seeds: Sequence[int]) -> int:
    return sum(1 for s in seeds if zim_worse(cand, s))


def n_conditions(cand: Candidate) -> tuple[int, int]:
    """(held, total) over vehicles x conditions, holding in every run evaluated."""
    rows = cand.cond_rows.values()
    return sum(1 for r in rows if r["holds"]), len(cand.cond_rows)


def dos_v1_max_err(cand: Candidate) -> float:
    """Max over the DoS seeds run of vehicle 1's max |spacing error| (window [20, 40] s)."""
    vals = [
        math.inf if d is None else float(d["max_abs_spacing_error_m"]["1"])
        for d in cand.dos.values()
    ]
    return max(vals) if vals else math.inf


def dos_min_gap(cand: Candidate) -> float:
    """Min over the DoS seeds run of the platoon's min gap (whole run)."""
    vals = [min_gap(d) for d in cand.dos.values()]
    return min(vals) if vals else -math.inf


def n_targets(cand: Candidate) -> int:
    return sum(1 for t in TARGETS if cand.targets.get(t))


def rank_key(cand: Candidate) -> tuple[float, ...]:
    """Sort key, best first: targets met, conditions held, DoS error, DoS min gap."""
    held, _ = n_conditions(cand)
    return (
        -n_targets(cand),
        -held,
        round(dos_v1_max_err(cand), 4),
        -round(dos_min_gap(cand), 3),
    )
