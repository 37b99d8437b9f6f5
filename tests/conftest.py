"""Shared fixtures. Tests mirror the packages: tests/<package>/test_<module>.py."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from functools import cache
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from nvsc.metrics import History, compute_metrics
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario

# Hypothesis's per-example deadline is a wall-clock bound: on a shared two-core machine a
# parser example once took 365 ms against its 200 ms. Tests assert contracts, not clocks.
settings.register_profile("nvsc", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("nvsc")

#: Modules whose tests run nodes against the wall clock: they run one at a time (`make test`
#: runs them after the rest, which runs on every core).
_BUS_DIRS = ("tests/nvsc/runtime/",)
_BUS_MODULES = ("tests/nvsc_cli/test_run_cli.py", "tests/nvsc/test_soak.py")
#: Modules of those directories that run no node (files, merges, signals): with the rest.
_NOT_BUS = tuple(f"tests/nvsc/runtime/test_{m}.py" for m in ("journal", "merge", "placement",
                                                            "signals", "outcome"))  # fmt: skip


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark ``bus`` every test that runs nodes in real time and checks what they did in it:
    ``pytest -m "not bus" -n 2`` may run the rest in parallel, these not. The log tools'
    tests read the ``bus_log`` fixture's log, made slowly enough to be made under load, and
    check the tools, not the run: they run with the rest."""
    for item in items:
        rel = Path(str(item.path)).relative_to(config.rootpath).as_posix()
        if (rel.startswith(_BUS_DIRS) and rel not in _NOT_BUS) or rel in _BUS_MODULES:
            item.add_marker(pytest.mark.bus)


@cache
def run_metrics(name: str, seed: int = 0, sets: tuple[str, ...] = ()) -> dict:
    """Metrics of one simulated scenario (cached across tests)."""
    setup = build_setup(load_scenario(name, sets, seed, env={}))
    res = simulate(setup)
    return compute_metrics(setup, History.of(res), res.wall_s)


@pytest.fixture
def metrics_of():
    return run_metrics


@pytest.fixture(scope="session")
def bus_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The log of a short bus run (python-can's virtual bus), for the log tools' tests."""
    from click.testing import CliRunner

    from nvsc_cli.main import cli

    p = tmp_path_factory.mktemp("bus") / "bus.mcap"
    # The log tools are under test, not real time. python-can's virtual bus, its nodes on one
    # scheduler thread, keeps up at speed 0.5 on an idle machine (docs/performance.md); this
    # log is made while other tests load both cores (pytest-xdist), so at 0.25. With a
    # thread per node a CI machine once missed 59 % at 0.5 and the platoon ran away (exit 4).
    r = CliRunner().invoke(
        cli, ["run", "paper-dos", "--can-interface", "virtual", "--speed", "0.25",
              "--set", "scenario.duration_s=3", "--set", "metrics.window_s=[1,3]",
              "--allow-overrun", "-o", str(p)],
        env={"NVSC_SEED": None}, catch_exceptions=False,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    return p


@pytest.fixture(scope="session")
def jam_duty_rows() -> list[dict]:
    """Made-up rows of the jam-duty map (no run): zero input unsafe from 1 s jams (seed 0
    collides, seed 1 diverges, seed 2 is safe); Assumption 1 fails above a duty of 0.5."""
    from nvsc.campaigns.maps import MAPS

    rows = []
    for i, p in enumerate(MAPS["jam-duty"].sweep().points()):
        v = dict(p.values)
        bad = v["@jam_s"] >= 1.0 and v["plant.timeout_action"] == "zero"
        rows.append({"run": i, "scenario": p.scenario, "seed": p.seed, **v, "error": None,
                     "collided": bad and p.seed == 0, "diverged": bad and p.seed == 1,
                     "min_gap_m.1": -1.0 if bad else 6.0, "min_gap_m.2": 6.5,
                     "dos.0.assumption1_holds": v["@duty"] <= 0.5,
                     "dos.0.assumption2_holds": True, "dos.0.lemma1_bound_s": 0.239})  # fmt: skip
    return rows
