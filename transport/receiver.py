"""Receivers with E2E protection: a plant's commands, a controller's state frames.

Every frame is checked in order: length, CRC over the data ID (and for a state, over the
pair it forms with the frame before it), freshness (the tick it is for), the MAC if there
is one, the alive counter; then the E2E state machine (:class:`~transport.e2e.StateMachine`)
decides whether a good frame may be used: only while it is VALID. Every other frame is
counted by reason and dropped; a frame for an earlier tick is ``stale`` (late or replayed)
and treated as lost.

At each plant period :meth:`CommandReceiver.tick` feeds the newest usable command to the
:class:`~plants.deadline.DeadlineMonitor` (the same logic as the simulation's) and returns
the input to apply. After a deadline timeout the counter check re-synchronises on the next
valid frame, as E2E does after a loss of communication.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nvsc.errors import FrameError
from plants.deadline import DeadlineMonitor
from transport import frames, ids, quant, secoc
from transport.base import RawFrame
from transport.dbcgen import PAIR_TAG
from transport.e2e import (
    CheckStatus,
    CounterCheck,
    CounterStatus,
    SmConfig,
    SmState,
    StateMachine,
)

# Where the state frame's pair tag sits (the DBC layout owns it; it fits in one byte).
_TAG_BYTE, _TAG_SHIFT = divmod(PAIR_TAG.start, 8)
_TAG_MASK = (1 << PAIR_TAG.length) - 1
assert _TAG_SHIFT + PAIR_TAG.length <= 8


#: Ticks of valid frames a command receiver remembers for its intrusion check.
SEEN_TICKS = 32
#: Ticks a command link is treated as attacked after an intrusion alert (1 s at 10 ms):
#: its commands are not applied, the plant takes its timeout action and reports hold, so
#: the controller freezes its adaptation; each new alert extends it.
ATTACK_TICKS = 100
#: On an alert for tick ``s`` the plant holds the input accepted for tick ``s - 2`` or before.
ALARM_MARGIN = 2
#: A link's frames in one period beyond this many periods' worth are a flood (an alert).
RATE_FACTOR = 8
#: Alert kinds, as :class:`ReceiverCounts` counts them.
ALERT_KINDS = ("conflict", "mac", "rate", "implausible")
#: A state is plausible if it is within this acceleration change (m/s^2, beyond the
#: divergence bound of any healthy run) and the frames' quantisation of the last used state
#: extrapolated: a forged jump of metres in a period is not; a vehicle's motion always is.
PLAUSIBLE_ACCEL = 100.0
PLAUSIBLE_POS_M = 0.05
PLAUSIBLE_VEL_MPS = 0.05


@dataclass
class ReceiverCounts:
    """Frames seen by one receiver, by outcome."""

    accepted: int = 0
    crc: int = 0
    length: int = 0
    repeated: int = 0
    wrong_sequence: int = 0
    mac: int = 0
    stale: int = 0
    #: Good frames not used because the state machine was not VALID.
    sm_rejected: int = 0
    #: Of ``accepted``: state pairs used although a tick or more late (newer than the last).
    late: int = 0
    #: Intrusion alerts: a second valid (CRC, MAC if any) frame for a tick with other data
    #: than the first. The link's own sender sends one frame per tick, so one of the two came
    #: from somebody else; counted wherever it arrives (before or after its deadline).
    conflict: int = 0
    #: Valid frames not used because the link was treated as attacked (``ATTACK_TICKS``).
    quarantined: int = 0
    #: Intrusion alerts: more frames of the link in one period than its sender sends in
    #: ``RATE_FACTOR`` periods (a flood of replayed or forged frames; the link is then
    #: treated as attacked).
    rate: int = 0
    #: Intrusion alerts: valid state pairs that the source cannot have sent, a position or
    #: velocity its last used state cannot reach in the time between (:data:`PLAUSIBLE_ACCEL`).
    implausible: int = 0
    #: State pairs (``e2e.mac``) whose authenticator never came in time and for whose tick
    #: no other authenticator came either: a loss (it was dropped, or came too late), not
    #: evidence of a forgery, so not an alert. A pair that an authenticator of its tick
    #: failed is a ``mac`` failure.
    unauthenticated: int = 0

    @property
    def rejected(self) -> int:
        """Frames of the link that arrived and were not used, for whatever reason."""
        return (self.invalid + self.stale + self.sm_rejected + self.quarantined
                + self.unauthenticated)  # fmt: skip

    @property
    def alerts(self) -> int:
        """Security alerts: conflicting valid frames, failed MACs, floods, impossible states."""
        return self.conflict + self.mac + self.rate + self.implausible

    @property
    def invalid(self) -> int:
        """Frames rejected as corrupted, truncated, repeated, out of sequence or forged.

        ``stale`` frames (a valid frame for another tick: late, or replayed) are counted
        apart: they are never used, but a late one is a loss, not an attack; so are
        ``sm_rejected`` ones, which are good but came while the link was not trusted.
        """
        return self.crc + self.length + self.repeated + self.wrong_sequence + self.mac


@dataclass
class _Link:
    """The E2E state of one protected source."""

    counter: CounterCheck
    sm: StateMachine
    counts: ReceiverCounts = field(default_factory=ReceiverCounts)
    checked: bool = False  # a check result this period (else: no new data)
    in_sequence: bool = False  # a frame passed the counter check this period

    def result(self, status: CheckStatus) -> bool:
        """Record one check; whether the frame may be used."""
        self.checked = True
        usable = self.sm.update(status) is SmState.VALID and status is CheckStatus.OK
        if status is CheckStatus.OK and not usable:
            self.counts.sm_rejected += 1
        return usable

    def error(self, reason: str) -> None:
        """Count a frame rejected for ``reason`` (a :class:`ReceiverCounts` field): an error."""
        setattr(self.counts, reason, getattr(self.counts, reason) + 1)
        self.result(CheckStatus.ERROR)

    def forged(self) -> None:
        """Count a frame that failed its MAC. As SecOC does before E2E, it is dropped before
        the state machine: somebody without the key can raise alerts, not take the link
        down (its frames never reach the E2E check)."""
        self.counts.mac += 1

    def decode(self, can_id: int, data: bytes, companion: bytes | None = None) -> Any:
        """The decoded frame, or ``None`` with the error counted (CRC, or length/range)."""
        try:
            return frames.decode(can_id, data, companion)
        except frames.CrcError:
            self.error("crc")
        except FrameError:
            self.error("length")
        return None

    def end_period(self) -> None:
        if not self.checked:
            self.sm.update(CheckStatus.NO_NEW_DATA)
        if not self.in_sequence:  # this period's frame was lost (or damaged)
            self.counter.no_new_data()
        self.checked = self.in_sequence = False

    def counter_status(self, alive: int) -> CheckStatus:
        st = self.counter.check(alive)
        self.in_sequence = self.in_sequence or st.accepted
        if st is CounterStatus.REPEATED:
            self.counts.repeated += 1
            return CheckStatus.REPEATED
        if st is CounterStatus.WRONG_SEQUENCE:
            self.counts.wrong_sequence += 1
            return CheckStatus.ERROR
        return CheckStatus.OK


@dataclass
class _Claims:
    """A link's ticks claimed in a flood check's period: each tick newer than any the link
    claimed before (no more than a tick ahead of the receiver, no more than
    :data:`SEEN_TICKS` back) stands for a period of the sender's frames. A sender that fell
    behind (or a forwarder that stalled) delivers its backlog with one new tick per frame
    or pair; replays claim ticks claimed before, and a forger can add no more new ticks
    than have passed since the link's last one."""

    newest: int = -1
    new: set[int] = field(default_factory=set)

    def claim(self, tick: int, now: int) -> None:
        """A frame of the link claims full tick ``tick``; the receiver is at ``now``."""
        if max(self.newest, now - SEEN_TICKS) < tick <= now + 1:
            self.new.add(tick)

    def periods(self, slept: int) -> int:
        """The periods this period's frames stand for (the current one, the ``slept``
        ones the node's clock says it was away for, or the new ticks claimed, whichever
        is more); starts the next period."""
        n = max(1 + slept, len(self.new))
        if self.new:
            self.newest = max(self.new)
            self.new.clear()
        return n


