"""Scenario settings: frozen dataclasses, strict validation, one-way precedence.

Settings flow ``CLI (--set, --seed) > NVSC_* environment > scenario file > defaults`` into a
frozen :class:`Scenario`. Every key is checked: an unknown key, a wrong type or an
out-of-range value raises :class:`~nvsc.errors.ConfigError` naming the source (file path,
``--set`` or the environment variable) and the dotted key.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from nvsc.errors import ConfigError
from plants.actuation import FallbackCfg, RadarCfg
from plants.deadline import ACTIONS

# The defaults of the fallback live with its model (plants/actuation.py).
_FB, _RADAR = FallbackCfg, RadarCfg


def fld(
    default: Any,
    doc: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: tuple[str, ...] | None = None,
    when: tuple[str, tuple[str, ...]] | None = None,
) -> Any:
    """A dataclass field with its documentation and bounds (inclusive unless ``lo_open``).

    ``when = (sibling, values)``: the key is read only while the sibling key has one of
    ``values``; a value other than its default given with any other is an error (it would be
    ignored without a word).
    """
    meta = {"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "when": when}
    if isinstance(default, list | dict):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    if dataclasses.is_dataclass(default):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ScenarioMeta:
    """``[scenario]``: identity and length of the run."""

    name: str = fld("custom", "scenario name")
    description: str = fld("", "one-line description")
    duration_s: float = fld(40.0, "simulated time (s)", lo=0.0, lo_open=True, hi=1e6)
    seed: int = fld(0, "seed of every random stream", lo=0, hi=2**63 - 1)


@dataclass(frozen=True)
class TimingCfg:
    """``[timing]``: plant integration step and control/sensor period (SPEC 8)."""

    plant_step_s: float = fld(0.001, "fixed RK4 step of the plant (s)", lo=1e-6, hi=1.0)
    control_period_s: float = fld(0.01, "control and sensor period, ZOH (s)", lo=1e-5, hi=10.0)
    check_sampling: bool = fld(
        True, "refuse a control period at which the linearised sampled loop is unstable "
        "(nvsc check reports the largest stable one)",
    )  # fmt: skip


@dataclass(frozen=True)
class VehicleCfg:
    """``[[platoon.vehicles]]``: one follower's Table 1 parameters."""

    tau: float = fld(0.1, "drivetrain time constant (s)", lo=1e-3, hi=10.0)
    mass: float = fld(1500.0, "mass M (kg)", lo=1.0, lo_open=True, hi=1e6)
    d_m: float = fld(5.0, "mechanical drag (N)", lo=0.0, hi=1e6)
    air_density: float = fld(1.2, "air density sigma (kg/m^3)", lo=0.0, hi=100.0)
    frontal_area: float = fld(2.2, "frontal area S (m^2)", lo=0.0, hi=1000.0)
    c_d: float = fld(0.35, "drag coefficient (-)", lo=0.0, hi=10.0)
    f_roll: float = fld(0.02, "rolling-resistance coefficient (-)", lo=0.0, hi=1.0)
    length: float = fld(4.0, "vehicle length L (m)", lo=0.0, lo_open=True, hi=100.0)


@dataclass(frozen=True)
class PlatoonCfg:
    """``[platoon]``: the followers and the road."""

    n_followers: int = fld(5, "number of followers N", lo=1, hi=100000)
    vehicles: list[VehicleCfg] = fld(
        [], "explicit followers; empty = Table 1 rows Veh1..Veh5, repeated cyclically"
    )
    length_m: float = fld(
        4.0, "vehicle length L for Table 1 vehicles (m)", lo=0.0, lo_open=True, hi=100.0
    )
    standstill_gap_m: float = fld(7.0, "desired bumper-to-bumper gap d_0 (m)", lo=0.0, hi=1000.0)
    grade_deg: float = fld(30.0, "constant road grade rho (deg)", lo=-45.0, hi=45.0)
    grade_profile: list[list[float]] = fld(
        [], "piecewise-linear grade [[position_m, grade_deg], ...]; overrides grade_deg"
    )
    initial_position_error_m: list[float] = fld(
        [], "initial spacing error per follower (m); empty = formation"
    )
    initial_velocity_error_mps: list[float] = fld(
        [], "initial velocity error per follower (m/s); empty = leader speed"
    )


