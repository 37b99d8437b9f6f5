"""Topologies: named graphs, explicit matrices, the spanning-tree rule."""

from __future__ import annotations

import numpy as np
import pytest

from nvsc.errors import TopologyError
from nvsc.topology import TOPOLOGIES, make_topology


def test_lpf_is_fig2():
    t = make_topology("LPF", 5)
    a = t.alpha
    assert a[1].tolist() == [1, 0, 0, 0, 0, 0]
    for i in range(2, 6):
        assert a[i, 0] == 1 and a[i, i - 1] == 1 and a[i].sum() == 2
    assert t.in_degree.tolist() == [1, 2, 2, 2, 2]


@pytest.mark.parametrize("name", sorted(TOPOLOGIES))
def test_every_named_topology_is_rooted_at_the_leader(name):
    for n in (1, 2, 7):
        t = make_topology(name, n)
        assert t.unreached() == []
        assert np.all(t.alpha[0] == 0)


def test_pf_bd_tpf_structure():
    assert make_topology("PF", 3).neighbours(3) == [2]
    assert make_topology("BD", 3).neighbours(2) == [1, 3]
    assert make_topology("TPF", 3).neighbours(3) == [1, 2]
    assert make_topology("TPF", 3).neighbours(1) == [0]


def test_explicit_matrix_without_spanning_tree_is_an_error():
    m = [[0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]]
    with pytest.raises(
        TopologyError, match=r"no spanning tree rooted at the leader: vehicle\(s\) 2, 3"
    ):
        make_topology("explicit", 3, m)


def test_explicit_matrix_checks():
    ok = make_topology("explicit", 2, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert ok.in_degree.tolist() == [1, 1]
    with pytest.raises(TopologyError, match="3x3"):
        make_topology("explicit", 2, [[0, 0], [1, 0]])
    with pytest.raises(TopologyError, match="leader"):
        make_topology("explicit", 1, [[0, 1], [1, 0]])
    with pytest.raises(TopologyError, match="self-loop"):
        make_topology("explicit", 1, [[0, 0], [1, 1]])
    with pytest.raises(TopologyError, match="unknown topology"):
        make_topology("STAR", 3)
