"""The reliability campaign, which writes docs/reliability.md: every fault type on command
and state links over CAN (udp_multicast) and zenoh, the message authentication, process
faults, and the soak runs.

    nvsc campaign faults [--seconds 6] [--soak-minutes 10] [--only faults|kills|soak]

Every number in the report is measured in the run that writes it. The checks of what was
applied while a link was invalid (:func:`applied_while_invalid_command`,
:func:`applied_while_invalid_state`) are the fault tests' too.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.journal import JournalData
from nvsc.runtime.supervisor import RunOutcome, Supervisor
from nvsc.setup import RunSetup, build_setup
from scenarios import dump_toml, load_scenario
from transport import quant

VEHICLE = 2
WINDOW = (2.0, 4.0)
KILL_AT_S = 3.0
#: (label, fault spec or "dos", needs the MAC)
COMMAND_FAULTS: list[tuple[str, str, bool]] = [
    ("drop (DoS)", "dos", False),
    ("delay 5 ms + jitter 5 ms", '{mode="delay", delay_s=0.005, jitter_s=0.005}', False),
    ("duplicate x2", '{mode="duplicate", copies=2}', False),
    ("reorder", '{mode="reorder"}', False),
    ("corrupt 1 bit", '{mode="corrupt", bit_flips=1}', False),
    ("corrupt 8 bits", '{mode="corrupt", bit_flips=8}', False),
    ("replay 0.5 s old", '{mode="replay", replay_age_s=0.5}', False),
    ("forged counter", '{mode="forge", forge="counter"}', False),
    ("forged data ID", '{mode="forge", forge="data_id"}', False),
    ("forged, valid for E2E (MAC on)", '{mode="forge", forge="valid"}', True),
    ("flood 20 frames each", '{mode="flood", flood_frames=20}', False),
    ("flood 60 frames each (over 100 % of 500 kbit/s)", '{mode="flood", flood_frames=60}', False),
]  # fmt: skip
STATE_FAULTS: list[tuple[str, str, bool]] = [
    (label, spec, mac) for label, spec, mac in COMMAND_FAULTS
    if "valid for E2E" not in label and "60 frames" not in label
]  # fmt: skip
TRANSPORTS = [("CAN udp_multicast", "can", "udp_multicast", 0.5),
              ("zenoh", "zenoh", "", 0.25)]  # fmt: skip
KILLS = [("controller-2", False), ("controller-2", True), ("plant-3", False),
         ("proxy", False), ("logger", False), ("leader", False)]  # fmt: skip


WHY = """Why state-link faults no longer collide: a fault that denies the controllers a vehicle's state
for the whole window (a drop; corruption of every pair, each failing its CRC; a forgery that
fails the CRC or the alive counter every period, as on zenoh, where state and status travel
under separate keys and the forged frames interleave with the genuine ones, keeping the link
INVALID) leaves its own controller and its follower's without fresh data for 2 s. Before the
stale-measurement rule they computed with a state up to 2 s old and collided (min gaps of
-676 to -696 m on 2026-12-13); with it the own state is predicted with the adaptation frozen
and the stale neighbour dead-reckoned, then left out (docs/safety.md). Late pairs are no such
denial: a delayed pair that is still the newest is used (counted `late`). Nothing invalid is
used in any run."""


def sets_for(spec: str, link: str, seconds: float, key_file: str | None) -> list[str]:
    base = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]"]
    where = (f'vehicle={VEHICLE}, link="{link}", schedule="windows", '
             f"windows=[[{WINDOW[0]},{WINDOW[1]}]]")  # fmt: skip
    if spec == "dos":
        return [*base, f"dos.links=[{{{where}}}]"]
    out = [*base, "dos.links=[]", f"faults=[{spec[:-1]}, {where}}}]"]
    if key_file is not None:
        out += ["e2e.mac=true", f'e2e.mac_key_file="{key_file}"']
    return out


def controller_ticks(journals: dict[str, JournalData], v: int) -> dict[int, dict[str, Any]]:
    """Controller ``v``'s ticks, over its journal and those of its restarts."""
    out = {}
    for jd in journals.values():
        if jd.meta.get("role") == "controller" and jd.meta.get("index") == str(v):
            out |= {r["k"]: r for _, r in jd.get("/tick")}
    return out


