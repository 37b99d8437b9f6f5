"""MCAP logs of runs: JSON-schema channels that Foxglove reads (schema: docs/mcap-schema.md).

A simulation and a bus run write the same channels. Files are written to ``NAME.part`` and
renamed when finished, so an interrupted write never leaves a truncated file under the
requested name.
"""

from __future__ import annotations

import functools
import heapq
import json
import operator
import os
import re
import stat
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, BinaryIO, cast

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Channel, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

from nvsc import __version__
from nvsc.errors import LogError
from nvsc.files import output_problem
from nvsc.foxglove import derived_schema, without_nulls

if TYPE_CHECKING:
    from nvsc.sim import SimResult

SCHEMA_VERSION = "1"
#: What the mcap reader raises on a file that is not (or no longer) valid MCAP: its own errors,
#: short reads, bad UTF-8, out-of-range offsets, ids its own index lacks, corrupt zstd data
#: and (lz4 says so with a RuntimeError) corrupt lz4 data.
_BAD_FILE = (
    McapError, ValueError, EOFError, struct.error, OverflowError, KeyError,
    zstandard.ZstdError, RuntimeError,
)  # fmt: skip


def _obj(props: dict[str, Any], title: str, desc: str) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": desc,
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


def _optional(schema: dict[str, Any], *names: str) -> dict[str, Any]:
    schema["required"] = [r for r in schema["required"] if r not in names]
    return schema


def _num(desc: str) -> dict[str, str]:
    return {"type": "number", "description": desc}


def _vec3(desc: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": {"type": "number"},
        "minItems": 3,
        "maxItems": 3,
        "description": desc,
    }


