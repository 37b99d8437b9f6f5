"""Simulation loop time of this tree against another commit, in interleaved rounds (printed).

This machine's speed drifts by more than most changes gain, so a before/after figure only
means something when both trees run turn about. Each round times ``simulate`` (the
whole-run kernel, no histories: what a sweep's run does) in a fresh process of each tree,
``--repeats`` times each; the medians over all rounds and their ratio are printed. The
other tree is a git worktree of ``--against`` with its own compiled-code cache (its first
process compiles, outside the timing).

Usage: python benchmarks/bench_simulate_ab.py --against REV [--followers 5] [--rounds 5]
[--repeats 5] [--scenario paper-dos]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

from worktree import HERE, worktree_of

_TIMER = """
import os, sys
os.environ["OPENBLAS_NUM_THREADS"] = "1"
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario
name, n, reps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
sets = [] if n == 0 else [f"platoon.n_followers={n}", "topology.kind=PF",
        "platoon.initial_position_error_m=[]", "platoon.initial_velocity_error_mps=[]"]
s = build_setup(load_scenario(name, sets, env={}))
simulate(s, internals=False, histories=False)  # compiled and warm
print(s.n_ticks * s.period_ns / 1e9, *(simulate(s, internals=False, histories=False).wall_s
                                       for _ in range(reps)))
"""


def walls(tree: Path, name: str, n: int, reps: int) -> tuple[float, list[float]]:
    """Simulated seconds and ``reps`` loop times (s) of one fresh process in ``tree``."""
    # (each tree its own compiled-code cache: NUMBA_CACHE_DIR would make it one)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NVSC_", "NUMBA_CACHE"))}
    env.update(PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _TIMER, name, str(n), str(reps)], cwd=tree,
                         env=env, check=True, capture_output=True, text=True).stdout.split()  # fmt: skip
    return float(out[0]), [float(w) for w in out[1:]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="the commit to compare with (any git rev)")
    ap.add_argument("--scenario", default="paper-dos")
    ap.add_argument("--followers", type=int, default=0, help="PF platoon of this size (0: as is)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    with worktree_of(a.against) as base:
        trees = {"base": base, "this": HERE}
        for tree in trees.values():
            walls(tree, a.scenario, a.followers, 1)  # compile outside the timing
        got: dict[str, list[float]] = {k: [] for k in trees}
        ratios: list[float] = []
        sim_s = 0.0
        for r in range(a.rounds):
            for name, tree in trees.items():
                sim_s, w = walls(tree, a.scenario, a.followers, a.repeats)
                got[name] += w
                print(f"round {r + 1} {name:4}: median {statistics.median(w):.4f} s",
                      flush=True)  # fmt: skip
            ratios.append(statistics.median(got["this"][-a.repeats :])
                          / statistics.median(got["base"][-a.repeats :]))  # fmt: skip
    size = f"{a.followers} followers PF" if a.followers else "as shipped"
    print(f"{a.scenario} ({size}, {sim_s:.0f} s), base = {a.against}, "
          f"{a.rounds} rounds x {a.repeats} runs")  # fmt: skip
    med = {k: statistics.median(w) for k, w in got.items()}
    for k, m in med.items():
        print(f"  {k:4}: median {m:.4f} s (min {min(got[k]):.4f}), RTF {sim_s / m:.0f}")
    # The machine switches between speeds (a shared host): the fastest runs of each tree, and
    # the ratio within each round, are steadier than the pooled medians.
    print(f"  this / base: medians {med['this'] / med['base']:.3f}, minima "
          f"{min(got['this']) / min(got['base']):.3f}, median of the rounds' ratios "
          f"{statistics.median(ratios):.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