def applied_while_invalid_command(journals: dict[str, JournalData], v: int) -> int:
    """Ticks where plant ``v`` applied a command other than the one its controller sent for it."""
    sent = {k: r["u"] for k, r in controller_ticks(journals, v).items()}
    bad = 0
    for _, r in journals[f"plant-{v}"].get("/tick"):
        if r["rx"]:
            want = sent.get(r["k"])
            if want is None or abs(r["u_rx"] - float(quant.command(np.array([want]))[0])) > 0.006:
                bad += 1
    return bad


def applied_while_invalid_state(journals: dict[str, JournalData], setup: RunSetup) -> int:
    """Controller ticks that used a state (any source) other than the one the source sent for
    the tick it was taken as."""
    sent: dict[int, dict[int, np.ndarray]] = {0: {}}
    lead = setup.leader.x[:: setup.n_sub]
    for jd in journals.values():
        if jd.meta.get("role") == "plant":
            i = int(jd.meta["index"])
            sent[i] = {r["k"]: quant.state(np.array(r["x"])) for _, r in jd.get("/tick")}
    bad = 0
    for jd in journals.values():
        if jd.meta.get("role") != "controller":
            continue
        for _, r in jd.get("/tick"):
            for j, tick, *x in r["heard"]:
                if tick < 0:
                    continue  # the scenario's initial state, before anything was heard
                want = quant.state(lead[tick]) if j == 0 else sent.get(j, {}).get(tick)
                if want is not None and not np.allclose(x, want, rtol=0, atol=1e-9):
                    bad += 1
    return bad


def run(transport: str, iface: str, speed: float, sets: list[str],
        restart: bool = False, placement: str = "auto") -> tuple[RunOutcome, RunSetup]:  # fmt: skip
    """One bus run of paper-dos with ``sets``; the run's placement is ``out.bus``'s
    supervisor's (``auto`` resolved)."""
    sc = load_scenario("paper-dos", sets, env={})
    setup = build_setup(sc)
    bus = BusSpec.local(transport, iface or "udp_multicast")
    with tempfile.TemporaryDirectory() as d:
        sup = Supervisor(setup, dump_toml(sc), bus, speed=speed, threads=iface == "virtual",
                         workdir=Path(d), restart=restart, placement=placement)  # fmt: skip
        out = sup.run()
    assert out.merged is not None, out.dead
    return out, setup


def fault_row(out: RunOutcome, setup: RunSetup, link: str) -> dict[str, Any]:
    assert out.merged is not None
    m, b = out.merged.metrics, out.merged.bus
    lk = b["links"][f"{link}/{VEHICLE}"]
    injected = sum(b["faults"].values()) if b["faults"] else lk["dropped"]
    j = out.merged.journals
    bad = (applied_while_invalid_command(j, VEHICLE) if link == "command"
           else applied_while_invalid_state(j, setup))  # fmt: skip
    refused = ("stale", "conflict", "rate", "quarantined")
    reasons = (lk.get("invalid_by_reason", {}) | {k: lk.get(k, 0) for k in refused}
               | {"sm_rejected": lk.get("sm_rejected", 0), "late": lk.get("late", 0)})  # fmt: skip
    load = b.get("bus_load", {}).get("plant" if link == "command" else "ctrl", {})
    load = load.get("busiest", load)  # the attacked vehicle's channel, per-vehicle
    return {
        "injected": injected,
        "detected": lk.get("invalid", 0) + sum(lk.get(k, 0) for k in refused),
        "by_reason": reasons,
        "applied_invalid": bad,
        "hold_ticks": int(out.merged.result.hold[:, VEHICLE - 1].sum()),
        "stale_ticks": sum(b["stale_controller_ticks"].values()),
        "collided": m["collided"],
        "min_gap": min(m["min_gap_m"].values()),
        "load": load.get("share_of_500kbit"),
        "dead": [d.name for d in out.dead],
    }