SCHEMAS: dict[str, dict[str, Any]] = {
    "nvsc.LeaderState": _obj(
        {
            "p_m": _num("position (m)"),
            "v_mps": _num("velocity (m/s)"),
            "a_mps2": _num("acceleration (m/s^2)"),
            "f0_mps3": _num("broadcast f_0 (m/s^3)"),
        },
        "nvsc.LeaderState",
        "Leader state X_0 and f_0 at a control tick.",
    ),
    "nvsc.VehicleState": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number, 1-based"},
            "p_m": _num("position of the front bumper (m)"),
            "v_mps": _num("velocity (m/s)"),
            "a_mps2": _num("acceleration (m/s^2)"),
        },
        "nvsc.VehicleState",
        "Follower state X_i sampled at a control tick.",
    ),
    "nvsc.VehicleInput": _optional(
        _obj(
            {
                "vehicle": {"type": "integer", "description": "follower number, 1-based"},
                "seq": {"type": "integer", "description": "command counter (tick index)"},
                "u_cmd_mps2": _num(
                    "command computed by the controller (m/s^2); absent at ticks no controller "
                    "journalled (a bus run's dead or late controller)"
                ),
                "u_applied_mps2": _num("input the plant applies until the next tick (m/s^2)"),
                "dropped": {"type": "boolean", "description": "command blocked by the DoS"},
                "hold": {"type": "boolean", "description": "plant deadline timeout active"},
            },
            "nvsc.VehicleInput",
            "Computed and applied input of a follower at a control tick.",
        ),
        "u_cmd_mps2",
    ),
    "nvsc.VehicleError": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number, 1-based"},
            "e_p_m": _num("spacing error p_i - p_0 - delta_i (m)"),
            "e_v_mps": _num("velocity error (m/s)"),
            "e_a_mps2": _num("acceleration error (m/s^2)"),
            "gap_m": _num("bumper-to-bumper gap to the predecessor (m)"),
        },
        "nvsc.VehicleError",
        "Tracking error E_i and gap of a follower.",
    ),
    "nvsc.Estimator": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number, 1-based"},
            "fhat_mps3": _num("neural estimate of f_i (m/s^3)"),
            "f_true_mps3": _num(
                "true f_i at the sampled state (m/s^3); the controller never sees it"
            ),
            "eta_norm": _num("Frobenius norm of the estimator weights"),
            "uhat": _vec3("disturbance estimate uhat_d"),
            "u_d": _vec3("virtual disturbance u_d"),
            "eo": _vec3("observer error X - Xhat (m, m/s, m/s^2)"),
            "frozen": {"type": "boolean", "description": "adaptation frozen (link attacked)"},
        },
        "nvsc.Estimator",
        "Controller internals of a follower at a control tick.",
    ),
    "nvsc.AttackWindow": _optional(
        _obj(
            {
                "vehicle": {
                    "type": "integer",
                    "description": "vehicle whose link is attacked (0: the leader's broadcast)",
                },
                "link": {"type": "string", "description": "attacked link kind, e.g. command"},
                "receiver": {
                    "type": "integer",
                    "description": "the one controller a state link "
                    "is attacked towards (dos.links.N.receiver); absent: every one",
                },
                "start_ns": {"type": "integer", "description": "window start (ns)"},
                "end_ns": {"type": "integer", "description": "window end, exclusive (ns)"},
                "duration_s": _num("window length (s)"),
            },
            "nvsc.AttackWindow",
            "One DoS window of the schedule, logged at its start time.",
        ),
        "receiver",
    ),
    # The two summary objects have keys that depend on the run (vehicles, nodes, links): each
    # log carries its own schema listing them (derived_schema), so that every field plots.
    "nvsc.Metrics": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "nvsc.Metrics",
        "description": "The SPEC 10 metrics of the run (see docs/metrics.md).",
        "type": "object",
    },
    "nvsc.RawFrame": _optional(
        _obj(
            {
                "side": {"type": "string", "description": "ctrl or plant side of the DoS proxy"},
                "channel": {
                    "type": "string",
                    "description": "channel it was on (bus.layout per-vehicle: ctrl/<v> "
                    "or plant/<v>, ctrl/<v>@<r> for a V2V link attacked apart; shared: the side)",
                },
                "id": {"type": "integer", "description": "CAN identifier (nvsc's)"},
                "data": {"type": "string", "description": "payload, hex"},
                "t_mono_ns": {
                    "type": "integer",
                    "description": "receive time, logger's clock (ns)",
                },
            },
            "nvsc.RawFrame",
            "One frame as the logger received it (bus runs only).",
        ),
        "channel",  # logs of earlier versions do not have it
    ),
    "nvsc.Drop": _optional(
        _obj(
            {
                "side": {"type": "string", "description": "side the frame came from"},
                "id": {"type": "integer", "description": "CAN identifier"},
                "link": {"type": "string", "description": "attacked link kind"},
                "vehicle": {
                    "type": "integer",
                    "description": "vehicle of the link (0: the leader)",
                },
                "receiver": {
                    "type": "integer",
                    "description": "the one controller a V2V link "
                    "attacked apart leads to (dos.links.N.receiver); absent: every one",
                },
                "t_run_ns": {
                    "type": "integer",
                    "description": "run time the proxy received it (ns)",
                },
                "data": {"type": "string", "description": "payload, hex"},
            },
            "nvsc.Drop",
            "A frame the DoS proxy dropped (bus runs only).",
        ),
        "receiver",
    ),
    "nvsc.NodeTiming": _obj(
        {
            "k": {"type": "integer", "description": "tick"},
            "late_ns": {"type": "integer", "description": "wake-up lateness vs the deadline (ns)"},
            "busy_ns": {"type": "integer", "description": "work time of the tick (ns)"},
        },
        "nvsc.NodeTiming",
        "Per-tick timing of one node of a bus run.",
    ),
    "nvsc.PlantEvent": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number"},
            "k": {"type": "integer", "description": "tick"},
            "kind": {"type": "string", "description": "timeout, recovered or non-finite"},
            "t_ns": {"type": "integer", "description": "run time of the event (ns)"},
        },
        "nvsc.PlantEvent",
        "A plant's deadline-monitor event (bus runs only).",
    ),
    "nvsc.SecurityAlert": _obj(
        {
            "k": {"type": "integer", "description": "tick of the receiver that raised it"},
            "t_ns": {"type": "integer", "description": "run time of that tick (ns)"},
            "link": {"type": "string", "description": "command/I, state/J (0: the leader)"},
            "kind": {
                "type": "string",
                "description": "conflict (two valid frames for one tick), mac (a frame "
                "without a valid MAC), rate (a flood), implausible (a state its source cannot "
                "have reached) or unknown (an identifier no node of the "
                "run sends on that channel; link CHANNEL:0xID, raised by the logger)",
            },
            "n": {"type": "integer", "description": "alerts of that kind at that tick"},
            "receiver": {"type": "string", "description": "node that raised it"},
        },
        "nvsc.SecurityAlert",
        "An intrusion alert of a receiver (bus runs only; docs/security.md).",
    ),
    "nvsc.BusMetrics": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "nvsc.BusMetrics",
        "description": "Bus figures of a run: frames per link, latency, misses (docs/runtime).",
        "type": "object",
    },
}

TOPICS = {
    "/leader/state": "nvsc.LeaderState",
    "/vehicle/{i}/state": "nvsc.VehicleState",
    "/vehicle/{i}/input": "nvsc.VehicleInput",
    "/vehicle/{i}/error": "nvsc.VehicleError",
    "/vehicle/{i}/estimator": "nvsc.Estimator",
    "/dos/windows": "nvsc.AttackWindow",
    "/run/metrics": "nvsc.Metrics",
}


