"""Process faults in multi-process runs: scheduled SIGKILLs of any node, the warm standby
that replaces a dead controller, journals that lose at most one flush interval, and a run
whose supervisor was killed, recovered from its journals."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nvsc.errors import ConfigError, NvscError
from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.journal import JournalData, read_journal
from nvsc.runtime.supervisor import RunOutcome, Supervisor
from nvsc.setup import build_setup
from scenarios import dump_toml, load_scenario

SPEED = 0.5
#: Run time from a kill to the replacement's first tick beyond which the hand-over waited
#: for something (s): a generous bound, not a latency claim.
RESUME_MAX_S = 0.5
PERIOD_S = 0.01
FLUSH_S = 0.1


def run(tmp: Path, sets: list[str], restart: bool = False, seconds: float = 3.0,
        placement: str = "auto") -> RunOutcome:  # fmt: skip
    base = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]"]
    sc = load_scenario("paper-dos", [*base, *sets], env={})
    sup = Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("can", "udp_multicast"),
                     speed=SPEED, workdir=tmp, restart=restart, placement=placement)  # fmt: skip
    return sup.run(tmp / "run.mcap")


def last_run_s(jd: JournalData) -> float:
    """Run time of a journal's last record (s)."""
    st = jd.get("/start")[0][1]
    last = max(t for recs in jd.topics.values() for t, _ in recs)
    return (last - st["t0_mono_ns"]) * st["speed"] / 1e9


def test_kills_are_scheduled_named_and_lose_at_most_one_flush_interval(tmp_path: Path) -> None:
    kills = ('kills=[{node="logger", at_s=1.5}, {node="plant-5", at_s=2.0}, '
             '{node="controller-4", at_s=2.5}]')  # fmt: skip
    out = run(tmp_path, [kills])
    assert out.merged is not None
    assert sorted(d.name for d in out.dead) == ["controller-4", "logger", "plant-5"]
    assert all(d.returncode == -signal.SIGKILL for d in out.dead)
    by = {k.node: k for k in out.kills}
    for node, at in (("logger", 1.5), ("plant-5", 2.0), ("controller-4", 2.5)):
        k = by[node]
        assert at <= k.run_s < at + 0.2, k
        lost_wall = (k.run_s - last_run_s(out.merged.journals[node])) / SPEED
        # One flush interval, one period of the node's own pace, and the kill's own delay.
        assert lost_wall <= FLUSH_S + PERIOD_S / SPEED + 0.02, (node, lost_wall)
    # The other nodes ran on: plant 1's journal covers the whole run.
    assert out.merged.journals["plant-1"].get("/tick")[-1][1]["k"] == 299
    # The run log is written and names the dead nodes; metrics stop where plant 5 died.
    assert out.log_path is not None and out.log_path.exists()
    from nvsc.logtools import log_info

    info = log_info(out.log_path)
    assert set(info["dead_nodes"]) == {"controller-4", "logger", "plant-5"}
    assert 195 <= out.merged.metrics["ticks_logged"] <= 205


def test_restart_replaces_a_killed_controller_at_the_next_tick(tmp_path: Path) -> None:
    out = run(tmp_path, ['kills=[{node="controller-2", at_s=1.5}]'], restart=True)
    assert out.merged is not None and not out.dead, out.dead
    (r,) = out.restarts
    assert r.name == "controller-2" and r.returncode == -signal.SIGKILL
    # The standby is ordered at the kill, not after the reaper or a timeout notices it. How
    # soon on a quiet machine (one tick) is a figure of nvsc campaign faults; the bound
    # here only catches a hand-over that waits for something.
    assert 0.0 <= r.resumed_run_s - out.kills[0].run_s < RESUME_MAX_S, r
    j = out.merged.journals
    assert "controller-2.r1" in j
    plant = sorted((rec["k"], rec["rx"]) for _, rec in j["plant-2"].get("/tick"))
    rx = np.array([x for _, x in plant])
    k_kill = int(out.kills[0].run_s / PERIOD_S)
    # The killed controller may have sent the command of the kill's tick before it died: the
    # replacement's first command is the first one the plant got from its resume tick on.
    resume = j["controller-2.r1"].get("/resume")[0][1]["k"]
    assert k_kill <= resume
    first = resume + int(np.argmax(rx[resume:]))
    # Its commands get through from its first tick (a deadline's grace for a late first
    # frame), and keep up to the end.
    assert first - resume <= 3, (k_kill, resume, first)
    assert (resume - k_kill) * PERIOD_S < RESUME_MAX_S, (k_kill, resume, first)
    assert rx[first:].mean() > 0.9
    assert not out.merged.metrics["collided"]