def kill_row(out: RunOutcome, setup: RunSetup, node: str) -> dict[str, Any]:
    """What a kill cost: the node's journal loss, the run's verdict, the plants' hold time."""
    assert out.merged is not None
    j = out.merged.journals
    jd = j.get(node)
    kill = next(k for k in out.kills if k.node == node)
    last_run_s = None
    if jd is not None and jd.get("/start"):
        st = jd.get("/start")[0][1]
        last = max(t for recs in jd.topics.values() for t, _ in recs)
        last_run_s = (last - st["t0_mono_ns"]) * st["speed"] / 1e9
    r = out.merged.result
    v = int(node.split("-")[1]) if node.startswith(("controller", "plant")) else None
    gap = None
    if node.startswith("controller") and out.restarts:
        # Over every controller the kill took (a host's: side, cores), the longest wait.
        k_kill = int(kill.run_s / (setup.period_ns / 1e9))
        gaps = []
        for rs in out.restarts:
            w = int(rs.name.split("-")[1])
            rx = np.array([rec["rx"] for _, rec in sorted((rec["k"], rec) for _, rec in
                                                          j[f"plant-{w}"].get("/tick"))])  # fmt: skip
            after = np.nonzero(rx[k_kill:])[0]
            gaps.append(int(after[0]) if len(after) else None)
        gap = None if None in gaps else max(gaps)  # type: ignore[type-var]
    return {
        "kill_s": kill.run_s,
        "last_s": last_run_s,
        "lost_wall_s": None if last_run_s is None else (kill.run_s - last_run_s) / out_speed(out),
        "dead": [f"{d.name} ({d.returncode})" for d in out.dead],
        "restarts": out.restarts,
        "cmd_gap_ticks": gap,
        "hold_ticks": int(r.hold.sum()),
        "collided": out.merged.metrics["collided"],
        "min_gap": min(out.merged.metrics["min_gap_m"].values()),
        "ticks": out.merged.metrics["ticks_logged"],
        "v": v,
        "exit": out.exit_status(),  # what nvsc run would exit with
    }


def out_speed(out: RunOutcome) -> float:
    st = next(jd.get("/start") for jd in out.merged.journals.values() if jd.get("/start"))  # type: ignore[union-attr]
    return float(st[0][1]["speed"])


def kept_tables(old: str, tname: str) -> tuple[list[str], list[str]]:
    """A transport's fault tables and its no-MAC row from an earlier report."""
    blocks, rows = [], []
    for part in old.split("\n### ")[1:]:
        if part.startswith(f"{tname} ("):
            blocks.append("### " + part.split("\n## ")[0].strip())
    rows = [ln for ln in old.splitlines() if ln.startswith(f"| {tname} |")]
    return blocks, rows


def verdict_of(tables: str) -> tuple[bool, list[str]]:
    """Whether every "applied while invalid" cell is 0, and the rows that collided."""
    zero, collided, title = True, [], ""
    for ln in tables.splitlines():
        if ln.startswith("### "):
            where = ln.split(" placement ")[1].split(")")[0] if " placement " in ln else ""
            title = (ln[4:].split(" (speed")[0] + (f" {where}" if where else "") + ", "
                     + ln.split(": ")[-1].split(" link")[0])  # fmt: skip
        cells = [c.strip() for c in ln.strip("|").split("|")]
        if len(cells) == 9 and cells[3].startswith("**"):
            zero &= cells[3] == "**0**"
            if cells[7] == "yes":
                collided.append(f"{title} link: {cells[0]}")
    return zero, collided


