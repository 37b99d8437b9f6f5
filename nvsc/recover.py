"""``nvsc log recover``: finish an MCAP file whose writer was killed, or a run from its journals.

Two inputs:

- a **file** (a node journal, a ``.part`` run log, any MCAP): every record up to the first
  one that is cut or damaged is copied into a finished file (schemas, channels, metadata,
  attachments, messages with their times and sequence numbers), with a summary and index,
  so every MCAP tool reads it;
- a **run directory** (``RUN.mcap.journals``: what ``nvsc run -o RUN.mcap`` keeps until the
  log is written, or ``--keep-journals DIR``): its journals are merged into the run log as
  the supervisor would have, e.g. after the supervisor itself was killed.

Node journals are flushed at least every ``bus.flush_interval_s``, so a killed node loses at
most the messages of its last flush interval.
"""

from __future__ import annotations

import dataclasses
import io
import json
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from nvsc import __version__
from nvsc.errors import ConfigError, LogError
from nvsc.files import atomic_output, read_input
from nvsc.runtime.clocksync import ClockOffset

#: What reading a cut or damaged MCAP raises (lz4 raises RuntimeError on a bad frame).
_CUT = (McapError, ValueError, EOFError, struct.error, KeyError, zstandard.ZstdError,
        RuntimeError)  # fmt: skip


@dataclass
class Recovered:
    """What :func:`recover_file` or :func:`recover_run` wrote.

    Attributes
    ----------
    output
        The finished file.
    complete
        Whether the input was already finished (a footer was read).
    messages
        Messages recovered per topic.
    last_log_time_ns
        Log time of the last message recovered (ns), ``None`` if there was none.
    bytes_read, bytes_total
        How far the input could be read, of its size (bytes); for a run directory, summed
        over the journals.
    journals
        For a run directory: each journal's recovered state (``complete``, ``messages``,
        ``last_log_time_ns``).
    damaged_chunks
        Chunks of a file skipped because they could not be read (a CRC that does not
        match, data that does not decompress); the records after them are kept.
    """

    output: Path
    complete: bool
    messages: dict[str, int] = field(default_factory=dict)
    last_log_time_ns: int | None = None
    bytes_read: int = 0
    bytes_total: int = 0
    journals: dict[str, dict[str, Any]] = field(default_factory=dict)
    damaged_chunks: int = 0


def default_output(path: Path) -> Path:
    """``RUN.mcap`` for ``RUN.mcap.journals`` or ``RUN.mcap.part``; else ``NAME.recovered.mcap``."""
    for suffix in (".journals", ".part"):
        if path.name.endswith(suffix) and len(path.name) > len(suffix):
            return path.with_name(path.name[: -len(suffix)])
    return path.with_name(path.stem + ".recovered.mcap")


def recover(
    path: str | Path,
    output: str | Path | None = None,
    progress: Callable[[int, int | None], None] | None = None,
) -> Recovered:
    """Recover ``path`` (a file or a run directory) into ``output`` (see :func:`default_output`).

    ``progress(done, total)`` is told the records copied of a file (total unknown: a cut
    file has no statistics), or the journals read of a run directory.
    """
    src = Path(path)
    if not src.exists():
        raise LogError(f"{src}: no such file or directory")
    out = Path(output) if output is not None else default_output(src)
    if output is None and out.exists():
        # RUN.mcap beside RUN.mcap.part: a finished log of that name is another run's (or
        # an earlier recovery): replaced only when asked for by name
        raise LogError(f"{out} exists: name the output with -o (or remove it first)")
    if out.resolve() == src.resolve():
        raise LogError(f"{out}: the output would overwrite the input")
    if src.is_dir():
        return recover_run(src, out, progress)
    return recover_file(src, out, progress)


