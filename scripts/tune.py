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
import hashlib
import itertools
import json
import math
import pickle
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nvsc.checks import check
from nvsc.errors import SimulationError
from nvsc.metrics import History, compute_metrics
from nvsc.setup import build_setup
from nvsc.sim import simulate
from nvsc_cli.progress import progress_bar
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

# Stage E (margin): DoS errors closer than this count as a tie; probed keys; shortlist size.
MARGIN_TOL_M = 1e-3
MARGIN_KEYS = ("psi", "k_u", "k_o", "boundary_layer", "k_eta")
MARGIN_SHORTLIST = 4
MARGIN_ROUNDS = 1  # > 1 rebuilds the shortlist from the probes (a local search)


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
    max_eo_m: float = math.nan  # max |x_1 - xhat_1| over vehicles in the window (m)


#: The bar main() draws on a terminal (runs done), if any.
PROGRESS: list[Callable[[int, int | None], None]] = []
_DONE = itertools.count(1)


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
    for bar in PROGRESS:
        bar(next(_DONE), None)
    try:
        res = simulate(setup)
    except SimulationError as exc:
        return Run(None, None, error=str(exc), wall_s=time.perf_counter() - t0)
    m = compute_metrics(setup, History.of(res), res.wall_s)
    conds = None
    if with_check:
        conds = [v["conditions"] for v in check(setup, res)["vehicles"]]
    t_s = res.t_ns * 1e-9
    w0, w1 = m["evaluation_window_s"]
    win = (t_s >= w0) & (t_s <= w1)
    eo = float(np.abs(res.eo[win, :, 0]).max()) if np.any(win) else math.nan
    return Run(m, conds, result=res if keep else None, wall_s=time.perf_counter() - t0, max_eo_m=eo)


def vmax(d: dict[str, float]) -> float:
    """Largest per-vehicle value (NaN-safe: NaN counts as infinite)."""
    vals = [float(x) for x in d.values()]
    return max(math.inf if not math.isfinite(x) else x for x in vals)


def min_gap(m: dict[str, Any] | None) -> float:
    """Smallest bumper-to-bumper gap over the platoon (m); -inf for a diverged run."""
    if m is None:
        return -math.inf
    return min(float(x) for x in m["min_gap_m"].values())


def gaps_v1(m: dict[str, Any] | None) -> float:
    """Smallest gap next to the attacked vehicle 1 (to the leader, and vehicle 2 to it) (m)."""
    if m is None:
        return -math.inf
    return min(float(m["min_gap_m"]["1"]), float(m["min_gap_m"]["2"]))


@dataclass
class Candidate:
    """A gain set and everything measured on it."""

    name: str
    stage: str
    params: dict[str, Any]
    preset: str | None = None  # a named preset instead of explicit keys (paper-table2)
    dos_scenario: str = "paper-dos"
    force_full: bool = False
    nodos: dict[str, Any] | None = None
    nodos_eo: float = math.nan
    dos: dict[int, dict[str, Any] | None] = field(default_factory=dict)
    dos_eo: dict[int, float] = field(default_factory=dict)
    zim: dict[int, dict[str, Any] | None] = field(default_factory=dict)
    noest_rms1: float | None = None
    cond_rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    targets: dict[str, bool | None] = field(default_factory=dict)
    full: bool = False
    errors: list[str] = field(default_factory=list)
    wall_s: float = 0.0

    def sets(self) -> list[str]:
        """``--set`` strings of this candidate."""
        base = [f"controller.preset={self.preset}"] if self.preset else []
        return base + controller_sets(self.params)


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
                    "worst_run": tag,
                    "n_runs": 0,
                    "n_held": 0,
                },
            )
            # Orient the margin so that it is positive when the condition holds (rows are
            # either "lhs > rhs" or "lhs < rhs").
            diff = c["lhs"] - c["rhs"]
            margin = diff if bool(c["holds"]) == (diff >= 0) else -diff
            r["holds"] = r["holds"] and bool(c["holds"])
            r["n_runs"] += 1
            r["n_held"] += int(bool(c["holds"]))
            if margin < r["worst_margin"]:
                r["worst_margin"] = margin
                r["lhs"], r["rhs"] = c["lhs"], c["rhs"]
                r["worst_run"] = tag


def t1_holds(m: dict[str, Any] | None) -> bool:
    """Target 1 on a paper-nodos run."""
    return bool(
        m is not None
        and not m["collided"]
        and vmax(m["max_abs_spacing_error_m"]) < MAX_SPACING_M
        and vmax(m["max_abs_velocity_error_mps"]) < MAX_VELOCITY_MPS
    )


def chatter(m: dict[str, Any] | None) -> float:
    """Largest chattering index over the vehicles (inf for a diverged run)."""
    return math.inf if m is None else vmax(m["chattering_index"])


def evaluate(cand: Candidate, seeds: Sequence[int]) -> Candidate:
    """Targets 1, 4 first; 2, 3, 6 (and 4 on every DoS seed) only if 1 and 4 pass."""
    t0 = time.perf_counter()
    sets = cand.sets()
    r = run_one("paper-nodos", sets)
    cand.nodos, cand.nodos_eo = r.metrics, r.max_eo_m
    merge_conditions(cand, r.conditions, "paper-nodos")
    if r.error:
        cand.errors.append(f"paper-nodos: {r.error}")

    def dos_run(s: int) -> None:
        d = run_one(cand.dos_scenario, sets, seed=s)
        cand.dos[s], cand.dos_eo[s] = d.metrics, d.max_eo_m
        merge_conditions(cand, d.conditions, f"paper-dos seed {s}")
        if d.error:
            cand.errors.append(f"{cand.dos_scenario} seed {s}: {d.error}")

    dos_run(seeds[0])
    t1 = t1_holds(cand.nodos)
    t4_quick = chatter(cand.nodos) < MAX_CHATTER and chatter(cand.dos[seeds[0]]) < MAX_CHATTER
    cand.targets = {"T1": t1, "T2": None, "T3": None, "T4": t4_quick, "T6": None}
    if (t1 and t4_quick) or cand.force_full:
        cand.full = True
        for s in seeds[1:]:
            dos_run(s)
        for s in seeds:
            z = run_one("paper-dos-zim", sets, seed=s, with_check=False)
            cand.zim[s] = z.metrics  # None = diverged numerically (counts as worse)
        ne = run_one("paper-nodos", [*sets, "controller.estimator=false"], with_check=False)
        cand.noest_rms1 = (
            math.inf if ne.metrics is None else float(ne.metrics["rms_spacing_error_m"]["1"])
        )
        dos_all = [cand.dos[s] for s in seeds]
        cand.targets["T2"] = all(d is not None and not d["collided"] for d in dos_all)
        cand.targets["T4"] = chatter(cand.nodos) < MAX_CHATTER and all(
            chatter(d) < MAX_CHATTER for d in dos_all
        )
        need = math.ceil(ZIM_WORSE_MIN * len(seeds) / 10)
        cand.targets["T3"] = zim_worse_count(cand) >= need
        with_est = math.inf if cand.nodos is None else cand.nodos["rms_spacing_error_m"]["1"]
        cand.targets["T6"] = bool(cand.noest_rms1 > float(with_est))
    cand.wall_s = time.perf_counter() - t0
    return cand


def zim_worse(cand: Candidate, s: int) -> bool | None:
    """Zero-input run of seed ``s`` collided or came closer than hold-input (platoon min gap)."""
    if s not in cand.zim:
        return None
    z, d = cand.zim[s], cand.dos.get(s)
    if z is None:
        return True
    return bool(z["collided"] or min_gap(z) < min_gap(d))


def zim_worse_count(cand: Candidate) -> int:
    return sum(1 for s in cand.zim if zim_worse(cand, s))


