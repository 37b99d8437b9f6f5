"""What the whole-run kernel would cost with its transcendental functions free (printed).

The real-time targets of the simulation (paper-dos RTF >= 1000, 1000 followers RTF >= 5)
ask whether anything but different numerics could reach them. This benchmark copies the
sources to a temporary tree three times: as they are, with every ``tanh`` (nvsc.libm) of the
controller (``controllers/nvsc.py``) replaced by a cheap rational stand-in, and with the
disturbance's ``np.sin`` (``plants/disturbance.py``) replaced too. It times the kernel on
each copy in fresh processes, turn about (each copy compiles once, about 20 s, into a cache
of its own), and prints the medians. The stand-ins change every number a run produces; the
figures only say how much of the loop's time those calls are, and so the fastest the loop
could be if everything else stayed as it is.

Usage: python benchmarks/bench_kernel_floor.py [--rounds 3] [--repeats 5] [--followers 5]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
PACKAGES = ("controllers", "nvsc", "plants", "scenarios", "transport", "nvsc_cli")

#: Bounded stand-ins, inlined by numba: the loop keeps its shape, the calls cost a few flops.
FAKE_TANH = '\n@_nb_floor.njit(inline="always")\ndef _ft(x):\n    return x / (1.0 + abs(x))\n'
FAKE_SIN = '\n@_nb_floor.njit(inline="always")\ndef _fs(x):\n    return x * 1e-30\n'

_TIMER = """
import os, statistics, sys
os.environ["OPENBLAS_NUM_THREADS"] = "1"
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario
n, reps = int(sys.argv[1]), int(sys.argv[2])
sets = [] if n == 5 else [f"platoon.n_followers={n}", "topology.kind=PF",
        "platoon.initial_position_error_m=[]", "platoon.initial_velocity_error_mps=[]"]
s = build_setup(load_scenario("paper-dos", sets, env={}))
r = simulate(s, internals=False, histories=False)  # compiled and warm
walls = [simulate(s, internals=False, histories=False).wall_s for _ in range(reps)]
print(statistics.median(walls), s.n_ticks * s.period_ns / 1e9, len(r.t_ns), r.kernel)
"""


def patch(path: Path, name: str, fake: str, calls: str) -> None:
    """Replace ``calls`` (a regex of the call to stand in for) in ``path`` by ``name``."""
    text = path.read_text()
    text, count = re.subn(calls, f"{name}(", text)
    if count == 0:
        raise SystemExit(f"{path}: nothing to replace ({calls})")
    at = text.index("\n@")  # before the first decorated function, after the imports
    text = text[:at] + "\nimport numba as _nb_floor\n" + fake + text[at:]
    path.write_text(text)


def copy_tree(dst: Path, tanh: bool, sin: bool) -> Path:
    """The packages copied to ``dst`` (no compiled caches), with the stand-ins asked for."""
    ignore = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc")
    for p in PACKAGES:
        shutil.copytree(HERE / p, dst / p, ignore=ignore)
    if tanh:
        patch(dst / "controllers" / "nvsc.py", "_ft", FAKE_TANH, r"(?<![\w.])tanh\(")
    if sin:
        patch(dst / "plants" / "disturbance.py", "_fs", FAKE_SIN, r"np\.sin\((?=n?omega)")
    return dst


def time_in(tree: Path, n: int, reps: int) -> tuple[float, float, int]:
    """Median loop seconds, simulated seconds and ticks run of ``reps`` runs in ``tree``."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}  # a cache per copy
    env.update(PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _TIMER, str(n), str(reps)], cwd=tree, env=env,
                         check=True, capture_output=True, text=True).stdout.split()  # fmt: skip
    if out[3] != "True":
        raise SystemExit(f"{tree}: the run did not go through the whole-run kernel")
    return float(out[0]), float(out[1]), int(out[2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--followers", type=int, default=5)
    a = ap.parse_args()
    variants = {"as shipped": (False, False), "tanh free": (True, False),
                "tanh and sin free": (True, True)}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="nvsc-floor-") as tmp:
        trees = {k: copy_tree(Path(tmp) / f"v{j}", *v) for j, (k, v) in enumerate(variants.items())}
        for tree in trees.values():  # compile each copy once, outside the timing
            time_in(tree, a.followers, 1)
        walls: dict[str, list[float]] = {k: [] for k in trees}
        sim_s, ticks = 0.0, {}
        for _ in range(a.rounds):
            for k, tree in trees.items():
                w, sim_s, ran = time_in(tree, a.followers, a.repeats)
                walls[k].append(w)
                ticks[k] = ran
    print(f"paper-dos, {a.followers} followers, {sim_s:.0f} s; medians of {a.rounds} rounds "
          f"of {a.repeats} runs, the copies turn about")  # fmt: skip
    base = statistics.median(walls["as shipped"])
    for k, w in walls.items():
        m = statistics.median(w)
        note = "" if ticks[k] == ticks["as shipped"] else f"  (ran {ticks[k]} ticks: stopped)"
        print(f"  {k:18} loop {m:.4f} s (fastest round {min(w):.4f})  RTF {sim_s / m:7.1f}  "
              f"{m / base:5.2f} of shipped (fastest rounds: "
              f"{min(w) / min(walls['as shipped']):.2f}){note}")  # fmt: skip


if __name__ == "__main__":
    main()
