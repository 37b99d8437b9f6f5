"""Turn a validated :class:`~scenarios.schema.Scenario` into the objects a run needs.

Pure: the same scenario always gives the same :class:`RunSetup`, in any process; the
simulation and the bus nodes both start from here.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controllers.nvsc import CONTROLLERS, NvscDesign, cav_matrices, design, solve_are
from nvsc import dos
from nvsc.errors import ConfigError, DesignError, ScheduleError, TopologyError
from nvsc.seeding import STREAM_DISTURBANCE, STREAM_DOS, STREAM_KILLS, STREAM_RADAR, stream
from nvsc.topology import Topology, make_topology
from plants.actuation import FallbackCfg, Limits, RadarCfg
from plants.disturbance import Disturbance
from plants.leader import PROFILES, LeaderTrajectory, Profile, leader_trajectory
from plants.vehicle import TABLE1, Platoon, Road, VehicleParams
from scenarios.loader import resolve_controller
from scenarios.schema import DosLinkCfg, FaultCfg, Scenario
from transport.e2e import SmConfig

NS = 1_000_000_000
NO_LIMITS = Limits()


@dataclass(frozen=True)
class AttackedLink:
    """One attacked link and its schedule."""

    vehicle: int  # 1-based follower; 0: the leader (its broadcast, link "state")
    link: str  # "command" or "state"
    schedule: dos.Schedule
    receiver: int = 0  # state links: the one controller that misses them; 0 = all


@dataclass(frozen=True)
class FaultLink:
    """A fault other than dropping on vehicle ``vehicle``'s ``link`` (bus runs)."""

    vehicle: int
    mode: str
    schedule: dos.Schedule
    cfg: FaultCfg

    @property
    def link(self) -> str:
        """``command`` or ``state``."""
        return self.cfg.link


@dataclass(frozen=True)
class Kill:
    """A process fault: node ``node`` is killed (SIGKILL) at run time ``t_ns``."""

    node: str
    t_ns: int