@dataclass(frozen=True)
class LeaderCfg:
    """``[leader]``: the command generator (SPEC 2)."""

    profile: str = fld(
        "accel-cruise-brake",
        "driving profile",
        choices=("accel-cruise-brake", "sinusoidal", "emergency-braking", "constant", "piecewise"),
    )
    initial_speed_mps: float = fld(20.0, "leader speed at t = 0 (m/s)", lo=0.0, hi=100.0)
    tau_s: float = fld(0.1, "leader drivetrain constant tau_0 (s)", lo=1e-3, hi=10.0)
    tau_a_s: float = fld(0.05, "reference-tracking lag tau_a (s)", lo=1e-3, hi=10.0)
    accel_mps2: float = fld(1.0, "accel-cruise-brake: acceleration (m/s^2)", lo=0.0, hi=20.0,
                            when=("profile", ("accel-cruise-brake",)))  # fmt: skip
    decel_mps2: float = fld(2.0, "braking profiles: deceleration (m/s^2)", lo=0.0, hi=20.0,
                            when=("profile", ("accel-cruise-brake", "emergency-braking")))  # fmt: skip
    ramp_s: float = fld(1.0, "raised-cosine edge of acceleration steps (s)", lo=0.0, hi=60.0,
                        when=("profile", ("accel-cruise-brake", "emergency-braking",
                                          "piecewise")))  # fmt: skip
    amplitude_mps2: float = fld(1.0, "sinusoidal: amplitude (m/s^2)", lo=0.0, hi=20.0,
                                when=("profile", ("sinusoidal",)))  # fmt: skip
    period_s: float = fld(10.0, "sinusoidal: period (s)", lo=0.0, lo_open=True, hi=1e4,
                          when=("profile", ("sinusoidal",)))  # fmt: skip
    start_s: float = fld(2.0, "sinusoidal: start (s)", lo=0.0, when=("profile", ("sinusoidal",)))
    brake_time_s: float = fld(10.0, "emergency-braking: brake onset (s)", lo=0.0,
                              when=("profile", ("emergency-braking",)))  # fmt: skip
    segments: list[list[float]] = fld([], "piecewise: [[t_start_s, t_end_s, accel_mps2], ...] "
                                      "(at least one; they may not overlap)",
                                      when=("profile", ("piecewise",)))  # fmt: skip


@dataclass(frozen=True)
class TopologyCfg:
    """``[topology]``: the communication graph (SPEC 3)."""

    kind: str = fld("LPF", "graph", choices=("LPF", "PF", "BD", "BDL", "TPF", "TPLF", "explicit"))
    matrix: list[list[float]] = fld([], "explicit: (N+1)x(N+1) adjacency, leader first",
                                    when=("kind", ("explicit",)))  # fmt: skip


@dataclass(frozen=True)
class DisturbanceCfg:
    """``[disturbance]``: bounded seeded ``w_i(t)`` (m/s^3)."""

    enabled: bool = fld(True, "apply the disturbance")
    amplitude: float = fld(0.2, "sinusoid amplitude (m/s^3)", lo=0.0, hi=1e4)
    frequency_hz: float = fld(0.5, "sinusoid frequency (Hz)", lo=0.0, hi=1e3)
    noise: float = fld(0.1, "bound of the band-limited noise (m/s^3)", lo=0.0, hi=1e4)
    components: int = fld(8, "sinusoids making up the noise", lo=0, hi=1000)
    band_hz: list[float] = fld([0.2, 5.0], "noise frequency band [low, high] (Hz)")


