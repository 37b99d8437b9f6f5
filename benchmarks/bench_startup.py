"""Start-up of a bus run's node processes, three ways: forked from the run's fork server,
itself forked from this process's warm parent that an earlier run started (what the second
and later runs of a process get: a test session, ``--speed auto``, the campaigns); the same
with a fresh warm parent for each run (what one ``nvsc run`` gets, less the overlap with
its own set-up); and each node started from scratch (``Supervisor(fork_server=False)``).

Prints, per placement and way of starting, the median over ``--repeat`` runs of: the time
from the supervisor's start to the last hello (s), the whole run's wall time (s), and the
ratios. udp_multicast on loopback, paper-dos, ``--seconds`` of run time.

Usage: python benchmarks/bench_startup.py [--seconds 1] [--repeat 3] [--placements node,side]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from nvsc.runtime import forkserver
from nvsc.runtime import supervisor as sup_mod
from nvsc.runtime.busspec import BusSpec
from nvsc.setup import build_setup
from scenarios import dump_toml, load_scenario

#: The ways of starting, as the table names them.
WAYS = ("warm parent", "fresh parent", "from scratch")


def one_run(seconds: float, placement: str, way: str) -> tuple[float, float, str]:
    """(hellos_s, wall_s, how the nodes were started) of one run."""
    fork = way != "from scratch"
    if way == "fresh parent":
        forkserver.close_warm_parent()
    sets = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]"]
    sc = load_scenario("paper-dos", sets, env={})
    sup = sup_mod.Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("can", "udp_multicast"),
                             placement=placement, fork_server=fork)  # fmt: skip
    marks: dict[str, float] = {}
    real_await = sup._await_hellos

    def timed(hellos: object) -> None:
        marks["spawned"] = time.monotonic()
        real_await(hellos)  # type: ignore[arg-type]
        marks["heard"] = time.monotonic()

    sup._await_hellos = timed  # type: ignore[method-assign]
    t0 = time.monotonic()
    out = sup.run()
    wall = time.monotonic() - t0
    assert out.merged is not None and not out.dead, out.dead
    # From the supervisor's start (the fork server's start-up included) to every hello.
    return marks["heard"] - t0, wall, sup._spawned_by


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--placements", default="node,side")
    a = ap.parse_args()
    print(f"paper-dos, {a.seconds:g} s of run time at speed 1, udp_multicast; median of "
          f"{a.repeat} runs each, interleaved")  # fmt: skip
    print("| placement | nodes started | to every hello (s) | whole run (s) |")
    print("| --- | --- | --- | --- |")
    for placement in a.placements.split(","):
        got: dict[str, list[tuple[float, float, str]]] = {w: [] for w in WAYS}
        one_run(a.seconds, placement, "warm parent")  # the parent the first way reuses
        for _ in range(a.repeat):
            for way in WAYS:
                got[way].append(one_run(a.seconds, placement, way))
        med = {w: (statistics.median(r[0] for r in rs), statistics.median(r[1] for r in rs))
               for w, rs in got.items()}  # fmt: skip
        for way in WAYS:
            how = f"{got[way][0][2]}, {way}" if way != "from scratch" else got[way][0][2]
            print(f"| {placement} | {how} | {med[way][0]:.2f} | {med[way][1]:.2f} |")
        for way in WAYS[1:]:
            print(f"| {placement} | ratio {way} / warm parent | "
                  f"{med[way][0] / med['warm parent'][0]:.1f}x | "
                  f"{med[way][1] / med['warm parent'][1]:.2f}x |")  # fmt: skip


if __name__ == "__main__":
    main()
