"""Turn a validated :class:`~scenarios.schema.Scenario` into the objects a run needs.

Pure: the same scenario always gives the same :class:`RunSetup`, in any process; the
simulation and the bus nodes both start from here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.nvsc import CONTROLLERS, NvscDesign, cav_matrices, design
from nvsc import dos
from nvsc.errors import ConfigError, ScheduleError, TopologyError
from nvsc.seeding import STREAM_DISTURBANCE, STREAM_DOS, STREAM_KILLS, STREAM_RADAR, stream
from nvsc.topology import Topology, make_topology
from plants.actuation import FallbackCfg, Limits, RadarCfg
from plants.disturbance import Disturbance
from plants.leader import PROFILES, LeaderTrajectory, Profile, leader_trajectory
from plants.vehicle import TABLE1, Platoon, Road, VehicleParams
from scenarios.loader import resolve_controller
from scenarios.schema import DosLinkCfg, FaultCfg, Scenario

NS = 1_000_000_000
NO_LIMITS = Limits()


@dataclass(frozen=True)
class AttackedLink:
    """One attacked link and its schedule."""

    vehicle: int  # 1-based follower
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
            if link.link == kind and not link.receiver:
                out[:, link.vehicle - 1] |= link.schedule.active(t)
        return out

    def command_attacked(self) -> NDArray[np.bool_]:
        """Whether each tick's command to each vehicle is dropped, shape ``(n_ticks, N)``."""
        return self.attacked("command")

    def state_blocked(self) -> NDArray[np.bool_]:
        """Whether each tick's state frames of each vehicle are dropped for every
        controller, ``(n_ticks, N)``."""
        return self.attacked("state")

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


def build_setup(sc: Scenario, check_sampling: bool = True) -> RunSetup:
    """Build the :class:`RunSetup` of a scenario.

    Unless ``check_sampling`` is false (``nvsc check`` reports instead of refusing) or the
    scenario says ``timing.check_sampling = false``, a control period at which the
    linearised sampled loop of a follower is unstable is refused (nvsc/sampling.py).
    """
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
    des = design(cfg, platoon.tau, sc.leader.tau_s, topo.in_degree, delta)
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
        profile, x0, sc.leader.tau_s, sc.leader.tau_a_s, h_ns, n_ticks * n_sub
    )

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
