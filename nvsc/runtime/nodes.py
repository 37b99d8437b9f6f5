"""The nodes of a bus run: leader, plant, controller, DoS proxy and logger.

Every node builds the same :class:`~nvsc.setup.RunSetup` from the scenario (it is pure), opens
its endpoints, announces itself with ``NodeHello`` frames until the supervisor's ``RunStart``
gives run time zero, then paces its ticks against absolute deadlines of that clock.

One control period ``[t_k, t_k+1)`` on the bus (fractions from ``[bus]``):

- ``t_k``: the leader sends its state and ``f_0`` (tick ``k``); each plant sends its state and
  then its status (hold flag, echo of the last accepted command, applied input, tick ``k``).
- A controller computes as soon as it has the tick-``k`` frames it needs (leader, itself, its
  neighbours), or at ``t_k + sensor_wait`` with the last ones it has, and sends command ``k``.
- A plant takes command ``k`` until ``t_k + command_wait``; a later one is stale (lost). Its
  deadline monitor (the simulation's) decides the input, evaluated at the logical time
  ``t_k``, and it integrates ``[t_k, t_k+1)``.

So, absent losses, a bus run computes what the simulation computes with ``bus.quantise``:
the frames' rounding is the only difference. The DoS proxy judges each frame by its own
receive time against the schedule, so at a window's edge it may drop one command more or
fewer than the simulation (which judges at ``t_k``).

Each node writes a journal (:mod:`nvsc.runtime.journal`); the supervisor merges them.
"""

from __future__ import annotations

import bisect
import contextlib
import heapq
import os
import resource
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Generator
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from controllers.nvsc import (
    NvscController,
    TickInputs,
    consensus_weights,
    neighbour_sums,
    predict_heard,
)
from nvsc.errors import NvscError, TransportError
from nvsc.registry import Registry
from nvsc.runtime.busspec import BusSpec, side_of, vehicle_of
from nvsc.runtime.clock import RunClock
from nvsc.runtime.journal import Journal
from nvsc.runtime.sched import Body, Op, Recv, RecvAny, Stopped, drive, sleep_until
from nvsc.setup import RunSetup
from nvsc.sim import Divergence, divergence
from nvsc.tick import ControllerTick, PlantTick
from plants.actuation import Actuation, FallbackCfg, Limits, Radar, RadarCfg, range_truth
from plants.deadline import DeadlineMonitor
from transport import frames, ids, quant, secoc
from transport.base import RawFrame, Transport
from transport.receiver import ALERT_KINDS, CommandReceiver, StateReceiver

HELLO_PERIOD_S = 0.1
#: The proxy's journal heartbeat (ns).
HEARTBEAT_NS = 50_000_000
#: How long a node waits for ``RunStart`` before giving up (s).
START_TIMEOUT_S = 180.0
#: A ``RunStart`` whose run time zero is further than this from now is ignored (ns).
START_WINDOW_NS = 60_000_000_000
READY, RUNNING, FINISHED = 0, 1, 2

NODES: Registry[type[Node]] = Registry("node role")


class RunAborted(NvscError):
    """A node gave up (no start signal, or asked to stop before the start)."""


