"""Bus-runtime figures on this machine (printed; docs/performance.md quotes one run).

- controller-to-plant latency p50/p99 and deadline-miss rate at 100 Hz, 5 followers, for
  CAN over udp_multicast, zenoh and the in-process virtual CAN bus;
- the largest platoon each sustains in real time (misses < 0.1 % and no late node);
- the CAN bus load of the default scenario as a share of 500 kbit/s.

Usage: python benchmarks/bench_bus.py [--seconds 10] [--sizes 5,10,20] [--layouts per-vehicle,shared]
[--placements node,side] [--cases can/udp_multicast,zenoh,can/virtual] [--speed 1] [--keep-going]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.supervisor import Supervisor
from nvsc.setup import build_setup
from scenarios import dump_toml, load_scenario

#: The columns of the CPU by role, and the nodes each sums.
ROLES = (("ctrl", ("controller",)), ("plant", ("plant", "leader")), ("proxy", ("proxy",)),
         ("log", ("logger",)))  # fmt: skip


def run(
    transport: str, iface: str, n: int, seconds: float, speed: float = 1.0, placement: str = "node",
    layout: str = "per-vehicle",
) -> dict:  # fmt: skip
    sets = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]",
            f"platoon.n_followers={n}", "platoon.initial_position_error_m=[]",
            "platoon.initial_velocity_error_mps=[]", f'bus.layout="{layout}"']  # fmt: skip
    sc = load_scenario("paper-dos", sets, env={})
    bus = BusSpec.local(transport, iface)
    sup = Supervisor(build_setup(sc), dump_toml(sc), bus, speed=speed, placement=placement,
                     threads=transport == "can" and iface == "virtual")  # fmt: skip
    out = sup.run()
    assert out.merged is not None
    b = out.merged.bus
    return {
        "p50_us": b["latency_us"]["p50"],
        "p99_us": b["latency_us"]["p99"],
        "miss_rate": b["deadline_misses"]["rate"],
        "stale": sum(b["stale_controller_ticks"].values()),
        "late_p99_us": max(v["p99"] or 0 for v in b["lateness_us"].values()),
        # The busiest channel of each side (the whole side when it is one channel).
        "load": {k: v.get("busiest", v)["share_of_500kbit"] for k, v in b["bus_load"].items()},
        "collided": out.merged.metrics["collided"],
        # CPU of the nodes per second of run time (s/s: 1.0 is a whole core).
        "cpu_per_run_s": sum(b["cpu_s"].values()) / seconds,
        # ... and by role (controllers, plants with the leader, proxy, logger).
        "cpu_by_role": {
            role: sum(v for k, v in b["cpu_s"].items() if k.split("-")[0] in of) / seconds
            for role, of in ROLES
        },
        "procs": len({c.proc.pid for c in sup.children if c.proc is not None}) or 1,
        "stopped": out.stopped_by is not None,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--sizes", default="5,10,20")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument(
        "--placements",
        default="node",
        help="comma list of --placement values (udp_multicast and zenoh runs)",
    )
    ap.add_argument("--cases", default="can/udp_multicast,zenoh,can/virtual")
    ap.add_argument("--layouts", default="per-vehicle", help="comma list of bus.layout values")
    ap.add_argument("--keep-going", action="store_true",
                    help="run every size (default: stop a case at its first size over 1 %% misses)")  # fmt: skip
    a = ap.parse_args()
    cases = [tuple([*c.split("/"), ""][:2]) for c in a.cases.split(",")]
    print(f"{'transport':18} {'layout':11} {'placement':9} {'N':>3} {'procs':>5} {'cpu/run s':>9} "
          f"{'p50 us':>8} {'p99 us':>8} {'miss %':>7} {'stale':>6} {'late p99 us':>11} "
          f"{'busiest channel load (ctrl/plant)':>34}  cpu by role (ctrl/plant/proxy/log)")  # fmt: skip
    for transport, iface in cases:
        places = ["single"] if iface == "virtual" else a.placements.split(",")
        for layout, placement in ((lay, p) for lay in a.layouts.split(",") for p in places):
            for n in (int(s) for s in a.sizes.split(",")):
                r = run(transport, iface, n, a.seconds, a.speed, placement, layout)
                name = f"{transport}/{iface}" if iface else transport
                load = "/".join(f"{100 * v:.1f}%" for v in r["load"].values())
                print(f"{name:18} {layout:11} {placement:9} {n:>3} {r['procs']:>5} "
                      f"{r['cpu_per_run_s']:>9.2f} {r['p50_us']!s:>8} {r['p99_us']!s:>8} "
                      f"{100 * r['miss_rate']:>7.3f} {r['stale']:>6} {r['late_p99_us']:>11.0f} "
                      f"{load:>34}  {'/'.join(f'{v:.2f}' for v in r['cpu_by_role'].values())}"
                      f"{'  stopped (runaway)' if r['stopped'] else ''}",
                      flush=True)  # fmt: skip
                if r["miss_rate"] > 0.01 and not a.keep_going:
                    break  # larger platoons only get worse


if __name__ == "__main__":
    main()
