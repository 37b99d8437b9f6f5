"""Bad input everywhere: every user mistake is one line on stderr naming the file, option or
key at fault, with exit code 2, and never a traceback.

(a) MCAP files given to ``nvsc log ...`` and ``nvsc report``: missing, a directory, empty,
random bytes, text, foreign (the plain ``mcap`` library, no nvsc metadata), truncated at
several offsets, a flipped byte, unreadable, and nvsc-looking files whose content is wrong;
plus a property test of random truncations, byte flips and splices. ``nvsc log info`` reads
an unfinished (truncated) file up to its cut: that is its designed behaviour, kept.

(b) Command-line options of ``simulate``, ``run``, ``node``, ``log ...``, ``report``,
``scenarios`` and ``check``. No test here starts a bus run: the supervisor is replaced by a
stub that fails the test if it is ever constructed, and no zenoh session is opened.
"""

from __future__ import annotations

import json
import os
import random
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner, Result
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer

from nvsc.mcaplog import write_simulation
from nvsc.metrics import History, compute_metrics
from nvsc.setup import build_setup
from nvsc.sim import simulate
from nvsc_cli.main import cli
from scenarios import dump_toml, load_scenario

SHORT = ("scenario.duration_s=1", "metrics.window_s=[0.5,1]")
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "80"))


def invoke(*args: str) -> Result:
    """Run ``nvsc ARGS`` in process; exceptions stay in ``result.exception``."""
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None})


