"""Regenerate docs/reliability.md: each fault type on each transport, what was injected,
detected and applied while invalid (must be 0), and the outcome.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/reliability.py [--seconds 6]

Every number in the report is measured by this script in the run that writes it.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.supervisor import Supervisor
from nvsc.setup import build_setup
from scenarios import dump_toml, load_scenario
from transport import quant

VEHICLE = 2
WINDOW = (2.0, 4.0)
FAULTS: list[tuple[str, str]] = [
    ("drop (DoS)", f'dos.links=[{{vehicle={VEHICLE}, schedule="windows", windows=[[{WINDOW[0]},{WINDOW[1]}]]}}]'),
    ("delay 5 ms + jitter 5 ms", '{mode="delay", delay_s=0.005, jitter_s=0.005}'),
    ("duplicate x2", '{mode="duplicate", copies=2}'),
    ("reorder", '{mode="reorder"}'),
    ("corrupt 1 bit", '{mode="corrupt", bit_flips=1}'),
    ("corrupt 8 bits", '{mode="corrupt", bit_flips=8}'),
    ("replay 0.5 s old", '{mode="replay", replay_age_s=0.5}'),
    ("forged counter", '{mode="forge", forge="counter"}'),
    ("forged data ID", '{mode="forge", forge="data_id"}'),
    ("flood 20 frames each", '{mode="flood", flood_frames=20}'),
]  # fmt: skip
TRANSPORTS = [("CAN virtual (threads)", "can", "virtual", 0.25),
              ("CAN udp_multicast", "can", "udp_multicast", 0.5),
              ("zenoh", "zenoh", "", 0.25)]  # fmt: skip


def sets_for(fault: str, seconds: float) -> list[str]:
    base = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]",
            "dos.links=[]"]  # fmt: skip
    if fault.startswith("dos.links"):
        return [*base[:2], fault]
    spec = fault[:-1] + (f', vehicle={VEHICLE}, schedule="windows", '
                         f"windows=[[{WINDOW[0]},{WINDOW[1]}]]}}")  # fmt: skip
    return [*base, f"faults=[{spec}]"]


def applied_while_invalid(journals: dict[str, Any]) -> int:
    """Ticks where plant i applied a command other than the one controller i sent for it."""
    sent = {r["k"]: r["u"] for _, r in journals[f"controller-{VEHICLE}"].get("/tick")}
    bad = 0
    for _, r in journals[f"plant-{VEHICLE}"].get("/tick"):
        if r["rx"] and r["k"] in sent:
            want = float(quant.command(np.array([sent[r["k"]]]))[0])
            if abs(r["u_rx"] - want) > 0.006:
                bad += 1
    return bad


def run_one(transport: str, iface: str, speed: float, sets: list[str]) -> dict[str, Any]:
    sc = load_scenario("paper-dos", sets, env={})
    bus = BusSpec.local(transport, iface or "udp_multicast")
    with tempfile.TemporaryDirectory() as d:
        sup = Supervisor(build_setup(sc), dump_toml(sc), bus, speed=speed,
                         threads=iface == "virtual", workdir=Path(d))  # fmt: skip
        out = sup.run()
    assert out.merged is not None, out.dead
    m, b = out.merged.metrics, out.merged.bus
    link = b["links"][f"command/{VEHICLE}"]
    injected = sum(b["faults"].values()) if b["faults"] else link["dropped"]
    detected = link["invalid"] + link["stale"]
    return {
        "injected": injected,
        "detected": detected,
        "by_reason": link["invalid_by_reason"] | {"stale": link["stale"]},
        "applied_invalid": applied_while_invalid(out.merged.journals),
        "misses": b["deadline_misses"]["per_vehicle"][str(VEHICLE)],
        "collided": m["collided"],
        "min_gap": min(m["min_gap_m"].values()),
        "hold_ticks": int(out.merged.result.hold[:, VEHICLE - 1].sum()),
        "dead": [d.name for d in out.dead],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--out", default="docs/reliability.md")
    a = ap.parse_args()
    t0 = time.time()
    sections = []
    all_zero = True
    collided = []
    for tname, transport, iface, speed in TRANSPORTS:
        rows = []
        for fname, fault in FAULTS:
            r = run_one(transport, iface, speed, sets_for(fault, a.seconds))
            all_zero &= r["applied_invalid"] == 0
            if r["collided"]:
                collided.append(f"{tname}: {fname}")
            reasons = ", ".join(f"{k} {v}" for k, v in r["by_reason"].items() if v)
            rows.append(f"| {fname} | {r['injected']} | {r['detected']} ({reasons or '-'}) | "
                        f"**{r['applied_invalid']}** | {r['hold_ticks']} | "
                        f"{'yes' if r['collided'] else 'no'} | {r['min_gap']:.3f} |")  # fmt: skip
            print(tname, fname, r, flush=True)
        sections.append(f"## {tname} (speed {speed})\n\n| fault | frames injected | rejected by the "
                        "plant (by reason) | applied while invalid | plant hold ticks | collision "
                        "| min gap (m) |\n| --- | --- | --- | --- | --- | --- | --- |\n"
                        + "\n".join(rows))  # fmt: skip
    text = f"""# Reliability: faults and attacks on a command link

Regenerate with `OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/reliability.py` (this run:
{time.time() - t0:.0f} s, {time.strftime("%Y-%m-%d")}). Each row is one bus run of paper-dos
shortened to {a.seconds:g} s (seed 0, default preset, hold input), with the fault applied by the
proxy to every command for vehicle {VEHICLE} between {WINDOW[0]:g} s and {WINDOW[1]:g} s (about
{(WINDOW[1] - WINDOW[0]) / 0.01:.0f} commands). The DoS schedule of paper-dos is off, except in
the drop row.

- *frames injected*: commands the proxy dropped, delayed, duplicated, held back, corrupted,
  or next to which it sent a replayed, forged or junk frame.
- *rejected by the plant*: frames its E2E check refused: `crc`, `length`, `repeated`,
  `wrong_sequence` (alive counter), and `stale` (a valid command for another tick: late,
  replayed or duplicated). A late or dropped command also shows as hold ticks.
- *applied while invalid*: ticks at which the plant applied a command that differs from the
  one its controller sent for that tick (from the journals). It must be 0.

Every "applied while invalid" cell is {"0" if all_zero else "NOT 0: see the rows in bold"}.
{"No run collided." if not collided else "Runs that collided: " + "; ".join(collided) + "."}

{chr(10).join(chr(10) + s for s in sections)}

## What is not covered yet (issue 5)

E2E protection of the state and status frames (only commands carry a CRC and counter), the E2E
state machine with configurable thresholds, message authentication, process faults with
`--restart`, the soak run, and flooding up to bus saturation (the flood here is bounded to 20
junk frames per command).
"""
    Path(a.out).write_text(text)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