class RunLogWriter:
    """Streaming writer of an nvsc MCAP log.

    Parameters
    ----------
    path
        Final file name; data go to ``path + ".part"`` until :meth:`close`.
    source
        ``"simulate"`` or ``"run"``.
    scenario_toml
        The resolved scenario, stored as metadata ``scenario``.
    """

    def __init__(
        self, path: str | Path, source: str, scenario_toml: str, extra: dict[str, str]
    ) -> None:
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + ".part")
        if (why := output_problem(self.path)) is not None:
            raise LogError(f"{self.path}: {why}")
        try:
            self._fh = self.part.open("wb")
        except OSError as exc:
            raise LogError(f"{self.path}: cannot write: {exc.strerror}") from exc
        self._w = Writer(self._fh, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=f"nvsc {__version__}")
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._w.add_metadata(
            "nvsc",
            {"version": __version__, "schema_version": SCHEMA_VERSION, "source": source, **extra},
        )
        self._w.add_metadata("scenario", {"toml": scenario_toml})

    def channel(self, topic: str, schema: str, spec: dict[str, Any] | None = None) -> int:
        """The channel id of ``topic`` (registered, with its schema, on first use).

        ``spec`` is the schema's text if it is not the declared one of :data:`SCHEMAS`.
        """
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schema_ids.get(schema) if spec is None else None
            if sid is None:
                body = SCHEMAS[schema] if spec is None else spec
                sid = self._w.register_schema(schema, "jsonschema", json.dumps(body).encode())
                if spec is None:
                    self._schema_ids[schema] = sid
            cid = self._w.register_channel(topic, "json", sid)
            self._channels[topic] = cid
            self._seq[cid] = 0
        return cid

    def write(self, cid: int, t_ns: int, msg: dict[str, Any]) -> None:
        """Write one message at log time ``t_ns``.

        Strict JSON (a NaN or an infinity is a ValueError): Foxglove reads messages with
        ``JSON.parse``, which refuses them.
        """
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
        self._w.add_message(cid, int(t_ns), data, int(t_ns), seq)

    def write_summary(self, topic: str, schema: str, t_ns: int, value: dict[str, Any]) -> None:
        """Write a summary object whose keys depend on the run (``/run/metrics``, ``/run/bus``)
        once, under a schema that lists all its fields; ``None`` entries are left out."""
        v = without_nulls(value)
        spec = {**SCHEMAS[schema], **derived_schema(v, _SUMMARY_HINTS.get(schema))}
        self.write(self.channel(topic, schema, spec), t_ns, v)

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """Add a metadata record (indexed in the summary: readable without the messages)."""
        self._w.add_metadata(name, values)

    def close(self) -> Path:
        """Finish the file and move it to its final name."""
        self._w.finish()
        self._fh.close()
        os.replace(self.part, self.path)
        return self.path

    def abort(self) -> None:
        """Finish what was written (readable) and leave it as ``.part``."""
        try:
            self._w.finish()
        finally:
            self._fh.close()

    def discard(self) -> None:
        """Remove what was written (a write failed: the disk is full, say)."""
        try:
            self._fh.close()
        except OSError:
            pass  # what it could not flush is discarded with the file
        self.part.unlink(missing_ok=True)


Entry = tuple[int, int, dict[str, Any]]
"""A message to write: log time (ns), channel id, the object."""


def write_simulation(
    path: str | Path,
    result: SimResult,
    metrics: dict[str, Any],
    scenario_toml: str,
    source: str = "simulate",
    extra: Callable[[RunLogWriter], Iterable[Iterable[Entry]]] | None = None,
    has_ctrl: np.ndarray | None = None,
    meta: dict[str, str] | None = None,
    summaries: Iterable[tuple[str, str, dict[str, Any]]] = (),
) -> Path:
    """Write a :class:`~nvsc.sim.SimResult` and its metrics as an MCAP log.

    Messages are written in log-time order (so each chunk's messages and its index are
    sorted, and a reader seeking a time touches one chunk). A bus run (``source="run"``)
    passes ``extra``, which registers its own channels and returns their messages as streams,
    each in log-time order, merged here with the ticks'; ``summaries`` (topic, schema, value)
    are written after everything else, next to ``/run/metrics``; ``has_ctrl`` (K, N) marks the
    ticks a controller journalled (estimator messages and commands exist only there).
    """
    setup = result.setup
    sc = setup.scenario
    w = RunLogWriter(
        path,
        source,
        scenario_toml,
        {"scenario": sc.scenario.name, "seed": str(sc.scenario.seed), **(meta or {})},
    )
    try:
        events = sorted(
            (int(s), link.vehicle, link.link, int(e), link.receiver)
            for link in setup.links
            for s, e in link.schedule.windows_ns
        )
        streams = [_ticks(w, result, events, has_ctrl)]
        if extra is not None:
            streams += list(extra(w))
        t_end = int(result.t_ns[-1]) if len(result.t_ns) else 0
        for t_ns, cid, msg in heapq.merge(*streams, key=operator.itemgetter(0)):
            w.write(cid, t_ns, msg)
            t_end = max(t_end, t_ns)
        for topic, schema, value in summaries:
            w.write_summary(topic, schema, t_end, value)
        w.write_summary("/run/metrics", "nvsc.Metrics", t_end, metrics)
        # The summary's metadata index makes these readable without reading the messages
        # (``nvsc log info`` on a long log).
        wins = [_window(*e) for e in events]
        w.metadata("run", {"metrics": json.dumps(metrics), "windows": json.dumps(wins)})
        return w.close()
    except OSError as exc:  # a full disk, a quota: nothing half-written is left behind
        w.discard()
        raise LogError(f"{w.path}: cannot write: {exc.strerror or exc}") from exc
    except BaseException:
        w.abort()
        raise