def assert_one_line_error(r: Result, *needles: str, code: int = 2) -> None:
    """Exit ``code``, no traceback, exactly one non-empty line of output containing
    every needle."""
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code == code, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    assert lines[0].startswith("nvsc: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])


def assert_clean(r: Result, name: str) -> None:
    """Success, or a one-line error naming ``name``: never a traceback."""
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    if r.exit_code != 0:
        assert_one_line_error(r, name)


@pytest.fixture(autouse=True)
def no_bus_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail if a test would start a bus run or open a zenoh session."""
    import nvsc.runtime.supervisor as supervisor
    import transport.base as base

    def no_supervisor(*_a: Any, **_k: Any) -> None:
        raise AssertionError("a bus run was started")

    real = base.open_transport

    def no_zenoh(name: str, **config: Any) -> Any:
        if name != "can":
            raise AssertionError(f"a {name} session was opened")
        return real(name, **config)

    monkeypatch.setattr(supervisor, "Supervisor", no_supervisor)
    monkeypatch.setattr(base, "open_transport", no_zenoh)


# ---------------------------------------------------------------------------------------
# Logs to spoil


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 1 s simulation log (by the CLI) and a bus-like log with raw frames (written
    directly, so that no bus run is needed)."""
    d = tmp_path_factory.mktemp("logs")
    sim = d / "sim.mcap"
    r = invoke("simulate", "paper-nodos", *(a for s in SHORT for a in ("--set", s)), "-o", str(sim))
    assert r.exit_code == 0, r.output
    sc = load_scenario("paper-nodos", SHORT, env={})
    setup = build_setup(sc)
    res = simulate(setup)
    m = compute_metrics(setup, History.of(res), res.wall_s)

    def raw(w: Any) -> list[list[Any]]:
        cid = w.channel("/bus/raw", "nvsc.RawFrame")
        return [[(t, cid, {"side": ("ctrl", "plant")[k % 2], "id": 0x100 + k,
                           "data": f"{k:02x}" * 8, "t_mono_ns": t})
                 for k, t in enumerate(res.t_ns[:40].tolist())]]  # fmt: skip

    bus = d / "bus.mcap"
    write_simulation(bus, res, m, dump_toml(sc), source="run", extra=raw,
                     meta={"transport": "can"})  # fmt: skip
    return {"sim": sim, "bus": bus, "metrics": m}


def _data_end(path: Path) -> int:
    """Offset just past the last chunk: a cut from here on keeps every message."""
    with path.open("rb") as fh:
        s = make_reader(fh).get_summary()
    assert s is not None
    return max(c.chunk_start_offset + c.chunk_length for c in s.chunk_indexes)


def _summary_start(path: Path) -> int:
    raw = path.read_bytes()
    start = int.from_bytes(raw[-8 - 29 + 9 : -8 - 29 + 17], "little")  # the footer's first field
    assert 0 < start < len(raw)
    return start


def _zstd_frame(path: Path) -> int:
    """Offset of the first chunk's zstd frame (its magic number)."""
    raw = path.read_bytes()
    i = raw.find(b"\x28\xb5\x2f\xfd")
    assert i > 0
    return i


def _foreign(p: Path, chunked: bool = True) -> None:
    with p.open("wb") as fh:
        w = Writer(fh, use_chunking=chunked)
        w.start(profile="ros2", library="someone else")
        sid = w.register_schema("std_msgs/String", "jsonschema", b"{}")
        cid = w.register_channel("/chatter", "json", sid)
        for t in range(5):
            w.add_message(cid, t, b'{"data": "hi"}', t)
        w.add_metadata("other", {"k": "v"})
        w.finish()


BAD_KINDS = ["missing", "directory", "empty", "random", "text", "foreign", "foreign-unchunked",
             "cut-8", "cut-30", "cut-200", "cut-5000", "cut-half", "cut-before-data-end",
             "cut-summary", "cut-footer", "cut-last-byte", "flip-middle", "flip-zstd-frame",
             "flip-summary", "doubled"]  # fmt: skip


def _make_bad(kind: str, good: Path, d: Path) -> Path:
    p = d / f"{kind}.mcap"
    raw = good.read_bytes()
    n = len(raw)
    if kind == "missing":
        return p
    if kind == "directory":
        p.mkdir()
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "random":
        p.write_bytes(random.Random(4).randbytes(4096))
    elif kind == "text":
        p.write_text("time,p_m\n0,1.5\n")
    elif kind.startswith("foreign"):
        _foreign(p, chunked=kind == "foreign")
    elif kind.startswith("cut-"):
        end = _data_end(good)
        at = {"cut-8": 8, "cut-30": 30, "cut-200": 200, "cut-5000": 5000, "cut-half": n // 2,
              "cut-before-data-end": end - 1, "cut-summary": end + 40, "cut-footer": n - 20,
              "cut-last-byte": n - 1}[kind]  # fmt: skip
        p.write_bytes(raw[:at])
    elif kind.startswith("flip-"):
        b = bytearray(raw)
        i = {"flip-middle": n // 2, "flip-zstd-frame": _zstd_frame(good),
             "flip-summary": _summary_start(good) + 10}[kind]  # fmt: skip
        b[i] ^= 0xFF
        p.write_bytes(bytes(b))
    elif kind == "doubled":  # two files end to end: the second's magic in the middle
        p.write_bytes(raw + raw)
    return p


def _readable_through(kind: str) -> bool:
    """Truncations ``log info`` reads through: the cut comes after the last chunk."""
    return kind in ("cut-summary", "cut-footer", "cut-last-byte")


#: Damage ``log info`` cannot see: it reads the summary and metadata only (fast on any size),
#: never the chunks.
IN_CHUNKS = ("flip-middle", "flip-zstd-frame")


LOG_COMMANDS = {
    "info": ("log", "info", "{f}"),
    "info-json": ("log", "info", "{f}", "--json"),
    "export": ("log", "export", "{f}", "-o", "{out}"),
    "export-can": ("log", "export", "{f}", "-o", "{out}", "--can-format", "asc"),
    "replay": ("log", "replay", "{f}", "--can-interface", "virtual", "--ignore-timestamps"),
    "rerun": ("log", "rerun", "{f}"),
    "plot": ("log", "plot", "{f}", "-o", "{out}"),
    "compare-a": ("log", "compare", "{f}", "{good}", "-o", "{out}"),
    "compare-b": ("log", "compare", "{good}", "{f}", "-o", "{out}"),
    "report": ("report", "{good}", "{f}", "-o", "{out}.html"),
}


def _args(cmd: str, f: Path, good: Path, out: Path) -> list[str]:
    return [a.format(f=f, good=good, out=out) for a in LOG_COMMANDS[cmd]]


@pytest.mark.parametrize("cmd", list(LOG_COMMANDS))
@pytest.mark.parametrize("kind", BAD_KINDS)
def test_bad_log_files_are_one_line_exit_2(
    logs: dict[str, Any], tmp_path: Path, kind: str, cmd: str
) -> None:
    p = _make_bad(kind, logs["sim"], tmp_path)
    r = invoke(*_args(cmd, p, logs["sim"], tmp_path / "out"))
    if cmd.startswith("info") and _readable_through(kind):
        # An unfinished file: read through up to the cut, not refused.
        assert r.exit_code == 0, r.output
        if cmd == "info":
            assert "summary    missing" in r.output and "/vehicle/5/estimator" in r.output
        else:
            i = json.loads(r.output)
            assert not i["summary_present"] and i["channels"]["/leader/state"]["messages"] == 100
        return
    if cmd.startswith("info") and kind in IN_CHUNKS:
        assert r.exit_code == 0, r.output
        return
    assert_one_line_error(r, p.name)


def test_truncated_bus_log_export_can_is_refused(logs: dict[str, Any], tmp_path: Path) -> None:
    raw = logs["bus"].read_bytes()
    p = tmp_path / "bus-cut.mcap"
    p.write_bytes(raw[: len(raw) - 50])
    r = invoke("log", "export", str(p), "-o", str(tmp_path / "o"), "--can-format", "blf")
    assert_one_line_error(r, p.name, "truncated")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
@pytest.mark.parametrize("cmd", list(LOG_COMMANDS))
def test_unreadable_log_is_one_line(logs: dict[str, Any], tmp_path: Path, cmd: str) -> None:
    p = tmp_path / "secret.mcap"
    p.write_bytes(logs["sim"].read_bytes())
    p.chmod(0)
    try:
        r = invoke(*_args(cmd, p, logs["sim"], tmp_path / "out"))
    finally:
        p.chmod(0o600)
    assert_one_line_error(r, p.name, "cannot read")


def test_good_logs_still_work(logs: dict[str, Any], tmp_path: Path) -> None:
    """The checks refuse bad files only: both logs go through every reader."""
    for name in ("sim", "bus"):
        p = logs[name]
        for cmd in ("info", "export", "replay", "rerun"):
            r = invoke(*_args(cmd, p, p, tmp_path / name))
            assert r.exit_code == 0, (cmd, r.output)
    r = invoke("log", "export", str(logs["bus"]), "-o", str(tmp_path / "can"), "--can-format",
               "log")  # fmt: skip
    assert r.exit_code == 0 and (tmp_path / "can" / "bus_raw_plant.log").exists(), r.output


# ---------------------------------------------------------------------------------------
# nvsc-looking files with wrong content (valid MCAP, CRCs right)

NV_META = {"version": "0.1.0", "schema_version": "1", "source": "simulate",
           "scenario": "crafted", "seed": "0"}  # fmt: skip
LEADER = {"p_m": 0.0, "v_mps": 1.0, "a_mps2": 0.0, "f0_mps3": 0.0}


def _crafted(
    p: Path, messages: list[tuple[str, str, bytes]], meta: dict[str, dict[str, str]], source: str
) -> Path:
    with p.open("wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("nvsc", {**NV_META, "source": source})
        for name, values in (meta or {}).items():
            w.add_metadata(name, values)
        sids: dict[str, int] = {}
        cids: dict[str, int] = {}
        for k, (topic, schema, data) in enumerate(messages):
            if schema not in sids:
                sids[schema] = w.register_schema(schema, "jsonschema", b"{}")
            if topic not in cids:
                cids[topic] = w.register_channel(topic, "json", sids[schema])
            w.add_message(cids[topic], k * 10_000_000, data, k * 10_000_000)
        w.finish()
    return p


def _j(o: Any) -> bytes:
    return json.dumps(o).encode()


def _leader(n: int = 3) -> list[tuple[str, str, bytes]]:
    return [("/leader/state", "nvsc.LeaderState", _j(LEADER))] * n


def _raw(**kw: Any) -> list[tuple[str, str, bytes]]:
    frame = {"side": "plant", "id": 0x101, "data": "00" * 8, "t_mono_ns": 0, **kw}
    return [("/bus/raw", "nvsc.RawFrame", _j(frame))]


#: name -> (messages, metadata, source, {command: needle of its error}); every other command
#: may succeed or fail, but cleanly.
CRAFTED: dict[str, tuple[Any, Any, str, dict[str, str]]] = {
    "not-json": ([("/leader/state", "nvsc.LeaderState", b"{nope")], None, "simulate",
                 {"export": "/leader/state", "plot": "not a JSON message"}),
    "not-utf8": ([("/leader/state", "nvsc.LeaderState", b'{"p_m": "\xff"}')], None, "simulate",
                 {"export": "/leader/state"}),
    "not-object": ([("/leader/state", "nvsc.LeaderState", b"[1, 2]")], None, "simulate",
                   {"export": "expected object, got array", "replay": "/leader/state"}),
    "missing-field": ([("/leader/state", "nvsc.LeaderState", _j({"p_m": 1.0}))], None,
                      "simulate", {"export": "v_mps: missing", "plot": "v_mps: missing"}),
    "wrong-type": ([("/leader/state", "nvsc.LeaderState", _j({**LEADER, "p_m": "far"}))], None,
                   "simulate", {"plot": "p_m: expected number, got string"}),
    "bool-for-number": ([("/leader/state", "nvsc.LeaderState", _j({**LEADER, "v_mps": True}))],
                        None, "simulate", {"replay": "v_mps: expected number, got boolean"}),
    "wrong-schema": ([("/leader/state", "nvsc.VehicleState",
                       _j({"vehicle": 1, "p_m": 0, "v_mps": 0, "a_mps2": 0}))], None, "simulate",
                     {"export": "expected 'nvsc.LeaderState'"}),
    "short-vector": ([*_leader(), ("/vehicle/1/estimator", "nvsc.Estimator", _j(
        {"vehicle": 1, "fhat_mps3": 0, "f_true_mps3": 0, "eta_norm": 0, "uhat": [0, 0],
         "u_d": [0, 0, 0], "eo": [0, 0, 0], "frozen": False}))], None, "simulate",
        {"export": "uhat: expected 3..3 items, got 2"}),
    "vehicle-field-disagrees": ([*_leader(), ("/vehicle/1/state", "nvsc.VehicleState",
        _j({"vehicle": 7, "p_m": 0, "v_mps": 0, "a_mps2": 0}))], None, "simulate", {}),
    "fields-change": ([("/custom", "my.Thing", _j({"a": 1})),
                       ("/custom", "my.Thing", _j({"b": 2}))],
                      None, "simulate", {"export": "than its channel's first message"}),
    "nasty-topic": ([("/../../escape\x00/../x", "my.Thing", _j({"a": 1}))], None, "simulate", {}),
    "raw-side-escapes": (_raw(side="../../escape"), None, "run",
                         {"export-can": "neither ctrl nor plant", "replay": "side"}),
    "raw-not-hex": (_raw(data="zz"), None, "run", {"export-can": "is not hex"}),
    "raw-id-too-big": (_raw(id=5000), None, "run", {"export-can": "11-bit", "replay": "11-bit"}),
    "raw-too-long": (_raw(data="00" * 9), None, "run", {"export-can": "at most 8"}),
    "raw-id-string": (_raw(id="0x101"), None, "run", {"replay": "id: expected integer"}),
    "metrics-not-json": (_leader(), {"run": {"metrics": "{", "windows": "[]"}}, "simulate",
                         {"info": "metadata run.metrics: not JSON"}),
    "metrics-wrong-shape": (_leader(), {"run": {"metrics": '{"scenario": "x"}', "windows": "[]"}},
                            "simulate", {"info": "metadata run.metrics: seed: missing"}),
    "windows-not-list": (_leader(), {"run": {"metrics": "METRICS", "windows": '{"a": 1}'}},
                         "simulate", {"info": "metadata run.windows: expected array"}),
    "windows-bad-entry": (_leader(), {"run": {"metrics": "METRICS", "windows": "[{}]"}},
                          "simulate", {"info": "metadata run.windows: 0.vehicle: missing"}),
    "events-bad": (_leader(), {"run": {"metrics": "METRICS", "windows": "[]"},
                               "plant_events": {"json": "[1]"}}, "run",
                   {"info": "metadata plant_events.json: 0: expected object"}),
    "metrics-message-bad": ([*_leader(), ("/run/metrics", "nvsc.Metrics", _j({"seed": "x"}))],
                            None, "simulate",
                            {"info": "/run/metrics", "rerun": "no embedded scenario"}),
    "metrics-vehicles-differ": ([*_leader(), ("/run/metrics", "nvsc.Metrics", b"BADVEHICLES")],
                                None, "simulate", {"info": "not the vehicles of min_gap_m"}),
    "scenario-not-toml": ([*_leader(), ("/run/metrics", "nvsc.Metrics", b"METRICS")],
                          {"scenario": {"toml": "[scenario\nname ="}}, "simulate",
                          {"rerun": "embedded scenario"}),
    "scenario-bad-key": ([*_leader(), ("/run/metrics", "nvsc.Metrics", b"METRICS")],
                         {"scenario": {"toml": "[controller]\nk_uu = 1\n"}}, "simulate",
                         {"rerun": "embedded scenario: controller.k_uu"}),
    "skeleton": ([], None, "simulate", {"export": "holds no message", "plot": "/leader/state",
                                        "report": "no recorded metrics", "rerun": "no embedded"}),
}  # fmt: skip


def _fill(raw: bytes, metrics: dict[str, Any]) -> bytes:
    bad = {**metrics, "chattering_index": {"9": 0.0}}
    return raw.replace(b"BADVEHICLES", _j(bad)).replace(b"METRICS", _j(metrics))


#: Each crafted log against the readers; plot and report only where they must fail (where
#: they succeed they draw figures: slow, and not about bad input).
CRAFTED_RUNS = [(case, cmd) for case, (_, _, _, expect) in CRAFTED.items()
                for cmd in ("info", "export", "export-can", "replay", "rerun", "plot", "report")
                if cmd not in ("plot", "report") or cmd in expect]  # fmt: skip


@pytest.mark.parametrize(("case", "cmd"), CRAFTED_RUNS)
def test_crafted_logs_fail_cleanly(
    logs: dict[str, Any], tmp_path: Path, case: str, cmd: str
) -> None:
    messages, meta, source, expect = CRAFTED[case]
    m = logs["metrics"]
    msgs = [(t, s, _fill(d, m)) for t, s, d in messages]
    meta = {k: {kk: _fill(v.encode(), m).decode() for kk, v in vals.items()}
            for k, vals in (meta or {}).items()}  # fmt: skip
    p = _crafted(tmp_path / f"{case}.mcap", msgs, meta, source)
    out = tmp_path / "out"
    r = invoke(*_args(cmd, p, logs["sim"], out))
    if cmd in expect:
        assert_one_line_error(r, p.name, expect[cmd])
    else:
        assert_clean(r, p.name)
    if out.exists():  # nothing written outside the output directory
        assert all(out in f.parents for f in out.rglob("*"))
        assert not (tmp_path / "escape").exists() and not (tmp_path.parent / "escape").exists()


def test_export_keeps_channels_whose_file_names_collide(tmp_path: Path) -> None:
    msgs = [("/a/b", "my.T", _j({"x": 1})), ("/a.b", "my.T", _j({"x": 2}))]
    p = _crafted(tmp_path / "collide.mcap", msgs, {}, "simulate")
    r = invoke("log", "export", str(p), "-o", str(tmp_path / "o"))
    assert r.exit_code == 0, r.output
    assert sorted(f.name for f in (tmp_path / "o").iterdir()) == ["a.b.csv", "a.b~2.csv"]


# ---------------------------------------------------------------------------------------
# Property: random damage never gives a traceback


@st.composite
def damage(draw: st.DrawFn, n: int) -> list[tuple[str, int, int, int]]:
    at = st.integers(0, n - 1)
    ops = st.one_of(
        st.tuples(st.just("cut"), at, st.just(0), st.just(0)),
        st.tuples(st.just("flip"), at, st.integers(1, 255), st.just(0)),
        st.tuples(st.just("splice"), at, at, st.integers(1, 4096)),
    )
    return draw(st.lists(ops, min_size=1, max_size=4))


def _apply(raw: bytes, ops: list[tuple[str, int, int, int]]) -> bytes:
    b = bytearray(raw)
    for op, i, x, length in ops:
        if not b:
            break
        i %= len(b)
        if op == "cut":
            del b[i:]
        elif op == "flip":
            b[i] ^= x
        else:  # copy length bytes from x to i (a splice, as a bad copy or merge makes)
            x %= len(b)
            b[i:i] = b[x : x + length]
    return bytes(b)


@pytest.fixture(scope="module")
def small_log(logs: dict[str, Any]) -> bytes:
    return logs["sim"].read_bytes()


SLOW_OK = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=SLOW_OK)
@given(data=st.data())
def test_damaged_logs_never_give_a_traceback(small_log: bytes, data: st.DataObject) -> None:
    ops = data.draw(damage(len(small_log)))
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "damaged.mcap"
        p.write_bytes(_apply(small_log, ops))
        for args in (("log", "info", str(p)), ("log", "export", str(p), "-o", f"{d}/out")):
            r = CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None})
            assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
            if r.exit_code != 0:
                assert_one_line_error(r, "damaged.mcap")


