"""``nvsc log info --check``: a log's structure checked record by record, as ``mcap doctor`` does.

The file is walked record by record, with the offsets that the mcap reader does not give:
the data section's and each chunk's CRC; each chunk's time range against its messages and
their log-time order; each chunk's message indexes (sorted, complete, pointing at its
messages); the summary's chunk indexes and statistics against what the data section holds;
every schema against the rules of Foxglove's parser and every message against ``JSON.parse``
(:mod:`nvsc.foxglove`).
"""

from __future__ import annotations

import io
import json
import stat
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Message,
    MessageIndex,
    Opcode,
    Schema,
    Statistics,
)

from nvsc.errors import LogError
from nvsc.foxglove import json_problem, schema_problems

_MAGIC = b"\x89MCAP0\r\n"
#: Problems of one kind listed one by one; beyond this, a count.
_LIST_AT_MOST = 5
#: What the mcap record classes raise on a record whose body is not what its opcode says.
_BAD_RECORD = (ValueError, IndexError, UnicodeDecodeError, KeyError, EOFError, OverflowError)


@dataclass(frozen=True)
class LogCheck:
    """What :func:`check_log` found.

    ``problems`` are errors (``mcap doctor`` would fail the file on them); none: a clean file.
    ``out_of_order`` counts the messages whose log time is before that of one written before
    them in their chunk.
    """

    file: str
    chunks: int
    messages: int
    out_of_order: int
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """No problem found."""
        return not self.problems

    def as_dict(self) -> dict[str, Any]:
        """The JSON form (``--json``)."""
        return {"ok": self.ok, "chunks": self.chunks, "messages": self.messages,
                "out_of_order": self.out_of_order, "problems": list(self.problems)}  # fmt: skip


@dataclass
class _ChunkSeen:
    """A chunk's messages: offset in its data -> (channel, log time)."""

    offset: int
    messages: dict[int, tuple[int, int]]
    indexed: Counter[int] = field(default_factory=Counter)
    length: int = 0
    index_length: int = 0
    index_offsets: dict[int, int] = field(default_factory=dict)


@dataclass
class _Walk:
    """The state of one check: what was found, what the data section holds."""

    problems: list[str] = field(default_factory=list)
    kinds: Counter[str] = field(default_factory=Counter)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[_ChunkSeen] = field(default_factory=list)
    loose: list[tuple[int, int]] = field(default_factory=list)  # messages outside chunks
    out_of_order: int = 0
    checked_json: set[int] = field(default_factory=set)

    def add(self, kind: str, text: str) -> None:
        self.kinds[kind] += 1
        if self.kinds[kind] <= _LIST_AT_MOST:
            self.problems.append(text)

    def listed(self) -> tuple[str, ...]:
        more = [f"... and {n - _LIST_AT_MOST} more {k} problems"
                for k, n in self.kinds.items() if n > _LIST_AT_MOST]  # fmt: skip
        return (*self.problems, *more)

    def messages(self) -> list[tuple[int, int]]:
        return [m for c in self.chunks for m in c.messages.values()] + self.loose


def check_log(path: str | Path) -> LogCheck:
    """Check an MCAP file's records, CRCs, order and indexes, and Foxglove's reading of it.

    Raises :class:`LogError` only if the file cannot be read or is not MCAP at all; every
    other problem is in the result.
    """
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise LogError(f"{p}: not a regular file")
        fh = p.open("rb")
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    w = _Walk()
    with fh:
        if fh.read(len(_MAGIC)) != _MAGIC:
            raise LogError(f"{p}: not a readable MCAP file: no MCAP magic at its start")
        fh.seek(max(0, st.st_size - len(_MAGIC)))
        if fh.read(len(_MAGIC)) != _MAGIC:
            w.add("cut", "no closing magic: an unfinished file (nvsc log recover finishes it)")
        recs = _records(fh, st.st_size, w)
        data_end = next((off for off, op, _ in recs if op == Opcode.DATA_END), None)
        for off, op, body in recs:
            if data_end is not None and off >= data_end:
                break
            try:
                _data_record(w, off, op, body)
            except _BAD_RECORD as exc:
                w.add("record", f"record at {off} (opcode {op:#x}): unreadable ({exc})")
        for c in w.chunks:
            counts = Counter(ch for ch, _ in c.messages.values())
            for ch, n in sorted(counts.items()):
                if c.indexed[ch] != n:
                    w.add("index", f"chunk at {c.offset}: {n} messages of channel {ch}, "
                          f"{c.indexed[ch]} in its message index")  # fmt: skip
        if w.out_of_order:
            w.add("order", f"{w.out_of_order} messages are out of log-time order within their "
                  "chunks (a reader in time order must sort them)")  # fmt: skip
        _foxglove(w)
        if data_end is None:
            w.add("cut", "no DataEnd record: an unfinished file (nvsc log recover finishes it)")
        else:
            _data_crc(w, fh, recs, data_end)
            _summary(w, recs, data_end)
    return LogCheck(str(p), len(w.chunks), len(w.messages()), w.out_of_order, w.listed())


