"""Frozen dataclasses of the bus frames, encoded and decoded strictly from the DBC.

``encode(frame) -> (can_id, payload)`` and ``decode(can_id, payload) -> frame``. Values out
of a signal's range, unknown identifiers, wrong lengths and a CRC that does not match raise
:class:`~nvsc.errors.FrameError` naming the message and signal. zenoh carries the same
payload bytes under the keys of :mod:`transport.ids`.

E2E: a command's CRC covers its own bytes. ``LeaderRef`` and ``PlantStatus`` protect the
pair they form with the state frame sent just before them (:data:`transport.ids.PAIRS`):
:func:`encode` and :func:`decode` take that frame's payload as ``companion``; without it a
pair frame is decoded unchecked (for tools that only look), never by a receiver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple

import cantools
from cantools.database.can import Database

from nvsc.errors import FrameError
from transport import ids
from transport.e2e import crc8

DBC_PATH = Path(__file__).with_name("nvsc.dbc")


@cache
def database() -> Database:
    """The project's DBC, loaded once (strict: overlapping signals are an error)."""
    return cantools.database.load_file(str(DBC_PATH), strict=True)


def _codec(kind: ids.FrameKind, can_id: int) -> Any:
    """The cantools message that lays out a frame of ``kind``: per-vehicle kinds share one
    layout, the message of a vehicle's own channel (so followers beyond the DBC's shared-bus
    list encode too)."""
    return database().get_message_by_frame_id(kind.base_id if kind.per_vehicle else can_id)


@cache
def _field(kind_name: str, signal: str) -> tuple[int, int]:
    """``(start bit, length)`` of an unsigned little-endian signal of a kind, from the DBC."""
    kind = next(k for k in ids.KINDS if k.name == kind_name)
    sig = database().get_message_by_frame_id(kind.base_id).get_signal_by_name(signal)
    if sig.byte_order != "little_endian" or sig.is_signed or sig.scale != 1 or sig.offset:
        raise FrameError(f"{kind_name}.{signal} is not a plain unsigned little-endian signal")
    return sig.start, sig.length


def peek_tick(can_id: int, data: bytes) -> int | None:
    """The ``tick`` signal of a ``LeaderRef`` or ``PlantStatus`` payload, unchecked (what a
    receiver needs to find the state frame it pairs with before it checks the pair); ``None``
    for another frame or a wrong length."""
    try:
        plan = _plan_of(can_id)
    except KeyError:
        return None
    if plan.tick is None or len(data) != plan.kind.dlc:
        return None
    start, length = plan.tick
    return (int.from_bytes(data, "little") >> start) & ((1 << length) - 1)


class CrcError(FrameError):
    """A command frame whose CRC does not match its data ID and payload."""


@dataclass(frozen=True)
class LeaderState:
    """Leader state ``X_0`` (m, m/s, m/s^2) and its pair tag (the tick mod 4)."""

    p_m: float
    v_mps: float
    a_mps2: float
    tag: int = 0


@dataclass(frozen=True)
class LeaderRef:
    """Leader ``f_0`` (m/s^3), the tick (mod 65536) and the pair's alive counter."""

    f0_mps3: float
    tick: int
    alive: int = 0


@dataclass(frozen=True)
class VehicleState:
    """A follower's state (m, m/s, m/s^2) and its pair tag (the tick mod 4)."""

    vehicle: int
    p_m: float
    v_mps: float
    a_mps2: float
    tag: int = 0


@dataclass(frozen=True)
class PlantStatus:
    """A plant's report, sent right after its state: hold flag, echo of the last accepted
    command (``valid`` is false before the first one), the input applied over the last
    period (m/s^2), the tick of the state it follows and the pair's alive counter."""

    vehicle: int
    hold: bool
    last_seq: int
    u_applied_mps2: float
    tick: int = 0
    valid: bool = True
    alive: int = 0


@dataclass(frozen=True)
class Command:
    """A command to a plant (m/s^2) with its sequence number, alive counter and MAC (0: none)."""

    vehicle: int
    seq: int
    u_mps2: float
    alive: int
    mac: int = 0


@dataclass(frozen=True)
class NodeHello:
    """A node's liveness report to the supervisor (role codes in :data:`ROLES`) and its MAC
    (0: none)."""

    role: int
    index: int
    state: int
    pid: int
    mac: int = 0


@dataclass(frozen=True)
class RunStart:
    """The supervisor's start signal: run time zero as Unix time (ns)."""

    t0_ns: int


@dataclass(frozen=True)
class RunStartAuth:
    """The MAC of the ``RunStart`` sent just before it (:mod:`transport.secoc`)."""

    mac: int


@dataclass(frozen=True)
class LeaderAuth:
    """The MAC of the leader's pair of ``tick`` (mod 65536) (:mod:`transport.secoc`)."""

    tick: int
    mac: int


