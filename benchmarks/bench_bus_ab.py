"""Bus-run figures of this tree against another commit, in interleaved pairs (printed).

This machine's speed drifts by more than most changes gain (the same commit measured 0.85
and 1.35 cores for one run an hour apart), so a before/after comparison only means something
when the two run back to back, turn about. Each pair runs the same ``nvsc run`` (paper-dos
shortened, side placement unless told) once from a worktree of ``--against`` and once from
this tree, with the same virtualenv; it prints each run's nodes' CPU per second of run, the
miss rate, stale controller ticks and the p99 latency, then the medians and their ratio.

Usage: python benchmarks/bench_bus_ab.py --against REV [--followers 10] [--speed 0.5]
[--seconds 10] [--pairs 3] [--placement side]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from worktree import HERE, worktree_of


def one_run(tree: Path, n: int, speed: float, seconds: float, placement: str) -> dict:
    """One ``nvsc run --json`` from ``tree``: its bus figures that the comparison uses."""
    sets = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]",
            f"platoon.n_followers={n}", "platoon.initial_position_error_m=[]",
            "platoon.initial_velocity_error_mps=[]"]  # fmt: skip
    cmd = [sys.executable, "-m", "nvsc_cli", "run", "paper-dos", "--speed", str(speed),
           "--placement", placement, "--allow-overrun", "--json",
           *(a for s in sets for a in ("--set", s))]  # fmt: skip
    # (each tree its own compiled-code cache: NUMBA_CACHE_DIR would make it one)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NVSC_", "NUMBA_CACHE"))}
    env.update(PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    if out.returncode not in (0, 4):  # 4: a runaway stopped it (an overloaded run can)
        raise SystemExit(f"{tree}: nvsc run exited {out.returncode}: {out.stderr.strip()[-400:]}")
    b = json.loads(out.stdout)["bus"]
    return {
        "cores": sum(b["cpu_s"].values()) / (seconds / speed),
        "miss_pct": 100 * b["deadline_misses"]["rate"],
        "stale": sum(b["stale_controller_ticks"].values()),
        "p99_us": b["latency_us"]["p99"] or 0.0,
        "stopped": out.returncode == 4,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--against", required=True, help="the commit to compare with (any git rev)")
    ap.add_argument("--followers", type=int, default=10)
    ap.add_argument("--speed", type=float, default=0.5)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--placement", default="side")
    a = ap.parse_args()
    with worktree_of(a.against) as base:
        rows: dict[str, list[dict]] = {"base": [], "this": []}
        print(f"paper-dos, {a.followers} followers, {a.placement}, speed {a.speed}, "
              f"{a.seconds} s; base = {a.against}")  # fmt: skip
        print(f"{'pair':>4} {'tree':5} {'cores':>6} {'miss %':>7} {'stale':>6} {'p99 us':>8}")
        for k in range(a.pairs):
            for name, tree in (("base", base), ("this", HERE)):
                r = one_run(tree, a.followers, a.speed, a.seconds, a.placement)
                rows[name].append(r)
                print(f"{k + 1:>4} {name:5} {r['cores']:>6.3f} {r['miss_pct']:>7.3f} "
                      f"{r['stale']:>6} {r['p99_us']:>8.0f}"
                      f"{'  (stopped: a runaway)' if r['stopped'] else ''}", flush=True)  # fmt: skip
        med = {n: {f: statistics.median(r[f] for r in rs) for f in ("cores", "miss_pct",
                                                                    "p99_us")}
               for n, rs in rows.items()}  # fmt: skip
        for n in ("base", "this"):
            m = med[n]
            print(f"median {n}: {m['cores']:.3f} cores, {m['miss_pct']:.3f} % misses, "
                  f"p99 {m['p99_us']:.0f} us")  # fmt: skip
        print(
            f"this / base: cores {med['this']['cores'] / med['base']['cores']:.3f}, "
            f"p99 {med['this']['p99_us'] / max(med['base']['p99_us'], 1e-9):.3f}"
        )


if __name__ == "__main__":
    main()
