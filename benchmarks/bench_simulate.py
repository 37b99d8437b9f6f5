"""Simulation speed: real-time factor, process start-up, platoon-size scaling, solve_ivp.

Run with ``make bench`` (or ``.venv/bin/python benchmarks/bench_simulate.py``). Prints
medians over repeated runs measured in this one process; figures only, no pass/fail.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
from scipy.integrate import solve_ivp

from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario


def loop_seconds(setup, repeats: int, kernel: bool | None = None) -> list[float]:
    simulate(setup, kernel=kernel, internals=False)  # JIT caches warm
    return [simulate(setup, kernel=kernel, internals=False).wall_s for _ in range(repeats)]


_BIG = """
import os, resource, sys, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from nvsc.metrics import result_metrics
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario
n, mode = int(sys.argv[1]), sys.argv[2]
sets = [f"platoon.n_followers={n}", "topology.kind=PF", "platoon.initial_position_error_m=[]",
        "platoon.initial_velocity_error_mps=[]"]
t0 = time.perf_counter()
setup = build_setup(load_scenario("paper-dos", sets, env={}))
t1 = time.perf_counter()
r = simulate(setup, internals=mode == "internals", histories=mode != "stream")
m = result_metrics(r)
t2 = time.perf_counter()
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"{t1 - t0:.2f} {r.wall_s:.2f} {t2 - t1 - r.wall_s:.2f} {rss:.0f} {m['collided']}")
"""


#: The ways of keeping a run: metrics streamed (no histories, a sweep's runs), the states'
#: histories without the controller's internals, and everything (what a log needs).
MODES = ("stream", "histories", "internals")


def big_run(n: int, mode: str) -> tuple[float, float, float, float]:
    """One run of ``n`` followers in a fresh process: set-up s, loop s, rest s, peak RSS MiB."""
    out = subprocess.run([sys.executable, "-c", _BIG, str(n), mode],
                         check=True, capture_output=True, text=True).stdout.split()  # fmt: skip
    return float(out[0]), float(out[1]), float(out[2]), float(out[3])


def scaled(n: int) -> list[str]:
    return [
        f"platoon.n_followers={n}",
        "topology.kind=PF",
        "platoon.initial_position_error_m=[]",
        "platoon.initial_velocity_error_mps=[]",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--sizes", default="5,20,100,500")
    ap.add_argument("--skip-ivp", action="store_true")
    ap.add_argument("--big", default="1000", help="followers of the one-process runs (0: none)")
    args = ap.parse_args()

    setup = build_setup(load_scenario("paper-dos", env={}))
    sim_s = setup.n_ticks * setup.period_ns / 1e9
    walls = loop_seconds(setup, args.repeats)
    med = statistics.median(walls)
    print(
        f"paper-dos (5 followers, {sim_s:.0f} s, 1 ms plant step, 10 ms control), {args.repeats} runs"
    )
    print(f"  simulation loop: median {med:.3f} s  (min {min(walls):.3f}, max {max(walls):.3f})")
    print(f"  real-time factor: median {sim_s / med:.0f}")
    loop = statistics.median(loop_seconds(setup, args.repeats, kernel=False))
    print(
        f"  the same run tick by tick from Python (kernel=False): median {loop:.3f} s "
        f"(RTF {sim_s / loop:.0f}); the whole-run kernel is {loop / med:.2f}x faster"
    )

    exe = shutil.which("nvsc") or os.path.join(os.path.dirname(sys.executable), "nvsc")
    procs = []
    for _ in range(max(3, args.repeats // 2)):
        t0 = time.perf_counter()
        subprocess.run([exe, "simulate", "paper-dos"], check=True, capture_output=True)
        procs.append(time.perf_counter() - t0)
    print(f"  whole `nvsc simulate paper-dos` process: median {statistics.median(procs):.2f} s "
          f"(min {min(procs):.2f}, max {max(procs):.2f}, {len(procs)} runs)")  # fmt: skip

    print("\nscaling, PF topology, paper-dos schedule on vehicle 1, 40 s")
    print(f"  {'N':>5}  {'loop s':>8}  {'RTF':>7}  {'us per vehicle-tick':>20}")
    base = None
    for n in [int(x) for x in args.sizes.split(",")]:
        st = build_setup(load_scenario("paper-dos", scaled(n), env={}))
        reps = args.repeats if n <= 100 else 3
        w = statistics.median(loop_seconds(st, reps))
        per = w / (st.n_ticks * n) * 1e6
        base = base or per
        print(f"  {n:>5}  {w:>8.3f}  {sim_s / w:>7.1f}  {per:>20.2f}")

    for n in [int(x) for x in args.big.split(",") if int(x) > 0]:
        print(f"\n{n} followers (PF, 40 s), one run in a fresh process")
        for mode in MODES:
            su, lp, rest, rss = big_run(n, mode)
            print(f"  {mode:9}: set-up {su:.2f} s, loop {lp:.2f} s (RTF "
                  f"{sim_s / lp:.2f}), metrics {rest:.2f} s, peak RSS {rss:.0f} MiB")  # fmt: skip

    if not args.skip_ivp:
        pl, dist = setup.platoon, setup.disturbance
        period = setup.period_ns / 1e9

        def ivp_advance(x, u, t0):
            def rhs(t, y):
                return pl.derivative(y.reshape(-1, 3), u, dist(np.array([t]))[0]).ravel()

            sol = solve_ivp(rhs, (t0, t0 + period), x.ravel(), method="RK45", rtol=1e-6, atol=1e-9)
            return sol.y[:, -1].reshape(-1, 3)

        t0 = time.perf_counter()
        ref = simulate(setup, advance=ivp_advance)
        ivp_wall = time.perf_counter() - t0
        ours = simulate(setup)
        dev = np.abs(ref.x[:, :, 0] - ours.x[:, :, 0]).max()
        print(
            "\nsame closed loop, plant integrated by scipy solve_ivp(RK45, rtol=1e-6, atol=1e-9) per period"
        )
        print(f"  solve_ivp loop: {ivp_wall:.2f} s (RTF {sim_s / ivp_wall:.1f}); nvsc RK4 loop: "
              f"{ours.wall_s:.3f} s (RTF {sim_s / ours.wall_s:.0f}); ratio {ivp_wall / ours.wall_s:.0f}x")  # fmt: skip
        print(f"  largest position difference between the two: {dev:.2e} m")


if __name__ == "__main__":
    main()