def _window(s: int, vehicle: int, link: str, end: int, receiver: int) -> dict[str, Any]:
    """An ``nvsc.AttackWindow`` record: start and end in ns (``receiver`` only for a state
    link attacked towards one controller)."""
    return {"vehicle": vehicle, "link": link, **({"receiver": receiver} if receiver else {}),
            "start_ns": s, "end_ns": end, "duration_s": (end - s) / 1e9}  # fmt: skip


def _ticks(
    w: RunLogWriter,
    result: SimResult,
    events: list[tuple[int, int, str, int]],
    has_ctrl: np.ndarray | None,
) -> Iterator[Entry]:
    """The messages of the control ticks and attack windows, in log-time order."""
    from nvsc.metrics import gaps

    if result.e is None:
        raise ValueError(
            "a run without its internals cannot be logged (simulate(..., internals=True))"
        )
    setup = result.setup
    n = setup.n
    t = result.t_ns
    g = gaps(setup, result.x0, result.x)
    lead = w.channel("/leader/state", "nvsc.LeaderState")
    chans = [
        (
            w.channel(f"/vehicle/{i + 1}/state", "nvsc.VehicleState"),
            w.channel(f"/vehicle/{i + 1}/input", "nvsc.VehicleInput"),
            w.channel(f"/vehicle/{i + 1}/error", "nvsc.VehicleError"),
            w.channel(f"/vehicle/{i + 1}/estimator", "nvsc.Estimator"),
        )
        for i in range(n)
    ]
    win = w.channel("/dos/windows", "nvsc.AttackWindow")
    ev = 0
    x = result.x.tolist()
    e = result.e.tolist()
    x0 = result.x0.tolist()
    for k in range(len(t)):
        tk = int(t[k])
        while ev < len(events) and events[ev][0] <= tk:
            yield events[ev][0], win, _window(*events[ev])
            ev += 1
        yield tk, lead, {
            "p_m": x0[k][0], "v_mps": x0[k][1], "a_mps2": x0[k][2],
            "f0_mps3": float(result.f0[k]),
        }  # fmt: skip
        for i in range(n):
            cs, ci, ce, cest = chans[i]
            xi = x[k][i]
            ei = e[k][i]
            yield tk, cs, {"vehicle": i + 1, "p_m": xi[0], "v_mps": xi[1], "a_mps2": xi[2]}
            ctrl_ok = has_ctrl is None or bool(has_ctrl[k, i])
            inp: dict[str, Any] = {"vehicle": i + 1, "seq": k}
            if ctrl_ok:
                inp["u_cmd_mps2"] = float(result.u_cmd[k, i])
            inp["u_applied_mps2"] = float(result.u_applied[k, i])
            inp["dropped"] = bool(result.dropped[k, i])
            inp["hold"] = bool(result.hold[k, i])
            yield tk, ci, inp
            yield tk, ce, {
                "vehicle": i + 1, "e_p_m": ei[0], "e_v_mps": ei[1], "e_a_mps2": ei[2],
                "gap_m": float(g[k, i]),
            }  # fmt: skip
            if not ctrl_ok:
                continue
            yield (
                tk,
                cest,
                {
                    "vehicle": i + 1,
                    "fhat_mps3": float(result.fhat[k, i]),
                    "f_true_mps3": float(result.f_true[k, i]),
                    "eta_norm": float(result.eta_norm[k, i]),
                    "uhat": result.uhat[k, i].tolist(),
                    "u_d": result.u_d[k, i].tolist(),
                    "eo": result.eo[k, i].tolist(),
                    "frozen": bool(result.frozen[k, i]),
                },
            )


# ---------------------------------------------------------------------------------------
# Reading
#
# A log is checked before the mcap reader trusts it: the magic at both ends, the footer and
# the summary's CRC (the reader seeks by the summary's offsets); chunks are read with their
# CRCs checked and every message is checked against the schema of its topic. So a corrupt,
# truncated or foreign file is a LogError naming it, never an exception from deep inside.

