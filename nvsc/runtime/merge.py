"""Merge a bus run's node journals into the core arrays, its metrics and one MCAP log.

The plants' journals give the true states and what was applied, the controllers' the
commands and estimator internals, the proxy's the dropped frames, the logger's the raw
frames of both sides. Where a node died, its arrays stop; the metrics then cover the ticks
every plant logged, and the report says so.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nvsc.errors import FrameError, LogError
from nvsc.mcaplog import Entry, RunLogWriter, write_simulation
from nvsc.metrics import History, compute_metrics, gaps
from nvsc.runtime.clocksync import ClockOffset
from nvsc.runtime.journal import JournalData, raw_frames, read_journal
from nvsc.setup import RunSetup
from nvsc.sim import Divergence, SimResult, divergence
from transport import frames, ids


@dataclass
class Merged:
    """A bus run, merged."""

    result: SimResult
    has_ctrl: NDArray[np.bool_]
    metrics: dict[str, Any]
    bus: dict[str, Any]
    journals: dict[str, JournalData]


def _pct(values: list[float] | NDArray[np.float64], scale: float = 1.0) -> dict[str, Any]:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    return {
        "n": int(a.size),
        "p50": round(float(np.percentile(a, 50)) * scale, 3),
        "p99": round(float(np.percentile(a, 99)) * scale, 3),
        "max": round(float(a.max()) * scale, 3),
    }


#: Reasons a receiver rejects a frame (``ReceiverCounts``), as the bus figures list them.
REASONS = ("crc", "length", "repeated", "wrong_sequence", "mac")


def _rx_counts(c: dict[str, int] | None) -> dict[str, Any]:
    """A state link's receive figures, summed over the controllers that listen to it
    (pairs: one per state and status frame)."""
    if c is None:
        return {}
    return {
        "accepted": c.get("accepted", 0),
        "invalid": c.get("invalid", 0),
        "stale": c.get("stale", 0),
        "sm_rejected": c.get("sm_rejected", 0),
        "late": c.get("late", 0),
        "conflict": c.get("conflict", 0),
        "rate": c.get("rate", 0),
        "implausible": c.get("implausible", 0),
        "unauthenticated": c.get("unauthenticated", 0),
        "quarantined": c.get("quarantined", 0),
        "invalid_by_reason": {r: c.get(r, 0) for r in REASONS},
    }


def can_frame_bits(dlc: int) -> int:
    """Bits of a standard-ID CAN 2.0A data frame with worst-case bit stuffing."""
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def _command_tick(can_id: int, data_hex: str, t_run_ns: int, period_ns: int) -> int:
    """The tick of the command frame ``data_hex`` the proxy handled at run time ``t_run_ns``:
    its sequence number's full value at or before that time's tick."""
    cmd = frames.decode(can_id, bytes.fromhex(data_hex))
    assert isinstance(cmd, frames.Command)
    k_guess = t_run_ns // period_ns
    return k_guess - ((k_guess - cmd.seq) % 65536)


def read_journals(
    paths: dict[str, Path], progress: Callable[[int, int | None], None] | None = None
) -> dict[str, JournalData]:
    """Every journal that exists and holds anything (a node that never started has none);
    ``progress(done, total)`` counts the journals read."""
    out = {}
    for done, (name, p) in enumerate(paths.items()):
        if progress is not None:
            progress(done, len(paths))
        if p.exists() and p.stat().st_size > 0:
            try:
                out[name] = read_journal(p)
            except LogError:
                continue
    return out


@dataclass(frozen=True)
class _Clock:
    """Where a journal's monotonic times are: its host (``""``: the supervisor's) and how
    they map onto the supervisor's Unix clock."""

    host: str
    t0_mono_ns: int
    t0_unix_ns: int
    offset_ns: int  # the host's Unix clock minus the supervisor's

    def on_supervisor_clock(self, mono_ns: NDArray[np.int64]) -> NDArray[np.int64]:
        """Monotonic times of this journal's host as Unix times of the supervisor's (ns).

        A node's run clock starts at its host's Unix time ``t0_unix_ns``, which is the
        supervisor's Unix time ``t0_unix_ns - offset_ns``.
        """
        return mono_ns - self.t0_mono_ns + self.t0_unix_ns - self.offset_ns


