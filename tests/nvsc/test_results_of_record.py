"""The shipped scenarios' results of record: what a change of the numerics (a solver, the
kernel, an order of additions) moves, it moves on purpose. Every shipped scenario's states
and applied inputs at every 500th tick and the last one, against ``tests/golden/runs.json``
to 1e-9 (m, m/s, m/s^2): the tolerance issue 12 asks of the whole-run kernel. The same
runs under glibc's non-FMA libm (``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F``)
moved by at most 7e-15, paper-dos-zim's diverging run not at all (2026-12-25).

Regenerate with ``UPDATE_GOLDEN=1 pytest tests/nvsc/test_results_of_record.py`` only for a
change meant to move results, and say by how much in its commit and docs/sweep.md."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import SCENARIOS, load_scenario

GOLDEN = Path(__file__).parents[1] / "golden" / "runs.json"
EVERY = 500
TOL = 1e-9


def _record(name: str) -> dict[str, list]:
    r = simulate(build_setup(load_scenario(name, (), env={})), internals=False)
    x, u = np.asarray(r.x), np.asarray(r.u_applied)
    ticks = sorted({*range(0, len(x), EVERY), len(x) - 1})
    return {"ticks": ticks, "x": x[ticks].tolist(), "u": u[ticks].tolist()}


def _golden() -> dict[str, dict[str, list]]:
    return json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_a_shipped_scenario_gives_its_results_of_record(name: str) -> None:
    got = _record(name)
    if os.environ.get("UPDATE_GOLDEN"):
        rec = _golden()
        rec[name] = got
        GOLDEN.write_text(json.dumps(dict(sorted(rec.items())), indent=1) + "\n")
    want = _golden()[name]
    assert got["ticks"] == want["ticks"]  # the same length: a diverging run stops as before
    for key in ("x", "u"):
        err = np.abs(np.array(got[key]) - np.array(want[key]))
        assert err.max() <= TOL, (
            f"{name}: {key} moved by {err.max():.3g} (tick index {err.argmax()})"
        )


def test_every_shipped_scenario_has_a_record() -> None:
    assert sorted(_golden()) == sorted(SCENARIOS)