@dataclass(frozen=True)
class RunSetup:
    """Everything derived from a scenario before time starts.

    Attributes
    ----------
    h_ns, period_ns
        Plant step and control period (ns); ``n_sub = period_ns // h_ns``.
    n_ticks
        Control ticks in the run (the run covers ``[0, n_ticks * period_ns)``).
    delta
        Formation offsets ``delta_i`` (m), shape ``(N, 3)``.
    lengths
        Vehicle lengths, leader first (m), shape ``(N+1,)``.
    x_init
        Initial follower states, shape ``(N, 3)``.
    """

    scenario: Scenario
    platoon: Platoon
    profile: Profile
    leader: LeaderTrajectory
    topology: Topology
    design: NvscDesign
    disturbance: Disturbance | None
    links: tuple[AttackedLink, ...]
    faults: tuple[FaultLink, ...]
    kills: tuple[Kill, ...]
    h_ns: int
    period_ns: int
    n_sub: int
    n_ticks: int
    delta: NDArray[np.float64]
    lengths: NDArray[np.float64]
    x_init: NDArray[np.float64]
    limits: Limits = NO_LIMITS
    fallback: FallbackCfg | None = None
    radar: RadarCfg | None = None

    @property
    def u_limits(self) -> tuple[float, float] | None:
        """``(min, max)`` of the applied input (m/s^2), ``None`` for none."""
        lim = self.limits
        return (lim.lo, lim.hi) if np.isfinite([lim.lo, lim.hi]).any() else None

    def radar_noise(self, idx: list[int] | range) -> NDArray[np.float64]:
        """Standard-normal radar noise of followers ``idx`` (0-based), ``(K, len(idx), 2)``;
        each vehicle draws from its own stream, so a plant node draws what the simulation
        draws."""
        out = np.empty((self.n_ticks, len(idx), 2))
        for c, i in enumerate(idx):
            out[:, c] = stream(self.scenario.scenario.seed, STREAM_RADAR, i).standard_normal(
                (self.n_ticks, 2)
            )
        return out

    @property
    def max_delta(self) -> int:
        """The bus receivers' E2E ``MaxDeltaCounter``, and how many ticks late a state pair
        may come and still be used (``bus.max_delta_counter``; 0: the plant's deadline in
        periods, at most 14)."""
        return self.scenario.bus.max_delta_counter or min(self.scenario.plant.deadline_periods, 14)

    @property
    def e2e_sm(self) -> SmConfig:
        """The receivers' E2E state machine thresholds (``[e2e]``)."""
        e = self.scenario.e2e
        return SmConfig(e.window_size, e.min_ok_init, e.max_error_init, e.min_ok_valid,
                        e.max_error_valid, e.min_ok_invalid, e.max_error_invalid)  # fmt: skip

    @property
    def n(self) -> int:
        """Number of followers."""
        return self.platoon.n

    @property
    def tick_ns(self) -> NDArray[np.int64]:
        """Tick times (ns), shape ``(n_ticks,)``."""
        return np.arange(self.n_ticks, dtype=np.int64) * self.period_ns

    def attacked(self, kind: str, t_ns: NDArray[np.int64] | None = None) -> NDArray[np.bool_]:
        """Whether vehicle ``i``'s ``kind`` link (``command`` or ``state``) is attacked at
        each of ``t_ns`` (default: the ticks), shape ``(len(t_ns), N)``."""
        t = self.tick_ns if t_ns is None else t_ns
        out = np.zeros((len(t), self.n), np.bool_)
        for link in self.links:
            if link.link == kind and not link.receiver and link.vehicle > 0:
                out[:, link.vehicle - 1] |= link.schedule.active(t)
        return out

    def lemma1_tau(self, vehicle: int) -> float:
        """The drivetrain constant (s) whose Lemma 1 bound an attack on ``vehicle``'s link
        is held to: its own, or for the leader's broadcast (vehicle 0), which every follower
        hears, the follower's whose bound is the shortest."""
        taus = self.platoon.tau if vehicle == 0 else self.platoon.tau[vehicle - 1 : vehicle]
        g1 = self.scenario.dos.gamma1
        return float(min(taus, key=lambda t: dos.lemma1_bound_s(cav_a(float(t)), g1)))

    def leader_blocked(self) -> NDArray[np.bool_]:
        """Whether each tick's broadcast of the leader (state and reference) is dropped for
        every controller (``dos.links`` of vehicle 0), shape ``(n_ticks,)``."""
        out = np.zeros(self.n_ticks, np.bool_)
        for link in self.links:
            if link.vehicle == 0:
                out |= link.schedule.active(self.tick_ns)
        return out

    def command_attacked(self) -> NDArray[np.bool_]:
        """Whether each tick's command to each vehicle is dropped, shape ``(n_ticks, N)``."""
        return self.attacked("command")

    def state_blocked(self) -> NDArray[np.bool_]:
        """Whether each tick's state frames of each vehicle are dropped for every
        controller, ``(n_ticks, N)``."""
        return self.attacked("state")

    def state_heard(self) -> NDArray[np.int64]:
        """The tick of each follower's state broadcast that the controllers take as its
        newest at each tick, ``(n_ticks, N)``; -1 where nothing newer comes: what ``nvsc
        simulate`` models of a bus's state links. A pair dropped by an attack on the link
        (``dos.links``) never comes; one held by a ``delay`` fault (``[[faults]]``,
        ``link = "state"``) comes late, and the receivers' own checks say whether and when
        it is used (:func:`nvsc.runtime.faults.state_pairs_used`)."""
        return self._heard[0].copy()

    def state_heard_for(self) -> dict[tuple[int, int], NDArray[np.int64]]:
        """:meth:`state_heard` of the state links attacked towards one controller
        (``dos.links.N.receiver``): ``(receiver, vehicle)`` (1-based) to the tick of the
        vehicle's pair that controller takes as its newest at each tick, ``(n_ticks,)``."""
        apart = self.state_blocked_for()
        if not apart:
            return {}
        heard, late = self._heard
        return {key: late[key].copy() if key in late else np.where(act, -1, heard[:, key[1] - 1])
                for key, act in apart.items()}  # fmt: skip

    @functools.cached_property
    def _heard(self) -> tuple[NDArray[np.int64], dict[tuple[int, int], NDArray[np.int64]]]:
        # Computed once per setup: a delayed vehicle's frames go through a receiver's checks
        # tick by tick (a third of a second for a 40 s run), and the simulation asks for the
        # broadcast and for each V2V link apart. (A frozen dataclass still has a __dict__,
        # where cached_property keeps it.)
        blocked = self.state_blocked()
        ticks = np.arange(self.n_ticks, dtype=np.int64)
        out = np.where(blocked, -1, ticks[:, None]).astype(np.int64)
        if any(f.link == "state" and f.cfg.simulated for f in self.faults):
            from nvsc.runtime.faults import state_pairs_used

            return state_pairs_used(self, out)
        return out, {}

    def v2v_links(self) -> tuple[tuple[int, int], ...]:
        """``(source, receiver)`` of the state links attacked towards one controller
        (``dos.links.N.receiver``): a bus run gives each a channel of its own."""
        return tuple(sorted({(lk.vehicle, lk.receiver) for lk in self.links if lk.receiver}))

    def state_blocked_for(self) -> dict[tuple[int, int], NDArray[np.bool_]]:
        """State links attacked towards one controller: ``(receiver, vehicle)`` (1-based)
        to whether each tick's frames are dropped for it, ``(n_ticks,)``."""
        out: dict[tuple[int, int], NDArray[np.bool_]] = {}
        for link in self.links:
            if link.link == "state" and link.receiver:
                key = (link.receiver, link.vehicle)
                act = link.schedule.active(self.tick_ns)
                out[key] = out[key] | act if key in out else act
        return out