# ---------------------------------------------------------------------------------------
# Command-line options


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory, logs: dict[str, Any]) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("files")
    bad_cfg = d / "bad.json5"
    bad_cfg.write_text("{mode: ")
    far_cfg = d / "far.json5"
    far_cfg.write_text('{connect: {endpoints: ["tcp/192.0.2.1:7447"]}, '
                       'scouting: {multicast: {enabled: false}}}')  # fmt: skip
    scout_cfg = d / "scout.json5"
    scout_cfg.write_text('{connect: {endpoints: ["tcp/127.0.0.1:7447"]}}')
    peer_cfg = d / "peer.json5"
    peer_cfg.write_text("{scouting: {multicast: {enabled: false}}}")
    a_file = d / "a-file"
    a_file.write_text("x")
    return {"bad_cfg": bad_cfg, "far_cfg": far_cfg, "scout_cfg": scout_cfg, "peer_cfg": peer_cfg,
            "file": a_file, "dir": d, "log": logs["sim"]}  # fmt: skip


RUN = ("run", "paper-nodos")
ZRUN = (*RUN, "--transport", "zenoh")
REPLAY = ("log", "replay", "{log}")
ZREPLAY = (*REPLAY, "--transport", "zenoh")
EXPORT = ("log", "export", "{log}", "-o", "{dir}/x")

