"""Sweep throughput on this machine (printed; docs/performance.md quotes one run).

- a sweep of paper-dos over N seeds with the local executor (warm workers, every core) and
  with dask (a LocalCluster on 127.0.0.1 with as many workers);
- the same runs as separate ``nvsc simulate`` processes, the way a shell loop runs them
  (``--processes`` of them, two at a time on two cores: their cost per run extrapolates);
- per-run cost of each (wall time of the whole batch over its runs), the ratio, runs per
  second, and Dask's overhead per run against local.

Usage: python benchmarks/bench_sweep.py [--runs 200] [--processes 20] [--jobs 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from nvsc.campaigns.sweep import Sweep, run_sweep, same_rows


def separate_processes(n: int, jobs: int) -> float:
    """Wall time (s) of ``n`` ``nvsc simulate paper-dos --seed K --json`` processes, ``jobs``
    at a time."""
    exe = [sys.executable, "-m", "nvsc_cli", "simulate", "paper-dos", "--json", "--seed"]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}

    def one(k: int) -> None:
        subprocess.run([*exe, str(k)], check=True, capture_output=True, env=env)

    t0 = time.perf_counter()
    with ThreadPoolExecutor(jobs) as ex:
        list(ex.map(one, range(n)))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--processes", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    a = ap.parse_args()
    sw = Sweep(("paper-dos",), seeds=tuple(range(a.runs)))
    local = run_sweep(sw, "local", a.jobs)
    dask = run_sweep(sw, "dask", a.jobs)
    per_local = local.wall_s / a.runs
    per_dask = dask.wall_s / a.runs
    sep = separate_processes(a.processes, a.jobs)
    per_sep = sep / a.processes
    med = sorted(local.per_run_s)[len(local.per_run_s) // 2]
    print(f"paper-dos, {a.runs} runs of 40 s, {a.jobs} workers, {os.cpu_count()} cores")
    print(
        f"local sweep : {local.wall_s:7.1f} s, {per_local * 1e3:6.0f} ms per run, "
        f"{a.runs / local.wall_s:5.2f} runs/s (a run's own median {med * 1e3:.0f} ms)"
    )
    print(
        f"dask sweep  : {dask.wall_s:7.1f} s, {per_dask * 1e3:6.0f} ms per run, "
        f"{a.runs / dask.wall_s:5.2f} runs/s; overhead {1e3 * (per_dask - per_local):+.0f} ms "
        f"per run against local; rows identical: {same_rows(local.rows, dask.rows)}"
    )
    print(
        f"separate    : {sep:7.1f} s for {a.processes} `nvsc simulate` processes, "
        f"{per_sep * 1e3:6.0f} ms per run"
    )
    print(f"ratio       : a separate process costs {per_sep / per_local:.1f}x a local sweep's run")


if __name__ == "__main__":
    main()
