"""``nvsc log info`` and ``nvsc log export`` on a long log: time and peak RSS (printed).

Builds (once, cached in the given directory) a 10-minute, 100 Hz, 20-follower simulation log
(paper-dos schedule), then runs each command in a fresh process and reports its wall time
and peak resident memory, against the log's size.

Usage: python benchmarks/bench_log.py [--dir /tmp/nvsc-bench-log] [--minutes 10]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path


def child(cmd: list[str]) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MiB) of ``cmd`` in a fresh process."""
    code = (
        "import resource, subprocess, sys, time; t = time.perf_counter(); "
        "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL); "
        "print(time.perf_counter() - t, "
        "resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)"
    )
    out = subprocess.run([sys.executable, "-c", code, *cmd], capture_output=True, text=True,
                         check=True).stdout.split()  # fmt: skip
    return float(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="/tmp/nvsc-bench-log")
    ap.add_argument("--minutes", type=float, default=10.0)
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    log = d / f"long-{a.minutes:g}min-20.mcap"
    nvsc = [sys.executable, "-m", "nvsc_cli"]
    if not log.exists():
        dur = a.minutes * 60
        t = time.perf_counter()
        subprocess.run([*nvsc, "simulate", "paper-dos", "--set", f"scenario.duration_s={dur}",
                               "--set", "platoon.n_followers=20",
                               "--set", "platoon.initial_position_error_m=[]",
                               "--set", "platoon.initial_velocity_error_mps=[]",
                               "--set", f"metrics.window_s=[{dur / 2},{dur}]",
                               "-o", str(log)], check=True, stdout=subprocess.DEVNULL)  # fmt: skip
        print(f"built {log} in {time.perf_counter() - t:.1f} s")
    size = log.stat().st_size / 2**20
    print(f"log: {size:.1f} MiB, {a.minutes:g} min at 100 Hz, 20 followers")
    for name, cmd in [
        ("log info", [*nvsc, "log", "info", str(log)]),
        ("log info --json", [*nvsc, "log", "info", str(log), "--json"]),
        ("log export csv (all channels)", [*nvsc, "log", "export", str(log), "-o", str(d / "csv")]),
        ("log export ndjson /vehicle/1/*", [*nvsc, "log", "export", str(log), "--format",
                                                   "ndjson", "--topics", "/vehicle/1/*",
                                                   "-o", str(d / "nd")]),
    ]:  # fmt: skip
        wall, rss = child(cmd)
        print(f"{name:34} {wall:7.2f} s  peak RSS {rss:6.0f} MiB")


if __name__ == "__main__":
    main()
