"""nvsc/campaigns/soak.py (``nvsc campaign soak``): the scenario it builds, its trend fits,
and a shortened soak run through the command line (15 s of
paper-dos over udp_multicast, one process per node, every fault mode).

Nothing here is timed: on a loaded two-core machine a run may miss deadlines or even
collide, so the run's checks are on what the soak must guarantee whatever the load (it
completes, no node dies, descriptors constant, memory bounded, misses reported).
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from nvsc.campaigns import soak
from nvsc.errors import ConfigError
from nvsc_cli.main import cli

needs_proc = pytest.mark.skipif(
    not os.path.isdir(f"/proc/{os.getpid()}/fd"), reason="samples nodes through Linux /proc"
)
#: A generous bound on any node's RSS growth over the short run (KiB).
RSS_GROWTH_MAX_KIB = 32 * 1024


def test_fault_entries_cover_every_mode_and_every_follower() -> None:
    for n in (1, 3, 5, 9):
        e = soak.fault_entries(n)
        assert {f["mode"] for f in e} == {m for m, _ in soak.MODES}
        assert {f["vehicle"] for f in e} == set(range(1, n + 1))
        assert all(f["schedule"] == "random" and f["link"] == "command" for f in e)


def test_the_scenario_has_the_papers_dos_and_a_fault_on_every_command_link() -> None:
    ss = soak.build_soak_scenario(0.5, seed=3)
    s = ss.setup
    assert s.scenario.scenario.seed == 3
    assert s.n_ticks * s.period_ns == 30 * 10**9
    assert [(lk.vehicle, lk.link) for lk in s.links] == [(1, "command")]
    cmd = {(f.vehicle, f.mode) for f in s.faults if f.cfg.link == "command"}
    assert {v for v, _ in cmd} == set(range(1, s.n + 1))
    assert {m for _, m in cmd} == {m for m, _ in soak.MODES}
    assert ss.state_faults == any(f.cfg.link == "state" for f in s.faults)


def test_a_loader_refusing_state_links_leaves_the_command_faults(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = soak.load_scenario

    def strict(name: str, sets: list[str], *a: Any, **kw: Any) -> Any:
        if any('link="state"' in s for s in sets):
            i = len(soak.fault_entries(5))
            raise ConfigError("--set", f"faults.{i}.link", "faults apply to command links")
        return real(name, sets, *a, **kw)

    monkeypatch.setattr(soak, "load_scenario", strict)
    ss = soak.build_soak_scenario(0.5)
    assert not ss.state_faults and "faults." in ss.state_refused
    assert all(f.cfg.link == "command" for f in ss.setup.faults)


def test_trend_fits() -> None:
    t = np.linspace(0.0, 10.0, 50)
    fit = soak.fit_trend(t, 3.0 * t + 1.0)
    assert fit["slope"] == pytest.approx(3.0) and fit["growth"] == pytest.approx(30.0)
    assert soak.fit_trend(t, np.full_like(t, 5.0))["ci95"] == [0.0, 0.0]
    assert soak.fit_trend(t[:2], t[:2])["slope"] is None
    lo, hi = soak.fit_trend(t, (-1.0) ** np.arange(t.size))["ci95"]
    assert lo < 0.0 < hi


MINUTES = 0.25
TICKS = round(MINUTES * 60 / 0.01)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    # Real time: this run checks what must hold under any load, and is over sooner.
    path = tmp_path_factory.mktemp("soak") / "report.json"
    r = CliRunner().invoke(cli, ["campaign", "soak", "--minutes", str(MINUTES), "--speed", "1",
                                 "--report", str(path), "--json"])  # fmt: skip
    assert r.exit_code in (0, 1), r.output  # 1: a verdict is not "pass" (the checks say which)
    printed = json.loads(r.stdout)
    full = json.loads(path.read_text())
    assert printed == {k: v for k, v in full.items() if k != "samples"}
    assert (r.exit_code == 0) == (full["verdict"] == "pass")
    return full


def _nodes(report: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in report["nodes"].items() if k != "supervisor"}


def _require_completed(report: dict[str, Any]) -> None:
    """Skip a check that needs the whole soak when an overloaded run was stopped early."""
    if not report["completed"]:
        # Only a runaway stops a run early, and only one that did not hold real time may run
        # away here (a CI machine once missed 30 % of the deadlines in this short soak).
        assert report["diverged"] is not None and report["stopped_by"] is not None, report
        assert not report["real_time"]["held"], report["real_time"]
        pytest.skip(f"the overloaded run ran away and was stopped: {report['diverged']}")


@needs_proc
def test_the_short_soak_completes_with_every_node_alive(report: dict[str, Any]) -> None:
    assert report["dead"] == []
    _require_completed(report)
    assert report["ticks_logged"] == TICKS
    want = {"leader", "proxy", "logger"} | {f"{r}-{i}" for r in ("plant", "controller")
                                            for i in range(1, 6)}  # fmt: skip
    assert set(_nodes(report)) == want
    assert len(report["samples"]["t_s"]) >= 5


@needs_proc
def test_every_nodes_file_descriptors_are_constant_after_the_warm_up(
    report: dict[str, Any],
) -> None:
    _require_completed(report)
    for name, e in _nodes(report).items():
        fds = e["fds"]
        assert fds["samples_missing"] == 0, name
        assert fds["verdict"] == "no growth" and fds["start"] == fds["end"], (name, fds)


@needs_proc
def test_no_nodes_memory_grows_beyond_a_generous_bound(report: dict[str, Any]) -> None:
    _require_completed(report)
    for name, e in _nodes(report).items():
        rss = e["rss_kib"]
        assert rss["start"] > 0, name
        assert rss["max"] - rss["start"] < RSS_GROWTH_MAX_KIB, (name, rss)
        assert rss["growth"] is not None and rss["growth"] < RSS_GROWTH_MAX_KIB, (name, rss)


@needs_proc
def test_misses_are_reported_as_numbers(report: dict[str, Any]) -> None:
    _require_completed(report)
    ms = report["misses"]
    assert isinstance(ms["count"], int) and 0 <= ms["count"] <= ms["count_all"]
    assert 0 < ms["eligible_commands"] <= TICKS * 5
    assert set(ms["per_vehicle"]) == {str(v) for v in range(1, 6)}
    assert sum(ms["per_vehicle"].values()) == ms["count"]
    assert len(ms["per_min_bins"]) >= (10 if report["completed"] else 1)
    assert all(math.isfinite(x) and x >= 0 for x in ms["per_min_bins"])
    assert all(math.isfinite(x) for x in (ms["slope"], ms["stderr"], *ms["ci95"]))
    assert ms["verdict"] in ("no growth", "grows")


@needs_proc
def test_the_report_prints_and_serialises(report: dict[str, Any]) -> None:
    assert soak.to_markdown(report, "## Soak").startswith("## Soak\n")
    text = soak.to_markdown(report)
    assert text.startswith("### CAN udp_multicast") and "\n## " not in text
    for name in report["nodes"]:
        assert f"| {name} |" in text
    assert json.loads(json.dumps(report))["verdict"] in ("pass", "fail")
    assert set(report["vehicles"]) == {str(v) for v in range(1, 6)}