@dataclass(frozen=True)
class ControllerCfg:
    """``[controller]``: which law and its gains; unset gains come from ``preset``."""

    kind: str = fld("nvsc", "control law", choices=("nvsc", "zim", "linear"))
    preset: str = fld("default", "gain preset", choices=("default", "paper-table2"))
    psi: float | None = fld(None, "ARE weight psi_i", lo=0.0, lo_open=True)
    k_u: list[float] | None = fld(None, "diag K_u (m/s^3)")
    k_o: list[float] | None = fld(None, "diag K_o")
    k_c: list[float] | None = fld(None, "diag K_C (paper: > 1)")
    varrho: float | None = fld(None, "Ebar shape varrho (paper: > 1)", lo=0.0, lo_open=True)
    k_eta: float | None = fld(None, "K_eta of the adaptive law", lo=0.0, lo_open=True)
    eps: list[float] | None = fld(None, "diag eps of G = (B B^T + eps)^-1")
    boundary_layer: float | None = fld(None, "phi in tanh(P E / phi)", lo=0.0, lo_open=True)
    neurons: int | None = fld(None, "neurons m per state component", lo=1, hi=10000)
    activation: str | None = fld(None, "activation layout", choices=("spread", "literal"))
    centres_range: list[list[float]] | None = fld(
        None, "[[lo, hi]] x 3 of the neuron centres (m, m/s, m/s^2)"
    )
    estimator: bool | None = fld(None, "neural estimator on")
    observer: bool | None = fld(None, "disturbance observer on")
    variable_structure: bool | None = fld(None, "tanh switching terms on")
    freeze_on_attack: bool | None = fld(None, "freeze eta and uhat while attacked")
    observer_injection: str | None = fld(
        None, "B^T G uhat (regularised) or B^T uhat (paper)", choices=("regularised", "paper")
    )
    observer_substeps: int | None = fld(None, "observer Euler sub-steps per period", lo=1, hi=10000)
    leakage: float | None = fld(None, "sigma-modification of the adaptive law (1/s)", lo=0.0)
    stale_rule: bool | None = fld(
        None, "stale-measurement rule: predict a stale own state open loop and freeze the "
        "adaptation; dead-reckon stale neighbours, then leave them out",
    )  # fmt: skip
    stale_state_periods: int | None = fld(
        None, "a measurement older than this many control periods is stale", lo=1, hi=100000
    )
    neighbour_timeout_s: float | None = fld(
        None, "a stale neighbour is dead-reckoned this long, then left out (s)", lo=0.0, hi=1e4
    )
    period_scaling: bool | None = fld(
        None, "scale K_eta with the control period beyond design_period_s"
    )
    design_period_s: float | None = fld(
        None, "control period the gains were tuned at (s)", lo=0.0, lo_open=True, hi=10.0
    )
    stale_return_s: float | None = fld(
        None, "blend time constant from the predicted to the fresh own state (s)", lo=0.0, hi=60.0
    )


@dataclass(frozen=True)
class FallbackCfgT:
    """``[plant.fallback]``: the on-board constant-time-gap ACC of ``timeout_action =
    "fallback"`` and its range sensor (beyond the paper; plants/actuation.py)."""

    time_gap_s: float = fld(
        _FB.time_gap_s, "time gap h of the desired gap d_0 + h v (s)", lo=0.0, hi=10.0
    )
    k_gap: float = fld(_FB.k_gap, "gain on the gap error (1/s^2)", lo=0.0, hi=100.0)
    k_rate: float = fld(_FB.k_rate, "gain on the closing speed (1/s)", lo=0.0, hi=100.0)
    k_accel: float = fld(
        _FB.k_accel, "feed-forward gain on the predecessor's acceleration estimated from the radar (-)",
        lo=0.0, hi=10.0,
    )  # fmt: skip
    accel_min_mps2: float = fld(
        _FB.accel_min_mps2, "lowest desired acceleration (m/s^2)", lo=-100.0, hi=0.0
    )
    accel_max_mps2: float = fld(
        _FB.accel_max_mps2, "highest desired acceleration (m/s^2)", lo=0.0, hi=100.0
    )
    handback_s: float = fld(
        _FB.handback_s,
        "time constant of the bumpless switch to and from the fallback (s)",
        lo=0.0,
        hi=60.0,
    )
    estimator_s: float = fld(
        _FB.estimator_s, "time constant of the on-board estimate of the resistance input (s)",
        lo=0.0, lo_open=True, hi=60.0,
    )  # fmt: skip
    response_s: float = fld(
        _FB.response_s,
        "time constant at which the acceleration follows the ACC's (lag compensation; 0: none) (s)",
        lo=0.0, hi=60.0,
    )  # fmt: skip
    radar_range_m: float = fld(_RADAR.range_m, "radar: largest gap with a target (m)", lo=0.0, lo_open=True,
                               hi=1e4)  # fmt: skip
    radar_gap_noise_m: float = fld(
        _RADAR.gap_noise_m, "radar: gap noise, standard deviation (m)", lo=0.0, hi=100.0
    )
    radar_rate_noise_mps: float = fld(
        _RADAR.rate_noise_mps,
        "radar: closing-speed noise, standard deviation (m/s)",
        lo=0.0,
        hi=100.0,
    )
    radar_latency_s: float = fld(
        0.02, "radar: age of a measurement, rounded to control periods (s)", lo=0.0, hi=10.0
    )


