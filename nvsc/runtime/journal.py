"""Per-node journals: MCAP files written as the node runs, readable after a crash.

Each node writes its own journal (JSON messages, unchunked, an unbuffered file). mcap's
unchunked writer hands each record to the OS as it is written; the writer is also
flushed when a message comes ``flush_interval`` after the oldest one not yet flushed, a bound
that holds whatever the writer buffers; so a node that is killed loses
only messages written within one flush interval of its death (``bus.flush_interval_s``), and
never the others' data. :func:`read_journal` recovers every complete record of a journal
whose writer was killed.
"""

from __future__ import annotations

import io
import json
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from nvsc import __version__
from nvsc.errors import LogError

#: The most a killed writer may lose (bytes): a bound the tests hold journals to.
CHUNK_BYTES = 64 * 1024
#: Default flush interval (ns).
FLUSH_INTERVAL_NS = 100_000_000
_GENERIC = json.dumps({"type": "object"}).encode()


class _Unbuffered:
    """A file that hands every write to the OS at once (mcap's Writer would buffer a raw
    file, and a killed node would then lose the buffer)."""

    def __init__(self, fh: io.FileIO) -> None:
        self._fh = fh
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = self._fh.write(view)
            view = view[n or 0 :]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered."""

    def close(self) -> None:
        self._fh.close()


class Journal:
    """Writer of one node's journal.

    Parameters
    ----------
    path
        File to write (created or truncated).
    meta
        Metadata ``node`` (role, index, pid, ...), written first.
    flush_interval_ns
        Longest time a written message stays in the writer before it reaches the file (ns).
    """

    def __init__(
        self, path: str | Path, meta: dict[str, str], flush_interval_ns: int = FLUSH_INTERVAL_NS
    ) -> None:
        self.path = Path(path)
        self.flush_interval_ns = int(flush_interval_ns)
        self._first_unflushed: int | None = None
        # A node may journal from several threads (the logger records both proxy sides
        # while its life cycle writes /start): mcap's writer is not thread-safe, and
        # interleaved records cut the journal short at the first overlap.
        self._lock = threading.Lock()
        try:
            self._fh = _Unbuffered(self.path.open("wb", buffering=0))  # type: ignore[arg-type]
        except OSError as exc:
            raise LogError(f"{self.path}: cannot write: {exc.strerror}") from exc
        # No chunks: a chunk index per chunk would stay in memory for the summary, and with
        # a flush every 0.1 s that grows by a quarter of a MiB a minute. A journal is read
        # from the start anyway; what is buffered reaches the file at every flush.
        self._w = Writer(self._fh, compression=CompressionType.NONE, use_chunking=False,
                         index_types=IndexType.NONE, use_summary_offsets=False)  # fmt: skip
        self._w.start(profile="", library=f"nvsc {__version__}")
        self._schema = self._w.register_schema("nvsc.Journal", "jsonschema", _GENERIC)
        self._channels: dict[str, int] = {}
        self._w.add_metadata("node", {k: str(v) for k, v in meta.items()})
        self._w.flush()
        self._closed = False

    def write(self, topic: str, t_ns: int, obj: dict[str, Any]) -> None:
        """Append one message at log time ``t_ns`` (monotonic ns of this host); thread-safe."""
        data = json.dumps(obj, separators=(",", ":")).encode()
        with self._lock:
            if self._closed:
                raise LogError(f"{self.path}: journal already closed (write to {topic})")
            cid = self._channels.get(topic)
            if cid is None:
                cid = self._channels[topic] = self._w.register_channel(topic, "json", self._schema)
            self._w.add_message(cid, max(0, int(t_ns)), data, max(0, int(t_ns)))
            now = time.monotonic_ns()
            if self._first_unflushed is None:
                self._first_unflushed = now
            elif now - self._first_unflushed >= self.flush_interval_ns:
                self._flush()

    def maybe_flush(self) -> None:
        """Flush if the oldest unflushed message is one flush interval old (for idle writers)."""
        with self._lock:
            first = self._first_unflushed
            if first is not None and time.monotonic_ns() - first >= self.flush_interval_ns:
                self._flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS."""
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        if not self._closed:
            self._w.flush()
            self._first_unflushed = None

    def close(self) -> None:
        """Finish the file (idempotent)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    self._w.finish()
                finally:
                    self._fh.close()


@dataclass
class JournalData:
    """What :func:`read_journal` recovered."""

    meta: dict[str, str]
    topics: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    complete: bool = False

    def get(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        """Messages ``(log_time_ns, obj)`` of ``topic`` (empty if none)."""
        return self.topics.get(topic, [])


def raw_frames(jd: JournalData) -> list[tuple[int, dict[str, Any]]]:
    """The logger's frames ``(receive time ns, {side, channel, id, data})`` in time order: its
    ``/raw_batch`` records (many frames each, ``[t_ns, channel, id, hex]``), and ``/raw``
    records (a frame each, as journals of earlier versions have them)."""
    out = list(jd.get("/raw"))
    for _, rec in jd.get("/raw_batch"):
        for t, ch, cid, data in rec["frames"]:
            out.append((int(t), {"side": ch.partition("/")[0], "channel": ch, "id": int(cid),
                                 "data": data}))  # fmt: skip
    out.sort(key=lambda tr: tr[0])
    return out


def read_journal(path: str | Path) -> JournalData:
    """Read a journal, finished or not: every complete chunk of a killed writer is kept."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from exc
    out = JournalData(meta={})
    chans: dict[int, str] = {}
    try:
        for rec in StreamReader(io.BytesIO(raw), skip_magic=False).records:
            if isinstance(rec, Channel):
                chans[rec.id] = rec.topic
            elif isinstance(rec, Message):
                topic = chans.get(rec.channel_id)
                if topic is not None:
                    out.topics.setdefault(topic, []).append((rec.log_time, json.loads(rec.data)))
            elif isinstance(rec, Metadata) and rec.name == "node":
                out.meta = dict(rec.metadata)
            elif isinstance(rec, Footer):
                out.complete = True
    except (McapError, ValueError, EOFError, struct.error, json.JSONDecodeError):
        out.complete = False  # a killed writer: keep what came before the cut
    if not out.meta and not out.topics:
        raise LogError(f"{path}: not a readable nvsc journal")
    return out
