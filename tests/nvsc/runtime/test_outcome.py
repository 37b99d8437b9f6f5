"""RunOutcome.exit_status: the exit status of ``nvsc run``, first reason first (no run)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from nvsc.errors import EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_NODE_DIED, EXIT_OVERRUN
from nvsc.runtime.supervisor import DeadNode, RunOutcome, StopRecord


def outcome(held: bool = True, diverged: bool = False, **kw: Any) -> RunOutcome:
    merged = SimpleNamespace(
        bus={"real_time": {"held": held, "why": None if held else "misses"}},
        metrics={"diverged": {"vehicle": 1, "t_s": 1.0, "reason": "a"} if diverged else None},
    )
    return RunOutcome(merged, kw.pop("dead", []), kw.pop("interrupted", False), 1.0, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("out", "status", "allowed"),
    [
        (outcome(), 0, 0),
        (outcome(held=False), EXIT_OVERRUN, 0),
        (outcome(diverged=True), EXIT_DIVERGED, EXIT_DIVERGED),
        # An overloaded run's runaway: the overrun is what it says (unless allowed).
        (outcome(held=False, diverged=True), EXIT_OVERRUN, EXIT_DIVERGED),
        (outcome(stopped_by=StopRecord("plant-2", 3.0)), EXIT_DIVERGED, EXIT_DIVERGED),
        (outcome(held=False, dead=[DeadNode("proxy", -9, [])]), EXIT_NODE_DIED, EXIT_NODE_DIED),
        (outcome(journal_errors=["logger: cut short"]), EXIT_NODE_DIED, EXIT_NODE_DIED),
        (
            outcome(held=False, interrupted=True, dead=[DeadNode("proxy", -9, [])]),
            EXIT_INTERRUPTED,
            EXIT_INTERRUPTED,
        ),
    ],
)
def test_the_first_reason_decides(out: RunOutcome, status: int, allowed: int) -> None:
    assert out.exit_status() == status
    assert out.exit_status(allow_overrun=True) == allowed