def _records(fh: BinaryIO, size: int, w: _Walk) -> list[tuple[int, int, bytes]]:
    """``(offset, opcode, body)`` of every record after the magic; a cut is a problem."""
    out = []
    pos = len(_MAGIC)
    fh.seek(pos)
    while pos + 9 <= size:
        head = fh.read(9)
        op, length = head[0], int.from_bytes(head[1:], "little")
        if pos + 9 + length > size:
            w.add("cut", f"offset {pos}: a record of {length} bytes runs past the end")
            break
        out.append((pos, op, fh.read(length)))
        pos += 9 + length
        if op == Opcode.FOOTER:
            break
    return out


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _decompress(c: Chunk) -> bytes:
    if c.compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(c.data, max_output_size=c.uncompressed_size)
    if c.compression == "lz4":
        return bytes(lz4.frame.decompress(c.data))
    if c.compression == "":
        return c.data
    raise ValueError(f"unknown compression {c.compression!r}")


def _data_record(w: _Walk, off: int, op: int, body: bytes) -> None:
    if op == Opcode.CHUNK:
        _chunk(w, off, body)
    elif op == Opcode.MESSAGE_INDEX:
        mi = MessageIndex.read(_stream(body))
        c = w.chunks[-1] if w.chunks else None
        if c is None:
            w.add("index", f"message index at {off}: no chunk before it")
            return
        c.index_offsets[mi.channel_id] = off
        c.index_length += 9 + len(body)
        times = [t for t, _ in mi.records]
        if times != sorted(times):
            w.add("index", f"chunk at {c.offset}: the message index of channel {mi.channel_id} "
                  "is not sorted by log time")  # fmt: skip
        for t, moff in mi.records:
            if c.messages.get(moff) != (mi.channel_id, t):
                w.add("index", f"chunk at {c.offset}: an index entry of channel {mi.channel_id} "
                      f"at {t} ns points at no such message (offset {moff})")  # fmt: skip
            else:
                c.indexed[mi.channel_id] += 1
    elif (m := _defining(w, op, body)) is not None:
        w.loose.append((m.channel_id, m.log_time))
        _message(w, m, f"message at {off}")


def _defining(w: _Walk, op: int, body: bytes) -> Message | None:
    """Keep a schema or channel record (in a chunk or not); a message is returned."""
    if op == Opcode.SCHEMA:
        s = Schema.read(_stream(body))
        w.schemas[s.id] = s
    elif op == Opcode.CHANNEL:
        ch = Channel.read(_stream(body))
        w.channels[ch.id] = ch
        if ch.schema_id and ch.schema_id not in w.schemas:
            w.add("channel", f"channel {ch.topic}: schema {ch.schema_id} not defined before it")
    elif op == Opcode.MESSAGE:
        return Message.read(_stream(body), len(body))
    return None


def _chunk(w: _Walk, off: int, body: bytes) -> None:
    c = Chunk.read(_stream(body))
    seen = _ChunkSeen(off, {}, length=9 + len(body))
    w.chunks.append(seen)
    try:
        data = _decompress(c)
    except (ValueError, zstandard.ZstdError, RuntimeError) as exc:
        w.add("chunk", f"chunk at {off}: cannot decompress ({exc})")
        return
    if c.uncompressed_crc and zlib.crc32(data) != c.uncompressed_crc:
        w.add("crc", f"chunk at {off}: CRC mismatch")
    latest: int | None = None
    pos = 0
    while pos + 9 <= len(data):
        iop, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        ibody = data[pos + 9 : pos + 9 + length]
        if len(ibody) < length:
            w.add("chunk", f"chunk at {off}: a record at {pos} runs past the chunk's end")
            return
        if (m := _defining(w, iop, ibody)) is not None:
            if latest is not None and m.log_time < latest:
                w.out_of_order += 1
            latest = m.log_time if latest is None else max(latest, m.log_time)
            seen.messages[pos] = (m.channel_id, m.log_time)
            _message(w, m, f"chunk at {off}")
        pos += 9 + length
    times = [t for _, t in seen.messages.values()]
    if times and (min(times), max(times)) != (c.message_start_time, c.message_end_time):
        w.add("range", f"chunk at {off}: says {c.message_start_time}..{c.message_end_time} ns, "
              f"its messages are at {min(times)}..{max(times)} ns")  # fmt: skip