@dataclass(frozen=True)
class PlantCfg:
    """``[plant]``: deadline monitoring of commands (SPEC 6, Remark 4), the on-board fallback
    and the actuator limits (beyond the paper)."""

    timeout_action: str = fld(
        "hold", "on timeout: hold the last input, zero it, substitute a value, or drive on the "
        "on-board ACC ([plant.fallback])",
        choices=ACTIONS,
    )  # fmt: skip
    substitute_value_mps2: float = fld(0.0, "input applied on timeout when substituting (m/s^2)")
    deadline_periods: int = fld(3, "deadline, in control periods", lo=1, hi=100000)
    accel_limits_mps2: list[float] = fld(
        [], "[min, max] of the applied input (m/s^2), clipped at the plant; empty = none"
    )
    jerk_limit_mps3: float = fld(
        0.0, "largest rate of change of the applied input (m/s^3); 0 = none", lo=0.0, hi=1e6
    )
    no_reverse: bool = fld(
        False, "a stopped vehicle stays stopped unless its drive overcomes the resistance"
    )
    fallback: FallbackCfgT = fld(FallbackCfgT(), "the fallback ACC")


_PERIODIC = ("schedule", ("periodic-random-duty",))
_RANDOM = ("schedule", ("random",))
_DRAWN = ("schedule", ("periodic-random-duty", "random"))


@dataclass(frozen=True)
class DosLinkCfg:
    """``[[dos.links]]``: the schedule of one attacked link."""

    vehicle: int = fld(
        1, "follower whose link is attacked (1-based); 0: the leader's broadcast (its state "
        "and reference frames to every controller; link = state)", lo=0,
    )  # fmt: skip
    link: str = fld(
        "command",
        "which frames are blocked: command (controller to plant i) or state (plant i's state "
        "and status frames, or the leader's broadcast, to every controller)",
        choices=("command", "state"),
    )
    schedule: str = fld(
        "periodic-random-duty", "schedule type",
        choices=("windows", "periodic-random-duty", "random"),
    )  # fmt: skip
    windows: list[list[float]] = fld([], "windows: [[start_s, end_s], ...] (at least one)",
                                     when=("schedule", ("windows",)))  # fmt: skip
    period_s: float = fld(2.0, "periodic: period (s)", lo=0.0, lo_open=True, when=_PERIODIC)
    duty_min: float = fld(0.05, "periodic: smallest duty cycle", lo=0.0, hi=1.0, when=_PERIODIC)
    duty_max: float = fld(0.6, "periodic: largest duty cycle", lo=0.0, hi=1.0, when=_PERIODIC)
    start_s: float = fld(2.0, "periodic, random: first possible attack (s)", lo=0.0,
                         when=_DRAWN)  # fmt: skip
    end_s: float = fld(1e9, "periodic, random: no attack from this time on (s)", lo=0.0,
                       when=_DRAWN)  # fmt: skip
    receiver: int = fld(
        0, "state links: the controller that does not hear them (1-based), on a bus over a "
        "channel of its own (bus.layout = per-vehicle); 0 = every controller", lo=0,
    )  # fmt: skip
    mean_off_s: float = fld(2.0, "random: mean off time (s)", lo=0.0, lo_open=True, when=_RANDOM)
    off_min_s: float = fld(0.0, "random: shortest off time (s)", lo=0.0, when=_RANDOM)
    on_min_s: float = fld(0.1, "random: shortest attack (s)", lo=0.0, when=_RANDOM)
    on_max_s: float = fld(1.2, "random: longest attack (s)", lo=0.0, when=_RANDOM)