#: (arguments, what the one line must name)
BAD_OPTIONS: list[tuple[tuple[str, ...], str]] = [
    # the top level and scenario-loading commands
    (("--bogus",), "--bogus"),
    (("nope",), "nope"),
    (("simulate",), "SCENARIO"),
    (("simulate", "no-such-scenario"), "no-such-scenario"),
    (("simulate", "{dir}"), "files"),
    (("simulate", ""), "SCENARIO: an empty name"),
    (("simulate", "paper-nodos", "--seed", "abc"), "--seed"),
    (("simulate", "paper-nodos", "--seed", "1.5"), "--seed"),
    (("simulate", "paper-nodos", "--seed", "-1"), "--seed"),
    (("simulate", "paper-nodos", "--seed", str(2**70)), "--seed"),
    (("simulate", "paper-nodos", "--set", "novalue"), "--set: novalue"),
    (("simulate", "paper-nodos", "--set", "=3"), "--set"),
    (("simulate", "paper-nodos", "--set", "a..b=3"), "--set: a..b"),
    (("simulate", "paper-nodos", "--set", "scenario.duration_s=nan"), "scenario.duration_s"),
    (("simulate", "paper-nodos", "--set", "scenario.duration_s=-1"), "scenario.duration_s"),
    (("simulate", "paper-nodos", "--set", "controller.k_u=[1,2]"), "controller.k_u"),
    (("simulate", "paper-nodos", "--set", "dos.links.9.duty_max=0.4"), "dos.links"),
    (("simulate", "paper-nodos", "-o", ""), "--output"),
    (("simulate", "paper-nodos", "-o", "{dir}/missing/x.mcap"), "--output"),
    (("simulate", "paper-nodos", "-o", "{file}/x.mcap"), "--output"),
    (("simulate", "paper-nodos", "-o", "{dir}"), "--output"),
    (("check", "paper-nodos", "--seed", "x"), "--seed"),
    (("check", "paper-nodos", "--set", "scenario.duration_s=0"), "scenario.duration_s"),
    (("check", "paper-nodos", "--bogus"), "--bogus"),
    (("scenarios", "nope"), "nope"),
    (("scenarios", "show", "nope"), "nope"),
    (("scenarios", "show", "paper-dos", "--seed", "-5"), "--seed"),
    (("scenarios", "show", "paper-dos", "--set", "dos.links.0.duty_max=nan"), "duty_max"),
    # nvsc run: refused before any node starts
    ((*RUN, "--speed", "nan"), "--speed"),
    ((*RUN, "--speed", "inf"), "--speed"),
    ((*RUN, "--speed", "0"), "--speed"),
    ((*RUN, "--speed", "-1"), "--speed"),
    ((*RUN, "--speed", "fast"), "--speed"),
    ((*RUN, "--seed", "-1"), "--seed"),
    ((*RUN, "--set", "bus.command_wait=0.3"), "bus.command_wait"),
    ((*RUN, "--transport", "udp"), "--transport"),
    ((*RUN, "--can-interface", "bogus"), "--can-channel"),
    (
        (*RUN, "--set", "bus.layout=shared", "--can-interface", "bogus", "--can-channel", "a,b"),
        "bogus",
    ),
    (
        (
            *RUN,
            "--set",
            "bus.layout=shared",
            "--can-interface",
            "socketcan",
            "--can-channel",
            "nvscno0,nvscno1",
        ),
        "nvscno0",
    ),
    (
        (*RUN, "--set", "bus.layout=shared", "--can-interface", "virtual", "--can-channel", "a"),
        "--can-channel",
    ),
    ((*RUN, "--can-interface", "virtual", "--can-channel", "a,b"), "12 channels"),
    ((*RUN, "--can-interface", "socketcan", "--can-channel", "c0,c1,c2"), "--can-channel"),
    (
        (*RUN, "--set", "bus.layout=per-vehicle", "--can-port", "40000,40001"),
        "12 channels need 12 ports",
    ),
    ((*RUN, "--set", "bus.layout=shared", "--can-port", "40000"), "CTRL,PLANT"),
    (
        (
            *RUN,
            "--set",
            "platoon.n_followers=33",
            "--set",
            "platoon.initial_position_error_m=[]",
            "--set",
            "platoon.initial_velocity_error_mps=[]",
            "--set",
            "bus.layout=shared",
        ),
        "at most 32",
    ),
    ((*RUN, "--can-interface", "virtual", "--can-channel", "a,"), "--can-channel"),
    (
        (
            *RUN,
            "--set",
            "bus.layout=shared",
            "--can-interface",
            "virtual",
            "--can-channel",
            "a,b,c",
        ),
        "--can-channel",
    ),
    ((*RUN, "--can-interface", "virtual", "--can-channel", "a,a"), "--can-channel"),
    ((*RUN, "--can-channel", "ff02::1,ff11::2"), "--can-channel"),
    ((*RUN, "--can-port", "1,x"), "--can-port"),
    ((*RUN, "--can-channel", "ff0e::1,ff0e::2"), "--can-channel"),
    ((*RUN, "--can-bitrate", "0"), "--can-bitrate"),
    ((*RUN, "--can-bitrate", "-500000"), "--can-bitrate"),
    ((*ZRUN, "--zenoh-connect", "nonsense"), "--zenoh-connect"),
    ((*ZRUN, "--zenoh-connect", "tcp/127.0.0.1"), "--zenoh-connect"),
    ((*ZRUN, "--zenoh-connect", "tcp/127.0.0.1:0"), "--zenoh-connect"),
    ((*ZRUN, "--zenoh-connect", "tcp/127.0.0.1:70000"), "--zenoh-connect"),
    ((*ZRUN, "--zenoh-connect", "tcp/127.0.0.1:٧٤"), "--zenoh-connect"),
    ((*ZRUN, "--zenoh-connect", "tcp/some-host:7447"), "--zenoh-connect"),
    ((*ZRUN, "--zenoh-connect", "tcp/192.0.2.1:7447"), "not on this host"),
    ((*ZRUN, "--zenoh-connect", "udp/[2001:db8::1]:7447"), "not on this host"),
    ((*ZRUN, "--zenoh-connect", "serial//dev/ttyS0"), "--zenoh-connect"),
    ((*ZRUN, "--zenoh-listen", "tcp/0.0.0.0:7447"), "not on this host"),
    ((*ZRUN, "--zenoh-listen", "tcp/[::]:0"), "not on this host"),
    ((*ZRUN, "--zenoh-mode", "router"), "--zenoh-mode"),
    ((*ZRUN, "--zenoh-config", "{dir}/none.json5"), "--zenoh-config"),
    ((*ZRUN, "--zenoh-config", "{bad_cfg}"), "bad.json5"),
    ((*ZRUN, "--zenoh-config", "{far_cfg}"), "not on this host"),
    ((*ZRUN, "--zenoh-config", "{scout_cfg}"), "scouting/multicast/enabled"),
    ((*ZRUN, "--zenoh-mode", "peer", "--zenoh-config", "{peer_cfg}"), "listen/endpoints"),
    ((*RUN, "-o", "{dir}/missing/run.mcap"), "--output"),
    ((*RUN, "-o", "{file}/run.mcap"), "--output"),
    ((*RUN, "-o", "{dir}"), "--output"),
    ((*RUN, "--keep-journals", "{file}"), "--keep-journals"),
    ((*RUN, "--keep-journals", "{file}/sub"), "--keep-journals"),
    ((*RUN, "--rt-priority", "100"), "--rt-priority"),
    ((*RUN, "--rt-priority", "-1"), "--rt-priority"),
    ((*RUN, "--bogus"), "--bogus"),
    (("node", "bogus", "paper-nodos"), "bogus"),
    (("node", "plant", "paper-nodos", "--index", "9"), "--index"),
    (("node", "plant", "paper-nodos", "--index", "1", "--speed", "nan"), "--speed"),
    (("node", "leader", "paper-nodos"), "--can-channel"),
    # nvsc log ... and nvsc report
    (("log", "info"), "PATH"),
    (("log", "info", "{log}", "--bogus"), "--bogus"),
    (("log", "nope"), "nope"),
    (("log", "export", "{log}"), "--output"),
    ((*EXPORT, "--format", "xml"), "--format"),
    ((*EXPORT, "--can-format", "trc"), "--can-format"),
    ((*EXPORT, "--start", "nan"), "--start"),
    ((*EXPORT, "--end", "inf"), "--end"),
    ((*EXPORT, "--start", "-1"), "--start"),
    ((*EXPORT, "--start", "1e300"), "--start"),
    ((*EXPORT, "--start", "0.8", "--end", "0.2"), "--start"),
    ((*EXPORT, "--start", "50"), "no message matches --start"),
    ((*EXPORT, "--topics", "/nothing/*"), "no message matches --topics"),
    (("log", "export", "{log}", "-o", "{file}"), "--output"),
    (("log", "export", "{log}", "-o", "{file}/sub"), "sub"),
    (("log", "plot", "{log}"), "--output"),
    (("log", "plot", "{log}", "-o", "{file}/sub"), "--output: cannot create"),
    (("log", "compare", "{log}", "{log}", "-o", "{file}/sub"), "--output: cannot create"),
    (("log", "compare", "{log}", "-o", "{dir}/c"), "B"),
    (("log", "rerun", "{log}", "--json", "--bogus"), "--bogus"),
    (("report", "-o", "{dir}/r.html"), "PATHS"),
    (("report", "{log}"), "--output"),
    (("report", "{log}", "-o", "{dir}"), "--output"),
    (("report", "{log}", "-o", "{dir}/missing/r.html"), "--output"),
    (("report", "{log}", "-o", "{file}/r.html"), "--output"),
    ((*REPLAY, "--transport", "udp"), "--transport"),
    ((*REPLAY, "--can-interface", "bogus"), "bogus"),
    ((*REPLAY, "--can-channel", "239.1.2.3"), "ff11"),
    ((*REPLAY, "--can-channel", "ff02::1"), "ff11"),
    ((*REPLAY, "--can-port", "0"), "--can-port"),
    ((*REPLAY, "--can-port", "70000"), "--can-port"),
    ((*REPLAY, "--rate", "nan"), "--rate"),
    ((*REPLAY, "--rate", "0"), "--rate"),
    ((*REPLAY, "--rate", "1000"), "--rate"),
    ((*REPLAY, "--loop", "0"), "--loop"),
    ((*REPLAY, "--start-offset", "nan"), "--start-offset"),
    ((*REPLAY, "--start-offset", "-1"), "--start-offset"),
    ((*REPLAY, "--start-offset", "1e300"), "--start-offset"),
    ((*REPLAY, "--side", "left"), "--side"),
    ((*ZREPLAY, "--zenoh-listen", "tcp/0.0.0.0:7447"), "not on this host"),
    ((*ZREPLAY, "--zenoh-listen", "nonsense"), "--zenoh-listen"),
    ((*ZREPLAY, "--zenoh-connect", "tcp/198.51.100.7:7447"), "not on this host"),
    ((*ZREPLAY, "--prefix", ""), "--prefix"),
    ((*ZREPLAY, "--prefix", "a/**"), "--prefix"),
    ((*ZREPLAY, "--prefix", "/a/b/"), "--prefix"),
    (("log", "recover", "{dir}/missing.mcap"), "missing.mcap"),
    (("log", "recover", "{dir}"), "files"),
    (("log", "recover", "{file}"), "a-file"),
    (("log", "recover", "{log}", "-o", "{log}"), "overwrite"),
    (("log", "recover", "{log}", "-o", "{dir}/missing/x.mcap"), "--output: cannot write in"),
]


