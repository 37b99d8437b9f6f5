"""``nvsc log info|export|rerun|plot|compare`` on a simulation log and a bus log."""

from __future__ import annotations

import csv
import datetime
import json
from pathlib import Path

import can
import numpy as np
import pytest
from click.testing import CliRunner
from mcap.writer import Writer

from nvsc.mcaplog import iter_messages, read_metadata
from nvsc.plots import FIGURES, log_arrays
from nvsc_cli.main import cli

SHORT = ("--set", "scenario.duration_s=3", "--set", "metrics.window_s=[1,3]")


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None}, catch_exceptions=False)


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("sim") / "sim.mcap"
    assert invoke("simulate", "paper-dos", *SHORT, "-o", str(p)).exit_code == 0
    return p


def test_info_json_on_both_logs(sim_log: Path, bus_log: Path) -> None:
    for p, source in ((sim_log, "simulate"), (bus_log, "run")):
        r = invoke("log", "info", str(p), "--json")
        assert r.exit_code == 0
        i = json.loads(r.output)
        assert i["source"] == source and i["scenario"] == "paper-dos" and i["seed"] == 0
        assert i["channels"]["/leader/state"]["messages"] == 300
        assert abs(i["channels"]["/vehicle/1/state"]["rate_hz"] - 100.0) < 2.0
        assert i["attack_windows"] and i["metrics"]["collided"] is False
    info = json.loads(invoke("log", "info", str(bus_log), "--json").output)
    assert "/bus/raw" in info["channels"] and info["transport"] == "can"


def test_info_text_lists_channels_and_metrics(sim_log: Path) -> None:
    r = invoke("log", "info", str(sim_log))
    assert r.exit_code == 0
    assert "/vehicle/5/estimator" in r.output and "min_gap_m" in r.output