class Node(ABC):
    """One node of a bus run.

    Parameters
    ----------
    setup
        The run's setup (every node builds the same one).
    bus
        Where the nodes meet.
    index
        Follower number for plants and controllers (1-based), 0 otherwise.
    journal
        Journal file, or ``None`` for no journal.
    speed
        Run time per wall time (used only if the supervisor's start frame does not say).
    """

    role: ClassVar[str]

    def __init__(
        self,
        setup: RunSetup,
        bus: BusSpec,
        index: int = 0,
        journal: str | os.PathLike[str] | None = None,
        speed: float = 1.0,
    ) -> None:
        self.setup = setup
        self.bus = bus
        self.index = index
        self.journal_path = journal
        self.speed = speed
        self.period_ns = setup.period_ns
        self.n_ticks = setup.n_ticks
        self.ports: dict[str, Transport] = {}
        #: The channel whose ``RunStart`` the node waits for (the first of :meth:`channels`).
        self.start_channel = ""
        self._hello_ports: list[Transport] = []
        self._all: tuple[tuple[str, Transport], ...] = ()
        self.journal: Journal | None = None
        self.clock: RunClock | None = None
        #: RunStart frames ignored while waiting (undecodable, an implausible time zero, or
        #: without a valid MAC when ``e2e.mac``).
        self.ignored_starts = 0
        #: The link keys this node may use (``e2e.mac``): given by its host (the supervisor's
        #: key file), else derived from the run key when first needed.
        self.keys: secoc.KeyRing | None = None
        #: Security alerts journalled so far, per link and kind.
        self._alerts: dict[tuple[str, str], int] = {}
        # Start frames and authenticators seen while waiting (the last few of each).
        self._starts: list[bytes] = []
        self._start_auths: list[frames.RunStartAuth] = []

    @property
    def name(self) -> str:
        """``plant-3``, ``controller-1``, ``leader``, ``proxy``, ``logger``."""
        return f"{self.role}-{self.index}" if self.index else self.role

    # -- life cycle -------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Run this node alone on this thread: its waits block (``nvsc node``)."""
        drive(self.body(stop))

    def cpu_s(self) -> float:
        """CPU time this node used so far (s): this thread's, unless its host says otherwise
        (a scheduler hosting many nodes on one thread counts each one's share)."""
        ru = resource.getrusage(getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF))
        return ru.ru_utime + ru.ru_stime

    def body(self, stop: threading.Event) -> Body:
        """The node's whole life as a body (:mod:`nvsc.runtime.sched`): open, announce, wait
        for the start, run every tick, close (even on errors)."""
        try:
            chans = self.channels()
            start_ids = {ids.RUN_START.can_id()}
            if self.mac:  # the start's authenticator comes where the start does
                chans = {c: (w if w is None or not w & start_ids else w | {ids.RUN_AUTH.can_id()})
                         for c, w in chans.items()}  # fmt: skip
                self._load_keys()
            self.start_channel = next(iter(chans))
            self.ports = self.bus.open_sides(tuple(chans), chans)
            self._all = tuple(self.ports.items())  # what recv_any waits on, built once
            start = ids.RUN_START.can_id()
            # Hellos go where the node hears the start (where the supervisor listens too).
            self._hello_ports = [self.ports[c] for c, w in chans.items() if w is None or start in w]
            if self.journal_path is not None:
                self.journal = Journal(
                    self.journal_path,
                    {"role": self.role, "index": self.index, "pid": os.getpid(), "name": self.name},
                    round(self.setup.scenario.bus.flush_interval_s * 1e9),
                )
            self.prepare()
            try:
                self.clock = yield from self.await_start(stop)
            except Stopped as exc:
                raise RunAborted(f"{self.name}: stopped before the start") from exc
            cpu0 = self.cpu_s()
            # Its routers place the node on its host in a run over several hosts (the merge
            # puts cross-host latencies on one clock with that host's measured offset).
            routers = sorted({z for t in self.ports.values() for z in t.router_ids()})
            self.log("/start", {"t0_unix_ns": self.clock.t0_unix_ns,
                                "t0_mono_ns": self.clock.t0_mono_ns, "speed": self.clock.speed,
                                "ignored_starts": self.ignored_starts, "routers": routers})  # fmt: skip
            with contextlib.suppress(Stopped):  # asked to stop at a wait: ends there
                yield from self.main(self.clock, stop)
            cpu = self.cpu_s()
            self.log("/end", {"stopped": stop.is_set(), "cpu_s": cpu, "cpu_run_s": cpu - cpu0,
                              "rx_overruns": sum(t.rx_overruns for t in self.ports.values()),
                              "rx_malformed": sum(t.rx_malformed for t in self.ports.values())})  # fmt: skip
            self.hello(FINISHED)
        finally:
            if self.journal is not None:
                try:
                    self.on_close()
                finally:
                    self.journal.close()
            for t in self.ports.values():
                t.close()

    @abstractmethod
    def channels(self) -> dict[str, set[int] | None]:
        """The channels this node joins (names of :meth:`BusSpec.channels`), each with the
        identifiers it receives there (``None``: all). The first is where it waits for the
        start, and the start's identifier must be among its own."""

    def ch(self, side: str, vehicle: int = 0) -> str:
        """The channel of ``vehicle``'s frames on ``side`` (one per side when shared)."""
        return self.bus.channel(side, vehicle)

    @property
    def mac(self) -> bool:
        """Whether the run authenticates its frames (``e2e.mac``)."""
        return self.setup.scenario.e2e.mac

    def links(self) -> set[str]:
        """The links whose keys this node needs (:mod:`transport.secoc` names): its hellos,
        the start, and what it sends or checks."""
        return {secoc.hello_link(self.role, self.index), secoc.START_LINK}

    def _load_keys(self) -> None:
        if self.keys is None:  # alone (``nvsc node`` without --keys): from the run key
            run_key = secoc.load_key(self.setup.scenario.e2e.mac_key_file)
            self.keys = secoc.KeyRing.from_run_key(run_key)
        # Only this node's keys stay (a missing one fails here, before the start).
        self.keys = self.keys.restrict(self.links())

    def key_of(self, link: str) -> bytes | None:
        """The key of ``link`` (``None`` without ``e2e.mac``)."""
        if not self.mac:
            return None
        if self.keys is None:
            self._load_keys()
        assert self.keys is not None
        return self.keys.key(link)

    def log_alerts(self, k: int, link: str, counts: Any) -> None:
        """Journal the security alerts a receiver's counts (``ReceiverCounts``) gained."""
        for kind in ALERT_KINDS:
            n = int(getattr(counts, kind))
            was = self._alerts.get((link, kind), 0)
            if n > was:
                self._alerts[(link, kind)] = n
                self.log("/alert", {"k": k, "t_ns": self.tick_ns(k), "link": link,
                                    "kind": kind, "n": n - was, "receiver": self.name})  # fmt: skip

    def on_close(self) -> None:  # noqa: B027 - an optional hook
        """Hook: the last records, just before the journal closes (even after an error)."""

    def prepare(self) -> None:  # noqa: B027 - an optional hook
        """Hook: work to do before saying hello (load the jitted code, so tick 0 is on time)."""

    def hello(self, state: int) -> None:
        """Announce this node on each of its sides."""
        f = frames.NodeHello(frames.ROLES[self.role], self.index, state, os.getpid() % 256)
        key = self.key_of(secoc.hello_link(self.role, self.index))
        if key is not None:
            f = secoc.authenticate_hello(key, f)
        for t in self._hello_ports:
            try:
                t.send_frame(f)
            except TransportError:
                if state != FINISHED:
                    raise

    def recv_any(self, until_ns: int) -> Recv | RecvAny:
        """The wait for the next frame of any of this node's channels (see :meth:`got`)."""
        if len(self._all) == 1:
            return Recv(self._all[0][1], until_ns)
        return RecvAny(self._all, until_ns)

    def got(self, outcome: Any) -> tuple[str, RawFrame] | None:
        """What a :meth:`recv_any` wait brought, as ``(channel, frame)``."""
        if outcome is None or isinstance(outcome, tuple):
            return outcome
        return self._all[0][0], outcome

    def await_start(self, stop: threading.Event) -> Generator[Op, Any, RunClock]:
        """Send hellos until a ``RunStart`` arrives on the start channel; returns the run
        clock. Other frames meanwhile go to :meth:`on_early_frame`."""
        start_side = self.start_channel
        give_up = time.monotonic_ns() + round(START_TIMEOUT_S * 1e9)
        next_hello = 0
        while not stop.is_set():
            now = time.monotonic_ns()
            if now > give_up:
                raise RunAborted(f"{self.name}: no RunStart within {START_TIMEOUT_S:.0f} s")
            if now >= next_hello:
                self.hello(READY)
                next_hello = now + round(HELLO_PERIOD_S * 1e9)
            got = self.got((yield self.recv_any(next_hello)))
            if got is None:
                continue
            side, f = got
            if side == start_side and f.can_id in (ids.RUN_START.can_id(), ids.RUN_AUTH.can_id()):
                t0 = self._start_of(f)
                if t0 is not None:
                    self.on_start_frame(f)
                    return RunClock.start(t0, self.speed)
                continue
            self.on_early_frame(side, f)
        raise RunAborted(f"{self.name}: stopped before the start")

    def _start_of(self, f: RawFrame) -> int | None:
        """Run time zero (Unix ns) once ``f`` completes a valid start (a ``RunStart``, and
        with ``e2e.mac`` its authenticator), else ``None`` (a forged or implausible one
        counts in :attr:`ignored_starts`)."""
        try:
            fr = frames.decode(f.can_id, f.data)
        except NvscError:
            self.ignored_starts += 1
            return None
        if isinstance(fr, frames.RunStart):
            if abs(fr.t0_ns - time.time_ns()) > START_WINDOW_NS:
                # Not the supervisor's (it starts a run half a second ahead): a forger's or
                # another run's; hosts' clocks differ by far less.
                self.ignored_starts += 1
                return None
            if not self.mac:
                return fr.t0_ns
            self._starts = [*self._starts[-7:], f.data]
        elif isinstance(fr, frames.RunStartAuth) and self.mac:
            self._start_auths = [*self._start_auths[-7:], fr]
        else:
            return None
        key = self.key_of(secoc.START_LINK)
        assert key is not None
        for data in self._starts:
            for auth in self._start_auths:
                if secoc.verify_start(key, data, auth):
                    self.ignored_starts += sum(d != data for d in self._starts)  # unverified
                    return int.from_bytes(data, "little")
        if isinstance(fr, frames.RunStartAuth) or self._start_auths:
            # An authenticator that matches no start (or a start none matches, once one
            # came): somebody without the key.
            self.ignored_starts += 1
        return None

    def on_start_frame(self, f: RawFrame) -> None:  # noqa: B027 - an optional hook
        """Hook: the start frame itself (the logger records it)."""

    def on_early_frame(self, side: str, f: RawFrame) -> None:  # noqa: B027 - an optional hook
        """Hook: a frame received on channel ``side`` while waiting for the start."""

    @abstractmethod
    def main(self, clock: RunClock, stop: threading.Event) -> Body:
        """Run the ticks."""

    def log(self, topic: str, obj: dict[str, Any]) -> None:
        """Journal one record now (monotonic log time)."""
        if self.journal is not None:
            self.journal.write(topic, time.monotonic_ns(), obj)

    def tick_ns(self, k: int) -> int:
        """Run time of tick ``k`` (ns)."""
        return k * self.period_ns