def periods_late(delay_ns: int, wait_ns: int, period_ns: int) -> int:
    """How many periods after its own tick a frame delayed ``delay_ns`` is read by a node
    that waits ``wait_ns`` into each period for it (the first tick whose wait it falls in;
    one that comes exactly as a wait ends is the next tick's, as the frames' own latency
    on a bus puts it there). With ``delay_ns`` a frame's arrival from run time 0, it is the
    tick that reads it. All times in ns."""
    return (delay_ns - wait_ns) // period_ns + 1


def vehicles_of(sc: Scenario) -> list[VehicleParams]:
    """Follower parameters: explicit, or Table 1 Veh1..Veh5 repeated cyclically."""
    pc = sc.platoon
    if pc.vehicles:
        return [VehicleParams(**vars(v)) for v in pc.vehicles]
    rows = TABLE1[1:]
    out = []
    for i in range(pc.n_followers):
        r = rows[i % len(rows)]
        out.append(VehicleParams(**{**vars(r), "length": pc.length_m}))
    return out


def road_of(sc: Scenario) -> Road:
    """The road of the scenario."""
    gp = sc.platoon.grade_profile
    if gp:
        return Road(np.array([r[0] for r in gp]), np.deg2rad([r[1] for r in gp]))
    return Road.constant(sc.platoon.grade_deg)


def profile_of(sc: Scenario) -> Profile:
    """The leader's driving profile."""
    lc = sc.leader
    params = {k: v for k, v in vars(lc).items() if k not in ("profile", "tau_s", "tau_a_s")}
    return PROFILES[lc.profile](**params)


def schedule_of(cfg: DosLinkCfg, seed: int, index: int, duration_s: float) -> dos.Schedule:
    """The schedule of one link; link ``index`` draws from its own random stream."""
    rng = stream(seed, STREAM_DOS, index)
    end = min(cfg.end_s, duration_s)
    start = min(cfg.start_s, end)
    if cfg.schedule == "windows":
        return dos.explicit_windows(cfg.windows)
    if cfg.schedule == "periodic-random-duty":
        return dos.periodic_random_duty(cfg.period_s, cfg.duty_min, cfg.duty_max, start, end, rng)
    return dos.random_onoff(
        cfg.mean_off_s, cfg.on_min_s, cfg.on_max_s, start, end, rng, cfg.off_min_s
    )


