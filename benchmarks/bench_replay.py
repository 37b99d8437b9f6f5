"""``nvsc log replay`` timing: how late each frame goes against its deadline (printed).

Replays a simulation log of paper-dos (10 s, built once in a temporary directory) onto
python-can's virtual bus at several rates, and prints each replay's timing error (send time
minus the frame's deadline, us: p50, p99, max). The tests check only that no frame goes early
and that a replay takes at least the log's span over its rate; this is where the accuracy is
measured.

Usage: python benchmarks/bench_replay.py [--seconds 10] [--rates 1,4]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from click.testing import CliRunner

from nvsc.logtools import replay_frames
from nvsc.replay import replay
from nvsc_cli.main import cli
from transport.base import open_transport


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rates", default="1,4")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="nvsc-bench-replay-") as tmp:
        log = Path(tmp) / "sim.mcap"
        r = CliRunner().invoke(cli, ["simulate", "paper-dos", "--set",
                                     f"scenario.duration_s={a.seconds}", "--set",
                                     f"metrics.window_s=[{a.seconds / 2},{a.seconds}]", "-o",
                                     str(log)])  # fmt: skip
        if r.exit_code != 0:
            raise SystemExit(r.output)
        print(f"paper-dos simulation log, {a.seconds} s; replay onto python-can virtual")
        print(f"{'rate':>5} {'frames':>7} {'wall s':>7} {'p50 us':>8} {'p99 us':>8} {'max us':>8}")
        for rate in (float(x) for x in a.rates.split(",")):
            port = open_transport("can", interface="virtual", channel="bench-replay")
            try:
                rep = replay(port, lambda: replay_frames(log), rate=rate)
            finally:
                port.close()
            e = rep.error_us
            print(f"{rate:>5g} {rep.frames:>7} {rep.wall_s:>7.2f} {e['p50']!s:>8} "
                  f"{e['p99']!s:>8} {e['max']!s:>8}")  # fmt: skip


if __name__ == "__main__":
    main()
