"""``nvsc run`` and ``nvsc node``: bad input is one line and exit 2; a short run over the
in-process bus prints the metrics and bus figures; ``--json`` carries both."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from nvsc_cli.main import cli


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None}, catch_exceptions=False)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("run", "paper-dos", "--can-channel", "vcan0"), "--can-channel"),
        (("run", "paper-dos", "--can-channel", "ff11::1,ff11::2"), "udp_multicast picks"),
        (("run", "paper-dos", "--can-interface", "socketcan"), "needs its channels"),
        (("run", "paper-dos", "--set", "bus.command_wait=0.3"), "bus.command_wait"),
        (("run", "nope-scenario"), "nope-scenario"),
        (("node", "plant", "paper-dos", "--index", "9"), "--index"),
        (("node", "leader", "paper-dos"), "--can-channel"),
    ],
)
def test_bad_input_is_one_line_exit_2(args: tuple[str, ...], needle: str) -> None:
    r = invoke(*args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.output
    assert "Traceback" not in r.output


def test_run_help_has_examples() -> None:
    for cmd in ("run", "node"):
        r = invoke(cmd, "--help")
        assert r.exit_code == 0 and "Example" in r.output


def test_short_virtual_run_json(tmp_path) -> None:
    out = tmp_path / "run.mcap"
    r = invoke(
        "run", "paper-nodos", "--can-interface", "virtual", "--speed", "0.5", "--json",
        "--set", "scenario.duration_s=1.5", "--set", "metrics.window_s=[0.5,1.5]",
        "-o", str(out),
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    body = json.loads(r.output)
    assert body["dead_nodes"] == [] and not body["interrupted"]
    assert body["metrics"]["collided"] is False
    b = body["bus"]
    assert b["links"]["command/1"]["sent"] == 150
    assert b["links"]["command/1"]["dropped"] == 0 and b["links"]["leader"]["sent"] == 300
    assert b["latency_us"]["n"] > 0 and out.exists()