_MAGIC = b"\x89MCAP0\r\n"
#: The footer record: opcode, record length, summary start, summary-offset start, summary CRC.
_FOOTER = struct.Struct("<BQQQI")
_FOOTER_OPCODE = 0x02
_TRUNCATED = "truncated (no MCAP footer: an interrupted write?)"


class _Bounded:
    """A read-only view of an open file whose reads never ask for more than the file holds.

    The mcap reader asks for as many bytes as a record's length field says; a corrupt length
    thus becomes a short read (the reader's ``EndOfFile``), not an allocation of up to 2**64
    bytes.
    """

    def __init__(self, fh: BinaryIO, size: int) -> None:
        self._fh = fh
        self._size = size

    def read(self, n: int = -1) -> bytes:
        """Up to ``n`` bytes (all that is left if ``n < 0``)."""
        if n < 0:
            return self._fh.read()
        return self._fh.read(max(0, min(n, self._size - self._fh.tell())))

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        """Move to ``offset`` (as :meth:`io.IOBase.seek`)."""
        return self._fh.seek(offset, whence)

    def tell(self) -> int:
        """The current position."""
        return self._fh.tell()

    def seekable(self) -> bool:
        """Always true: the mcap reader then uses the summary's index."""
        return True


def _why(exc: BaseException) -> str:
    if isinstance(exc, EndOfFile):
        return "a record runs past the end of the file"
    if isinstance(exc, KeyError):
        return f"a record names id {exc} that the file does not define"
    return str(exc) or type(exc).__name__


@contextmanager
def _reading(path: Path) -> Iterator[None]:
    """Report what the mcap reader raises on a corrupt file as a :class:`LogError` naming it.

    Wrap only calls into the reader: anything else raised inside would be mislabelled.
    """
    try:
        yield
    except (OSError, *_BAD_FILE) as exc:
        raise _unreadable(path, exc) from exc


def _unreadable(path: Path, exc: Exception) -> LogError:
    if isinstance(exc, OSError):
        return LogError(f"{path}: cannot read: {exc.strerror or exc}")
    return LogError(f"{path}: not a readable MCAP file: corrupt ({_why(exc)})")


def _check_frame(fh: BinaryIO, size: int, path: Path) -> bool:
    """Check the magic, the footer and the summary's CRC; False if there is no footer."""
    bad = f"{path}: not a readable MCAP file"
    if size == 0:
        raise LogError(f"{bad}: the file is empty")
    if fh.read(len(_MAGIC)) != _MAGIC:
        raise LogError(f"{bad}: no MCAP magic at its start")
    end = size - len(_MAGIC) - _FOOTER.size  # where the footer record starts
    if end < len(_MAGIC):
        return False
    fh.seek(end)
    tail = fh.read(_FOOTER.size + len(_MAGIC))
    if tail[_FOOTER.size :] != _MAGIC:
        return False
    opcode, length, summary_start, _, crc = _FOOTER.unpack(tail[: _FOOTER.size])
    if opcode != _FOOTER_OPCODE or length != _FOOTER.size - 9:
        raise LogError(f"{bad}: corrupt (no valid footer record before the closing magic)")
    if summary_start != 0 and not len(_MAGIC) <= summary_start <= end:
        raise LogError(f"{bad}: corrupt (the footer's summary offset is outside the file)")
    if crc != 0:
        # The CRC covers the summary and the footer up to the CRC field.
        fh.seek(summary_start or end)
        data = fh.read(end + _FOOTER.size - 4 - (summary_start or end))
        if zlib.crc32(data) != crc:
            raise LogError(f"{bad}: corrupt (summary CRC mismatch)")
    return True


@contextmanager
def _open(path: Path, truncated_ok: bool) -> Iterator[tuple[IO[bytes], bool]]:
    """The log, its frame checked, and whether it is finished (has a footer).

    An unfinished file is refused unless ``truncated_ok``.
    """
    try:
        st = path.stat()
        if stat.S_ISDIR(st.st_mode):
            raise LogError(f"{path}: is a directory, not an MCAP file")
        if not stat.S_ISREG(st.st_mode):
            raise LogError(f"{path}: not a regular file")
        fh = path.open("rb")
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    with fh:
        try:
            finished = _check_frame(fh, st.st_size, path)
        except OSError as exc:
            raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from exc
        if not finished and not truncated_ok:
            raise LogError(f"{path}: not a readable MCAP file: {_TRUNCATED}")
        fh.seek(0)
        yield cast(IO[bytes], _Bounded(fh, st.st_size)), finished


def _salvage(fh: IO[bytes]) -> Iterator[McapRecord]:
    """The records of an unfinished file up to the cut (a chunk cut short is lost)."""
    try:
        yield from StreamReader(fh, skip_magic=False, validate_crcs=True).records
    except _BAD_FILE:
        return  # the cut: keep what came before it, as read_journal does