FAULT_MODES = ("delay", "duplicate", "reorder", "corrupt", "replay", "forge", "flood")


def _mode(mode: str) -> tuple[str, tuple[str, ...]]:
    return ("mode", (mode,))


@dataclass(frozen=True)
class FaultCfg(DosLinkCfg):
    """``[[faults]]``: a fault or attack other than dropping, applied by the bus proxy to one
    vehicle's command frames, or to its state and status frames (``link = "state"``), inside
    the windows of its schedule (bus runs; the simulation models of them the commands a
    ``delay`` puts past the plant's wait, as lost, and the state pairs a ``delay`` makes
    late)."""

    # (A follower's frames only: the leader's broadcast can be jammed, in dos.links, not
    # faulted.)
    vehicle: int = fld(1, "follower whose frames the fault acts on (1-based)", lo=1)
    link: str = fld(
        "command",
        "which frames: command (controller to plant i) or state (plant i's state and status "
        "frames to every controller)",
        choices=("command", "state"),
    )
    mode: str = fld("corrupt", "what the proxy does to each frame in a window",
                    choices=FAULT_MODES)  # fmt: skip
    delay_s: float = fld(0.005, "delay: fixed delay (s)", lo=0.0, hi=10.0, when=_mode("delay"))
    jitter_s: float = fld(0.0, "delay: uniform extra delay up to this (s)", lo=0.0, hi=10.0,
                          when=_mode("delay"))  # fmt: skip
    copies: int = fld(2, "duplicate: copies forwarded", lo=2, hi=100, when=_mode("duplicate"))
    bit_flips: int = fld(1, "corrupt: bits flipped per frame", lo=1, hi=64, when=_mode("corrupt"))
    replay_age_s: float = fld(0.5, "replay: age of the re-sent frame (s)", lo=0.0, hi=600.0,
                              when=_mode("replay"))  # fmt: skip
    forge: str = fld("counter", "forge: a valid CRC with a wrong counter, a CRC for another "
                     "vehicle's data ID, or a frame valid for E2E (CRC, counter, sequence) sent "
                     "ahead of the genuine one, which only the MAC can reject",
                     choices=("counter", "data_id", "valid"), when=_mode("forge"))  # fmt: skip
    flood_frames: int = fld(20, "flood: junk frames (id 0x001) sent per forwarded frame",
                            lo=1, hi=1000, when=_mode("flood"))  # fmt: skip

    @property
    def simulated(self) -> bool:
        """Whether ``nvsc simulate`` models it: a delay (the commands it puts past the
        plant's wait are lost; the controllers use the state pairs it holds when they come,
        :func:`nvsc.runtime.faults.state_pairs_used`); the rest act on a bus only."""
        return self.mode == "delay"


KILL_ROLES = ("leader", "plant", "controller", "proxy", "logger")


@dataclass(frozen=True)
class KillCfg:
    """``[[kills]]``: a process fault: the supervisor kills one node with SIGKILL (bus runs
    with separate processes only)."""

    node: str = fld("controller-1", "node to kill: leader, plant-I, controller-I, proxy, logger")
    at_s: float = fld(10.0, "run time of the kill (s)", lo=0.0)
    between_s: list[float] = fld(
        [], "[earliest_s, latest_s]: a random time in it (seeded) instead of at_s"
    )


