"""What ``nvsc log`` does with a run's MCAP log: summarise, export, re-run.

Every function streams the file (through the MCAP index where the file has a summary), so
memory stays flat whatever the log's length. A missing, non-MCAP, truncated, corrupt or foreign
file is a :class:`~nvsc.errors.LogError` naming it; only :func:`log_info` reads an unfinished
(truncated) file, up to its cut.
"""

from __future__ import annotations

import csv
import fnmatch
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from nvsc.errors import ConfigError, FrameError, LogError, NvscError
from nvsc.mcaplog import (
    SCHEMAS,
    LogMessage,
    is_finished,
    iter_messages,
    metadata_json,
    metrics_of_message,
    read_metadata,
    read_summary,
)

NS = 1_000_000_000
#: Metrics that depend on the machine, not on the run.
TIMING_KEYS = ("wall_s", "real_time_factor")


def _last(path: Path, topic: str, truncated_ok: bool = False) -> dict[str, Any] | None:
    out = None
    for m in iter_messages(path, [topic], truncated_ok):
        out = m.data
    return out


def log_info(path: str | Path) -> dict[str, Any]:
    """Scenario, duration, channels (count, rate), attack windows, events, collisions, metrics.

    An unfinished file (no footer: an interrupted write) is read through up to its cut; one
    cut before its first complete chunk is a :class:`LogError`.
    """
    p = Path(path)
    meta = read_metadata(p, truncated_ok=True)
    finished = is_finished(p)
    summ = read_summary(p) if finished else None
    channels: dict[str, dict[str, Any]] = {}
    if summ is not None and summ.statistics is not None:
        st = summ.statistics
        t0, t1 = st.message_start_time, st.message_end_time
        by_id = {c.id: c for c in summ.channels.values()}
        schemas = {s.id: s.name for s in summ.schemas.values()}
        lost = sorted(set(st.channel_message_counts) - set(by_id))
        if lost:
            raise LogError(f"{p}: not a readable MCAP file: corrupt (its statistics count "
                           f"channel {lost[0]}, which its summary lacks)")  # fmt: skip
        for cid, n in sorted(st.channel_message_counts.items(), key=lambda kv: by_id[kv[0]].topic):
            ch = by_id[cid]
            channels[ch.topic] = {"messages": int(n), "schema": schemas.get(ch.schema_id, "")}
    else:  # no summary (an interrupted write): count by streaming
        t0 = t1 = None
        for m in iter_messages(p, truncated_ok=True):
            c = channels.setdefault(m.topic, {"messages": 0, "schema": m.schema})
            c["messages"] += 1
            t0 = m.log_time_ns if t0 is None else min(t0, m.log_time_ns)
            t1 = m.log_time_ns if t1 is None else max(t1, m.log_time_ns)
        if not finished and not channels:
            raise LogError(f"{p}: not a readable MCAP file: truncated before its first complete "
                           "chunk (no MCAP footer: an interrupted write?)")  # fmt: skip
    duration = ((t1 or 0) - (t0 or 0)) / NS
    for c in channels.values():
        c["rate_hz"] = round(c["messages"] / duration, 3) if duration > 0 else None
    if "run" in meta:  # finished logs: no need to read the messages
        windows = metadata_json(p, meta, "run", "windows", "nvsc.AttackWindow", many=True)
        metrics = metadata_json(p, meta, "run", "metrics", "nvsc.Metrics")
        events = (
            metadata_json(p, meta, "plant_events", "json", "nvsc.PlantEvent", many=True)
            if "plant_events" in meta
            else []
        )
    else:
        windows = [m.data for m in iter_messages(p, ["/dos/windows"], truncated_ok=True)]
        events = [m.data for m in iter_messages(p, ["/plant/events"], truncated_ok=True)]
        last = _last(p, "/run/metrics", truncated_ok=True)
        metrics = {} if last is None else metrics_of_message(last)
    nv = meta["nvsc"]
    return {
        "file": str(p),
        "source": nv.get("source"),
        "scenario": nv.get("scenario"),
        "seed": int(nv["seed"]) if nv.get("seed", "").isdigit() else nv.get("seed"),
        "transport": nv.get("transport") or None,
        "dead_nodes": [d for d in nv.get("dead_nodes", "").split(",") if d],
        # Bus runs: "held", or "not held: ..." (bus.max_miss_rate); None for simulations.
        "real_time": nv.get("real_time"),
        # Bus runs: which nodes shared a process, and other hosts' clocks (multi-host runs).
        "placement": nv.get("placement") or None,
        "layout": _layout_of(nv.get("bus", "")),
        "clock_offsets": json.loads(nv["clock_offsets"]) if nv.get("clock_offsets") else {},
        # Bus runs: the wall clock at run time zero (CAN exports are stamped from it).
        "run_start_utc": _utc(run_start_ns(p, meta)),
        "start_s": round((t0 or 0) / NS, 6),
        "end_s": round((t1 or 0) / NS, 6),
        "duration_s": round(duration, 6),
        "summary_present": summ is not None,
        "channels": channels,
        "attack_windows": windows,
        "plant_events": events,
        "collisions": metrics.get("collisions", []),
        "metrics": metrics,
    }


