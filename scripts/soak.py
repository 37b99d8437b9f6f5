"""A bounded soak of the bus runtime: ``nvsc campaign soak`` (nvsc/campaigns/soak.py).

OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/soak.py --minutes 10 --transport can
"""

import sys

from nvsc_cli.main import cli

if __name__ == "__main__":
    cli(["campaign", "soak", *sys.argv[1:]], prog_name="nvsc campaign")