def journal_clocks(
    journals: Mapping[str, JournalData], offsets: Mapping[str, ClockOffset] | None = None
) -> dict[str, _Clock]:
    """Each started journal's host and clock mapping. A node is on the host whose router
    its session was connected to (``/start`` ``routers``, matched to the offsets' router
    ids); nodes on the supervisor's host, or on no zenoh session, are on host ``""``."""
    by_zid = {o.router_zid: o for o in (offsets or {}).values() if o.router_zid}
    out = {}
    for name, j in journals.items():
        st = j.get("/start")
        if not st:
            continue
        r = st[0][1]
        hosts = sorted({by_zid[z].host for z in r.get("routers", []) if z in by_zid})
        host = hosts[0] if hosts else ""
        off = offsets[host].offset_ns if host and offsets else 0
        out[name] = _Clock(host, int(r["t0_mono_ns"]), int(r["t0_unix_ns"]), int(off))
    return out


def merge_run(
    setup: RunSetup,
    journals: dict[str, JournalData],
    wall_s: float,
    clock_offsets: Mapping[str, ClockOffset] | None = None,
) -> Merged:
    """Arrays, metrics and bus figures of a run from its journals.

    ``clock_offsets`` (a run over several hosts) put the controller-to-plant latencies of
    commands that crossed hosts on the supervisor's clock: without them such a latency is
    a difference of two hosts' monotonic clocks.
    """
    n, k_all = setup.n, setup.n_ticks
    nan = np.nan
    x = np.full((k_all, n, 3), nan)
    u_cmd = np.full((k_all, n), nan)
    u_app = np.full((k_all, n), nan)
    hold = np.zeros((k_all, n), np.bool_)
    rx = np.zeros((k_all, n), np.bool_)
    rejected = np.zeros((k_all, n), np.bool_)
    rx_mono = np.full((k_all, n), -1, np.int64)
    send_mono = np.full((k_all, n), -1, np.int64)
    # The same instants on the supervisor's Unix clock, and the host of each (for
    # commands that crossed hosts).
    rx_sup = np.zeros((k_all, n), np.int64)
    send_sup = np.zeros((k_all, n), np.int64)
    clocks = journal_clocks(journals, clock_offsets)
    # hosts as small numbers (0: the supervisor's)
    host_no = {h: k for k, h in enumerate(sorted({c.host for c in clocks.values()} | {""}))}
    rx_host = np.zeros((k_all, n), np.int64)
    send_host = np.zeros((k_all, n), np.int64)
    dropped = np.zeros((k_all, n), np.bool_)
    faulted = np.zeros((k_all, n), np.bool_)  # commands a [[faults]] entry altered
    frozen = np.zeros((k_all, n), np.bool_)
    eo = np.full((k_all, n, 3), nan)
    fhat = np.full((k_all, n), nan)
    uhat = np.full((k_all, n, 3), nan)
    u_d = np.full((k_all, n, 3), nan)
    eta = np.full((k_all, n), nan)
    has_ctrl = np.zeros((k_all, n), np.bool_)
    stale_ticks = np.zeros(n, np.int64)
    skipped = np.zeros(n, np.int64)  # ticks a controller skipped, a whole period late
    lateness: dict[str, list[int]] = {}
    counts: dict[str, dict[str, int]] = {}
    state_counts: dict[int, dict[str, int]] = {}  # per source, summed over the controllers
    proxy_counts: dict[str, dict[str, int]] = {"forwarded": {}, "dropped": {}}
    drops: list[dict[str, Any]] = []

    for name, j in journals.items():
        role = j.meta.get("role", "")
        i = int(j.meta.get("index", "0") or 0)
        ticks = j.get("/tick")
        lateness[name] = [r["late_ns"] for _, r in ticks]
        clk = clocks.get(name)
        if role == "plant" and 1 <= i <= n:
            for _, r in ticks:
                k = r["k"]
                if 0 <= k < k_all:
                    x[k, i - 1] = r["x"]
                    u_app[k, i - 1] = r["u_applied"]
                    hold[k, i - 1] = r["hold"]
                    rx[k, i - 1] = r["rx"]
                    rejected[k, i - 1] = r.get("rejected", False)
                    rx_mono[k, i - 1] = r["rx_mono_ns"]
            if clk is not None:
                rx_sup[:, i - 1] = clk.on_supervisor_clock(rx_mono[:, i - 1])
                rx_host[:, i - 1] = host_no[clk.host]
            for _, r in j.get("/counts"):
                counts[f"command/{i}"] = {k: int(v) for k, v in r.items() if k != "sm"}
        elif role == "controller" and 1 <= i <= n:
            for _, r in ticks:
                k = r["k"]
                if 0 <= k < k_all:
                    c = i - 1
                    has_ctrl[k, c] = True
                    u_cmd[k, c] = r["u"]
                    eo[k, c], uhat[k, c], u_d[k, c] = r["eo"], r["uhat"], r["u_d"]
                    fhat[k, c], eta[k, c], frozen[k, c] = r["fhat"], r["eta_norm"], r["frozen"]
                    send_mono[k, c] = r["send_mono_ns"]
                    stale_ticks[c] += bool(r["stale"])
                    if clk is not None:  # a restarted controller's ticks are its own
                        send_sup[k, c] = clk.on_supervisor_clock(np.int64(r["send_mono_ns"]))
                        send_host[k, c] = host_no[clk.host]
            for _, r in j.get("/skip"):
                skipped[i - 1] += int(r["to"]) - int(r["from"])
            for _, r in j.get("/counts"):
                for src, cs in r.get("state", {}).items():
                    tot = state_counts.setdefault(int(src), {})
                    for key, val in cs.items():
                        tot[key] = tot.get(key, 0) + int(val)
        elif role == "proxy":
            for _, r in j.get("/drop"):
                drops.append(r)
                if r["link"] == "command":
                    k = _command_tick(r["id"], r["data"], r["t_run_ns"], setup.period_ns)
                    if 0 <= k < k_all:
                        dropped[k, r["vehicle"] - 1] = True
            for _, r in j.get("/fault"):
                # A command the proxy delayed, corrupted, reordered (...) on purpose: if the
                # plant lacked it, the fault is why, not a late bus.
                try:
                    kind, v = ids.lookup(r["id"])
                except KeyError:
                    continue
                if kind is not ids.COMMAND or not 1 <= v <= n:
                    continue
                try:
                    k = _command_tick(r["id"], r["in"], r["t_run_ns"], setup.period_ns)
                except FrameError:  # not a genuine command (an outsider's frame): no tick
                    continue
                if 0 <= k < k_all:
                    faulted[k, v - 1] = True
            for _, r in j.get("/counts"):
                proxy_counts = r

    # Metrics cover the ticks every plant logged.
    have_x = np.all(np.isfinite(x), axis=(1, 2))
    k_ok = int(np.argmin(have_x)) if not have_x.all() else k_all
    if k_ok < 2:
        raise LogError("the run logged fewer than two complete ticks: no metrics")
    s = dataclasses.replace(setup, n_ticks=k_ok) if k_ok < k_all else setup
    cut = slice(0, k_ok)
    n_sub = setup.n_sub
    x0 = setup.leader.x[::n_sub][:k_all]
    f0 = setup.leader.f0[::n_sub][:k_all]
    # The error channel is the true tracking error of the plants' states.
    e = x - x0[:, None, :] - setup.delta[None]
    u_for_metrics = np.where(np.isfinite(u_cmd), u_cmd, u_app)[cut]
    result = SimResult(
        setup=s, t_ns=setup.tick_ns[cut], x0=x0[cut], f0=f0[cut], x=x[cut],
        u_cmd=u_cmd[cut], u_applied=u_app[cut], hold=hold[cut], dropped=dropped[cut],
        frozen=frozen[cut], e=e[cut], eo=eo[cut], fhat=fhat[cut], uhat=uhat[cut],
        u_d=u_d[cut], eta_norm=eta[cut], f_true=setup.platoon.nonlinearity(x[cut]),
        wall_s=wall_s,
    )  # fmt: skip
    # The bounds of a healthy run, as the simulation checks them (at the ticks here: a plant
    # logs its state at each tick).
    div = None
    g = gaps(setup, x0[:k_ok], x[:k_ok])
    for k in range(k_ok - 1):
        div = divergence(setup, int(setup.tick_ns[k]), x[k + 1], u_app[k], g[k + 1])
        if div is not None:
            break
    # A plant that left its bounds logged the state it reached there and ended its run (and
    # the supervisor the whole run): that state is in no tick record.
    for j in journals.values():
        if j.meta.get("role") != "plant":
            continue
        for _, r in j.get("/event"):
            if r["kind"] == "diverged" and (div is None or r["t_ns"] * 1e-9 < div.t_s):
                div = Divergence(r["t_ns"] * 1e-9, int(j.meta.get("index", "0")),
                                 str(r.get("reason", "left physical bounds")))  # fmt: skip
    metrics = compute_metrics(s, History(result.t_ns, result.x0, result.x, u_for_metrics,
                                         result.hold, diverged=div.as_dict() if div else None),
                              wall_s)  # fmt: skip
    metrics["complete"] = k_ok == k_all
    metrics["ticks_logged"] = k_ok

    # Bus figures.
    # On one host the two monotonic stamps compare as they are; across hosts both go onto
    # the supervisor's clock through the hosts' measured offsets (each within half its
    # exchange's round trip).
    across = rx_host != send_host
    both = (rx_mono > 0) & (send_mono > 0)
    lat = np.where(across, rx_sup - send_sup, rx_mono - send_mono)[both]
    name_of = {k: h for h, k in host_no.items()}
    touched = set(np.unique(rx_host[both & across])) | set(np.unique(send_host[both & across]))
    hosts_across = sorted(name_of[int(k)] for k in touched if int(k) != host_no[""])
    latency_clock = {
        "cross_host_commands": int((both & across).sum()),
        # The bound the offsets put on those latencies (us): a host's offset is within half
        # its exchange's round trip, and a latency between two hosts takes one or two.
        "uncertainty_us": round(sum(clock_offsets[h].rtt_ns / 2 for h in hosts_across) / 1e3, 3)
        if clock_offsets
        else 0.0,
        "hosts": {nm: c.host for nm, c in sorted(clocks.items()) if c.host},
    }
    # A miss: the controller sent command k, the proxy let it through unaltered, the plant
    # lacked it. Not a miss: a tick at which the link's frames came and were refused (an
    # attack on the frames, not a late bus), or whose command a fault altered.
    miss = has_ctrl & ~dropped & ~faulted & ~rx & ~rejected
    miss[k_ok:] = False
    links: dict[str, Any] = {}
    fwd = {int(k): v for k, v in proxy_counts.get("forwarded", {}).items()}
    drp = {int(k): v for k, v in proxy_counts.get("dropped", {}).items()}
    for v in range(1, n + 1):
        cid = ids.COMMAND.can_id(v)
        c = counts.get(f"command/{v}", {})
        links[f"command/{v}"] = {
            "sent": int(has_ctrl[:, v - 1].sum()),
            "forwarded": fwd.get(cid, 0),
            "dropped": drp.get(cid, 0),
            "accepted": c.get("accepted", 0),
            "invalid": c.get("invalid", 0),
            "stale": c.get("stale", 0),
            "sm_rejected": c.get("sm_rejected", 0),
            "conflict": c.get("conflict", 0),
            "rate": c.get("rate", 0),
            "quarantined": c.get("quarantined", 0),
            "invalid_by_reason": {r: c.get(r, 0) for r in REASONS},
        }
        # A pair is two frames, three with its authenticator (e2e.mac).
        per_pair = 3 if setup.scenario.e2e.mac else 2
        sids = [k.can_id(v) for k in (ids.VEHICLE_STATE, ids.PLANT_STATUS, ids.VEHICLE_AUTH)]
        links[f"state/{v}"] = {
            "sent": per_pair * int(np.isfinite(x[:, v - 1, 0]).sum()),
            "forwarded": sum(fwd.get(c, 0) for c in sids),
            "dropped": sum(drp.get(c, 0) for c in sids),
            **_rx_counts(state_counts.get(v)),
        }
    # V2V links attacked towards one controller (state/V@R): a copy of each frame of V's
    # broadcast the proxy forwarded, less those it dropped on that link.
    for key, val in proxy_counts.get("dropped_for", {}).items():
        r, _, cid = key.partition(":")
        v = ids.lookup(int(cid))[1]
        fwd_v = links.get(f"state/{v}", {}).get("forwarded", 0)
        lk = links.setdefault(f"state/{v}@{r}", {"sent": fwd_v, "forwarded": fwd_v, "dropped": 0})
        lk["dropped"] += int(val)
        lk["forwarded"] -= int(val)
    lead = journals.get("leader")
    lids = [k.can_id() for k in (ids.LEADER_STATE, ids.LEADER_REF, ids.LEADER_AUTH)]
    links["leader"] = {
        "sent": per_pair * len(lead.get("/tick")) if lead else 0,
        "forwarded": sum(fwd.get(c, 0) for c in lids),
        "dropped": sum(drp.get(c, 0) for c in lids),
        **_rx_counts(state_counts.get(0)),
    }
    # Security alerts (docs/security.md): what each receiver raised, by kind and link.
    alerts = sorted(
        (r for jd in journals.values() for _, r in jd.get("/alert")),
        key=lambda r: (r["t_ns"], r["receiver"], r["link"]),
    )  # fmt: skip
    by_kind: dict[str, int] = {}
    by_link: dict[str, int] = {}
    for r in alerts:
        by_kind[r["kind"]] = by_kind.get(r["kind"], 0) + int(r["n"])
        by_link[r["link"]] = by_link.get(r["link"], 0) + int(r["n"])
    raw = journals.get("logger")
    load: dict[str, Any] = {}
    if raw is not None:
        dur_s = setup.n_ticks * setup.period_ns / 1e9
        # A CAN segment's load is its channel's: per side the total, the number of channels
        # and the busiest one (bus.layout per-vehicle: it does not grow with the platoon).
        per: dict[str, dict[str, list[int]]] = {"ctrl": {}, "plant": {}}
        for _, r in raw_frames(raw):
            side = r["side"]
            if side in per:
                c = per[side].setdefault(r.get("channel", side), [0, 0])
                c[0] += 1
                c[1] += can_frame_bits(len(r["data"]) // 2)
        for side, chans in per.items():
            frames_n = sum(c[0] for c in chans.values())
            bits = sum(c[1] for c in chans.values())
            top = max(chans.items(), key=lambda kv: (kv[1][1], kv[0]), default=(side, [0, 0]))
            load[side] = {
                "frames": frames_n,
                "bits_per_s": round(bits / dur_s, 1),
                "share_of_500kbit": round(bits / dur_s / 500_000, 4),
                "channels": max(1, len(chans)),
                "busiest": {"channel": top[0], "frames": top[1][0],
                            "share_of_500kbit": round(top[1][1] / dur_s / 500_000, 4)},
                # Every channel's share: a per-vehicle run's segment by segment.
                "per_channel": {c: round(v[1] / dur_s / 500_000, 4)
                                for c, v in sorted(chans.items())},
            }  # fmt: skip
    bus: dict[str, Any] = {
        "links": links,
        "latency_us": _pct(lat, 1e-3),
        "latency_clock": latency_clock,
        "deadline_misses": {
            "count": int(miss.sum()),
            "rate": round(float(miss.sum() / max(1, has_ctrl[:k_ok].sum())), 6),
            "per_vehicle": {str(v + 1): int(miss[:, v].sum()) for v in range(n)},
            # Ticks whose frames came but were refused (not counted as misses).
            "refused_ticks": int((has_ctrl & ~dropped & ~rx & rejected)[:k_ok].sum()),
            # Ticks whose command a [[faults]] entry altered and the plant lacked (not misses).
            "faulted_ticks": int((has_ctrl & ~dropped & faulted & ~rx & ~rejected)[:k_ok].sum()),
        },
        "stale_controller_ticks": {str(v + 1): int(stale_ticks[v]) for v in range(n)},
        "skipped_controller_ticks": {str(v + 1): int(skipped[v]) for v in range(n)},
        "lateness_us": {name: _pct(v, 1e-3) for name, v in sorted(lateness.items())},
        "detection_latency_s": {
            str(d["vehicle"]): d["detection_latency_s"]
            for d in metrics["dos"]
            if d["link"] == "command"
        },
        "frames_dropped": len(drops),
        "security": {
            "alerts": sum(by_kind.values()),
            "by_kind": dict(sorted(by_kind.items())),
            "by_link": dict(sorted(by_link.items())),
            "first": alerts[0] if alerts else None,
        },
        "faults": dict(proxy_counts.get("faults", {})),
        "cpu_s": {
            name: round(float(jd.get("/end")[0][1].get("cpu_run_s", 0.0)), 3)
            for name, jd in sorted(journals.items())
            if jd.get("/end")
        },
        "bus_load": load,
        # Frames a node's full receive buffer dropped (zenoh endpoints; 0 on CAN).
        "rx_overruns": {
            name: int(jd.get("/end")[0][1].get("rx_overruns", 0))
            for name, jd in sorted(journals.items())
            if jd.get("/end")
        },
        # What each node received that was no CAN frame at all (foreign datagrams or keys).
        "rx_malformed": {
            name: int(jd.get("/end")[0][1].get("rx_malformed", 0))
            for name, jd in sorted(journals.items())
            if jd.get("/end")
        },
    }
    bus["real_time"] = real_time(bus, setup.scenario.bus.max_miss_rate)
    return Merged(result, has_ctrl[cut], metrics, bus, journals)


def real_time(bus: dict[str, Any], max_miss_rate: float) -> dict[str, Any]:
    """Whether a run held real time, from its bus figures.

    It did not when the deadline misses not caused by the attack exceed ``max_miss_rate`` (a
    share of the commands) or a controller skipped ticks (woke a whole period late): its
    figures are then those of an overloaded machine, not of the platoon.

    Returns
    -------
    dict
        ``held`` (bool), ``miss_rate``, ``max_miss_rate``, ``skipped_ticks`` and ``why`` (one
        line, ``None`` when held).
    """
    rate = float(bus["deadline_misses"]["rate"])
    skipped = int(sum(bus.get("skipped_controller_ticks", {}).values()))
    why = []
    if rate > max_miss_rate:
        why.append(f"deadline misses {100 * rate:.3f} % of the commands the proxy let through "
                   f"(bus.max_miss_rate {100 * max_miss_rate:g} %)")  # fmt: skip
    if skipped:
        why.append(f"{skipped} controller ticks skipped (woke a whole period late)")
    return {"held": not why, "miss_rate": rate, "max_miss_rate": max_miss_rate,
            "skipped_ticks": skipped, "why": "; ".join(why) or None}  # fmt: skip


def _raw_stream(cid: int, logger: JournalData, t0_ns: int, speed: float) -> Iterator[Entry]:
    """The logger's frames at their run times: in time order as raw_frames gives them, so a
    generator, not a sorted copy."""
    for t, r in raw_frames(logger):
        run_ns = round((t - t0_ns) * speed)
        if run_ns >= 0:
            yield run_ns, cid, {**r, "t_mono_ns": int(t)}


def write_run_log(path: Path, merged: Merged, scenario_toml: str, meta: dict[str, str]) -> Path:
    """The run's MCAP log: the core channels plus raw frames, drops, node timing, bus figures."""
    j = merged.journals
    t0: dict[str, int] = {}
    speed: dict[str, float] = {}
    for name, jd in j.items():
        st = jd.get("/start")
        if st:
            t0[name] = int(st[0][1]["t0_mono_ns"])
            speed[name] = float(st[0][1]["speed"])

    def extra(w: RunLogWriter) -> list[Iterable[Entry]]:
        streams: list[Iterable[Entry]] = []
        logger = j.get("logger")
        if logger is not None and "logger" in t0:
            streams.append(_raw_stream(w.channel("/bus/raw", "nvsc.RawFrame"), logger,
                                       t0["logger"], speed["logger"]))  # fmt: skip
        proxy = j.get("proxy")
        if proxy is not None:
            cid = w.channel("/dos/drops", "nvsc.Drop")
            streams.append(sorted(((max(0, int(r["t_run_ns"])), cid, r)
                                   for _, r in proxy.get("/drop")), key=lambda e: e[0]))  # fmt: skip
        al = w.channel("/security/alerts", "nvsc.SecurityAlert")
        alerts = sorted((r for jd in j.values() for _, r in jd.get("/alert")),
                        key=lambda r: (r["t_ns"], r["receiver"], r["link"]))  # fmt: skip
        streams.append([(max(0, int(r["t_ns"])), al, r) for r in alerts])
        ev = w.channel("/plant/events", "nvsc.PlantEvent")
        events = sorted(
            ((r["t_ns"], int(jd.meta.get("index", "0")), r)
             for jd in j.values() if jd.meta.get("role") == "plant"
             for _, r in jd.get("/event")),
            key=lambda e: (e[0], e[1]),
        )  # fmt: skip
        streams.append([(int(t), ev, {"vehicle": v, "k": r["k"], "kind": r["kind"], "t_ns": int(t)})
                        for t, v, r in events])  # fmt: skip
        period = merged.result.setup.period_ns
        for name, jd in sorted(j.items()):
            ticks = jd.get("/tick")
            if not ticks:
                continue
            cid = w.channel(f"/node/{name}/timing", "nvsc.NodeTiming")
            streams.append(sorted(((r["k"] * period, cid, {
                "k": r["k"], "late_ns": int(r["late_ns"]), "busy_ns": int(r.get("busy_ns", 0)),
            }) for _, r in ticks), key=lambda e: e[0]))  # fmt: skip
        w.metadata("plant_events", {"json": json.dumps([e[2] | {"vehicle": e[1]} for e in events])})
        return streams

    rt = merged.bus.get("real_time")
    if rt is not None:
        meta = {**meta, "real_time": "held" if rt["held"] else f"not held: {rt['why']}"}
    return write_simulation(
        path, merged.result, merged.metrics, scenario_toml, source="run", extra=extra,
        has_ctrl=merged.has_ctrl, meta=meta, summaries=[("/run/bus", "nvsc.BusMetrics", merged.bus)],
    )  # fmt: skip
