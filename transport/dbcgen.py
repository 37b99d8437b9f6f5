"""Generate ``transport/nvsc.dbc`` from :mod:`transport.ids` and the signal layouts below.

``python -m transport.dbcgen > transport/nvsc.dbc``; a test keeps the file current. The DBC
is then the source of truth: :mod:`transport.frames` encodes and decodes with cantools from
it, so a third-party tool (``cantools decode``, CANoe, SavvyCAN) reads the same frames.

Quantisation (little-endian, signed where marked):

- position: int30, 1 mm (+-537 km), and a 2-bit pair tag (the tick mod 4); velocity: int16,
  2 mm/s (+-65.5 m/s); acceleration: int16, 1 mm/s^2 (+-32.7 m/s^2);
- ``f0``: int32, 1e-4 m/s^3; commands and applied inputs: int16, 0.01 m/s^2 (+-327 m/s^2);
- counters: a 4-bit alive counter and a 16-bit sequence number (the command's tick).

E2E: commands carry a CRC-8 over their data ID and bytes 1..7 (which include the 16-bit
MAC, zero unless ``e2e.mac``). A state frame fills its 8 bytes, so the frame sent right after
it (``LeaderRef`` after ``LeaderState``, ``PlantStatus_i`` after ``VehicleState_i``) carries
the CRC and alive counter of the pair: its CRC covers its data ID, the state frame's 8 bytes
and its own bytes but the CRC byte.
"""

from __future__ import annotations

from dataclasses import dataclass

from transport.ids import (
    COMMAND,
    KINDS,
    LEADER_AUTH,
    LEADER_REF,
    LEADER_STATE,
    MAX_FOLLOWERS,
    NODE_HELLO,
    PLANT_STATUS,
    RUN_AUTH,
    RUN_START,
    VEHICLE_AUTH,
    VEHICLE_STATE,
    FrameKind,
)