# ---------------------------------------------------------------------------------------


@NODES.register("leader")
class LeaderNode(Node):
    """Sends ``X_0`` and ``f_0`` of the scenario's leader profile at every tick."""

    role = "leader"

    def channels(self) -> dict[str, set[int] | None]:
        return {self.ch("plant", 0): {ids.RUN_START.can_id()}}

    def links(self) -> set[str]:
        return super().links() | {secoc.state_link(0)}

    def main(self, clock: RunClock, stop: threading.Event) -> Body:
        port = self.ports[self.ch("plant", 0)]
        key = self.key_of(secoc.state_link(0))
        n_sub = self.setup.n_sub
        x0 = self.setup.leader.x[::n_sub][: self.n_ticks]
        f0 = self.setup.leader.f0[::n_sub][: self.n_ticks]
        for k in range(self.n_ticks):
            if stop.is_set():
                return
            late = yield from sleep_until(clock.mono_of(self.tick_ns(k)))
            if port.rx_unbounded:
                # The leader reads nothing after the start, but hears every frame of its side:
                # where nothing bounds that queue, it is emptied (at most a tick's worth late).
                for _ in range(1024):
                    if (yield Recv(port, None)) is None:
                        break
            t_send = time.monotonic_ns()
            p, v, a = (float(c) for c in np.clip(x0[k], quant.STATE_LO, quant.STATE_HI))
            port.send_pair(
                frames.LeaderState(p, v, a, tag=k % 4),
                frames.LeaderRef(quant.f0(float(f0[k])), k % 65536, alive=k % 16),
                key,
                k,
            )
            self.log("/tick", {"k": k, "late_ns": late, "busy_ns": time.monotonic_ns() - t_send})


def _ahead(
    f: RawFrame, x: NDArray[np.float64], heard_k: int, k: int
) -> tuple[NDArray[np.float64], int]:
    """The predecessor's state from its state frame heard at tick ``k`` (a damaged frame:
    the last reading and the tick it was heard stay)."""
    try:
        st = frames.decode(f.can_id, f.data)
    except NvscError:
        return x, heard_k
    return np.array([st.p_m, st.v_mps, st.a_mps2]), k  # type: ignore[union-attr]


#: Frames a node still takes from its queue once a tick's wait is over (it woke late, or a
#: flood is queued): enough for every frame a tick brings, not a flood.
LATE_FRAMES = 64


class _LateBudget:
    """How many frames a tick's wait still takes once its deadline ``give_up`` (monotonic
    ns) is past: what was queued in time is taken, a flood cannot hold the tick."""

    def __init__(self, give_up: int) -> None:
        self.give_up, self.n = give_up, 0

    def spent(self) -> bool:
        if time.monotonic_ns() < self.give_up:
            return False
        self.n += 1
        return self.n > LATE_FRAMES


#: A plant checks its gap for a runaway only against a predecessor state heard within this
#: many ticks (a killed predecessor's last frame would otherwise look like a crash).
GAP_CHECK_FRESH_TICKS = 10


