"""nvsc/campaigns/tune.py and ``nvsc tune``: the score counts what it says, trial 0 is the
default preset, a study resumes where it stopped, two jobs share one study, the report and
the JSON agree with the study file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import optuna
import pytest
from click.testing import CliRunner

from nvsc.campaigns import tune as T
from nvsc.errors import ConfigError
from nvsc_cli.main import cli

#: Short runs: the score's parts are what is tested, not the paper's figures.
SHORT = ("scenario.duration_s=3", "metrics.window_s=[1.5,3]")


def _metrics(**over: object) -> dict:
    m = {"collided": False, "diverged": None, "chattering_index": {"1": 0.01, "2": 0.02},
         "max_abs_spacing_error_m": {"1": 0.03, "2": 0.01},
         "max_abs_velocity_error_mps": {"1": 0.01, "2": 0.01}}  # fmt: skip
    m.update(over)
    return m


def test_the_score_weighs_unsafe_runs_then_targets_then_conditions_then_error() -> None:
    ok = [[{"condition": "a", "holds": True}, {"condition": "b", "holds": True}]]
    half = [[{"condition": "a", "holds": True}, {"condition": "b", "holds": False}]]
    s = T.Score()
    s.add(T.NODOS, 0, _metrics(), ok)
    s.add(T.DOS, 0, _metrics(), ok)
    assert (s.unsafe, s.targets_missed, s.conditions_failed) == (0, 0, 0.0)
    assert s.value() == pytest.approx(0.03)
    s.add(T.DOS, 1, _metrics(max_abs_spacing_error_m={"1": 0.05, "2": 0.0}), half)
    assert s.conditions_failed == 0.5 and s.value() == pytest.approx(0.5 + 0.05)
    s.add(T.DOS, 2, _metrics(chattering_index={"1": 0.3}), ok)
    assert s.targets_missed == 1 and s.value() == pytest.approx(10 + 0.5 + 0.05)
    s.add(T.DOS, 3, _metrics(collided=True), ok)
    assert s.unsafe == 1 and s.value() == pytest.approx(100 + 10 + 0.5 + 0.05)
    s.add(T.DOS, 4, None, [])
    assert s.unsafe == 2 and s.dos_error_v1_m == math.inf and s.value() > 1e6
    t = T.Score()
    t.add(T.NODOS, 0, _metrics(max_abs_velocity_error_mps={"1": 0.06}), ok)
    assert t.targets_missed == 1 and "paper-nodos/0: tracking" in t.notes


def test_the_default_preset_scores_as_its_runs_say() -> None:
    s = T.evaluate(T.default_params(), (0,), SHORT)
    assert s.runs == 2 and s.unsafe == 0
    from nvsc.metrics import result_metrics
    from nvsc.setup import build_setup
    from nvsc.sim import simulate
    from scenarios import load_scenario

    m = result_metrics(simulate(build_setup(load_scenario(T.DOS, list(SHORT), 0, env={}))))
    assert s.dos_error_v1_m == pytest.approx(m["max_abs_spacing_error_m"]["1"])


def test_gains_that_run_away_are_unsafe() -> None:
    # A boundary layer this thin and a gain this large chatter and leave the model's range.
    p = T.default_params() | {"k_u": 1e5, "boundary_layer": 1e-3}
    s = T.evaluate(p, (0,), (*SHORT, "timing.check_sampling=false"))
    assert s.value() >= T.W_TARGET, s


def test_the_pruner_stops_after_the_step_it_is_asked_at() -> None:
    steps = []

    def report(value: float, step: int) -> bool:
        steps.append(step)
        return step == 1

    s = T.evaluate(T.default_params(), (0, 1, 2, 3), SHORT, report)
    assert steps == [0, 1] and s.runs == 3


def _tune(tmp: Path, *extra: str) -> dict:
    r = CliRunner().invoke(cli, ["tune", "--study", str(tmp / "s.db"), "--seeds", "0",
                                 *[a for x in SHORT for a in ("--set", x)], "--json", *extra])  # fmt: skip
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_a_study_starts_with_the_default_preset_and_resumes(tmp_path: Path) -> None:
    a = _tune(tmp_path, "--trials", "3", "--report", str(tmp_path / "t.md"))
    assert a["trials"]["complete"] + a["trials"]["pruned"] == 3
    assert a["default_preset"]["number"] == 0
    assert a["default_preset"]["params"] == pytest.approx(T.default_params())
    st = optuna.load_study(study_name="nvsc-gains", storage=f"sqlite:///{tmp_path / 's.db'}")
    done = [t for t in st.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = min(done, key=lambda t: (t.value, t.number))
    assert a["best"]["number"] == best.number and a["best"]["score"] == best.value
    md = (tmp_path / "t.md").read_text()
    assert f"Best (trial {best.number})" in md and "nvsc tune --study s.db --trials 3" in md
    # Again with more trials: the three are kept, two are added.
    b = _tune(tmp_path, "--trials", "5")
    assert b["trials"]["complete"] + b["trials"]["pruned"] == 5
    again = optuna.load_study(study_name="nvsc-gains", storage=f"sqlite:///{tmp_path / 's.db'}")
    assert [t.params for t in again.trials[:3]] == [t.params for t in st.trials[:3]]
    assert [t.value for t in again.trials[:3]] == [t.value for t in st.trials[:3]]
    assert len(again.trials) == 5


def test_the_same_seeded_study_draws_the_same_trials(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = _tune(tmp_path / "a", "--trials", "3", "--sampler", "random", "--pruner", "none")
    b = _tune(tmp_path / "b", "--trials", "3", "--sampler", "random", "--pruner", "none")
    assert [r["params"] for r in a["top"]] == [r["params"] for r in b["top"]]
    assert [r["score"] for r in a["top"]] == [r["score"] for r in b["top"]]


def test_two_jobs_share_one_study(tmp_path: Path) -> None:
    a = _tune(tmp_path, "--trials", "4", "--jobs", "2", "--sampler", "random")
    assert a["trials"]["complete"] + a["trials"]["pruned"] >= 4
    st = optuna.load_study(study_name="nvsc-gains", storage=f"sqlite:///{tmp_path / 's.db'}")
    assert len({tuple(sorted(t.params.items())) for t in st.trials}) == len(st.trials)
    # The enqueued default preset ran once, before the workers (two took it on SQLite).
    assert [t.number for t in st.trials if t.user_attrs.get("preset") == "default"] == [0]
    assert all(t.state.name in ("COMPLETE", "PRUNED") for t in st.trials)


def test_a_study_of_other_seeds_is_not_resumed_silently(tmp_path: Path) -> None:
    _tune(tmp_path, "--trials", "1")
    r = CliRunner().invoke(cli, ["tune", "--study", str(tmp_path / "s.db"), "--seeds", "0-1",
                                 *[a for x in SHORT for a in ("--set", x)], "--trials", "2"])  # fmt: skip
    assert r.exit_code != 0 and "a study of seeds [0]" in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_a_file_that_is_no_study_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "x.db"
    bad.write_text("not sqlite")
    with pytest.raises(ConfigError, match="not a study file"):
        T.open_study(T.TuneConfig(bad))


def test_ctrl_c_keeps_the_finished_trials_and_resume_redoes_only_the_cut_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = T.evaluate
    calls = {"n": 0}

    def cut(*a: object, **kw: object) -> T.Score:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(T, "evaluate", cut)
    r = CliRunner().invoke(cli, ["tune", "--study", str(tmp_path / "s.db"), "--seeds", "0",
                                 *[a for x in SHORT for a in ("--set", x)], "--trials", "4",
                                 "--json"])  # fmt: skip
    assert r.exit_code == 130, r.output
    out = json.loads(r.stdout)
    assert out["interrupted"] and out["trials"]["complete"] + out["trials"]["pruned"] == 2
    assert out["trials"]["fail"] == 1
    monkeypatch.setattr(T, "evaluate", real)
    b = _tune(tmp_path, "--trials", "4")
    assert b["trials"]["complete"] + b["trials"]["pruned"] == 4 and b["trials"]["fail"] == 1


def test_the_best_trials_command_pastes_into_a_shell_and_runs_those_gains() -> None:
    """The report's "Run it" line is quoted: a gain vector's spaces and brackets survive a
    shell, and the command simulates with exactly the trial's gains."""
    import shlex

    params = {"psi": 13.9, "k_u": 408.06, "k_o": 246.0, "boundary_layer": 89.9, "k_eta": 0.16}
    sets = T.controller_sets(params)
    argv = shlex.split(T.run_command(sets))
    assert argv[:3] == ["nvsc", "simulate", "paper-dos"]
    assert argv[3::2] == ["--set"] * len(sets) and argv[4::2] == list(sets)
    assert any(" " in x for x in sets)  # what an unquoted line split apart
    short = ["--set", "scenario.duration_s=1", "--set", "metrics.window_s=[0.5, 1]", "--json"]
    tuned = CliRunner().invoke(cli, [*argv[1:], *short])
    preset = CliRunner().invoke(cli, [*argv[1:3], *short])
    assert tuned.exit_code == preset.exit_code == 0, tuned.output + preset.output
    a, b = json.loads(tuned.output), json.loads(preset.output)
    assert a["scenario"] == "paper-dos" and a["min_gap_m"] != b["min_gap_m"]
