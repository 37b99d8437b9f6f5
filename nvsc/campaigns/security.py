"""The security campaign: a bus run attacked from a foreign process, per attack and transport.

The attacker joins the run as an outside party would: python-can's own ``can.Bus`` on the
run's udp_multicast groups, or a foreign zenoh session on the run's router, with no code of
nvsc's endpoints (frames are built with :mod:`transport.frames`, i.e. the DBC, as any tool
reading the DBC could). It reacts to the genuine frames of vehicle 2 for
:data:`ATTACK_FRAMES` frames, starting :data:`WARM_FRAMES` frames into the run. Each row
of the report says what the receivers counted, how many forgeries were applied (commands the
plant applied that the controller did not send; states the controllers computed with that
the plant did not have), the alerts, and the outcome.

``python scripts/security.py`` writes docs/security.md from :func:`campaign`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import random
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nvsc.errors import FrameError, NvscError
from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.supervisor import RunOutcome, Supervisor
from nvsc.setup import build_setup
from scenarios import dump_toml, load_scenario
from transport import frames, ids, quant, secoc

VEHICLE = 2
#: The compromised node of the "with a node's key" rows: controller 3 (it listens to
#: vehicle 2's states under the paper's LPF topology, so it holds their key).
INSIDER = 3
#: Genuine frames of the attacked kind to let pass first (about 1.5 s), then attacked.
WARM_FRAMES = 150
ATTACK_FRAMES = 300
RUN_S = 6.0
SPEED = 0.5


@dataclass(frozen=True)
class Attack:
    """One row: what the attacker does, with which keys (a link name of
    :mod:`transport.secoc`, or none), and whether the run authenticates (``e2e.mac``)."""

    name: str
    kind: str
    mac: bool
    key_of: str | None = None

    @property
    def label(self) -> str:
        return self.name + (" (MAC on)" if self.mac else "")


ATTACKS: tuple[Attack, ...] = (
    Attack("none (baseline)", "none", False),
    Attack("none (baseline)", "none", True),
    Attack("replay of captured commands, 0.5 s late", "replay", False),
    Attack("forged command, wrong CRC", "crc", False),
    Attack("forged command +20 m/s^2, CRC and counter right", "forge_command", False),
    Attack("forged command +20 m/s^2, CRC and counter right", "forge_command", True),
    Attack("forged command with controller 3's key", "forge_command", True, "command/3"),
    Attack("forged state pair +5 m, CRC and counter right", "forge_state", False),
    Attack("forged state pair +5 m, CRC and counter right", "forge_state", True),
    Attack("forged state pair with controller 3's key for state/2", "forge_state", True,
           "state/2"),
    Attack("junk flood (random identifiers and bytes), 2 s", "flood", False),
    Attack("malformed datagrams / foreign keys", "malformed", False),
    Attack("forged hellos and starts before the start", "control", False),
    Attack("forged hellos and starts before the start", "control", True),
)  # fmt: skip


class Foreign:
    """A foreign endpoint on the run's bus: receives the attacked vehicle's frames, sends
    frames by nvsc identifier (on its channel's wire identifier, or its zenoh key)."""

    def recv(self, timeout_s: float) -> tuple[str, int, bytes] | None:
        """``(side, nvsc identifier, payload)`` of the next frame another endpoint sent."""
        raise NotImplementedError

    def send(self, can_id: int, data: bytes, side: str) -> None:
        raise NotImplementedError

    def send_raw(self, side: str) -> None:
        """Something no CAN endpoint can unpack (the datagram, or a foreign key)."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class ForeignCan(Foreign):
    """python-can's ``can.Bus`` on vehicle 2's channels (per-vehicle layout) or the sides."""

    def __init__(self, bus: BusSpec) -> None:
        import can

        self._can = can
        self.cfg = {side: bus.can_config(bus.channel(side, VEHICLE)) for side in ("ctrl", "plant")}
        self.buses = {side: can.Bus(interface="udp_multicast", channel=c["channel"],
                                    port=c["port"], hop_limit=0)
                      for side, c in self.cfg.items()}  # fmt: skip
        self._wire = ids.channel_id_map(VEHICLE) if bus.layout == "per-vehicle" else {}
        self._from_wire = {w: c for c, w in self._wire.items()}

    def recv(self, timeout_s: float) -> tuple[str, int, bytes] | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for side, b in self.buses.items():
                m = b.recv(0.002)
                if m is not None and m.channel is not None:  # not its own, looped back
                    cid = self._from_wire.get(m.arbitration_id, m.arbitration_id)
                    return side, cid, bytes(m.data)
        return None

    def send(self, can_id: int, data: bytes, side: str) -> None:
        wire = self._wire.get(can_id, can_id)
        self.buses[side].send(self._can.Message(arbitration_id=wire, data=data,
                                                is_extended_id=False))  # fmt: skip

    def send_raw(self, side: str) -> None:
        import socket

        import msgpack

        # CAN id 0x800: python-can's own Bus cannot build it; its wire format can carry it.
        msg = {"timestamp": 0.0, "arbitration_id": 0x800, "is_extended_id": False,
               "is_remote_frame": False, "is_error_frame": False, "channel": None, "dlc": 8,
               "data": bytes(8), "is_fd": False, "bitrate_switch": False,
               "error_state_indicator": False}  # fmt: skip
        cfg = self.cfg[side]
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
            s.sendto(msgpack.packb(msg), (cfg["channel"], cfg["port"]))
            s.sendto(os.urandom(40), (cfg["channel"], cfg["port"]))

    def close(self) -> None:
        for b in self.buses.values():
            b.shutdown()


class ForeignZenoh(Foreign):
    """A zenoh session of its own on the run's router, on the run's keys."""

    def __init__(self, bus: BusSpec) -> None:
        import queue

        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", str(list(bus.zenoh_connect)).replace("'", '"'))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        self.session = zenoh.open(conf)
        self.prefix = bus.prefix
        self._q: queue.Queue[tuple[str, int, bytes]] = queue.Queue()
        keys: dict[str, tuple[str, int]] = {}
        for side in ("ctrl", "plant"):
            for kind in ids.KINDS:
                v = VEHICLE if kind.per_vehicle else 0
                keys[kind.key(f"{self.prefix}/{side}", v)] = (side, kind.can_id(v))

        def on(sample: Any) -> None:
            where = keys.get(str(sample.key_expr))
            # (Its own puts come back too: the attacker reads each kind on the side it
            # does not write.)
            if where is not None:
                self._q.put((*where, bytes(sample.payload.to_bytes())))

        self._subs = [self.session.declare_subscriber(f"{self.prefix}/{side}/**", on)
                      for side in ("ctrl", "plant")]  # fmt: skip

    def recv(self, timeout_s: float) -> tuple[str, int, bytes] | None:
        import queue

        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def send(self, can_id: int, data: bytes, side: str) -> None:
        try:
            kind, v = ids.lookup(can_id)
            key = kind.key(f"{self.prefix}/{side}", v)
        except KeyError:  # no nvsc frame: the key of a raw identifier
            key = ids.raw_key(f"{self.prefix}/{side}", can_id)
        self.session.put(key, data)

    def send_raw(self, side: str) -> None:
        base = f"{self.prefix}/{side}"
        for key, payload in ((f"{base}/can/zzz", b"x"), (f"{base}/leader/ref", bytes(64)),
                             (f"{base}/junk", b"")):  # fmt: skip
            self.session.put(key, payload)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


@dataclass
class Tally:
    """What the attacker sent."""

    sent: int = 0


def _insider_key(attack: Attack, key_file: Path) -> bytes | None:
    if attack.key_of is None:
        return None
    return secoc.derive(key_file.read_bytes(), attack.key_of)


def attacker(
    attack: Attack, foreign: Foreign, tally: Tally, stop: threading.Event, key: bytes | None
) -> None:
    """React to vehicle 2's genuine frames as ``attack`` says, until done or stopped."""
    cmd_id = ids.COMMAND.can_id(VEHICLE)
    sid, tid = ids.VEHICLE_STATE.can_id(VEHICLE), ids.PLANT_STATUS.can_id(VEHICLE)
    rng = random.Random(1)
    seen = 0
    last_state: bytes | None = None
    captured: list[bytes] = []

    def react(cid: int, data: bytes) -> bool:
        """Answer one genuine frame; True when the attack is over."""
        nonlocal seen, last_state
        if attack.kind in ("replay", "crc", "forge_command") and cid == cmd_id:
            seen += 1
            captured.append(data)
            if seen < WARM_FRAMES:
                return False
            c = frames.decode(cmd_id, data)
            assert isinstance(c, frames.Command)
            if attack.kind == "replay":
                out = captured[-50]  # 0.5 s late
            elif attack.kind == "crc":
                bad = bytearray(data)
                bad[0] ^= 0x5A
                out = bytes(bad)
            else:
                u = min(c.u_mps2 + 20.0, 327.0)
                f = frames.Command(VEHICLE, (c.seq + 1) % 65536, u, (c.alive + 1) % 16,
                                   rng.randrange(65536))  # fmt: skip
                if key is not None:  # an insider's key of another link
                    f = secoc.authenticate(f, key, c.seq + 1)
                out = frames.encode(f)[1]
            foreign.send(cmd_id, out, "plant")
            tally.sent += 1
        elif attack.kind == "forge_state" and cid == sid:
            last_state = data
        elif attack.kind == "forge_state" and cid == tid and last_state is not None:
            seen += 1
            if seen < WARM_FRAMES:
                return False
            st = frames.decode(tid, data, last_state)
            xs = frames.decode(sid, last_state)
            assert isinstance(st, frames.PlantStatus) and isinstance(xs, frames.VehicleState)
            t = st.tick + 1
            fake = frames.VehicleState(VEHICLE, xs.p_m + 5.0, xs.v_mps, xs.a_mps2, tag=t % 4)
            fst = frames.PlantStatus(VEHICLE, st.hold, st.last_seq, st.u_applied_mps2,
                                     tick=t % 65536, valid=st.valid, alive=t % 16)  # fmt: skip
            (_, d1), (_, d2) = frames.encode_pair(fake, fst)
            if key is not None:
                auth = secoc.authenticate_pair(key, VEHICLE, t, d1, d2)
            else:
                auth = frames.VehicleAuth(VEHICLE, t % 65536, rng.randrange(2**48))
            for cid_out, d in ((sid, d1), (tid, d2),
                               (ids.VEHICLE_AUTH.can_id(VEHICLE), frames.encode(auth)[1])):  # fmt: skip
                foreign.send(cid_out, d, "ctrl")
            tally.sent += 1
        elif attack.kind == "flood" and cid == cmd_id:
            seen += 1
            if seen < WARM_FRAMES:
                return False
            t_flood = time.monotonic() + 2.0 / SPEED
            while time.monotonic() < t_flood and not stop.is_set():
                for side in ("plant", "ctrl"):
                    junk_id = rng.choice([cmd_id, sid, tid, 0x7FF, 0x123])
                    foreign.send(junk_id, rng.randbytes(rng.randrange(9)), side)
                    tally.sent += 1
                time.sleep(0.0002)
            return True
        elif attack.kind == "malformed" and cid == cmd_id:
            seen += 1
            if seen == WARM_FRAMES:
                for side in ("plant", "ctrl"):
                    foreign.send_raw(side)
                    tally.sent += 1
                return True
        return tally.sent >= ATTACK_FRAMES

    t_end = time.monotonic() + 120
    while not stop.is_set() and time.monotonic() < t_end:
        got = foreign.recv(0.05)
        if got is None:
            continue
        side, cid, data = got
        # Genuine frames where their senders put them: commands on the controller side,
        # states on the plant side (the other side's copies are the proxy's).
        if (cid == cmd_id) != (side == "ctrl"):
            continue
        try:
            if react(cid, data):
                return
        except FrameError:  # not decodable (a state and status of two ticks): the next one
            continue


def control_forger(foreign: Foreign, tally: Tally, stop: threading.Event) -> None:
    """Before the start: a hello of a node the run does not have, plant 1's hello with
    another pid, and a start 2 s ahead with a made-up authenticator; a few times a second."""
    hid, start = ids.NODE_HELLO.can_id(), ids.RUN_START.can_id()
    t_end = time.monotonic() + 60
    while not stop.is_set() and time.monotonic() < t_end and tally.sent < 60:
        for side in ("plant", "ctrl"):
            for f in (frames.NodeHello(frames.ROLES["plant"], 9, 0, 1),
                      frames.NodeHello(frames.ROLES["plant"], VEHICLE, 0, 255)):  # fmt: skip
                foreign.send(hid, frames.encode(f)[1], side)
            foreign.send(start, frames.encode(frames.RunStart(time.time_ns() + 2_000_000_000))[1],
                         side)  # fmt: skip
            foreign.send(ids.RUN_AUTH.can_id(), frames.encode(frames.RunStartAuth(12345))[1], side)
            tally.sent += 1
        time.sleep(0.1)


@dataclass(frozen=True)
class Row:
    """One measured row of the report."""

    transport: str
    attack: Attack
    sent: int
    counted: str
    applied: str
    alerts: int
    alert_kinds: str
    collided: bool
    min_gap_m: float
    misses: float
    exit_ok: bool
    extra: str
    cpu_cores: float
    busiest_load: float
    per_pair_frames: int
    #: Why the run gave no result (it failed), else "".
    failed: str = ""


def _applied(out: RunOutcome) -> tuple[int, int]:
    """Forged commands applied by plant 2, forged states used by controllers (pair-ticks)."""
    assert out.merged is not None
    j = out.merged.journals
    u_sent = {r["k"]: r["u"] for _, r in j[f"controller-{VEHICLE}"].get("/tick")}
    cmds = sum(1 for _, r in j[f"plant-{VEHICLE}"].get("/tick") if r["rx"] and r["k"] in u_sent
               and abs(r["u_rx"] - float(quant.command(np.array(u_sent[r["k"]])))) > 1e-9)  # fmt: skip
    p_true = {r["k"]: r["x"][0] for _, r in j[f"plant-{VEHICLE}"].get("/tick")}
    states = 0
    for name, jd in j.items():
        if not name.startswith("controller-"):
            continue
        for _, r in jd.get("/tick"):
            for h in r["heard"]:
                if h[0] == VEHICLE and h[1] in p_true and abs(h[2] - p_true[h[1]]) > 0.01:
                    states += 1
    return cmds, states


def _counted(link: dict[str, Any]) -> str:
    keys = ("accepted", "stale", "sm_rejected", "conflict", "quarantined", "rate")
    parts = [f"{k} {link[k]}" for k in keys if link.get(k)]
    parts += [f"{k} {v}" for k, v in link.get("invalid_by_reason", {}).items() if v]
    return ", ".join(parts)


def run_attack(transport: str, attack: Attack, key_file: Path, workdir: Path) -> Row:
    """Run paper-dos (shortened) under ``attack`` on ``transport`` and measure it."""
    sets = [f"scenario.duration_s={RUN_S}", f"metrics.window_s=[{RUN_S / 2},{RUN_S}]"]
    if attack.mac:
        sets += ["e2e.mac=true", f'e2e.mac_key_file="{key_file}"']
    sc = load_scenario("paper-dos", sets, env={})
    setup = build_setup(sc)
    spec = BusSpec.local("can" if transport == "can" else "zenoh", "udp_multicast")
    tally = Tally()
    stop = threading.Event()
    threads: list[threading.Thread] = []
    foreigns: list[Foreign] = []

    def on_bus(bus: BusSpec) -> None:
        if attack.kind == "none":
            return
        foreign: Foreign = ForeignCan(bus) if transport == "can" else ForeignZenoh(bus)
        foreigns.append(foreign)
        if attack.kind == "control":
            target: Callable[..., None] = control_forger
            args: tuple[Any, ...] = (foreign, tally, stop)
        else:
            target = attacker
            args = (attack, foreign, tally, stop, _insider_key(attack, key_file))
        t = threading.Thread(target=target, args=args, daemon=True)
        t.start()
        threads.append(t)

    sup = Supervisor(setup, dump_toml(sc), spec, speed=SPEED, workdir=workdir, on_bus=on_bus)
    try:
        out = sup.run()
    except NvscError as exc:  # the attack broke the run: that is the row's result
        return Row(transport, attack, tally.sent, "-", "-", 0, "", False, float("nan"), 0.0,
                   False, "", 0.0, 0.0, 3 if attack.mac else 2, failed=str(exc))  # fmt: skip
    finally:
        stop.set()
        for t in threads:
            t.join(5.0)
        for f in foreigns:
            with contextlib.suppress(Exception):  # the attacker's endpoint, whatever it did
                f.close()
    if out.merged is None:
        return Row(transport, attack, tally.sent, "-", "-", 0, "", False, float("nan"), 0.0,
                   False, "", 0.0, 0.0, 3 if attack.mac else 2,
                   failed="no result: " + ", ".join(d.name for d in out.dead))  # fmt: skip
    b = out.merged.bus
    m = out.merged.metrics
    link = b["links"]["state/2" if attack.kind == "forge_state" else "command/2"]
    cmds, states = _applied(out)
    if attack.kind == "forge_state":
        applied = f"{states} state-ticks"
    elif attack.kind in ("replay", "crc", "forge_command"):
        applied = f"{cmds} commands"
    else:
        applied = f"{cmds} commands, {states} state-ticks"
    extra = []
    malformed = sum(b.get("rx_malformed", {}).values())
    if malformed:
        extra.append(f"rx_malformed {malformed}")
    if out.foreign_hellos:
        extra.append("foreign hellos " + ", ".join(f"{k} x{v}" for k, v in
                                                   sorted(out.foreign_hellos.items())))  # fmt: skip
    ignored = sum(int(r.get("ignored_starts", 0)) for jd in out.merged.journals.values()
                  for _, r in jd.get("/start"))  # fmt: skip
    if ignored:
        extra.append(f"starts ignored {ignored}")
    if out.dead:
        extra.append("dead: " + ", ".join(d.name for d in out.dead))
    sec = b["security"]
    loads = [ld["busiest"]["share_of_500kbit"] for ld in b.get("bus_load", {}).values()
             if ld.get("busiest")]  # fmt: skip
    return Row(
        transport, attack, tally.sent, _counted(link), applied, sec["alerts"],
        ", ".join(f"{k} {v}" for k, v in sec["by_kind"].items()),
        bool(m["collided"]), float(min(m["min_gap_m"].values())),
        float(b["deadline_misses"]["rate"]), bool(b["real_time"]["held"]) and not out.dead,
        "; ".join(extra), round(sum(b["cpu_s"].values()) / (RUN_S / SPEED), 3),
        max(loads) if loads else 0.0, 3 if attack.mac else 2,
    )  # fmt: skip


def mac_micro_us() -> dict[str, float]:
    """Median microseconds of one MAC operation (this machine, 2000 each)."""
    key = hashlib.sha256(b"bench").digest()[:16]
    cmd = frames.Command(2, 7, 1.5, 7)
    _, cdata = frames.encode(secoc.authenticate(cmd, key, 7))
    c = frames.decode(ids.COMMAND.can_id(2), cdata)
    (_, sd), (_, td) = frames.encode_pair(frames.VehicleState(2, 1.0, 2.0, 0.1, 3),
                                          frames.PlantStatus(2, False, 3, 0.1, tick=3))  # fmt: skip
    ops: dict[str, Callable[[], object]] = {
        "command MAC (sign; with the two cantools encodes it takes)": lambda: secoc.authenticate(
            cmd, key, 7
        ),
        "command MAC (verify)": lambda: secoc.verify(c, cdata, key, 7),  # type: ignore[arg-type]
        "pair MAC (sign or verify)": lambda: secoc.pair_mac(key, 2, 3, sd, td),
        "HKDF (one link key)": lambda: secoc.derive(key, "command/2"),
    }
    out = {}
    for name, fn in ops.items():
        ts = []
        for _ in range(2000):
            t = time.perf_counter_ns()
            fn()
            ts.append(time.perf_counter_ns() - t)
        out[name] = round(float(np.median(ts)) / 1e3, 2)
    return out


def rows_to_json(rows: list[Row], minutes: float, commit: str) -> str:
    """The measured rows as JSON (to render the report again without measuring)."""
    return json.dumps({"minutes": minutes, "commit": commit,
                       "rows": [dataclasses.asdict(r) for r in rows]})  # fmt: skip


def rows_from_json(text: str) -> tuple[list[Row], float, str]:
    """Inverse of :func:`rows_to_json`: rows, minutes, the commit they were measured at."""
    d = json.loads(text)
    rows = [Row(**{**r, "attack": Attack(**r["attack"])}) for r in d["rows"]]
    return rows, float(d["minutes"]), str(d["commit"])


def campaign(transports: tuple[str, ...] = ("can", "zenoh"),
             only: set[str] | None = None) -> Iterator[Row]:  # fmt: skip
    """Every attack on every transport (``only``: attack kinds to run)."""
    with tempfile.TemporaryDirectory() as d:
        key_file = Path(d) / "run.key"
        key_file.write_bytes(os.urandom(32))  # a fresh run key, never logged
        key_file.chmod(0o600)
        for transport in transports:
            for i, attack in enumerate(ATTACKS):
                if only is not None and attack.kind not in only:
                    continue
                wd = Path(d) / f"{transport}-{i}"
                yield run_attack(transport, attack, key_file, wd)


INTRO = """# Security

What an attacker on the bus can do to a run, what stops it, and what it costs. Every figure
below is measured by `OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/security.py` (about
{minutes:.0f} minutes), which rewrites this file; the commit it ran at and the date are at the end.

## Attacker models

- **On the bus, without keys.** Anybody who can reach the run's udp_multicast groups
  (interface-local `ff11::` groups: a process on this host) or its zenoh router can read
  every frame and send any. The campaign's attacker is such a process: python-can's own
  `can.Bus` on vehicle 2's channels, or a zenoh session of its own on the router; it builds
  frames from the DBC as any tool could, reacts to vehicle 2's genuine frames and answers
  them with forgeries for the next tick (CRC computed, counter and sequence guessed right).
- **With a node's key.** A compromised node's key file: controller 3's, which holds the keys
  of the links controller 3 sends or receives (its commands, the leader's and vehicles 2 and
  3's state pairs, its hello, the start), never the run key.
- **A compromised controller** (out of scope of the MACs): it holds its own link's key, so
  its commands are authentic. Nothing on the bus tells a bad command from a good one; what
  bounds it is on the plant (`plant.accel_limits_mps2`, `plant.jerk_limit_mps3`, and the
  followers' own controllers, which see its vehicle's real state).

## What each protection stops

| protection | stops | where |
| --- | --- | --- |
| E2E CRC-8 and alive counter (AUTOSAR E2E_SM) | corruption, truncation, repetition, counter jumps | every command and state pair (docs/frames.md) |
| freshness (the tick a frame is for) | replays, late frames (`stale`) | receivers |
| SecOC MAC per link (`e2e.mac`) | any frame built without the link's key: commands (16 bits), state pairs (48 bits, in a third frame `LeaderAuth`/`VehicleAuth_i`), hellos (32 bits), the start (64 bits, `RunStartAuth`) | `transport/secoc.py` |
| a key per link (HKDF-SHA256 of the run key), a key file per node process | a node's keys forging another node's commands or hellos | the supervisor writes `--keys` files (0600, in a private directory removed after the run) |
| intrusion detection (`conflict`, `mac`, `rate`, `implausible`; `unknown`) | using whichever of two valid frames came first; floods; valid state pairs their source cannot have reached (a position or velocity the last used state cannot reach with less than 100 m/s^2 of change: dropped before the conflict check, so a forged jump costs no link); frames of identifiers no node of the run sends on a channel (the logger hears every channel) | receivers, the logger; `/security/alerts`, the run summary's `SECURITY ALERTS` line, `bus.security` in `--json` |
| quarantine after a conflict or a flood | acting on a link that two senders claim | the plant holds (commands), the controller predicts (states, its stale-measurement rule) for 100 ticks |
| endpoints that count what they cannot unpack | one datagram killing a node | `rx_malformed` per node |
| refused key files | a key other users can read | `e2e.mac_key_file`, `--keys`: mode 0600 or a one-line error |

A frame that fails its MAC is dropped before the E2E state machine, as SecOC does before
E2E: the forger raises alerts but cannot take the link down (counted as E2E errors, keyless
forgeries once put a command link INVALID after two ticks and the plant held: a denial of
service by forgery). Symmetric MACs have one limit the campaign measures: a receiver shares
its link's key with the sender, so controller 3, which checks vehicle 2's pairs, can also
make them; the conflict check then sees two valid pairs for a tick and quarantines the
link. Signatures (Ed25519: 64 bytes a frame) or TESLA-style delayed keys would close it at
a cost a classic CAN frame does not carry.
"""


def _row_md(r: Row) -> str:
    if r.failed:
        outcome = f"**run failed**: {r.failed}"
    else:
        outcome = "**collision**" if r.collided else f"no collision, min gap {r.min_gap_m:.2f} m"
        outcome += f", misses {100 * r.misses:.2f} %" + ("" if r.exit_ok else ", NOT OK")
    alerts = f"{r.alerts} ({r.alert_kinds})" if r.alerts else "0"
    cells = [r.attack.label + (f" [{r.attack.key_of}]" if r.attack.key_of else ""),
             str(r.sent), r.counted or "-", r.applied, alerts, outcome, r.extra or "-"]  # fmt: skip
    return "| " + " | ".join(cells) + " |"


def _n_applied(r: Row) -> int:
    return sum(int(w) for w in r.applied.replace(",", " ").split() if w.isdigit())


def _findings(rows: list[Row]) -> list[str]:
    """What the rows say, in sentences made from them."""
    out = ["### What this shows\n"]
    forging = [r for r in rows if r.attack.kind in ("forge_command", "forge_state")]
    for mac in (True, False):
        sel = [r for r in forging if r.attack.mac == mac and not r.failed]
        if sel:
            out.append(
                f"- MAC {'on' if mac else 'off'}: {sum(r.sent for r in sel)} forged commands "
                f"and state pairs (with CRC and counter right{', some with an insider key' if mac else ''}) "
                f"over {len(sel)} runs; applied {sum(_n_applied(r) for r in sel)}; alerts "
                f"{sum(r.alerts for r in sel)}; collisions {sum(r.collided for r in sel)}."
            )
    bad = [r for r in rows if r.collided or r.failed or (_n_applied(r) and r.attack.kind != "none")]
    for r in bad:
        what = (f"run failed ({r.failed})" if r.failed else
                ("collision" if r.collided else "no collision") + f", {r.applied} applied")  # fmt: skip
        out.append(f"- {r.transport}, {r.attack.label}: {what}.")
    out.append("")
    return out


def report(rows: list[Row], micro: dict[str, float], minutes: float, commit: str) -> str:
    """docs/security.md from the campaign's rows."""
    out = [INTRO.format(minutes=minutes)]
    out.append("## Campaign\n")
    out.append(
        f"paper-dos, {RUN_S:.0f} s at speed {SPEED}, vehicle 2 attacked from {WARM_FRAMES} of "
        f"its frames on (about {WARM_FRAMES / 100:.1f} s) for up to {ATTACK_FRAMES} forgeries "
        "(one per genuine frame); the DoS schedule of paper-dos runs meanwhile on vehicle 1. "
        '"counted" is the attacked link\'s receive figures (command/2 at plant 2; state/2 '
        'summed over the controllers that listen to it, 2 and 3); "applied" counts commands '
        "plant 2 applied that controller 2 did not send, and state-ticks at which a controller "
        "computed with a vehicle-2 position more than 1 cm from the plant's.\n"
    )
    for transport, title in (("can", "CAN (udp_multicast, per-vehicle channels)"),
                             ("zenoh", "zenoh (router on loopback, shared keys)")):  # fmt: skip
        sel = [r for r in rows if r.transport == transport]
        if not sel:
            continue
        out.append(f"### {title}\n")
        out.append("| attack | sent | counted | applied | alerts | outcome | other |")
        out.append("| --- | --- | --- | --- | --- | --- | --- |")
        out += [_row_md(r) for r in sel]
        out.append("")
    out += _findings(rows)
    out.append("## What the MACs cost\n")
    out.append(
        "Baseline runs of the campaign (no attack), MAC off and on: CPU of all nodes "
        "(cores, per second of wall time) and the busiest channel's CAN load.\n"
    )
    out.append("| transport | MAC | frames per state pair | CPU (cores) | busiest channel load |")
    out.append("| --- | --- | --- | --- | --- |")
    for r in rows:
        if r.attack.kind == "none":
            load = f"{100 * r.busiest_load:.1f} %" if r.transport == "can" else "-"
            out.append(f"| {r.transport} | {'on' if r.attack.mac else 'off'} | "
                       f"{r.per_pair_frames} | {r.cpu_cores:.2f} | {load} |")  # fmt: skip
    out.append("")
    out.append("One MAC operation on this machine (median of 2000, microseconds):\n")
    out += [f"- {k}: {v} us" for k, v in micro.items()]
    out.append("")
    out.append(
        "A vehicle's channel carries its command, state and status frames and, with the "
        "MAC, the pair's authenticator: 4 frames a period instead of 3.\n"
    )
    out.append(f"Measured at commit {commit} on {time.strftime('%Y-%m-%d')}.\n")
    return "\n".join(out)
