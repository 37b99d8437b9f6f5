"""Shared fixtures. Tests mirror the packages: tests/<package>/test_<module>.py."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from functools import cache
from pathlib import Path

import pytest

from nvsc.metrics import History, compute_metrics
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario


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
    # The log tools are under test, not real time (python-can's virtual bus misses deadlines
    # with every node a thread of one process: issue of the single scheduler). At speed 0.5
    # a CI machine missed 59 % and the platoon ran away (exit 4); 0.25 keeps it healthy.
    r = CliRunner().invoke(
        cli, ["run", "paper-dos", "--can-interface", "virtual", "--speed", "0.25",
              "--set", "scenario.duration_s=3", "--set", "metrics.window_s=[1,3]",
              "--allow-overrun", "-o", str(p)],
        env={"NVSC_SEED": None}, catch_exceptions=False,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    return p