def _ids() -> Iterator[str]:
    for args, _ in BAD_OPTIONS:
        yield " ".join(a.replace("{", "").replace("}", "") for a in args) or "(none)"


@pytest.mark.parametrize(("args", "needle"), BAD_OPTIONS, ids=list(_ids()))
def test_bad_options_are_one_line_exit_2(
    files: dict[str, Path], args: tuple[str, ...], needle: str
) -> None:
    fmt = {k: str(v) for k, v in files.items()}
    r = invoke(*(a.format(**fmt) for a in args))
    assert_one_line_error(r, needle.format(**fmt))


def test_binary_scenario_file_is_one_line(files: dict[str, Path]) -> None:
    assert_one_line_error(invoke("simulate", str(files["log"])), files["log"].name)


def test_recover_of_a_damaged_chunk_is_clean(logs: dict[str, Any], tmp_path: Path) -> None:
    p = _make_bad("flip-zstd-frame", logs["sim"], tmp_path)
    assert_clean(invoke("log", "recover", str(p), "-o", str(tmp_path / "r.mcap")), p.name)


@pytest.mark.parametrize("kind", ["empty", "random", "text", "cut-8"])
def test_recover_refuses_what_is_not_mcap(logs: dict[str, Any], tmp_path: Path, kind: str) -> None:
    p = _make_bad(kind, logs["sim"], tmp_path)
    assert_one_line_error(invoke("log", "recover", str(p), "-o", str(tmp_path / "r.mcap")), p.name)