@NODES.register("plant")
class PlantNode(Node):
    """One vehicle: integrates its model, sends its state and status, monitors commands."""

    role = "plant"

    #: Where this plant left physical bounds (it ended its run there), else ``None``.
    diverged: Divergence | None = None

    def channels(self) -> dict[str, set[int] | None]:
        # The predecessor's state: the range sensor's truth, and the gap a runaway check
        # needs (a plant that ran into the one ahead stops the run like any other runaway).
        i = self.index
        return _union(
            (self.ch("plant", i), {ids.RUN_START.can_id(), ids.COMMAND.can_id(i)}),
            (self.ch("plant", i - 1), {self.radar_id()}),
        )

    def links(self) -> set[str]:
        return super().links() | {secoc.command_link(self.index), secoc.state_link(self.index)}

    def radar_id(self) -> int:
        """The frame the range sensor reads: the predecessor's state on the plant side,
        which the DoS proxy never touches (it stands for physics, not communication)."""
        i = self.index
        return ids.LEADER_STATE.can_id() if i == 1 else ids.VEHICLE_STATE.can_id(i - 1)

    def prepare(self) -> None:
        s = self.setup
        i = self.index
        s.platoon.select([i - 1]).advance(
            s.x_init[i - 1 : i].copy(), np.zeros(1), np.zeros((s.n_sub, 1)), s.h_ns * 1e-9
        )
        if s.disturbance is not None:
            s.disturbance.select([i - 1])(np.zeros(s.n_sub))
        divergence(s, 0, s.x_init[i - 1 : i], np.zeros(1), np.zeros(1), first_vehicle=i)  # jit

    def main(self, clock: RunClock, stop: threading.Event) -> Body:
        s = self.setup
        i = self.index
        pc = s.scenario.plant
        port = self.ports[self.ch("plant", i)]
        core = PlantTick(s, [i - 1])
        monitor = DeadlineMonitor.start(
            1, 0, pc.deadline_periods * s.period_ns, pc.timeout_action, pc.substitute_value_mps2
        )
        key = self.key_of(secoc.command_link(i))
        state_key = self.key_of(secoc.state_link(i))
        rx = CommandReceiver(i, monitor, s.max_delta, s.e2e_sm, key)
        self.receiver = rx
        wait_ns = round(s.scenario.bus.command_wait * s.period_ns)
        x = s.x_init[i - 1 : i].copy()
        u_prev = 0.0
        radar_id = self.radar_id()
        ahead = s.leader.x[0] if i == 1 else s.x_init[i - 2]
        ahead_x = np.array(ahead, dtype=np.float64)
        ahead_k = 0  # the tick at which the predecessor's state was last heard
        alerts = 0  # intrusion alerts of the command link so far
        with contextlib.suppress(Stopped):  # a stop ends the loop; the record stays
            for k in range(self.n_ticks):
                if stop.is_set():
                    break
                t_k = self.tick_ns(k)
                late = yield from sleep_until(clock.mono_of(t_k))
                t_wake = time.monotonic_ns()
                # A plant that woke whole periods late finds their commands queued.
                rx.slept(clock.run_of(t_wake) // self.period_ns - k)
                p, v, a = (float(c) for c in quant.state(x[0]))
                port.send_pair(frames.VehicleState(i, p, v, a, tag=k % 4),
                               rx.status(tick=k, u_applied=u_prev), state_key, k)  # fmt: skip
                t_sent = time.monotonic_ns()
                cmd = None
                rx_ns = -1
                rejected0 = rx.counts.rejected
                give_up = clock.mono_of(t_k + wait_ns)
                budget = _LateBudget(give_up)
                while cmd is None and not budget.spent():
                    got = self.got((yield self.recv_any(give_up)))
                    if got is None:
                        break
                    f = got[1]
                    if f.can_id == radar_id:
                        ahead_x, ahead_k = _ahead(f, ahead_x, ahead_k, k)
                    else:
                        cmd = rx.on_frame(f, expect_seq=k)
                        if cmd is not None:
                            rx_ns = f.t_ns
                # What is queued already, before the command is applied: a second valid frame
                # for this tick (a forger's or the genuine one) is an intrusion alert now, not
                # a tick later (a forger that sends ahead would else keep the genuine frames
                # queued behind its own). The first accepted command stays the one applied.
                while (
                    cmd is not None
                    and (got := self.got((yield self.recv_any(time.monotonic_ns())))) is not None
                ):
                    f = got[1]
                    if f.can_id == radar_id:
                        ahead_x, ahead_k = _ahead(f, ahead_x, ahead_k, k)
                    else:
                        pending = rx.pending
                        rx.on_frame(f, expect_seq=k)
                        rx.pending = pending
                t_busy = time.monotonic_ns()
                was = bool(monitor.timed_out[0])
                sm_was = rx.state
                u = rx.tick(t_k)
                if core.act is not None:  # limits and fallback, as in the simulation
                    u = float(
                        core.actuate(k, np.array([u]), monitor.timed_out, x, ahead_x[None, :])[0]
                    )
                if rx.state != sm_was:
                    self.log("/e2e", {"k": k, "source": i, "state": rx.state})
                if rx.counts.alerts > alerts:
                    alerts = rx.counts.alerts
                    self.log("/event", {"k": k, "kind": "intrusion", "t_ns": t_k})
                    self.log_alerts(k, secoc.command_link(i), rx.counts)
                now_out = bool(monitor.timed_out[0])
                if now_out and not was:
                    self.log("/event", {"k": k, "kind": "timeout", "t_ns": t_k})
                elif was and not now_out:
                    self.log("/event", {"k": k, "kind": "recovered", "t_ns": t_k})
                x_k = x[0].tolist()
                x = core.advance(x, np.array([u]), t_k)
                self.log(
                    "/tick",
                    {
                        "k": k,
                        "x": x_k,
                        "rx": cmd is not None,
                        # Frames of the link came but none was used (corrupted, forged,
                        # replayed, distrusted): the attack's doing, not a deadline miss.
                        "rejected": cmd is None and rx.counts.rejected > rejected0,
                        "u_rx": cmd.u_mps2 if cmd is not None else None,
                        "rx_mono_ns": rx_ns,
                        "u_applied": u,
                        "hold": now_out,
                        "late_ns": late,
                        "send_ns": t_sent - t_wake,
                        "busy_ns": time.monotonic_ns() - t_busy,
                    },
                )
                u_prev = u
                # A runaway ends this plant's run and, through the supervisor, the whole run.
                # The gap is the one to the predecessor's last state frame (at most a tick old);
                # the merge checks every gap again from all the plants' states.
                gap = None
                if k - ahead_k <= GAP_CHECK_FRESH_TICKS:  # a dead predecessor's last frame: no
                    gap = range_truth(ahead_x[None, :], x, core.lengths_ahead)[0]
                div = divergence(s, t_k, x, np.array([u]), gap, first_vehicle=i)
                if div is not None:
                    self.diverged = div
                    self.log("/event", {"k": k, "kind": "diverged", "t_ns": t_k,
                                        "reason": div.reason, "x": x[0].tolist(), "u": u})  # fmt: skip
                    break
        self.log("/counts", vars(rx.counts) | {"invalid": rx.counts.invalid, "sm": rx.state})


@NODES.register("controller")
class ControllerNode(Node):
    """The NVSC controller of one vehicle, on the controller side of the proxy."""

    role = "controller"

    def channels(self) -> dict[str, set[int] | None]:
        i = self.index
        others = [j for j in self.listens_to()[1:] if j != i]
        pair: tuple[ids.FrameKind, ...] = (ids.VEHICLE_STATE, ids.PLANT_STATUS)
        lead = {ids.LEADER_STATE.can_id(), ids.LEADER_REF.can_id()}
        if self.mac:
            pair += (ids.VEHICLE_AUTH,)
            lead.add(ids.LEADER_AUTH.can_id())
        # Each source's broadcast where this controller hears it: the source's channel, or
        # the channel of its own V2V link from that source when the run attacks it apart.
        heard = self.bus.heard_on
        return _union(
            (self.ch("ctrl", i), {ids.RUN_START.can_id()}),
            (heard(i, i), {k.can_id(i) for k in pair}),
            (self.ch("ctrl", 0), lead),
            *((heard(j, i), {k.can_id(j) for k in pair}) for j in others),
        )

    def listens_to(self) -> list[int]:
        """The sources whose states this controller uses: the leader (0), itself and its
        neighbours."""
        i, n = self.index, self.setup.n
        alpha = self.setup.topology.alpha[i]
        return [0, *sorted({i} | {j for j in range(1, n + 1) if alpha[j] > 0})]

    def links(self) -> set[str]:
        return (super().links() | {secoc.command_link(self.index)}
                | {secoc.state_link(j) for j in self.listens_to()})  # fmt: skip

    #: Run time zero (Unix ns) of a run this controller joins late (a restart), else None.
    resume_t0_ns: int | None = None

    def prepare(self) -> None:
        if self.resume_t0_ns is None:  # a standby warmed up before it was called
            warm_up(self.setup)

    def await_start(self, stop: threading.Event) -> Generator[Op, Any, RunClock]:
        if self.resume_t0_ns is None:
            return (yield from super().await_start(stop))
        self.hello(RUNNING)
        return RunClock.start(self.resume_t0_ns, self.speed)

    def main(self, clock: RunClock, stop: threading.Event) -> Body:
        s = self.setup
        i = self.index
        n = s.n
        port = self.ports[self.ch("ctrl", i)]
        # A restarted controller starts at the next tick, from what it hears then.
        k0 = 0
        if self.resume_t0_ns is not None:
            k0 = min(s.n_ticks, max(0, -(-clock.now_run_ns() // self.period_ns)))
            self.log("/resume", {"k": k0})
        core = ControllerTick(s, [i], quantise=True)  # a Command frame carries 0.01 m/s^2
        x_heard = np.zeros((n + 1, 3))
        nbrs = self.listens_to()[1:]
        wait_ns = round(s.scenario.bus.sensor_wait * s.period_ns)
        key = self.key_of(secoc.command_link(i))
        state_keys = None
        if self.mac:
            state_keys = {j: self.key_of(secoc.state_link(j)) for j in (0, *nbrs)}
        # A state frame pairs with its status only if they came within a period (wall time).
        rxs = StateReceiver(tuple(nbrs), s.max_delta, s.e2e_sm,
                            max_age_ns=round(self.period_ns / clock.speed),
                            max_late=s.max_delta, keys=state_keys,  # type: ignore[arg-type]
                            period_s=s.period_ns * 1e-9)  # fmt: skip
        n_alerts = 0
        # Last states heard; the plants' initial states are known from the scenario.
        x_of = {j: quant.state(s.x_init[j - 1]) for j in nbrs}
        heard_k = dict.fromkeys([0, *nbrs], -1)
        status: dict[int, frames.PlantStatus | None] = {j: None for j in nbrs}
        x0 = quant.state(s.leader.x[0])
        f0 = 0.0
        leader_tick = -1
        sm_prev = rxs.states()
        state = core.initial_state(x_of[i][None, :]) if k0 == 0 else None
        want = 1 + len(nbrs)

        def hear(h: Any, leader_tick: int, f0: float, x0: Any) -> tuple[int, float, Any]:
            """Take the pair ``h`` as the source's newest state."""
            heard_k[h.source] = h.tick
            if h.source == 0:
                assert isinstance(h.status, frames.LeaderRef)
                return h.tick, h.status.f0_mps3, np.array(h.x)
            assert isinstance(h.status, frames.PlantStatus)
            status[h.source], x_of[h.source] = h.status, np.array(h.x)
            return leader_tick, f0, x0

        k = k0 - 1
        with contextlib.suppress(Stopped):  # a stop ends the loop; the record stays
            while k + 1 < self.n_ticks:
                k += 1
                if stop.is_set():
                    break
                # A controller a whole period late (a restart, a stall) would read each tick's
                # frames as stale for the one before, for ever: it skips to the current tick.
                now_k = clock.now_run_ns() // self.period_ns
                if now_k > k and now_k < self.n_ticks:
                    self.log("/skip", {"from": k, "to": int(now_k)})
                    rxs.slept(int(now_k) - k)
                    k = int(now_k)
                t_k = self.tick_ns(k)
                late = yield from sleep_until(clock.mono_of(t_k))
                give_up = clock.mono_of(t_k + wait_ns)
                k16 = k % 65536
                fresh: set[int] = set()
                budget = _LateBudget(give_up)
                while len(fresh) < want and not budget.spent():
                    got = self.got((yield self.recv_any(give_up)))
                    if got is None:
                        break
                    h = rxs.on_frame(got[1], k)
                    if h is None:
                        continue
                    if h.tick == k:
                        fresh.add(h.source)
                    leader_tick, f0, x0 = hear(h, leader_tick, f0, x0)
                # What is queued already, before computing: a second valid pair for this tick
                # (the genuine one behind a forger's) is an intrusion alert now, not a tick
                # later.
                while (got := self.got((yield self.recv_any(time.monotonic_ns())))) is not None:
                    h = rxs.on_frame(got[1], k)
                    if h is not None:
                        if h.tick == k:
                            fresh.add(h.source)
                        leader_tick, f0, x0 = hear(h, leader_tick, f0, x0)
                    if budget.spent():
                        break
                for j, h in rxs.take_rollbacks().items():
                    # A conflict retracted what was used from before it: back to the newest
                    # trusted pair, or the source's known initial state; the stale-measurement
                    # rule predicts from there while the link is attacked.
                    fresh.discard(j)
                    if h is not None:
                        leader_tick, f0, x0 = hear(h, leader_tick, f0, x0)
                    elif j == 0:
                        leader_tick, f0, x0 = -1, 0.0, quant.state(s.leader.x[0])
                        heard_k[0] = -1
                    else:
                        heard_k[j], status[j] = -1, None
                        x_of[j] = quant.state(s.x_init[j - 1])
                rxs.end_period()
                alerts_now = sum(link.counts.alerts for link in rxs.links.values())
                if alerts_now > n_alerts:
                    n_alerts = alerts_now
                    for j, link in rxs.links.items():
                        self.log_alerts(k, secoc.state_link(j), link.counts)
                sm_now = rxs.states()
                if sm_now != sm_prev:
                    for j, st_j in sm_now.items():
                        if st_j != sm_prev[j]:
                            self.log("/e2e", {"k": k, "source": j, "state": st_j})
                    sm_prev = sm_now
                t_c = time.monotonic_ns()
                stale = [j for j in (0, *nbrs) if j not in fresh]
                own = status[i]
                if state is None:
                    if own is None or leader_tick < 0:
                        continue  # nothing heard yet: no command rather than one from stale data
                    # Restart state: the observer starts at the heard state, the weights at 0.
                    state = core.initial_state(x_of[i][None, :])
                # The stale-measurement rule, as in the simulation: ages in periods of the frames
                # used (a source never heard counts from tick 0, its known initial state).
                age = np.zeros(n + 1, np.int64)
                x_heard[0] = x0
                age[0] = k - max(leader_tick, 0)
                for j in nbrs:
                    x_heard[j] = x_of[j]
                    age[j] = k - max(heard_k[j], 0)
                if own is not None and own.valid:
                    last_acc = k - ((k - own.last_seq) % 65536)
                else:
                    last_acc = -1
                u_sent, out = core.step(
                    state, k, x_of[i][None, :], f0, core.sums(x_heard, age),
                    np.array([own.hold if own is not None else False]),
                    np.array([last_acc], np.int64),
                    np.array([own.u_applied_mps2 if own is not None else 0.0]),
                )  # fmt: skip
                u = float(u_sent[0])
                cmd = frames.Command(i, k16, u, k % 16)
                port.send_frame(secoc.authenticate(cmd, key, k) if key is not None else cmd)
                t_sent = time.monotonic_ns()
                self.log(
                    "/tick",
                    {
                        "k": k,
                        "u": u,
                        "u_raw": float(out.u[0]),
                        "e": out.e[0].tolist(),
                        "eo": out.eo[0].tolist(),
                        "fhat": float(out.fhat[0]),
                        "uhat": out.uhat[0].tolist(),
                        "u_d": out.u_d[0].tolist(),
                        "frozen": bool(out.frozen[0]),
                        "predicted": bool(out.predicted[0]),
                        "eta_norm": float(np.sqrt(np.sum(state.eta * state.eta))),
                        "stale": stale,
                        # What was used: source, the tick it is of, the state (for the campaign's
                        # "applied while invalid" check against what the source really sent).
                        "heard": [[0, heard_k[0], *map(float, x0)]]
                        + [[j, heard_k[j], *map(float, x_of[j])] for j in nbrs],
                        "send_mono_ns": t_sent,
                        "late_ns": late,
                        "wait_ns": t_c - clock.mono_of(t_k),
                        "busy_ns": t_sent - t_c,
                    },
                )
        self.log("/counts", {"state": rxs.counts()})


@NODES.register("proxy")
class ProxyNode(Node):
    """The DoS proxy: a gateway between the two sides that drops frames by the schedule.

    Commands go from the controller side to the plant side; leader, state and status
    frames the other way. A frame of an attacked link is dropped (and journalled) when
    the proxy receives it inside an attack window of that link.
    """

    role = "proxy"

    def channels(self) -> dict[str, set[int] | None]:
        start = {ids.RUN_START.can_id()}
        s = self.setup
        plant = [(self.ch("plant", 0), {k.can_id() for k in ids.TO_CONTROLLER
                                        if not k.per_vehicle})]  # fmt: skip
        plant += [(self.ch("plant", v), {k.can_id(v) for k in ids.TO_CONTROLLER if k.per_vehicle})
                  for v in _vehicles(s)]  # fmt: skip
        ctrl = [(self.ch("ctrl", 0), set())]
        ctrl += [(self.ch("ctrl", v), {k.can_id(v) for k in ids.TO_PLANT}) for v in _vehicles(s)]
        # The V2V links attacked apart: channels it only sends on.
        ctrl += [(self.bus.heard_on(v, r), set()) for v, r in self.bus.v2v]
        # The start on every channel: a channel it only sends on then filters all the rest.
        return _union(*((c, w | start) for c, w in plant + ctrl))

    def main(self, clock: RunClock, stop: threading.Event) -> Body:
        s = self.setup
        spans: dict[tuple[str, int], list[tuple[int, int]]] = {}
        spans_for: dict[tuple[int, int], list[tuple[int, int]]] = {}  # (source, receiver)
        for link in s.links:
            w = np.asarray(link.schedule.windows_ns, np.int64).reshape(-1, 2)
            into = (spans_for.setdefault((link.vehicle, link.receiver), []) if link.receiver
                    else spans.setdefault((link.link, link.vehicle), []))  # fmt: skip
            into.extend(map(tuple, w.tolist()))
        # Each link's windows as disjoint sorted spans (their union: a time is in one of
        # them iff it is in a window), searched by bisection for every frame.
        windows = {key: _disjoint(ws) for key, ws in spans.items()}
        windows_for = {key: _disjoint(ws) for key, ws in spans_for.items()}
        # The V2V links attacked apart, by source: (receiver, its channel, its windows).
        v2v: dict[int, list[tuple[int, str, tuple[list[int], list[int]]]]] = {}
        for v, r in self.bus.v2v:
            spans_r = windows_for.get((v, r), ([], []))  # (a bus laid out for another run)
            v2v.setdefault(v, []).append((r, self.bus.heard_on(v, r), spans_r))

        def inside(spans_: tuple[list[int], list[int]], t_run: int) -> bool:
            i = bisect.bisect_right(spans_[0], t_run) - 1
            return i >= 0 and t_run < spans_[1][i]

        start = ids.RUN_START.can_id()
        # What each channel may bring, and which channel of the other side takes it: the
        # counterpart of the frame's vehicle (its identifier says which).
        allowed = {c: (w or set()) - {start} for c, w in self.channels().items()}
        other = {"ctrl": "plant", "plant": "ctrl"}

        routes: dict[tuple[str, int], str] = {}  # found once per channel and identifier

        def dst_of(src: str, cid: int) -> str:
            dst = routes.get((src, cid))
            if dst is None:
                try:
                    v = ids.lookup(cid)[1]
                except KeyError:  # not an nvsc frame (a flood's junk): the source's counterpart
                    v = vehicle_of(src)
                dst = self.ch(other[side_of(src)], v)
                if dst not in self.ports:
                    dst = self.ch(other[side_of(src)], vehicle_of(src))
                routes[(src, cid)] = dst
            return dst

        self.forwarded: dict[int, int] = {}
        self.dropped: dict[int, int] = {}
        #: Copies dropped on V2V links attacked apart, by (receiver, identifier).
        self.dropped_for: dict[tuple[int, int], int] = {}
        end_ns = s.n_ticks * s.period_ns + s.period_ns

        link_of: dict[int, tuple[tuple[str, int], tuple[list[int], list[int]]] | None] = {}

        def attacked(cid: int, t_run: int) -> tuple[str, int] | None:
            if cid not in link_of:
                kind, v = ids.lookup(cid)
                key = ("command" if kind is ids.COMMAND else "state", v)
                w = windows.get(key)  # the leader's broadcast: ("state", 0)
                link_of[cid] = (key, w) if w and w[0] else None
            got = link_of[cid]
            if got is None:
                return None
            return got[0] if inside(got[1], t_run) else None

        from nvsc.runtime.faults import FaultInjector

        injector = FaultInjector(s, clock.speed) if s.faults else None
        heap: list[tuple[int, int, tuple[str, ...], int, bytes]] = []  # delayed emissions
        n_pushed = 0

        def emit(dsts: tuple[str, ...], cid: int, data: bytes) -> None:
            if not data and injector is not None:
                data = injector.release(cid) or b""  # (a reordered frame: released once)
            if data:
                for dst in dsts:
                    self.ports[dst].send(cid, data)

        next_beat = 0
        with contextlib.suppress(Stopped):  # a stop ends the loop; the record stays
            while not stop.is_set():
                until = time.monotonic_ns() + 50_000_000
                if heap:
                    until = min(until, heap[0][0])
                got = self.got((yield self.recv_any(until)))
                now = time.monotonic_ns()
                while heap and heap[0][0] <= now:
                    _, _, dsts, cid, data = heapq.heappop(heap)
                    emit(dsts, cid, data)
                if now >= next_beat:
                    # A heartbeat, so that the journal shows how far the proxy got even between
                    # drops, and what was written reaches the file in time.
                    next_beat = now + HEARTBEAT_NS
                    self.log("/alive", {"t_run_ns": clock.run_of(now)})
                    if self.journal is not None:
                        self.journal.maybe_flush()
                # The end comes whatever is on the bus: a sender that never stops (a forger,
                # a flood) kept the proxy up until the supervisor's grace ran out.
                if clock.now_run_ns() > end_ns and not heap:
                    break
                if got is None:
                    continue
                src, f = got
                if f.can_id not in allowed[src]:
                    continue
                dst = dst_of(src, f.can_id)
                t_run = clock.run_of(f.t_ns)
                hit = attacked(f.can_id, t_run)
                if hit is not None:
                    self.dropped[f.can_id] = self.dropped.get(f.can_id, 0) + 1
                    self.log(
                        "/drop",
                        {"side": side_of(src), "id": f.can_id, "link": hit[0], "vehicle": hit[1],
                         "t_run_ns": t_run, "data": f.data.hex()},
                    )  # fmt: skip
                    continue
                # A broadcast with V2V links attacked apart: a copy on each of their channels,
                # unless that link is inside a window of its own.
                extra: tuple[str, ...] = ()
                if v2v and side_of(src) == "plant" and (v := vehicle_of(src)) in v2v:
                    kept = []
                    for r, ch, spans_r in v2v[v]:
                        if inside(spans_r, t_run):
                            key_r = (r, f.can_id)
                            self.dropped_for[key_r] = self.dropped_for.get(key_r, 0) + 1
                            self.log("/drop", {"side": "plant", "id": f.can_id, "link": "state",
                                               "vehicle": v, "receiver": r, "t_run_ns": t_run,
                                               "data": f.data.hex()})  # fmt: skip
                        else:
                            kept.append(ch)
                    extra = tuple(kept)
                if injector is not None:
                    ems = injector.process(f.can_id, f.data, now, t_run)
                    if any(e.altered for e in ems):
                        self.log("/fault", {"id": f.can_id, "t_run_ns": t_run, "in": f.data.hex(),
                                            "out": [[e.can_id, e.data.hex(), e.due_ns - now]
                                                    for e in ems]})  # fmt: skip
                    for e in ems:
                        to = (dst_of(src, e.can_id), *extra)
                        if e.due_ns <= now:
                            emit(to, e.can_id, e.data)
                        else:
                            n_pushed += 1
                            heapq.heappush(heap, (e.due_ns, n_pushed, to, e.can_id, e.data))
                else:
                    self.ports[dst].send(f.can_id, f.data)
                    for to in extra:
                        self.ports[to].send(f.can_id, f.data)
                self.forwarded[f.can_id] = self.forwarded.get(f.can_id, 0) + 1
        self.log(
            "/counts",
            {"forwarded": {str(k): v for k, v in sorted(self.forwarded.items())},
             "dropped": {str(k): v for k, v in sorted(self.dropped.items())},
             "dropped_for": {f"{r}:{k}": v for (r, k), v in sorted(self.dropped_for.items())},
             "faults": dict(injector.counts) if injector is not None else {}},
        )  # fmt: skip


@NODES.register("logger")
class LoggerNode(Node):
    """Records every frame on both sides of the proxy, with its receive time."""

    role = "logger"

    def channels(self) -> dict[str, set[int] | None]:
        first = self.ch("plant", 0)  # where it waits for the start
        return {first: None} | {c: None for c in self.bus.channels() if c != first}

    def on_start_frame(self, f: RawFrame) -> None:
        self._raw(self.start_channel, f)
        self._flush_raw()  # what came before the start is journalled at once

    def on_early_frame(self, side: str, f: RawFrame) -> None:
        self._raw(side, f)

    #: Frames per ``/raw_batch`` record, and the most time its first frame waits (ns): a
    #: journal record per frame cost the logger more than receiving the frame.
    BATCH_FRAMES = 256
    BATCH_NS = 20_000_000
    _batch: list[list[Any]] | None = None
    _batch_t0 = 0

    def on_close(self) -> None:
        self._flush_raw()  # a logger stopped before the start keeps what it heard

    def _raw(self, channel: str, f: RawFrame) -> None:
        if self.journal is None:
            return
        if not self._batch:
            self._batch = []
            self._batch_t0 = time.monotonic_ns()  # its age is the logger's, not the frame's
        self._batch.append([f.t_ns, channel, f.can_id, f.data.hex()])
        if len(self._batch) >= self.BATCH_FRAMES:
            self._flush_raw()

    def _flush_raw(self, now_ns: int | None = None) -> None:
        """Journal the frames batched so far (all of them, or only if the first has waited
        :attr:`BATCH_NS` by ``now_ns``)."""
        b = self._batch
        if not b or self.journal is None:
            return
        if now_ns is not None and now_ns - self._batch_t0 < self.BATCH_NS:
            return
        self.journal.write("/raw_batch", b[0][0], {"frames": b})
        self._batch = []

    def known_ids(self) -> dict[str, frozenset[int]]:
        """Per channel, the identifiers some node of this run sends there: the logger hears
        every channel, so it is where a frame from an unknown sender shows (an alert)."""
        s = self.setup
        control = {k.can_id() for k in (ids.NODE_HELLO, ids.RUN_START, ids.RUN_AUTH)}
        if any(f.mode == "flood" for f in s.faults):
            control.add(ids.FLOOD_ID)  # the proxy's own junk
        lead = {k.can_id() for k in ids.KINDS if k.sender == "Leader"}
        per = [k for k in ids.KINDS if k.per_vehicle]
        out = {}
        for c in self.bus.channels():
            v = vehicle_of(c)
            if self.bus.layout == "per-vehicle":
                mine = lead if v == 0 else {k.can_id(v) for k in per}
            else:
                mine = lead | {k.can_id(j) for k in per for j in _vehicles(s)}
            out[c] = frozenset(mine | control)
        return out

    def main(self, clock: RunClock, stop: threading.Event) -> Body:
        end_ns = self.n_ticks * self.period_ns + self.period_ns
        known = self.known_ids()
        unknown: dict[tuple[str, int], int] = {}
        logged: dict[tuple[str, int], int] = {}
        next_alert = 0

        def take(got: tuple[str, RawFrame]) -> None:
            if got[1].can_id not in known[got[0]]:
                key = (got[0], got[1].can_id)
                unknown[key] = unknown.get(key, 0) + 1
            self._raw(*got)

        def alert_unknown() -> None:
            k = max(0, clock.now_run_ns() // self.period_ns)
            for key, n in unknown.items():
                if n > logged.get(key, 0):
                    self.log("/alert", {"k": int(k), "t_ns": int(k) * self.period_ns,
                                        "link": f"{key[0]}:0x{key[1]:03X}", "kind": "unknown",
                                        "n": n - logged.get(key, 0), "receiver": self.name})  # fmt: skip
                    logged[key] = n

        try:
            with contextlib.suppress(Stopped):  # a stop ends the loop; the record stays
                while not stop.is_set() and clock.now_run_ns() < end_ns:
                    got = self.got((yield self.recv_any(time.monotonic_ns() + self.BATCH_NS)))
                    if got is not None:
                        take(got)
                    now = time.monotonic_ns()
                    if unknown and now >= next_alert:  # at most one record per id and 20 ms
                        alert_unknown()
                        next_alert = now + self.BATCH_NS
                    self._flush_raw(now)
            # What is still queued was on the bus before the end (a logger hosted with other
            # nodes records between their ticks, so it may be behind).
            while (got := self.got((yield self.recv_any(time.monotonic_ns())))) is not None:
                take(got)
        finally:
            alert_unknown()
            self._flush_raw()


def warm_up(setup: RunSetup) -> None:
    """Compile (or load from numba's cache) the jitted controller and plant code once."""
    c = NvscController(setup.design.select([0]), setup.period_ns * 1e-9)
    x = setup.x_init[:1].copy()
    st = c.initial_state(x)
    z = np.zeros((1, 3))
    c.step(st, TickInputs(x, setup.leader.x[0], 0.0, z, z, np.zeros(1, np.bool_),
                          np.full(1, -1, np.int64), np.zeros(1), 0))  # fmt: skip
    setup.platoon.select([0]).advance(x, np.zeros(1), np.zeros((setup.n_sub, 1)), 1e-3)
    if setup.disturbance is not None:
        setup.disturbance.select([0])(np.zeros(2))
    DeadlineMonitor.start(1, 0, 1, "hold").update(0, np.ones(1, np.bool_), np.zeros(1), 0)
    # The plants' limits, range sensor and fallback are compiled too (every run loads them).
    act = Actuation.start(np.ones(1), 0.01, Limits(-1.0, 1.0, 1.0), FallbackCfg(1.0))
    radar = Radar.start(RadarCfg(latency_periods=1), np.zeros((1, 1, 2)))
    act.apply(np.zeros(1), np.ones(1, np.bool_), np.zeros((1, 3)),
              radar.measure(0, np.zeros(1), np.zeros(1)))  # fmt: skip
    neighbour_sums(np.ones((1, setup.n + 1)), np.zeros((setup.n + 1, 3)), 1.0)
    # The DBC's rounding and the stale-measurement rule's (compiled: loaded now, not in tick 0).
    quant.state(np.zeros(3)), quant.command(np.zeros(1)), quant.applied(np.zeros(1))
    quant.f0(0.0)
    consensus_weights(np.ones((1, 3)), np.array([True, False, True]))
    predict_heard(np.zeros((2, 3)), np.array([0, 1]), 0.01, 3)
    # cantools builds each message's codec on first use: do it now, not in tick 0.
    pairs: list[tuple[frames.LeaderState | frames.VehicleState,
                      frames.LeaderRef | frames.PlantStatus]] = [
        (frames.LeaderState(0.0, 0.0, 0.0), frames.LeaderRef(0.0, 0))
    ]  # fmt: skip
    for v in range(1, setup.n + 1):
        frames.decode(*frames.encode(frames.Command(v, 0, 0.0, 0)))
        pairs.append((frames.VehicleState(v, 0.0, 0.0, 0.0), frames.PlantStatus(v, False, 0, 0.0)))
    for a, b in pairs:
        (ia, da), (ib, db) = frames.encode_pair(a, b)
        frames.decode(ia, da)
        frames.decode(ib, db, companion=da)


def _disjoint(windows: list[tuple[int, int]]) -> tuple[list[int], list[int]]:
    """Half-open windows ``[start, end)`` (ns) as the sorted starts and ends of disjoint
    spans with the same union."""
    starts: list[int] = []
    ends: list[int] = []
    for a, b in sorted(w for w in windows if w[1] > w[0]):
        if starts and a <= ends[-1]:
            ends[-1] = max(ends[-1], b)
        else:
            starts.append(a)
            ends.append(b)
    return starts, ends


def _vehicles(s: RunSetup) -> range:
    return range(1, s.n + 1)


def _union(*pairs: tuple[str, set[int] | None]) -> dict[str, set[int] | None]:
    """Channels and their identifiers, in order, a channel named twice taking both sets (the
    shared layout puts every vehicle on one)."""
    out: dict[str, set[int] | None] = {}
    for c, w in pairs:
        if c in out:
            have = out[c]
            out[c] = None if have is None or w is None else have | w
        else:
            out[c] = None if w is None else set(w)
    return out