@dataclass(frozen=True)
class VehicleAuth:
    """The MAC of follower ``vehicle``'s pair of ``tick`` (mod 65536)."""

    vehicle: int
    tick: int
    mac: int


#: Role codes of :class:`NodeHello`.
ROLES = {"leader": 1, "plant": 2, "controller": 3, "proxy": 4, "logger": 5}
ROLE_NAMES = {v: k for k, v in ROLES.items()}

Frame = (
    LeaderState | LeaderRef | VehicleState | PlantStatus | Command | NodeHello | RunStart
    | RunStartAuth | LeaderAuth | VehicleAuth
)  # fmt: skip

_KIND = {
    LeaderState: ids.LEADER_STATE,
    LeaderRef: ids.LEADER_REF,
    VehicleState: ids.VEHICLE_STATE,
    PlantStatus: ids.PLANT_STATUS,
    Command: ids.COMMAND,
    NodeHello: ids.NODE_HELLO,
    RunStart: ids.RUN_START,
    RunStartAuth: ids.RUN_AUTH,
    LeaderAuth: ids.LEADER_AUTH,
    VehicleAuth: ids.VEHICLE_AUTH,
}
_CLASS = {kind.name: cls for cls, kind in _KIND.items()}


def _signals(frame: Frame) -> dict[str, Any]:
    d = dict(vars(frame))
    d.pop("vehicle", None)
    if isinstance(frame, PlantStatus):
        d["hold"] = int(frame.hold)
        d["valid"] = int(frame.valid)
    return d


def _crc_of(kind: ids.FrameKind, vehicle: int, data: bytes, companion: bytes) -> int:
    i = ids.CRC_BYTE[kind.name]
    return crc8(ids.e2e_data_id(vehicle, kind), companion + data[:i] + data[i + 1 :])


@cache
def _bounds(name: str) -> tuple[frozenset[str], tuple[tuple[str, float, float], ...]] | None:
    """The signals of message ``name`` and the physical range cantools' strict encode
    accepts for each (its own formula: the DBC's limits widened by a millionth of a step);
    ``None`` for a message whose check is not only that (value tables)."""
    msg = database().get_message_by_name(name)
    if msg.is_container or msg.is_multiplexed():
        return None
    out = []
    for sig in msg.signals:
        if sig.conversion.choices:
            return None
        tol = abs(sig.conversion.scale) * 1e-6
        out.append((sig.name, -math.inf if sig.minimum is None else sig.minimum - tol,
                    math.inf if sig.maximum is None else sig.maximum + tol))  # fmt: skip
    return frozenset(s for s, _, _ in out), tuple(out)


#: The value types cantools' strict check takes as plain numbers.
_PLAIN = (int, float, bool)


def _encodable(msg: Any, sig: dict[str, Any]) -> bool:
    """Whether cantools' strict check would pass ``sig`` for ``msg``: exactly its signals,
    each a plain number within its range. ``False`` means "not known to pass": the caller
    then lets cantools check (and word the error), so the check costs no behaviour."""
    b = _bounds(msg.name)
    if b is None or sig.keys() != b[0]:
        return False
    for name, lo, hi in b[1]:
        v = sig[name]
        if type(v) not in _PLAIN or not lo <= v <= hi:  # NaN fails here too
            return False
    return True


def encode(frame: Frame, companion: bytes | None = None) -> tuple[int, bytes]:
    """The CAN identifier and payload of ``frame``.

    ``companion`` is the payload of the state frame a ``LeaderRef`` or ``PlantStatus``
    protects (required for those).
    """
    kind = _KIND[type(frame)]
    vehicle = getattr(frame, "vehicle", 0)
    name = kind.message_name(vehicle)
    try:
        can_id = kind.can_id(vehicle)
        msg = _codec(kind, can_id)
        sig = _signals(frame)
        if kind.name in ids.CRC_BYTE:
            sig["crc"] = 0
        # What cantools' strict mode checks, checked here first (its check took two thirds
        # of an encode); anything not known to pass gets cantools' own check and error.
        data = bytearray(msg.encode(sig, strict=not _encodable(msg, sig), scaling=True))
    except (
        ValueError,
        KeyError,
        TypeError,
        OverflowError,
        cantools.database.errors.EncodeError,
    ) as exc:  # OverflowError: an infinite value
        raise FrameError(f"cannot encode {name}: {exc}") from exc
    if kind.name in ids.CRC_BYTE:
        if kind in ids.PAIRS and (companion is None or len(companion) != ids.PAIRS[kind].dlc):
            raise FrameError(
                f"cannot encode {name}: needs the payload of the state frame it protects"
            )
        data[ids.CRC_BYTE[kind.name]] = _crc_of(kind, vehicle, bytes(data), companion or b"")
    return can_id, bytes(data)