def n_conditions(cand: Candidate, tag: str | None = None) -> tuple[int, int]:
    """(held, total) over vehicles x conditions (held = in every run evaluated).

    ``tag`` restricts to the conditions whose name contains it (e.g. ``"(25"``).
    """
    rows = [r for r in cand.cond_rows.values() if tag is None or tag in r["condition"]]
    return sum(1 for r in rows if r["holds"]), len(rows)


def dos_v1_max_err(cand: Candidate, seeds: Sequence[int] | None = None) -> float:
    """Max over DoS seeds of vehicle 1's max |spacing error| in the window [20, 40] s."""
    runs = cand.dos if seeds is None else {s: cand.dos[s] for s in seeds if s in cand.dos}
    vals = [
        math.inf if d is None else float(d["max_abs_spacing_error_m"]["1"]) for d in runs.values()
    ]
    return max(vals) if vals else math.inf


def dos_min_gap_v1(cand: Candidate) -> float:
    """Min over DoS seeds of the gaps next to vehicle 1 (whole run)."""
    vals = [gaps_v1(d) for d in cand.dos.values()]
    return min(vals) if vals else -math.inf


def n_targets(cand: Candidate) -> int:
    return sum(1 for t in TARGETS if cand.targets.get(t))


def all_targets(cand: Candidate) -> bool:
    return n_targets(cand) == len(TARGETS)


def rank_key(cand: Candidate) -> tuple[float, ...]:
    """Sort key, best first: targets met, conditions held, DoS error, gap next to vehicle 1."""
    held, _ = n_conditions(cand)
    return (
        -n_targets(cand),
        -held,
        round(dos_v1_max_err(cand), 4),
        -round(dos_min_gap_v1(cand), 3),
    )


# --------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------


@dataclass
class Sweep:
    """All candidates, the stage they were listed in, and the extra runs."""

    seeds: tuple[int, ...]
    quick: bool
    entries: list[tuple[str, Candidate]] = field(default_factory=list)
    unique: list[Candidate] = field(default_factory=list)
    stage_info: dict[str, str] = field(default_factory=dict)
    grid_b: dict[str, list[float]] = field(default_factory=dict)
    grid_c: dict[str, list[float]] = field(default_factory=dict)
    chosen: Candidate | None = None
    base: Candidate | None = None
    table2: Candidate | None = None
    fast: dict[str, dict[str, Run]] = field(default_factory=dict)  # 1 ms runs
    traces: dict[str, Any] = field(default_factory=dict)  # paper-dos seed 0 results
    wall_s: float = 0.0
    n_sims: int = 0
    digest: str = ""
    shortlist: list[Candidate] = field(default_factory=list)
    margin: dict[str, tuple[int, int]] = field(default_factory=dict)
    ranked_first: Candidate | None = None
    margin_settled: bool = True
    margin_rounds: int = 0


def params_key(p: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted((k, float(v)) for k, v in p.items()))


def run_sweep(quick: bool) -> Sweep:
    """Stages A-D (fixed grids; C and D centred on the best so far), then paper-table2."""
    t_start = time.perf_counter()
    seeds = SEEDS_QUICK if quick else SEEDS
    sw = Sweep(seeds=seeds, quick=quick, digest=source_digest())
    cache: dict[tuple[tuple[str, Any], ...], Candidate] = {}

    def ev(p: dict[str, Any], stage: str) -> Candidate:
        key = params_key(p)
        if key not in cache:
            c = evaluate(Candidate(label_of(p), stage, dict(p)), seeds)
            cache[key] = c
            sw.unique.append(c)
            h, t = n_conditions(c)
            log(
                f"[{stage}] {c.name:45s} targets {n_targets(c)}/5 cond {h}/{t} "
                f"dosE1 {dos_v1_max_err(c):.4g} ({c.wall_s:.1f} s)"
            )
        c = cache[key]
        if not any(st == stage and x is c for st, x in sw.entries):
            sw.entries.append((stage, c))
        return c

    # Stage A: one at a time around BASE.
    oat = OAT_QUICK if quick else OAT
    ev(dict(BASE), "A")
    for k, vals in oat.items():
        for v in vals:
            ev({**BASE, k: v}, "A")
    sw.stage_info["A"] = "one at a time around the starting preset: " + "; ".join(
        f"{k} in {{{', '.join(fmt_num(v) for v in vals)}}}" for k, vals in oat.items()
    )

    # Stage B: K_o x boundary layer (the observer condition (25) compares K_o with
    # sup||u_d||, which is K_u tanh(P E / phi) in the first two components).
    ko_b = [10.0, 300.0] if quick else [10.0, 30.0, 100.0, 300.0, 1000.0]
    phi_b = [1.0, 30.0] if quick else [0.3, 1.0, 3.0, 10.0, 30.0, 100.0]
    sw.grid_b = {"k_o": ko_b, "boundary_layer": phi_b}
    stage_b = [ev({**BASE, "k_o": ko, "boundary_layer": phi}, "B") for phi in phi_b for ko in ko_b]
    best_b = min(stage_b, key=rank_key)
    phi_star = float(best_b.params["boundary_layer"])
    sw.stage_info["B"] = (
        f"2-D grid k_o in {{{', '.join(fmt_num(v) for v in ko_b)}}} x boundary_layer in "
        f"{{{', '.join(fmt_num(v) for v in phi_b)}}}, k_u = {fmt_num(BASE['k_u'])}"
    )

    # Stage C: K_u x K_o at the best boundary layer of stage B.
    ku_c = [30.0, 100.0] if quick else [10.0, 30.0, 100.0, 300.0, 1000.0]
    ko_c = [100.0, 300.0] if quick else [10.0, 30.0, 100.0, 300.0, 1000.0]
    sw.grid_c = {"k_u": ku_c, "k_o": ko_c, "boundary_layer": [phi_star]}
    for ku in ku_c:
        for ko in ko_c:
            ev({**best_b.params, "k_u": ku, "k_o": ko}, "C")
    sw.stage_info["C"] = (
        f"2-D grid k_u in {{{', '.join(fmt_num(v) for v in ku_c)}}} x k_o in "
        f"{{{', '.join(fmt_num(v) for v in ko_c)}}} at boundary_layer = {fmt_num(phi_star)} "
        "(the best of stage B)"
    )

    # Stage D: one at a time around the best so far.
    best = min(sw.unique, key=rank_key)
    oat_d: dict[str, list[float]] = (
        {"k_eta": [0.03, 0.3]}
        if quick
        else {
            "psi": [1.0, 3.0, 30.0],
            "k_eta": [0.01, 0.03, 0.3, 1.0],
            "boundary_layer": [15.0, 20.0, 50.0, 70.0],
            "k_c": [1.5, 5.0],
            "varrho": [1.5, 5.0],
        }
    )
    ev(dict(best.params), "D")
    for k, vals in oat_d.items():
        for v in vals:
            ev({**best.params, k: v}, "D")
    sw.stage_info["D"] = f"one at a time around the best so far ({best.name}): " + "; ".join(
        f"{k} in {{{', '.join(fmt_num(v) for v in vals)}}}" for k, vals in oat_d.items()
    )

    # Stage E: margin. The near-ties of the ranking (every target, the most conditions, DoS
    # error within MARGIN_TOL_M of the best) are each probed at x0.5 and x2 of the main keys;
    # the one whose probes meet every target most often wins, then the DoS error. A probe can
    # itself become the best; the shortlist is then rebuilt (at most MARGIN_ROUNDS rounds).
    keys = ("k_o", "boundary_layer") if quick else MARGIN_KEYS
    n_short = 2 if quick else MARGIN_SHORTLIST

    def shortlist() -> tuple[Candidate, list[Candidate]]:
        ranked = sorted(sw.unique, key=rank_key)
        top = ranked[0]
        short: list[Candidate] = []
        seen: set[tuple[float, ...]] = set()
        for x in ranked:
            if not (
                all_targets(x)
                and n_conditions(x)[0] == n_conditions(top)[0]
                and dos_v1_max_err(x) <= dos_v1_max_err(top) + MARGIN_TOL_M
            ):
                continue
            sig = tuple(float(x.params[k]) for k in MARGIN_KEYS)
            if sig in seen:  # k_c / varrho variants of a listed candidate
                continue
            seen.add(sig)
            short.append(x)
            if len(short) >= n_short:
                break
        return top, short

    rounds = 0
    top, short = shortlist()
    while True:
        for x in short:
            if x.name in sw.margin:
                continue
            probes = [ev({**x.params, k: x.params[k] * f}, "E") for k in keys for f in (0.5, 2.0)]
            sw.margin[x.name] = (sum(1 for pr in probes if all_targets(pr)), len(probes))
        rounds += 1
        new_top, new_short = shortlist()
        settled = [x.name for x in new_short] == [x.name for x in short]
        if settled or rounds >= MARGIN_ROUNDS:
            break
        top, short = new_top, new_short
    sw.margin_settled = settled
    sw.margin_rounds = rounds
    sw.shortlist = short
    sw.stage_info["E"] = (
        "margin of the near-ties: the candidates that meet every target, hold the most "
        f"conditions and are within {MARGIN_TOL_M * 1e3:g} mm of the best vehicle-1 DoS error "
        f"(at most {n_short}, k_c / varrho variants skipped), each probed with "
        f"{', '.join(keys)} multiplied by 0.5 and 2"
        + (
            "; one round: stage E checks margin and is not a search, so the probes are not "
            "themselves candidates for the choice"
            if MARGIN_ROUNDS == 1
            else f"; the shortlist is rebuilt when a probe becomes a near-tie ({rounds} "
            "round(s), " + ("settled" if settled else "not settled") + ")"
        )
    )
    if short:
        sw.chosen = min(short, key=lambda x: (-sw.margin[x.name][0], round(dos_v1_max_err(x), 4)))
    else:
        sw.chosen = top
    sw.ranked_first = top
    sw.base = cache[params_key(BASE)]

    # paper-table2, the same runs (forced through every target).
    sw.table2 = evaluate(
        Candidate(
            "paper-table2", "T2", {}, preset="paper-table2", dos_scenario="paper-table2",
            force_full=True,
        ),
        seeds,
    )  # fmt: skip
    log(f"[table2] targets {n_targets(sw.table2)}/5 ({sw.table2.wall_s:.1f} s)")

    # 1 ms control period: chosen, starting preset, paper-table2.
    fast_sets = ["timing.control_period_s=0.001"]
    for name, cand in (("chosen", sw.chosen), ("base", sw.base), ("table2", sw.table2)):
        dos_sc = cand.dos_scenario
        sw.fast[name] = {
            "paper-nodos": run_one("paper-nodos", [*cand.sets(), *fast_sets]),
            "paper-dos": run_one(dos_sc, [*cand.sets(), *fast_sets], seed=seeds[0]),
        }
        log(f"[1 ms] {name} done")
    for name, cand in (("chosen", sw.chosen), ("base", sw.base), ("table2", sw.table2)):
        sw.traces[name] = run_one(
            cand.dos_scenario, cand.sets(), seed=seeds[0], with_check=False, keep=True
        )
    sw.wall_s = time.perf_counter() - t_start
    return sw


