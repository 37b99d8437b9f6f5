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

from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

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
        kind, _ = ids.lookup(can_id)
    except KeyError:
        return None
    if kind not in ids.PAIRS or len(data) != kind.dlc:
        return None
    start, length = _field(kind.name, "tick")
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
        data = bytearray(msg.encode(sig, strict=True, scaling=True))
    except (ValueError, KeyError, cantools.database.errors.EncodeError) as exc:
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
        kind, vehicle = ids.lookup(can_id)
    except KeyError as exc:
        raise FrameError(f"unknown frame id 0x{can_id:03X}") from exc
    name = kind.message_name(vehicle)
    if len(data) != kind.dlc:
        raise FrameError(f"{name} (0x{can_id:03X}): length {len(data)}, expected {kind.dlc}")
    if kind.name in ids.CRC_BYTE and (kind not in ids.PAIRS or companion is not None):
        i = ids.CRC_BYTE[kind.name]
        if kind in ids.PAIRS and len(companion or b"") != ids.PAIRS[kind].dlc:
            raise CrcError(f"{name} (0x{can_id:03X}): the state frame it protects has "
                           f"{len(companion or b'')} bytes")  # fmt: skip
        want = _crc_of(kind, vehicle, bytes(data), companion or b"")
        if data[i] != want:
            raise CrcError(f"{name} (0x{can_id:03X}): CRC 0x{data[i]:02X}, expected 0x{want:02X}")
    msg = _codec(kind, can_id)
    try:
        sig = msg.decode(bytes(data), decode_choices=False, scaling=True)
    except cantools.database.errors.DecodeError as exc:
        raise FrameError(f"{name} (0x{can_id:03X}): {exc}") from exc
    cls = _CLASS[kind.name]
    sig.pop("crc", None)
    if cls is PlantStatus:
        sig["hold"] = bool(sig["hold"])
        sig["valid"] = bool(sig["valid"])
    for k in ("tick", "last_seq", "seq", "alive", "role", "index", "state", "mac", "tag"):
        if k in sig:
            sig[k] = int(sig[k])
    for k in ("pid", "t0_ns"):
        if k in sig:
            sig[k] = int(sig[k])
    if kind.per_vehicle:
        sig["vehicle"] = vehicle
    return cls(**sig)