@dataclass(frozen=True)
class E2eCfg:
    """``[e2e]``: the receivers' E2E state machine (AUTOSAR E2E_SM) and the MACs.

    Every command receiver (a plant) and every state receiver (a controller, per source)
    keeps the statuses of its last ``window_size`` checks (one per frame, or "no new data"
    for a period without one). A frame is used only if its own check passes and the machine
    is VALID after it. A state moves on when the window holds at most ``max_error_*`` errors
    (CRC, length, wrong sequence, MAC) and at least ``min_ok_*`` good frames.
    """

    window_size: int = fld(3, "statuses the state machine remembers", lo=1, hi=64)
    min_ok_init: int = fld(1, "INIT -> VALID: good frames needed", lo=1, hi=64)
    max_error_init: int = fld(0, "INIT -> VALID: errors allowed (more: INVALID)", lo=0, hi=64)
    min_ok_valid: int = fld(1, "stay VALID: good frames needed", lo=1, hi=64)
    max_error_valid: int = fld(1, "stay VALID: errors allowed", lo=0, hi=64)
    min_ok_invalid: int = fld(1, "INVALID -> VALID: good frames needed", lo=1, hi=64)
    max_error_invalid: int = fld(0, "INVALID -> VALID: errors allowed", lo=0, hi=64)
    mac: bool = fld(
        False, "authenticate every frame that steers the loop: commands (16-bit MAC), state "
        "pairs (48-bit, in a third frame), hellos and the start (docs/security.md)",
    )  # fmt: skip
    mac_key_file: str = fld(
        "",
        "file holding the run key (>= 16 bytes, mode 0600; never logged), from which each "
        "link's key is derived; relative to the scenario",
    )


@dataclass(frozen=True)
class DosCfg:
    """``[dos]``: attacked links and the constants of Assumptions 1-2 and Lemma 1."""

    links: list[DosLinkCfg] = fld([], "attacked links")
    n0: float = fld(1.0, "Assumption 1: n_0", lo=0.0)
    tau_d_s: float = fld(1.0, "Assumption 1: tau_D (s)", lo=0.0, lo_open=True)
    T: float = fld(2.0, "Assumption 2: T (>= 1)", lo=1.0)
    kappa_s: float = fld(0.0, "Assumption 2 offset kappa (s); 0 is the paper's form", lo=0.0)
    gamma1: float = fld(1.0, "Lemma 1: gamma_1i", lo=0.0, lo_open=True)


#: ``bus.layout`` values (docs/runtime.md "Layouts").
BUS_LAYOUTS = ("auto", "per-vehicle", "shared")


@dataclass(frozen=True)
class BusCfg:
    """``[bus]``: the bus run's timing within a control period and the simulation's model of it.

    In a period starting at ``t_k`` the leader and plants send their states at ``t_k``; a
    controller waits for the frames of tick ``k`` until ``t_k + sensor_wait`` (then uses the
    last ones it has); a plant waits for command ``k`` until ``t_k + command_wait`` (a later
    one counts as lost) and then integrates ``[t_k, t_k+1)`` with what its deadline monitor
    gives. Both fractions are of the control period.
    """

    sensor_wait: float = fld(
        0.7,
        "controller's wait for tick-k frames (fraction of period; 0.7 left 2 of 20 000 "
        "controller ticks stale in make run, 0.5 left 489; docs/performance.md)",
        lo=0.0,
        lo_open=True,
        hi=1.0,
    )
    command_wait: float = fld(
        0.9, "plant's wait for command k (fraction of period)", lo=0.0, lo_open=True, hi=1.0
    )
    quantise: bool = fld(
        False,
        "simulation only: round states, f_0 and commands to the DBC's resolution, as a bus run",
    )
    max_miss_rate: float = fld(
        0.001,
        "bus runs: a share of deadline misses not caused by the attack above this, or any "
        "skipped controller tick, means real time was not held (exit 3)",
        lo=0.0, hi=1.0,
    )  # fmt: skip
    max_delta_counter: int = fld(
        0, "E2E MaxDeltaCounter; 0 = min(plant.deadline_periods, 14)", lo=0, hi=14
    )
    flush_interval_s: float = fld(
        0.1, "node journals are flushed at least this often: the most a killed node loses (s)",
        lo=0.0, lo_open=True, hi=10.0,
    )  # fmt: skip
    layout: str = fld(
        "auto", "bus runs: per-vehicle channels (a vehicle's command and state broadcast on "
        "channels of its own, so a channel's load does not grow with the platoon), one shared "
        "channel per side of the DoS proxy (every frame on it; CAN: <= 32 followers), or auto: "
        "per-vehicle on CAN, shared on zenoh (whose per-key subscriptions already give a node "
        "only its frames)",
        choices=BUS_LAYOUTS,
    )  # fmt: skip
    dbc: str = fld(
        "", "CAN only: a DBC that moves nvsc's frames to other identifiers (same layouts; "
        "relative to the scenario file); empty = transport/nvsc.dbc's",
    )  # fmt: skip