def source_digest() -> str:
    """Short SHA-256 of the project modules the sweep has loaded, and the built-in scenarios.

    Only what is on the simulation path counts (log writers, the CLI and docs do not), so the
    digest changes exactly when the numbers of this page may.
    """
    root = Path(__file__).resolve().parent.parent
    files = set((root / "scenarios" / "builtin").glob("*.toml"))
    for mod in list(sys.modules.values()):
        path = getattr(mod, "__file__", None)
        if path and Path(path).resolve().is_relative_to(root) and "scripts" not in Path(path).parts:
            files.add(Path(path).resolve())
    h = hashlib.sha256()
    for f in sorted(files):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def n_simulations(sw: Sweep) -> int:
    """Simulations run by the sweep."""
    per = [2 + (len(sw.seeds) - 1 + len(sw.seeds) + 1 if c.full else 0) for c in sw.unique]
    t2 = 2 + len(sw.seeds) - 1 + len(sw.seeds) + 1
    return sum(per) + t2 + 2 * len(sw.fast) + len(sw.traces)


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _stage(sw: Sweep, stage: str) -> list[Candidate]:
    return [c for st, c in sw.entries if st == stage]


def diverged(c: Candidate) -> bool:
    """A collision, a non-finite state or a km-scale error in any run made."""
    runs = [c.nodos, *c.dos.values()]
    return any(m is None or m["collided"] or vmax(m["max_abs_spacing_error_m"]) > 1e3 for m in runs)


def _clip(v: float, hi: float = 1e3) -> float:
    return hi if not math.isfinite(v) or v > hi else v


