"""Regenerate docs/reliability.md: ``nvsc campaign faults`` (nvsc/campaigns/faults.py).

OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/reliability.py [--seconds 6] [--only kills]
"""

import sys

from nvsc_cli.main import cli

if __name__ == "__main__":
    cli(["campaign", "faults", *sys.argv[1:]], prog_name="nvsc campaign")
