"""The Foxglove layout in docs/ names only channels and fields that nvsc logs have, and every
channel it shows is one Foxglove's parser reads (nvsc.foxglove has its rules)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from click.testing import CliRunner

from nvsc.foxglove import schema_problems
from nvsc.logcheck import check_log
from nvsc.mcaplog import iter_messages, read_summary
from nvsc_cli.main import cli

LAYOUT = Path(__file__).parents[2] / "docs" / "foxglove-layout.json"


def test_every_layout_path_resolves_in_a_simulation_log(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    r = CliRunner().invoke(cli, ["simulate", "paper-dos", "--set", "scenario.duration_s=1",
                                 "--set", "metrics.window_s=[0.5,1]", "-o", str(log)])  # fmt: skip
    assert r.exit_code == 0, r.output
    first: dict[str, dict] = {}
    for m in iter_messages(log):
        first.setdefault(m.topic, m.data)
    layout = json.loads(LAYOUT.read_text())
    paths = []
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot!"):
            paths += [p["value"] for p in cfg["paths"]]
        elif cfg.get("topicPath") != "/run/bus":  # only bus runs have /run/bus
            assert cfg["topicPath"] in first, cfg["topicPath"]
    assert len(paths) >= 20
    for p in paths:
        topic, field = p.split(".", 1)
        assert topic in first, p
        m = re.fullmatch(r"(\w+)(?:\[(\d)\])?", field)
        assert m is not None, p
        value = first[topic][m.group(1)]
        if m.group(2) is not None:
            assert isinstance(value, list) and int(m.group(2)) < len(value), p
    # Every panel the layout tree names is configured.
    names = re.findall(r'"((?:Plot|RawMessages)![a-z]+)"', json.dumps(layout["layout"]))
    assert set(names) == set(layout["configById"])


def _layout_topics() -> set[str]:
    layout = json.loads(LAYOUT.read_text())
    out = set()
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot!"):
            out |= {p["value"].split(".", 1)[0] for p in cfg["paths"]}
        else:
            out.add(cfg["topicPath"])
    return out


def _schema_problems(log: Path) -> dict[str, list[str]]:
    s = read_summary(log)
    assert s is not None
    return {
        ch.topic: schema_problems(json.loads(s.schemas[ch.schema_id].data), ch.topic)
        for ch in s.channels.values()
    }


def test_every_channel_of_a_simulation_and_a_bus_log_parses_in_foxglove(
    tmp_path: Path, bus_log: Path
) -> None:
    sim = tmp_path / "sim.mcap"
    r = CliRunner().invoke(cli, ["simulate", "paper-dos", "--set", "scenario.duration_s=1",
                                 "--set", "metrics.window_s=[0.5,1]", "-o", str(sim)])  # fmt: skip
    assert r.exit_code == 0, r.output
    shown = _layout_topics()
    for log in (sim, bus_log):
        problems = _schema_problems(log)
        # Every panel's topic is in the bus log (the simulation has no /run/bus) and parses.
        assert shown - set(problems) <= ({"/run/bus"} if log == sim else set())
        assert {t: p for t, p in problems.items() if p} == {}
        # ... and so does every message (JSON.parse), in log-time order, indexes right.
        assert check_log(log).problems == ()
    # The summary objects list their fields (per vehicle, per node), so each one plots.
    s = read_summary(bus_log)
    assert s is not None
    bus = next(json.loads(s.schemas[c.schema_id].data) for c in s.channels.values()
               if c.topic == "/run/bus")  # fmt: skip
    assert set(bus["properties"]["deadline_misses"]["properties"]["per_vehicle"]["properties"]) \
        == {"1", "2", "3", "4", "5"}  # fmt: skip


def test_the_layout_check_fails_on_a_topic_foxglove_cannot_parse(tmp_path: Path) -> None:
    """A log whose /vehicle/1/input has the union schema of earlier versions: named."""
    from mcap.writer import Writer

    union = {"type": "object", "properties": {"u_cmd_mps2": {"type": ["number", "null"]}}}
    log = tmp_path / "old.mcap"
    with log.open("wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("nvsc.VehicleInput", "jsonschema", json.dumps(union).encode())
        w.add_message(w.register_channel("/vehicle/1/input", "json", sid), 0, b"{}", 0)
        w.finish()
    assert _schema_problems(log) == {
        "/vehicle/1/input": ['/vehicle/1/input.u_cmd_mps2: unsupported type ["number", "null"]']
    }
    assert "/vehicle/1/input" in _layout_topics()