def encode_pair(state: LeaderState | VehicleState, status: LeaderRef | PlantStatus) -> tuple[
    tuple[int, bytes], tuple[int, bytes]
]:  # fmt: skip
    """A state frame and the frame that protects it, in sending order."""
    sid, sdata = encode(state)
    return (sid, sdata), encode(status, companion=sdata)


#: Frames decoded lately, by ``(can_id, data, companion)``: the nodes a process hosts hear
#: the same frames (every controller of a side the leader's pair), and a frame is a frozen
#: value. Only frames that decoded are kept (a bad one raises each time). Bounded.
_DECODED: dict[tuple[int, bytes, bytes | None], Frame] = {}
_DECODED_MAX = 4096


def decode(can_id: int, data: bytes, companion: bytes | None = None) -> Frame:
    """Decode a payload received with identifier ``can_id``.

    A command's CRC is always checked; a ``LeaderRef``'s or ``PlantStatus``'s when the
    payload of the state frame it protects is given as ``companion``.
    """
    key = (can_id, bytes(data), None if companion is None else bytes(companion))
    got = _DECODED.get(key)
    if got is None:
        got = _decode(can_id, key[1], key[2])
        if len(_DECODED) >= _DECODED_MAX:
            _DECODED.clear()
        _DECODED[key] = got
    return got


def _decode(can_id: int, data: bytes, companion: bytes | None) -> Frame:
    try:
        p = _plan_of(can_id)
    except KeyError as exc:
        raise FrameError(f"unknown frame id 0x{can_id:03X}") from exc
    kind, vehicle, msg = p.kind, p.vehicle, p.msg
    if len(data) != kind.dlc:
        name = kind.message_name(vehicle)
        raise FrameError(f"{name} (0x{can_id:03X}): length {len(data)}, expected {kind.dlc}")
    if p.crc_byte is not None and (p.pair_dlc is None or companion is not None):
        if p.pair_dlc is not None and len(companion or b"") != p.pair_dlc:
            raise CrcError(f"{kind.message_name(vehicle)} (0x{can_id:03X}): the state frame it "
                           f"protects has {len(companion or b'')} bytes")  # fmt: skip
        want = _crc_of(kind, vehicle, bytes(data), companion or b"")
        if data[p.crc_byte] != want:
            raise CrcError(f"{kind.message_name(vehicle)} (0x{can_id:03X}): CRC "
                           f"0x{data[p.crc_byte]:02X}, expected 0x{want:02X}")  # fmt: skip
    try:
        sig = msg.decode(bytes(data), decode_choices=False, scaling=True)
    except cantools.database.errors.DecodeError as exc:
        raise FrameError(f"{kind.message_name(vehicle)} (0x{can_id:03X}): {exc}") from exc
    sig.pop("crc", None)
    for k in p.bools:
        sig[k] = bool(sig[k])
    for k in p.ints:
        sig[k] = int(sig[k])
    if kind.per_vehicle:
        sig["vehicle"] = vehicle
    return p.cls(**sig)


#: Signals decoded as integers and as flags (the frames' fields of those types).
_INT_FIELDS = ("tick", "last_seq", "seq", "alive", "role", "index", "state", "mac", "tag", "pid",
               "t0_ns")  # fmt: skip
_BOOL_FIELDS = {PlantStatus: ("hold", "valid")}


class _Plan(NamedTuple):
    """How a frame at one identifier decodes, found once per identifier."""

    kind: ids.FrameKind
    vehicle: int
    msg: Any  # the cantools message
    cls: type
    crc_byte: int | None  # None: no CRC
    ints: tuple[str, ...]  # signals decoded as integers
    bools: tuple[str, ...]  # and as flags
    pair_dlc: int | None  # the length of the state frame it protects (None: not a pair's)
    tick: tuple[int, int] | None  # a pair frame's tick signal: start bit, length


#: :class:`_Plan` by identifier (11-bit nvsc identifiers only: bounded).
_PLANS: dict[int, _Plan] = {}


def _plan_of(can_id: int) -> _Plan:
    """The plan of ``can_id``; ``KeyError`` for an identifier that is no nvsc frame's."""
    p = _PLANS.get(can_id)
    if p is None:
        kind, vehicle = ids.lookup(can_id)
        msg = _codec(kind, can_id)
        names = {s.name for s in msg.signals}
        cls = _CLASS[kind.name]
        pair = ids.PAIRS.get(kind)
        p = _PLANS[can_id] = _Plan(
            kind, vehicle, msg, cls, ids.CRC_BYTE.get(kind.name),
            tuple(k for k in _INT_FIELDS if k in names), _BOOL_FIELDS.get(cls, ()),
            None if pair is None else pair.dlc,
            _field(kind.name, "tick") if pair is not None else None,
        )  # fmt: skip
    return p
