"""``--speed auto``: probes fastest first, takes the first that holds real time."""

from __future__ import annotations

from types import SimpleNamespace

from nvsc.runtime.autospeed import SPEEDS, choose_speed, probe_sets
from nvsc.runtime.supervisor import DeadNode


def _outcome(held: bool, dead: bool = False) -> SimpleNamespace:
    rt = {"held": held, "why": None if held else "deadline misses 2.000 % ..."}
    return SimpleNamespace(interrupted=False, dead=[DeadNode("plant-1", -9, [])] if dead else [],
                           merged=SimpleNamespace(bus={"real_time": rt}))  # fmt: skip


def test_the_first_speed_that_holds_is_chosen() -> None:
    tried = []

    def run_at(sp: float) -> SimpleNamespace:
        tried.append(sp)
        return _outcome(sp <= 0.25)

    chosen, probes = choose_speed(run_at)
    assert chosen == 0.25 and tried == [1.0, 0.5, 0.25]
    assert [(p.speed, p.held) for p in probes] == [(1.0, False), (0.5, False), (0.25, True)]
    assert probes[0].why == "deadline misses 2.000 % ..." and probes[-1].why is None


def test_none_holds_or_a_node_dies() -> None:
    chosen, probes = choose_speed(lambda sp: _outcome(False, dead=sp == 0.5))
    assert chosen is None and [p.speed for p in probes] == list(SPEEDS)
    assert probes[1].why == "a node died: plant-1"


def test_a_probe_is_the_run_shortened_without_its_kills() -> None:
    assert probe_sets(40.0) == ("scenario.duration_s=3", "metrics.window_s=[1.5,3]", "kills=[]")
    assert probe_sets(1.0)[0] == "scenario.duration_s=1"