def test_csv_export_reads_back_equal(sim_log: Path, tmp_path: Path) -> None:
    r = invoke("log", "export", str(sim_log), "-o", str(tmp_path), "--topics", "/vehicle/2/*")
    assert r.exit_code == 0
    with (tmp_path / "vehicle.2.estimator.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    msgs = list(iter_messages(sim_log, ["/vehicle/2/estimator"]))
    assert len(rows) == len(msgs) == 300
    for row, m in zip(rows, msgs, strict=True):
        assert int(row["log_time_ns"]) == m.log_time_ns
        assert float(row["fhat_mps3"]) == m.data["fhat_mps3"]
        assert [float(row[f"uhat_{i}"]) for i in range(3)] == m.data["uhat"]
    assert not (tmp_path / "vehicle.1.state.csv").exists()


def test_export_time_window_and_ndjson(sim_log: Path, tmp_path: Path) -> None:
    r = invoke("log", "export", str(sim_log), "--format", "ndjson", "-o", str(tmp_path),
               "--topics", "/leader/state", "--start", "1", "--end", "2")  # fmt: skip
    assert r.exit_code == 0
    lines = (tmp_path / "leader.state.ndjson").read_text().splitlines()
    t = [json.loads(ln)["t_s"] for ln in lines]
    assert len(t) == 101 and t[0] == 1.0 and t[-1] == 2.0


@pytest.mark.parametrize("fmt", ["blf", "asc", "log", "csv"])
def test_raw_can_export_reads_back_with_python_can(bus_log: Path, tmp_path: Path, fmt: str):
    r = invoke("log", "export", str(bus_log), "-o", str(tmp_path), "--topics", "/bus/raw",
               "--can-format", fmt)  # fmt: skip
    assert r.exit_code == 0, r.output
    raw = [m.data for m in iter_messages(bus_log, ["/bus/raw"]) if m.data["side"] == "plant"]
    if fmt == "csv":  # python-can's CSV writer has no reader for ids > what it wrote; count
        lines = (tmp_path / "bus_raw_plant.csv").read_text().splitlines()
        assert len(lines) == len(raw) + 1
        return
    got = list(can.LogReader(str(tmp_path / f"bus_raw_plant.{fmt}")))
    assert len(got) == len(raw)
    for msg, r0 in zip(got, raw, strict=True):
        assert msg.arbitration_id == r0["id"] and bytes(msg.data).hex() == r0["data"]


def test_can_exports_carry_the_runs_wall_clock_time_identical_in_every_format(
    bus_log: Path, tmp_path: Path
) -> None:
    t0_ns = int(read_metadata(bus_log)["nvsc"]["t0_unix_ns"])
    assert abs(t0_ns / 1e9 - bus_log.stat().st_mtime) < 3600  # the run's wall clock, not 1970
    first = next(m for m in iter_messages(bus_log, ["/bus/raw"]) if m.data["side"] == "plant")
    want_us = (t0_ns + first.log_time_ns) / 1e3
    firsts = {}
    for fmt in ("asc", "blf", "log", "csv"):
        out = tmp_path / fmt
        r = invoke("log", "export", str(bus_log), "-o", str(out), "--topics", "/bus/raw",
                   "--can-format", fmt)  # fmt: skip
        assert r.exit_code == 0, r.output
        kw = {"relative_timestamp": False} if fmt == "asc" else {}  # ASCReader: add the date
        firsts[fmt] = next(iter(can.LogReader(str(out / f"bus_raw_plant.{fmt}"), **kw))).timestamp
    # Identical to the microsecond that ASC and candump print (rounded or cut there), compared in
    # microseconds: a float Unix time in seconds resolves only 0.24 us, so a bound of 1 us in
    # seconds failed at random on that last bit.
    assert all(abs(v * 1e6 - want_us) < 1.5 for v in firsts.values()), (want_us, firsts)
    # The ASC header is dated by the run (to the millisecond), not by the export.
    date = datetime.datetime.fromtimestamp(t0_ns // 1_000_000 / 1e3)
    head = (tmp_path / "asc" / "bus_raw_plant.asc").read_text().splitlines()[:4]
    stamp = f"{date:%a %b %d %H:%M:%S}.{date.microsecond // 1000:03d} {date:%Y}"
    assert head[0] == f"date {stamp}" and head[3] == f"Begin Triggerblock {stamp}"


def test_rerun_of_a_simulation_log_is_identical(sim_log: Path) -> None:
    r = invoke("log", "rerun", str(sim_log))
    assert r.exit_code == 0 and r.output.startswith("identical")


def test_rerun_of_a_bus_log_shows_the_differences(bus_log: Path) -> None:
    r = invoke("log", "rerun", str(bus_log), "--json")
    assert r.exit_code == 0
    out = json.loads(r.output)
    assert out["source"] == "run" and not out["identical"]
    assert any(k.startswith("max_abs_spacing_error_m") for k in out["differences"])


def test_plot_files_and_arrays(sim_log: Path, bus_log: Path, tmp_path: Path) -> None:
    r = invoke("log", "plot", str(sim_log), "-o", str(tmp_path / "a"))
    assert r.exit_code == 0
    for name in FIGURES:
        f = tmp_path / "a" / f"{name}.png"
        assert f.exists() and f.stat().st_size > 10_000, name
    a = log_arrays(sim_log)
    assert a["x"].shape == (300, 5, 3) and np.isfinite(a["x"]).all()
    gap_from_x = a["x0"][:, 0] - 4.0 - a["x"][:, 0, 0]
    assert np.allclose(a["gap"][:, 0], gap_from_x, atol=1e-9)
    assert a["hold"][:, 0].any() and not a["hold"][:, 1:].any()
    r = invoke("log", "compare", str(sim_log), str(bus_log), "-o", str(tmp_path / "b"))
    assert r.exit_code == 0 and len(list((tmp_path / "b").glob("*.png"))) == len(FIGURES)


def _foreign(p: Path) -> None:
    with p.open("wb") as fh:
        w = Writer(fh)
        w.start()
        w.finish()


@pytest.mark.parametrize("cmd", [("info",), ("export", "-o", "OUT"), ("rerun",),
                                 ("plot", "-o", "OUT"), ("replay", "--can-interface", "virtual"),
                                 ("report", "-o", "OUT.html")])  # fmt: skip
@pytest.mark.parametrize("kind", ["missing", "not-mcap", "truncated", "foreign"])
def test_bad_files_are_one_line_exit_2(sim_log: Path, tmp_path: Path, cmd, kind) -> None:
    p = tmp_path / f"{kind}.mcap"
    if kind == "not-mcap":
        p.write_text("hello")
    elif kind == "truncated":
        p.write_bytes(sim_log.read_bytes()[:5000])
    elif kind == "foreign":
        _foreign(p)
    args = [a.replace("OUT", str(tmp_path / "out")) for a in cmd]
    group = () if args[0] == "report" else ("log",)
    r = invoke(*group, args[0], str(p), *args[1:])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and p.name in lines[0], r.output


def test_replay_onto_a_virtual_bus_equals_the_recorded_frames(bus_log: Path) -> None:
    from nvsc.logtools import replay_frames
    from nvsc.replay import replay
    from transport.base import open_transport

    port = open_transport("can", interface="virtual", channel="replay-test")
    listener = can.Bus(interface="virtual", channel="replay-test")
    try:
        rep = replay(port, lambda: replay_frames(bus_log, ("plant",)), rate=4.0)
        got = []
        while (m := listener.recv(0.2)) is not None:
            got.append((m.arbitration_id, bytes(m.data)))
    finally:
        port.close()
        listener.shutdown()
    want = [(m.data["id"], bytes.fromhex(m.data["data"]))
            for m in iter_messages(bus_log, ["/bus/raw"]) if m.data["side"] == "plant"]  # fmt: skip
    assert got == want and rep.frames == len(want)
    # Paced against absolute deadlines: no frame goes early, and the replay takes at least the
    # log's span at 4x (how close to its deadline a frame goes is a benchmark's figure,
    # benchmarks/bench_replay.py: a loaded machine was 131 ms late at p99 once).
    t = [m.log_time_ns for m in iter_messages(bus_log, ["/bus/raw"])
         if m.data["side"] == "plant"]  # fmt: skip
    assert rep.error_us["p50"] is not None and rep.error_us["p50"] >= 0
    assert rep.wall_s >= (max(t) - min(t)) / 1e9 / 4.0


def test_replay_of_a_simulation_log_encodes_its_frames(sim_log: Path) -> None:
    from nvsc.logtools import replay_frames
    from transport import frames, ids

    fr = list(replay_frames(sim_log))
    kinds = {ids.lookup(cid)[0].name for _, cid, _ in fr}
    assert kinds == {"LeaderState", "LeaderRef", "VehicleState", "Command"}
    cmds = [frames.decode(cid, d) for _, cid, d in fr if ids.lookup(cid)[0] is ids.COMMAND]
    inputs = [m.data for m in iter_messages(sim_log, [f"/vehicle/{i}/input" for i in range(1, 6)])]
    assert len(cmds) == sum(not d["dropped"] for d in inputs)  # a dropped command never existed
    ts = [t for t, _, _ in fr]
    assert ts == sorted(ts)


def test_replay_cli_reports_timing(bus_log: Path) -> None:
    r = invoke("log", "replay", str(bus_log), "--can-interface", "virtual", "--rate", "8",
               "--loop", "2", "--side", "ctrl", "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    body = json.loads(r.output)
    n_ctrl = sum(1 for m in iter_messages(bus_log, ["/bus/raw"]) if m.data["side"] == "ctrl")
    assert body["loops"] == 2 and body["frames"] == 2 * n_ctrl


def test_report_is_one_self_contained_page(sim_log: Path, bus_log: Path, tmp_path: Path) -> None:
    import re

    out = tmp_path / "report.html"
    r = invoke("report", str(sim_log), str(bus_log), "-o", str(out))
    assert r.exit_code == 0, r.output
    text = out.read_text()
    assert text.startswith("<!doctype html>") and text.rstrip().endswith("</html>")
    imgs = re.findall(r"<img alt='(\w+)' src='data:image/png;base64,", text)
    assert imgs == list(FIGURES) * 2  # every figure of both runs, embedded
    assert "src='http" not in text and "href='http" not in text  # nothing to fetch
    assert text.count("<details><summary>scenario</summary>") == 2
    assert "platoon intact" in text and "class='ok'>holds" in text


def test_every_log_command_has_an_example() -> None:
    for cmd in (("log", "info"), ("log", "export"), ("log", "replay"), ("log", "rerun"),
                ("log", "plot"), ("log", "compare"), ("report",)):  # fmt: skip
        r = invoke(*cmd, "--help")
        assert r.exit_code == 0 and "Example" in r.output, cmd


def test_parquet_export_needs_pyarrow_or_round_trips(sim_log: Path, tmp_path: Path) -> None:
    r = invoke("log", "export", str(sim_log), "--format", "parquet", "-o", str(tmp_path),
               "--topics", "/leader/state")  # fmt: skip
    try:
        import pyarrow.parquet as pq
    except ImportError:
        assert r.exit_code == 2 and "pyarrow" in r.output
        return
    assert r.exit_code == 0
    t = pq.read_table(tmp_path / "leader.state.parquet").to_pylist()
    msgs = list(iter_messages(sim_log, ["/leader/state"]))
    assert [row["p_m"] for row in t] == [m.data["p_m"] for m in msgs]


def test_report_renders_in_headless_chromium(sim_log: Path, tmp_path: Path) -> None:
    import shutil
    import subprocess

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("no Chromium on this machine (Debian package 'chromium')")
    out = tmp_path / "report.html"
    assert invoke("report", str(sim_log), "-o", str(out)).exit_code == 0
    shot = tmp_path / "shot.png"
    subprocess.run(
        [exe, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         "--window-size=1200,1600", f"--screenshot={shot}", out.as_uri()],
        check=True, capture_output=True, timeout=120,
    )  # fmt: skip
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[:2] == (1600, 1200)
    # Not a blank page: the tables and the first figures put ink on it.
    ink = (img[:, :, :3].mean(axis=2) < 0.5).mean()
    assert ink > 0.01, ink


def test_replay_onto_zenoh_delivers_every_frame_under_its_key(bus_log: Path) -> None:
    import time

    from nvsc.logtools import replay_frames
    from nvsc.replay import replay
    from nvsc.runtime.busspec import free_port
    from transport.base import open_transport

    ep = f"tcp/127.0.0.1:{free_port()}"
    tx = open_transport("zenoh", prefix="nvsc/replaytest", listen=[ep])
    rx = open_transport("zenoh", prefix="nvsc/replaytest", connect=[ep])
    try:
        t_end = time.monotonic() + 10  # wait until the subscriber is connected
        while time.monotonic() < t_end:
            tx.send(0x010, bytes(4))
            if rx.recv(0.1) is not None:
                break
        while rx.recv(0.2) is not None:
            pass
        rep = replay(tx, lambda: replay_frames(bus_log, ("ctrl",)), rate=4.0)
        got = []
        while (f := rx.recv(0.5)) is not None:
            got.append((f.can_id, f.data))
    finally:
        rx.close()
        tx.close()
    want = [(m.data["id"], bytes.fromhex(m.data["data"]))
            for m in iter_messages(bus_log, ["/bus/raw"]) if m.data["side"] == "ctrl"]  # fmt: skip
    assert rep.frames == len(want)
    assert got == want


def test_an_asc_header_keeps_its_milliseconds_below_100(tmp_path: Path) -> None:
    """python-can writes 94 ms as ".94" (read back as 940 ms); the run's header has ".094"."""
    from nvsc.logtools import _run_asc_writer

    p = tmp_path / "a.asc"
    w = _run_asc_writer()(str(p), 1797868936.094)
    w.on_message_received(can.Message(timestamp=1797868936.0948, arbitration_id=0x100,
                                      data=b"12345678", is_extended_id=False))  # fmt: skip
    w.stop()
    assert p.read_text().splitlines()[0].endswith(":16.094 2026") or ".094 " in p.read_text()
    got = next(iter(can.ASCReader(str(p), relative_timestamp=False))).timestamp
    assert abs(got - 1797868936.0948) < 1e-6