def fig_chattering(sw: Sweep, path: Path) -> None:
    """Chattering index vs boundary layer, one line per K_o (stage B)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    cands = _stage(sw, "B")
    for ko in sw.grid_b["k_o"]:
        row = [c for c in cands if c.params["k_o"] == ko]
        x = [c.params["boundary_layer"] for c in row]
        y = [max(chatter(c.nodos), chatter(c.dos.get(sw.seeds[0]))) for c in row]
        ax.plot(x, [_clip(v, 3.0) for v in y], "o-", label=f"K_o = {fmt_num(ko)}")
    ax.axhline(MAX_CHATTER, color="k", ls="--", lw=1, label="target 0.2")
    ax.set_xscale("log")
    ax.set_xlabel("boundary layer phi in tanh(P E / phi)")
    ax.set_ylabel("max chattering index (nodos, dos seed 0)")
    ax.set_title(f"Chattering at 10 ms, K_u = {fmt_num(BASE['k_u'])} (stage B)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_dos_error(sw: Sweep, path: Path) -> None:
    """Vehicle-1 DoS spacing error vs K_o (stage B lines) and vs K_u (stage C lines)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.0))
    s0 = sw.seeds[0]

    def plot(ax: Any, cands: list[Candidate], xkey: str, lkey: str, lvals: list[float]) -> None:
        for lv in lvals:
            row = [c for c in cands if c.params[lkey] == lv]
            x = [c.params[xkey] for c in row]
            y = [_clip(dos_v1_max_err(c)) for c in row]
            (ln,) = ax.plot(x, y, "-", label=f"{lkey} = {fmt_num(lv)}")
            for xi, yi, c in zip(x, y, row, strict=True):
                if diverged(c):
                    ax.plot(xi, yi, "x", color=ln.get_color(), ms=8)
                else:
                    ax.plot(
                        xi, yi, "o", color=ln.get_color(),
                        mfc=ln.get_color() if all_targets(c) else "none",
                    )  # fmt: skip
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlabel(xkey)
        ax.legend(fontsize=7)

    plot(axes[0], _stage(sw, "B"), "k_o", "boundary_layer", sw.grid_b["boundary_layer"])
    axes[0].set_title(f"stage B (K_u = {fmt_num(BASE['k_u'])})")
    axes[0].set_ylabel("vehicle 1 max |spacing error| under DoS (m)")
    plot(axes[1], _stage(sw, "C"), "k_u", "k_o", sw.grid_c["k_o"])
    axes[1].set_title(f"stage C (phi = {fmt_num(sw.grid_c['boundary_layer'][0])})")
    fig.suptitle(
        "paper-dos, window [20, 40] s; max over seeds run "
        f"(filled: all targets met, over seeds {s0}-{sw.seeds[-1]}; hollow: a target missed; "
        "x: a collision or a diverged run; clipped at 1e3)",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_heatmap(sw: Sweep, path: Path) -> None:
    """Stage B and C grids: colour = log10 DoS error, text = conditions held / targets."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 4.6))
    specs = [
        ("B", "k_o", "boundary_layer", sw.grid_b["k_o"], sw.grid_b["boundary_layer"]),
        ("C", "k_o", "k_u", sw.grid_c["k_o"], sw.grid_c["k_u"]),
    ]
    for ax, (stage, xk, yk, xs, ys) in zip(axes, specs, strict=True):
        cands = _stage(sw, stage)
        z = np.full((len(ys), len(xs)), np.nan)
        for c in cands:
            i, j = ys.index(c.params[yk]), xs.index(c.params[xk])
            z[i, j] = math.log10(_clip(dos_v1_max_err(c), 1e4))
        im = ax.imshow(z, origin="lower", cmap="viridis", aspect="auto")
        lo, hi = np.nanmin(z), np.nanmax(z)
        for c in cands:
            i, j = ys.index(c.params[yk]), xs.index(c.params[xk])
            held, tot = n_conditions(c)
            txt = f"{held}/{tot}\n" + ("all ok" if all_targets(c) else f"{n_targets(c)}/5")
            bright = hi > lo and (z[i, j] - lo) / (hi - lo) > 0.6
            ax.text(j, i, txt, ha="center", va="center", fontsize=7, color="k" if bright else "w")
        ax.set_xticks(range(len(xs)), [fmt_num(v) for v in xs])
        ax.set_yticks(range(len(ys)), [fmt_num(v) for v in ys])
        ax.set_xlabel(xk)
        ax.set_ylabel(yk)
        ax.set_title(f"stage {stage}", fontsize=9)
        fig.colorbar(im, ax=ax, label="log10 vehicle-1 max |e| under DoS (m)")
    fig.suptitle(
        "text: theorem conditions held (vehicle x condition, every run) / targets met",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_oat(sw: Sweep, path: Path) -> None:
    """Stage A: each swept key against three measures."""
    plt = _plt()
    base = sw.base
    assert base is not None
    keys = [k for k in (OAT_QUICK if sw.quick else OAT)]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 3.6), squeeze=False)
    cands = _stage(sw, "A")
    for ax, k in zip(axes[0], keys, strict=True):
        row = [c for c in cands if all(c.params[q] == BASE[q] for q in BASE if q != k)]
        row = sorted({id(c): c for c in row}.values(), key=lambda c: c.params[k])
        x = [c.params[k] for c in row]
        nod = [
            _clip(vmax(c.nodos["max_abs_spacing_error_m"]) if c.nodos else math.inf) for c in row
        ]
        dos = [_clip(dos_v1_max_err(c, sw.seeds[:1])) for c in row]
        chi = [_clip(max(chatter(c.nodos), chatter(c.dos.get(sw.seeds[0]))), 1e3) for c in row]
        ax.plot(x, nod, "o-", label="nodos max |e| (m)")
        ax.plot(x, dos, "s-", label=f"dos s{sw.seeds[0]} veh 1 max |e| (m)")
        ax.plot(x, chi, "^-", label="max chattering index")
        ax.axhline(MAX_SPACING_M, color="C0", ls=":", lw=1)
        ax.axhline(MAX_CHATTER, color="C2", ls=":", lw=1)
        ax.axvline(BASE[k], color="k", lw=0.8, alpha=0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(k)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle("stage A, one at a time around the starting preset (vertical line)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_preset_vs_table2(sw: Sweep, path: Path) -> None:
    """u_1(t) and vehicle-1 spacing error in paper-dos seed 0."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(9.0, 8.0), sharex=True)
    names = {"chosen": "chosen preset", "base": "starting preset", "table2": "paper-table2"}
    colors = {"chosen": "C0", "base": "C1", "table2": "C3"}
    for key in ("chosen", "base", "table2"):
        run = sw.traces.get(key)
        if run is None or run.result is None:
            continue
        res = run.result
        t = res.t_ns * 1e-9
        ax_u = axes[0] if key != "table2" else axes[1]
        ax_u.plot(t, res.u_cmd[:, 0], color=colors[key], lw=0.7, label=names[key])
        axes[2].plot(t, res.e[:, 0, 0], color=colors[key], lw=0.8, label=names[key])
    ref = sw.traces.get("chosen")
    if ref is not None and ref.result is not None:
        t = ref.result.t_ns * 1e-9
        att = ref.result.dropped[:, 0]
        for ax in axes:
            ax.fill_between(
                t, 0, 1, where=att, transform=ax.get_xaxis_transform(), color="0.85", lw=0
            )
    axes[0].set_ylabel("u_1 command (m/s^2)")
    axes[1].set_ylabel("u_1 command (m/s^2)")
    axes[2].set_ylabel("e_1 spacing error (m)")
    axes[2].set_yscale("symlog", linthresh=0.01)
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(
        f"paper-dos seed {sw.seeds[0]}, 10 ms control period; grey: vehicle 1's commands blocked",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


FIGURES = {
    "tuning_oat.png": fig_oat,
    "tuning_chattering_vs_phi.png": fig_chattering,
    "tuning_dos_error_vs_gains.png": fig_dos_error,
    "tuning_heatmap.png": fig_heatmap,
    "tuning_preset_vs_table2.png": fig_preset_vs_table2,
}


# --------------------------------------------------------------------------------------
# The document
# --------------------------------------------------------------------------------------


def cell(text: str) -> str:
    """Escape ``|`` for a markdown table cell."""
    return text.replace("|", "\\|")


def g(v: Any, digits: int = 3) -> str:
    """A number for a table cell."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    v = float(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v != 0 and (abs(v) >= 1e4 or abs(v) < 1e-3):
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}"


def first_collision(m: dict[str, Any] | None) -> float | None:
    if m is None or not m["collisions"]:
        return None
    return min(float(c["t"]) for c in m["collisions"])


def summary(c: Candidate, sw: Sweep, fast: dict[str, Run] | None) -> dict[str, str]:
    """The rows of the comparison table for one candidate."""
    n = c.nodos
    dos = [c.dos[s] for s in sw.seeds if s in c.dos]
    zims = [c.zim[s] for s in sw.seeds if s in c.zim]
    held, tot = n_conditions(c)
    h25, t25 = n_conditions(c, "(25")
    h29, t29 = n_conditions(c, "(29")
    dcoll = [first_collision(d) for d in dos if d is not None and d["collided"]]
    zcoll = [first_collision(z) for z in zims if z is not None and z["collided"]]
    zcoll = [t for t in zcoll if t is not None]
    out = {
        "paper-nodos: collided": g(None if n is None else bool(n["collided"])),
        "paper-nodos: max |spacing error| over followers (m)": g(
            None if n is None else vmax(n["max_abs_spacing_error_m"])
        ),
        "paper-nodos: max |velocity error| over followers (m/s)": g(
            None if n is None else vmax(n["max_abs_velocity_error_mps"])
        ),
        "paper-nodos: max chattering index": g(chatter(n)),
        "paper-nodos: rms spacing error of vehicle 1 (m)": g(
            None if n is None else n["rms_spacing_error_m"]["1"]
        ),
        "paper-nodos, estimator off: rms spacing error of vehicle 1 (m)": g(c.noest_rms1),
        "paper-nodos: max observer position error |p - phat| over followers (m)": g(c.nodos_eo),
        f"paper-dos seeds {sw.seeds[0]}-{sw.seeds[-1]}: seeds with a collision": (
            f"{len(dcoll)} of {len(dos)}"
            + (f" (first at {g(min(t for t in dcoll if t is not None))} s)" if dcoll else "")
        ),
        "paper-dos: max over seeds of vehicle 1's max |spacing error| (m)": g(dos_v1_max_err(c)),
        "paper-dos: min over seeds of the gaps next to vehicle 1 (m)": g(dos_min_gap_v1(c)),
        "paper-dos: min over seeds of the platoon's min gap (m)": g(
            min((min_gap(d) for d in dos), default=None)
        ),
        "paper-dos: max over seeds of the max chattering index": g(
            max((chatter(d) for d in dos), default=None)
        ),
        "paper-dos: max over seeds of the max observer position error (m)": g(
            max((v for v in c.dos_eo.values()), default=None)
        ),
        "paper-dos-zim: seeds worse than hold-input (collision or smaller min gap)": (
            f"{zim_worse_count(c)} of {len(zims)}" if zims else "–"
        ),
        "paper-dos-zim: seeds with a collision": (
            f"{len(zcoll)} of {len(zims)}"
            + (f" (first collision between {g(min(zcoll))} and {g(max(zcoll))} s)" if zcoll else "")
            if zims
            else "–"
        ),
        "paper-dos-zim: min over seeds of the platoon's min gap (m)": g(
            min((min_gap(z) for z in zims), default=None)
        ),
        "theorem conditions held (vehicle x condition, every run)": f"{held} of {tot}",
        "of which (25) min K_o > sup||u_d||": f"{h25} of {t25} vehicles",
        "of which (29) ||K_u|| >= ||B_w|| w* + u_d*": f"{h29} of {t29} vehicles",
        "targets met (1, 2, 3, 4, 6)": ", ".join(
            f"{t[1:]}: {g(c.targets.get(t))}" for t in TARGETS
        ),
    }
    if fast is not None:
        fn, fd = fast["paper-nodos"].metrics, fast["paper-dos"].metrics
        out.update(
            {
                "1 ms, paper-nodos: collided / max |spacing error| (m) / max chattering": (
                    f"{g(None if fn is None else bool(fn['collided']))} / "
                    f"{g(None if fn is None else vmax(fn['max_abs_spacing_error_m']))} / "
                    f"{g(chatter(fn))}"
                ),
                f"1 ms, paper-dos seed {sw.seeds[0]}: collided / veh-1 max |e| (m) / "
                "min gap (m) / max chattering": (
                    f"{g(None if fd is None else bool(fd['collided']))} / "
                    f"{g(None if fd is None else fd['max_abs_spacing_error_m']['1'])} / "
                    f"{g(min_gap(fd))} / {g(chatter(fd))}"
                ),
                "1 ms: simulation wall time nodos / dos (s)": (
                    f"{g(fast['paper-nodos'].wall_s)} / {g(fast['paper-dos'].wall_s)}"
                ),
            }
        )
    return out


def cand_row(i: int, c: Candidate) -> str:
    n = c.nodos
    e = g(None if n is None else vmax(n["max_abs_spacing_error_m"]))
    v = g(None if n is None else vmax(n["max_abs_velocity_error_mps"]))
    ch = max(chatter(n), *(chatter(d) for d in c.dos.values()))
    dcoll = sum(1 for d in c.dos.values() if d is None or d["collided"])
    t2 = f"{dcoll}/{len(c.dos)}"
    t3 = f"{zim_worse_count(c)}/{len(c.zim)}" if c.zim else "–"
    t6 = f"{g(None if n is None else n['rms_spacing_error_m']['1'])} / {g(c.noest_rms1)}"
    held, tot = n_conditions(c)
    h25, _ = n_conditions(c, "(25")
    h29, _ = n_conditions(c, "(29")
    ok = "**all**" if all_targets(c) else f"{n_targets(c)}/5"
    return (
        f"| {i} | {c.name} | {e} / {v} | {g(ch)} | {t2} | {t3} | {t6} | "
        f"{h25} / {h29} / {held}:{tot} | {g(dos_v1_max_err(c))} | {g(dos_min_gap_v1(c))} | "
        f"{ok} |"
    )


CAND_HEADER = (
    "| # | candidate (keys that differ from the starting preset) | T1 nodos max abs e (m) / "
    "max abs v (m/s) | T4 max chattering | T2 DoS seeds collided | T3 zim seeds worse | "
    "T6 rms e_1 with / without estimator (m) | conditions (25) / (29) / all held | "
    "DoS veh-1 max abs e (m) | DoS min gap next to veh 1 (m) | targets |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def params_table(p: dict[str, Any]) -> str:
    lines = ["| key | value |", "|---|---|"]
    for k, v in p.items():
        val = f"[{fmt_num(v)}, {fmt_num(v)}, {fmt_num(v)}]" if k in VECTOR_KEYS else fmt_num(v)
        lines.append(f"| `{k}` | {val} |")
    return "\n".join(lines)


def conditions_table(c: Candidate) -> str:
    lines = [
        "| vehicle | condition | holds in every run | lhs | rhs (worst run) | worst run | "
        "runs where it holds |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(c.cond_rows.values(), key=lambda r: (r["condition"], r["vehicle"])):
        lines.append(
            f"| {r['vehicle']} | {cell(r['condition'])} | {g(r['holds'])} | {g(r['lhs'], 4)} | "
            f"{g(r['rhs'], 4)} | {r['worst_run']} | {r['n_held']} of {r['n_runs']} |"
        )
    return "\n".join(lines)


def probes_of(sw: Sweep, x: Candidate) -> list[Candidate]:
    """The stage E probes of shortlisted candidate ``x``."""
    out = []
    for c in _stage(sw, "E"):
        diff = [k for k in x.params if c.params.get(k) != x.params[k]]
        if len(diff) == 1 and c.params[diff[0]] in (x.params[diff[0]] * 0.5, x.params[diff[0]] * 2):
            out.append(c)
    return out


def reasons(sw: Sweep) -> list[str]:
    """Why the chosen preset, in measured numbers."""
    c, b, first = sw.chosen, sw.base, sw.ranked_first
    assert c is not None and b is not None and first is not None
    out = []
    full = [x for x in sw.unique if all_targets(x)]
    out.append(
        f"{len(full)} of the {len(sw.unique)} distinct candidates meet targets 1, 2, 3, 4 and 6."
        if all_targets(c)
        else "No candidate meets every target; the chosen one meets the most "
        f"({n_targets(c)} of 5)."
    )
    held, tot = n_conditions(c)
    bheld, _ = n_conditions(b)
    same = [x for x in full if n_conditions(x)[0] == held]
    out.append(
        f"It holds {held} of the {tot} checkable (vehicle, condition) pairs in every run "
        f"(the starting preset: {bheld}); {len(same)} candidates that meet every target hold as "
        f"many. First among those by vehicle-1 DoS error"
        + (" (stages A-D)" if MARGIN_ROUNDS == 1 else "")
        + f" is {first.name} ({g(dos_v1_max_err(first), 4)} m)."
    )
    if sw.shortlist:
        out.append(
            f"DoS errors within {MARGIN_TOL_M * 1e3:g} mm of that are treated as a tie (per seed, "
            f"the chosen preset's vehicle-1 error ranges over "
            f"{g(min(float(d['max_abs_spacing_error_m']['1']) for d in c.dos.values() if d))}-"
            f"{g(dos_v1_max_err(c))} m, far more than the differences between the near-ties). "
            "Among the near-ties, stage E counts how many of the x0.5 / x2 probes still meet "
            "every target: "
            + "; ".join(
                f"{x.name}: {sw.margin[x.name][0]} of {sw.margin[x.name][1]} "
                f"(DoS error {g(dos_v1_max_err(x), 4)} m)"
                for x in sw.shortlist
            )
            + ". The chosen preset has the most probes meeting every target (ties: DoS error)"
            + (
                " and is also first by DoS error."
                if c is first
                else f"; it is {g((dos_v1_max_err(c) - dos_v1_max_err(first)) * 1e3, 2)} mm "
                "worse than the first by DoS error."
            )
        )
    n, bn = c.nodos, b.nodos
    if n is not None and bn is not None:
        out.append(
            f"Without DoS its errors over [20, 40] s are at most "
            f"{g(vmax(n['max_abs_spacing_error_m']))} m and "
            f"{g(vmax(n['max_abs_velocity_error_mps']))} m/s (starting preset "
            f"{g(vmax(bn['max_abs_spacing_error_m']))} m, "
            f"{g(vmax(bn['max_abs_velocity_error_mps']))} m/s), and its chattering index is at "
            f"most {g(max(chatter(n), *(chatter(d) for d in c.dos.values())))} "
            "over paper-nodos and every paper-dos seed."
        )
        out.append(
            f"The estimator earns its place: switching it off raises vehicle 1's rms spacing "
            f"error in paper-nodos from {g(n['rms_spacing_error_m']['1'])} m to "
            f"{g(c.noest_rms1)} m."
        )
    out.append(
        "The disturbance observer keeps track: its max position error |p - phat| over the "
        f"window and the followers is {g(c.nodos_eo)} m in paper-nodos (starting preset: "
        f"{g(b.nodos_eo)} m; there K_o = {fmt_num(BASE['k_o'])} is below sup||u_d||, uhat "
        "saturates at K_o and the estimate drifts away from the state)."
    )
    return out


def margin_table(sw: Sweep) -> str:
    lines = [
        "| shortlisted candidate | DoS veh-1 max abs e (m) | probes meeting every target | "
        "probes that miss a target |",
        "|---|---|---|---|",
    ]
    for x in sw.shortlist:
        bad = [p for p in probes_of(sw, x) if not all_targets(p)]
        m = sw.margin[x.name]
        lines.append(
            f"| {x.name}{' (**chosen**)' if x is sw.chosen else ''} | "
            f"{g(dos_v1_max_err(x), 4)} | {m[0]} of {m[1]} | "
            + ("; ".join(f"{p.name} ({_targets_text(p)})" for p in bad) if bad else "none")
            + " |"
        )
    return "\n".join(lines)


def observations(sw: Sweep) -> list[str]:
    """Facts the sweep found, worded from the measurements."""
    out = []
    full = [c for c in sw.unique if c.full]
    zims = [(c, s) for c in full for s in c.zim]
    n_nonfinite = sum(1 for c, s in zims if c.zim[s] is None)
    n_coll = sum(1 for c, s in zims if c.zim[s] is not None and c.zim[s]["collided"])
    n_gap = sum(
        1 for c, s in zims if c.zim[s] is not None and not c.zim[s]["collided"] and zim_worse(c, s)
    )
    n_not = len(zims) - n_nonfinite - n_coll - n_gap
    zfail = [c.name for c in full if not c.targets.get("T3")]
    finite = [min_gap(c.zim[s]) for c, s in zims if c.zim[s] is not None]
    out.append(
        f"Zero-input without freezing (paper-dos-zim), over the {len(zims)} runs of the "
        f"{len(full)} fully evaluated candidates: {n_coll} collided, {n_nonfinite} ended on a "
        f"non-finite state, {n_gap} did not collide but came closer than hold-input, and "
        f"{n_not} were not worse. "
        + (
            f"The smallest finite platoon gap was {g(min(finite))} m: the zero-input platoon "
            "runs away rather than just coming close. "
            if finite
            else ""
        )
        + (
            "Target 3 failed for: " + "; ".join(zfail) + "."
            if zfail
            else "Target 3 held for every fully evaluated candidate, so it never separated them."
        )
    )
    c = sw.chosen
    if c is not None and c.nodos is not None:
        g1 = [float(d["min_gap_m"]["1"]) for d in c.dos.values() if d is not None]
        out.append(
            "Under hold-input the DoS barely moves the minimum gaps: for the chosen preset "
            f"vehicle 1's minimum gap is {g(c.nodos['min_gap_m']['1'], 5)} m in paper-nodos and "
            f"{g(min(g1), 5)}-{g(max(g1), 5)} m over the paper-dos seeds (the first attack "
            "starts at 2 s, after the initial transient), so the min-gap tie-break carries "
            "little information."
        )
    div = [
        x
        for x in sw.unique
        if x.nodos is None or vmax(x.nodos["max_abs_spacing_error_m"]) > 1e3 or x.errors
    ]
    if div:
        out.append(
            f"{len(div)} candidate(s) diverge at the 10 ms control period (paper-nodos max "
            "|spacing error| above 1 km, or a non-finite state): "
            + "; ".join(x.name for x in div)
            + ". Each raises one of psi (hence P), K_u, 1/phi or the learning rate 1/K_eta "
            "from a candidate that does not diverge; the mechanism was not analysed here."
        )
    phis = sw.grid_b.get("boundary_layer", [])
    parts = []
    for phi in phis:
        row = [x for x in _stage(sw, "B") if x.params["boundary_layer"] == phi]
        ok = [fmt_num(x.params["k_o"]) for x in row if t1_holds(x.nodos) and x.targets.get("T4")]
        parts.append(f"phi = {fmt_num(phi)}: {', '.join(ok) if ok else 'none'}")
    if parts:
        out.append(
            f"Stage B (K_u = {fmt_num(BASE['k_u'])}), the K_o values that meet targets 1 and 4, "
            "per boundary layer: " + "; ".join(parts) + ". Too narrow a layer chatters (or "
            "diverges) at 10 ms; too wide a layer chatters again unless K_o grows with it (the "
            "observer's linear gain is K_o P / phi)."
        )
    hi = [
        x
        for x in sw.unique
        if x.params.get("boundary_layer", 1) >= 30 and t1_holds(x.nodos) and chatter(x.nodos) > 0.2
    ]
    if hi:
        ch = [chatter(x.nodos) for x in hi]
        out.append(
            f"{len(hi)} candidate(s) with phi >= 30 meet target 1 but not target 4 in paper-nodos "
            f"(chattering index {g(min(ch))}-{g(max(ch))}): there the failure is the "
            "chattering index, not the tracking."
        )
    d_stage = _stage(sw, "D")
    if d_stage:
        ctr = d_stage[0]  # the centre of stage D
        insens = [
            x
            for x in d_stage
            if any(x.params[k] != ctr.params[k] for k in ("k_c", "varrho"))
            and all(x.params[k] == ctr.params[k] for k in ctr.params if k not in ("k_c", "varrho"))
        ]
        if insens and ctr.nodos is not None:
            dev = max(abs(dos_v1_max_err(x) - dos_v1_max_err(ctr)) for x in insens)
            dn = max(
                abs(
                    vmax(x.nodos["max_abs_spacing_error_m"])
                    - vmax(ctr.nodos["max_abs_spacing_error_m"])
                )
                for x in insens
                if x.nodos is not None
            )
            out.append(
                f"K_C and varrho hardly matter at a wide boundary layer: around {ctr.name} "
                f"(stage D), the values swept change vehicle 1's DoS error by at most {g(dev)} m "
                f"and the paper-nodos max spacing error by at most {g(dn)} m (the metrics are "
                "rounded to 1e-6 m). Both enter (16) multiplied by tanh(P E / phi), which is "
                "small there."
            )
    if c is not None:
        alt = [
            x
            for x in sw.unique
            if all(x.params[k] == c.params[k] for k in c.params if k != "boundary_layer")
            and x.params["boundary_layer"] != c.params["boundary_layer"]
        ]
        if alt:
            out.append(
                "The chosen gains with other boundary layers: "
                + "; ".join(
                    f"phi = {fmt_num(x.params['boundary_layer'])}: {_targets_text(x)}, "
                    f"{n_conditions(x)[0]} of {n_conditions(x)[1]} conditions held"
                    + (
                        f", chattering up to {g(max(chatter(x.nodos), *(chatter(d) for d in x.dos.values())))}"
                        if x.nodos is not None
                        else ""
                    )
                    for x in sorted(alt, key=lambda x: x.params["boundary_layer"])
                )
                + "."
            )
    first = sw.ranked_first
    if first is not None:
        ahead = [
            x
            for x in _stage(sw, "E")
            if all_targets(x)
            and n_conditions(x)[0] >= n_conditions(first)[0]
            and rank_key(x) < rank_key(first)
        ]
        if ahead:
            ahead = sorted(ahead, key=rank_key)
            per_seed = [float(d["max_abs_spacing_error_m"]["1"]) for d in first.dos.values() if d]
            spread = max(per_seed) - min(per_seed) if per_seed else math.nan
            out.append(
                f"{len(ahead)} stage E probe(s) meet every target, hold as many conditions and "
                f"have a smaller vehicle-1 DoS error than {first.name} "
                f"({g(dos_v1_max_err(first), 4)} m): "
                + "; ".join(
                    f"{x.name} ({g(dos_v1_max_err(x), 4)} m, paper-nodos max spacing error "
                    f"{g(vmax(x.nodos['max_abs_spacing_error_m']) if x.nodos else None)} m)"
                    for x in ahead[:5]
                )
                + ("; ..." if len(ahead) > 5 else "")
                + ". They were not shortlisted (stage E probes margin, it does not search). "
                f"The largest improvement, {g(dos_v1_max_err(first) - dos_v1_max_err(ahead[0]))} "
                f"m, compares with a seed-to-seed spread of {g(spread)} m of {first.name}'s "
                "per-seed vehicle-1 error."
            )
    cond = sum(1 for x in sw.unique if n_conditions(x)[0] == n_conditions(x)[1])
    out.append(
        f"{cond} of {len(sw.unique)} candidates hold every checkable condition in every run. "
        "From the definitions, the first two components of u_d are -K_u tanh(P E / phi)_(1,2) "
        "(eps G is the identity there, and the injection B B^T G uhat acts on the third "
        "component only), so (29) needs tanh(P E / phi)_(1,2) to stay clear of saturation "
        "(a wide boundary layer) and (25) needs K_o above K_u ||tanh(P E / phi)_(1,2)||."
    )
    return out


def _targets_text(c: Candidate) -> str:
    met = [t[1:] for t in TARGETS if c.targets.get(t)]
    miss = [t[1:] for t in TARGETS if c.targets.get(t) is False]
    skip = [t[1:] for t in TARGETS if c.targets.get(t) is None]
    return (
        f"meets targets {', '.join(met) or 'none'}"
        + (f", misses {', '.join(miss)}" if miss else "")
        + (f", {', '.join(skip)} not run" if skip else "")
    )


def summary_lines(sw: Sweep) -> list[str]:
    """The top-of-page answers."""
    c, b, t2 = sw.chosen, sw.base, sw.table2
    assert c is not None and b is not None and t2 is not None
    held, tot = n_conditions(c)
    bheld, _ = n_conditions(b)
    tz = [t2.dos[s] for s in sw.seeds if s in t2.dos]
    ncoll = sum(1 for d in tz if d is None or d["collided"])
    out = [
        "Recommended preset: "
        + ", ".join(
            f"{k} = {'[' + ', '.join([fmt_num(v)] * 3) + ']' if k in VECTOR_KEYS else fmt_num(v)}"
            for k, v in c.params.items()
        )
        + f". It {_targets_text(c)} and holds {held} of {tot} checkable conditions "
        f"in every run; vehicle 1's max |spacing error| under DoS is {g(dos_v1_max_err(c))} m "
        "(max over seeds).",
        f"The starting preset (the default when this sweep was written) {_targets_text(b)}, "
        f"but holds {bheld} of {tot} conditions: (25) holds for {n_conditions(b, '(25')[0]} "
        f"and (29) for {n_conditions(b, '(29')[0]} of the 5 vehicles; vehicle 1's DoS error is "
        f"{g(dos_v1_max_err(b))} m.",
        f"paper-table2 (literal Table 2 gains) {_targets_text(t2)}: paper-nodos collided = "
        f"{g(None if t2.nodos is None else bool(t2.nodos['collided']))}, {ncoll} of {len(tz)} "
        f"paper-dos seeds collide, chattering index up to {g(chatter(t2.nodos))} at 10 ms.",
    ]
    return out


def write_doc(sw: Sweep, out: Path, cmd: str) -> Path:
    c, b, t2 = sw.chosen, sw.base, sw.table2
    assert c is not None and b is not None and t2 is not None
    seeds = f"{sw.seeds[0]}-{sw.seeds[-1]}"
    cond_names = "; ".join(dict.fromkeys(r["condition"] for r in c.cond_rows.values()))
    L: list[str] = []
    a = L.append
    a("# Gain tuning of the NVSC controller")
    a("")
    a(
        "Generated by `scripts/tune.py`; every number on this page was measured by that run. "
        "Regenerate with:"
    )
    a("")
    a("```")
    a(cmd)
    a("```")
    a("")
    a(
        f"This run: {len(sw.unique)} distinct candidates plus paper-table2, "
        f"{n_simulations(sw)} simulations, one process, {sw.wall_s:.0f} s wall time"
        + (" (**--quick: tiny grid, 2 seeds; not the full sweep**)." if sw.quick else ".")
        + f" Digest of the simulation sources and scenarios it ran on: `{sw.digest}` "
        "(SHA-256 over the project modules on the simulation path and the built-in "
        "scenarios, see `source_digest()`); if they have changed since, rerun."
    )
    a("")
    a("## Summary")
    a("")
    for line in summary_lines(sw):
        a(f"- {line}")
    a("")
    a("## Objective")
    a("")
    a(
        "Targets for the default preset (10 ms control period unless stated). "
        f"Metrics are those of `nvsc.metrics` (window [20, 40] s); seeds {seeds}."
    )
    a("")
    a(
        "1. paper-nodos: no collision; every follower's max |spacing error| < "
        f"{MAX_SPACING_M} m and max |velocity error| < {MAX_VELOCITY_MPS} m/s."
    )
    a(f"2. paper-dos (hold-input), seeds {seeds}: no collision in any seed.")
    a(
        "3. paper-dos-zim, same seeds: collides, or its minimum gap (smallest over the "
        "platoon) is below the hold-input one of the same seed, in at least "
        f"{math.ceil(ZIM_WORSE_MIN * len(sw.seeds) / 10)} of {len(sw.seeds)} seeds."
    )
    a(
        f"4. chattering_index < {MAX_CHATTER} for every vehicle in paper-nodos and in every "
        "paper-dos seed."
    )
    a(
        "5. (ranking) more of the checkable theorem conditions of `nvsc.checks.check` held, "
        "then a smaller max over seeds of vehicle 1's max |spacing error| under DoS, then a "
        "larger min gap next to vehicle 1 (vehicle 1 to the leader, vehicle 2 to vehicle 1)."
    )
    a(
        "6. with `controller.estimator=false`, paper-nodos has a larger rms spacing error of "
        "vehicle 1 than with the estimator."
    )
    a("")
    a(
        "A theorem condition is counted per (vehicle, condition) pair, every vehicle x every "
        f"row of `check()` ({cond_names}); a pair "
        "counts as held only if it holds in paper-nodos and in every paper-dos seed evaluated. "
        "To save time, targets 2, 3, 6 (and 4 on seeds other than the first) are evaluated only "
        "for candidates that pass 1 and 4 on paper-nodos and paper-dos seed "
        f"{sw.seeds[0]}; the others are listed with those columns empty and count as not "
        "meeting them. Ranking: targets met, then conditions held, then DoS error (rounded to "
        "0.1 mm), then gap; ties keep the evaluation order. Because the DoS errors of the best "
        f"candidates differ by fractions of a millimetre, the candidates within "
        f"{MARGIN_TOL_M * 1e3:g} mm of the first are shortlisted and probed (stage E); the "
        "chosen preset is the shortlisted one whose probes meet every target most often, then "
        "the smaller DoS error."
    )
    a("")
    a("## Grid")
    a("")
    a(
        "Every candidate sets `psi`, `k_u`, `k_o`, `k_c`, `varrho`, `k_eta`, `eps`, "
        "`boundary_layer` and `neurons` explicitly with `--set controller.KEY=...` (vectors as "
        "three equal entries), so the sweep does not depend on the preset in the code. "
        "Starting preset:"
    )
    a("")
    a(params_table(BASE))
    a("")
    for st, info in sw.stage_info.items():
        a(f"- Stage {st}: {info}.")
    a("")
    a(
        "Stages C, D and E are centred on the best candidates found before them (by the ranking "
        "rule), so the grid is fixed given the code; a point met twice is simulated once."
    )
    a("")
    a("## Chosen preset")
    a("")
    a(params_table(c.params))
    a("")
    a("As `--set` overrides:")
    a("")
    a("```")
    a(" ".join(f"--set {s}" for s in c.sets()))
    a("```")
    a("")
    a("Reasons (measured):")
    a("")
    for r in reasons(sw):
        a(f"- {r}")
    a("")
    if sw.shortlist:
        a("Stage E, the margin of the near-ties:")
        a("")
        a(margin_table(sw))
        a("")
    a("### Chosen, starting preset and paper-table2 in the same runs")
    a("")
    sc, sb, st2 = (
        summary(c, sw, sw.fast.get("chosen")),
        summary(b, sw, sw.fast.get("base")),
        summary(t2, sw, sw.fast.get("table2")),
    )
    a("| measure | chosen | starting preset | paper-table2 |")
    a("|---|---|---|---|")
    for k in sc:
        a(f"| {cell(k)} | {cell(sc[k])} | {cell(sb[k])} | {cell(st2[k])} |")
    a("")
    a(
        "paper-table2 is the literal Table 2 preset (psi = K_u = K_o = K_eta = 1000, eps = 0.5); "
        "its DoS runs use the `paper-table2` scenario (paper-dos with that preset), its "
        "paper-nodos and paper-dos-zim runs set `controller.preset=paper-table2`. It was run "
        "through every target regardless of the gating. The 1 ms rows set "
        "`timing.control_period_s=0.001` (the deadline stays 3 periods, i.e. 3 ms)."
    )
    a("")
    a("### Theorem conditions of the chosen preset")
    a("")
    a(
        "Worst case over paper-nodos and every paper-dos seed (lhs and rhs from the run "
        "with the smallest lhs - rhs)."
    )
    a("")
    a(conditions_table(c))
    a("")
    failing = [r for r in c.cond_rows.values() if not r["holds"]]
    if failing:
        a(
            "Not met: "
            + "; ".join(
                f"vehicle {r['vehicle']} {r['condition']} ({g(r['lhs'], 4)} vs "
                f"{g(r['rhs'], 4)} in {r['worst_run']})"
                for r in failing
            )
            + "."
        )
    else:
        a("Every checkable condition holds in every run.")
    a("")
    a(
        "The notes of `check()` apply: (25) is checked with xi = 1 and eta* = 0 (necessary, not "
        "sufficient), and u_d* of (29) is measured on the run."
    )
    a("")
    a("### Theorem conditions of the starting preset and of paper-table2")
    a("")
    for name, cand in (("starting preset", b), ("paper-table2", t2)):
        rows = [r for r in cand.cond_rows.values() if not r["holds"]]
        held, tot = n_conditions(cand)
        a(
            f"- {name}: {held} of {tot} held. Not met: "
            + (
                "; ".join(
                    f"vehicle {r['vehicle']} {r['condition'].split(' (')[0]} "
                    f"({g(r['lhs'], 4)} vs {g(r['rhs'], 4)})"
                    for r in sorted(rows, key=lambda r: (r["condition"], r["vehicle"]))
                )
                if rows
                else "none"
            )
            + "."
        )
    a("")
    a("## Figures")
    a("")
    captions = {
        "tuning_oat.png": "Stage A: each key swept alone around the starting preset.",
        "tuning_chattering_vs_phi.png": "Chattering index against the boundary layer (stage B).",
        "tuning_dos_error_vs_gains.png": (
            "Vehicle 1's max |spacing error| under DoS against K_o (stage B) and K_u (stage C)."
        ),
        "tuning_heatmap.png": "Stages B and C as grids.",
        "tuning_preset_vs_table2.png": (
            f"u_1(t) and vehicle 1's spacing error in paper-dos seed {sw.seeds[0]}: chosen, "
            "starting preset and paper-table2."
        ),
    }
    for f, cap in captions.items():
        a(f"![{cap}](figures/{f})")
        a("")
        a(f"*{cap}*")
        a("")
    a("## Observations")
    a("")
    for o in observations(sw):
        a(f"- {o}")
    a("")
    a("## All candidates")
    a("")
    a(
        "Columns: T1 = paper-nodos max over followers; T4 = max over vehicles and the runs made "
        "(paper-nodos and the paper-dos seeds evaluated); T2 = paper-dos seeds with a "
        "collision / seeds run; T3 = zero-input seeds worse / seeds run; conditions = vehicles "
        "holding (25) / (29), and all pairs held; DoS columns over the paper-dos seeds run. "
        "'–' = not evaluated (gated)."
    )
    for st in sw.stage_info:
        a("")
        a(f"### Stage {st}")
        a("")
        a(sw.stage_info[st][0].upper() + sw.stage_info[st][1:] + ".")
        a("")
        a(CAND_HEADER)
        for i, cand in enumerate(_stage(sw, st), 1):
            a(cand_row(i, cand))
    a("")
    a("### paper-table2")
    a("")
    a(CAND_HEADER)
    a(cand_row(1, t2).replace("| paper-table2 |", "| paper-table2 (literal Table 2) |"))
    a("")
    if any(x.errors for x in [*sw.unique, t2]):
        a("Runs that stopped on a non-finite state:")
        a("")
        for x in [*sw.unique, t2]:
            for e in x.errors:
                a(f"- {x.name}: {e}")
        a("")
    path = out / "tuning.md"
    path.write_text("\n".join(L) + "\n")
    return path


def to_json(sw: Sweep) -> dict[str, Any]:
    def cj(c: Candidate) -> dict[str, Any]:
        return {
            "name": c.name,
            "stage": c.stage,
            "params": c.params,
            "preset": c.preset,
            "targets": c.targets,
            "conditions_held": n_conditions(c),
            "dos_v1_max_err_m": dos_v1_max_err(c),
            "dos_min_gap_v1_m": dos_min_gap_v1(c),
            "nodos": c.nodos,
            "noest_rms1": c.noest_rms1,
            "dos": {str(k): v for k, v in c.dos.items()},
            "zim": {str(k): v for k, v in c.zim.items()},
            "conditions": list(c.cond_rows.values()),
            "errors": c.errors,
        }

    return {
        "wall_s": sw.wall_s,
        "seeds": list(sw.seeds),
        "chosen": cj(sw.chosen) if sw.chosen else None,
        "candidates": [cj(c) for c in sw.unique],
        "table2": cj(sw.table2) if sw.table2 else None,
        "fast": {k: {sc: r.metrics for sc, r in v.items()} for k, v in sw.fast.items()},
    }


def main(argv: Sequence[str] | None = None) -> int:
    """The command line, with a bar of the runs on a terminal (a line per stage when piped)."""
    with progress_bar("tune", "runs") as bar:
        PROGRESS.append(bar)
        return _main(argv)


def _main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs"), help="docs folder (default docs)")
    ap.add_argument("--quick", action="store_true", help="tiny grid and 2 seeds (smoke test)")
    ap.add_argument("--json", type=Path, default=None, help="also dump the raw results here")
    ap.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="pickle of the sweep: written after a run, read instead of running if it exists "
        "(to re-render the page without simulating)",
    )
    args = ap.parse_args(argv)
    if args.cache is not None and args.cache.exists():
        with args.cache.open("rb") as fh:
            sw = pickle.load(fh)
        log(f"loaded the sweep from {args.cache} (no simulation)")
    else:
        sw = run_sweep(args.quick)
        if args.cache is not None:
            with args.cache.open("wb") as fh:
                pickle.dump(sw, fh)
    cmd = "OPENBLAS_NUM_THREADS=1 python scripts/tune.py --out docs" + (
        " --quick" if sw.quick else ""
    )
    figs = args.out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    for name, fn in FIGURES.items():
        fn(sw, figs / name)
    path = write_doc(sw, args.out, cmd)
    if args.json:
        args.json.write_text(json.dumps(to_json(sw), indent=1, default=str))
    assert sw.chosen is not None
    log(f"wrote {path} and {len(FIGURES)} figures in {figs}; wall {sw.wall_s:.0f} s")
    log("chosen: " + " ".join(sw.chosen.sets()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