def _salvaged_messages(
    fh: IO[bytes], topics: list[str] | None
) -> Iterator[tuple[Schema | None, Channel, Message]]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for rec in _salvage(fh):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is not None and (topics is None or ch.topic in topics):
                yield schemas.get(ch.schema_id), ch, rec


#: Python types of the JSON types, exactly as :func:`json.loads` makes them (``type(True)`` is
#: ``bool``, never ``int``: an exact type test keeps the two apart).
_JSON_TYPES: dict[str, tuple[type, ...]] = {
    "number": (int, float),
    "integer": (int,),
    "string": (str,),
    "boolean": (bool,),
    "null": (type(None),),
    "object": (dict,),
    "array": (list,),
}
_ABSENT = object()
Check = Callable[[Any], str | None]


_KINDS = {bool: "boolean", int: "integer", float: "number", str: "string",
          type(None): "null", dict: "object", list: "array"}  # fmt: skip


def _kind(v: Any) -> str:
    return _KINDS.get(type(v), type(v).__name__)


def _compile(spec: dict[str, Any]) -> tuple[frozenset[type] | None, str, Check | None]:
    """The type test and the checker of the rest of a JSON Schema (the subset nvsc uses).

    Returns the exact Python types ``spec`` allows (None: any), their JSON names, and a
    checker of the value's content (None: nothing to check) covering ``required``,
    ``properties``, ``additionalProperties`` (a schema), ``minProperties``, ``items``,
    ``minItems`` and ``maxItems``. A checker returns what is wrong after the path of the
    field (``.a.0: expected number, got string``), or None. Scalars are tested inline by
    the enclosing object's checker: a message costs a few set look-ups, not a call per field.
    """
    t = spec.get("type")
    names = [t] if isinstance(t, str) else list(t or ())
    allowed = frozenset(x for n in names for x in _JSON_TYPES[n]) if names else None
    want = " or ".join(names)
    props = spec.get("properties", {})
    required = set(spec.get("required", ()))
    fields = tuple((k, k in required, *_compile(s)) for k, s in props.items())
    unlisted = tuple(k for k in spec.get("required", ()) if k not in props)
    extra = spec.get("additionalProperties")
    other = _compile(extra) if isinstance(extra, dict) else None
    min_props = spec.get("minProperties", 0)
    items = _compile(spec["items"]) if "items" in spec else None
    lo, hi = spec.get("minItems", 0), spec.get("maxItems")
    if not (fields or unlisted or other or min_props or items or lo or hi is not None):
        return allowed, want, None

    def one(path: str, x: Any, c: tuple[frozenset[type] | None, str, Check | None]) -> str | None:
        ok, w, sub = c
        if ok is not None and type(x) not in ok:
            return f"{path}: expected {w}, got {_kind(x)}"
        if sub is not None and (p := sub(x)) is not None:
            return f"{path}{p}"
        return None

    def check(v: Any) -> str | None:
        if type(v) is dict:
            for k, req, ok, w, sub in fields:
                x = v.get(k, _ABSENT)
                if x is _ABSENT:
                    if req:
                        return f".{k}: missing"
                elif ok is not None and type(x) not in ok:
                    return f".{k}: expected {w}, got {_kind(x)}"
                elif sub is not None and (p := sub(x)) is not None:
                    return f".{k}{p}"
            for k in unlisted:
                if k not in v:
                    return f".{k}: missing"
            if len(v) < min_props:
                return f": expected at least {min_props} entries, got {len(v)}"
            if other is not None:
                for k, x in v.items():
                    if k not in props and (p := one(f".{k}", x, other)) is not None:
                        return p
        elif type(v) is list:
            if len(v) < lo or (hi is not None and len(v) > hi):
                return f": expected {lo}..{'' if hi is None else hi} items, got {len(v)}"
            if items is not None:
                for i, x in enumerate(v):
                    if (p := one(f".{i}", x, items)) is not None:
                        return p
        return None

    return allowed, want, check


def _checker(spec: dict[str, Any]) -> Check:
    """A checker of a whole value against ``spec`` (see :func:`_compile`)."""
    allowed, want, sub = _compile(spec)

    def check(v: Any) -> str | None:
        if allowed is not None and type(v) not in allowed:
            return f": expected {want}, got {_kind(v)}"
        return None if sub is None else sub(v)

    return check


