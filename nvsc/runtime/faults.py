"""Faults and attacks other than dropping, as the DoS proxy applies them.

Pure logic: :meth:`FaultInjector.process` takes one frame and its times and returns what to
send and when; the proxy does the sending. Every mode acts inside the windows of its
schedule on one vehicle's command link (its commands), or state link (its ``VehicleState``
and ``PlantStatus`` frames, which form one E2E-protected pair):

- ``delay``: forward after ``delay_s`` plus a uniform jitter up to ``jitter_s``;
- ``duplicate``: forward ``copies`` times;
- ``reorder``: hold a frame and forward it after the next one (or one period later);
- ``corrupt``: flip ``bit_flips`` random bits of the payload;
- ``replay``: forward it, and also re-send the frame of about ``replay_age_s`` ago;
- ``forge``: forward it, and also inject a forged frame (a command of 0 m/s^2; on a state
  link a state 50 m ahead of the true one, with its status) with a valid CRC but a wrong
  alive counter (``counter``), or with the CRC of another vehicle's data ID (``data_id``);
  or (``valid``, commands only) send *ahead of* the genuine command one valid for E2E (CRC,
  counter, sequence) commanding 3 m/s^2 more, whose MAC (if any) the forger cannot know;
- ``flood``: forward it, and also send ``flood_frames`` junk frames with identifier 0x001
  (which wins arbitration over every nvsc frame).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from nvsc.seeding import STREAM_FAULTS, stream
from nvsc.setup import FaultLink, RunSetup, periods_late
from transport import frames, ids, quant, secoc
from transport.base import RawFrame
from transport.e2e import crc8

FLOOD_ID = ids.FLOOD_ID
#: How far ahead of the true position a forged state puts its vehicle (m).
FORGED_OFFSET_M = 50.0


@dataclass
class Emission:
    """A frame to send at monotonic time ``due_ns``; ``altered`` if the fault made it."""

    due_ns: int
    can_id: int
    data: bytes
    altered: bool


@dataclass
class FaultInjector:
    """The faults of a run, applied to the frames the proxy forwards to the plants."""

    setup: RunSetup
    speed: float = 1.0
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._by_vehicle: dict[int, list[tuple[FaultLink, np.ndarray, np.random.Generator]]] = {}
        for i, fl in enumerate(self.setup.faults):
            w = np.asarray(fl.schedule.windows_ns, np.int64).reshape(-1, 2)
            rng = stream(self.setup.scenario.scenario.seed, STREAM_FAULTS, i)
            self._by_vehicle.setdefault(fl.vehicle, []).append((fl, w, rng))
        self._history: dict[int, deque[tuple[int, bytes]]] = {}
        self._held: dict[int, bytes] = {}
        self._last_state: dict[int, bytes] = {}
        self.period_ns = self.setup.period_ns

    def _history_len(self, vehicle: int, link: str) -> int:
        """Frames to remember per identifier: as far back as a replay on this link reaches."""
        ages = [fl.cfg.replay_age_s for fl, _, _ in self._by_vehicle.get(vehicle, ())
                if fl.link == link and fl.mode == "replay"]  # fmt: skip
        return int(max(ages) * 1e9 / self.period_ns) + 4 if ages else 1

    def active(
        self, vehicle: int, t_run: int, link: str = "command"
    ) -> tuple[FaultLink, np.random.Generator] | None:
        """The first fault of ``vehicle``'s ``link`` active at run time ``t_run``."""
        for fl, w, rng in self._by_vehicle.get(vehicle, ()):
            if fl.link == link and len(w) and np.any((w[:, 0] <= t_run) & (t_run < w[:, 1])):
                return fl, rng
        return None

    def process(self, can_id: int, data: bytes, now_ns: int, t_run: int) -> list[Emission]:
        """What to send for a frame received at ``now_ns`` (run time ``t_run``)."""
        out = [Emission(now_ns, can_id, data, False)]
        try:
            kind, v = ids.lookup(can_id)
        except KeyError:
            return out
        if kind is ids.COMMAND:
            link = "command"
        elif kind in (ids.VEHICLE_STATE, ids.PLANT_STATUS):
            link = "state"
        else:
            return out
        hist = self._history.get(can_id)
        if hist is None:
            hist = self._history[can_id] = deque(maxlen=self._history_len(v, link))
        hist.append((t_run, data))
        if kind is ids.VEHICLE_STATE:
            self._last_state[v] = data
        held = self._held.pop(can_id, None)
        hit = self.active(v, t_run, link)
        if hit is None:
            if held is not None:  # a reordered frame still waiting: release it after this one
                out.append(Emission(now_ns, can_id, held, True))
            return out
        fl, rng = hit
        c = fl.cfg
        self.counts[fl.mode] = self.counts.get(fl.mode, 0) + 1
        wall = self.period_ns / self.speed
        if fl.mode == "delay":
            extra = c.delay_s + (rng.uniform(0.0, c.jitter_s) if c.jitter_s > 0 else 0.0)
            return [Emission(now_ns + round(extra * 1e9 / self.speed), can_id, data, True)]
        if fl.mode == "duplicate":
            return out + [Emission(now_ns, can_id, data, True) for _ in range(c.copies - 1)]
        if fl.mode == "reorder":
            if held is None:
                self._held[can_id] = data
                # Released after the next frame, or one period on if none comes.
                return [Emission(now_ns + round(wall), can_id, b"", True)]
            return [*out, Emission(now_ns, can_id, held, True)]
        if fl.mode == "corrupt":
            b = bytearray(data)
            for bit in rng.choice(len(b) * 8, size=min(c.bit_flips, len(b) * 8), replace=False):
                b[bit // 8] ^= 1 << (bit % 8)
            return [Emission(now_ns, can_id, bytes(b), True)]
        if fl.mode == "replay":
            age = round(c.replay_age_s * 1e9)
            old = next((d for t, d in hist if t >= t_run - age), None)
            if old is not None and old != data:
                out.append(Emission(now_ns, can_id, old, True))
            return out
        if fl.mode == "forge":
            if kind is ids.COMMAND:
                return self._forge_command(v, can_id, data, c.forge, rng, now_ns, out)
            if kind is ids.PLANT_STATUS:
                return out + self._forge_state(v, data, c.forge, now_ns)
            return out  # the state frame: its forged twin goes with the status
        if fl.mode == "flood":
            junk = [Emission(now_ns, FLOOD_ID, rng.bytes(8), True) for _ in range(c.flood_frames)]
            return junk + out
        raise ValueError(f"unknown fault mode {fl.mode!r}")

    def _forge_command(
        self, v: int, can_id: int, data: bytes, how: str, rng: np.random.Generator,
        now_ns: int, out: list[Emission],
    ) -> list[Emission]:  # fmt: skip
        cmd = frames.decode(can_id, data)
        assert isinstance(cmd, frames.Command)
        if how == "valid":
            lo, hi = quant.COMMAND_LIMITS
            u = float(np.clip(round(cmd.u_mps2 + 3.0, 2), lo, hi))
            fake = frames.Command(v, cmd.seq, u, cmd.alive, int(rng.integers(0, 2**16)))
            # Ahead of the genuine frame, which then comes second (and is stale or repeated).
            return [Emission(now_ns, can_id, frames.encode(fake)[1], True), *out]
        if how == "counter":
            _, fd = frames.encode(frames.Command(v, cmd.seq, 0.0, (cmd.alive + 7) % 16))
        else:
            other = v % ids.MAX_FOLLOWERS + 1
            _, fd = frames.encode(frames.Command(v, cmd.seq, 0.0, (cmd.alive + 1) % 16))
            b = bytearray(fd)
            b[0] = crc8(ids.e2e_data_id(other), bytes(b[1:]))
            fd = bytes(b)
        return [*out, Emission(now_ns, can_id, fd, True)]

    def _forge_state(self, v: int, data: bytes, how: str, now_ns: int) -> list[Emission]:
        state = self._last_state.get(v)
        if state is None:
            return []
        sid, tid = ids.VEHICLE_STATE.can_id(v), ids.PLANT_STATUS.can_id(v)
        xs = frames.decode(sid, state)
        st = frames.decode(tid, data)
        assert isinstance(xs, frames.VehicleState) and isinstance(st, frames.PlantStatus)
        fake_x = frames.VehicleState(v, xs.p_m + FORGED_OFFSET_M, xs.v_mps, xs.a_mps2, xs.tag)
        alive = (st.alive + 7) % 16 if how == "counter" else (st.alive + 1) % 16
        (_, fs), (_, ft) = frames.encode_pair(fake_x, replace(st, alive=alive))
        if how == "data_id":
            b = bytearray(ft)
            other = v % ids.MAX_FOLLOWERS + 1
            i = ids.CRC_BYTE[ids.PLANT_STATUS.name]
            b[i] = crc8(ids.e2e_data_id(other, ids.PLANT_STATUS), fs + bytes(b[:i] + b[i + 1 :]))
            ft = bytes(b)
        return [Emission(now_ns, sid, fs, True), Emission(now_ns, tid, ft, True)]

    def release(self, can_id: int) -> bytes | None:
        """A held (reordered) frame whose release time came with no frame after it."""
        return self._held.pop(can_id, None)


def commands_delayed_past_the_wait(setup: RunSetup) -> NDArray[np.bool_]:
    """Which commands a ``delay`` fault makes reach the plant after its wait
    (``bus.command_wait``), so that it treats them as lost, ``(n_ticks, N)``: what
    ``nvsc simulate`` models of ``[[faults]]`` (the other modes act in bus runs only).

    The proxy's own :class:`FaultInjector` decides, fed each tick's command as the proxy
    gets it: the commands the DoS schedule let through, in tick order, each taken as sent
    at its tick (on a bus the controller's time to compute it comes on top, so a delay
    within that of the wait is decided by timing there); its jitter is drawn from the
    fault's own stream as on the bus.
    """
    out = np.zeros((setup.n_ticks, setup.n), np.bool_)
    vehicles = sorted({f.vehicle for f in setup.faults if f.cfg.simulated})
    wait_ns = round(setup.scenario.bus.command_wait * setup.period_ns)
    dropped = setup.attacked("command")
    inj = FaultInjector(setup)
    for k, t in enumerate(setup.tick_ns.tolist()):
        for v in vehicles:
            hit = None if dropped[k, v - 1] else inj.active(v, t)
            if hit is None:
                continue
            cid, data = frames.encode(frames.Command(v, k % 65536, 0.0, k % 16))
            ems = inj.process(cid, data, t, t)  # (any mode: it draws as the proxy does)
            if hit[0].cfg.simulated:
                out[k, v - 1] = all(e.due_ns - t >= wait_ns for e in ems)
    return out


def state_pairs_used(
    setup: RunSetup, heard: NDArray[np.int64]
) -> tuple[NDArray[np.int64], dict[tuple[int, int], NDArray[np.int64]]]:
    """:meth:`RunSetup.state_heard` with the state pairs that ``delay`` faults hold
    (``[[faults]]``, ``link = "state"``): ``heard`` (the drops' ticks) with the columns of
    the delayed vehicles replaced, and for each state link attacked towards one controller
    (``dos.links.N.receiver``) from a delayed vehicle, ``(receiver, vehicle)`` to what that
    controller uses (``(n_ticks,)``, -1: nothing new).

    The proxy's own fault logic decides (a :class:`FaultInjector`, its jitter drawn from
    the fault's stream as on the bus), fed each frame of the vehicle's broadcast that the
    DoS schedule lets through, in the order the plant sends them (its state, then its
    status), each taken as received at its tick (the plants send at the tick); the first
    fault of the link active then acts, and faults the simulation does not model leave the
    frame as it is. A frame comes when the fault releases it (the frames' own latency taken
    as an instant after the send), and a controller reads it at the first tick whose wait
    (``t_k + bus.sensor_wait``) it falls in. The frames of a vehicle, in the order they
    come, go through the receivers' own checks (:class:`transport.receiver.StateReceiver`:
    pairing, freshness, the E2E alive counter and state machine): a pair that comes after a
    newer one is stale, one more than ``bus.max_delta_counter`` ticks old is too old to
    use, and a fresh pair that comes after a delayed run of them may jump the alive counter
    past ``MaxDeltaCounter`` and be refused, with what follows (a delay of 3 periods with
    the default counter). With ``e2e.mac`` each pair's authenticator comes undelayed (a
    state fault acts on the state and status frames only) and waits at the receivers for
    its pair, as on the bus. Every controller hears a vehicle's broadcast alike, so one
    receiver per vehicle says what they all use; a controller that hears it on a V2V link
    of its own gets the same frames (the proxy copies each as it forwards it) less those
    its link's windows drop, judged by their send tick.
    """
    out = heard.copy()
    delayed = sorted({f.vehicle for f in setup.faults if f.link == "state" and f.cfg.simulated})
    blocked = setup.state_blocked()
    apart = setup.state_blocked_for()
    inj = FaultInjector(setup)
    # Any key does: a genuine pair verifies whatever the key, and the receivers' checks
    # take nothing else from it.
    key = secoc.derive(bytes(32), "simulation") if setup.scenario.e2e.mac else None
    one: dict[tuple[int, int], NDArray[np.int64]] = {}
    for v in delayed:
        come = _arrivals(setup, v, inj, key, blocked[:, v - 1])
        out[:, v - 1] = _used(setup, v, come, key)
        for (r, src), act in apart.items():
            if src == v:
                one[(r, v)] = _used(setup, v, [c for c in come if not act[c[2]]], key)
    return out, one


def _arrivals(
    setup: RunSetup, v: int, inj: FaultInjector, key: bytes | None, dropped: NDArray[np.bool_]
) -> list[tuple[int, int, int, RawFrame]]:
    """The frames of vehicle ``v``'s broadcast that the proxy forwards, as ``(when it
    comes, order sent, tick, frame)`` in the order they come."""
    come: list[tuple[int, int, int, RawFrame]] = []
    for j, t in enumerate(setup.tick_ns.tolist()):
        if dropped[j]:
            continue
        pair = frames.encode_pair(
            frames.VehicleState(v, 0.0, 0.0, 0.0, tag=j % 4),
            frames.PlantStatus(v, False, 0, 0.0, tick=j % 65536, alive=j % 16),
        )  # fmt: skip
        hit = inj.active(v, t, "state")  # the fault acting on this tick's frames
        c = hit[0].cfg if hit is not None and hit[0].cfg.simulated else None
        for cid, data in pair:
            if c is not None and c.jitter_s > 0:  # its draws, frame by frame, in the proxy's order
                due = max(e.due_ns for e in inj.process(cid, data, t, t))
            else:  # what its delay mode gives without jitter, without its bookkeeping
                due = t + (round(c.delay_s * 1e9) if c is not None else 0)
            come.append((due, len(come), j, RawFrame(cid, data, due)))
        if key is not None:
            aid, ad = frames.encode(secoc.authenticate_pair(key, v, j, pair[0][1], pair[1][1]))
            come.append((t, len(come), j, RawFrame(aid, ad, t)))
    come.sort()
    return come


def _used(
    setup: RunSetup, v: int, come: list[tuple[int, int, int, RawFrame]], key: bytes | None
) -> NDArray[np.int64]:
    """The tick of the pair of ``v`` a receiver uses at each tick (-1: nothing new), fed the
    frames ``come`` (:func:`_arrivals`) at the ticks whose waits they fall in."""
    from transport.receiver import StateReceiver

    period, k_all = setup.period_ns, setup.n_ticks
    wait_ns = round(setup.scenario.bus.sensor_wait * period)
    read = [periods_late(c[0], wait_ns, period) for c in come]  # the tick that reads each
    rx = StateReceiver((v,), setup.max_delta, setup.e2e_sm, max_age_ns=period,
                       max_late=setup.max_delta,
                       keys=None if key is None else {0: key, v: key})  # fmt: skip
    col = np.full(k_all, -1, np.int64)
    at = 0
    for k in range(k_all):
        while at < len(come) and read[at] <= k:
            h = rx.on_frame(come[at][3], k)
            at += 1
            if h is not None:  # (a pair of v: it hears no other source)
                col[k] = h.tick
        rx.take_rollbacks()
        rx.end_period()
    return col
