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
    # One command per tick, but for the ticks a stalled controller skipped (a loaded machine).
    assert b["links"]["command/1"]["sent"] + b["skipped_controller_ticks"]["1"] == 150
    assert b["links"]["command/1"]["dropped"] == 0 and b["links"]["leader"]["sent"] == 300
    assert b["latency_us"]["n"] > 0 and out.exists()


def test_dead_node_is_named_and_the_run_exits_1(tmp_path) -> None:
    """kill -9 of one controller process: ``nvsc run`` names it, shows its stderr, exits 1,
    and leaves no node process behind."""
    import os
    import signal
    import subprocess
    import sys
    import time

    jdir = tmp_path / "journals"
    cmd = [
        sys.executable, "-m", "nvsc_cli", "run", "paper-nodos", "--keep-journals", str(jdir),
        "--set", "scenario.duration_s=3", "--set", "metrics.window_s=[1,3]", "--speed", "0.5",
        "-o", str(tmp_path / "run.mcap"),
    ]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = None
    t_end = time.monotonic() + 120
    journal = str(jdir / "controller-2.mcap")
    while victim is None and time.monotonic() < t_end and p.poll() is None:
        out = subprocess.run(["pgrep", "-f", journal], capture_output=True, text=True).stdout
        pids = [int(x) for x in out.split()]
        jp = jdir / "controller-2.mcap"
        # Its first journal chunk is on disk once it has run some 40 ticks: it is running.
        if pids and jp.exists() and jp.stat().st_size > 4096:
            victim = pids[0]
        time.sleep(0.05)
    assert victim is not None
    os.kill(victim, signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 1, stderr
    assert "node controller-2 died (exit code -9)" in stderr
    assert "collisions" in stdout  # the metrics are still reported
    left = subprocess.run(["pgrep", "-f", str(jdir)], capture_output=True, text=True).stdout
    assert left.strip() == "", "a node outlived its run"