@dataclass
class CommandReceiver:
    """Receiver of vehicle ``vehicle``'s commands.

    Parameters
    ----------
    vehicle
        Follower number (1-based).
    monitor
        A one-plant deadline monitor (``DeadlineMonitor.start(1, ...)``).
    max_delta
        Largest accepted alive-counter increment.
    sm
        Thresholds of the E2E state machine.
    mac_key
        Key of the commands' MAC (``None``: commands carry none and it is not checked).
    """

    vehicle: int
    monitor: DeadlineMonitor
    max_delta: int = 3
    sm: SmConfig = field(default_factory=SmConfig)
    mac_key: bytes | None = None
    _link: _Link = field(init=False)
    _pending: frames.Command | None = field(init=False, default=None)
    #: Data of the valid frames of the last ticks, by sequence number (intrusion check).
    _seen: dict[int, set[bytes]] = field(init=False, default_factory=dict)
    #: Inputs accepted for the last ticks, by sequence number (the last trusted one).
    _accepted: dict[int, float] = field(init=False, default_factory=dict)
    #: The link is treated as attacked until this tick (exclusive).
    _attacked_until: int = field(init=False, default=-1)
    #: An alert not yet acted on: the sequence number it concerns.
    _alarm: int | None = field(init=False, default=None)
    #: Frames of the link since the last tick (the flood check), and the last full tick
    #: a frame was checked against.
    _n_frames: int = field(init=False, default=0)
    _now: int = field(init=False, default=0)
    #: Whole periods the plant woke late by since the last flood check (:meth:`slept`),
    #: and the ticks this period's commands claimed (a stalled sender's or forwarder's
    #: backlog).
    _slept: int = field(init=False, default=0)
    _claims: _Claims = field(init=False, default_factory=_Claims)

    def __post_init__(self) -> None:
        self._link = _Link(CounterCheck(self.max_delta), StateMachine(self.sm))
        self.can_id = ids.COMMAND.can_id(self.vehicle)

    @property
    def counts(self) -> ReceiverCounts:
        """Frames seen, by outcome."""
        return self._link.counts

    @property
    def state(self) -> str:
        """The E2E state machine's state (``nodata``, ``init``, ``valid``, ``invalid``)."""
        return self._link.sm.state.value

    def on_frame(self, raw: RawFrame, expect_seq: int | None = None) -> frames.Command | None:
        """Check one received frame; returns the command if it may be applied.

        ``expect_seq`` is the plant's current tick: a valid command for another tick counts
        as ``stale`` (it arrived past its deadline, or was replayed) and is treated as lost;
        it is also the MAC's freshness value.
        """
        if raw.can_id != self.can_id:
            return None
        self._n_frames += 1
        if expect_seq is not None:
            self._now = expect_seq
        link = self._link
        cmd = link.decode(raw.can_id, raw.data)
        if cmd is None:
            return None
        assert isinstance(cmd, frames.Command)
        if expect_seq is not None:
            self._claims.claim(_full_tick(cmd.seq, expect_seq), expect_seq)
        # The MAC first, for the tick the frame claims (its full value from the plant's):
        # whatever fails it came from somebody without the key, for this tick or another.
        if self.mac_key is not None and not secoc.verify(
            cmd, raw.data, self.mac_key, self._full_tick(cmd.seq, expect_seq)
        ):
            link.forged()
            return None
        self._check_conflict(cmd, raw.data, expect_seq)
        # Freshness before the counter: a replayed or late frame must not move the counter,
        # or it could make the next genuine frame look out of sequence.
        if expect_seq is not None and cmd.seq != expect_seq % 65536:
            link.counts.stale += 1
            return None
        if self.attacked(cmd.seq if expect_seq is None else expect_seq):
            link.counts.quarantined += 1
            return None
        if not link.result(link.counter_status(cmd.alive)):
            return None
        link.counts.accepted += 1
        self._pending = cmd
        self._accepted[cmd.seq] = cmd.u_mps2
        while len(self._accepted) > SEEN_TICKS:
            del self._accepted[next(iter(self._accepted))]
        return cmd

    @property
    def pending(self) -> frames.Command | None:
        """The command :meth:`tick` will apply (the newest accepted since the last tick)."""
        return self._pending

    @pending.setter
    def pending(self, cmd: frames.Command | None) -> None:
        self._pending = cmd

    def attacked(self, tick: int) -> bool:
        """Whether the link is treated as attacked at ``tick`` (after an intrusion alert)."""
        return tick < self._attacked_until

    @staticmethod
    def _full_tick(seq: int, expect_seq: int | None) -> int:
        """The full tick of sequence number ``seq``, nearest at or before ``expect_seq``; a
        frame for a later tick (sent ahead) is taken as within half the counter's range."""
        return seq if expect_seq is None else _full_tick(seq, expect_seq)

    def _check_conflict(self, cmd: frames.Command, data: bytes, expect_seq: int | None) -> None:
        """Count an intrusion alert if another valid (authentic) frame of this tick carried
        other data."""
        tick = self._full_tick(cmd.seq, expect_seq)
        seen = self._seen.get(cmd.seq)
        if seen is None:
            self._seen[cmd.seq] = {data}
            while len(self._seen) > SEEN_TICKS:
                del self._seen[next(iter(self._seen))]
        elif data not in seen:  # one alert per distinct frame, however often it repeats
            seen.add(data)
            self._link.counts.conflict += 1
            now = tick if expect_seq is None else expect_seq
            self._attacked_until = max(self._attacked_until, now + ATTACK_TICKS)
            self._alarm = cmd.seq

    def slept(self, periods: int) -> None:
        """The plant woke ``periods`` whole control periods late: the commands of those
        periods are queued, and the next flood check allows for them. Only the node's own
        clock says so, never a frame."""
        self._slept += max(0, periods)

    def tick(self, t_ns: int) -> float:
        """Apply the newest accepted command (if any) at ``t_ns``; returns the input (m/s^2)."""
        cmd = self._pending
        self._pending = None
        self._link.end_period()
        periods = self._claims.periods(self._slept)
        self._slept = 0
        if self._n_frames > RATE_FACTOR * periods:
            # A flood: whichever frame came first may be a forger's; treated as a conflict.
            self._link.counts.rate += 1
            self._attacked_until = max(self._attacked_until, self._now + ATTACK_TICKS)
            if cmd is not None:
                self._alarm = cmd.seq
        self._n_frames = 0
        was_timed_out = bool(self.monitor.timed_out[0])
        if self._alarm is not None:
            # One of the two frames of that tick was forged, and the one applied may be it:
            # hold what was accepted before it, and let no command in until the alarm ends.
            s = self._alarm
            self._alarm = None
            cmd = None
            # A forger that answers each genuine frame with one for the next tick has its
            # frames queued ahead of the genuine ones: which of two ticks was disputed first
            # depends on arrival order, so the input held is one from before both.
            before = {q: u for q, u in self._accepted.items()
                      if ALARM_MARGIN <= (s - q) % 65536 < 32768}  # fmt: skip
            self.monitor.declare_timeout(t_ns, 0, list(before.values())[-1] if before else 0.0)
            self._accepted = before
        if cmd is None:
            out = self.monitor.update(t_ns, np.zeros(1, np.bool_), np.zeros(1), 0)
        else:
            out = self.monitor.update(t_ns, np.ones(1, np.bool_), np.array([cmd.u_mps2]), cmd.seq)
        if self.monitor.timed_out[0] and not was_timed_out:
            self._link.counter.resync()
        return float(out[0])

    def status(self, tick: int = 0, u_applied: float | None = None) -> frames.PlantStatus:
        """The plant's status frame for the state of ``tick`` (its alive counter: ``tick``).

        ``u_applied`` is the input applied over the period that ended at ``tick`` (m/s^2);
        by default the value the monitor applies now.
        """
        seq = int(self.monitor.last_seq[0])
        u = float(self.monitor.applied()[0]) if u_applied is None else float(u_applied)
        return frames.PlantStatus(
            self.vehicle,
            bool(self.monitor.timed_out[0]),
            seq % 65536 if seq >= 0 else 0,
            min(max(u, quant.APPLIED_LIMITS[0]), quant.APPLIED_LIMITS[1]),  # np.clip, as a float
            tick=tick % 65536,
            valid=seq >= 0,
            alive=tick % 16,
        )


