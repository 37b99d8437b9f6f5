"""A bounded soak run of the bus runtime: paper-dos for minutes with random faults on every
follower's links, sampling every node's memory and file descriptors once a second.

    nvsc campaign soak --minutes 10 --transport can

The run goes at speed 0.5 (``--speed``): at speed 1 two cores are saturated and the
misses, not the runtime, dominate.

After the run it fits linear trends (after a warm-up) of each node's RSS and open file
descriptors and of the deadline misses per minute, and judges each "no growth" or not. It
prints a markdown section ``## Soak``; ``--json PATH`` writes every figure and series.
:func:`soak` and :func:`to_markdown` are the entry points (``nvsc campaign soak``, the
reliability campaign).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from nvsc.errors import ConfigError
from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.merge import Merged
from nvsc.runtime.supervisor import Supervisor
from nvsc.setup import RunSetup, build_setup
from scenarios import dump_toml, load_scenario
from scenarios.schema import Scenario
from transport import ids

BASE = "paper-dos"
#: Every fault mode with a moderate parameter set: a test of the runtime, not of the control law.
MODES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("delay", {"delay_s": 0.004, "jitter_s": 0.003}),
    ("duplicate", {"copies": 2}),
    ("reorder", {}),
    ("corrupt", {"bit_flips": 1}),
    ("replay", {"replay_age_s": 0.5}),
    ("forge", {"forge": "counter"}),
    ("flood", {"flood_frames": 5}),
)
#: Random on/off schedule of every fault: off 3 s on average, on 0.1-0.5 s.
SCHEDULE: dict[str, Any] = {
    "schedule": "random",
    "mean_off_s": 3.0,
    "on_min_s": 0.1,
    "on_max_s": 0.5,
    "start_s": 2.0,
}
#: State-link faults are kept short: the control law diverges when a vehicle's state is
#: lost for 0.1-0.5 s every few seconds (the simulation of paper-dos with such a state-link
#: DoS on one vehicle collides within 13 s). Even these short ones are not harmless: a
#: controller whose own state is stale keeps adapting against it (docs/design.md), and the
#: 10-minute soaks collide.
STATE_SCHEDULE: dict[str, Any] = SCHEDULE | {"on_min_s": 0.02, "on_max_s": 0.08}
#: Bounds of the verdicts: growth over the fitted span below these is "no growth".
RSS_BOUND_KIB = 2048.0
MISS_BOUND_PER_MIN = 1.0
#: Run time per wall time by transport. At speed 1 on two cores the machine is saturated
#: (udp_multicast: 8 % of commands missed with these faults, a collision within 100 s; zenoh
#: through one router: about half, docs/runtime.md), which would make the soak a test of the
#: control law; the reliability campaign (nvsc/campaigns/faults.py) runs udp_multicast at 0.5 too.
DEFAULT_SPEED = {"can": 0.5, "zenoh": 0.5}
#: The misses-per-minute series has bins of at most this (s) and at least MIN_BINS bins.
BIN_MAX_S = 10.0
MIN_BINS = 12
#: Warm-up excluded from the fits: this share of the run, at most WARMUP_MAX_S.
WARMUP_SHARE = 0.1
WARMUP_MAX_S = 30.0
#: Ticks around each attack or fault window (before, after) whose misses are not counted:
#: a command is judged by the proxy at its receive time, and delayed or held-back frames
#: land in the next period.
GUARD_TICKS = (1, 2)


# -- the scenario -------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def _inline(d: dict[str, Any]) -> str:
    return "{" + ", ".join(f"{k}={_toml_value(v)}" for k, v in d.items()) + "}"


def fault_entries(n: int, link: str = "command", offset: int = 0) -> list[dict[str, Any]]:
    """``[[faults]]`` entries: every follower at least once and every mode at least once.

    Parameters
    ----------
    n
        Number of followers.
    link
        ``command`` or ``state``.
    offset
        First vehicle (0-based) and mode index, so that two sets pair them differently.

    Returns
    -------
    list of dict
        ``max(n, len(MODES))`` entries with the schedule :data:`SCHEDULE` (command) or
        :data:`STATE_SCHEDULE` (state); entry ``j`` is mode ``(j + offset) mod 7`` on
        vehicle ``(j + 1 + offset) mod n + 1`` (with offset 0, vehicle 1, already under
        the paper's DoS, is the last to get a second fault).
    """
    sched = STATE_SCHEDULE if link == "state" else SCHEDULE
    out = []
    for j in range(max(n, len(MODES))):
        mode, params = MODES[(j + offset) % len(MODES)]
        out.append({"mode": mode, "vehicle": (j + 1 + offset) % n + 1, "link": link,
                    **sched, **params})  # fmt: skip
    return out


def soak_sets(minutes: float, faults: Sequence[dict[str, Any]]) -> list[str]:
    """``--set`` overrides of the soak scenario.

    Parameters
    ----------
    minutes
        Run time (min).
    faults
        ``[[faults]]`` entries (see :func:`fault_entries`).
    """
    dur = minutes * 60.0
    return [
        f"scenario.duration_s={dur!r}",
        f"metrics.window_s=[{dur / 2!r}, {dur!r}]",
        "faults=[" + ", ".join(_inline(f) for f in faults) + "]",
    ]


@dataclass
class SoakScenario:
    """The resolved soak scenario and what of it the loader accepted."""

    scenario: Scenario
    setup: RunSetup
    faults: list[dict[str, Any]]
    state_faults: bool
    state_refused: str = ""


def build_soak_scenario(minutes: float, seed: int = 0, state_faults: bool = True) -> SoakScenario:
    """paper-dos for ``minutes`` with random faults on every command link and, where the
    loader accepts them, on every state link.

    Parameters
    ----------
    minutes
        Run time (min).
    seed
        Seed of every random stream (disturbance, DoS and fault schedules, fault draws).
    state_faults
        Try faults on the state links too.

    Returns
    -------
    SoakScenario
        With ``state_faults`` false (and the loader's message in ``state_refused``) if
        faults on state links were refused.
    """
    n = load_scenario(BASE, [], seed, env={}).platoon.n_followers
    cmd = fault_entries(n, "command")
    state = fault_entries(n, "state", offset=3) if state_faults else []
    if not state:
        sc = load_scenario(BASE, soak_sets(minutes, cmd), seed, env={})
        return SoakScenario(sc, build_setup(sc), cmd, False, "not asked for")
    try:
        sc = load_scenario(BASE, soak_sets(minutes, cmd + state), seed, env={})
        setup = build_setup(sc)
        return SoakScenario(sc, setup, cmd + state, True)
    except ConfigError as exc:
        # Only the refusal of a state link is expected (the loader may not know them yet).
        i = _fault_index(exc.key)
        if i is None or i < len(cmd) or not (exc.key.endswith(".link") or "link" in exc.message):
            raise
        refused = str(exc)
    sc = load_scenario(BASE, soak_sets(minutes, cmd), seed, env={})
    return SoakScenario(sc, build_setup(sc), cmd, False, refused)


def _fault_index(key: str) -> int | None:
    parts = key.split(".")
    if len(parts) >= 2 and parts[0] == "faults" and parts[1].isdigit():
        return int(parts[1])
    return None


# -- sampling -----------------------------------------------------------------------------


CLK_TCK = os.sysconf("SC_CLK_TCK")


def proc_sample(pid: int) -> tuple[int, int, int] | None:
    """RSS (KiB), open file descriptors and CPU time (clock ticks, user + system) of
    process ``pid``; ``None`` if it is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as f:
            rss = next((int(line.split()[1]) for line in f if line.startswith("VmRSS:")), 0)
        fds = len(os.listdir(f"/proc/{pid}/fd"))
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            # Fields after the command name, which may hold spaces: state is 3, utime and
            # stime are 14 and 15.
            rest = f.read().rsplit(")", 1)[1].split()
        cpu = int(rest[11]) + int(rest[12])
    except (FileNotFoundError, ProcessLookupError, PermissionError, IndexError, ValueError):
        return None
    # An exiting process (a zombie, or one whose file table is already freed: a node ending
    # its last tick as the sample is taken) is gone; its zero descriptors are not a sample.
    if rest[0] in ("Z", "X") or fds == 0:
        return None
    return rss, fds, cpu


def host_busy_ticks() -> int:
    """CPU time every core of the host spent not idle since boot (clock ticks)."""
    with open("/proc/stat", encoding="ascii") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return sum(v[:8]) - v[3] - v[4]  # minus idle and iowait; guest time is in user already


@dataclass
class Sampler:
    """The supervisor's ``progress`` callback: samples every node at most once per
    ``period_s`` of wall time, from run time 0 until the scenario's end.

    Attributes
    ----------
    t_s
        Run time of each sample (s).
    rss_kib, fds
        Per node (and ``supervisor``): one value per sample, ``nan`` where the process
        was not running.
    host_cores, run_cores
        CPU in use on the host and by the sampled processes since the previous sample
        (cores: CPU seconds per wall second); ``nan`` at the first sample.
    """

    end_s: float
    period_s: float = 1.0
    children: Callable[[], list[Any]] = list
    t_s: list[float] = field(default_factory=list)
    rss_kib: dict[str, list[float]] = field(default_factory=dict)
    fds: dict[str, list[float]] = field(default_factory=dict)
    host_cores: list[float] = field(default_factory=list)
    run_cores: list[float] = field(default_factory=list)
    _next: float = 0.0
    _last: tuple[float, int, dict[int, int]] | None = None

    def __call__(self, run_s: float) -> None:
        now = time.monotonic()
        if not 0.0 < run_s < self.end_s or now < self._next:
            return
        self._next = now + self.period_s
        procs = [(c.name, c.proc.pid) for c in self.children() if c.proc is not None]
        procs.append(("supervisor", os.getpid()))
        k = len(self.t_s)
        self.t_s.append(run_s)
        cpu: dict[int, int] = {}
        for name, pid in procs:
            s = proc_sample(pid)
            if s is not None:
                cpu[pid] = s[2]
            for store, v in ((self.rss_kib, s[0] if s else math.nan),
                             (self.fds, s[1] if s else math.nan)):  # fmt: skip
                store.setdefault(name, [math.nan] * k).append(float(v))
        for store in (self.rss_kib, self.fds):
            for series in store.values():
                series.extend([math.nan] * (k + 1 - len(series)))
        busy = host_busy_ticks()
        if self._last is None:
            self.host_cores.append(math.nan)
            self.run_cores.append(math.nan)
        else:
            t_prev, busy_prev, cpu_prev = self._last
            scale = CLK_TCK * (now - t_prev)
            used = sum(c - cpu_prev[p] for p, c in cpu.items() if p in cpu_prev)
            self.host_cores.append((busy - busy_prev) / scale)
            self.run_cores.append(used / scale)
        self._last = (now, busy, cpu)

    def cpu_summary(self) -> dict[str, Any]:
        """Mean and largest host and run CPU use (cores), and the rest ("foreign": other
        processes on the host), over the samples."""
        host = np.asarray(self.host_cores, np.float64)
        run = np.asarray(self.run_cores, np.float64)
        foreign = np.clip(host - run, 0.0, None)
        out: dict[str, Any] = {"cores": os.cpu_count()}
        for key, a in (("host", host), ("run", run), ("foreign", foreign)):
            fin = a[np.isfinite(a)]
            out[key] = {"mean": float(fin.mean()) if fin.size else None,
                        "max": float(fin.max()) if fin.size else None}  # fmt: skip
        return out


# -- analysis -----------------------------------------------------------------------------


def fit_trend(t_min: NDArray[np.float64], y: NDArray[np.float64]) -> dict[str, Any]:
    """Least-squares line through ``(t_min, y)``, ignoring ``nan``.

    Parameters
    ----------
    t_min
        Times (min).
    y
        Values (any unit ``U``).

    Returns
    -------
    dict
        ``slope`` (U/min), ``stderr`` and ``ci95`` ([low, high], U/min) of the slope,
        ``growth`` (slope times the fitted span, U), ``n`` samples, ``span_min``; slope
        figures are ``None`` with fewer than three samples.
    """
    ok = np.isfinite(y) & np.isfinite(t_min)
    t, v = t_min[ok], y[ok]
    out: dict[str, Any] = {"n": int(t.size), "span_min": float(np.ptp(t)) if t.size else 0.0,
                           "slope": None, "stderr": None, "ci95": None, "growth": None}  # fmt: skip
    if t.size < 3 or np.ptp(t) == 0:
        return out
    if np.ptp(v) == 0:  # linregress gives a nan error for a constant series
        return out | {"slope": 0.0, "stderr": 0.0, "ci95": [0.0, 0.0], "growth": 0.0}
    r = stats.linregress(t, v)
    q = float(stats.t.ppf(0.975, t.size - 2))
    se = float(r.stderr)
    out.update(slope=float(r.slope), stderr=se,
               ci95=[float(r.slope) - q * se, float(r.slope) + q * se],
               growth=float(r.slope) * out["span_min"])  # fmt: skip
    return out


def _no_growth(fit: dict[str, Any], bound: float) -> str:
    if fit["slope"] is None:
        return "too few samples"
    lo, hi = fit["ci95"]
    return "no growth" if lo <= 0.0 <= hi or fit["growth"] < bound else "grows"


def node_trends(sampler: Sampler, warmup_s: float) -> dict[str, dict[str, Any]]:
    """RSS and file-descriptor trends of every sampled process after ``warmup_s``.

    Returns
    -------
    dict
        Per process: ``rss_kib`` and ``fds`` each with ``start``/``end``/``max`` (the
        first and last finite samples after the warm-up), the :func:`fit_trend` figures
        (KiB/min, fds/min), the slope over the second half alone (``late_slope``) and a
        ``verdict``: RSS "no growth" when the slope's 95 % CI
        holds 0 or its growth is under :data:`RSS_BOUND_KIB`; fds "no growth" only when
        exactly constant ("varies" when not constant but without a trend).
    """
    t = np.asarray(sampler.t_s)
    keep = t >= warmup_s
    t_min = t[keep] / 60.0
    out: dict[str, dict[str, Any]] = {}
    for name in sampler.rss_kib:
        entry: dict[str, Any] = {}
        for key, store in (("rss_kib", sampler.rss_kib), ("fds", sampler.fds)):
            y = np.asarray(store[name], np.float64)[keep]
            fin = y[np.isfinite(y)]
            fit = fit_trend(t_min, y)
            summary = {"start": float(fin[0]) if fin.size else None,
                       "end": float(fin[-1]) if fin.size else None,
                       "max": float(fin.max()) if fin.size else None, **fit}  # fmt: skip
            if key == "rss_kib":
                summary["verdict"] = _no_growth(fit, RSS_BOUND_KIB)
            elif fin.size and fin.min() == fin.max():
                summary["verdict"] = "no growth"
            else:
                v = _no_growth(fit, 0.0)
                summary["verdict"] = "varies" if v == "no growth" else v
            summary["samples_missing"] = int(y.size - fin.size)
            # Tells growth that levels off (a bounded buffer filling) from growth that lasts.
            late = t_min >= (t_min[0] + t_min[-1]) / 2 if t_min.size else t_min.astype(bool)
            summary["late_slope"] = fit_trend(t_min[late], y[late])["slope"]
            entry[key] = summary
        out[name] = entry
    return out


def plant_rx(merged: Merged) -> NDArray[np.bool_]:
    """Whether plant i had command k in time, from its journal, shape ``(ticks, N)``."""
    k_ok, n = merged.has_ctrl.shape
    rx = np.zeros((k_ok, n), np.bool_)
    for j in merged.journals.values():
        if j.meta.get("role") != "plant":
            continue
        i = int(j.meta.get("index", "0") or 0)
        for _, r in j.get("/tick"):
            if 0 <= r["k"] < k_ok and 1 <= i <= n:
                rx[r["k"], i - 1] = bool(r["rx"])
    return rx


def windowed_ticks(setup: RunSetup, k_ok: int) -> NDArray[np.bool_]:
    """Ticks inside (or within :data:`GUARD_TICKS` of) any attack or fault window on any
    link of vehicle i, shape ``(k_ok, N)``."""
    t = setup.tick_ns[:k_ok]
    before, after = (g * setup.period_ns for g in GUARD_TICKS)
    out = np.zeros((k_ok, setup.n), np.bool_)
    for vehicle, sch in [(lk.vehicle, lk.schedule) for lk in setup.links] + [
        (fl.vehicle, fl.schedule) for fl in setup.faults
    ]:
        for a, b in np.asarray(sch.windows_ns, np.int64).reshape(-1, 2):
            out[:, vehicle - 1] |= (t >= a - before) & (t < b + after)
    return out


def miss_trend(merged: Merged, setup: RunSetup, warmup_s: float, bin_s: float) -> dict[str, Any]:
    """Deadline misses outside attack and fault windows, per minute, and their trend.

    A miss is the bus figures' (``nvsc.runtime.merge``): the controller sent command k,
    the proxy did not drop it, and plant i did not have it in time; here only at ticks
    outside every attack and fault window of vehicle i (:func:`windowed_ticks`).

    Parameters
    ----------
    merged
        The merged run.
    setup
        Its setup.
    warmup_s
        Bins starting before this run time (s) are left out of the fit.
    bin_s
        Bin length (s); the rate of a bin is its misses over ``bin_s / 60`` (misses/min).

    Returns
    -------
    dict
        Totals, per-vehicle counts, the rate per bin and per full minute, its summary and
        the :func:`fit_trend` figures (misses/min per min) with a ``verdict``.
    """
    has = merged.has_ctrl
    k_ok = has.shape[0]
    miss_all = has & ~merged.result.dropped & ~plant_rx(merged)
    clean = ~windowed_ticks(setup, k_ok)
    miss = miss_all & clean
    period_s = setup.period_ns / 1e9
    per_bin = max(1, round(bin_s / period_s))
    n_bins = k_ok // per_bin
    counts = miss[: n_bins * per_bin].reshape(n_bins, per_bin, miss.shape[1]).sum(axis=(1, 2))
    rate = counts / (per_bin * period_s / 60.0)
    centre_s = (np.arange(n_bins) + 0.5) * per_bin * period_s
    start_s = np.arange(n_bins) * per_bin * period_s
    per_min = max(1, round(60.0 / period_s))
    n_min = k_ok // per_min
    minute = miss[: n_min * per_min].reshape(n_min, per_min, miss.shape[1]).sum(axis=(1, 2))
    fit = fit_trend(centre_s[start_s >= warmup_s] / 60.0, rate[start_s >= warmup_s])
    return {
        "count_all": int(miss_all.sum()),
        "count": int(miss.sum()),
        "eligible_commands": int((has & clean).sum()),
        "rate": float(miss.sum() / max(1, (has & clean).sum())),
        "per_vehicle": {str(v + 1): int(miss[:, v].sum()) for v in range(miss.shape[1])},
        "bin_s": per_bin * period_s,
        "per_min_bins": [float(r) for r in rate],
        "per_full_minute": [int(c) for c in minute],
        "summary_per_min": {
            "mean": float(rate.mean()) if n_bins else None,
            "median": float(np.median(rate)) if n_bins else None,
            "max": float(rate.max()) if n_bins else None,
        },
        **fit,
        "verdict": _no_growth(fit, MISS_BOUND_PER_MIN),
    }


def faults_applied(merged: Merged) -> dict[str, int]:
    """Frames the proxy altered, by link (``command``, ``state``), from its journal."""
    out = {"command": 0, "state": 0}
    proxy = merged.journals.get("proxy")
    for _, r in proxy.get("/fault") if proxy is not None else ():
        try:
            kind, _ = ids.lookup(int(r["id"]))
        except KeyError:
            continue
        out["command" if kind is ids.COMMAND else "state"] += 1
    return out


# -- the run ------------------------------------------------------------------------------


def soak(
    minutes: float = 10.0,
    transport: str = "can",
    seed: int = 0,
    *,
    state_faults: bool = True,
    speed: float | None = None,
    sample_period_s: float = 1.0,
    bin_s: float | None = None,
    workdir: Path | None = None,
    log_path: Path | None = None,
    progress: Callable[[int, int | None], None] | None = None,
) -> dict[str, Any]:
    """Run the soak scenario once and judge its trends (``progress(done, total)``: whole
    seconds of run time).

    Parameters
    ----------
    minutes
        Run time (min).
    transport
        ``can`` (python-can udp_multicast, one process per node) or ``zenoh``.
    seed
        Seed of the scenario's random streams.
    state_faults
        Add faults on the state links (where the loader accepts them).
    speed
        Run time per wall time; default :data:`DEFAULT_SPEED` of the transport.
    sample_period_s
        Wall time between two samples of the nodes (s).
    bin_s
        Bin of the misses-per-minute series (s of run time); default the run over
        :data:`MIN_BINS`, at most :data:`BIN_MAX_S`.
    workdir
        Where the journals go (kept); a temporary directory by default.
    log_path
        Write the merged run's MCAP log there.

    Returns
    -------
    dict
        ``config``, ``completed``, ``dead``, ``wall_s``, ``nodes`` (see
        :func:`node_trends`), ``cpu_cores`` (:meth:`Sampler.cpu_summary`), ``misses``
        (:func:`miss_trend`), ``vehicles`` (min gap per vehicle, m), ``collided``,
        ``collisions``, ``faults_applied``, ``bus`` figures, ``samples`` (the raw
        series) and an overall ``verdict`` ("pass" or "fail").
    """
    ss = build_soak_scenario(minutes, seed, state_faults)
    setup = ss.setup
    speed = DEFAULT_SPEED[transport] if speed is None else speed
    end_s = setup.n_ticks * setup.period_ns / 1e9
    warmup_s = min(WARMUP_SHARE * end_s, WARMUP_MAX_S)
    bin_s = min(BIN_MAX_S, end_s / MIN_BINS) if bin_s is None else bin_s
    bus = BusSpec.local(transport, "udp_multicast")
    # Nodes end after their last tick, a period before the end; a sample taken as one exits
    # would see it half gone (no descriptors), so sampling stops half a second before that.
    sampler = Sampler(end_s - setup.period_ns / 1e9 - 0.5, sample_period_s)
    with tempfile.TemporaryDirectory(prefix="nvsc-soak-") as tmp:

        def seen(run_s: float) -> None:
            sampler(run_s)
            if progress is not None:
                progress(int(min(max(run_s, 0.0), end_s)), int(end_s))

        sup = Supervisor(setup, dump_toml(ss.scenario), bus, speed=speed,
                         workdir=workdir or Path(tmp), progress=seen)  # fmt: skip
        sampler.children = lambda: sup.children
        out = sup.run(log_path)
    report: dict[str, Any] = {
        "config": {
            "scenario": BASE, "minutes": minutes, "transport": transport,
            "interface": "udp_multicast" if transport == "can" else "", "seed": seed,
            "speed": speed, "warmup_s": warmup_s, "faults": ss.faults,
            "state_faults": ss.state_faults, "state_faults_refused": ss.state_refused,
            "bounds": {"rss_kib": RSS_BOUND_KIB, "misses_per_min": MISS_BOUND_PER_MIN,
                       "fds": "exactly constant"},
            "guard_ticks": list(GUARD_TICKS),
        },
        "wall_s": round(out.wall_s, 1),
        "interrupted": out.interrupted,
        "dead": [{"name": d.name, "returncode": d.returncode, "stderr": d.stderr_tail}
                 for d in out.dead],
        "nodes": node_trends(sampler, warmup_s),
        "cpu_cores": sampler.cpu_summary(),
        "samples": {"t_s": sampler.t_s, "rss_kib": sampler.rss_kib, "fds": sampler.fds,
                    "host_cores": sampler.host_cores, "run_cores": sampler.run_cores},
    }  # fmt: skip
    m = out.merged
    report["completed"] = bool(m is not None and m.metrics["complete"] and not out.interrupted)
    # A run that left physical bounds is stopped there (docs/safety.md): on an overloaded
    # machine that is the platoon's outcome of the misses, and the report says so.
    report["stopped_by"] = vars(out.stopped_by) if out.stopped_by is not None else None
    report["diverged"] = m.metrics["diverged"] if m is not None else None
    report["real_time"] = m.bus["real_time"] if m is not None else None
    if m is not None:
        report["misses"] = miss_trend(m, setup, warmup_s, bin_s)
        report["vehicles"] = {v: {"min_gap_m": g} for v, g in m.metrics["min_gap_m"].items()}
        report["collided"] = m.metrics["collided"]
        report["collisions"] = m.metrics["collisions"]
        report["ticks_logged"] = m.metrics["ticks_logged"]
        report["faults_applied"] = faults_applied(m)
        report["bus"] = {k: m.bus.get(k) for k in ("latency_us", "deadline_misses", "faults",
                                                   "stale_controller_ticks", "frames_dropped",
                                                   "rx_overruns")}  # fmt: skip
    nodes_ok = all(e["rss_kib"]["verdict"] == "no growth" and e["fds"]["verdict"] == "no growth"
                   for name, e in report["nodes"].items() if name != "supervisor")  # fmt: skip
    misses_ok = m is not None and report["misses"]["verdict"] != "grows"
    ok = report["completed"] and not out.dead and nodes_ok and misses_ok
    report["verdict"] = "pass" if ok else "fail"
    return report


# -- the report ---------------------------------------------------------------------------


def _num(v: float | None, fmt: str = ".1f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def _slope(fit: dict[str, Any], fmt: str = ".1f") -> str:
    if fit["slope"] is None:
        return "-"
    lo, hi = fit["ci95"]
    return f"{fit['slope']:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def to_markdown(r: dict[str, Any], heading: str | None = None) -> str:
    """A :func:`soak` report in markdown.

    Parameters
    ----------
    r
        The report.
    heading
        First line; default a ``###`` heading naming the transport, for a document with
        one ``## Soak`` section holding several runs (the command line prints ``## Soak``).
    """
    c = r["config"]
    tname = "CAN udp_multicast" if c["transport"] == "can" else c["transport"]
    modes = sorted({f["mode"] for f in c["faults"]})
    scheds = []
    for link in ("command", "state"):
        fs = [f for f in c["faults"] if f["link"] == link]
        if fs:
            f = fs[0]
            scheds.append(f"{len(fs)} on {link} links (off {f['mean_off_s']:g} s on average, "
                          f"on {f['on_min_s']:g}-{f['on_max_s']:g} s)")  # fmt: skip
    lines = [
        heading or f"### {tname}, {c['minutes']:g} min, speed {c['speed']:g}",
        "",
        f"{c['scenario']} for {c['minutes']:g} min over {tname} (separate processes, speed "
        f"{c['speed']:g}, seed {c['seed']}): the paper's DoS on vehicle 1's command link and "
        f"random faults, {' and '.join(scheds)}, modes {', '.join(modes)}. Wall time "
        f"{r['wall_s']:.0f} s; warm-up "
        f"{c['warmup_s']:g} s left out of the fits; slopes per minute of run time, with their 95 % "
        "CI.",
        "",
        f"- completed: {'yes' if r['completed'] else 'NO'}; dead nodes: "
        f"{', '.join(d['name'] for d in r['dead']) or 'none'}; verdict (memory, files, "
        f"misses): **{r['verdict']}**; collision: "
        + ("-" if "collided" not in r else "**YES**" if r["collided"] else "no"),
    ]
    if not c["state_faults"]:
        lines.append(f"- no state-link faults: {c['state_faults_refused']}")
    if "faults_applied" in r:
        fa = r["faults_applied"]
        note = ""
        if c["state_faults"] and not fa["state"]:
            note = " (the state-link entries were accepted but altered no state frame)"
        lines.append(f"- frames altered by the proxy: {fa['command']} commands, "
                     f"{fa['state']} state/status frames{note}")  # fmt: skip
    cpu = r["cpu_cores"]
    lines.append(
        f"- CPU (cores of {cpu['cores']}): host mean {_num(cpu['host']['mean'], '.2f')} max "
        f"{_num(cpu['host']['max'], '.2f')}; this run mean {_num(cpu['run']['mean'], '.2f')}; "
        f"other processes mean {_num(cpu['foreign']['mean'], '.2f')} max "
        f"{_num(cpu['foreign']['max'], '.2f')}"
    )
    lines += [
        "",
        "| node | RSS start (MiB) | RSS end (MiB) | RSS slope (KiB/min) | 2nd half (KiB/min) "
        "| fitted growth (MiB) | RSS | fds start | fds end | fds slope (1/min) | fds |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, e in r["nodes"].items():
        rs, fd = e["rss_kib"], e["fds"]
        mib = [None if v is None else v / 1024 for v in (rs["start"], rs["end"])]
        lines.append(
            f"| {name} | {_num(mib[0], '.2f')} | {_num(mib[1], '.2f')} | {_slope(rs)} | "
            f"{_num(rs['late_slope'])} | "
            f"{_num(None if rs['growth'] is None else rs['growth'] / 1024, '.2f')} | "
            f"{rs['verdict']} | {_num(fd['start'], '.0f')} | {_num(fd['end'], '.0f')} | "
            f"{_slope(fd, '.2f')} | {fd['verdict']} |"
        )
    lines += ["", f"Verdicts: RSS \"no growth\" when the CI holds 0 or the fitted growth over the run "
              f"is under {RSS_BOUND_KIB / 1024:g} MiB; fds only when exactly constant after the "
              "warm-up. The supervisor row (the zenoh router runs in it) is not judged."]  # fmt: skip
    if "misses" in r:
        ms = r["misses"]
        s = ms["summary_per_min"]
        lines += [
            "",
            f"Deadline misses outside attack and fault windows (±{c['guard_ticks']} ticks): "
            f"{ms['count']} of {ms['eligible_commands']} commands ({100 * ms['rate']:.3f} %); "
            f"all misses (the bus figures' count, windows included): {ms['count_all']}. "
            f"Per minute in {ms['bin_s']:g} s bins: mean {_num(s['mean'])}, median "
            f"{_num(s['median'])}, max {_num(s['max'])}; per full minute "
            f"{ms['per_full_minute']}; slope {_slope(ms, '.2f')} misses/min per min: "
            f"**{ms['verdict']}** (bound {MISS_BOUND_PER_MIN:g} miss/min over the run).",
            "",
            "| vehicle | min gap (m) | misses outside windows |",
            "| --- | --- | --- |",
        ]
        for v, e in r["vehicles"].items():
            lines.append(f"| {v} | {e['min_gap_m']:.3f} | {ms['per_vehicle'].get(v, 0)} |")
        lat = r["bus"]["latency_us"]
        lines += [
            "",
            f"Collision: {'YES ' + str(r['collisions']) if r['collided'] else 'no'}. Command "
            f"latency p50 {_num(lat['p50'], '.0f')} us, p99 {_num(lat['p99'], '.0f')} us, max "
            f"{_num(lat['max'], '.0f')} us.",
        ]
        over = {n: k for n, k in (r["bus"].get("rx_overruns") or {}).items() if k}
        lines.append("")
        lines.append("Receive-buffer overruns (frames a node's full buffer dropped): "
                     + (", ".join(f"{n} {k}" for n, k in over.items()) if over else "none")
                     + ".")  # fmt: skip
    return "\n".join(lines) + "\n"
