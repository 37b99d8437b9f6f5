"""``--placement``: which nodes of a bus run share a process.

Each placement returns the run's nodes in groups; a group of one is a node process
(``nvsc node ROLE``), a larger one a host process (``nvsc node host``) that runs its nodes
on one scheduler thread (:mod:`nvsc.runtime.sched`), each with its own endpoints, E2E state,
deadline monitor and journal (udp_multicast endpoints of one process on one channel share its
socket, :class:`transport.can_bus.CanTransport`). (Light on imports: the CLI builds its choice
list from here.)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TYPE_CHECKING

from nvsc.registry import Registry

if TYPE_CHECKING:
    from nvsc.setup import RunSetup


def node_names(setup: RunSetup) -> list[tuple[str, int]]:
    """Every node of a run: ``(role, index)``."""
    n = setup.n
    return (
        [("leader", 0)]
        + [("plant", i) for i in range(1, n + 1)]
        + [("controller", i) for i in range(1, n + 1)]
        + [("proxy", 0), ("logger", 0)]
    )


#: Placements by name.
PLACEMENTS: Registry[Callable[[RunSetup], list[list[tuple[str, int]]]]] = Registry("placement")


@PLACEMENTS.register("node")
def _per_node(setup: RunSetup) -> list[list[tuple[str, int]]]:
    """Each node its own process."""
    return [[n] for n in node_names(setup)]


@PLACEMENTS.register("vehicle")
def _per_vehicle(setup: RunSetup) -> list[list[tuple[str, int]]]:
    """The plant and controller of each vehicle in one process.

    As an ECU and its car; the leader, the DoS proxy and the logger in their own."""
    groups: list[list[tuple[str, int]]] = [[("leader", 0)]]
    groups += [[("plant", i), ("controller", i)] for i in range(1, setup.n + 1)]
    return [*groups, [("proxy", 0)], [("logger", 0)]]


@PLACEMENTS.register("side")
def _per_side(setup: RunSetup) -> list[list[tuple[str, int]]]:
    """A process per side of the DoS proxy (leader and plants, controllers).

    The proxy and the logger in their own."""
    n = setup.n
    return [[("leader", 0), *(("plant", i) for i in range(1, n + 1))],
            [("controller", i) for i in range(1, n + 1)], [("proxy", 0)], [("logger", 0)]]  # fmt: skip


@PLACEMENTS.register("cores")
def _per_core(setup: RunSetup) -> list[list[tuple[str, int]]]:
    """As side, with each side split over one process per core.

    In runs of consecutive vehicles, the leader with the first plants: no vehicle waits for
    a whole side's round of one thread. The proxy and the logger in their own."""
    n = setup.n
    k = max(1, min(n, os.cpu_count() or 1))
    runs = [range(1 + j * n // k, 1 + (j + 1) * n // k) for j in range(k)]
    plants = [[("plant", i) for i in r] for r in runs]
    plants[0].insert(0, ("leader", 0))
    ctrls = [[("controller", i) for i in r] for r in runs]
    return [*plants, *ctrls, [("proxy", 0)], [("logger", 0)]]


@PLACEMENTS.register("single")
def _single(setup: RunSetup) -> list[list[tuple[str, int]]]:
    """Every node in one process."""
    return [node_names(setup)]


def restart_refusal(placement: str, setup: RunSetup) -> str | None:
    """Why ``--restart`` cannot run in ``placement``, or ``None`` where it can.

    A restart replaces the controllers of a process that died (a kill kills the process with
    every node it hosts) by a warm standby that runs the same controllers from the next tick.
    It cannot bring back a plant, the leader, the proxy or the logger: their state (a
    vehicle's motion, the run's records) died with them. So it runs where every process
    that hosts a controller hosts only controllers."""
    for group in PLACEMENTS[placement](setup):
        roles = {role for role, _ in group}
        if "controller" in roles and roles != {"controller"}:
            others = ", ".join(sorted(roles - {"controller"}))
            return (f"--restart replaces the controllers of a process that died, but with "
                    f"--placement {placement} a controller's process also runs the {others} "
                    "nodes, which no restart brings back: use --placement node, side or cores")  # fmt: skip
    return None


def summaries() -> dict[str, str]:
    """Each placement's one line (its docstring's first), for the CLI's help."""
    return {name: (f.__doc__ or "").strip().splitlines()[0].rstrip(".")
            for name, f in PLACEMENTS.items()}  # fmt: skip


def resolve(placement: str, setup: RunSetup, restart: bool, virtual: bool) -> str:
    """``auto``: ``side`` (it held real time best, docs/performance.md), or ``node`` when
    process faults (``[[kills]]``, ``--restart``) need a process per node; ``single`` on
    python-can's virtual bus (every node in the supervisor's process)."""
    if virtual:
        return "single"
    if placement != "auto":
        return placement
    return "node" if (setup.kills or restart) else "side"
