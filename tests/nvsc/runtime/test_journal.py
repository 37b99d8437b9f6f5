"""Node journals survive a killed writer; the run clock paces by absolute deadlines."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from nvsc.errors import LogError
from nvsc.runtime.clock import RunClock
from nvsc.runtime.journal import CHUNK_BYTES, Journal, read_journal


def test_finished_journal_round_trips(tmp_path: Path) -> None:
    j = Journal(tmp_path / "a.mcap", {"role": "plant", "index": 2})
    for k in range(100):
        j.write("/tick", 1000 + k, {"k": k, "x": [k * 0.5, 1.0, -2.0]})
    j.close()
    d = read_journal(tmp_path / "a.mcap")
    assert d.complete and d.meta == {"role": "plant", "index": "2"}
    assert [r["k"] for _, r in d.get("/tick")] == list(range(100))
    assert [t for t, _ in d.get("/tick")] == [1000 + k for k in range(100)]


def test_killed_writer_loses_at_most_one_chunk(tmp_path: Path) -> None:
    p = tmp_path / "b.mcap"
    j = Journal(p, {"role": "controller"})
    n = 5000
    for k in range(n):
        j.write("/tick", k, {"k": k, "pad": "x" * 40})
    # No close(): what a kill -9 leaves. Every write so far reached the OS unbuffered, so
    # a copy of the file now is what the disk would hold; cut it mid-record as well.
    raw = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[:-7])
    d = read_journal(cut)
    assert not d.complete
    ks = [r["k"] for _, r in d.get("/tick")]
    assert ks == list(range(len(ks)))
    per_msg = len(raw) / n
    assert n - len(ks) <= CHUNK_BYTES / per_msg * 1.5 + 1


def test_unreadable_journal_is_one_clear_error(tmp_path: Path) -> None:
    p = tmp_path / "junk.mcap"
    p.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match=r"junk\.mcap"):
        read_journal(p)


def test_clock_maps_run_time_and_scales_with_speed() -> None:
    t0 = time.time_ns() + 50_000_000
    c = RunClock.start(t0, speed=4.0)
    assert c.run_of(c.mono_of(1_000_000_000)) == 1_000_000_000
    assert c.mono_of(4_000_000_000) - c.mono_of(0) == 1_000_000_000
    late = c.sleep_until(0)
    assert 0 <= late < 50_000_000
    assert c.now_run_ns() >= 0


def test_threads_sharing_a_journal_never_corrupt_it(tmp_path: Path) -> None:
    # The logger node writes from two threads (one per proxy side) and the node's life
    # cycle writes /start beside them: interleaved records once cut a run's journal short.
    import sys
    import threading

    p = tmp_path / "shared.mcap"
    j = Journal(p, {"role": "logger"}, flush_interval_ns=1_000)
    n = 4000
    go = threading.Barrier(3)

    def writer(topic: str) -> None:
        go.wait()
        for k in range(n):
            j.write(topic, k + 1, {"k": k, "pad": "x" * (k % 50)})

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        ts = [threading.Thread(target=writer, args=(f"/t{i}",)) for i in range(3)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
    finally:
        sys.setswitchinterval(old)
    j.close()
    d = read_journal(p)
    assert d.complete
    assert [len(d.get(f"/t{i}")) for i in range(3)] == [n, n, n]
    assert [r["k"] for _, r in d.get("/t1")] == list(range(n))
