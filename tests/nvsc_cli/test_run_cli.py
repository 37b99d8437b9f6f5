"""``nvsc run`` and ``nvsc node``: bad input is one line and exit 2; a short run over the
in-process bus prints the metrics and bus figures; ``--json`` carries both."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from nvsc_cli.main import cli


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None}, catch_exceptions=False)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("run", "paper-dos", "--can-channel", "vcan0"), "--can-channel"),
        (("run", "paper-dos", "--can-channel", "ff02::1,ff11::2"), "ff11::/16"),
        (("run", "paper-dos", "--set", "bus.layout=shared", "--can-port", "5000"), "CTRL,PLANT"),
        (("run", "paper-dos", "--can-port", "5000,5000"), "distinct ports"),
        (("run", "paper-dos", "--can-interface", "virtual", "--can-port", "1,2"), "only udp"),
        (
            ("node", "plant", "paper-dos", "--index", "1", "--can-channel", "ff11::1,ff11::2"),
            "--can-port",
        ),
        (("run", "paper-dos", "--can-interface", "socketcan"), "needs its channels"),
        (("run", "paper-dos", "--set", "bus.command_wait=0.3"), "bus.command_wait"),
        (("run", "nope-scenario"), "nope-scenario"),
        (("node", "plant", "paper-dos", "--index", "9"), "--index"),
        (("node", "leader", "paper-dos"), "--can-channel"),
    ],
)
def test_bad_input_is_one_line_exit_2(args: tuple[str, ...], needle: str) -> None:
    r = invoke(*args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.output
    assert "Traceback" not in r.output


def test_run_help_has_examples() -> None:
    for cmd in ("run", "node"):
        r = invoke(cmd, "--help")
        assert r.exit_code == 0 and "Example" in r.output


def test_short_virtual_run_json(tmp_path) -> None:
    out = tmp_path / "run.mcap"
    r = invoke(
        # 0.25: at 0.5 a loaded CI machine missed 93 % of the deadlines and the platoon ran
        # away (exit 4); the JSON's contents are under test here, not real time.
        "run", "paper-nodos", "--can-interface", "virtual", "--speed", "0.25", "--json",
        "--set", "scenario.duration_s=1.5", "--set", "metrics.window_s=[0.5,1.5]",
        "--allow-overrun", "-o", str(out),
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    body = json.loads(r.stdout)
    rt = body["bus"]["real_time"]
    assert rt["max_miss_rate"] == 0.001 and rt["held"] == (rt["why"] is None)
    assert body["dead_nodes"] == [] and not body["interrupted"]
    assert body["metrics"]["collided"] is False
    b = body["bus"]
    # One command per tick, but for the ticks a stalled controller skipped (a loaded machine).
    assert b["links"]["command/1"]["sent"] + b["skipped_controller_ticks"]["1"] == 150
    assert b["links"]["command/1"]["dropped"] == 0 and b["links"]["leader"]["sent"] == 300
    assert b["latency_us"]["n"] > 0 and out.exists()
    # Where the run is goes to stderr before it starts, with --json too (stdout is JSON).
    assert r.stderr.splitlines()[: len(_described(body))] == _described(body)


def _described(bus_json: dict) -> list[str]:
    from nvsc.runtime.busspec import BusSpec

    return BusSpec.from_json(json.dumps(bus_json["bus_spec"])).describe()


def test_dead_node_is_named_and_the_run_exits_1(tmp_path) -> None:
    """kill -9 of one controller process: ``nvsc run`` names it, shows its stderr, exits 1,
    and leaves no node process behind."""
    import os
    import signal
    import subprocess
    import sys
    import time

    jdir = tmp_path / "journals"
    cmd = [
        sys.executable, "-m", "nvsc_cli", "run", "paper-nodos", "--keep-journals", str(jdir),
        "--set", "scenario.duration_s=2", "--set", "metrics.window_s=[1,2]", "--speed", "0.5",
        "-o", str(tmp_path / "run.mcap"), "--placement", "node",
    ]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = None
    t_end = time.monotonic() + 120
    seen: set[int] = set()  # every process of the run: its nodes and fork servers
    while victim is None and time.monotonic() < t_end and p.poll() is None:
        # The run's node processes descend from it (forked by the run's fork server, itself
        # forked by the run's warm parent) and carry their node's name.
        tree = _descendants(p.pid)
        seen |= tree
        jp = jdir / "controller-2.mcap"
        # Its first journal chunk is on disk once it has run some 40 ticks: it is running.
        pids = [q for q in tree if _comm(q) == "controller-2"]
        if pids and jp.exists() and jp.stat().st_size > 4096:
            victim = pids[0]
        time.sleep(0.05)
    assert victim is not None
    assert len(seen) >= 13  # the 13 nodes, at least
    os.kill(victim, signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 1, stderr
    assert "node controller-2 died (exit code -9)" in stderr
    assert "collisions" in stdout  # the metrics are still reported
    left = [q for q in seen if _running(q)]
    assert left == [], f"outlived their run: {[_comm(q) for q in left]}"


def _ppid_and_state(pid: int) -> tuple[int, str] | None:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return int(fields[1]), fields[0]


def _comm(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/comm", encoding="utf-8", errors="replace") as f:
            return f.read().strip()
    except OSError:
        return ""


def _running(pid: int) -> bool:
    st = _ppid_and_state(pid)
    return st is not None and st[1] not in ("Z", "X")


def _descendants(root: int) -> set[int]:
    """Every live process below ``root`` (Linux /proc)."""
    import os

    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit() and (st := _ppid_and_state(int(d))) is not None:
            parent[int(d)] = st[0]
    out: set[int] = set()
    for pid in parent:
        q, hops = pid, 0
        while q in parent and q != root and hops < 64:
            q, hops = parent[q], hops + 1
        if q == root and pid != root:
            out.add(pid)
    return out


def _moved_dbc(tmp_path, moves: dict[str, int]):
    import re

    from transport.frames import DBC_PATH

    text = DBC_PATH.read_text()
    for name, new in moves.items():
        text, n = re.subn(rf"^BO_ \d+ {name}:", f"BO_ {new} {name}:", text, flags=re.M)
        assert n == 1
    p = tmp_path / "vehicle.dbc"
    p.write_text(text)
    return p


def test_a_run_on_the_identifiers_of_a_dbc_override(tmp_path) -> None:
    """bus.dbc moves Command_1 and VehicleState_2: the bus carries them on the new
    identifiers only, the run is the same as on nvsc's, and the CAN export and a decode with
    the override DBC agree with the log."""
    import threading

    import can
    import cantools

    from nvsc.logtools import export_can, wire_ids
    from nvsc.mcaplog import iter_messages
    from nvsc.runtime.busspec import BusSpec
    from nvsc.runtime.supervisor import Supervisor
    from nvsc.setup import build_setup
    from scenarios import dump_toml, load_scenario
    from transport import ids

    dbc = _moved_dbc(tmp_path, {"Command_1": 0x401, "VehicleState_2": 0x0F2})
    sc = load_scenario("paper-nodos", ["scenario.duration_s=1.5", "metrics.window_s=[0.5,1.5]",
                                       f'bus.dbc="{dbc}"', 'bus.layout="shared"'], env={})  # fmt: skip
    bus = BusSpec.local("can", "virtual")
    seen: dict[str, set[int]] = {"ctrl": set(), "plant": set()}
    stop = threading.Event()

    def listen(side: str, ch: str) -> None:
        with can.Bus(interface="virtual", channel=ch) as b:
            while not stop.is_set():
                m = b.recv(0.05)
                if m is not None:
                    seen[side].add(m.arbitration_id)

    th = [threading.Thread(target=listen, args=(s, c), daemon=True)
          for s, c in zip(("ctrl", "plant"), bus.can_channels, strict=True)]  # fmt: skip
    for t in th:
        t.start()
    sup = Supervisor(build_setup(sc), dump_toml(sc), bus, speed=0.25, threads=True,
                     workdir=tmp_path / "w")  # fmt: skip
    out = sup.run(tmp_path / "run.mcap")
    stop.set()
    for t in th:
        t.join(2.0)
    assert out.merged is not None and not out.dead
    assert not out.merged.metrics["collided"]
    c1, s2 = ids.COMMAND.can_id(1), ids.VEHICLE_STATE.can_id(2)
    for side in ("ctrl", "plant"):
        assert 0x401 in seen[side] and c1 not in seen[side], side
    assert 0x0F2 in seen["plant"] and s2 not in seen["plant"]
    assert ids.COMMAND.can_id(2) in seen["plant"]  # not moved
    # The plant applied every command it was sent (nothing lost to the translation).
    # Frames on the moved identifiers are decoded and used (none refused as invalid).
    lk = out.merged.bus["links"]
    assert lk["command/1"]["invalid"] == 0 and lk["state/2"]["invalid"] == 0
    assert lk["command/1"]["accepted"] >= 0.8 * lk["command/1"]["sent"]
    assert lk["state/2"]["accepted"] >= 0.8 * lk["state/2"]["sent"]
    log = tmp_path / "run.mcap"
    assert wire_ids(log) == {c1: 0x401, s2: 0x0F2}
    (plant,) = [p for p in export_can(log, "blf", tmp_path / "x") if "plant" in p.name]
    db = cantools.database.load_file(str(dbc))
    got = [m for m in can.LogReader(str(plant)) if m.arbitration_id == 0x401]
    raw = [m.data for m in iter_messages(log, ["/bus/raw"])
           if m.data["side"] == "plant" and m.data["id"] == c1]  # fmt: skip
    assert len(got) == len(raw) > 100
    from transport.frames import database

    for m, r0 in zip(got[-5:], raw[-5:], strict=True):
        assert db.decode_message(0x401, bytes(m.data)) == database().decode_message(
            c1, bytes.fromhex(r0["data"])
        )


def test_a_run_that_ran_away_stops_and_exits_4(tmp_path) -> None:
    r = CliRunner().invoke(
        cli,
        ["run", "paper-nodos", "--can-interface", "virtual", "--set",
         "timing.control_period_s=0.2", "--set", "timing.check_sampling=false", "--set",
         "scenario.duration_s=20", "--set", "metrics.window_s=[0,20]", "--allow-overrun",
         "-o", str(tmp_path / "r.mcap")],
        env={"NVSC_SEED": None}, catch_exceptions=False,
    )  # fmt: skip
    assert r.exit_code == 4, (r.stdout, r.stderr)
    assert "DIVERGED: vehicle 2 at 2.400 s" in r.stdout
    err = [ln for ln in r.stderr.splitlines()
           if "real time not held" not in ln and " side: " not in ln
           and not ln.startswith(("placement: ", "layout: "))]  # fmt: skip
    assert "ctrl side: virtual channels nvsc-" in r.stderr  # where the run was, said first
    assert err[0].startswith("run stopped: plant-2 left physical bounds; every node was stopped")
    assert err[-1] == "nvsc: diverged: vehicle 2 at 2.4 s: acceleration -147.4 m/s^2 beyond +-100"


OVERLOADED = ("run", "paper-nodos", "--can-interface", "virtual", "--speed", "20", "--set",
              "scenario.duration_s=2", "--set", "metrics.window_s=[1,2]")  # fmt: skip


def test_a_run_that_did_not_hold_real_time_exits_3(tmp_path) -> None:
    # Twenty times real time: a 10 ms period in 0.5 ms of wall time, for thirteen nodes
    # sharing one interpreter. No machine keeps that up.
    r = CliRunner().invoke(cli, [*OVERLOADED, "-o", str(tmp_path / "o.mcap")],
                           env={"NVSC_SEED": None}, catch_exceptions=False)  # fmt: skip
    assert r.exit_code == 3, (r.stdout, r.stderr)
    assert "REAL TIME NOT HELD: deadline misses" in r.stdout
    last = r.stderr.splitlines()[-1]
    assert last.startswith("nvsc: real time not held: deadline misses ") and "0.1 %" in last
    info = invoke("log", "info", str(tmp_path / "o.mcap"))
    assert "real time  NOT HELD: deadline misses" in info.output


def test_allow_overrun_makes_it_a_warning() -> None:
    r = CliRunner().invoke(cli, [*OVERLOADED, "--allow-overrun", "--json"],
                           env={"NVSC_SEED": None}, catch_exceptions=False)  # fmt: skip
    assert r.exit_code != 3, (r.stdout, r.stderr)
    assert any(ln.startswith("nvsc: warning: real time not held: ")
               for ln in r.stderr.splitlines()), r.stderr  # fmt: skip
    assert json.loads(r.stdout)["bus"]["real_time"]["held"] is False


def test_speed_auto_reports_its_probes_and_runs_at_the_chosen_speed() -> None:
    r = CliRunner().invoke(
        cli,
        ["run", "paper-nodos", "--can-interface", "virtual", "--speed", "auto", "--json",
         "--allow-overrun", "--set", "scenario.duration_s=0.4", "--set",
         "metrics.window_s=[0.2,0.4]"],
        env={"NVSC_SEED": None}, catch_exceptions=False,
    )  # fmt: skip
    body = json.loads(r.stdout)
    probes = body["speed_auto"]
    assert [p["speed"] for p in probes] == [1.0, 0.5, 0.25, 0.1][: len(probes)]
    assert all(p["held"] == (p["why"] is None) for p in probes)
    held = [p["speed"] for p in probes if p["held"]]
    # The first that held is run (none: --allow-overrun runs at the slowest).
    assert body["speed"] == (held[0] if held else 0.1)
    assert held == held[:1] and (not held or probes[-1]["held"])
