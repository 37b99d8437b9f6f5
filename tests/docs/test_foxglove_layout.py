"""The Foxglove layout in docs/ names only channels and fields that nvsc logs have."""

from __future__ import annotations

import json
import re
from pathlib import Path

from click.testing import CliRunner

from nvsc.mcaplog import iter_messages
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
