"""The CLI: golden outputs, JSON metric names, MCAP output, one-line errors with exit 2.

Regenerate the golden files with ``UPDATE_GOLDEN=1 pytest tests/nvsc_cli``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from nvsc_cli.main import cli

GOLDEN = Path(__file__).parent.parent / "golden"
SPEC10 = {
    "collisions", "collided", "min_gap_m", "rms_spacing_error_m", "max_abs_spacing_error_m",
    "max_abs_velocity_error_mps", "max_abs_accel_error_mps2", "chattering_index", "dos",
    "sim_s", "wall_s", "real_time_factor",
}  # fmt: skip


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None}, catch_exceptions=False)


def golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if os.environ.get("UPDATE_GOLDEN"):
        path.write_text(text)
    assert text == path.read_text()


def strip_timing(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.startswith("simulated ")) + "\n"


def test_scenarios_list_golden():
    r = invoke("scenarios")
    assert r.exit_code == 0
    golden("scenarios.txt", r.output)


def test_scenarios_show_golden():
    r = invoke("scenarios", "show", "paper-dos")
    assert r.exit_code == 0
    golden("scenarios_show_paper-dos.toml", r.output)


def test_simulate_text_golden():
    r = invoke("simulate", "paper-nodos")
    assert r.exit_code == 0
    golden("simulate_paper-nodos.txt", strip_timing(r.output))
    assert "real-time factor" in r.output


def test_check_static_golden():
    r = invoke("check", "paper-nodos", "--no-run")
    assert r.exit_code == 0
    golden("check_paper-nodos.txt", r.output)


def test_simulate_json_has_spec10_names():
    r = invoke("simulate", "paper-dos", "--seed", "2", "--json")
    m = json.loads(r.output)
    assert SPEC10 <= set(m)
    assert m["seed"] == 2
    assert set(m["min_gap_m"]) == {"1", "2", "3", "4", "5"}
    d = m["dos"][0]
    assert {"attacked_fraction", "n_windows", "longest_window_s", "assumption1_holds",
            "assumption2_holds", "lemma1_bound_s", "detection_latency_s"} <= set(d)  # fmt: skip


def test_check_json_runs_conditions():
    r = invoke("check", "paper-dos", "--json")
    c = json.loads(r.output)
    names = {k["condition"] for k in c["vehicles"][0]["conditions"]}
    assert any(n.startswith("min K_o") for n in names)
    assert c["dos"][0]["lemma1"]["bound_s"] > 0


def test_simulate_writes_mcap(tmp_path):
    from nvsc.mcaplog import iter_messages, read_metadata

    out = tmp_path / "run.mcap"
    r = invoke("simulate", "paper-dos", "--set", "scenario.duration_s=4", "--set",
               "metrics.window_s=[]", "-o", str(out))  # fmt: skip
    assert r.exit_code == 0, r.output
    meta = read_metadata(out)
    assert meta["nvsc"]["source"] == "simulate"
    assert 'name = "paper-dos"' in meta["scenario"]["toml"]
    counts: dict[str, int] = {}
    for m in iter_messages(out):
        counts[m.topic] = counts.get(m.topic, 0) + 1
    assert counts["/leader/state"] == 400
    for i in range(1, 6):
        for kind in ("state", "input", "error", "estimator"):
            assert counts[f"/vehicle/{i}/{kind}"] == 400
    assert counts["/run/metrics"] == 1
    assert counts["/dos/windows"] >= 1
    assert not (tmp_path / "run.mcap.part").exists()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["simulate", "nope"], "nope: no such scenario file and not a built-in"),
        (
            ["simulate", "paper-dos", "--set", "controller.k_uu=1"],
            "--set: controller.k_uu: unknown key",
        ),
        (
            ["simulate", "paper-dos", "--set", "timing.plant_step_s=abc"],
            "--set: timing.plant_step_s: expected a number",
        ),
        (
            ["simulate", "paper-dos", "--set", "novalue"],
            "--set: novalue: expected dotted.key=value",
        ),
        (
            ["check", "paper-dos", "--set", "topology.kind=explicit"],
            "--set: topology.kind: topology.matrix is required",
        ),
    ],
)
def test_user_errors_are_one_line_exit_2(args, needle):
    r = CliRunner().invoke(cli, args, env={"NVSC_SEED": None})
    assert r.exit_code == 2
    lines = [line for line in r.output.splitlines() if line]
    assert len(lines) == 1, r.output
    assert lines[0].startswith("nvsc: error: ")
    assert needle in lines[0]


def test_bad_file_error_names_file_and_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[plant]\ntimeout_action = "pray"\n')
    r = CliRunner().invoke(cli, ["simulate", str(p)], env={"NVSC_SEED": None})
    assert r.exit_code == 2
    assert (
        r.output.strip()
        == f"nvsc: error: {p}: plant.timeout_action: must be one of hold, zero, substitute, fallback; got 'pray'"
    )


def test_console_script_process_exit_code(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "nvsc_cli", "simulate", "paper-dos", "--set", "scenario.duration_s=0"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip() == "nvsc: error: --set: scenario.duration_s: must be > 0, got 0"
    assert "Traceback" not in r.stderr