def faults_section(
    seconds: float,
    key_file: str,
    step: Callable[[str], None],
    only: set[str] | None = None,
    old: str = "",
    placements: Sequence[str] = ("auto",),
    stamp: str = "",
) -> tuple[str, bool, list[str], list[str]]:
    """The frame-fault tables: every fault of :data:`COMMAND_FAULTS` and
    :data:`STATE_FAULTS` on each transport (those not in ``only`` kept from ``old``), in each
    placement (``auto``: the one ``nvsc run`` takes), and the E2E forgery without the MAC.
    ``stamp`` (when and at which commit) ends each table: a table kept from an earlier
    report keeps its own."""
    from nvsc.runtime.placement import resolve

    sections, no_mac = [], []
    for tname, transport, iface, speed in TRANSPORTS:
        if only is not None and transport not in only:
            blocks, rows = kept_tables(old, tname)
            sections += blocks
            no_mac += rows
            continue
        for placement, link, table in ((p, lk, t) for p in placements for lk, t in
                                       (("command", COMMAND_FAULTS), ("state", STATE_FAULTS))):  # fmt: skip
            rows = []
            where = placement
            for label, spec, mac in table:
                out, setup = run(transport, iface, speed,
                                 sets_for(spec, link, seconds, key_file if mac else None),
                                 placement=placement)  # fmt: skip
                where = resolve(placement, setup, False, False)
                r = fault_row(out, setup, link)
                reasons = ", ".join(f"{k} {v}" for k, v in r["by_reason"].items() if v)
                load = "-" if r["load"] is None else f"{100 * r['load']:.0f} %"
                rows.append(f"| {label} | {r['injected']} | {r['detected']} ({reasons or '-'}) | "
                            f"**{r['applied_invalid']}** | {r['hold_ticks']} | {r['stale_ticks']} "
                            f"| {load} | {'yes' if r['collided'] else 'no'} | {r['min_gap']:.3f} |")  # fmt: skip
                step(f"{tname} {link} {label} {r}")
            who = ("the plant" if link == "command"
                   else f"the controllers that listen to vehicle {VEHICLE}")  # fmt: skip
            sections.append(
                f"### {tname} (speed {speed}, placement {where}): {link} link of vehicle "
                f"{VEHICLE}\n\n"
                f"| fault | frames injected | rejected by {who} (by reason) | applied while "
                "invalid | plant hold ticks | controller ticks with a stale source | bus load "
                "| collision | min gap (m) |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
                + "\n".join(rows)
                + (f"\n\n_This table: {stamp}._" if stamp else "")
            )  # fmt: skip
        # What E2E alone lets through: the same forgery without the MAC (it does not depend
        # on where the nodes run: once, in the first placement).
        out, setup = run(transport, iface, speed,
                         sets_for('{mode="forge", forge="valid"}', "command", seconds, None),
                         placement=placements[0])  # fmt: skip
        r = fault_row(out, setup, "command")
        no_mac.append(f"| {tname} | {r['injected']} | {r['applied_invalid']} | "
                      f"{'yes' if r['collided'] else 'no'} | {r['min_gap']:.3f} |")  # fmt: skip
        step(f"{tname} forge valid without MAC {r}")
    tables = "\n\n".join(sections)
    all_zero, collided = verdict_of(tables)
    return tables, all_zero, collided, no_mac


def kill_cases(placements: Sequence[str]) -> list[tuple[str, str, bool]]:
    """``(placement, node, restart)`` of every kill run: :data:`KILLS` in each placement,
    ``--restart`` only where it can run (where a controller's process hosts only controllers:
    :func:`nvsc.runtime.placement.restart_refusal`; ``auto`` makes it ``node``)."""
    from nvsc.runtime.placement import restart_refusal

    setup = build_setup(load_scenario("paper-dos", env={}))
    can = {p: p == "auto" or restart_refusal(p, setup) is None for p in placements}
    return [(p, node, rs) for p in placements for node, rs in KILLS if not rs or can[p]]


def kills_section(
    seconds: float, step: Callable[[str], None], placements: Sequence[str] = ("auto",)
) -> str:
    """The process-fault table: every kill of :data:`KILLS` in every placement (``auto``:
    ``node``, as ``[[kills]]`` make it), the ``--restart`` rows where a restart can run."""
    rows = [_kill_row_text(seconds, step, p, node, rs) for p, node, rs in kill_cases(placements)]
    return ("| placement | node killed (SIGKILL) | at run time (s) | its journal's last record "
            "(run time, s) | lost (wall time) | verdict | ticks in the run log | plant hold "
            "ticks (all) | collision | min gap (m) |\n"
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
            + "\n".join(rows))  # fmt: skip


