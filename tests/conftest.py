"""Shared fixtures. Tests mirror the packages: tests/<package>/test_<module>.py."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from functools import cache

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
