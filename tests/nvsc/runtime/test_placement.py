"""Placements: every node of a run in exactly one process, for every placement."""

from __future__ import annotations

import os

import pytest

from nvsc.runtime.placement import PLACEMENTS, node_names
from nvsc.setup import build_setup
from scenarios import load_scenario


@pytest.mark.parametrize("name", list(PLACEMENTS))
@pytest.mark.parametrize("followers", [1, 5, 33])
def test_every_node_is_placed_exactly_once(name: str, followers: int) -> None:
    sets = [f"platoon.n_followers={followers}", "platoon.initial_position_error_m=[]",
            "platoon.initial_velocity_error_mps=[]"]  # fmt: skip
    setup = build_setup(load_scenario("paper-nodos", sets, env={}))
    groups = PLACEMENTS[name](setup)
    placed = [n for g in groups for n in g]
    assert sorted(placed) == sorted(node_names(setup))
    assert all(groups)


def test_what_each_placement_puts_together() -> None:
    setup = build_setup(load_scenario("paper-nodos", env={}))
    n = setup.n
    assert len(PLACEMENTS["node"](setup)) == 2 * n + 3
    vehicle = PLACEMENTS["vehicle"](setup)
    assert [("plant", 3), ("controller", 3)] in vehicle and len(vehicle) == n + 3
    side = PLACEMENTS["side"](setup)
    assert [("controller", i) for i in range(1, n + 1)] in side and len(side) == 4
    assert len(PLACEMENTS["single"](setup)) == 1
    cores = PLACEMENTS["cores"](setup)
    c = min(n, os.cpu_count() or 1)
    assert len(cores) == 2 * c + 2 and cores[0][0] == ("leader", 0)
    # Consecutive vehicles per host, each side split alike.
    plants = [[i for r, i in g if r == "plant"] for g in cores[:c]]
    assert [i for g in plants for i in g] == list(range(1, n + 1))
    assert all(g == list(range(g[0], g[-1] + 1)) for g in plants)