_NUMBER = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_PER_VEHICLE = (
    "min_gap_m",
    "rms_spacing_error_m",
    "max_abs_spacing_error_m",
    "max_abs_velocity_error_mps",
    "max_abs_accel_error_mps2",
    "chattering_index",
)
_DOS_ENTRY = {
    "type": "object",
    "properties": {
        "vehicle": _INT, "link": _STR, "attacked_fraction": _NUMBER, "n_windows": _INT,
        "longest_window_s": _NUMBER, "assumption1_holds": _BOOL,
        "assumption1_n0_required": _NUMBER, "assumption2_holds": _BOOL,
        "assumption2_kappa_required_s": _NUMBER, "lemma1_bound_s": _NUMBER,
        "lemma1_violations": _INT,
        "detection_latency_s": {
            "type": "object",
            "properties": {"max": _NUM_OR_NULL, "mean": _NUM_OR_NULL, "detected": _INT,
                           "undetected": _INT},
        },
    },
}  # fmt: skip
_DOS_ENTRY["required"] = list(_DOS_ENTRY["properties"])
_DOS_ENTRY["properties"]["detection_latency_s"]["required"] = ["undetected"]
#: What reading a log needs of its metrics (``/run/metrics``, metadata ``run``): the keys the
#: text, the report and the re-run use (docs/metrics.md); the written schema says only "object".
METRICS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "scenario": _STR, "seed": _INT, "controller": _STR, "timeout_action": _STR,
        "collided": _BOOL,
        "collisions": {"type": "array", "items": {"type": "object", "required": ["t", "i", "j"],
                       "properties": {"t": _NUMBER, "i": _INT, "j": _INT}}},
        **{k: {"type": "object", "minProperties": 1, "additionalProperties": _NUMBER}
           for k in _PER_VEHICLE},
        "evaluation_window_s": {"type": "array", "items": _NUMBER, "minItems": 2, "maxItems": 2},
        "dos": {"type": "array", "items": _DOS_ENTRY},
        "sim_s": _NUMBER, "wall_s": _NUMBER, "real_time_factor": _NUM_OR_NULL,
    },
}  # fmt: skip
METRICS_SCHEMA["required"] = [k for k in METRICS_SCHEMA["properties"]
                              if k not in ("sim_s", "wall_s", "real_time_factor")]  # fmt: skip
_SUMMARY_HINTS = {"nvsc.Metrics": METRICS_SCHEMA}


def metrics_of_message(v: dict[str, Any]) -> dict[str, Any]:
    """The metrics of a ``/run/metrics`` message as :func:`nvsc.metrics.compute` made them.

    The message leaves out what is ``None`` (Foxglove has no nullable type); this puts the
    nullable entries back: ``diverged``, ``real_time_factor`` and the detection latencies.
    """
    out = {"diverged": None, **v}
    if "wall_s" in out:
        out.setdefault("real_time_factor", None)
    for d in out.get("dos", []):
        lat = d.get("detection_latency_s")
        if isinstance(lat, dict):
            lat.setdefault("max", None)
            lat.setdefault("mean", None)
    return out


#: The schema of each fixed topic of an nvsc log (the per-vehicle and per-node ones by pattern).
_TOPIC_SCHEMAS = {
    **{t: s for t, s in TOPICS.items() if "{i}" not in t},
    "/bus/raw": "nvsc.RawFrame",
    "/dos/drops": "nvsc.Drop",
    "/plant/events": "nvsc.PlantEvent",
    "/security/alerts": "nvsc.SecurityAlert",
    "/run/bus": "nvsc.BusMetrics",
}
_VEHICLE_TOPIC = re.compile(r"/vehicle/[0-9]+/(state|input|error|estimator)")
_NODE_TOPIC = re.compile(r"/node/[^/]+/timing")


def _topic_schema(topic: str) -> str | None:
    if (m := _VEHICLE_TOPIC.fullmatch(topic)) is not None:
        return TOPICS[f"/vehicle/{{i}}/{m.group(1)}"]
    if _NODE_TOPIC.fullmatch(topic):
        return "nvsc.NodeTiming"
    return _TOPIC_SCHEMAS.get(topic)


@functools.lru_cache(maxsize=256)  # schema names come from the files read
def schema_checker(schema: str) -> Check:
    """The checker of the JSON objects of ``schema`` (see :func:`_compile`); a schema nvsc does
    not know must be a JSON object."""
    if schema == "nvsc.Metrics":
        base = _checker(METRICS_SCHEMA)

        def metrics(v: Any) -> str | None:
            p = base(v)
            if p is None:
                for k in _PER_VEHICLE[1:]:
                    if v[k].keys() != v["min_gap_m"].keys():
                        return f".{k}: not the vehicles of min_gap_m"
            return p

        return metrics
    return _checker(SCHEMAS.get(schema, {"type": "object"}))


@functools.lru_cache(maxsize=4096)
def _message_checker(topic: str, schema: str) -> Check:
    want = _topic_schema(topic)
    if want is not None and schema != want:
        msg = f": schema {schema!r}, expected {want!r}"
        return lambda _v: msg
    return schema_checker(want or schema)


def _problem(p: str) -> str:
    """A checker's result as text: ``a.0: expected ...`` or ``expected ...``."""
    return p[2:] if p.startswith(": ") else p[1:]