def recover_file(
    path: Path, output: Path, progress: Callable[[int, int | None], None] | None = None
) -> Recovered:
    """Copy every readable record of the MCAP file ``path`` into a finished ``output``."""
    try:  # a cut log is read whole: as large as it is, but a regular file
        raw = read_input(path, 2**62)
    except ValueError as exc:
        raise LogError(f"{path}: {exc}") from exc
    if not raw.startswith(b"\x89MCAP"):
        raise LogError(f"{path}: not an MCAP file (no magic)")
    stream = io.BytesIO(raw)
    # Chunks come whole and are opened here, each with its CRC checked: a damaged chunk is
    # skipped (its length still leads to the next record); a damaged record outside a
    # chunk, or a cut, ends the copy there.
    reader = StreamReader(stream, skip_magic=False, emit_chunks=True, validate_crcs=True,
                          record_size_limit=len(raw))  # fmt: skip
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    records: list[Any] = []
    profile, library = "", f"nvsc {__version__} (recovered)"
    complete = False
    read_ok = 0
    damaged = 0

    def opened(rec: Any) -> list[Any]:
        nonlocal damaged
        if not isinstance(rec, Chunk):
            return [rec]
        try:
            return breakup_chunk(rec, validate_crc=True)
        except _CUT:
            damaged += 1
            return []

    try:
        for rec in (r for top in reader.records for r in opened(top)):
            if isinstance(rec, Footer):
                complete = True
                break
            if isinstance(rec, Schema):
                schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                channels.setdefault(rec.id, rec)
            elif isinstance(rec, Message | Metadata | Attachment):
                records.append(rec)
            elif isinstance(rec, Header):
                profile = rec.profile
            read_ok = stream.tell()
            if progress is not None and len(records) % 4096 == 0:
                progress(len(records), None)
    except _CUT:
        pass  # the writer was killed here: keep what came before
    if not channels and not records:
        raise LogError(f"{path}: nothing readable after the MCAP header")
    messages: dict[str, int] = {}
    last: int | None = None
    with atomic_output(output) as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile=profile, library=library)
        sid = {0: 0}
        for s in schemas.values():
            sid[s.id] = w.register_schema(s.name, s.encoding, s.data)
        cid = {}
        for c in channels.values():
            cid[c.id] = w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0),
                                           dict(c.metadata))  # fmt: skip
        for rec in records:
            if isinstance(rec, Message):
                if rec.channel_id not in cid:
                    continue  # its channel record was lost with the cut
                w.add_message(cid[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                              rec.sequence)  # fmt: skip
                topic = channels[rec.channel_id].topic
                messages[topic] = messages.get(topic, 0) + 1
                last = rec.log_time if last is None else max(last, rec.log_time)
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
            else:
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                                 rec.data)  # fmt: skip
        w.finish()
    return Recovered(output, complete and not damaged, messages, last,
                     read_ok if not complete else len(raw), len(raw), damaged_chunks=damaged)  # fmt: skip


def clock_offsets_of(run: dict[str, Any], where: Path) -> dict[str, ClockOffset]:
    """The hosts' clock offsets a run recorded (``run.json`` ``clock_offsets``)."""
    names = {f.name for f in dataclasses.fields(ClockOffset)}
    out = {}
    for host, rec in (run.get("clock_offsets") or {}).items():
        if not isinstance(rec, dict):
            raise LogError(f"{where}: clock_offsets.{host}: not an object")
        try:
            out[host] = ClockOffset(**{k: v for k, v in rec.items() if k in names})
        except TypeError as exc:
            raise LogError(f"{where}: clock_offsets.{host}: {exc}") from exc
    return out


def recover_run(
    workdir: Path, output: Path, progress: Callable[[int, int | None], None] | None = None
) -> Recovered:
    """Merge the journals of the run directory ``workdir`` into the run log ``output``."""
    from nvsc.runtime.merge import merge_run, read_journals, write_run_log
    from nvsc.runtime.supervisor import journal_paths, run_log_meta
    from nvsc.setup import build_setup
    from scenarios import load_scenario

    toml = workdir / "scenario.toml"
    if not toml.is_file():
        raise LogError(f"{workdir}: not a run directory (no scenario.toml)")
    try:
        run = json.loads((workdir / "run.json").read_text())
    except OSError:
        run = {}
    except json.JSONDecodeError as exc:
        raise LogError(f"{workdir / 'run.json'}: not JSON: {exc}") from exc
    paths = journal_paths(workdir)
    if not paths:
        raise LogError(f"{workdir}: no node journals (*.mcap)")
    try:
        sc = load_scenario(str(toml))
    except ConfigError as exc:
        raise LogError(f"{toml}: {exc}") from exc
    setup = build_setup(sc)
    journals = read_journals(paths, progress)
    if not any(j.get("/tick") for j in journals.values()):
        raise LogError(f"{workdir}: the journals hold no tick: the run never started")
    wall = float(run.get("wall_s") or 0.0)
    merged = merge_run(setup, journals, wall, clock_offsets_of(run, workdir / "run.json"))
    meta = run_log_meta(run)
    if not run.get("finished"):
        meta["recovered"] = "the supervisor did not finish this run"
    write_run_log(output, merged, toml.read_text(), meta)
    per = {}
    total = sum(p.stat().st_size for p in paths.values())
    last_all: int | None = None
    msgs: dict[str, int] = {}
    for name, jd in journals.items():
        times = [t for recs in jd.topics.values() for t, _ in recs]
        last = max(times) if times else None
        per[name] = {"complete": jd.complete, "messages": sum(len(v) for v in jd.topics.values()),
                     "last_log_time_ns": last}  # fmt: skip
        for topic, recs in jd.topics.items():
            msgs[f"{name}{topic}"] = len(recs)
        if last is not None:
            last_all = last if last_all is None else max(last_all, last)
    return Recovered(output, all(j.complete for j in journals.values()), msgs, last_all, total,
                     total, per)  # fmt: skip
