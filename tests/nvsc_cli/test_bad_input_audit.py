"""Mistakes an audit of the CLI found taken silently, destroying files or ending in a
traceback; each is now one line naming the file, option or key, exit 2."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from nvsc_cli.main import cli

SHORT = ("--set", "scenario.duration_s=1", "--set", "metrics.window_s=[0.5,1]")


def invoke(*args: str, env: dict[str, str | None] | None = None) -> Result:
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None, **(env or {})})


def one_line(r: Result, *needles: str) -> str:
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("nvsc: error: "), r.output
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.mark.parametrize(
    ("body", "key"),
    [
        ("grid = [1, 2]", "sweep.grid"),
        ('grid = {"controller.psi" = 5}', "sweep.grid"),
        ('random = {"controller.psi" = [5]}', "sweep.random"),
        ('random = {"controller.psi" = 5}', "sweep.random"),
        ("samples = -3", "sweep.samples"),
        ("samples = 1.5", "sweep.samples"),
        ('samples = "2"', "sweep.samples"),
        ("seeds = {a = 1}", "sweep.seeds"),
        ("seeds = [1, true]", "sweep.seeds"),
        ("sets = [1]", "sweep.sets"),
        ('sets = "scenario.duration_s=1"', "sweep.sets"),
        ('scenarios = "paper-dos"', "sweep.scenarios"),
        ("scenarios = []", "sweep.scenarios"),
    ],
)
def test_a_sweep_files_values_are_checked(tmp_path: Path, body: str, key: str) -> None:
    scen = "" if body.startswith("scenarios") else 'scenarios = ["paper-dos"]\n'
    f = tmp_path / "s.toml"
    f.write_text(f"[sweep]\n{scen}{body}\n")
    one_line(invoke("sweep", str(f), "-o", str(tmp_path / "o.parquet")), str(f), key)
    assert not (tmp_path / "o.parquet").exists()


def test_a_sweep_file_may_not_write_over_a_scenario_it_lists(tmp_path: Path) -> None:
    my = tmp_path / "my.toml"
    my.write_text('[scenario]\nname = "mine"\n')
    f = tmp_path / "s.toml"
    f.write_text(f'[sweep]\nscenarios = ["{my}"]\n')
    one_line(invoke("sweep", str(f), "-o", str(my)), "--output", "an input of this command")
    assert my.read_text() == '[scenario]\nname = "mine"\n'


def test_a_seed_in_a_sweep_file_may_be_a_number(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nscenarios = ["paper-dos"]\nseeds = 3\n'
                 'sets = ["scenario.duration_s=1", "metrics.window_s=[0.5,1]"]\n')  # fmt: skip
    r = invoke("sweep", str(f), "-o", str(tmp_path / "o.parquet"), "--jobs", "1", "--json")
    assert r.exit_code == 0, r.output
    from nvsc.campaigns.sweep import read_rows

    assert [row["seed"] for row in read_rows(tmp_path / "o.parquet")] == [3]


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (("--seeds", "0-999999999999"), ("--seeds", "more than 1,000,000 seeds")),
        (("--grid", "controller.psi=10,20", "--random", "controller.psi=5:50", "--samples", "2"),
         ("--random", "controller.psi", "also in --grid")),
        (("--grid", "scenario.seed=1,2"), ("--grid", "scenario.seed", "--seeds")),
        (("--set", "scenario.seed=5"), ("--set", "scenario.seed", "--seeds")),
    ],
)  # fmt: skip
def test_sweep_options_that_were_taken_silently(tmp_path: Path, args, needles) -> None:
    one_line(invoke("sweep", "paper-dos", *args, *SHORT, "-o", str(tmp_path / "o.parquet")),
             *needles)  # fmt: skip


def test_resume_refuses_rows_that_are_not_this_sweeps(tmp_path: Path) -> None:
    from nvsc.campaigns.sweep import read_rows

    out = tmp_path / "r.parquet"
    r = invoke("sweep", "paper-dos", "--seeds", "0-1", *SHORT, "--jobs", "1", "-o", str(out))
    assert r.exit_code == 0, r.output
    before = read_rows(out)
    r = invoke("sweep", "paper-dos", "--grid", "controller.psi=10,20", *SHORT, "--jobs", "1",
               "-o", str(out), "--resume")  # fmt: skip
    one_line(r, "--resume", "not this sweep's")  # (it has no controller.psi column)
    assert read_rows(out) == before  # nothing dropped
    r = invoke("sweep", "paper-dos", "--seeds", "5-6", *SHORT, "--jobs", "1", "-o", str(out),
               "--resume")  # fmt: skip
    one_line(r, "--resume", "2 of the file's 2 rows are not points of this sweep")
    assert read_rows(out) == before
    # A grown sweep keeps the rows it had, numbered as its own points.
    r = invoke("sweep", "paper-dos", "--seeds", "0-2", *SHORT, "--jobs", "1", "-o", str(out),
               "--resume", "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    rows = read_rows(out)
    assert [(x["run"], x["seed"]) for x in rows] == [(0, 0), (1, 1), (2, 2)]
    assert rows[:2] == before


def test_resume_refuses_a_parquet_file_that_is_not_a_sweeps(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = tmp_path / "f.parquet"
    pq.write_table(pa.table({"t": [1.0, 2.0]}), out)
    r = invoke("sweep", "paper-dos", *SHORT, "--jobs", "1", "-o", str(out), "--resume")
    one_line(r, "--resume", "not this sweep's (no column 'run')")
    pq.write_table(pa.table({"t": [1.0, 2.0]}), tmp_path / "jam-duty.parquet")
    r = invoke("sweep", "plot", str(tmp_path / "jam-duty.parquet"), "-o", str(tmp_path / "p"))
    one_line(r, "not the rows of map jam-duty")


def test_tune_report_may_not_be_the_study(tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    r = invoke("tune", "--study", str(db), "--report", str(db), "--trials", "1", "--seeds", "0",
               *SHORT)  # fmt: skip
    one_line(r, "--report", "also the --study file")
    assert not db.exists()


def test_tune_refuses_a_set_of_a_tuned_gain(tmp_path: Path) -> None:
    r = invoke("tune", "--study", str(tmp_path / "t.db"), "--trials", "1", "--seeds", "0",
               *SHORT, "--set", "controller.psi=3")  # fmt: skip
    one_line(r, "--set", "controller.psi", "a tuned gain")


def test_a_study_file_that_is_not_one_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "x.db"
    bad.write_bytes(b"not sqlite at all, just bytes" * 10)
    one_line(invoke("tune", "--study", str(bad), "--trials", "1", "--seeds", "0", *SHORT),
             "--study", "not a study file")  # fmt: skip


def test_recover_does_not_replace_a_finished_log_it_was_not_named(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    r = invoke("simulate", "paper-dos", *SHORT, "-o", str(log))
    assert r.exit_code == 0, r.output
    shutil.copy(log, tmp_path / "run.mcap.part")
    other = tmp_path / "other.mcap"
    r = invoke("simulate", "paper-dos", *SHORT, "--seed", "1", "-o", str(other))
    assert r.exit_code == 0, r.output
    shutil.copy(other, log)  # a finished run.mcap that is not the .part's run
    before = log.read_bytes()
    one_line(invoke("log", "recover", str(tmp_path / "run.mcap.part")), "run.mcap exists", "-o")
    assert log.read_bytes() == before


@pytest.mark.parametrize("cmd", ["export", "plot"])
def test_an_empty_output_directory_is_refused(tmp_path: Path, cmd: str) -> None:
    log = tmp_path / "run.mcap"
    assert invoke("simulate", "paper-dos", *SHORT, "-o", str(log)).exit_code == 0
    one_line(invoke("log", cmd, str(log), "-o", ""), "--output", "an empty path")


def test_scenario_values_the_loader_took_silently_or_crashed_on(tmp_path: Path) -> None:
    one_line(invoke("simulate", "paper-dos", "--set", "e2e.mac=true",
                    "--set", 'e2e.mac_key_file="~nosuchuser-nvsc/k"'),
             "e2e.mac_key_file", "~nosuchuser-nvsc/k")  # fmt: skip
    deep = tmp_path / "deep.toml"
    deep.write_text("[scenario]\nname = " + "[" * 3000 + "]" * 3000 + "\n")
    one_line(invoke("simulate", str(deep)), str(deep), "nested too deeply")
    one_line(invoke("scenarios", "show", "paper-dos", "--set",
                    "scenario.name=" + "[" * 3000 + "]" * 3000),
             "--set", "scenario.name", "nested too deeply")  # fmt: skip
    empty = tmp_path / "empty.toml"
    empty.write_text("# nothing\n")
    one_line(invoke("simulate", str(empty)), str(empty), "an empty scenario")
    one_line(invoke("simulate", "paper-dos", "--set", "dos.links.0.end_s=1"),
             "dos.links.0.end_s", "start_s (2 s) must be before end_s (1 s)")  # fmt: skip
    one_line(invoke("simulate", "paper-dos", "--set", "scenario.duration_s=4",
                    "--set", "metrics.window_s=[0.001,0.019]"),
             "metrics.window_s", "shorter than two control periods")  # fmt: skip
    one_line(invoke("scenarios", "show", "paper-dos", env={"NVSC_CONTROLLER_PSI": "3"}),
             "NVSC_CONTROLLER_PSI", "two underscores")  # fmt: skip


def test_a_node_alone_on_the_virtual_bus_is_refused(tmp_path: Path) -> None:
    r = invoke("node", "leader", "paper-dos", "--transport", "can", "--can-interface", "virtual",
               "-c", ",".join(f"v{i}" for i in range(12)))  # fmt: skip
    one_line(r, "--can-interface", "virtual bus reaches only its own process")


def test_recover_skips_a_damaged_chunk_and_keeps_the_rest(tmp_path: Path) -> None:
    import json

    from mcap.reader import make_reader

    log = tmp_path / "run.mcap"
    assert invoke("simulate", "paper-dos", "-o", str(log)).exit_code == 0
    with log.open("rb") as fh:
        chunks = [c for c in make_reader(fh).get_summary().chunk_indexes]
        total = sum(1 for _ in make_reader(fh).iter_messages())
    assert len(chunks) > 2
    raw = bytearray(log.read_bytes())
    c = chunks[1]  # bytes inside the second chunk's records, past its header
    at = c.chunk_start_offset + c.chunk_length - 64
    raw[at : at + 32] = bytes(b ^ 0xFF for b in raw[at : at + 32])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    r = invoke("log", "recover", str(bad), "-o", str(tmp_path / "rec.mcap"), "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["damaged_chunks"] == 1 and not out["complete"]
    kept = sum(out["messages"].values())
    with (tmp_path / "rec.mcap").open("rb") as fh:
        assert sum(1 for _ in make_reader(fh).iter_messages()) == kept
    assert 0 < kept < total  # what that chunk held is lost, the rest kept


def test_a_mac_key_file_others_can_read_is_refused_in_a_simulation_too(tmp_path: Path) -> None:
    key = tmp_path / "k"
    key.write_bytes(bytes(range(32)))
    key.chmod(0o644)
    args = ("simulate", "paper-dos", *SHORT, "--set", "e2e.mac=true",
            "--set", f'e2e.mac_key_file="{key}"')  # fmt: skip
    one_line(invoke(*args), "e2e.mac_key_file", "mode 0644: other users can read it")
    key.chmod(0o600)
    assert invoke(*args).exit_code == 0


def test_a_dos_period_shorter_than_a_control_period_is_refused() -> None:
    one_line(invoke("simulate", "paper-dos", "--set", "dos.links.0.period_s=1e-6"),
             "dos.links.0.period_s", "shorter than a control period (0.01 s)")  # fmt: skip


@pytest.mark.parametrize(
    ("sets", "needles"),
    [
        # a key one kind of its section reads, given with another kind: it was ignored
        (('dos.links.0.schedule="windows"', "dos.links.0.windows=[[1,3]]", "dos.links.0.end_s=0"),
         ("--set", "dos.links.0.end_s", "not read with schedule = 'windows'")),
        (('dos.links.0.schedule="windows"',),
         ("dos.links.0.schedule", "needs at least one window")),
        (("topology.matrix=" + str([[0] * 6] * 6),),
         ("--set", "topology.matrix", "not read with kind = 'LPF'")),
        (("leader.brake_time_s=3",), ("leader.brake_time_s", "only with 'emergency-braking'")),
        (('leader.profile="piecewise"', "leader.segments=[[0,3,1],[1,2,-1]]"),
         ("leader.segments.1", "overlaps segment 0")),
        (('leader.profile="piecewise"',), ("leader.profile", "at least one segment")),
        (('faults=[{vehicle=1, mode="corrupt", schedule="windows", windows=[[1,2]], '
          "delay_s=0.01}]",), ("faults.0.delay_s", "not read with mode = 'corrupt'")),
    ],
)  # fmt: skip
def test_a_key_its_sections_kind_does_not_read_is_refused(sets, needles) -> None:
    one_line(invoke("check", "paper-dos", "--no-run", *(a for s in sets for a in ("--set", s))),
             *needles)  # fmt: skip


def test_an_unread_key_is_blamed_on_the_override_that_made_it_unread(tmp_path: Path) -> None:
    # The file sets a periodic schedule's period; --set makes the schedule windows.
    f = tmp_path / "s.toml"
    f.write_text('[[dos.links]]\nschedule = "periodic-random-duty"\nperiod_s = 1.0\n')
    one_line(invoke("check", str(f), "--no-run", "--set", 'dos.links.0.schedule="windows"',
                    "--set", "dos.links.0.windows=[[1,2]]"),
             "--set: dos.links.0.period_s: not read with schedule = 'windows'")  # fmt: skip
    # A default value of an unread key is no error (a resolved scenario lists every key).
    r = invoke("check", "paper-dos", "--no-run", "--set", "leader.brake_time_s=10.0")
    assert r.exit_code == 0, r.output


def test_every_resolved_builtin_loads_back() -> None:
    import tempfile

    from scenarios import SCENARIOS, dump_toml, load_scenario

    for name in SCENARIOS:
        sc = load_scenario(name, env={})
        with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as fh:
            fh.write(dump_toml(sc))
        assert dump_toml(load_scenario(fh.name, env={})) == dump_toml(sc), name
        Path(fh.name).unlink()


def test_a_simulation_says_it_leaves_out_faults_and_kills() -> None:
    """Delays it models (commands past the plant's wait are lost, late state pairs used
    when they come); the rest of ``[[faults]]`` and ``[[kills]]`` it names as left out."""
    delay = '{vehicle=1, mode="delay", schedule="windows", windows=[[0.2,0.8]]}'
    state = ('{vehicle=2, link="state", mode="delay", delay_s=0.015, jitter_s=0.01, '
             'schedule="windows", windows=[[0.2,0.8]]}')  # fmt: skip
    corrupt = '{vehicle=1, mode="corrupt", schedule="windows", windows=[[0.2,0.8]]}'
    kill = 'kills=[{node="controller-1", at_s=0.5}]'
    for faults, want in (
        (f"[{corrupt}]", "[[faults]] (1) and [[kills]] (1) act in bus runs only"),
        (f"[{delay}, {state}, {corrupt}]",
         "[[faults]] (1) other than delays and [[kills]] (1) act in bus runs only"),
        (f"[{delay}, {state}]", "[[kills]] (1) act in bus runs only"),
    ):  # fmt: skip
        r = CliRunner().invoke(cli, ["simulate", "paper-dos", *SHORT, "--json", "--set",
                                     f"faults={faults}", "--set", kill],
                               env={"NVSC_SEED": None})  # fmt: skip
        assert r.exit_code == 0, r.output
        assert f"nvsc: warning: {want}" in r.stderr, r.stderr


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (("--can-interface", "virtual", "--placement", "node"),
         ("--placement", "node", "virtual bus")),
        (("--can-interface", "virtual", "-b", "1000"), ("--can-bitrate", "virtual has no bitrate")),
        (("--bus-kwargs", "bitrate=250000"), ("--can-bitrate", "udp_multicast has no bitrate")),
        (("--zenoh-prefix", "foo"), ("--zenoh-prefix", "not read with --transport can")),
        (("--zenoh-connect", "tcp/127.0.0.1:7447"), ("--zenoh-connect", "--transport can")),
        (("--transport", "zenoh", "-c", "ff11::1"), ("--can-channel", "--transport zenoh")),
        (("--transport", "zenoh", "-i", "virtual"), ("--can-interface", "--transport zenoh")),
    ],
)  # fmt: skip
def test_run_refuses_options_it_would_not_read(args, needles) -> None:
    # (refused before any node starts: no bus is opened)
    one_line(invoke("run", "paper-dos", *SHORT, *args), *needles)


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (("-i", "virtual", "--can-port", "5000"), ("--can-port", "only udp_multicast has ports")),
        (("-i", "virtual", "--zenoh-listen", "tcp/8.8.8.8:7447"),
         ("--zenoh-listen", "--transport can")),
        (("--transport", "zenoh", "-c", "ff11::1"), ("--can-channel", "--transport zenoh")),
    ],
)  # fmt: skip
def test_replay_refuses_options_of_another_transport(tmp_path: Path, args, needles) -> None:
    log = tmp_path / "s.mcap"
    assert invoke("simulate", "paper-dos", *SHORT, "-o", str(log)).exit_code == 0
    one_line(invoke("log", "replay", str(log), "--ignore-timestamps", *args), *needles)


def test_replay_without_timestamps_says_so_rather_than_none(tmp_path: Path) -> None:
    log = tmp_path / "s.mcap"
    assert invoke("simulate", "paper-dos", *SHORT, "-o", str(log)).exit_code == 0
    r = invoke("log", "replay", str(log), "-i", "virtual", "--ignore-timestamps")
    assert r.exit_code == 0, r.output
    assert "sent as fast as possible" in r.output and "None" not in r.output


def test_sweep_runs_read_the_nvsc_environment(tmp_path: Path) -> None:
    from nvsc.campaigns.sweep import read_rows

    out = tmp_path / "e.parquet"
    base = ("sweep", "paper-dos", *SHORT, "--jobs", "1", "-o", str(out))
    one_line(invoke(*base, env={"NVSC_CONTROLLER__PSI": "abc"}),
             "NVSC_CONTROLLER__PSI", "controller.psi", "'abc'")  # fmt: skip
    one_line(invoke(*base, env={"NVSC_SEED": "7"}), "NVSC_SEED", "--seeds")
    assert invoke(*base, env={"NVSC_CONTROLLER__PSI": "20"}).exit_code == 0
    with_env = read_rows(out)[0]
    r = invoke("simulate", "paper-dos", *SHORT, "--json", env={"NVSC_CONTROLLER__PSI": "20"})
    import json

    m = json.loads(r.output)
    assert with_env["max_abs_spacing_error_m.1"] == m["max_abs_spacing_error_m"]["1"]
    # Resuming without the variable would mix two sweeps' runs in one file.
    one_line(invoke(*base, "--seeds", "0-1", "--resume"), "--resume", "scenario_hash differs")


def test_tune_and_campaigns_read_or_refuse_the_nvsc_environment(tmp_path: Path) -> None:
    db = str(tmp_path / "t.db")
    one_line(invoke("tune", "--study", db, "--trials", "1", "--seeds", "0",
                    env={"NVSC_CONTROLLER__PSI": "3"}), "NVSC_CONTROLLER__PSI", "a tuned gain")  # fmt: skip
    one_line(invoke("tune", "--study", db, "--trials", "1", "--seeds", "0",
                    env={"NVSC_SEED": "3"}), "NVSC_SEED", "--seeds")  # fmt: skip
    one_line(invoke("campaign", "soak", "--minutes", "0.1",
                    env={"NVSC_PLANT__TIMEOUT_ACTION": "zero"}),
             "NVSC_PLANT__TIMEOUT_ACTION", "unset it")  # fmt: skip


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (("--seeds", "99999999999999999999"), ("--seeds", "beyond the largest seed")),
        (("--grid", "controller.psi=10,10"), ("--grid", "controller.psi", "the value 10 twice")),
        (("--grid", "controller.psi=1,abc"), ("--grid", "controller.psi", "'abc'")),
        (("--random", "platoon.n_followers=1:3", "--samples", "2"),
         ("--random", "platoon.n_followers", "expected an integer")),
    ],
)  # fmt: skip
def test_sweep_values_are_blamed_on_their_option(tmp_path: Path, args, needles) -> None:
    one_line(invoke("sweep", "paper-dos", *args, *SHORT, "-o", str(tmp_path / "o.parquet")),
             *needles)  # fmt: skip


def test_a_sweep_names_each_scenario_once(tmp_path: Path) -> None:
    one_line(invoke("sweep", "paper-dos", "paper-dos", *SHORT, "-o", str(tmp_path / "o.parquet")),
             "paper-dos", "given twice")  # fmt: skip


def test_a_sweep_files_scenarios_are_beside_it_and_resume_by_path(tmp_path: Path) -> None:
    from nvsc.campaigns.sweep import read_rows

    d = tmp_path / "sw"
    d.mkdir()
    (d / "mine.toml").write_text('[scenario]\nname = "other-name"\nduration_s = 1.0\n'
                                 "[metrics]\nwindow_s = [0.5, 1.0]\n")  # fmt: skip
    (d / "s.toml").write_text('[sweep]\nscenarios = ["mine.toml"]\nseeds = "0-1"\n')
    out = tmp_path / "o.parquet"
    r = invoke("sweep", str(d / "s.toml"), "--jobs", "1", "-o", str(out))
    assert r.exit_code == 0, r.output
    rows = read_rows(out)
    assert [x["scenario"] for x in rows] == [str(d / "mine.toml")] * 2
    assert [x["scenario_name"] for x in rows] == ["other-name"] * 2
    (d / "s.toml").write_text('[sweep]\nscenarios = ["mine.toml"]\nseeds = "0-2"\n')
    r = invoke("sweep", str(d / "s.toml"), "--jobs", "1", "-o", str(out), "--resume", "--json")
    assert r.exit_code == 0, r.output
    assert [x["seed"] for x in read_rows(out)] == [0, 1, 2]


@pytest.mark.parametrize(
    ("args", "env", "line"),
    [
        (("--set", "scenario.duration_s=5"), {},
         "--set: scenario.duration_s: metrics.window_s ends after the run"),
        ((), {"NVSC_SCENARIO__DURATION_S": "5"},
         "NVSC_SCENARIO__DURATION_S: scenario.duration_s: metrics.window_s ends after the run"),
        (("--set", 'topology.kind="explicit"'), {},
         "--set: topology.kind: topology.matrix is required"),
    ],
)  # fmt: skip
def test_a_relation_broken_by_an_override_is_blamed_on_it(args, env, line) -> None:
    # (the built-in file was blamed for what the override did)
    one_line(invoke("scenarios", "show", "paper-dos", *args, env=env), line)


def test_empty_names_and_unwritable_output_directories_name_their_option(tmp_path: Path) -> None:
    one_line(invoke("simulate", ""), "SCENARIO", "an empty name")
    log = tmp_path / "s.mcap"
    assert invoke("simulate", "paper-dos", *SHORT, "-o", str(log)).exit_code == 0
    one_line(invoke("log", "recover", str(log), "-o", ""), "--output", "an empty path")
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    for cmd in (("log", "export", str(log)), ("log", "plot", str(log)),
                ("log", "compare", str(log), str(log))):  # fmt: skip
        one_line(invoke(*cmd, "-o", str(blocker / "sub")), "--output", "is not a directory")
    assert blocker.read_text() == "x"


def test_review_findings_on_the_audit_fixes(tmp_path: Path, monkeypatch) -> None:
    from nvsc.campaigns.sweep import read_rows

    # A base scenario valid only with the grid's values runs (the faults note loads points).
    r = invoke("sweep", "paper-dos", *SHORT, "--set", 'dos.links.0.schedule="windows"',
               "--grid", "dos.links.0.windows=[[0.5,0.7]],[[0.7,0.9]]", "--jobs", "1",
               "-o", str(tmp_path / "w.parquet"))  # fmt: skip
    assert r.exit_code == 0, r.output
    # A sweep file's rows resume however its path is typed.
    d = tmp_path / "sw"
    d.mkdir()
    (d / "mine.toml").write_text("[scenario]\nduration_s = 1.0\n[metrics]\nwindow_s = [0.5, 1.0]\n")
    (d / "s.toml").write_text('[sweep]\nscenarios = ["mine.toml"]\nseeds = "0-1"\n')
    out = tmp_path / "o.parquet"
    assert invoke("sweep", str(d / "s.toml"), "--jobs", "1", "-o", str(out)).exit_code == 0
    monkeypatch.chdir(d)
    r = invoke("sweep", "s.toml", "--jobs", "1", "-o", str(out), "--resume", "--json")
    assert r.exit_code == 0, r.output
    assert len(read_rows(out)) == 2
    # A variable's spaces reach the runs as they reach a simulation, and resume.
    env = {"NVSC_SCENARIO__DESCRIPTION": " padded "}
    pad = tmp_path / "pad.parquet"
    for seeds in ("0", "0-1"):
        r = invoke("sweep", "paper-dos", *SHORT, "--seeds", seeds, "--jobs", "1", "-o",
                   str(pad), "--resume", env=env)  # fmt: skip
        assert r.exit_code == 0, r.output
    # Fixed runs refuse NVSC_* settings, but their help is help.
    one_line(invoke("sweep", "map", "jam-duty", "-o", str(tmp_path / "m"), env={"NVSC_SEED": "1"}),
             "NVSC_SEED", "a resilience map")  # fmt: skip
    r = invoke("campaign", "soak", "--help", env={"NVSC_SEED": "1"})
    assert r.exit_code == 0 and "Usage" in r.output
    # nvsc node's zenoh prefix is --prefix.
    one_line(invoke("node", "plant", "paper-dos", "--index", "1", "-c", "ff11::1,ff11::2",
                    "--prefix", "nvsc/x"), "--prefix", "--transport can")  # fmt: skip


def test_a_sweep_output_that_is_not_parquet_is_refused(tmp_path: Path) -> None:
    """Rows are written as Parquet whatever the name says: an a.csv would hold Parquet."""
    out = tmp_path / "a.csv"
    one_line(invoke("sweep", "paper-dos", "--seeds", "0", *SHORT, "-o", str(out)),
             "--output", "a.csv", "a sweep writes Parquet")  # fmt: skip
    assert not out.exists()


def test_a_set_up_mistake_is_blamed_on_the_override_that_made_it(tmp_path: Path) -> None:
    """What only the run's set-up finds (overlapping attack windows) names the ``--set`` or
    ``NVSC_*`` variable that gave the key, and the file where the file gave it."""
    links = '[{vehicle=1, link="command", schedule="windows", windows=[[1,2],[1.5,3]]}]'
    why = "dos.links.0: window 1 [1.5, 3.0] s overlaps window 0 [1.0, 2.0] s"
    for cmd in (("simulate",), ("check", "--no-run"), ("run", "--transport", "can")):
        one_line(invoke(*cmd, "paper-dos", "--set", f"dos.links={links}"), f"--set: {why}")
    one_line(invoke("simulate", "paper-dos", env={"NVSC_DOS__LINKS": links}),
             f"NVSC_DOS__LINKS: {why}")  # fmt: skip
    f = tmp_path / "mine.toml"
    f.write_text(f'[scenario]\nname = "mine"\n[dos]\nlinks = {links}\n')
    one_line(invoke("simulate", str(f)), f"scenario mine: {why}")


def test_one_receivers_link_on_the_shared_layout_is_blamed_on_its_override(tmp_path: Path) -> None:
    """A state link attacked towards one controller cannot run on the shared channels: the
    refusal, before any node starts, names the ``--set`` that gave the link."""
    why = (
        "dos.links.0.receiver: attacking one controller's reception needs bus.layout = per-vehicle"
    )
    for transport in ("can", "zenoh"):
        one_line(invoke("run", "paper-dos", "--transport", transport, "--set", 'bus.layout="shared"',
                        "--set", 'dos.links=[{vehicle=2, link="state", receiver=3}]'),
                 f"--set: {why}")  # fmt: skip
    f = tmp_path / "mine.toml"
    f.write_text('[scenario]\nname = "mine"\n[bus]\nlayout = "shared"\n[[dos.links]]\nvehicle = 2\n'
                 'link = "state"\nreceiver = 3\n')  # fmt: skip
    one_line(invoke("run", str(f)), f"scenario mine: {why}")