def _kill_row_text(
    seconds: float, step: Callable[[str], None], placement: str, node: str, restart: bool
) -> str:
    """One kill's row of the process-fault table."""
    from nvsc.runtime.placement import resolve

    sets = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]",
            f'kills=[{{node="{node}", at_s={KILL_AT_S}}}]']  # fmt: skip
    out, setup = run("can", "udp_multicast", 0.5, sets, restart=restart, placement=placement)
    where = resolve(placement, setup, restart, False)
    r = kill_row(out, setup, node)
    step(f"kill {where} {node} {restart} {r}")
    lost = "-" if r["lost_wall_s"] is None else f"{1e3 * r['lost_wall_s']:.0f} ms"
    if r["restarts"]:
        rs = r["restarts"][0]
        names = sorted((x.name for x in r["restarts"]), key=lambda x: int(x.split("-")[1]))
        who = names[0] if len(names) == 1 else ", ".join(names)
        verdict = (f"{who} restarted at {rs.resumed_run_s:.3f} s; first command applied "
                   f"{r['cmd_gap_ticks']} tick{'s' * (r['cmd_gap_ticks'] != 1)} after "
                   f"the kill; exit {r['exit']}")  # fmt: skip
    else:
        verdict = f"run reports {', '.join(r['dead']) or 'nothing'}; exit {r['exit']}"
    last = "-" if r["last_s"] is None else f"{r['last_s']:.3f}"
    return (
        f"| {where} | {node}{' with --restart' if restart else ''} | {r['kill_s']:.3f} | "
        f"{last} | {lost} | {verdict} | {r['ticks']} | {r['hold_ticks']} | "
        f"{'yes' if r['collided'] else 'no'} | {r['min_gap']:.3f} |"
    )


KILLS_INTRO = """CAN udp_multicast, speed 0.5, paper-dos shortened to {seconds:g} s with its DoS; the
supervisor sends SIGKILL at {kill_at:g} s run time. Journals are flushed every
`bus.flush_interval_s` (0.1 s wall time): *lost* is the wall time between the node's last journal
record and its kill, which must stay under one flush interval plus one period. A killed node's
arrays stop; the run log keeps everything the other nodes wrote. *placement* says which nodes
shared a process (docs/runtime.md): a kill kills the process, with every node it hosts
(`vehicle`: a vehicle's plant and controller; `side`: every node of a bus side). A restart
replaces every controller of the process that died (`side`: all of them; `cores`: those of
the killed one's core) with the warm standby, from the next tick; *first command applied* is
the longest wait of those vehicles. It cannot bring back a plant, the leader, the proxy or
the logger, so `--restart` is refused where a controller shares its process with one of them
(`vehicle`, `single`)."""

SOAK_WHY = """Why the earlier soaks collided, and why these do not: of the soak's faults, only
the corrupt-state one on vehicle 5 denies a vehicle its own state (0.02-0.08 s every 3 s on
average). Before the stale-measurement rule (docs/safety.md) its controller kept integrating
its observer and adapting its weights against the last good measurement: 10-minute soaks
(CAN, zenoh) ran vehicle 5 through the platoon at 147.5 s and 132.6 s. The deterministic
simulation shows it without a bus: `nvsc simulate paper-dos --set scenario.duration_s=200 --set
'dos.links=[{vehicle=1}, {vehicle=5, link="state", schedule="random", mean_off_s=3.0,
on_min_s=0.02, on_max_s=0.08}]'` commands up to 118 m/s^2 to vehicle 5 (171 ticks above 30
m/s^2) with `--set controller.stale_rule=false`, and at most 13.3 m/s^2 (no tick above 30) with
the rule."""