def test_usage_errors_name_the_help_to_read() -> None:
    r = invoke("log", "export", "x.mcap")
    assert_one_line_error(r, "Missing option '-o' / '--output'", "log export --help")


def test_bus_dbc_is_resolved_and_checked_where_it_is_given(tmp_path: Path) -> None:
    """``bus.dbc`` is relative to the scenario file; a bad one is one line naming the file
    that set it, the key, the DBC and the message at fault."""
    from transport.frames import DBC_PATH

    good = DBC_PATH.read_text().replace("BO_ 769 Command_1:", "BO_ 1025 Command_1:")
    (tmp_path / "ok.dbc").write_text(good)
    (tmp_path / "clash.dbc").write_text(good.replace("BO_ 1025 Command_1:", "BO_ 770 Command_1:"))
    sc = tmp_path / "s.toml"
    sc.write_text('[bus]\ndbc = "ok.dbc"\n')
    r = invoke("scenarios", "show", str(sc))
    assert r.exit_code == 0 and f'dbc = "{(tmp_path / "ok.dbc").resolve()}"' in r.output, r.output
    sc.write_text('[bus]\ndbc = "clash.dbc"\n')
    r = invoke("simulate", str(sc))
    assert_one_line_error(r, "s.toml", "bus.dbc", "clash.dbc", "'Command_1'", "'Command_2'")
    sc.write_text('[bus]\ndbc = "missing.dbc"\n')
    assert_one_line_error(invoke("simulate", str(sc)), "s.toml", "bus.dbc", "missing.dbc")
    r = invoke("run", "paper-dos", "--set", f"bus.dbc={tmp_path / 'clash.dbc'}")
    assert_one_line_error(r, "--set", "bus.dbc", "both at 0x302")
    (tmp_path / "bin.dbc").write_bytes(bytes(range(256)))
    r = invoke("scenarios", "show", "paper-dos", "--set", f"bus.dbc={tmp_path / 'bin.dbc'}")
    assert_one_line_error(r, "bus.dbc", "binary")


def test_an_output_that_is_an_input_is_refused_and_left_intact(
    logs: dict[str, Any], tmp_path: Path
) -> None:
    scen = tmp_path / "s.toml"
    scen.write_text(dump_toml(load_scenario("paper-nodos", env={})))
    before = scen.read_bytes()
    for args in (["simulate", str(scen), "-o", str(scen)],
                 ["simulate", str(scen), "-o", str(tmp_path / "." / "s.toml")]):  # fmt: skip
        r = invoke(*args)
        assert_one_line_error(r, "--output", "is an input of this command")
        assert scen.read_bytes() == before
    log = tmp_path / "r.mcap"
    log.write_bytes(Path(logs["sim"]).read_bytes())
    r = invoke("report", str(log), "-o", str(log))
    assert_one_line_error(r, "--output", "is an input of this command")
    assert log.read_bytes() == Path(logs["sim"]).read_bytes()
    # A built-in scenario's name is no file: an output of that name is fine.
    r = invoke("simulate", "paper-nodos", "-o", str(tmp_path / "paper-nodos"))
    assert r.exit_code == 0, r.output
