"""Regenerate docs/security.md: every attack of the security campaign on CAN and zenoh.

OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/security.py [--only KIND,...]
    [--transports can,zenoh] [-o docs/security.md]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from nvsc.campaigns.security import (
    ATTACKS,
    campaign,
    mac_micro_us,
    report,
    rows_from_json,
    rows_to_json,
)
from nvsc_cli.progress import Steps, progress_bar


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=None, help="attack kinds (e.g. forge_state,replay)")
    ap.add_argument("--transports", default="can,zenoh")
    ap.add_argument("-o", "--output", default="docs/security.md")
    ap.add_argument("--rows", default=None, help="also keep the measured rows here (JSON)")
    ap.add_argument("--from-rows", default=None, help="render these rows, measure nothing")
    a = ap.parse_args()
    t0 = time.monotonic()
    only = set(a.only.split(",")) if a.only else None
    rows = []
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, check=False).stdout.strip() or "unknown"  # fmt: skip
    if a.from_rows:
        rows, minutes, commit = rows_from_json(Path(a.from_rows).read_text())
        t0 -= minutes * 60
    else:
        transports = tuple(a.transports.split(","))
        total = len(transports) * sum(only is None or x.kind in only for x in ATTACKS)
        with progress_bar("attacks", "runs") as bar:
            steps = Steps(bar, total)
            for r in campaign(transports, only):
                rows.append(r)
                steps.step(f"{r.transport:6} {r.attack.label:60} sent {r.sent:4} applied "
                           f"{r.applied:22} alerts {r.alerts:4} collided {r.collided}")  # fmt: skip
        if a.rows:
            Path(a.rows).write_text(rows_to_json(rows, (time.monotonic() - t0) / 60, commit))
    Path(a.output).write_text(report(rows, mac_micro_us(), (time.monotonic() - t0) / 60, commit))
    return 0


if __name__ == "__main__":
    sys.exit(main())
