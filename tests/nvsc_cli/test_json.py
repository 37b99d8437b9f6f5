"""Every command accepts ``--json`` and then prints exactly one JSON object."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from nvsc_cli.main import cli, command_of, command_paths

COMMANDS = command_paths(cli)
#: Commands run elsewhere with --json: a whole bus run (tests/nvsc_cli/test_run_cli.py) and a
#: node, which only a run's supervisor can start (its object is printed when it ends).
#: The soak's --json: tests/nvsc/test_soak.py (its run is that module's fixture); the
#: reliability campaign's: some hundred bus runs, its parts tested in
#: tests/nvsc/runtime/test_fault_campaign.py.
#: ``nvsc tune``'s: tests/nvsc/test_tune.py (studies of a few trials).
RUN_ELSEWHERE = {("run",), ("node",), ("campaign", "soak"), ("campaign", "faults"), ("tune",)}
SHORT = ("--set", "scenario.duration_s=1", "--set", "metrics.window_s=[0.5,1]")


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_every_command_has_json(path: tuple[str, ...]) -> None:
    opts = {o for p in command_of(cli, path).params if isinstance(p, click.Option) for o in p.opts}
    assert "--json" in opts, " ".join(path)


def _one_object(out: str) -> dict:
    obj, end = json.JSONDecoder().raw_decode(out.lstrip())
    assert isinstance(obj, dict)
    assert out.lstrip()[end:].strip() == "", "more than one JSON object"
    return obj


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("sim") / "sim.mcap"
    r = CliRunner().invoke(cli, ["simulate", "paper-dos", *SHORT, "-o", str(p)])
    assert r.exit_code == 0, r.output
    return p


def _cases(sim: Path, out: Path) -> dict[tuple[str, ...], list[str]]:
    """The commands that need no bus run (they run in parallel with other tests)."""
    return {
        ("scenarios",): ["scenarios"],
        ("scenarios", "show"): ["scenarios", "show", "paper-dos"],
        ("simulate",): ["simulate", "paper-dos", *SHORT],
        ("check",): ["check", "paper-dos", "--no-run"],
        ("log", "info"): ["log", "info", str(sim), "--check"],
        ("log", "recover"): ["log", "recover", str(sim), "-o", str(out / "r.mcap")],
        ("log", "rerun"): ["log", "rerun", str(sim)],
        ("log", "plot"): ["log", "plot", str(sim), "-o", str(out / "p")],
        ("report",): ["report", str(sim), "-o", str(out / "r.html")],
        ("sweep", "run"): ["sweep", "paper-dos", "--set", "scenario.duration_s=0.5", "--set",
                           "metrics.window_s=[]", "--jobs", "1", "-o", str(out / "s.parquet")],
        # Every cell already there (--resume): nothing runs, the map is drawn.
        ("sweep", "map"): ["sweep", "map", "jam-duty", "-o", str(out / "m"), "--resume"],
        ("sweep", "plot"): ["sweep", "plot", str(out / "m" / "jam-duty.parquet"), "-o",
                            str(out / "mp")],
    }  # fmt: skip


def _bus_cases(sim: Path, bus: Path, out: Path) -> dict[tuple[str, ...], list[str]]:
    """The commands that read a bus run's log (the ``bus_log`` fixture's)."""
    return {
        ("log", "export"): ["log", "export", str(bus), "-o", str(out / "x"), "--can-format", "asc"],
        ("log", "compare"): ["log", "compare", str(sim), str(bus), "-o", str(out / "c")],
        ("log", "replay"): ["log", "replay", str(bus), "--can-interface", "virtual",
                            "--ignore-timestamps"],
    }  # fmt: skip


def _keys_of(cases: dict[tuple[str, ...], list[str]]) -> dict[tuple[str, ...], set[str]]:
    keys = {}
    for path, args in cases.items():
        r = CliRunner().invoke(cli, [*args, "--json"], env={"NVSC_SEED": None})
        assert r.exit_code == 0, (path, r.output)
        keys[path] = set(_one_object(r.stdout))
    return keys


def test_the_cases_cover_every_command() -> None:
    here = Path()
    cases = set(_cases(here, here)) | set(_bus_cases(here, here, here))
    assert cases | RUN_ELSEWHERE | {("router",)} == set(COMMANDS)


def test_each_command_prints_one_json_object(
    sim_log: Path, tmp_path: Path, jam_duty_rows: list[dict]
) -> None:
    from nvsc.campaigns.sweep import write_rows

    (tmp_path / "m").mkdir()
    write_rows(tmp_path / "m" / "jam-duty.parquet", jam_duty_rows)
    keys = _keys_of(_cases(sim_log, tmp_path))
    assert {"scenarios"} <= keys[("scenarios",)]
    assert {"scenario", "resolved", "toml"} <= keys[("scenarios", "show")]
    assert {"figures"} <= keys[("log", "plot")]
    assert {"output", "logs"} <= keys[("report",)]
    assert {"check", "channels"} <= keys[("log", "info")]


def test_each_command_on_a_bus_log_prints_one_json_object(
    sim_log: Path, bus_log: Path, tmp_path: Path
) -> None:
    keys = _keys_of(_bus_cases(sim_log, bus_log, tmp_path))
    assert {"files"} <= keys[("log", "export")]
    assert {"figures"} <= keys[("log", "compare")]
    assert keys[("log", "replay")]


def test_router_prints_one_json_object_at_its_start(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "nvsc_cli", "router", "--json", "--name", "bench",
           "--zenoh-listen", f"tcp/127.0.0.1:{port}"]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True,
                         env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})  # fmt: skip
    try:
        assert p.stdout is not None
        text = ""
        for line in p.stdout:  # the object, then the router runs until stopped
            text += line
            if line.startswith("}"):
                break
        obj = _one_object(text)
        assert obj["router"] == "bench" and obj["listen"] == [f"tcp/127.0.0.1:{port}"]
    finally:
        p.terminate()
        p.wait(timeout=30)
