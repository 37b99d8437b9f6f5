"""A user's DBC that moves nvsc's CAN frames to other identifiers (``bus.dbc``).

An nvsc bench often has to sit on a bus whose identifiers are taken: the override DBC names
nvsc messages (``Command_1``, ``LeaderState``, ...) at the identifiers they should use on the
wire. Their layout must be nvsc's, signal for signal (start bit, length, byte order, sign,
scale, offset), so that any tool decoding the bus with that DBC reads what nvsc sent; a
message it leaves out keeps its identifier of ``transport/nvsc.dbc``. Only the identifiers on
the wire change: the nodes, the E2E data IDs (nvsc's identifiers) and the logs keep nvsc's
own, and the CAN transport translates at its edge (:class:`transport.can_bus.CanTransport`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from nvsc.errors import FrameError
from nvsc.files import DBC_LIMIT, read_input
from transport import frames, ids
from transport.ids import FLOOD_ID

__all__ = ["DbcError", "read_id_map"]


class DbcError(FrameError):
    """A DBC override cannot be used: unreadable, not a DBC, or frames unlike nvsc's."""


def _load(path: Path) -> Database:
    try:
        text = read_input(path, DBC_LIMIT)
    except ValueError as exc:
        raise DbcError(f"{path}: {exc}") from exc
    try:
        s = text.decode("utf-8")
    except UnicodeDecodeError as exc:
        # DBC files are often cp1252; a NUL byte means it is not text at all.
        if b"\0" in text:
            raise DbcError(f"{path}: not a DBC file (binary data)") from exc
        s = text.decode("cp1252", errors="replace")
    log = logging.getLogger("cantools")
    level = log.level
    # cantools logs a warning for two messages on one identifier: read_id_map reports it.
    log.setLevel(logging.ERROR)
    try:
        db = cantools.database.load_string(s, database_format="dbc", strict=True)
    except cantools.database.UnsupportedDatabaseFormatError as exc:
        # cantools puts the parser's message (with the line and column) on several lines.
        detail = " ".join(str(exc).split())
        raise DbcError(f"{path}: not a valid DBC file: {detail}") from exc
    except (ValueError, KeyError, IndexError, TypeError, AttributeError) as exc:
        # What cantools' DBC loader raises for text that parses but is inconsistent
        # (overlapping signals, a multiplexer without its signal, bad numbers).
        raise DbcError(f"{path}: not a valid DBC file: {' '.join(str(exc).split())}") from exc
    finally:
        log.setLevel(level)
    assert isinstance(db, Database)
    return db


def _layout(m: Message) -> dict[str, tuple[object, ...]]:
    return {
        s.name: (s.start, s.length, s.byte_order, s.is_signed, s.is_float, s.scale, s.offset)
        for s in m.signals
    }


_FIELDS = ("start bit", "length", "byte order", "signedness", "float", "scale", "offset")


def _check_message(path: Path, m: Message, ours: Message) -> None:
    where = f"{path}: message {m.name!r}"
    if m.is_extended_frame or not 0 <= m.frame_id <= 0x7FF:
        raise DbcError(f"{where}: identifier {m.frame_id:#x} is not an 11-bit standard one")
    if m.length != ours.length:
        raise DbcError(f"{where}: {m.length} bytes, nvsc's has {ours.length}")
    theirs, mine = _layout(m), _layout(ours)
    for name in theirs.keys() - mine.keys():
        raise DbcError(f"{where}: signal {name!r} is not in nvsc's (signals: {', '.join(mine)})")
    for name, lay in mine.items():
        got = theirs.get(name)
        if got is None:
            raise DbcError(f"{where}: signal {name!r} is missing")
        diff = [
            f"{f} {a} (nvsc's {b})" for f, a, b in zip(_FIELDS, got, lay, strict=True) if a != b
        ]
        if diff:
            raise DbcError(f"{where}: signal {name!r}: {', '.join(diff)}")


def read_id_map(path: str | Path) -> dict[int, int]:
    """nvsc identifier -> wire identifier for the frames a DBC moves.

    Parameters
    ----------
    path
        The override DBC.

    Returns
    -------
    dict
        Only the identifiers that change; empty if the DBC moves nothing.

    Raises
    ------
    DbcError
        The file cannot be read or parsed, names a message nvsc does not have, lays one out
        differently, uses an extended identifier, or leaves two frames (moved or not) on one
        identifier, or one on the identifier of the proxy's junk frames.
    """
    p = Path(path)
    db = _load(p)
    ours = frames.database()
    by_name = {m.name: m for m in ours.messages}
    moved: dict[int, int] = {}
    for m in db.messages:
        mine = by_name.get(m.name)
        if mine is None:
            raise DbcError(
                f"{p}: message {m.name!r} is not an nvsc frame "
                "(names as in transport/nvsc.dbc, e.g. Command_1, LeaderState)"
            )
        _check_message(p, m, mine)
        if m.frame_id != mine.frame_id:
            moved[mine.frame_id] = m.frame_id
    on_wire: dict[int, str] = {}
    named = {m.name for m in db.messages}
    bases = {k.base_id for k in ids.KINDS if k.per_vehicle}
    for mine in ours.messages:
        if mine.frame_id in bases and mine.name not in named:
            # The per-vehicle channels' messages (Command, ...) share no channel with the
            # leader's frames or with other vehicles' numbered ones: an identifier those
            # were moved to is no clash with them unless the override names them too.
            continue
        wire = moved.get(mine.frame_id, mine.frame_id)
        if wire == FLOOD_ID:
            raise DbcError(
                f"{p}: message {mine.name!r} at {wire:#05x}, the identifier of the DoS proxy's "
                "junk frames"
            )
        other = on_wire.get(wire)
        if other is not None:
            raise DbcError(f"{p}: messages {other!r} and {mine.name!r} both at {wire:#05x}")
        on_wire[wire] = mine.name
    return moved
