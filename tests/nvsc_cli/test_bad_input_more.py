"""Bad input, continued: files that are not regular files, numbers no option or key can
take, values inside the schema's ranges that a run cannot use, a full disk, an export that
fails half-way. Each is one line naming it, exit 2, nothing left behind, nothing overwritten.

The path and number cases walk every command of the CLI (its click tree): a command added
later is covered without a new test.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click
import pytest
from click.testing import CliRunner, Result
from mcap.writer import Writer

from controllers.nvsc import cav_matrices, solve_are
from nvsc.errors import DesignError
from nvsc_cli.main import cli, command_of, command_paths

SHORT = ("--set", "scenario.duration_s=1", "--set", "metrics.window_s=[0.5,1]")


def invoke(*args: str) -> Result:
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None})


def one_line_error(r: Result, *needles: str) -> str:
    """Exit 2, no traceback, one line naming every needle; returns the line."""
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1, r.output
    assert lines[0].startswith("nvsc: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture(autouse=True)
def no_bus_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """A bus run never starts here: every case must be refused before."""
    import nvsc.runtime.supervisor as supervisor

    def no_supervisor(*_a: Any, **_k: Any) -> None:
        raise AssertionError("a bus run was started")

    monkeypatch.setattr(supervisor, "Supervisor", no_supervisor)


@pytest.fixture(scope="module")
def place(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    fifo = d / "fifo"
    os.mkfifo(fifo)
    log = d / "sim.mcap"
    assert invoke("simulate", "paper-dos", *SHORT, "-o", str(log)).exit_code == 0
    return {"dir": d, "fifo": fifo, "log": log, "zero": Path("/dev/zero")}


# ---------------------------------------------------------------------------------------
# Every path and number of every command


#: A valid command line of each command ({log}, {dir}: of the fixture); a case replaces one
#: argument or adds one option.
BASE: dict[tuple[str, ...], list[str]] = {
    ("scenarios",): [],
    ("scenarios", "show"): ["paper-dos"],
    ("simulate",): ["paper-dos", *SHORT],
    ("check",): ["paper-dos", "--no-run"],
    ("run",): ["paper-dos", *SHORT],
    ("router",): [],
    ("node",): ["plant", "paper-dos", "--index", "1"],
    ("log", "info"): ["{log}"],
    ("log", "export"): ["{log}", "-o", "{dir}/x"],
    ("log", "recover"): ["{log}", "-o", "{dir}/r.mcap"],
    ("log", "rerun"): ["{log}"],
    ("log", "plot"): ["{log}", "-o", "{dir}/p"],
    ("log", "compare"): ["{log}", "{log}", "-o", "{dir}/c"],
    ("log", "replay"): ["{log}", "-i", "virtual"],
    ("report",): ["{log}", "-o", "{dir}/r.html"],
    ("sweep", "run"): [
        "paper-dos",
        "--set",
        "scenario.duration_s=0.5",
        "--set",
        "metrics.window_s=[]",
        "-o",
        "{dir}/s.parquet",
    ],
    ("sweep", "map"): ["jam-duty", "-o", "{dir}/m"],
    ("sweep", "plot"): ["{log}", "-o", "{dir}/mp"],
    ("campaign", "soak"): ["--minutes", "0.1"],
    ("tune",): [
        "--study",
        "{dir}/s.db",
        "--trials",
        "1",
        "--seeds",
        "0",
        "--set",
        "scenario.duration_s=0.5",
        "--set",
        "metrics.window_s=[]",
    ],
    ("campaign", "faults"): ["--only", "kills", "-o", "{dir}/rel.md"],
}
#: Options nvsc's own supervisor sets (fresh paths it made): a user never gives them.
INTERNAL = {("node", "--journal"), ("node", "--journal-dir"), ("node", "--standby")}


def _path_params() -> list[tuple[tuple[str, ...], str, bool]]:
    """``(command, option or argument, is a directory)`` of every path a command takes."""
    out = []
    for path in command_paths(cli):
        for p in command_of(cli, path).params:
            is_path = isinstance(p.type, click.Path) or p.type.name == "file"
            name = p.opts[-1] if isinstance(p, click.Option) else p.name or ""
            if not is_path or (path[0], name) in INTERNAL:
                continue
            is_dir = isinstance(p.type, click.Path) and not p.type.file_okay
            out.append((path, name, is_dir))
    return out


def _numbers() -> list[tuple[tuple[str, ...], str]]:
    return [
        (path, p.opts[-1])
        for path in command_paths(cli)
        for p in command_of(cli, path).params
        if isinstance(p, click.Option)
        and isinstance(p.type, click.types.IntParamType | click.types.FloatParamType)
    ]


def _args(path: tuple[str, ...], name: str, value: str, place: dict[str, Path]) -> list[str]:
    fmt = {k: str(v) for k, v in place.items()}
    base = [a.format(**fmt) for a in BASE[path]]
    if name.startswith("-"):
        return [*path, *base, name, value]
    # An argument: the first that is a log path ({log}), else the one named.
    i = next(i for i, a in enumerate(BASE[path]) if a == "{log}")
    base[i] = value
    return [*path, *base]


def test_the_base_command_lines_cover_every_command() -> None:
    assert set(BASE) == set(command_paths(cli))


@pytest.mark.parametrize(("path", "name", "is_dir"), _path_params(),
                         ids=lambda x: " ".join(x) if isinstance(x, tuple) else str(x))  # fmt: skip
@pytest.mark.parametrize("kind", ["fifo", "zero", "dir"])
def test_no_path_is_a_fifo_a_device_or_a_directory(
    place: dict[str, Path], path: tuple[str, ...], name: str, is_dir: bool, kind: str
) -> None:
    if kind == "dir" and is_dir:
        pytest.skip("a directory is what this option names")
    before = sorted(place["dir"].iterdir())
    r = invoke(*_args(path, name, str(place[kind]), place))
    one_line_error(r, str(place[kind]))
    assert place["fifo"].is_fifo() and Path("/dev/zero").is_char_device()
    assert sorted(place["dir"].iterdir()) == before  # nothing left behind


@pytest.mark.parametrize(("path", "name"), _numbers(), ids=lambda x: " ".join(x) if
                         isinstance(x, tuple) else str(x))  # fmt: skip
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e400", "abc", "9" * 30, ""])
def test_no_number_option_takes_what_is_no_number_it_can_use(
    place: dict[str, Path], path: tuple[str, ...], name: str, value: str
) -> None:
    one_line_error(invoke(*_args(path, name, value, place)), name)


# ---------------------------------------------------------------------------------------
# Values inside the schema's ranges that a run cannot use

VALUES = [
    (("simulate", "paper-dos", "--set", "scenario.duration_s=1e6"),
     ("scenario.duration_s", "GiB of memory", "available")),
    (("check", "paper-dos", "--no-run", "--set", "platoon.n_followers=100000", "--set",
      "platoon.initial_position_error_m=[]", "--set", "platoon.initial_velocity_error_mps=[]"),
     ("platoon.n_followers", "GiB of memory")),
    (("simulate", "paper-dos", "--set", "dos.links.0.period_s=1e-9"),
     ("dos.links.0.period_s", "shorter than a control period")),
    (("simulate", "paper-dos", "--set", 'dos.links.0.schedule="windows"', "--set",
      "dos.links.0.windows=[[1,1e11]]"), ("dos.links.0.windows.0.1", "1e+09")),
    (("simulate", "paper-dos", "--set", 'dos.links.0.schedule="windows"', "--set",
      "dos.links.0.windows=[[1,2e6]]"), ("dos.links.0.windows.0", "the longest run")),
    (("simulate", "paper-dos", "--set", 'topology.kind="explicit"', "--set",
      "topology.matrix=[[0,0,0,0,0,0],[1,0,0,0,0,0],[0,1]]"), ("topology.matrix", "row 2")),
    (("simulate", "paper-dos", "--set", 'leader.profile="emergency-braking"', "--set",
      "leader.decel_mps2=0"), ("leader.decel_mps2", "> 0")),
    (("simulate", "paper-dos", "--set", "controller.psi=1e300"), ("controller.psi",)),
    (("simulate", "paper-dos", "--set", "platoon.length_m=1e308"), ("platoon.length_m",)),
    (("simulate", "paper-dos", "--set", "platoon.length_m=101"), ("platoon.length_m", "100")),
    (("simulate", "paper-dos", "--set", "platoon.grade_profile=[[0,1000]]"),
     ("platoon.grade_profile.0", "-45..45")),
    (("simulate", "paper-dos", "--set", 'leader.profile="piecewise"', "--set",
      "leader.segments=[[0,40,-3]]"), ("leader.profile", "reverses")),
    (("simulate", "paper-dos", "--set", "scenario.seed=" + "9" * 40), ("scenario.seed",)),
]  # fmt: skip


@pytest.mark.parametrize(("args", "needles"), VALUES, ids=[" ".join(a[2:]) for a, _ in VALUES])
def test_values_a_run_cannot_use_are_one_line(
    args: tuple[str, ...], needles: tuple[str, ...]
) -> None:
    one_line_error(invoke(*args), *needles)


def test_no_numpy_warning_comes_before_the_error() -> None:
    r = invoke("simulate", "paper-dos", "--set", "platoon.length_m=1e308")
    assert "Warning" not in r.output and "overflow" not in r.output


def test_check_no_run_needs_no_trajectory() -> None:
    r = invoke("check", "paper-dos", "--no-run", "--set", "scenario.duration_s=1e6", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["dos"]


def test_a_riccati_equation_without_a_finite_solution_is_named() -> None:
    a, b = cav_matrices(0.1)
    with pytest.raises(DesignError, match="no finite solution for psi = 1e\\+300"):
        solve_are(a, b, 1e300, 1.0)


# ---------------------------------------------------------------------------------------
# Outputs: a full disk, a failed export, an output that is no regular file


@pytest.fixture
def full(tmp_path: Path) -> Iterator[Path]:
    """A directory on a 192 KiB tmpfs (as root; skipped where a tmpfs cannot be mounted)."""
    d = Path(tempfile.mkdtemp(dir=tmp_path))
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=192k", "tmpfs", str(d)],
                       capture_output=True, text=True, check=False)  # fmt: skip
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs to fill: {r.stderr.strip() or r.returncode}")
    try:
        (d / "mine.txt").write_text("kept")
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=True)


def _fill(d: Path) -> None:
    # The disk full (to 16 KiB, for the output's first bytes).
    with (d / "filler").open("wb") as fh:
        fh.write(b"\0" * (192 - 16 - 8) * 1024)


@pytest.mark.parametrize("cmd", ["simulate", "export", "export-can", "plot", "report", "recover"])
def test_a_full_disk_is_one_line_and_leaves_nothing(
    full: Path, place: dict[str, Path], bus_log: Path, cmd: str
) -> None:
    _fill(full)
    before = sorted(full.iterdir())
    log = str(place["log"])
    args = {
        "simulate": ["simulate", "paper-dos", *SHORT, "-o", f"{full}/a.mcap"],
        "export": ["log", "export", log, "-o", f"{full}/x"],
        "export-can": ["log", "export", str(bus_log), "-o", str(full), "--can-format", "blf"],
        "plot": ["log", "plot", log, "-o", f"{full}/p"],
        "report": ["report", log, "-o", f"{full}/r.html"],
        "recover": ["log", "recover", log, "-o", f"{full}/r.mcap"],
    }[cmd]
    one_line_error(invoke(*args), "No space left on device")
    assert sorted(full.iterdir()) == before  # no .part, no half file, no stage
    assert (full / "mine.txt").read_text() == "kept"


def test_an_export_that_fails_half_way_leaves_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    with bad.open("wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("my.Thing", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/custom", "json", sid)
        w.add_metadata("nvsc", {"version": "x", "schema_version": "1", "source": "simulate"})
        for t in range(3000):  # the fields change at the end: the CSV table cannot go on
            w.add_message(cid, t, json.dumps({"a": 1} if t < 2999 else {"b": 2}).encode(), t)
        w.finish()
    out = tmp_path / "out"
    one_line_error(invoke("log", "export", str(bad), "-o", str(out)), "other fields")
    assert not out.exists()
    out.mkdir()
    (out / "mine.csv").write_text("kept")
    one_line_error(invoke("log", "export", str(bad), "-o", str(out)), "other fields")
    assert [p.name for p in out.iterdir()] == ["mine.csv"]


@pytest.mark.parametrize("cmd", ["simulate", "recover", "report"])
def test_an_output_that_is_no_regular_file_is_refused(place: dict[str, Path], cmd: str) -> None:
    log = str(place["log"])
    for target in (place["fifo"], Path("/dev/null")):
        args = {"simulate": ["simulate", "paper-dos", *SHORT, "-o", str(target)],
                "recover": ["log", "recover", log, "-o", str(target)],
                "report": ["report", log, "-o", str(target)]}[cmd]  # fmt: skip
        one_line_error(invoke(*args), str(target), "not a regular file")
    assert place["fifo"].is_fifo() and Path("/dev/null").is_char_device()
