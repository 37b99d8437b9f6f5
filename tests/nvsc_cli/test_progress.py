"""Progress: the library reports how far it is; the CLI draws it only on a terminal."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from nvsc.logtools import export
from nvsc.mcaplog import read_summary
from nvsc.recover import recover
from nvsc_cli.main import cli
from nvsc_cli.progress import progress_bar


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("sim") / "sim.mcap"
    r = CliRunner().invoke(cli, ["simulate", "paper-dos", "--set", "scenario.duration_s=2",
                                 "--set", "metrics.window_s=[1,2]", "-o", str(p)])  # fmt: skip
    assert r.exit_code == 0, r.output
    return p


def test_export_reports_every_message_of_its_total(sim_log: Path, tmp_path: Path) -> None:
    seen: list[tuple[int, int | None]] = []
    export(sim_log, "csv", tmp_path / "all", progress=lambda d, t: seen.append((d, t)))
    s = read_summary(sim_log)
    assert s is not None and s.statistics is not None
    assert seen[-1] == (s.statistics.message_count, s.statistics.message_count)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen) and len(seen) > 2
    seen.clear()
    export(sim_log, "csv", tmp_path / "one", topics="/leader/*",
           progress=lambda d, t: seen.append((d, t)))  # fmt: skip
    assert seen[-1] == (200, 200)  # 2 s at 100 Hz


def test_recover_reports_records(sim_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(sim_log.read_bytes()[: sim_log.stat().st_size * 2 // 3])
    seen: list[int] = []
    recover(cut, tmp_path / "r.mcap", lambda d, t: seen.append(d))
    assert seen and seen == sorted(seen)


def test_a_bar_on_a_terminal_and_none_when_piped(capsys: pytest.CaptureFixture[str]) -> None:
    with progress_bar("exporting", "messages", force=True) as bar:
        bar(10, 10)
    assert "exporting" in capsys.readouterr().err
    with progress_bar("exporting", "messages", force=False) as bar:
        bar(10, 10)
    assert capsys.readouterr().err == ""


def test_the_cli_is_quiet_when_piped(sim_log: Path, tmp_path: Path) -> None:
    r = CliRunner().invoke(cli, ["log", "export", str(sim_log), "-o", str(tmp_path / "x")])
    assert r.exit_code == 0 and r.stderr == ""
    assert all(line.endswith((".csv", ".json")) for line in r.stdout.splitlines())