@dataclass(frozen=True)
class LogMessage:
    """One decoded message of a log."""

    topic: str
    schema: str
    log_time_ns: int
    data: dict[str, Any]


def _message(path: Path, schema: str, topic: str, message: Message) -> LogMessage:
    where = f"{path}: {topic} at {message.log_time} ns"
    try:
        data = json.loads(message.data)
    except (ValueError, RecursionError) as exc:  # JSON, UTF-8, nesting
        raise LogError(f"{where}: not a JSON message ({exc})") from exc
    p = _message_checker(topic, schema)(data)
    if p is not None:
        raise LogError(f"{where}: {_problem(p)}")
    return LogMessage(topic, schema, message.log_time, data)


def read_metadata(path: str | Path, truncated_ok: bool = False) -> dict[str, dict[str, str]]:
    """Metadata records of an nvsc log; raises :class:`LogError` for foreign or bad files.

    ``truncated_ok`` reads an unfinished file (no footer) up to its cut.
    """
    p = Path(path)
    with _open(p, truncated_ok) as (fh, finished), _reading(p):
        if finished:
            records: Iterable[Any] = make_reader(fh).iter_metadata()
        else:
            records = (r for r in _salvage(fh) if isinstance(r, Metadata))
        meta = {m.name: dict(m.metadata) for m in records}
    if "nvsc" not in meta:
        if not finished:
            raise LogError(f"{p}: not a readable MCAP file: truncated before its 'nvsc' "
                           "metadata (no MCAP footer: an interrupted write?)")  # fmt: skip
        raise LogError(f"{p}: an MCAP file, but not an nvsc log (no 'nvsc' metadata)")
    return meta


def metadata_json(
    path: str | Path, meta: dict[str, dict[str, str]], name: str, key: str, schema: str,
    many: bool = False,
) -> Any:  # fmt: skip
    """The JSON value under ``key`` of metadata record ``name``, checked against ``schema``
    (a list of such objects if ``many``)."""
    where = f"{path}: metadata {name}.{key}"
    raw = meta.get(name, {}).get(key)
    if raw is None:
        raise LogError(f"{where}: missing")
    try:
        v = json.loads(raw)
    except (ValueError, RecursionError) as exc:
        raise LogError(f"{where}: not JSON ({exc})") from exc
    check = schema_checker(schema)
    if many:
        if not isinstance(v, list):
            raise LogError(f"{where}: expected array, got {_kind(v)}")
        p = next((f".{i}{q}" for i, x in enumerate(v) if (q := check(x)) is not None), None)
    else:
        p = check(v)
    if p is not None:
        raise LogError(f"{where}: {_problem(p)}")
    return v


def is_finished(path: str | Path) -> bool:
    """Whether a log has its footer (an interrupted write has none); LogError if no MCAP."""
    p = Path(path)
    with _open(p, truncated_ok=True) as (_, finished):
        return finished


def read_summary(path: str | Path, truncated_ok: bool = False) -> Summary | None:
    """The summary section of a log (``None`` if it has none or, with ``truncated_ok``, if
    the file is unfinished)."""
    p = Path(path)
    with _open(p, truncated_ok) as (fh, finished):
        if not finished:
            return None
        with _reading(p):
            return make_reader(fh).get_summary()


def iter_messages(
    path: str | Path, topics: list[str] | None = None, truncated_ok: bool = False
) -> Iterator[LogMessage]:
    """Decoded messages in log-time order, each checked against its topic's schema.

    ``truncated_ok`` reads an unfinished file up to its cut, in file order.
    """
    p = Path(path)
    with _open(p, truncated_ok) as (fh, finished):
        items: Iterator[tuple[Schema | None, Channel, Message]]
        if finished:
            with _reading(p):
                reader = make_reader(fh, validate_crcs=True)
            items = iter(reader.iter_messages(topics=topics, log_time_order=True))
        else:
            items = _salvaged_messages(fh, topics)
        while True:
            try:  # not `with _reading(p)`: a context manager per message costs a microsecond
                item = next(items, None)
            except (OSError, *_BAD_FILE) as exc:
                raise _unreadable(p, exc) from exc
            if item is None:
                return
            schema, channel, message = item
            yield _message(p, schema.name if schema else "", channel.topic, message)


def as_arrays(path: str | Path, topic: str, fields: list[str]) -> dict[str, np.ndarray]:
    """Columns of one topic (``log_time_ns`` plus ``fields``)."""
    cols: dict[str, list[Any]] = {"log_time_ns": []}
    for f in fields:
        cols[f] = []
    for m in iter_messages(path, [topic]):
        cols["log_time_ns"].append(m.log_time_ns)
        for f in fields:
            cols[f].append(m.data[f])
    return {k: np.asarray(v) for k, v in cols.items()}
