"""Directed communication graphs of the platoon (SPEC 3, paper Section 2.1).

Node 0 is the leader, nodes 1..N the followers; ``alpha[i, j] = 1`` when ``i`` receives
from ``j``. The leader receives from nobody (row 0 is zero). A usable graph contains a
spanning tree rooted at the leader.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nvsc.errors import TopologyError
from nvsc.registry import Registry

#: Named topology builders ``n_followers -> adjacency``; the docstring describes the graph.
TOPOLOGIES: Registry[Callable[[int], NDArray[np.float64]]] = Registry("topology")


@TOPOLOGIES.register("LPF")
def _lpf(n: int) -> NDArray[np.float64]:
    """Leader-predecessor following: i hears the leader and i-1."""
    a = np.zeros((n + 1, n + 1))
    for i in range(1, n + 1):
        a[i, 0] = 1.0
        if i >= 2:
            a[i, i - 1] = 1.0
    return a


@TOPOLOGIES.register("PF")
def _pf(n: int) -> NDArray[np.float64]:
    """Predecessor following: i hears i-1 (vehicle 1 hears the leader)."""
    a = np.zeros((n + 1, n + 1))
    for i in range(1, n + 1):
        a[i, i - 1] = 1.0
    return a


@TOPOLOGIES.register("BD")
def _bd(n: int) -> NDArray[np.float64]:
    """Bidirectional: i hears i-1 and i+1."""
    a = _pf(n)
    for i in range(1, n):
        a[i, i + 1] = 1.0
    return a


@TOPOLOGIES.register("BDL")
def _bdl(n: int) -> NDArray[np.float64]:
    """Bidirectional-leader: i hears the leader, i-1 and i+1."""
    a = _bd(n)
    a[1:, 0] = 1.0
    return a


@TOPOLOGIES.register("TPF")
def _tpf(n: int) -> NDArray[np.float64]:
    """Two-predecessor following: i hears i-1 and i-2."""
    a = _pf(n)
    for i in range(2, n + 1):
        a[i, i - 2] = 1.0
    return a


@TOPOLOGIES.register("TPLF")
def _tplf(n: int) -> NDArray[np.float64]:
    """Two-predecessor-leader following: i hears the leader, i-1, i-2."""
    a = _tpf(n)
    a[1:, 0] = 1.0
    return a


@dataclass(frozen=True)
class Topology:
    """A validated communication graph.

    Attributes
    ----------
    name
        Registered name, or ``"explicit"``.
    alpha
        Adjacency matrix, shape ``(N+1, N+1)``, entries >= 0, row 0 and diagonal zero.
    """

    name: str
    alpha: NDArray[np.float64]

    def __post_init__(self) -> None:
        a = self.alpha
        n1 = a.shape[0]
        if a.ndim != 2 or a.shape != (n1, n1) or n1 < 2:
            raise TopologyError(f"adjacency must be square of size N+1 >= 2, got shape {a.shape}")
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise TopologyError("adjacency entries must be finite and >= 0")
        if np.any(a[0] != 0):
            raise TopologyError("the leader (row 0) must not receive from anybody")
        if np.any(np.diag(a) != 0):
            i = int(np.flatnonzero(np.diag(a))[0])
            raise TopologyError(f"vehicle {i} has a self-loop (alpha[{i},{i}] != 0)")
        unreached = self.unreached()
        if unreached:
            raise TopologyError(
                f"graph {self.name!r} has no spanning tree rooted at the leader: "
                f"vehicle(s) {', '.join(map(str, unreached))} cannot be reached from node 0"
            )
        a.flags.writeable = False

    @property
    def n(self) -> int:
        """Number of followers."""
        return self.alpha.shape[0] - 1

    @property
    def in_degree(self) -> NDArray[np.float64]:
        """``s_i = sum_j alpha_ij`` for followers 1..N, shape ``(N,)``."""
        return self.alpha[1:].sum(axis=1)

    def neighbours(self, i: int) -> list[int]:
        """Nodes that follower ``i`` (1-based) receives from."""
        return [int(j) for j in np.flatnonzero(self.alpha[i])]

    def unreached(self) -> list[int]:
        """Followers not reachable from the leader along directed edges ``j -> i``."""
        n1 = self.alpha.shape[0]
        seen = np.zeros(n1, bool)
        seen[0] = True
        frontier = [0]
        while frontier:
            j = frontier.pop()
            for i in np.flatnonzero(self.alpha[:, j] > 0):
                if not seen[i]:
                    seen[i] = True
                    frontier.append(int(i))
        return [int(i) for i in np.flatnonzero(~seen)]


def make_topology(
    kind: str, n_followers: int, matrix: Sequence[Sequence[float]] | None = None
) -> Topology:
    """Build a topology by name (``LPF``, ``PF``, ...) or from an explicit matrix."""
    if kind == "explicit":
        if matrix is None:
            raise TopologyError("topology 'explicit' needs a matrix")
        try:
            a = np.array(matrix, dtype=np.float64)
        except ValueError as exc:  # ragged rows
            raise TopologyError("explicit adjacency: rows of different lengths") from exc
        if a.shape != (n_followers + 1, n_followers + 1):
            raise TopologyError(
                f"explicit adjacency must be {n_followers + 1}x{n_followers + 1} "
                f"(leader + {n_followers} followers), got shape {a.shape}"
            )
        return Topology("explicit", a)
    try:
        builder = TOPOLOGIES[kind]
    except KeyError as exc:
        raise TopologyError(
            f"unknown topology {kind!r}; known: {', '.join(sorted(TOPOLOGIES))}, explicit"
        ) from exc
    return Topology(kind, builder(n_followers))