def soak_section(minutes: float, zenoh_minutes: float, step: Callable[[str], None]) -> str:
    from nvsc.campaigns.soak import soak, to_markdown

    parts = []
    for transport, m in (("can", minutes), ("zenoh", zenoh_minutes)):
        res = soak(m, transport, 0)
        step(f"soak {transport}")
        parts.append(to_markdown(res))
    return SOAK_WHY + "\n\n" + "\n\n".join(parts)


#: What ``--only`` may name.
SECTIONS = ("faults", "kills", "soak")


@dataclass(frozen=True)
class Campaign:
    """What one reliability campaign redoes.

    Attributes
    ----------
    out
        The report (docs/reliability.md); sections not redone are kept from it.
    seconds
        Run time of each fault and kill run (s).
    soak_minutes, soak_minutes_zenoh
        Run time of the CAN and zenoh soaks (min).
    only
        One of :data:`SECTIONS`, or ``None``: all.
    transports
        Redo the fault tables of these transports only (``None``: all).
    placements
        Placements the frame faults and the process faults run in (``auto``: the one
        ``nvsc run`` takes, ``side`` for frame faults and ``node`` for kills).
    """

    out: Path
    seconds: float = 6.0
    soak_minutes: float = 10.0
    soak_minutes_zenoh: float = 10.0
    only: str | None = None
    transports: tuple[str, ...] | None = None
    placements: tuple[str, ...] = ("auto",)

    def runs(self) -> int:
        """How many runs the campaign makes (for a progress bar)."""
        redo = [t for t in TRANSPORTS if not self.transports or t[1] in self.transports]
        return (len(redo) * ((len(COMMAND_FAULTS) + len(STATE_FAULTS)) * len(self.placements)
                             + 1) * (self.only in (None, "faults"))
                + len(kill_cases(self.placements)) * (self.only in (None, "kills"))
                + 2 * (self.only in (None, "soak")))  # fmt: skip