# ---------------------------------------------------------------------------------------
# Export


#: Channels of one nested object each, exported as one JSON row.
_SUMMARIES = ("nvsc.Metrics", "nvsc.BusMetrics")


def flatten(obj: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested fields as flat columns: vectors become ``name_0``, dicts ``name.key``."""
    out: dict[str, Any] = {}
    for k, v in obj.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, list):
            for i, item in enumerate(v):
                if isinstance(item, dict):
                    out.update(flatten(item, f"{key}_{i}."))
                else:
                    out[f"{key}_{i}"] = item
        else:
            out[key] = v
    return out


def _file_name(topic: str) -> str:
    # A topic comes from the file: it must never name a path outside the output directory.
    return re.sub(r"[^A-Za-z0-9_.-]", "_", topic.strip("/").replace("/", ".")) or "root"


Progress = Callable[[int, int | None], None]
"""``progress(done, total)``: how far a long operation is (``total`` None when unknown)."""


def _selected(path: Path, topics: str | None, start_s: float | None, end_s: float | None,
              progress: Progress | None = None) -> Iterator[Any]:  # fmt: skip
    lo = None if start_s is None else round(start_s * NS)
    hi = None if end_s is None else round(end_s * NS)
    wanted = None
    summ = read_summary(path)
    if summ is not None and topics is not None:  # let the index skip other channels' chunks
        wanted = sorted({c.topic for c in summ.channels.values()
                         if fnmatch.fnmatchcase(c.topic, topics)})  # fmt: skip
        if not wanted:
            return
    total = None
    if summ is not None and summ.statistics is not None:
        counts = summ.statistics.channel_message_counts
        total = sum(n for cid, n in counts.items()
                    if wanted is None or (cid in summ.channels
                                          and summ.channels[cid].topic in wanted))  # fmt: skip
    done = 0
    for m in iter_messages(path, wanted):
        done += 1
        if progress is not None and done % 1024 == 0:
            progress(done, total)
        if topics is not None and not fnmatch.fnmatchcase(m.topic, topics):
            continue
        if lo is not None and m.log_time_ns < lo:
            continue
        if hi is not None and m.log_time_ns > hi:
            continue
        yield m
    if progress is not None:
        progress(done, total)


def export(
    path: str | Path,
    fmt: str,
    out_dir: str | Path,
    topics: str | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    progress: Progress | None = None,
) -> list[Path]:
    """One table per channel (``csv``, ``ndjson`` or ``parquet``) in ``out_dir``.

    Columns: ``log_time_ns``, ``t_s`` (log time, s), then the message's fields flattened
    (their names carry their SI units). The ``/run/metrics`` and ``/run/bus`` objects are
    exported as one JSON row. Returns the files written.
    """
    p = Path(path)
    read_metadata(p)
    if fmt not in ("csv", "ndjson", "parquet"):
        raise LogError(f"unknown export format {fmt!r}; known: csv, ndjson, parquet")
    out = Path(out_dir)
    with staged(out) as tmp:
        if fmt == "parquet":
            written = _export_parquet(p, tmp, topics, start_s, end_s, progress)
        else:
            written = _export_text(p, fmt, tmp, topics, start_s, end_s, progress)
    return [out / f.name for f in written]


_STAGE = ".nvsc-export-"


@contextmanager
def staged(out: Path) -> Iterator[Path]:
    """A temporary directory in ``out`` whose files move into ``out`` when the block ends
    without an error, and are removed otherwise (with ``out`` itself if it was made for
    them): a failed export (a full disk, a bad message half-way) leaves nothing behind."""
    made = not out.exists()
    _mkdir(out)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=_STAGE, dir=out))
    except OSError as exc:
        raise LogError(f"{out}: cannot write: {exc.strerror or exc}") from exc
    try:
        yield tmp
        for f in sorted(tmp.iterdir()):
            os.replace(f, out / f.name)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if made:
            shutil.rmtree(out, ignore_errors=True)
        if isinstance(exc, OSError):
            shown = Path(*(x for x in out.parts if not x.startswith(_STAGE)))  # a nested stage's
            raise LogError(f"{shown}: cannot write: {exc.strerror or exc}") from exc
        raise
    shutil.rmtree(tmp, ignore_errors=True)


def _export_text(
    p: Path, fmt: str, out: Path, topics: str | None, start_s: float | None,
    end_s: float | None, progress: Progress | None,
) -> list[Path]:  # fmt: skip
    files: dict[str, tuple[TextIO, Any, Any]] = {}
    written: list[Path] = []
    try:
        for m in _selected(p, topics, start_s, end_s, progress):
            row: dict[str, Any] = {"log_time_ns": m.log_time_ns, "t_s": m.log_time_ns / NS}
            if fmt == "ndjson":
                row.update(_filled(m))
                ext = "ndjson"
            elif m.schema in _SUMMARIES:  # nested objects: one JSON row
                row["data"] = m.data
                ext = "json"
            else:
                row.update(flatten(_filled(m)))
                ext = "csv"
            f = files.get(m.topic)
            if f is None:
                fp = _unused(out, _file_name(m.topic), ext, written)
                fh = _create(fp)
                writer: Any = None
                if ext == "csv":
                    writer = csv.DictWriter(fh, fieldnames=list(row), lineterminator="\n")
                    writer.writeheader()
                files[m.topic] = f = (fh, writer, row.keys())
                written.append(fp)
            fh, writer, columns = f
            if writer is not None:
                if row.keys() != columns:
                    raise LogError(f"{p}: {m.topic} at {m.log_time_ns} ns: other fields "
                                   "than its channel's first message (a CSV table each)")  # fmt: skip
                writer.writerow({k: _csv_value(v) for k, v in row.items()})
            else:
                fh.write(json.dumps(row, separators=(",", ":")) + "\n")
    finally:
        for fh, _, _ in files.values():
            try:
                fh.close()
            except OSError:  # its flush failed too: the staged directory goes
                pass
    return written


def _filled(m: LogMessage) -> dict[str, Any]:
    """A message's fields with the optional ones its schema declares and it left out as
    ``None`` (``u_cmd_mps2`` of a tick without a controller): one set of columns a channel."""
    spec = SCHEMAS.get(m.schema)
    if spec is None or m.schema in _SUMMARIES:
        return m.data
    props = spec.get("properties", {})
    if props.keys() <= m.data.keys():
        return m.data
    return {k: m.data.get(k) for k in props} | m.data


def _unused(out: Path, name: str, ext: str, taken: list[Path]) -> Path:
    """``out/name.ext``, or ``out/name~2.ext`` ... if another channel's name made it taken."""
    fp = out / f"{name}.{ext}"
    n = 1
    while fp in taken:
        n += 1
        fp = out / f"{name}~{n}.{ext}"
    return fp


def _create(fp: Path) -> TextIO:
    try:
        return fp.open("w", newline="")
    except OSError as exc:
        raise LogError(f"{fp}: cannot write: {exc.strerror or exc}") from exc


def _mkdir(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogError(f"{out}: cannot create: {exc.strerror or exc}") from exc


def _layout_of(bus_json: str) -> dict[str, Any] | None:
    """A bus run's ``bus.layout`` and its number of channels (from the run's bus spec)."""
    if not bus_json:
        return None
    try:
        bus = json.loads(bus_json)
        layout, n = str(bus["layout"]), int(bus.get("n", 0))
        v2v = len(bus.get("v2v", ()))  # V2V links attacked apart: a channel each
    except (ValueError, TypeError, KeyError, AttributeError):
        return None  # a log of an earlier version, or damaged metadata: nothing to say
    return {"layout": layout, "channels": 2 if layout == "shared" else 2 * (n + 1) + v2v}


def raw_frame(path: Path, m: LogMessage) -> tuple[str, int, bytes]:
    """``(side, can_id, data)`` of a ``/bus/raw`` message, checked (11-bit id, <= 8 bytes)."""
    d = m.data
    where = f"{path}: {m.topic} at {m.log_time_ns} ns"
    if d["side"] not in ("ctrl", "plant"):
        raise LogError(f"{where}: side {d['side']!r} is neither ctrl nor plant")
    if not 0 <= d["id"] <= 0x7FF:
        raise LogError(f"{where}: id {d['id']} is not an 11-bit CAN identifier")
    try:
        data = bytes.fromhex(d["data"])
    except ValueError as exc:
        raise LogError(f"{where}: data {d['data']!r} is not hex") from exc
    if len(data) > 8:
        raise LogError(f"{where}: {len(data)} data bytes; a classic CAN frame has at most 8")
    return d["side"], d["id"], data


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return repr(v)  # shortest round-trip form
    if v is None:
        return ""
    return v


def _export_parquet(
    p: Path, out: Path, topics: str | None, start_s: float | None, end_s: float | None,
    progress: Progress | None = None,
) -> list[Path]:  # fmt: skip
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables: dict[str, list[dict[str, Any]]] = {}
    for m in _selected(p, topics, start_s, end_s, progress):
        data = {"data": json.dumps(m.data)} if m.schema in _SUMMARIES else flatten(_filled(m))
        tables.setdefault(m.topic, []).append(
            {"log_time_ns": m.log_time_ns, "t_s": m.log_time_ns / NS, **data}
        )
    written = []
    for topic, rows in tables.items():
        fp = out / f"{_file_name(topic)}.parquet"
        pq.write_table(pa.Table.from_pylist(rows), fp)
        written.append(fp)
    return written


CAN_FORMATS = ("asc", "blf", "log", "csv")


def wire_ids(path: str | Path) -> dict[int, int]:
    """nvsc identifier -> identifier on the wire of the frames the run's ``bus.dbc`` moved.

    Empty for a run without an override and for simulation logs. The logs keep nvsc's
    identifiers; exports and CAN replays use these, as the run's bus did.
    """
    p = Path(path)
    raw = read_metadata(p)["nvsc"].get("can_id_map", "")
    if not raw:
        return {}
    try:
        pairs = json.loads(raw)
        out = {int(a): int(b) for a, b in pairs}
    except (ValueError, TypeError) as exc:
        raise LogError(
            f"{p}: metadata nvsc.can_id_map is not a list of id pairs: {raw[:60]!r}"
        ) from exc
    if len(set(out.values())) != len(out) or not all(
        0 <= v <= 0x7FF and 0 <= k <= 0x7FF for k, v in out.items()
    ):
        raise LogError(f"{p}: metadata nvsc.can_id_map is not a one-to-one map of 11-bit ids")
    return out


def _utc(t_ns: int) -> str | None:
    """ISO 8601 UTC of a Unix time in ns (None for 0: not recorded)."""
    import datetime

    if not t_ns:
        return None
    t = datetime.datetime.fromtimestamp(t_ns // 1000 / 1e6, tz=datetime.UTC)
    return t.isoformat(timespec="microseconds").replace("+00:00", "Z")


def run_start_ns(path: str | Path, meta: dict[str, dict[str, str]] | None = None) -> int:
    """The wall clock at a bus run's time zero (Unix ns; metadata ``nvsc.t0_unix_ns``).

    0 for a simulation and for bus logs of earlier versions, which did not record it.
    """
    p = Path(path)
    raw = (meta or read_metadata(p))["nvsc"].get("t0_unix_ns", "0") or "0"
    if not raw.isdigit() or int(raw) >= 2**63:
        raise LogError(f"{p}: metadata nvsc.t0_unix_ns is not a time in ns: {raw[:40]!r}")
    return int(raw)


def export_can(
    path: str | Path, fmt: str, out_dir: str | Path, start_s: float | None = None,
    end_s: float | None = None, progress: Progress | None = None,
) -> list[Path]:  # fmt: skip
    """The raw frames of a bus log (``/bus/raw``) through python-can's writers, one file per
    side of the DoS proxy: ``asc`` (CANoe), ``blf``, ``log`` (candump) or ``csv``.

    Timestamps are absolute: the run's wall-clock start (:func:`run_start_ns`) plus the run
    time, the same in every format as python-can reads them back (to 1 us: ASC and candump
    print microseconds). ASC and BLF carry their start with millisecond precision, so both
    are dated by the run's start cut to the millisecond, and their frames' offsets from it
    keep the rest. The channel is the side (``ctrl``/``plant``); the identifiers are those
    on the run's wire (:func:`wire_ids`: a ``bus.dbc`` override's).
    """

    p = Path(path)
    moved = wire_ids(p)
    if fmt not in CAN_FORMATS:
        raise LogError(f"unknown CAN log format {fmt!r}; known: {', '.join(CAN_FORMATS)}")
    t0_ns = run_start_ns(p)
    base_s = (t0_ns // 1_000_000) / 1e3  # the start as ASC and BLF headers can hold it
    out = Path(out_dir)
    with staged(out) as tmp:
        paths = _export_can(p, fmt, tmp, start_s, end_s, progress, t0_ns, base_s, moved)
    return [out / f.name for f in paths]


def _export_can(
    p: Path, fmt: str, out: Path, start_s: float | None, end_s: float | None,
    progress: Progress | None, t0_ns: int, base_s: float, moved: dict[int, int],
) -> list[Path]:  # fmt: skip
    import can

    writers: dict[str, Any] = {}
    paths: list[Path] = []
    try:
        for m in _selected(p, "/bus/raw", start_s, end_s, progress):
            side, can_id, data = raw_frame(p, m)
            fp = out / f"bus_raw_{side}.{fmt}"
            try:
                w = writers.get(side)
                if w is None:
                    w = writers[side] = _can_writer(fp, fmt, base_s)
                    paths.append(fp)
                w.on_message_received(
                    can.Message(timestamp=(t0_ns + m.log_time_ns) / NS,
                                arbitration_id=moved.get(can_id, can_id), data=data,
                                is_extended_id=False, channel=side)
                )  # fmt: skip
            except OSError as exc:
                raise LogError(f"{fp.parent.parent / fp.name}: cannot write: "
                               f"{exc.strerror or exc}") from exc  # fmt: skip
    finally:
        for w in writers.values():
            try:
                w.stop()
            except OSError:  # its flush failed too: the staged directory goes
                pass
    if not paths:
        raise LogError(f"{p}: no raw CAN frames (/bus/raw): a simulation log has none")
    return paths


def _can_writer(path: Path, fmt: str, base_s: float) -> Any:
    """python-can's writer of ``fmt``, its file dated by the run (``base_s``, Unix s)."""
    import can

    if fmt == "asc":
        return _run_asc_writer()(str(path), base_s)
    w = can.Logger(str(path))
    if fmt == "blf":
        w.start_timestamp = base_s  # else the first frame's, and the header's date with it
    return w


def _run_asc_writer() -> type:
    import datetime

    import can

    class RunAscWriter(can.ASCWriter):
        """python-can's ASC writer with the header and trigger block dated by the run, not
        the export (``date``) or the first frame, and every time relative to that date."""

        def __init__(self, file: str, base_s: float) -> None:
            self._base_s = base_s
            super().__init__(file)

        def _format_header_datetime(self, dt: datetime.datetime) -> str:
            # python-can writes the milliseconds unpadded (".94" for 94 ms, which reads back
            # as 940 ms): three digits, as CANoe writes them.
            t = datetime.datetime.fromtimestamp(self._base_s)
            return f"{t:%a %b %d %H:%M:%S}.{t.microsecond // 1000:03d} {t:%Y}"

        def log_event(self, message: str, timestamp: float | None = None) -> None:
            if not self.header_written:
                # As python-can's first message does, but at the run's start: "Begin
                # Triggerblock" and the times relative to it (ASCReader adds the date back).
                self.file.write(f"Begin Triggerblock {self._format_header_datetime(None)}\n")
                self.header_written = True
                self.started = self.last_timestamp = self._base_s
                super().log_event("Start of measurement", self._base_s)
            super().log_event(message, timestamp)

    return RunAscWriter


# ---------------------------------------------------------------------------------------
# Re-run


def rerun(path: str | Path) -> dict[str, Any]:
    """Re-simulate the scenario and seed embedded in a log and compare the metrics.

    Returns ``{"identical": bool, "differences": {key: [recorded, now]}, "recorded": ...,
    "rerun": ...}``; timing keys (``wall_s``, ``real_time_factor``) are not compared.
    """
    from nvsc.metrics import History, compute_metrics
    from nvsc.setup import build_setup
    from nvsc.sim import simulate
    from scenarios import load_scenario

    p = Path(path)
    meta = read_metadata(p)
    toml = meta.get("scenario", {}).get("toml")
    if not toml:
        raise LogError(f"{p}: no embedded scenario (metadata 'scenario')")
    last = _last(p, "/run/metrics")
    if last is None:
        raise LogError(f"{p}: no recorded metrics (/run/metrics): an unfinished log?")
    recorded = metrics_of_message(last)
    try:
        with tempfile.TemporaryDirectory() as d:
            f = Path(d) / "scenario.toml"
            f.write_text(toml)
            sc = load_scenario(f, env={})
        setup = build_setup(sc)
        r = simulate(setup, internals=False)
    except ConfigError as exc:  # it names the temporary file: name the log instead
        where = f"{exc.key}: " if exc.key else ""
        raise LogError(f"{p}: embedded scenario: {where}{exc.message}") from exc
    except NvscError as exc:
        if isinstance(exc, LogError):
            raise
        raise LogError(f"{p}: embedded scenario: {exc}") from exc
    now = compute_metrics(setup, History.of(r), r.wall_s)
    now = json.loads(json.dumps(now))  # the same JSON form as the recorded object
    diffs = {}
    a, b = flatten(_strip(recorded)), flatten(_strip(now))
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            diffs[k] = [a.get(k), b.get(k)]
    return {"identical": not diffs, "differences": diffs, "recorded": recorded, "rerun": now,
            "source": meta["nvsc"].get("source")}  # fmt: skip


def _strip(m: dict[str, Any]) -> dict[str, Any]:
    drop = (*TIMING_KEYS, "complete", "ticks_logged")
    return {k: v for k, v in m.items() if k not in drop}


__all__ = ["export", "export_can", "flatten", "log_info", "rerun"]


# ---------------------------------------------------------------------------------------
# Replay


def replay_frames(
    path: str | Path, sides: tuple[str, ...] = ("ctrl", "plant"), start_offset_s: float = 0.0
) -> Iterator[tuple[int, int, bytes]]:
    """``(t_ns, can_id, data)`` of a log in time order, from ``t = start_offset_s`` on.

    A bus log gives its raw frames (``/bus/raw``) of the chosen proxy sides. A simulation log
    has none: its leader and vehicle states and its commands are encoded with the DBC, as the
    nodes would have sent them (states at the tick, commands with their tick as seq).
    """
    p = Path(path)
    meta = read_metadata(p)
    lo = round(start_offset_s * NS)
    if meta["nvsc"].get("source") == "run":
        for m in iter_messages(p, ["/bus/raw"]):
            side, can_id, data = raw_frame(p, m)
            if m.log_time_ns >= lo and side in sides:
                yield m.log_time_ns, can_id, data
        return
    topics = ["/leader/state"] + [
        f"/vehicle/{i}/{k}" for i in range(1, 33) for k in ("state", "input")
    ]
    k = -1
    for m in iter_messages(p, topics):
        if m.topic == "/leader/state":
            k += 1  # the leader's tick counter
        if m.log_time_ns < lo:
            continue
        try:
            yield from _sim_frames(m, k, sides)
        except FrameError as exc:
            raise LogError(f"{p}: {m.topic} at {m.log_time_ns} ns: {exc}") from exc


def _sim_frames(m: LogMessage, k: int, sides: tuple[str, ...]) -> Iterator[tuple[int, int, bytes]]:
    """The frames the nodes would have sent for one message of a simulation log."""
    from transport import frames, quant

    d = m.data
    if m.topic == "/leader/state":
        x = quant.state(np_array([d["p_m"], d["v_mps"], d["a_mps2"]]))
        pair = frames.encode_pair(
            frames.LeaderState(*map(float, x), tag=k % 4),
            frames.LeaderRef(quant.f0(d["f0_mps3"]), k % 65536, alive=k % 16),
        )
        for can_id, data in pair:
            yield m.log_time_ns, can_id, data
    elif m.topic.endswith("/state"):
        x = quant.state(np_array([d["p_m"], d["v_mps"], d["a_mps2"]]))
        yield (m.log_time_ns, *frames.encode(frames.VehicleState(d["vehicle"], *map(float, x))))
    elif "plant" in sides and not d["dropped"] and d.get("u_cmd_mps2") is not None:
        u = float(quant.command(np_array([d["u_cmd_mps2"]]))[0])
        cmd = frames.Command(d["vehicle"], d["seq"] % 65536, u, d["seq"] % 16)
        yield (m.log_time_ns, *frames.encode(cmd))


def np_array(v: list[float]) -> NDArray[np.float64]:
    """A float64 vector."""
    return np.asarray(v, dtype=np.float64)