@dataclass(frozen=True)
class MetricsCfg:
    """``[metrics]``: the evaluation window of SPEC 10 and the bounds of a healthy run."""

    window_s: list[float] = fld([], "[start_s, end_s]; empty = second half of the run")
    diverged_accel_mps2: float = fld(
        100.0, "a run diverged when |a| of a vehicle exceeds this (m/s^2)", lo=0.0, lo_open=True
    )
    diverged_input_mps2: float = fld(
        1000.0, "a run diverged when an applied |u| exceeds this (m/s^2)", lo=0.0, lo_open=True
    )


@dataclass(frozen=True)
class Scenario:
    """A whole, validated scenario."""

    scenario: ScenarioMeta = fld(ScenarioMeta(), "identity")
    timing: TimingCfg = fld(TimingCfg(), "timing")
    platoon: PlatoonCfg = fld(PlatoonCfg(), "platoon")
    leader: LeaderCfg = fld(LeaderCfg(), "leader")
    topology: TopologyCfg = fld(TopologyCfg(), "topology")
    disturbance: DisturbanceCfg = fld(DisturbanceCfg(), "disturbance")
    controller: ControllerCfg = fld(ControllerCfg(), "controller")
    plant: PlantCfg = fld(PlantCfg(), "plant")
    dos: DosCfg = fld(DosCfg(), "dos")
    faults: list[FaultCfg] = fld([], "faults and attacks other than drops (bus runs)")
    kills: list[KillCfg] = fld([], "process faults: nodes killed during a bus run")
    e2e: E2eCfg = fld(E2eCfg(), "e2e")
    bus: BusCfg = fld(BusCfg(), "bus")
    metrics: MetricsCfg = fld(MetricsCfg(), "metrics")


# ---------------------------------------------------------------------------------------
# Validation


Sources = dict[str, str]  # dotted key -> where its value came from


def source_of(sources: Sources, key: str, default: str) -> str:
    """Where ``key`` came from: its own override, an enclosing one, or one inside it."""
    parts = key.split(".")
    for n in range(len(parts), 0, -1):
        k = ".".join(parts[:n])
        if k in sources:
            return sources[k]
    for k, src in sources.items():
        if k.startswith(key + "."):
            return src
    return default


