"""``check_log``: a clean log passes; each kind of damage is found and named."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer

from nvsc.errors import LogError
from nvsc.logcheck import check_log
from nvsc.mcaplog import iter_messages, write_simulation
from nvsc.metrics import History, compute_metrics
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import dump_toml, load_scenario


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sc = load_scenario("paper-dos", ["scenario.duration_s=2", "metrics.window_s=[]"], env={})
    setup = build_setup(sc)
    res = simulate(setup)
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    write_simulation(path, res, compute_metrics(setup, History.of(res), res.wall_s), dump_toml(sc))
    return path


def _mcap(path: Path, messages: list[tuple[int, bytes]], schema: dict | None = None) -> Path:
    with path.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("T", "jsonschema", json.dumps(
            schema or {"type": "object", "properties": {"a": {"type": "number"}}}).encode())  # fmt: skip
        cid = w.register_channel("/t", "json", sid)
        for seq, (t, data) in enumerate(messages):
            w.add_message(cid, t, data, t, seq)
        w.finish()
    return path


def test_a_simulation_log_is_clean(sim_log: Path) -> None:
    c = check_log(sim_log)
    assert c.problems == () and c.ok
    assert c.messages == sum(1 for _ in iter_messages(sim_log)) and c.chunks >= 1


def test_messages_out_of_order_and_an_unsorted_index(tmp_path: Path) -> None:
    c = check_log(_mcap(tmp_path / "a.mcap", [(2, b'{"a":1}'), (1, b'{"a":2}'), (3, b'{"a":3}')]))
    assert c.out_of_order == 1
    assert any("1 messages are out of log-time order" in q for q in c.problems)
    assert any("message index of channel 1 is not sorted" in q for q in c.problems)


def test_foxglove_schema_and_json_problems(tmp_path: Path) -> None:
    union = {"type": "object", "properties": {"a": {"type": ["number", "null"]}}}
    c = check_log(_mcap(tmp_path / "a.mcap", [(1, b'{"a":NaN}'), (2, b'{"a":null}')], union))
    assert c.problems == (
        "/t at 1 ns: JSON.parse refuses it (NaN is not JSON)",
        'schema T (/t): Foxglove cannot parse it: T.a: unsupported type ["number", "null"]',
    )


def test_a_flipped_byte_in_a_chunk(sim_log: Path, tmp_path: Path) -> None:
    raw = bytearray(sim_log.read_bytes())
    raw[len(raw) // 3] ^= 0xFF  # inside the data section's chunks
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    c = check_log(bad)
    assert not c.ok
    assert any("cannot decompress" in q or "CRC mismatch" in q for q in c.problems), c.problems


def test_a_cut_file(sim_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(sim_log.read_bytes()[: sim_log.stat().st_size // 2])
    c = check_log(cut)
    assert c.problems[0].startswith("no closing magic")
    assert any(q.startswith("no DataEnd record") for q in c.problems)


def test_not_mcap_at_all(tmp_path: Path) -> None:
    f = tmp_path / "a.mcap"
    f.write_text("hello")
    with pytest.raises(LogError, match="no MCAP magic"):
        check_log(f)
    with pytest.raises(LogError, match="not a regular file"):
        check_log(tmp_path)