def test_restart_replaces_every_controller_of_a_killed_host(tmp_path: Path) -> None:
    """``--placement cores``: the controllers' hosts split the vehicles by core; a kill of
    controller 2 kills its host, and the standby runs every controller of it (``side`` is
    the one-host case of the same code; docs/reliability.md measures both)."""
    from nvsc.runtime.placement import PLACEMENTS

    setup = build_setup(load_scenario("paper-dos", env={}))
    host = next(g for g in PLACEMENTS["cores"](setup) if ("controller", 2) in g)
    replaced = sorted(i for _, i in host)
    # Without the DoS: every command that does not arrive is then the restart's.
    out = run(tmp_path, ['kills=[{node="controller-2", at_s=1.5}]', "dos.links=[]"],
              restart=True, placement="cores")  # fmt: skip
    assert out.merged is not None and not out.dead, out.dead
    # The kill took the host and every controller in it; each came back from the standby.
    assert sorted(r.name for r in out.restarts) == [f"controller-{i}" for i in replaced]
    assert {r.returncode for r in out.restarts} == {-signal.SIGKILL}
    j = out.merged.journals
    k_kill = int(out.kills[0].run_s / PERIOD_S)
    for i in range(1, 6):
        rx = np.array([x for _, x in sorted((rec["k"], rec["rx"])
                                            for _, rec in j[f"plant-{i}"].get("/tick"))])  # fmt: skip
        if i not in replaced:  # the other host's controllers never stopped
            assert f"controller-{i}.r1" not in j
            assert rx[k_kill:].mean() > 0.9, i
            continue
        resume = j[f"controller-{i}.r1"].get("/resume")[0][1]["k"]
        assert k_kill <= resume and (resume - k_kill) * PERIOD_S < RESUME_MAX_S, (i, resume)
        first = resume + int(np.argmax(rx[resume:]))
        assert first - resume <= 3, (i, resume, first)
        assert rx[first:].mean() > 0.9, i
        assert j[f"controller-{i}.r1"].complete, i
    assert not out.merged.metrics["collided"]
    assert out.merged.metrics["ticks_logged"] == 300


def test_killing_the_proxy_makes_every_plant_hold(tmp_path: Path) -> None:
    out = run(tmp_path, ['kills=[{node="proxy", at_s=1.5}]', "dos.links=[]"])
    assert out.merged is not None and [d.name for d in out.dead] == ["proxy"]
    hold = out.merged.result.hold
    assert hold[170:].all()  # nothing reaches the plants after the kill and a deadline
    assert hold[:140].mean() < 0.05  # before it, only what a busy machine makes late


def test_process_faults_need_processes_and_valid_names() -> None:
    from nvsc.runtime.supervisor import RunError

    sc = load_scenario("paper-dos", ['kills=[{node="leader", at_s=1}]'], env={})
    sup = Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("can", "virtual"),
                     threads=True)  # fmt: skip
    with pytest.raises(RunError, match="need separate node processes"):
        sup.run()
    for bad, key in (('[{node="plant-9"}]', "kills.0.node"), ('[{node="ctrl"}]', "kills.0.node"),
                     ('[{at_s=50}]', "kills.0"), ('[{between_s=[3, 1]}]', "kills.0.between_s")):  # fmt: skip
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            load_scenario("paper-dos", [f"kills={bad}"], env={})


def test_random_kill_times_are_seeded() -> None:
    sets = ['kills=[{node="controller-1", between_s=[5, 15]}]']
    a = build_setup(load_scenario("paper-dos", sets, env={})).kills[0].t_ns
    b = build_setup(load_scenario("paper-dos", sets, env={})).kills[0].t_ns
    c = build_setup(load_scenario("paper-dos", sets, seed=3, env={})).kills[0].t_ns
    assert a == b != c and 5e9 <= a <= 15e9


def _wait_exit(pid: int) -> None:
    """Until process ``pid`` has ended (an event: its pidfd turns readable); 60 s at most."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return  # gone already
    try:
        select.select([fd], [], [], 60)
    finally:
        os.close(fd)


def test_a_killed_supervisor_leaves_journals_that_recover_into_the_run_log(
    tmp_path: Path,
) -> None:
    log = tmp_path / "run.mcap"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "nvsc_cli", "run", "paper-dos", "--set", "scenario.duration_s=20",
           "--set", "metrics.window_s=[10,20]", "-o", str(log)]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    jdir = tmp_path / "run.mcap.journals"
    plant = jdir / "plant-1.mcap"
    give_up = time.monotonic() + 120
    while not (plant.exists() and plant.stat().st_size > 60_000):
        assert p.poll() is None, p.stderr.read().decode() if p.stderr else ""
        assert time.monotonic() < give_up
        time.sleep(0.2)
    p.kill()
    p.wait(10)
    # The nodes get SIGTERM from the kernel and finish their journals: wait for each to end
    # (its process's pidfd becomes readable when it exits; the pid is in its journal).
    for j in sorted(jdir.glob("*.mcap")):
        _wait_exit(int(read_journal(j).meta["pid"]))
    assert not log.exists() and jdir.is_dir()
    r = subprocess.run([sys.executable, "-m", "nvsc_cli", "log", "recover", str(jdir), "--json"],
                       capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["output"] == str(log) and log.exists()
    from nvsc.logtools import log_info

    info = log_info(log)
    assert info["source"] == "run" and info["channels"]["/vehicle/1/state"]["messages"] > 100
    # Every node was still running: its journal was finished on SIGTERM.
    assert all(j["complete"] for j in rep["journals"].values()), rep["journals"]


def test_recover_completes_a_journal_cut_short(tmp_path: Path) -> None:
    from nvsc.recover import recover
    from nvsc.runtime.journal import Journal, read_journal

    p = tmp_path / "plant-1.mcap"
    j = Journal(p, {"role": "plant", "index": 1}, flush_interval_ns=1)
    for k in range(500):
        j.write("/tick", k * 10_000_000, {"k": k, "x": [float(k), 1.0, 0.0]})
    j.flush()
    size = p.stat().st_size
    with p.open("ab") as fh:
        fh.write(b"\x06" + bytes(40))  # a record the writer was killed in the middle of
    r = recover(p, tmp_path / "fixed.mcap")
    assert not r.complete and r.messages == {"/tick": 500} and r.bytes_read == size
    fixed = read_journal(tmp_path / "fixed.mcap")
    assert fixed.complete and [rec["k"] for _, rec in fixed.get("/tick")] == list(range(500))
    assert fixed.meta["role"] == "plant"
    with pytest.raises(NvscError, match="overwrite the input"):
        recover(p, p)