#: Bytes a run keeps per plant step of the leader's trajectory (times, state, reference,
#: f_0 and the recurrence's copies) and per control tick and follower (the simulation's
#: history and the metrics' copies of it). Fitted to peak RSS of `nvsc simulate paper-nodos`
#: (2026-12): 0.21 GB for 40 s of 5 followers, 0.91 GB for 4000 s of 5, 0.73 GB for 40 s of
#: 500: about 45 B a step and 260 B a tick and follower over the interpreter's 0.2 GB.
LEADER_BYTES_PER_STEP = 48
HISTORY_BYTES_PER_TICK_VEHICLE = 280
#: Per (N+1)^2 topology entry (adjacency, Laplacian, the pinned matrix and a copy) and per
#: attack window (start, end, duty and the merge's copies).
TOPOLOGY_BYTES_PER_ENTRY = 32
DOS_BYTES_PER_WINDOW = 48


def memory_estimate(sc: Scenario, with_run: bool = True) -> list[tuple[str, str, float]]:
    """What a run of ``sc`` would allocate before it could start: ``(key, what, bytes)`` per
    part, the key the one to change to shrink it. ``with_run`` false: without the leader's
    trajectory and the history (``nvsc check --no-run``)."""
    n = sc.platoon.n_followers if not sc.platoon.vehicles else len(sc.platoon.vehicles)
    steps = sc.scenario.duration_s / sc.timing.plant_step_s
    ticks = sc.scenario.duration_s / sc.timing.control_period_s
    out: list[tuple[str, str, float]] = [
        ("platoon.n_followers", f"the topology of {n} followers", TOPOLOGY_BYTES_PER_ENTRY * (n + 1) ** 2),
    ]  # fmt: skip
    if with_run:
        out.append(("scenario.duration_s", f"the leader's {steps:.3g} plant steps "
                    f"(timing.plant_step_s {sc.timing.plant_step_s:g} s)",
                    LEADER_BYTES_PER_STEP * steps))  # fmt: skip
        out.append(("scenario.duration_s", f"the history of {ticks:.3g} ticks x {n} followers",
                    HISTORY_BYTES_PER_TICK_VEHICLE * ticks * n))  # fmt: skip
    for kind, cfgs in (("dos.links", sc.dos.links), ("faults", sc.faults)):
        for i, c in enumerate(cfgs):
            span = max(0.0, min(c.end_s, sc.scenario.duration_s) - c.start_s)
            if c.schedule == "periodic-random-duty":
                key, count = f"{kind}.{i}.period_s", span / c.period_s
            elif c.schedule == "random":
                cycle = c.mean_off_s + max(c.off_min_s, 0.0) + 0.5 * (c.on_min_s + c.on_max_s)
                key, count = f"{kind}.{i}.mean_off_s", span / max(cycle, 1e-9)
            else:
                continue
            out.append((key, f"{count:.3g} attack windows", DOS_BYTES_PER_WINDOW * count))
    return out


