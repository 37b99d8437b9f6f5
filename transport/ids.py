"""The one map of CAN identifiers, DBC message names, E2E data IDs and zenoh key expressions.

Every frame kind has a base identifier; per-vehicle kinds add the follower number
(1-based) to it: that is nvsc's identifier of a frame (what nodes, logs and E2E data IDs use),
for followers up to :data:`MAX_VEHICLE`. The DBC file (``transport/nvsc.dbc``, generated from
this module by ``python -m transport.dbcgen``) lists every message up to
:data:`MAX_FOLLOWERS`, and the per-vehicle kinds at their base identifier: the frames of a
vehicle's own channels (``bus.layout = "per-vehicle"``), where every vehicle's frames use the
same identifiers (:func:`channel_id_map`).
"""

from __future__ import annotations

from dataclasses import dataclass

#: Largest platoon whose frames can share one CAN segment (``bus.layout = "shared"``): the
#: DBC lists their messages one by one.
MAX_FOLLOWERS = 32
#: Largest follower number nvsc's identifiers hold (base identifier + vehicle stays below the
#: next kind's base): the limit of a per-vehicle run, whose channels reuse identifiers.
MAX_VEHICLE = 127


@dataclass(frozen=True)
class FrameKind:
    """One kind of frame.

    Attributes
    ----------
    name
        DBC message name (per-vehicle kinds get ``_<i>`` appended).
    base_id
        CAN identifier of the leader frame, or of vehicle 0 for per-vehicle kinds.
    per_vehicle
        Whether there is one message per follower.
    dlc
        Payload length (bytes).
    cycle_ms
        Nominal cycle time (DBC ``GenMsgCycleTime``).
    sender
        DBC node that sends it.
    zenoh_key
        Key expression under the run's prefix; ``{i}`` is the follower number.
    """

    name: str
    base_id: int
    per_vehicle: bool
    dlc: int
    cycle_ms: int
    sender: str
    zenoh_key: str

    def can_id(self, vehicle: int = 0) -> int:
        """The CAN identifier for ``vehicle`` (ignored for leader frames)."""
        if self.per_vehicle and not 1 <= vehicle <= MAX_VEHICLE:
            raise ValueError(f"vehicle must be 1..{MAX_VEHICLE}, got {vehicle}")
        return self.base_id + (vehicle if self.per_vehicle else 0)

    def message_name(self, vehicle: int = 0) -> str:
        """The DBC message name for ``vehicle`` (0: the per-vehicle channels' message)."""
        return f"{self.name}_{vehicle}" if self.per_vehicle and vehicle else self.name

    def key(self, prefix: str, vehicle: int = 0) -> str:
        """The zenoh key expression under ``prefix`` for ``vehicle``."""
        return f"{prefix}/{self.zenoh_key.format(i=vehicle)}"


LEADER_STATE = FrameKind("LeaderState", 0x100, False, 8, 10, "Leader", "leader/state")
LEADER_REF = FrameKind("LeaderRef", 0x101, False, 8, 10, "Leader", "leader/ref")
VEHICLE_STATE = FrameKind("VehicleState", 0x200, True, 8, 10, "Plant", "vehicle/{i}/state")
PLANT_STATUS = FrameKind("PlantStatus", 0x280, True, 8, 10, "Plant", "vehicle/{i}/status")
COMMAND = FrameKind("Command", 0x300, True, 8, 10, "Controller", "vehicle/{i}/command")
# SecOC authenticators of the state pairs (``e2e.mac``): a state pair fills its 16 bytes, so
# its MAC travels in a third frame, sent right after it.
LEADER_AUTH = FrameKind("LeaderAuth", 0x102, False, 8, 10, "Leader", "leader/auth")
VEHICLE_AUTH = FrameKind("VehicleAuth", 0x380, True, 8, 10, "Plant", "vehicle/{i}/auth")

# Run control: low identifiers win CAN arbitration. Not forwarded by the DoS proxy.
NODE_HELLO = FrameKind("NodeHello", 0x010, False, 8, 100, "Node", "control/hello")
RUN_START = FrameKind("RunStart", 0x011, False, 8, 0, "Supervisor", "control/start")
#: The start's authenticator (``e2e.mac``), sent right after it.
RUN_AUTH = FrameKind("RunStartAuth", 0x012, False, 8, 0, "Supervisor", "control/start_auth")

