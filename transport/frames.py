"""Frozen dataclasses of the bus frames, encoded and decoded strictly from the DBC.

``encode(frame) -> (can_id, payload)`` and ``decode(can_id, payload) -> frame``. Values out
of a signal's range, unknown identifiers, wrong lengths and (for commands) a CRC that does
not match raise :class:`~nvsc.errors.FrameError` naming the message and signal. zenoh
carries the same payload bytes under the keys of :mod:`transport.ids`.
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


class CrcError(FrameError):
    """A command frame whose CRC does not match its data ID and payload."""


@dataclass(frozen=True)
class LeaderState:
    """Leader state ``X_0`` (m, m/s, m/s^2)."""

    p_m: float
    v_mps: float
    a_mps2: float


@dataclass(frozen=True)
class LeaderRef:
    """Leader ``f_0`` (m/s^3) and its tick counter."""

    f0_mps3: float
    tick: int


@dataclass(frozen=True)
class VehicleState:
    """A follower's state (m, m/s, m/s^2)."""

    vehicle: int
    p_m: float
    v_mps: float
    a_mps2: float


@dataclass(frozen=True)
class PlantStatus:
    """A plant's report, sent right after its state: hold flag, echo of the last accepted
    command (``valid`` is false before the first one), the input applied over the last
    period (m/s^2), invalid frames seen, and the tick of the state it follows."""

    vehicle: int
    hold: bool
    last_seq: int
    u_applied_mps2: float
    invalid_count: int
    tick: int = 0
    valid: bool = True


@dataclass(frozen=True)
class Command:
    """A command to a plant (m/s^2) with its sequence number and alive counter."""

    vehicle: int
    seq: int
    u_mps2: float
    alive: int


@dataclass(frozen=True)
class NodeHello:
    """A node's liveness report to the supervisor (role codes in :data:`ROLES`)."""

    role: int
    index: int
    state: int
    pid: int


@dataclass(frozen=True)
class RunStart:
    """The supervisor's start signal: run time zero as Unix time (ns)."""

    t0_ns: int


#: Role codes of :class:`NodeHello`.
ROLES = {"leader": 1, "plant": 2, "controller": 3, "proxy": 4, "logger": 5}
ROLE_NAMES = {v: k for k, v in ROLES.items()}

Frame = LeaderState | LeaderRef | VehicleState | PlantStatus | Command | NodeHello | RunStart

_KIND = {
    LeaderState: ids.LEADER_STATE,
    LeaderRef: ids.LEADER_REF,
    VehicleState: ids.VEHICLE_STATE,
    PlantStatus: ids.PLANT_STATUS,
    Command: ids.COMMAND,
    NodeHello: ids.NODE_HELLO,
    RunStart: ids.RUN_START,
}
_CLASS = {kind.name: cls for cls, kind in _KIND.items()}


def _signals(frame: Frame) -> dict[str, Any]:
    d = dict(vars(frame))
    d.pop("vehicle", None)
    if isinstance(frame, PlantStatus):
        d["hold"] = int(frame.hold)
        d["valid"] = int(frame.valid)
    return d


def encode(frame: Frame) -> tuple[int, bytes]:
    """The CAN identifier and payload of ``frame``."""
    kind = _KIND[type(frame)]
    vehicle = getattr(frame, "vehicle", 0)
    try:
        can_id = kind.can_id(vehicle)
        msg = database().get_message_by_frame_id(can_id)
        sig = _signals(frame)
        if isinstance(frame, Command):
            sig["crc"] = 0
        data = bytearray(msg.encode(sig, strict=True, scaling=True))
    except (ValueError, KeyError, cantools.database.errors.EncodeError) as exc:
        raise FrameError(f"cannot encode {kind.message_name(vehicle)}: {exc}") from exc
    if isinstance(frame, Command):
        data[0] = crc8(ids.e2e_data_id(vehicle), bytes(data[1:]))
    return can_id, bytes(data)


def decode(can_id: int, data: bytes) -> Frame:
    """Decode a payload received with identifier ``can_id``."""
    try:
        kind, vehicle = ids.lookup(can_id)
    except KeyError as exc:
        raise FrameError(f"unknown frame id 0x{can_id:03X}") from exc
    name = kind.message_name(vehicle)
    if len(data) != kind.dlc:
        raise FrameError(f"{name} (0x{can_id:03X}): length {len(data)}, expected {kind.dlc}")
    if kind is ids.COMMAND:
        want = crc8(ids.e2e_data_id(vehicle), bytes(data[1:]))
        if data[0] != want:
            raise CrcError(f"{name} (0x{can_id:03X}): CRC 0x{data[0]:02X}, expected 0x{want:02X}")
    msg = database().get_message_by_frame_id(can_id)
    try:
        sig = msg.decode(bytes(data), decode_choices=False, scaling=True)
    except cantools.database.errors.DecodeError as exc:
        raise FrameError(f"{name} (0x{can_id:03X}): {exc}") from exc
    cls = _CLASS[kind.name]
    sig.pop("crc", None)
    if cls is PlantStatus:
        sig["hold"] = bool(sig["hold"])
        sig["valid"] = bool(sig["valid"])
    for k in ("tick", "last_seq", "invalid_count", "seq", "alive", "role", "index", "state"):
        if k in sig:
            sig[k] = int(sig[k])
    for k in ("pid", "t0_ns"):
        if k in sig:
            sig[k] = int(sig[k])
    if kind.per_vehicle:
        sig["vehicle"] = vehicle
    return cls(**sig)