def available_memory() -> int:
    """Bytes this machine can still give (``MemAvailable``; else its physical memory)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def check_memory(sc: Scenario, with_run: bool = True) -> None:
    """Refuse, before allocating, a scenario whose run would not fit in memory: a one-line
    error naming the key of the largest part and the estimate."""
    parts = memory_estimate(sc, with_run)
    total = sum(b for _, _, b in parts)
    have = available_memory()
    if total <= have:
        return
    key, what, big = max(parts, key=lambda p: p[2])
    raise ConfigError(f"scenario {sc.scenario.name}", key,
                      f"the run needs about {_gib(total)} of memory ({what}: {_gib(big)}); "
                      f"this machine has {_gib(have)} available")  # fmt: skip


def _gib(b: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30)):
        if b >= size:
            return f"{b / size:,.3g} {unit}" if b < 1000 * size else f"{b / size:,.0f} {unit}"
    return f"{b / 2**20:.3g} MiB"


#: Solutions of the ARE (17) by their inputs: a sweep over seeds designs the same controllers
#: run after run (the ARE was 7 of the 11 ms of a paper-dos set-up). A bounded cache of a
#: pure function (a failing solve is not kept: it raises each time).
_ARE: dict[tuple[bytes, bytes, float, float], NDArray[np.float64]] = {}
_ARE_MAX = 4096


def _cached_are(
    a: NDArray[np.float64], b: NDArray[np.float64], psi: float, s: float
) -> NDArray[np.float64]:
    key = (np.ascontiguousarray(a).tobytes(), np.ascontiguousarray(b).tobytes(), psi, s)
    p = _ARE.get(key)
    if p is None:
        p = solve_are(a, b, psi, s)
        if len(_ARE) >= _ARE_MAX:
            _ARE.clear()
        _ARE[key] = p
    return p.copy()


def build_setup(sc: Scenario, check_sampling: bool = True, with_run: bool = True) -> RunSetup:
    """Build the :class:`RunSetup` of a scenario.

    Unless ``check_sampling`` is false (``nvsc check`` reports instead of refusing) or the
    scenario says ``timing.check_sampling = false``, a control period at which the
    linearised sampled loop of a follower is unstable is refused (nvsc/sampling.py). A
    scenario whose run would not fit in memory is refused before anything is allocated
    (:func:`check_memory`). ``with_run`` false leaves the leader's trajectory out (one
    sample): for what needs only the design and the schedules (``nvsc check --no-run``).
    """
    check_memory(sc, with_run)
    h_ns = round(sc.timing.plant_step_s * NS)
    period_ns = round(sc.timing.control_period_s * NS)
    n_sub = period_ns // h_ns
    n_ticks = round(sc.scenario.duration_s * NS) // period_ns
    vehicles = vehicles_of(sc)
    n = len(vehicles)
    platoon = Platoon.from_params(vehicles, road_of(sc), sc.plant.no_reverse)
    lengths = np.concatenate([[sc.platoon.length_m], platoon.length])
    d0 = sc.platoon.standstill_gap_m
    delta = np.zeros((n, 3))
    delta[:, 0] = -np.cumsum(d0 + lengths[:-1])
    try:
        topo = make_topology(sc.topology.kind, n, sc.topology.matrix or None)
    except TopologyError as exc:
        raise ConfigError(f"scenario {sc.scenario.name}", "topology", str(exc)) from exc
    cfg = CONTROLLERS[sc.controller.kind](resolve_controller(sc.controller))
    try:
        des = design(cfg, platoon.tau, sc.leader.tau_s, topo.in_degree, delta, _cached_are)
    except DesignError as exc:
        raise ConfigError(f"scenario {sc.scenario.name}", "controller", str(exc)) from exc
    if sc.timing.check_sampling and check_sampling:
        from nvsc.sampling import largest_stable_period, unstable_vehicles

        bad = unstable_vehicles(des, platoon, period_ns / NS, h_ns / NS)
        if bad:
            worst = max(bad, key=lambda r: r.radius)
            top = largest_stable_period(des, platoon, worst.vehicle, h_ns / NS)
            raise ConfigError(
                f"scenario {sc.scenario.name}", "timing.control_period_s",
                f"{period_ns / NS:g} s: the sampled closed loop of vehicle {worst.vehicle} is "
                f"unstable (spectral radius {worst.radius:.3g}); its largest stable period is "
                f"{top:g} s (nvsc check; timing.check_sampling = false runs it anyway)",
            )  # fmt: skip

    profile = profile_of(sc)
    x0 = np.array([0.0, sc.leader.initial_speed_mps, 0.0])
    leader = leader_trajectory(
        profile, x0, sc.leader.tau_s, sc.leader.tau_a_s, h_ns, n_ticks * n_sub if with_run else 0
    )
    if with_run and (v_min := float(leader.x[:, 1].min())) < -1e-6:
        k = int(np.argmax(leader.x[:, 1] < -1e-6))
        raise ConfigError(f"scenario {sc.scenario.name}", "leader.profile",
                          f"{sc.leader.profile!r}: the leader reverses (its speed is negative from "
                          f"t = {leader.t_ns[k] / NS:g} s, down to {v_min:.3g} m/s); a platoon "
                          "drives forward")  # fmt: skip

    dc = sc.disturbance
    dist = None
    if dc.enabled:
        rngs = [stream(sc.scenario.seed, STREAM_DISTURBANCE, i) for i in range(n)]
        dist = Disturbance.build(
            rngs, dc.amplitude, dc.frequency_hz, dc.noise, dc.components, tuple(dc.band_hz)
        )
    links = []
    for i, lc in enumerate(sc.dos.links):
        try:
            sch = schedule_of(lc, sc.scenario.seed, i, sc.scenario.duration_s)
        except ScheduleError as exc:
            raise ConfigError(f"scenario {sc.scenario.name}", f"dos.links.{i}", str(exc)) from exc
        links.append(AttackedLink(lc.vehicle, lc.link, sch, lc.receiver))

    faults = []
    for i, fc in enumerate(sc.faults):
        try:
            sch = schedule_of(fc, sc.scenario.seed, 1000 + i, sc.scenario.duration_s)
        except ScheduleError as exc:
            raise ConfigError(f"scenario {sc.scenario.name}", f"faults.{i}", str(exc)) from exc
        faults.append(FaultLink(fc.vehicle, fc.mode, sch, fc))
    kills = []
    for i, kc in enumerate(sc.kills):
        t = kc.at_s
        if kc.between_s:
            t = float(stream(sc.scenario.seed, STREAM_KILLS, i).uniform(*kc.between_s))
        kills.append(Kill(kc.node, round(t * NS)))

    x_init = np.zeros((n, 3))
    x_init[:, 0] = x0[0] + delta[:, 0]
    x_init[:, 1] = x0[1]
    if sc.platoon.initial_position_error_m:
        x_init[:, 0] += np.asarray(sc.platoon.initial_position_error_m)
    if sc.platoon.initial_velocity_error_mps:
        x_init[:, 1] += np.asarray(sc.platoon.initial_velocity_error_mps)
    pc = sc.plant
    lim = pc.accel_limits_mps2
    limits = Limits(
        lo=lim[0] if lim else -np.inf,
        hi=lim[1] if lim else np.inf,
        jerk=pc.jerk_limit_mps3 if pc.jerk_limit_mps3 > 0 else np.inf,
    )
    fallback = radar = None
    if pc.timeout_action == "fallback":
        fc = pc.fallback
        same = {f.name for f in dataclasses.fields(FallbackCfg)} & set(vars(fc))
        fallback = FallbackCfg(standstill_gap_m=d0, **{k: getattr(fc, k) for k in same})
        radar = RadarCfg(
            range_m=fc.radar_range_m, gap_noise_m=fc.radar_gap_noise_m,
            rate_noise_mps=fc.radar_rate_noise_mps,
            latency_periods=round(fc.radar_latency_s * NS / period_ns),
        )  # fmt: skip
    return RunSetup(
        scenario=sc,
        platoon=platoon,
        profile=profile,
        leader=leader,
        topology=topo,
        design=des,
        disturbance=dist,
        links=tuple(links),
        faults=tuple(faults),
        kills=tuple(kills),
        h_ns=h_ns,
        period_ns=period_ns,
        n_sub=n_sub,
        n_ticks=n_ticks,
        delta=delta,
        lengths=lengths,
        x_init=x_init,
        limits=limits,
        fallback=fallback,
        radar=radar,
    )


def cav_a(tau: float) -> NDArray[np.float64]:
    """``A_i`` of (77) for drivetrain constant ``tau`` (s)."""
    return cav_matrices(tau)[0]