@dataclass(frozen=True)
class Heard:
    """A state a controller may use: source ``0`` (leader) or a follower, the tick it is of
    (the receiver's count, not mod 65536), the state (m, m/s, m/s^2) and the frame that
    protected it."""

    source: int
    tick: int
    x: tuple[float, float, float]
    status: frames.LeaderRef | frames.PlantStatus


@dataclass
class StateReceiver:
    """A controller's receiver of the leader's and some followers' state pairs.

    Each source sends its state frame, then the frame that protects the pair (``LeaderRef``,
    ``PlantStatus``) and, with ``keys``, the pair's authenticator (``LeaderAuth``,
    ``VehicleAuth``); :meth:`on_frame` returns a :class:`Heard` when a pair passes every
    check and the source's state machine is VALID.

    Intrusion detection, per source: a second valid (CRC, MAC if any) pair for a tick with
    other data (``conflict``), a pair whose MAC never comes or fails (``mac``), more frames in
    a period than :data:`RATE_FACTOR` periods' worth (``rate``). A conflict or a flood makes
    the source's link attacked for :data:`ATTACK_TICKS`: its pairs are not used
    (``quarantined``), so the controller's stale-measurement rule takes over (prediction,
    adaptation frozen) instead of computing with whichever pair came first.

    Parameters
    ----------
    sources
        Followers listened to (the leader, source 0, always is).
    max_delta
        Largest accepted alive-counter increment.
    sm
        Thresholds of the E2E state machines (one per source).
    keys
        Per source (0: the leader), the key of its pairs' MACs; ``None``: pairs carry none.
    """

    sources: tuple[int, ...]
    max_delta: int = 3
    sm: SmConfig = field(default_factory=SmConfig)
    #: Oldest state frame (by receive time, ns) a status may pair with; ``None``: any.
    max_age_ns: int | None = None
    #: A pair up to this many ticks old is still used if it is newer than the last one (it
    #: came late: the controller computes with the newest genuine state it has).
    max_late: int = 3
    keys: dict[int, bytes] | None = None
    #: Control period (s) for the plausibility check; ``None``: no check.
    period_s: float | None = None
    links: dict[int, _Link] = field(init=False)

    def __post_init__(self) -> None:
        self.links = {j: _Link(CounterCheck(self.max_delta), StateMachine(self.sm))
                      for j in (0, *self.sources)}  # fmt: skip
        if self.keys is not None and set(self.keys) != set(self.links):
            raise ValueError(f"keys for sources {sorted(self.keys)}, need {sorted(self.links)}")
        self._state_ids = {ids.LEADER_STATE.can_id(): 0}
        self._state_ids |= {ids.VEHICLE_STATE.can_id(j): j for j in self.sources}
        self._status_ids = {ids.LEADER_REF.can_id(): 0}
        self._status_ids |= {ids.PLANT_STATUS.can_id(j): j for j in self.sources}
        self._auth_ids: dict[int, int] = {}
        if self.keys is not None:
            self._auth_ids = {ids.LEADER_AUTH.can_id(): 0}
            self._auth_ids |= {ids.VEHICLE_AUTH.can_id(j): j for j in self.sources}
        # Per source, the last state frame of each pair tag (tick mod 4), with its time.
        self._pending: dict[int, dict[int, tuple[int, bytes]]] = {j: {} for j in self.links}
        self._last: dict[int, int] = dict.fromkeys(self.links, -1)  # tick last used
        self._waiting: dict[int, dict[int, RawFrame]] = {j: {} for j in self.links}
        # MACs: checked pairs waiting for their authenticator (each with whether an
        # authenticator of its tick failed it), and authenticators waiting for their pair,
        # by source and tick (mod 65536).
        self._unauth: dict[int, dict[int, list[_Parked]]] = {j: {} for j in self.links}
        self._auths: dict[int, dict[int, list[int]]] = {j: {} for j in self.links}
        # Ticks (mod 65536) whose genuine pair was authenticated: the source sends one pair
        # a tick, so any other pair of such a tick is a forgery.
        self._authed: dict[int, set[int]] = {j: set() for j in self.links}
        # Intrusion checks: the data of valid pairs by source and tick, frames this period,
        # the tick until which a source's link is treated as attacked.
        self._seen: dict[int, dict[int, set[bytes]]] = {j: {} for j in self.links}
        self._n_frames: dict[int, int] = dict.fromkeys(self.links, 0)
        self._attacked_until: dict[int, int] = dict.fromkeys(self.links, -1)
        # Pairs used, by source and tick (the last SEEN_TICKS), and the roll-backs a
        # conflict asks for: the newest pair used from before the disputed ticks.
        self._used: dict[int, dict[int, Heard]] = {j: {} for j in self.links}
        self._rollback: dict[int, Heard | None] = {}
        self._now = 0
        self._slept = 0  # periods the node skipped since the last flood check
        self._claims: dict[int, _Claims] = {j: _Claims() for j in self.links}  # by status
        self._per_period = 3 if self.keys is not None else 2

    def counts(self) -> dict[str, dict[str, int]]:
        """Frames seen per source (``"0"``: the leader), by outcome."""
        return {str(j): vars(link.counts) | {"invalid": link.counts.invalid}
                for j, link in self.links.items()}  # fmt: skip

    def states(self) -> dict[int, str]:
        """Each source's state-machine state."""
        return {j: link.sm.state.value for j, link in self.links.items()}

    def attacked(self, source: int, tick: int) -> bool:
        """Whether ``source``'s link is treated as attacked at ``tick`` (after an alert)."""
        return tick < self._attacked_until[source]

    def on_frame(self, raw: RawFrame, expect_tick: int) -> Heard | None:
        """Check one received frame; a :class:`Heard` when it completes a usable pair.

        A state and its status pair by the tag (the tick mod 4) in whichever order they
        arrive (zenoh delivers each key on its own), if they came within ``max_age_ns`` of
        each other; a status whose state never comes is lost, one that pairs with a state
        it does not protect (the CRC fails) is an error: never a state of another tick.
        """
        self._now = expect_tick
        j = self._state_ids.get(raw.can_id)
        if j is not None:
            self._n_frames[j] += 1
            tag = (raw.data[_TAG_BYTE] >> _TAG_SHIFT) & _TAG_MASK if len(raw.data) == 8 else -1
            self._pending[j][tag] = (raw.t_ns, raw.data)
            waiting = self._waiting[j].pop(tag, None)  # its status came first
            if waiting is None or not self._recent(raw.t_ns, waiting.t_ns):
                return None
            return self._pair(j, waiting, raw.data, expect_tick)
        j = self._status_ids.get(raw.can_id)
        if j is None:
            j = self._auth_ids.get(raw.can_id)
            return None if j is None else self._on_auth(j, raw, expect_tick)
        self._n_frames[j] += 1
        tick = frames.peek_tick(raw.can_id, raw.data)  # unchecked: which tick it claims
        if tick is None:
            self.links[j].error("length")
            return None
        self._claims[j].claim(_full_tick(tick, expect_tick), expect_tick)
        cand = self._pending[j].get(tick % 4)
        if cand is None or not self._recent(raw.t_ns, cand[0]):
            self._waiting[j][tick % 4] = raw  # its state may still come
            return None
        return self._pair(j, raw, cand[1], expect_tick)

    def _recent(self, a_ns: int, b_ns: int) -> bool:
        return self.max_age_ns is None or abs(a_ns - b_ns) <= self.max_age_ns

    def _pair(self, j: int, raw: RawFrame, state: bytes, expect_tick: int) -> Heard | None:
        """Check the status ``raw`` of source ``j`` with the state frame ``state``."""
        link = self.links[j]
        kind = ids.LEADER_STATE if j == 0 else ids.VEHICLE_STATE
        st = link.decode(raw.can_id, raw.data, state)
        xs = link.decode(kind.can_id(j), state) if st is not None else None
        if xs is None:
            return None
        assert isinstance(st, frames.LeaderRef | frames.PlantStatus)
        assert isinstance(xs, frames.LeaderState | frames.VehicleState)
        c = _Checked(st, xs, state + raw.data)
        if self.keys is None:
            return self._use(j, c, expect_tick)
        tick = _full_tick(st.tick, expect_tick)
        macs = self._auths[j].get(st.tick, [])
        for mac in macs:
            if secoc.verify_pair(self.keys[j], j, tick, state, raw.data, mac):
                macs.remove(mac)
                return self._authenticated(j, c, expect_tick)
        # Its authenticator may still come (zenoh delivers each key on its own); the ones
        # of its tick that came already do not fit it. A pair too old to be used waits for
        # it too (until this period's end): a forger's late pair still fails its MAC.
        parked = self._unauth[j].setdefault(st.tick, [])
        if len(parked) < 2 * RATE_FACTOR:
            parked.append(_Parked(c, failed=bool(macs) or st.tick in self._authed[j],
                                  old=tick < expect_tick - self.max_late))  # fmt: skip
        else:  # more pairs of one tick than a source sends: dropped as forgeries
            link.forged()
        return None

    def _on_auth(self, j: int, raw: RawFrame, expect_tick: int) -> Heard | None:
        """An authenticator of source ``j``: completes a checked pair it authenticates."""
        assert self.keys is not None
        self._n_frames[j] += 1
        link = self.links[j]
        a = link.decode(raw.can_id, raw.data)
        if a is None:
            return None
        assert isinstance(a, frames.LeaderAuth | frames.VehicleAuth)
        tick = _full_tick(a.tick, expect_tick)
        parked = self._unauth[j].get(a.tick, [])
        for p in parked:
            c = p.pair
            if secoc.verify_pair(self.keys[j], j, tick, c.data[:8], c.data[8:], a.mac):
                parked.remove(p)
                return self._authenticated(j, c, expect_tick)
        for p in parked:  # an authenticator of their tick came and fits none of them
            p.failed = True
        macs = self._auths[j].setdefault(a.tick, [])
        if len(macs) < 2 * RATE_FACTOR:
            macs.append(a.mac)
        return None

    def _authenticated(self, j: int, c: _Checked, expect_tick: int) -> Heard | None:
        """A pair whose MAC verified: the other pairs of its tick are not its source's."""
        t16 = c.status.tick
        self._authed[j].add(t16)
        for p in self._unauth[j].get(t16, []):
            p.failed = True
        return self._use(j, c, expect_tick)

    def _plausible(self, j: int, tick: int, xs: frames.LeaderState | frames.VehicleState) -> bool:
        """Whether the newest pair used of source ``j`` can have moved to ``xs`` by ``tick``."""
        used = self._used[j]
        if self.period_s is None or not used:
            return True
        last = used[max(used)]
        dt = (tick - last.tick) * self.period_s
        if dt <= 0:
            return True  # a late pair: the freshness check decides
        p, v, a = last.x
        slack = 0.5 * PLAUSIBLE_ACCEL * dt * dt
        return (abs(xs.p_m - (p + v * dt + 0.5 * a * dt * dt)) <= PLAUSIBLE_POS_M + slack
                and abs(xs.v_mps - (v + a * dt)) <= PLAUSIBLE_VEL_MPS + PLAUSIBLE_ACCEL * dt)  # fmt: skip

    def _use(self, j: int, c: _Checked, expect_tick: int) -> Heard | None:
        """A pair that passed its CRC (and MAC): the intrusion, freshness and E2E checks."""
        link = self.links[j]
        st = c.status
        age = (expect_tick - st.tick) % 65536
        tick = expect_tick - age
        if not self._plausible(j, tick, c.state):
            # Valid for E2E (and the MAC), yet not a state the source can have reached: a
            # forgery. Dropped before the conflict check, so the genuine pair of the tick is
            # used and the link is not taken down.
            link.counts.implausible += 1
            return None
        seen = self._seen[j].get(st.tick)
        if seen is None:
            self._seen[j][st.tick] = {c.data}
            while len(self._seen[j]) > SEEN_TICKS:
                del self._seen[j][next(iter(self._seen[j]))]
        elif c.data not in seen:  # two valid pairs of one tick: one is not the source's
            seen.add(c.data)
            link.counts.conflict += 1
            self._attacked_until[j] = max(self._attacked_until[j], expect_tick + ATTACK_TICKS)
            # The pair used for a disputed tick may be the forger's (it came first): what was
            # used from ALARM_MARGIN ticks before it on is dropped, as a plant drops commands.
            used = self._used[j]
            for t in [t for t in used if t > tick - ALARM_MARGIN]:
                del used[t]
            self._rollback[j] = used[max(used)] if used else None
            self._last[j] = max(used) if used else -1
        # Fresh, or late but newer than what was used: genuine and the newest there is. A
        # replayed or older pair is stale: never used, and it does not move the counter.
        if age > self.max_late or tick <= self._last[j]:
            link.counts.stale += 1
            return None
        if self.attacked(j, expect_tick):
            link.counts.quarantined += 1
            return None
        if not link.result(link.counter_status(st.alive)):
            return None
        link.counts.accepted += 1
        if age:
            link.counts.late += 1
        self._last[j] = tick
        xs = c.state
        h = Heard(j, tick, (xs.p_m, xs.v_mps, xs.a_mps2), st)
        used = self._used[j]
        used[tick] = h
        while len(used) > SEEN_TICKS:
            del used[next(iter(used))]
        return h

    def take_rollbacks(self) -> dict[int, Heard | None]:
        """Sources whose used pairs a conflict retracted since the last call, each with the
        newest pair used before the disputed ticks (``None``: none; the receiver then counts
        from the source's known initial state)."""
        out, self._rollback = self._rollback, {}
        return out

    def slept(self, periods: int) -> None:
        """The node skipped ``periods`` control periods (it woke late and jumped to the
        current tick): the frames those periods carried are queued, and the next flood check
        allows for them. Only the node's own clock says so, never a frame."""
        self._slept += max(0, periods)

    def end_period(self) -> None:
        """Close a control period: a source without a checked pair had no new data; pairs
        whose authenticator did not come in time are dropped (a MAC failure if an
        authenticator of their tick came and did not fit, or another pair of their tick was
        authenticated; else ``stale`` if they came too late to be used, ``unauthenticated``
        if not: a loss); a flood is an alert, counted against the periods the frames stand
        for: the current one, the ones the node slept through (:meth:`slept`), or the new
        ticks the source's statuses claimed (a late source's backlog), whichever is more."""
        slept = self._slept
        self._slept = 0
        for j, link in self.links.items():
            periods = self._claims[j].periods(slept)
            if self.keys is not None:
                for t16 in [t for t in self._unauth[j] if self._expired(t)]:
                    for p in self._unauth[j].pop(t16):
                        if p.failed:
                            link.forged()
                        elif p.old:  # a replay, or very late: it could not be used anyway
                            link.counts.stale += 1
                        else:
                            link.counts.unauthenticated += 1
                for t16 in [t for t in self._auths[j] if self._expired(t)]:
                    del self._auths[j][t16]
                self._authed[j] = {t for t in self._authed[j] if not self._expired(t)}
            if self._n_frames[j] > RATE_FACTOR * self._per_period * periods:
                link.counts.rate += 1
                self._attacked_until[j] = max(self._attacked_until[j], self._now + ATTACK_TICKS)
            self._n_frames[j] = 0
            link.end_period()

    def _expired(self, t16: int) -> bool:
        """Whether a pair or authenticator of tick ``t16`` (mod 65536) is past waiting for:
        more than ``max_late`` ticks old, or as far ahead (a sender's clock may run a tick
        ahead of this receiver's; a frame for a tick far ahead is no source's)."""
        age = _full_tick(t16, self._now) - self._now
        return not -self.max_late <= age <= self.max_late


def _full_tick(t16: int, now: int) -> int:
    """The full tick of ``t16`` (a tick mod 65536) nearest ``now``: ahead of ``now`` by less
    than half the counter's range, or at or behind it."""
    d = (t16 - now) % 65536
    return now + d if d < 32768 else now - (65536 - d)


@dataclass
class _Parked:
    """A checked pair waiting for its authenticator; ``failed``: one of its tick came and
    did not fit it (or another pair of its tick was authenticated); ``old``: it came too
    late to be used (more than ``max_late`` ticks)."""

    pair: _Checked
    failed: bool = False
    old: bool = False


@dataclass(frozen=True)
class _Checked:
    """A state pair that passed its CRC: the two frames and their 16 bytes."""

    status: frames.LeaderRef | frames.PlantStatus
    state: frames.LeaderState | frames.VehicleState
    data: bytes
