"""Bus-runtime figures on this machine (printed; docs/performance.md quotes one run).

- controller-to-plant latency p50/p99 and deadline-miss rate at 100 Hz, 5 followers, for
  CAN over udp_multicast, zenoh and the in-process virtual CAN bus;
- the largest platoon each sustains in real time (misses < 0.1 % and no late node);
- the CAN bus load of the default scenario as a share of 500 kbit/s.

Usage: python benchmarks/bench_bus.py [--seconds 10] [--sizes 5,10,20]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.supervisor import Supervisor
from nvsc.setup import build_setup
from scenarios import dump_toml, load_scenario


def run(transport: str, iface: str, n: int, seconds: float, speed: float = 1.0) -> dict:
    sets = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]",
            f"platoon.n_followers={n}", "platoon.initial_position_error_m=[]",
            "platoon.initial_velocity_error_mps=[]"]  # fmt: skip
    sc = load_scenario("paper-dos", sets, env={})
    bus = BusSpec.local(transport, iface)
    sup = Supervisor(build_setup(sc), dump_toml(sc), bus, speed=speed,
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
        "load": {k: v["share_of_500kbit"] for k, v in b["bus_load"].items()},
        "collided": out.merged.metrics["collided"],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--sizes", default="5,10,20")
    a = ap.parse_args()
    cases = [("can", "udp_multicast"), ("zenoh", ""), ("can", "virtual")]
    print(f"{'transport':22} {'N':>3} {'p50 us':>8} {'p99 us':>8} {'miss %':>7} "
          f"{'stale':>6} {'late p99 us':>11} {'CAN load (ctrl/plant)':>22}")  # fmt: skip
    for transport, iface in cases:
        for n in (int(s) for s in a.sizes.split(",")):
            r = run(transport, iface, n, a.seconds)
            name = f"{transport}/{iface}" if iface else transport
            load = "/".join(f"{100 * v:.1f}%" for v in r["load"].values())
            print(f"{name:22} {n:>3} {r['p50_us']:>8} {r['p99_us']:>8} "
                  f"{100 * r['miss_rate']:>7.3f} {r['stale']:>6} {r['late_p99_us']:>11.0f} "
                  f"{load:>22}", flush=True)  # fmt: skip
            if r["miss_rate"] > 0.01:
                break  # larger platoons only get worse


if __name__ == "__main__":
    main()