def _message(w: _Walk, m: Message, where: str) -> None:
    ch = w.channels.get(m.channel_id)
    if ch is None:
        w.add("channel", f"{where}: a message on channel {m.channel_id}, which no Channel "
              "record defines before it")  # fmt: skip
        return
    if ch.message_encoding == "json" and (why := json_problem(m.data)) is not None:
        w.add("json", f"{ch.topic} at {m.log_time} ns: JSON.parse refuses it ({why})")


def _foxglove(w: _Walk) -> None:
    for s in w.schemas.values():
        if s.encoding != "jsonschema":
            continue
        try:
            spec = json.loads(s.data)
        except (ValueError, RecursionError) as exc:
            w.add("schema", f"schema {s.name}: not JSON ({exc})")
            continue
        topics = sorted(ch.topic for ch in w.channels.values() if ch.schema_id == s.id)
        on = f" ({', '.join(topics[:3])}{', ...' if len(topics) > 3 else ''})" if topics else ""
        for q in schema_problems(spec, s.name):
            w.add("foxglove", f"schema {s.name}{on}: Foxglove cannot parse it: {q}")


def _data_crc(w: _Walk, fh: BinaryIO, recs: list[tuple[int, int, bytes]], data_end: int) -> None:
    body = next(b for off, op, b in recs if off == data_end)
    try:
        crc = DataEnd.read(_stream(body)).data_section_crc
    except _BAD_RECORD:
        w.add("record", f"DataEnd at {data_end}: unreadable")
        return
    if crc == 0:
        return
    fh.seek(0)
    got, left = 0, data_end
    while left:
        part = fh.read(min(left, 1 << 20))
        got = zlib.crc32(part, got)
        left -= len(part)
    if got != crc:
        w.add("crc", "the data section's CRC does not match")


def _summary(w: _Walk, recs: list[tuple[int, int, bytes]], data_end: int) -> None:
    indexes: list[tuple[int, ChunkIndex]] = []
    stats: Statistics | None = None
    for off, op, body in recs:
        if off <= data_end:
            continue
        try:
            if op == Opcode.CHUNK_INDEX:
                indexes.append((off, ChunkIndex.read(_stream(body))))
            elif op == Opcode.STATISTICS:
                stats = Statistics.read(_stream(body))
        except _BAD_RECORD as exc:
            w.add("record", f"summary record at {off} (opcode {op:#x}): unreadable ({exc})")
    by_offset = {c.offset: c for c in w.chunks}
    if indexes or w.chunks:
        listed = {ci.chunk_start_offset for _, ci in indexes}
        for c in w.chunks:
            if c.offset not in listed:
                w.add("chunk-index", f"chunk at {c.offset}: no chunk index names it")
    starts = [ci.message_start_time for _, ci in indexes]
    if starts != sorted(starts):
        w.add("chunk-index", "the chunk indexes are not in time order")
    for off, ci in indexes:
        c = by_offset.get(ci.chunk_start_offset)
        if c is None:
            w.add("chunk-index", f"chunk index at {off}: names offset {ci.chunk_start_offset}, "
                  "where no chunk starts")  # fmt: skip
            continue
        if ci.chunk_length != c.length:
            w.add("chunk-index", f"chunk index at {off}: length {ci.chunk_length}, the chunk "
                  f"has {c.length}")  # fmt: skip
        if ci.message_index_length != c.index_length:
            w.add("chunk-index", f"chunk index at {off}: message index length "
                  f"{ci.message_index_length}, the chunk's indexes have {c.index_length}")  # fmt: skip
        if ci.message_index_offsets != c.index_offsets:
            w.add("chunk-index", f"chunk index at {off}: its message index offsets are not "
                  "those of the chunk's indexes")  # fmt: skip
    if stats is not None:
        msgs = w.messages()
        per = Counter(ch for ch, _ in msgs)
        if stats.message_count != len(msgs):
            w.add("statistics", f"statistics: {stats.message_count} messages, the file holds "
                  f"{len(msgs)}")  # fmt: skip
        if dict(stats.channel_message_counts) != dict(per):
            w.add("statistics", "statistics: the per-channel message counts do not match")
        if msgs:
            lo, hi = min(t for _, t in msgs), max(t for _, t in msgs)
            if (stats.message_start_time, stats.message_end_time) != (lo, hi):
                w.add("statistics", f"statistics: time range {stats.message_start_time}.."
                      f"{stats.message_end_time} ns, the messages' {lo}..{hi} ns")  # fmt: skip
        if stats.chunk_count != len(w.chunks):
            w.add("statistics", f"statistics: {stats.chunk_count} chunks, the file holds "
                  f"{len(w.chunks)}")  # fmt: skip