KINDS: tuple[FrameKind, ...] = (
    NODE_HELLO,
    RUN_START,
    RUN_AUTH,
    LEADER_STATE,
    LEADER_REF,
    LEADER_AUTH,
    VEHICLE_STATE,
    PLANT_STATUS,
    COMMAND,
    VEHICLE_AUTH,
)
#: Frames the DoS proxy forwards from the controller side to the plant side.
TO_PLANT: tuple[FrameKind, ...] = (COMMAND,)
#: Frames the DoS proxy forwards from the plant side to the controller side.
TO_CONTROLLER: tuple[FrameKind, ...] = (
    LEADER_STATE, LEADER_REF, LEADER_AUTH, VEHICLE_STATE, PLANT_STATUS, VEHICLE_AUTH,
)  # fmt: skip


def lookup(can_id: int) -> tuple[FrameKind, int]:
    """``(kind, vehicle)`` of a CAN identifier; ``KeyError`` if it is not an nvsc frame."""
    got = _LOOKED_UP.get(can_id)
    if got is None:
        got = _lookup(can_id)
        if 0 <= can_id <= 0x7FF:  # every receiver asks for every frame: remembered
            _LOOKED_UP[can_id] = got
    return got


_LOOKED_UP: dict[int, tuple[FrameKind, int]] = {}


def _lookup(can_id: int) -> tuple[FrameKind, int]:
    for kind in KINDS:
        if kind.per_vehicle:
            v = can_id - kind.base_id
            if 1 <= v <= MAX_VEHICLE:
                return kind, v
        elif can_id == kind.base_id:
            return kind, 0
    raise KeyError(can_id)


#: Identifier of the DoS proxy's junk frames (``flood``): it wins arbitration over every
#: nvsc frame, and no nvsc frame may be moved onto it (``bus.dbc``).
FLOOD_ID = 0x001

#: zenoh key of a frame whose identifier is not an nvsc frame (e.g. injected junk).
RAW_KEY = "can/{id:03x}"


def raw_key(prefix: str, can_id: int) -> str:
    """The zenoh key that carries an arbitrary 11-bit identifier under ``prefix``."""
    if not 0 <= can_id <= 0x7FF:
        raise ValueError(f"not an 11-bit CAN identifier: {can_id:#x}")
    return f"{prefix}/{RAW_KEY.format(id=can_id)}"


def parse_raw_key(prefix: str, key: str) -> int | None:
    """Inverse of :func:`raw_key`; ``None`` for any other key."""
    head = f"{prefix}/can/"
    if not key.startswith(head) or len(key) != len(head) + 3:
        return None
    try:
        return int(key[len(head) :], 16)
    except ValueError:
        return None


def channel_id_map(vehicle: int) -> dict[int, int]:
    """nvsc identifier -> identifier on the wire of ``vehicle``'s own channels (per-vehicle
    layout): its frames go at their kind's base identifier, as every other vehicle's do on
    theirs (the E2E data IDs stay nvsc's, so a frame copied to another vehicle's channel
    fails its CRC). Empty for the leader's channels (0), whose identifiers are their own."""
    if vehicle == 0:
        return {}
    return {k.can_id(vehicle): k.base_id for k in KINDS if k.per_vehicle}


def e2e_data_id(vehicle: int, kind: FrameKind = COMMAND) -> int:
    """The 16-bit E2E data ID of a protected frame: its CAN identifier."""
    return kind.can_id(vehicle)


#: E2E-protected frames that also protect the state frame sent just before them (the state
#: fills its 8 bytes): protected kind -> companion kind.
PAIRS: dict[FrameKind, FrameKind] = {LEADER_REF: LEADER_STATE, PLANT_STATUS: VEHICLE_STATE}
#: The authenticator frame of each pair (by the kind that closes the pair).
AUTHS: dict[FrameKind, FrameKind] = {LEADER_REF: LEADER_AUTH, PLANT_STATUS: VEHICLE_AUTH}
#: Byte that carries the CRC, per protected kind.
CRC_BYTE: dict[str, int] = {COMMAND.name: 0, LEADER_REF.name: 7, PLANT_STATUS.name: 1}