@dataclass(frozen=True)
class Sig:
    """One signal: name, start bit, length, signedness, scale, unit, comment."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    unit: str
    comment: str


STATE = (
    Sig("p_m", 0, 30, True, 0.001, "m", "front-bumper position"),
    Sig("v_mps", 32, 16, True, 0.002, "m/s", "velocity"),
    Sig("a_mps2", 48, 16, True, 0.001, "m/s^2", "acceleration"),
)
#: The state frame's half of the pair check: which tick (mod 4) it belongs to.
PAIR_TAG = Sig("tag", 30, 2, False, 1, "", "tick mod 4: the status or ref frame it pairs with")


def _auth_layout(pair: str, whose: str) -> tuple[Sig, ...]:
    """A state pair's authenticator: the pair's tick and its MAC (:mod:`transport.secoc`)."""
    return (
        Sig("tick", 0, 16, False, 1, "", f"tick (mod 65536) of the {pair} pair"),
        Sig("mac", 16, 48, False, 1, "", "truncated HMAC-SHA256 over data ID, the full tick "
            f"and the pair's 16 bytes with the {whose} state key (e2e.mac)"),
    )  # fmt: skip


LAYOUTS: dict[str, tuple[Sig, ...]] = {
    LEADER_STATE.name: (*STATE, PAIR_TAG),
    LEADER_REF.name: (
        Sig("f0_mps3", 0, 32, True, 1e-4, "m/s^3", "leader f_0 of (4)"),
        Sig("tick", 32, 16, False, 1, "", "leader tick (mod 65536): freshness of the pair"),
        Sig("alive", 48, 4, False, 1, "", "E2E alive counter of the LeaderState/LeaderRef pair"),
        Sig("crc", 56, 8, False, 1, "", "CRC-8 SAE J1850 over data ID, LeaderState, bytes 0..6"),
    ),
    VEHICLE_STATE.name: (*STATE, PAIR_TAG),
    PLANT_STATUS.name: (
        Sig("hold", 0, 1, False, 1, "", "deadline timeout active"),
        Sig("valid", 1, 1, False, 1, "", "a command has been accepted (last_seq is meaningful)"),
        Sig("alive", 4, 4, False, 1, "", "E2E alive counter of the VehicleState/PlantStatus pair"),
        Sig("crc", 8, 8, False, 1, "", "CRC-8 SAE J1850 over data ID, VehicleState, bytes 0, 2..7"),
        Sig("last_seq", 16, 16, False, 1, "", "seq of the last accepted command"),
        Sig("u_applied_mps2", 32, 16, True, 0.01, "m/s^2", "input applied over the last period"),
        Sig("tick", 48, 16, False, 1, "", "plant tick of the state sent with it (mod 65536)"),
    ),
    NODE_HELLO.name: (
        Sig("role", 0, 8, False, 1, "", "1 leader, 2 plant, 3 controller, 4 proxy, 5 logger"),
        Sig("index", 8, 8, False, 1, "", "follower number (0 for other roles)"),
        Sig("state", 16, 8, False, 1, "", "0 ready, 1 running, 2 finished"),
        Sig("pid", 24, 8, False, 1, "", "process id mod 256 (tells restarts apart)"),
        Sig(
            "mac",
            32,
            32,
            False,
            1,
            "",
            "truncated HMAC-SHA256 over data ID and bytes 0..3 "
            "with the node's hello key (e2e.mac), else 0",
        ),
    ),
    RUN_START.name: (Sig("t0_ns", 0, 64, False, 1, "ns", "run time zero, Unix time (ns)"),),
    RUN_AUTH.name: (
        Sig(
            "mac",
            0,
            64,
            False,
            1,
            "",
            "truncated HMAC-SHA256 over data ID and RunStart's "
            "8 bytes with the start key (e2e.mac)",
        ),
    ),
    LEADER_AUTH.name: _auth_layout("LeaderState/LeaderRef", "leader's"),
    VEHICLE_AUTH.name: _auth_layout("VehicleState/PlantStatus", "plant's"),
    COMMAND.name: (
        Sig("crc", 0, 8, False, 1, "", "CRC-8 SAE J1850 over data ID and bytes 1..7"),
        Sig("alive", 8, 4, False, 1, "", "E2E alive counter"),
        Sig("seq", 16, 16, False, 1, "", "command sequence number (controller tick mod 65536)"),
        Sig("u_mps2", 32, 16, True, 0.01, "m/s^2", "commanded acceleration"),
        Sig("mac", 48, 16, False, 1, "", "truncated HMAC-SHA256 (e2e.mac), else 0"),
    ),
}


def limits(s: Sig) -> tuple[float, float]:
    """Physical range of a signal (its raw integer range times its scale)."""
    if s.signed:
        lo, hi = -(2 ** (s.length - 1)), 2 ** (s.length - 1) - 1
    else:
        lo, hi = 0, 2**s.length - 1
    return lo * s.scale, hi * s.scale


def _fmt(x: float) -> str:
    return f"{x:.10g}"


def _id(kind: FrameKind, vehicle: int) -> int:
    return kind.base_id if vehicle == 0 else kind.can_id(vehicle)


def _message(kind: FrameKind, vehicle: int) -> list[str]:
    name = kind.message_name(vehicle)
    out = [f"BO_ {_id(kind, vehicle)} {name}: {kind.dlc} {kind.sender}"]
    for s in LAYOUTS[kind.name]:
        lo, hi = limits(s)
        sign = "-" if s.signed else "+"
        # Raw integers exactly (a 64-bit MAC's maximum does not survive 10 digits).
        rng = f"{int(lo)}|{int(hi)}" if s.scale == 1 else f"{_fmt(lo)}|{_fmt(hi)}"
        out.append(
            f" SG_ {s.name} : {s.start}|{s.length}@1{sign} ({_fmt(s.scale)},0) "
            f'[{rng}] "{s.unit}" Vector__XXX'
        )
    return out


def render() -> str:
    """The whole DBC file."""
    lines = [
        'VERSION "nvsc 1"',
        "",
        "NS_ :",
        "",
        "BS_:",
        "",
        "BU_: Leader Plant Controller Node Supervisor",
        "",
    ]
    msgs: list[tuple[FrameKind, int]] = []
    for kind in KINDS:
        # Vehicle 0: the message of a vehicle's own channels (per-vehicle layout).
        vs = range(0, MAX_FOLLOWERS + 1) if kind.per_vehicle else [0]
        msgs += [(kind, v) for v in vs]
    for kind, v in msgs:
        lines += [*_message(kind, v), ""]
    lines.append('BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;')
    lines.append('BA_DEF_DEF_ "GenMsgCycleTime" 0;')
    for kind, v in msgs:
        lines.append(f'BA_ "GenMsgCycleTime" BO_ {_id(kind, v)} {kind.cycle_ms};')
    for kind, v in msgs:
        if kind.per_vehicle and v == 0:
            lines.append(
                f"CM_ BO_ {_id(kind, v)} \"{kind.name} on a vehicle's own channel "
                f'(bus.layout per-vehicle): every vehicle uses this identifier";'
            )
    for kind, v in msgs:
        for s in LAYOUTS[kind.name]:
            lines.append(f'CM_ SG_ {_id(kind, v)} {s.name} "{s.comment}";')
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    sys.stdout.write(render())