def regenerate(
    c: Campaign, step: Callable[[str], None], wrote: Callable[[str], None] = lambda _: None
) -> None:
    """Run campaign ``c`` and write its report; ``step`` is called after each run with what
    it found, ``wrote`` each time the report is written (before the soak, and at the end)."""
    t0 = time.time()
    old = c.out.read_text() if c.out.exists() else ""

    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, check=False).stdout.strip() or "unknown"  # fmt: skip
    stamp = f"measured {time.strftime('%Y-%m-%d')} at commit {head}"

    def measured(t_start: float, how: str) -> str:  # kept with its section by keep()
        return (f"_Measured {time.strftime('%Y-%m-%d')} at commit {head} (`{how}`, "
                f"{time.time() - t_start:.0f} s)._")  # fmt: skip

    def keep(title: str) -> str:  # a section this run does not regenerate
        i = old.find(f"\n## {title}")
        if i < 0:
            return "(not generated yet)"
        j = old.find("\n## ", i + 4)
        return old[i + len(title) + 5 : j if j > 0 else None].strip()

    with tempfile.TemporaryDirectory() as kd:
        key_file = Path(kd) / "mac.key"
        key_file.write_bytes(os.urandom(32))  # a fresh key per campaign, never logged
        key_file.chmod(0o600)
        if c.only in (None, "faults"):
            t_f = time.time()
            only = set(c.transports) if c.transports else None
            tables, all_zero, collided, no_mac = faults_section(
                c.seconds, str(key_file), step, only, old, c.placements, stamp
            )
            verdict = ("Every \"applied while invalid\" cell is "
                       f"{'0' if all_zero else 'NOT 0: see the rows in bold'}. "
                       + ("No run collided." if not collided
                          else "Runs that collided: " + "; ".join(collided) + "."))  # fmt: skip
            faults = f"{verdict}\n\n{WHY}\n\n{tables}\n\n### What E2E alone lets through\n\n" + (
                "The same E2E-valid forgery with `e2e.mac = false`: E2E alone cannot tell it "
                "from the controller's command (both pass every check). What stops it is the "
                "conflict check (docs/security.md): the genuine command of the same tick makes "
                "two valid commands with different data, an alert that quarantines the link, "
                "and the plant holds its input. *applied*: forged commands the plant applied, "
                "at most the ones that came before the first conflict. With `e2e.mac = true` "
                "(the rows \"forged, valid for E2E (MAC on)\" above) none is.\n\n"
                "| transport | forged frames | "
                "applied | collision | min gap (m) |\n| --- | --- | --- | --- | --- |\n"
                + "\n".join(no_mac)
            )  # fmt: skip
            how = (
                "--only faults"
                + (f" --transports {','.join(c.transports)}" if c.transports else "")
                + (f" --placements {','.join(c.placements)}" if c.placements != ("auto",) else "")
            )
            faults = measured(t_f, how) + "\n\n" + faults
        else:
            faults = keep("Faults and attacks")
        if c.only in (None, "kills"):
            t_k = time.time()
            table = kills_section(c.seconds, step, c.placements)  # before its timing line
            kills = KILLS_INTRO.format(seconds=c.seconds, kill_at=KILL_AT_S)
            how = "--only kills" + (f" --placements {','.join(c.placements)}"
                                    if c.placements != ("auto",) else "")  # fmt: skip
            kills = measured(t_k, how) + "\n\n" + kills + "\n\n" + table
        else:
            kills = keep("Process faults")
    # Written before the soak too, so that a long soak that fails loses nothing else.
    for stage in ("before the soak", "final"):
        if stage == "final":
            if c.only in (None, "soak"):
                t_s = time.time()
                soaks = soak_section(c.soak_minutes, c.soak_minutes_zenoh, step)
                soaks = measured(t_s, "--only soak") + "\n\n" + soaks
            else:
                soaks = keep("Soak")
        else:
            soaks = keep("Soak") if c.only not in (None, "soak") else "(the soak is running)"
        text = f"""# Reliability: faults, attacks, process faults, soak

Regenerate with `nvsc campaign faults` (the last run: {time.time() - t0:.0f} s,
{time.strftime("%Y-%m-%d")}; `--only faults|kills|soak` redoes one section, and each section
says when it was measured). Each fault row is one bus run of paper-dos shortened to {c.seconds:g} s (seed 0, default
preset, hold input, default `[e2e]` thresholds), with the fault applied by the proxy to every
frame of vehicle {VEHICLE}'s link between {WINDOW[0]:g} s and {WINDOW[1]:g} s (about
{(WINDOW[1] - WINDOW[0]) / 0.01:.0f} periods): its commands (command link), or its
`VehicleState`/`PlantStatus` pairs (state link). The DoS schedule of paper-dos is off, except in
the drop rows.

- *frames injected*: frames the proxy dropped, delayed, duplicated, held back, corrupted, or
  next to which it sent a replayed, forged or junk frame (a state pair is two frames).
- *rejected by ...*: frames the E2E checks refused: `crc`, `length`, `repeated`,
  `wrong_sequence` (alive counter), `mac`, and `stale` (a valid frame for another tick: late,
  replayed or duplicated), and the intrusion checks (docs/security.md): `conflict` (a second
  valid frame for a tick that already had one), `rate` (frames beyond the link's rate) and
  `quarantined` (frames of a link quarantined after an alert, for 100 ticks: its plant holds);
  `sm_rejected`: good frames not used because the receiver's E2E state machine was not VALID
  (not in the sum); `late` (state links): pairs that came a tick or more late but were still
  the newest, so were used (not in the sum). For a state link the counts are summed over the controllers that
  listen to that vehicle. A lost command also shows as plant hold ticks, a lost state as
  controller ticks with a stale source.
- *applied while invalid*: for a command link, ticks at which the plant applied a command
  other than the one its controller sent for that tick; for a state link, controller ticks
  that used a state (of any source) other than the one that source sent for the tick it was
  taken as. Both from the nodes' journals. They must be 0.
- *bus load*: the side the fault is injected on, as a share of 500 kbit/s (udp_multicast and
  zenoh have no bitrate: a real CAN bus would saturate above 100 %).

## Faults and attacks

{faults}

## Process faults

{kills}

## Soak

{soaks}
"""
        c.out.write_text(text)
        wrote(stage)