def build(cls: type, data: Any, sources: Sources, prefix: str = "", default_src: str = "") -> Any:
    """Validate ``data`` (a dict) into an instance of the dataclass ``cls``."""
    src = source_of(sources, prefix, default_src) if prefix else default_src
    if not isinstance(data, dict):
        raise ConfigError(src, prefix, f"expected a table, got {_tname(data)}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            key = f"{prefix}.{k}" if prefix else k
            near = ", ".join(sorted(names))
            raise ConfigError(
                source_of(sources, key, default_src), key, f"unknown key (known: {near})"
            )
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        kwargs[f.name] = _convert(
            hints[f.name], data[f.name], f.metadata, sources, key, default_src
        )
    obj = cls(**kwargs)
    for f in dataclasses.fields(cls):
        when = f.metadata.get("when")
        if when is None or f.name not in kwargs:
            continue
        sibling, values = when
        if getattr(obj, sibling) in values or kwargs[f.name] == _default_of(f):
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        sib = f"{prefix}.{sibling}" if prefix else sibling
        # Blamed on what was overridden: the key, else the sibling that made it unread.
        src_of = source_of(sources, key, "") or source_of(sources, sib, default_src)
        only = ", ".join(repr(v) for v in values)
        raise ConfigError(src_of, key,
                          f"not read with {sibling} = {getattr(obj, sibling)!r} (only with "
                          f"{only}): it would be ignored")  # fmt: skip
    return obj


def _default_of(f: dataclasses.Field[Any]) -> Any:
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


#: No number of a scenario is larger (in SI units): beyond it, products and sums of settings
#: overflow or lose every digit long before a run could mean anything (a car of 1e308 m).
MAX_MAGNITUDE = 1e9


def _tname(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(v), type(v).__name__)  # fmt: skip


def _shown(v: Any) -> str:
    """What was given, for an error: its type, and its value where that is short."""
    if isinstance(v, bool | int | float | str) and len(repr(v)) <= 40:
        return (
            f"{_tname(v)} ({v!r})" if not isinstance(v, bool) else f"{_tname(v)} ({str(v).lower()})"
        )
    return _tname(v)


def _convert(tp: Any, v: Any, meta: Any, sources: Sources, key: str, dsrc: str) -> Any:
    src = source_of(sources, key, dsrc)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if v is None:
            return None
        return _convert(args[0], v, meta, sources, key, dsrc)
    if dataclasses.is_dataclass(tp):
        return build(tp, v, sources, key, dsrc)
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(v, list):
            raise ConfigError(src, key, f"expected an array, got {_tname(v)}")
        return [_convert(item, x, {}, sources, f"{key}.{i}", dsrc) for i, x in enumerate(v)]
    if tp is bool:
        if not isinstance(v, bool):
            raise ConfigError(src, key, f"expected true or false, got {_shown(v)}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(src, key, f"expected an integer, got {_shown(v)}")
        _check_range(float(v), meta, src, key)
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(src, key, f"expected a number, got {_shown(v)}")
        try:
            fv = float(v)
        except OverflowError:  # an integer beyond any float
            fv = math.inf
        if not math.isfinite(fv):
            raise ConfigError(src, key, f"expected a finite number, got {v}")
        if abs(fv) > MAX_MAGNITUDE:
            raise ConfigError(src, key, f"must be within +-{MAX_MAGNITUDE:g} (the largest "
                              f"magnitude of any setting), got {fv:g}")  # fmt: skip
        _check_range(fv, meta, src, key)
        return fv
    if tp is str:
        if not isinstance(v, str):
            raise ConfigError(src, key, f"expected a string, got {_shown(v)}")
        choices = meta.get("choices") if meta else None
        if choices and v not in choices:
            raise ConfigError(src, key, f"must be one of {', '.join(choices)}; got {v!r}")
        return v
    raise TypeError(f"unsupported setting type {tp!r} at {key}")  # a schema bug, not user input


def _check_range(v: float, meta: Any, src: str, key: str) -> None:
    if not meta:
        return
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (v <= lo if meta.get("lo_open") else v < lo):
        op = ">" if meta.get("lo_open") else ">="
        raise ConfigError(src, key, f"must be {op} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ConfigError(src, key, f"must be <= {hi:g}, got {v:g}")


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain TOML-ready data (``None`` values dropped)."""
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in dataclasses.fields(obj):
            val = to_dict(getattr(obj, f.name))
            if val is not None:
                out[f.name] = val
        return out
    if isinstance(obj, list | tuple):
        return [to_dict(x) for x in obj]
    return obj


def iter_fields(cls: type, prefix: str = "") -> typing.Iterator[tuple[str, Any, dict[str, Any]]]:
    """Every leaf setting ``(dotted key, default, metadata)``, for docs and the env map."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            yield from iter_fields(tp, key)
        else:
            yield key, _default_of(f), dict(f.metadata)
