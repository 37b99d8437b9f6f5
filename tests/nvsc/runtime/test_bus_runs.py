"""Acceptance of the bus runtime: whole runs over virtual CAN (threads), udp_multicast and
zenoh (processes), against the simulation of the same scenario and seed.

The runs are shortened (the first attack windows of paper-dos) and, where the 2-core
machines cannot keep a dozen Python processes at real time, slowed with ``speed``: the bus
protocol works in logical time, so a slowed run computes the same trajectory.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nvsc.errors import ConfigError, NvscError
from nvsc.logcheck import check_log
from nvsc.mcaplog import iter_messages, read_metadata
from nvsc.metrics import History, compute_metrics
from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.journal import raw_frames
from nvsc.runtime.supervisor import RunOutcome, Supervisor
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import dump_toml, load_scenario
from transport import frames, ids, quant
from transport.base import open_transport

SHORT = ("scenario.duration_s=6", "metrics.window_s=[3,6]")
#: The virtual-bus run (two jams of vehicle 1's command link; at speed 0.5 it takes 8 s).
VSHORT = ("scenario.duration_s=4", "metrics.window_s=[2,4]")


def _sim(name: str, sets: tuple[str, ...]) -> dict:
    setup = build_setup(load_scenario(name, sets, env={}))
    r = simulate(setup)
    return compute_metrics(setup, History(r.t_ns, r.x0, r.x, r.u_cmd, r.hold))


def _run(
    name: str,
    sets: tuple[str, ...],
    bus: BusSpec,
    speed: float,
    tmp: Path,
    during=None,
    placement: str = "auto",
) -> RunOutcome:
    sc = load_scenario(name, sets, env={})
    setup = build_setup(sc)
    sup = Supervisor(
        setup, dump_toml(sc), bus, speed=speed, threads=bus.can_interface == "virtual"
        and bus.transport == "can", workdir=tmp / "journals", placement=placement,
    )  # fmt: skip
    if during is not None:
        threading.Thread(target=during, args=(sup,), daemon=True).start()
    return sup.run(tmp / "run.mcap")


def _assert_close_to_simulation(out: RunOutcome, sim: dict) -> None:
    assert out.merged is not None and not out.dead, out.dead
    assert not out.journal_errors, out.journal_errors
    m = out.merged.metrics
    assert not m["collided"]
    for v, g in sim["min_gap_m"].items():
        assert abs(m["min_gap_m"][v] - g) <= 0.5, (v, m["min_gap_m"][v], g)


@pytest.fixture(scope="module")
def virtual_run(tmp_path_factory: pytest.TempPathFactory) -> RunOutcome:
    """paper-dos on python-can's virtual bus, with bad frames injected on the plant side."""
    tmp = tmp_path_factory.mktemp("virtual")
    bus = BusSpec.local("can", "virtual").for_run("per-vehicle", 5)
    cid = ids.COMMAND.can_id(2)

    def inject(sup: Supervisor) -> None:
        port = open_transport("can", **bus.can_config("plant/2"))  # vehicle 2's channel
        try:
            good: list[bytes] = []
            t_end = time.monotonic() + 60
            while len(good) < 40 and time.monotonic() < t_end:
                f = port.recv(0.5)
                if f is not None and f.can_id == cid:
                    good.append(f.data)
            if not good:
                return
            bad = bytearray(good[-1])
            bad[4] ^= 0x10  # corrupted: the CRC no longer matches
            port.send(cid, bytes(bad))
            port.send(cid, good[-1][:4])  # truncated
            port.send(cid, good[0])  # replayed: an old, CRC-valid frame
            port.send(cid, good[-1])  # repeated: the same counter again
            # Identifiers no node sends on vehicle 2's channel: vehicle 5's command, 0x7FF.
            port.send(ids.COMMAND.can_id(5), good[-1])
            port.send(0x7FF, bytes(8))
        finally:
            port.close()

    # Speed 0.5: one scheduler thread hosts every node (0 misses at 0.5 on a slow day).
    return _run("paper-dos", VSHORT, bus, 0.5, tmp, inject)


def test_virtual_bus_run_matches_the_simulation(virtual_run: RunOutcome) -> None:
    _assert_close_to_simulation(virtual_run, _sim("paper-dos", VSHORT))


def test_virtual_bus_run_tracks_the_quantised_simulation(virtual_run: RunOutcome) -> None:
    """The bus computes what the simulation does with the DBC's rounding; late frames and
    the proxy judging a window's edge by its receive time keep the difference to cm."""
    assert virtual_run.merged is not None
    setup = build_setup(load_scenario("paper-dos", (*VSHORT, "bus.quantise=true"), env={}))
    ref = simulate(setup)
    res = virtual_run.merged.result
    misses = virtual_run.merged.bus["deadline_misses"]["rate"]
    assert misses < 0.05, misses
    assert np.abs(res.x[:, :, 0] - ref.x[:, :, 0]).max() < 0.05
    assert virtual_run.merged.bus["links"]["command/1"]["dropped"] > 0


def test_slow_bus_run_equals_the_quantised_simulation(tmp_path: Path) -> None:
    """With time to spare (speed 0.1: 100 ms of wall time per period) no frame is late, and
    a bus run reproduces the quantised simulation's states to float precision."""
    sets = ("scenario.duration_s=0.7", "metrics.window_s=[0.35,0.7]")
    out = _run("paper-nodos", sets, BusSpec.local("can", "virtual"), 0.1, tmp_path)
    assert out.merged is not None
    # A shared CI machine can still stall a thread for 50 ms now and then: the claim is
    # exact equality up to the first late frame, which must not come early.
    k = _first_miss(out)
    assert k >= 50, f"a late frame at tick {k} even at speed 0.1"
    ref = simulate(build_setup(load_scenario("paper-nodos", (*sets, "bus.quantise=true"),
                                             env={})))  # fmt: skip
    res = out.merged.result
    assert np.abs(res.x[:k] - ref.x[:k]).max() < 1e-9
    assert np.abs(res.u_applied[:k] - ref.u_applied[:k]).max() < 1e-9
    assert np.abs(res.x[:, :, 0] - ref.x[:, :, 0]).max() < 1e-3


def test_slow_bus_run_with_a_delay_fault_equals_the_simulation_of_it(tmp_path: Path) -> None:
    """``nvsc simulate`` models a command delay fault as the proxy applies it: the commands
    its delay and jitter (the fault's own stream) put past the plant's wait are lost, the
    others on time. A slow bus run (speed 0.1) loses the same commands and equals the
    quantised simulation to float precision."""
    from nvsc.runtime.faults import commands_delayed_past_the_wait

    # Seed 2: the ten draws of [0.2, 0.3) s all lie 0.66 ms or more from the wait, 7 past it.
    sets = ("scenario.duration_s=0.7", "metrics.window_s=[0.35,0.7]", "scenario.seed=2",
            'faults=[{vehicle=2, link="command", mode="delay", delay_s=0.007, jitter_s=0.004, '
            'schedule="windows", windows=[[0.2,0.3]]}]')  # fmt: skip
    setup = build_setup(load_scenario("paper-nodos", (*sets, "bus.quantise=true"), env={}))
    lost = commands_delayed_past_the_wait(setup)
    # The draws: every delay at least 0.5 ms from the wait, so the bus's few hundred us of
    # sending cannot decide one (deterministic: the seed's stream).
    from nvsc.seeding import STREAM_FAULTS, stream

    n_in = int(((setup.tick_ns >= 200_000_000) & (setup.tick_ns < 300_000_000)).sum())
    delays = 0.007 + stream(setup.scenario.scenario.seed, STREAM_FAULTS, 0).uniform(0, 0.004, n_in)
    assert np.abs(delays - 0.009).min() > 5e-4
    assert (
        0 < lost[:, 1].sum() == (delays >= 0.009).sum() < n_in and not lost[:, [0, 2, 3, 4]].any()
    )
    out = _run("paper-nodos", sets, BusSpec.local("can", "virtual"), 0.1, tmp_path)
    assert out.merged is not None
    plant2 = out.merged.journals["plant-2"].get("/tick")
    assert [r["k"] for _, r in plant2 if not r["rx"]] == np.flatnonzero(lost[:, 1]).tolist()
    assert out.merged.bus["deadline_misses"]["faulted_ticks"] >= 1
    k = _first_miss(out, lost)
    assert k >= 40, f"a late frame at tick {k} even at speed 0.1"
    ref = simulate(setup)
    res = out.merged.result
    assert np.abs(res.x[:k] - ref.x[:k]).max() < 1e-9
    assert np.abs(res.u_applied[:k] - ref.u_applied[:k]).max() < 1e-9
    plain = simulate(build_setup(load_scenario("paper-nodos", (*sets[:3], "bus.quantise=true"),
                                               env={})))  # fmt: skip
    assert np.abs(plain.u_applied[:k] - ref.u_applied[:k]).max() > 1e-3  # the fault mattered


def test_slow_bus_run_with_a_leader_jam_and_state_delays_equals_the_simulation_of_them(
    tmp_path: Path,
) -> None:
    """A jam of the leader's broadcast (``dos.links`` of vehicle 0): the proxy drops the
    leader's state and reference frames, every controller goes on with the last it heard,
    dead-reckoned by the stale-measurement rule, as ``nvsc simulate`` models it
    (:func:`nvsc.sim.leader_heard`). In the same run two ``delay`` faults hold vehicle 2's
    state pairs 13.5 ms plus a jitter of up to 6 ms (each frame one or two periods late)
    and vehicle 4's 32 ms (three periods: the fresh pair after the window jumps the alive
    counter and is refused), as the simulation models it (:meth:`RunSetup.state_heard`).
    A slow bus run equals the quantised simulation."""
    from nvsc.runtime.faults import FaultInjector
    from nvsc.sim import leader_heard

    delays = ('faults=[{vehicle=2, link="state", mode="delay", delay_s=0.0135, jitter_s=0.006, '
              'schedule="windows", windows=[[0.3,0.5]]}, {vehicle=4, link="state", '
              'mode="delay", delay_s=0.032, schedule="windows", windows=[[0.1,0.3]]}]')  # fmt: skip
    # (a seed whose jitter draws put every frame of vehicle 2 0.36 ms of run time or more
    # from the end of a wait: 3.6 ms of wall time at this speed, far beyond the bus's own
    # latency)
    sets = (*ACCELERATING, delays, "scenario.seed=34",
            'dos.links=[{vehicle=0, link="state", schedule="windows", windows=[[0.2,0.4]]}]')  # fmt: skip
    setup = build_setup(load_scenario("paper-nodos", (*sets, "bus.quantise=true"), env={}))
    blocked = setup.leader_blocked()
    assert blocked.sum() == 20 and not setup.state_blocked().any()
    lx = setup.leader.x[:: setup.n_sub][: setup.n_ticks]
    _, _, lead_tick = leader_heard(lx, setup.leader.f0[:: setup.n_sub], blocked)
    inj, p = FaultInjector(setup), setup.period_ns
    wait = round(setup.scenario.bus.sensor_wait * p)
    margin = p
    for j, t in enumerate(setup.tick_ns.tolist()):
        if inj.active(2, t, "state") is not None:
            for cid, data in frames.encode_pair(
                frames.VehicleState(2, 0.0, 0.0, 0.0, tag=j % 4),
                frames.PlantStatus(2, False, 0, 0.0, tick=j, alive=j % 16),
            ):  # fmt: skip
                rel = (max(e.due_ns for e in inj.process(cid, data, t, t)) - wait) % p
                margin = min(margin, rel, p - rel)
    assert margin > 300_000
    # The tick of each plant's newest pair at each tick.
    used = np.maximum.accumulate(setup.state_heard(), axis=0)
    lag = np.arange(setup.n_ticks)[:, None] - used
    assert set(lag[31:50, 1]) == {1, 2} and set(lag[13:30, 3]) == {3}
    assert (used[30:35, 3] == 26).all()  # the fresh pairs after the window refused a while
    assert not lag[:, [0, 2, 4]].any()
    out = _run("paper-nodos", sets, BusSpec.local("can", "virtual"), 0.1, tmp_path)
    assert out.merged is not None
    # LeaderState and LeaderRef of each of the 20 ticks, and nothing else.
    assert out.merged.bus["links"]["leader"]["dropped"] == 40
    assert out.merged.bus["frames_dropped"] == 40
    # Up to the first frame that came late for another reason, every controller used the
    # leader's broadcast of the tick the simulation uses, and each plant's of the tick the
    # simulation uses.
    k = _first_heard_otherwise(out, _first_miss(out, stale_ok=True),
                               lambda r, src, kk: int(lead_tick[kk] if src == 0
                                                      else used[kk, src - 1]))  # fmt: skip
    assert k >= 50, f"a late frame at tick {k} even at speed 0.1"
    ref, plain = _equals_the_quantised_simulation(out, setup, k, (*sets[:-3], sets[-2]))
    assert np.abs(plain.u_applied[:k] - ref.u_applied[:k]).max() > 1e-3  # the attacks mattered
    # The delays mattered, and the jam: the simulation without either differs.
    for one in ((*sets[:-3], *sets[-2:]), sets[:-1]):
        alone = simulate(build_setup(load_scenario("paper-nodos", (*one, "bus.quantise=true"),
                                                   env={})))  # fmt: skip
        assert np.abs(alone.u_applied[:k] - ref.u_applied[:k]).max() > 1e-3


#: A short run whose leader accelerates from the start (so that dead reckoning is not exact).
ACCELERATING = ("scenario.duration_s=0.7", "metrics.window_s=[0.35,0.7]",
                'leader.profile="sinusoidal"', "leader.start_s=0", "leader.period_s=1.0",
                "leader.amplitude_mps2=2.0")  # fmt: skip


def _first_heard_otherwise(out: RunOutcome, k: int, want: Any) -> int:
    """The first tick before ``k`` at which a controller used a state of another tick than
    ``want(receiver, source, tick)`` (else ``k``)."""
    assert out.merged is not None
    for name, j in out.merged.journals.items():
        if not name.startswith("controller-"):
            continue
        r = int(name.split("-")[1])
        for _, rec in j.get("/tick"):
            if rec["k"] < k and any(
                tick != want(r, src, rec["k"]) for src, tick, *_ in rec["heard"]
            ):
                k = rec["k"]
    return k


def _equals_the_quantised_simulation(
    out: RunOutcome, setup: Any, k: int, sets_without: tuple[str, ...]
) -> tuple[Any, Any]:
    """Assert the run's first ``k`` ticks equal the quantised simulation of ``setup``;
    returns it and the simulation of ``sets_without`` (the run without its attack)."""
    assert out.merged is not None
    ref = simulate(setup)
    res = out.merged.result
    assert np.abs(res.x[:k] - ref.x[:k]).max() < 1e-9
    assert np.abs(res.u_applied[:k] - ref.u_applied[:k]).max() < 1e-9
    plain = simulate(build_setup(load_scenario("paper-nodos", (*sets_without, "bus.quantise=true"),
                                               env={})))  # fmt: skip
    return ref, plain


def _first_miss(out: RunOutcome, lost: np.ndarray | None = None, stale_ok: bool = False) -> int:
    """The first tick a frame came late (a stale controller tick, a plant's miss not of the
    attack); ``stale_ok``: stale controller ticks are the caller's to judge."""
    assert out.merged is not None
    res = out.merged.result
    first = len(res.t_ns)
    for n, j in out.merged.journals.items():
        if n.startswith("controller-") and not stale_ok:
            stale = [r["k"] for _, r in j.get("/tick") if r["stale"]]
            first = min([first, *stale[:1]])
    plants = [j for n, j in out.merged.journals.items() if n.startswith("plant-")]
    for j in plants:
        i = int(j.meta["index"])
        for _, r in j.get("/tick"):
            if (
                not r["rx"]
                and not res.dropped[r["k"], i - 1]
                and not (lost is not None and lost[r["k"], i - 1])
            ):
                first = min(first, r["k"])
                break
    return first


def test_frames_of_unknown_senders_raise_alerts_at_the_logger(virtual_run: RunOutcome) -> None:
    assert virtual_run.merged is not None
    sec = virtual_run.merged.bus["security"]
    assert sec["by_link"].get(f"plant/2:0x{ids.COMMAND.can_id(5):03X}") == 1, sec
    assert sec["by_link"].get("plant/2:0x7FF") == 1, sec
    # Everything the run's own nodes sent is known: no other unknown alert.
    assert sec["by_kind"].get("unknown") == 2, sec


def test_injected_bad_frames_are_counted_and_never_applied(virtual_run: RunOutcome) -> None:
    assert virtual_run.merged is not None
    link = virtual_run.merged.bus["links"]["command/2"]
    reasons = link["invalid_by_reason"]
    assert reasons["crc"] >= 1 and reasons["length"] >= 1
    # The replayed old frame is stale (wrong tick); the repeated one too, or it is caught
    # by the alive counter if it arrived within its own tick.
    assert link["stale"] + reasons["repeated"] >= 2
    assert not virtual_run.merged.metrics["collided"]


@pytest.fixture(scope="module")
def udp_run(tmp_path_factory: pytest.TempPathFactory) -> RunOutcome:
    """paper-dos over udp_multicast, joined by an outside attacker: python-can's own
    ``can.Bus`` on vehicle 2's plant-side channel (its group and port as ``nvsc run`` prints
    them), not through the proxy, sending forged, replayed, repeated and flooded commands,
    and a datagram that does not unpack on every channel."""
    import can
    import msgpack

    bus = BusSpec.local("can", "udp_multicast").for_run("per-vehicle", 5)
    cid = ids.COMMAND.base_id  # on the wire of every vehicle's channel (nvsc's: Command_2)

    def attack(sup: Supervisor) -> None:
        cfg = bus.can_config("plant/2")
        with can.Bus(interface=cfg["interface"], channel=cfg["channel"], port=cfg["port"],
                     hop_limit=0) as b:  # fmt: skip
            good: list[bytes] = []
            t_end = time.monotonic() + 90
            while len(good) < 60 and time.monotonic() < t_end:
                m = b.recv(0.5)
                if m is not None and m.arbitration_id == cid:
                    good.append(bytes(m.data))
            if not good:
                return
            bad = bytearray(good[-1])
            bad[4] ^= 0x10  # the CRC no longer matches

            def send(i: int, data: bytes) -> None:
                b.send(can.Message(arbitration_id=i, data=data, is_extended_id=False))

            send(cid, bytes(bad))
            send(cid, good[-1][:4])  # truncated
            send(cid, good[0])  # replayed: old, CRC-valid
            send(cid, good[-1])  # repeated
            rng = np.random.default_rng(7)
            for _ in range(300):  # a flood of random payloads on the command identifier
                send(cid, rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
            # One datagram python-can cannot unpack (a standard frame with id 0x800) on each
            # side: it once stopped every node that heard it.
            bad_dgram = msgpack.packb({"arbitration_id": 0x800, "is_extended_id": False,
                                       "data": b"\0" * 8, "timestamp": 0.0}, use_bin_type=True)  # fmt: skip
            for ch in bus.channels():
                c = bus.can_config(ch)
                with can.Bus(interface=c["interface"], channel=c["channel"], port=c["port"],
                             hop_limit=0) as b2:  # fmt: skip
                    b2._multicast.send(bad_dgram)

    # Speed 0.5: at speed 1 a busy moment of the shared CI machine made commands a period
    # late, and the checks below (drops, the simulation) judge the protocol, not the host.
    return _run("paper-dos", SHORT, bus, 0.5, tmp_path_factory.mktemp("udp"), attack)


def test_an_outside_attacker_on_the_bus_gets_nothing_applied(udp_run: RunOutcome) -> None:
    assert udp_run.merged is not None
    link = udp_run.merged.bus["links"]["command/2"]
    reasons = link["invalid_by_reason"]
    assert reasons["crc"] >= 100 and reasons["length"] >= 1, reasons
    assert link["stale"] + reasons["repeated"] >= 2
    # Every command plant 2 applied is the one its controller sent for that tick.
    j = udp_run.merged.journals
    sent = {r["k"]: r["u"] for _, r in j["controller-2"].get("/tick")}
    got = [(r["k"], r["u_rx"]) for _, r in j["plant-2"].get("/tick") if r["rx"]]
    # Each genuine command was applied or is accounted for: the flood's rate alerts keep the
    # link attacked (quarantined) for 100 ticks past the last of the periods the flood spans,
    # more of them on a loaded machine; some were late or came while the link resynchronised.
    assert len(got) >= 0.25 * link["sent"], json.dumps(link)
    accounted = link["quarantined"] + link["stale"] + link["sm_rejected"] + link["dropped"]
    assert len(got) + accounted >= link["sent"] - 2, json.dumps(link)
    for k, u in got:
        assert u == pytest.approx(float(quant.command(np.array(sent[k]))), abs=1e-9), k
    # The undecodable datagrams: counted by every node that heard them, and none died.
    assert not udp_run.dead
    bad = udp_run.merged.bus["rx_malformed"]
    assert all(bad[f"plant-{i}"] >= 1 for i in range(1, 6)), bad
    assert all(bad[f"controller-{i}"] >= 1 for i in range(1, 6)), bad
    assert bad["proxy"] >= 2 and bad["logger"] >= 2, bad


def test_udp_multicast_run_matches_the_simulation(udp_run: RunOutcome) -> None:
    _assert_close_to_simulation(udp_run, _sim("paper-dos", SHORT))


def test_udp_multicast_groups_stay_on_this_host() -> None:
    b = BusSpec.local("can", "udp_multicast")
    for side in b.channels() + b.for_run("per-vehicle", 5).channels():
        cfg = b.for_run("shared" if "/" not in side else "per-vehicle", 5).can_config(side)
        assert cfg["channel"].startswith("ff11:") and cfg["hop_limit"] == 0
    assert BusSpec.local("can", "udp_multicast").can_channels != b.can_channels


def test_proxy_drops_follow_the_schedule(udp_run: RunOutcome) -> None:
    assert udp_run.merged is not None
    setup = udp_run.merged.result.setup
    (link,) = setup.links
    w = np.asarray(link.schedule.windows_ns)
    proxy = udp_run.merged.journals["proxy"]
    drops = [r for _, r in proxy.get("/drop")]
    assert drops
    for r in drops:
        t = r["t_run_ns"]
        assert r["id"] == ids.COMMAND.can_id(1)
        assert np.any((w[:, 0] <= t) & (t < w[:, 1])), t
    # Each window drops every command computed inside it (a period from its edges, where the
    # frame's arrival decides), and no more than one per period: a loaded machine may skip
    # ticks, and a skipped tick sends nothing to drop.
    end = setup.n_ticks * setup.period_ns
    dropped_seq = {frames.decode(r["id"], bytes.fromhex(r["data"])).seq for r in drops}
    computed = [r["k"] for _, r in udp_run.merged.journals["controller-1"].get("/tick")]
    for s, e in w:
        if e > end:
            continue
        n = sum(s <= r["t_run_ns"] < e for r in drops)
        assert n <= (e - s) / setup.period_ns + 1.5, (s, e, n)
        inside = [k for k in computed
                  if s + setup.period_ns <= k * setup.period_ns < e - setup.period_ns]  # fmt: skip
        assert inside, (s, e)
        assert {k % 65536 for k in inside} <= dropped_seq, (s, e, sorted(inside))
    # Forwarded commands of vehicle 1 never fall inside a window: the plant-side raw log.
    logger = udp_run.merged.journals["logger"]
    t0 = logger.get("/start")[0][1]["t0_mono_ns"]
    speed = logger.get("/start")[0][1]["speed"]
    for t, r in raw_frames(logger):
        if r["side"] == "plant" and r["id"] == ids.COMMAND.can_id(1):
            cmd = frames.decode(r["id"], bytes.fromhex(r["data"]))
            k_t = cmd.seq * setup.period_ns
            # A command computed just before a window starts may arrive inside it.
            inside = (w[:, 0] + setup.period_ns <= k_t) & (k_t < w[:, 1] - setup.period_ns)
            assert not np.any(inside), (cmd.seq, (t - t0) * speed)


def test_detection_latency_is_within_deadline_plus_one_period(udp_run: RunOutcome) -> None:
    assert udp_run.merged is not None
    setup = udp_run.merged.result.setup
    bound = (setup.scenario.plant.deadline_periods + 1) * setup.period_ns / 1e9
    lat = udp_run.merged.bus["detection_latency_s"]["1"]
    assert lat["detected"] >= 1
    assert lat["max"] <= bound + 1e-9


def test_run_log_is_a_readable_nvsc_log(udp_run: RunOutcome) -> None:
    assert udp_run.log_path is not None
    meta = read_metadata(udp_run.log_path)
    assert meta["nvsc"]["source"] == "run" and meta["nvsc"]["transport"] == "can"
    topics = {m.topic for m in iter_messages(udp_run.log_path)}
    for t in ("/leader/state", "/vehicle/1/input", "/bus/raw", "/dos/drops", "/run/bus", "/plant/events",
              "/node/plant-1/timing", "/run/metrics"):  # fmt: skip
        assert t in topics, t
    # In log-time order in every chunk, indexes and statistics right, and every schema and
    # message one Foxglove parses (the bus log's own channels: raw frames, drops, bus figures).
    check = check_log(udp_run.log_path)
    assert check.problems == () and check.out_of_order == 0
    assert check.messages == sum(1 for _ in iter_messages(udp_run.log_path))


def test_zenoh_run_matches_the_simulation_whatever_a_foreign_session_puts(tmp_path: Path) -> None:
    """A foreign zenoh session on the run's router puts, once the run's frames flow, what no
    endpoint can read on each side (a foreign key, a 64-byte payload on a frame's key, an
    empty one): no node dies, each endpoint that got it counts it, the run is the
    simulation's."""
    from nvsc.campaigns.security import ForeignZenoh

    sets = ("scenario.duration_s=3", "metrics.window_s=[1.5,3]")
    sc = load_scenario("paper-dos", sets, env={})
    put = threading.Event()
    foreign: list[ForeignZenoh] = []

    def junk(bus: BusSpec) -> None:
        def run() -> None:
            f = ForeignZenoh(bus)
            foreign.append(f)
            state = ids.VEHICLE_STATE.can_id(2)
            while not put.is_set():
                got = f.recv(0.5)
                if got is not None and got[1] == state:  # the run is on (not just hellos)
                    f.send_raw("ctrl")
                    f.send_raw("plant")
                    put.set()

        threading.Thread(target=run, daemon=True).start()

    sup = Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("zenoh"), speed=0.5,
                     workdir=tmp_path / "journals", on_bus=junk)  # fmt: skip
    try:
        out = sup.run(tmp_path / "run.mcap")
    finally:
        put.set()
        for f in foreign:
            f.close()
    assert put.is_set()
    _assert_close_to_simulation(out, _sim("paper-dos", sets))
    assert out.merged is not None
    malformed = out.merged.bus["rx_malformed"]
    assert sum(malformed.values()) >= 2, malformed  # at least the logger's, both sides


def test_zim_over_a_bus_loses_the_gap_as_in_simulation(tmp_path: Path) -> None:
    # 12 s: zero input has lost 2 m of vehicle 1's gap against hold by then (simulation:
    # 4.48 m against 6.49 m; the collision itself comes at 11.7 s for vehicle 2, in 16 s).
    sets = ("scenario.duration_s=12", "metrics.window_s=[6,12]")
    sim = _sim("paper-dos-zim", sets)
    assert sim["min_gap_m"]["1"] < _sim("paper-dos", sets)["min_gap_m"]["1"] - 1.5
    # Speed 1: a late frame is one more zero-input period, which only loses more of the gap.
    out = _run("paper-dos-zim", sets, BusSpec.local("can", "udp_multicast"), 1.0, tmp_path)
    assert out.merged is not None
    # Zero input on timeout loses the gap behind vehicle 1 that hold keeps: in the simulation
    # 4.48 m against hold's 6.49 m of 7 m, and vehicle 2 collides at 11.7 s. A bus run, whose
    # late frames differ from run to run, collided or came within 3 m on a quiet machine and
    # kept 4.58 m in one CI run without a collision. What holds whatever the timing: zero
    # input loses at least 1 m more of vehicle 1's gap than hold does.
    hold_gap = _sim("paper-dos", sets)["min_gap_m"]["1"]
    gap = out.merged.metrics["min_gap_m"]["1"]
    # One CI run kept hold's gap to the digit (6.4869 m): what the run did is in the message.
    b = out.merged.bus
    why = {"gap": gap, "hold_gap": hold_gap, "dead": [d.name for d in out.dead],
           "ticks": out.merged.metrics.get("ticks_logged"), "dropped": b.get("frames_dropped"),
           "real_time": b.get("real_time")}  # fmt: skip
    assert out.merged.metrics["collided"] or gap < hold_gap - 1.0, why


def test_killed_controller_plant_holds_and_run_reports_it(tmp_path: Path) -> None:
    # The supervisor kills it at 1.5 s of run time (a [[kills]] entry: on the run's own clock,
    # whatever the start-up took on a loaded machine).
    sets = ("scenario.duration_s=3", "metrics.window_s=[1.5,3]", "dos.links=[]",
            'kills=[{node="controller-3", at_s=1.5}]')  # fmt: skip
    out = _run("paper-dos", sets, BusSpec.local("can", "udp_multicast"), 0.5, tmp_path)
    assert [d.name for d in out.dead] == ["controller-3"]
    assert out.dead[0].returncode == -9
    assert out.merged is not None and out.log_path is not None
    res = out.merged.result
    # The controller's journal may lack its last chunk (it was killed): the plant's is
    # the witness of the last command that arrived.
    rx = [r["k"] for _, r in out.merged.journals["plant-3"].get("/tick") if r["rx"]]
    last = max(rx)
    assert last < len(res.t_ns) - 50, "the controller died before the end"
    assert last - int(np.flatnonzero(out.merged.has_ctrl[:, 2]).max()) <= 60
    deadline = res.setup.scenario.plant.deadline_periods
    assert res.hold[last + deadline + 2 :, 2].all(), "plant 3 must time out and hold"
    held = res.u_applied[last + deadline + 2 :, 2]
    assert np.all(held == held[0])
    # The log is complete: finished, with every topic readable.
    assert read_metadata(out.log_path)["nvsc"]["dead_nodes"] == "controller-3"
    n = sum(1 for _ in iter_messages(out.log_path, ["/vehicle/3/input"]))
    assert n == len(res.t_ns)


# Placements in the bus tests: side is nvsc run's default (the CLI's bus runs), a host process
# of six nodes is in test_multihost.py, vehicle is here.
def test_a_kill_in_a_shared_process_kills_every_node_it_hosts(tmp_path: Path) -> None:
    sets = ("scenario.duration_s=3", "metrics.window_s=[1.5,3]", "dos.links=[]",
            'kills=[{node="controller-3", at_s=1.5}]')  # fmt: skip
    out = _run("paper-dos", sets, BusSpec.local("can", "udp_multicast"), 0.5, tmp_path,
               placement="vehicle")  # fmt: skip
    assert [k.node for k in out.kills] == ["controller-3"]
    assert sorted(d.name for d in out.dead) == ["controller-3", "plant-3"]
    assert all(d.returncode == -9 for d in out.dead)
    assert out.merged is not None
    # The other vehicles' hosts ran to the end.
    assert out.merged.journals["plant-1"].complete
    assert out.merged.journals["plant-1"].get("/tick")[-1][1]["k"] == 299


@pytest.mark.parametrize("placement", ["vehicle", "single"])
def test_restart_is_refused_where_a_controller_shares_its_process(
    tmp_path: Path, placement: str
) -> None:
    sc = load_scenario("paper-dos", SHORT, env={})
    sup = Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("can", "udp_multicast"),
                     restart=True, placement=placement, workdir=tmp_path)  # fmt: skip
    with pytest.raises(NvscError, match=f"--placement {placement} a controller's process also "
                       r"runs the .*plant.* use --placement node, side or cores"):  # fmt: skip
        sup.run(None)
    assert not list(tmp_path.glob("*.mcap"))  # refused before any node started


def test_restart_refusals_follow_the_placements() -> None:
    from nvsc.runtime.placement import PLACEMENTS, restart_refusal

    setup = build_setup(load_scenario("paper-dos", SHORT, env={}))
    allowed = {p for p in PLACEMENTS if restart_refusal(p, setup) is None}
    assert allowed == {"node", "side", "cores"}


def test_one_receiver_state_attacks_need_the_per_vehicle_layout(tmp_path: Path) -> None:
    sets = ("dos.links.0.link=state", "dos.links.0.receiver=2", 'bus.layout="shared"')
    sc = load_scenario("paper-dos", sets, env={})
    with pytest.raises(ConfigError, match=r"dos\.links\.0\.receiver: attacking one "
                       r"controller's reception needs bus\.layout = per-vehicle"):  # fmt: skip
        Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("can", "virtual"))
    # auto: per-vehicle even on zenoh (whose auto is otherwise shared), with the link's channel.
    bus = BusSpec.local("zenoh").for_run("auto", 5, ((2, 3),))
    assert bus.layout == "per-vehicle" and bus.channels()[-1] == "ctrl/2@3"
    assert bus.heard_on(2, 3) == "ctrl/2@3" and bus.heard_on(2, 4) == "ctrl/2"
    with pytest.raises(NvscError, match=r"needs bus\.layout = per-vehicle"):
        BusSpec.local("zenoh").for_run("shared", 5, ((2, 3),))


def test_slow_bus_run_with_one_receivers_v2v_links_attacked_equals_the_simulation(
    tmp_path: Path,
) -> None:
    """V2V links attacked towards one controller (``dos.links.N.receiver``): controller 3
    misses vehicle 2's broadcast, controller 4 its own, each on a channel of its own that the
    proxy feeds apart; the other controllers hear them throughout. A slow bus run drops
    exactly those frames and equals the quantised simulation, which models such links."""
    sets = (*ACCELERATING,
            'dos.links=[{vehicle=2, link="state", receiver=3, schedule="windows", '
            'windows=[[0.2,0.4]]}, {vehicle=4, link="state", receiver=4, schedule="windows", '
            "windows=[[0.3,0.5]]}]")  # fmt: skip
    setup = build_setup(load_scenario("paper-nodos", (*sets, "bus.quantise=true"), env={}))
    blocked = setup.state_blocked_for()
    assert sorted(blocked) == [(3, 2), (4, 4)] and all(b.sum() == 20 for b in blocked.values())
    out = _run("paper-nodos", sets, BusSpec.local("can", "virtual"), 0.1, tmp_path)
    assert out.merged is not None
    links = out.merged.bus["links"]
    # VehicleState and PlantStatus of each of the 20 ticks, on that link alone.
    assert links["state/2@3"]["dropped"] == 40 and links["state/4@4"]["dropped"] == 40
    assert links["state/2"]["dropped"] == links["state/4"]["dropped"] == 0
    assert out.merged.bus["frames_dropped"] == 80

    def want(r: int, src: int, kk: int) -> int:
        """The tick of ``src``'s state controller ``r`` uses in the simulation at ``kk``: the
        last one before the window on an attacked link, else this tick's."""
        act = blocked.get((r, src))
        return kk if act is None else int(np.flatnonzero(~act[: kk + 1])[-1])

    k = _first_heard_otherwise(out, _first_miss(out, stale_ok=True), want)
    assert k >= 60, f"a late frame at tick {k} even at speed 0.1"
    ref, plain = _equals_the_quantised_simulation(out, setup, k, sets[:-1])
    # Both attacks mattered (vehicles 3 and 4).
    for v in (3, 4):
        assert np.abs(plain.u_applied[:k, v - 1] - ref.u_applied[:k, v - 1]).max() > 1e-3, v


def test_a_node_whose_journal_is_cut_short_is_reported(tmp_path: Path) -> None:
    from nvsc.runtime.journal import Journal, read_journal
    from nvsc.runtime.supervisor import _Child

    sc = load_scenario("paper-nodos", SHORT, env={})
    sup = Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("can", "virtual"))
    good, cut = _Child("logger", 0), _Child("plant", 1)
    sup.children = [good, cut]
    j = Journal(tmp_path / "a.mcap", {"role": "logger"})
    j.write("/raw", 1, {"k": 0})
    j.close()
    raw = (tmp_path / "a.mcap").read_bytes()
    (tmp_path / "b.mcap").write_bytes(raw[: len(raw) // 2] + b"\xff" * 40)
    journals = {"logger": read_journal(tmp_path / "a.mcap"),
                "plant-1": read_journal(tmp_path / "b.mcap")}  # fmt: skip
    errs = sup._journal_errors(journals, [])
    assert len(errs) == 1 and errs[0].startswith("plant-1: its journal is cut short")
    assert sup._journal_errors({"logger": journals["logger"]}, [])[0].startswith("plant-1: its jo")


def test_a_runaway_stops_every_node_of_a_bus_run(tmp_path: Path) -> None:
    # A 200 ms period is beyond the sampled loop's stability (checks off): the loop runs
    # away within seconds of a 20 s scenario, in the simulation and on the bus alike.
    sets = ("timing.control_period_s=0.2", "timing.check_sampling=false",
            "scenario.duration_s=20", "metrics.window_s=[0,20]")  # fmt: skip
    setup = build_setup(load_scenario("paper-nodos", sets, env={}))
    # The bus's rounding (bus.quantise) moves the runaway from vehicle 3 at 1.2 s to
    # vehicle 2 at 2.4 s: the bus run is held to the simulation that models it.
    sim = simulate(build_setup(load_scenario("paper-nodos", (*sets, "bus.quantise=true"), env={})))
    assert sim.diverged is not None and sim.diverged.t_s < 5.0
    out = _run("paper-nodos", sets, BusSpec.local("can", "virtual"), 1.0, tmp_path)
    assert not out.dead and not out.journal_errors, (out.dead, out.journal_errors)
    assert out.stopped_by is not None and out.stopped_by.node.startswith("plant-")
    assert out.merged is not None
    d = out.merged.metrics["diverged"]
    assert d is not None and d["vehicle"] == sim.diverged.vehicle, (d, sim.diverged)
    assert abs(d["t_s"] - sim.diverged.t_s) <= setup.period_ns * 1e-9 + 1e-9, (d, sim.diverged)
    # Every node stopped with it: no journal has ticks a second past the stop.
    period_s = setup.period_ns * 1e-9
    for name, jd in out.merged.journals.items():
        ticks = jd.get("/tick")
        if ticks:
            last_s = max(r["k"] for _, r in ticks) * period_s
            assert last_s <= out.stopped_by.run_s + 1.0, (name, last_s, out.stopped_by)


def test_a_forger_with_the_crc_and_a_guessed_counter_is_detected_and_held_off(
    tmp_path: Path,
) -> None:
    """No MAC: an outside sender (python-can's own can.Bus on the plant side) answers each of
    20 genuine commands of vehicle 2 at once with a forgery for the next tick: CRC from the
    DBC, counter and sequence guessed right, 20 m/s^2 more. Two valid frames for one tick are
    an intrusion alert whichever comes first; the link is then treated as attacked."""
    import can

    from transport.receiver import ATTACK_TICKS

    bus = BusSpec.local("can", "udp_multicast").for_run("per-vehicle", 5)
    cid = ids.COMMAND.can_id(2)
    wire = ids.COMMAND.base_id  # vehicle 2's channel carries it at the channels' identifier
    forged_seqs: list[int] = []

    def forge(sup: Supervisor) -> None:
        cfg = bus.can_config("plant/2")
        with can.Bus(interface=cfg["interface"], channel=cfg["channel"], port=cfg["port"],
                     hop_limit=0) as b:  # fmt: skip
            seen = 0
            t_end = time.monotonic() + 90
            while len(forged_seqs) < 20 and time.monotonic() < t_end:
                m = b.recv(0.5)
                # python-can loops this endpoint's own frames back (channel None): answer
                # only the run's frames (its endpoints tag theirs).
                if m is None or m.arbitration_id != wire or m.channel is None:
                    continue
                seen += 1
                if seen < 150:  # into the run (about 1.5 s)
                    continue
                c = frames.decode(cid, bytes(m.data))
                assert isinstance(c, frames.Command)
                f = frames.Command(2, (c.seq + 1) % 65536, c.u_mps2 + 20.0, (c.alive + 1) % 16)
                b.send(can.Message(arbitration_id=wire, data=frames.encode(f)[1],
                                   is_extended_id=False))  # fmt: skip
                forged_seqs.append(f.seq)

    # 3.5 s: the forgeries go out at 1.5-1.7 s, the link is attacked for ATTACK_TICKS after.
    sets = ("scenario.duration_s=3.5", "metrics.window_s=[1.5,3.5]")
    out = _run("paper-dos", sets, bus, 0.5, tmp_path, forge)
    assert out.merged is not None and not out.dead and len(forged_seqs) == 20
    link = out.merged.bus["links"]["command/2"]
    assert link["conflict"] >= 1 and link["quarantined"] > 0, link
    m = out.merged.metrics
    assert not m["collided"] and m["diverged"] is None
    # A forgery was applied at most once per alert (it beat the genuine frame of its tick).
    j = out.merged.journals
    sent = {r["k"]: r["u"] for _, r in j["controller-2"].get("/tick")}
    wrong = [r["k"] for _, r in j["plant-2"].get("/tick")
             if r["rx"] and abs(r["u_rx"] - float(quant.command(np.array(sent[r["k"]])))) > 1e-9]  # fmt: skip
    assert len(wrong) <= link["conflict"], (wrong, link)
    # The plant held while the link was attacked, and reported it (the controller froze).
    hold = out.merged.result.hold[:, 1]
    assert hold.sum() >= ATTACK_TICKS // 2, int(hold.sum())
    kinds = [e["kind"] for _, e in j["plant-2"].get("/event")]
    assert "intrusion" in kinds


def _pid_bytes_of(sups: list[Supervisor], node: str) -> list[int]:
    """Process id (mod 256) of the process that runs ``node`` of the run ``sups`` holds
    once it exists (an attacker on the host reads it off /proc; nodes forked from the
    run's fork server share its command line, so here it is read off the supervisor)."""
    for sup in sups:
        for c in list(sup.children):
            if c.name == node and c.proc is not None:
                return [c.proc.pid % 256]
    return []


def test_forged_hellos_and_start_frames_are_ignored_and_named(tmp_path: Path) -> None:
    """Before the start a forger on plant 1's channel announces a node the run does not have,
    announces plant 1 from another process, and sends a start an hour away: the run starts
    at the supervisor's time zero, with every genuine node, and names what it ignored."""
    sets = ("scenario.duration_s=1.5", "metrics.window_s=[0.75,1.5]")
    sc = load_scenario("paper-dos", sets, env={})
    setup = build_setup(sc)
    started = threading.Event()
    sent = {"n": 0}
    genuine_pid: list[int] = []  # plant 1's pid byte: the forger's differs
    sups: list[Supervisor] = []

    def forge(bus: BusSpec) -> None:
        def run() -> None:
            port = open_transport("can", **bus.can_config(bus.channel("plant", 1)))
            try:
                while not started.is_set() and sent["n"] < 2000:
                    if not genuine_pid:  # as an attacker on this host would (/proc)
                        genuine_pid.extend(_pid_bytes_of(sups, "plant-1"))
                    port.send_frame(frames.NodeHello(frames.ROLES["plant"], 9, 0, 1))
                    if genuine_pid:
                        forged = (genuine_pid[0] + 1) % 256
                        port.send_frame(frames.NodeHello(frames.ROLES["plant"], 1, 0, forged))
                    port.send_frame(frames.RunStart(time.time_ns() + 3600 * 10**9))
                    sent["n"] += 1
                    f = port.recv(0.05)
                    while f is not None:
                        if f.can_id == ids.RUN_START.can_id():
                            st = frames.decode(f.can_id, f.data)
                            if abs(st.t0_ns - time.time_ns()) < 10**10:  # type: ignore[union-attr]
                                started.set()
                        f = port.recv(0.0)
            finally:
                port.close()

        threading.Thread(target=run, daemon=True).start()

    sup = Supervisor(setup, dump_toml(sc), BusSpec.local("can", "udp_multicast"), speed=0.5,
                     workdir=tmp_path / "journals", on_bus=forge)  # fmt: skip
    sups.append(sup)
    out = sup.run(tmp_path / "run.mcap")
    assert started.is_set() and sent["n"] > 0
    assert out.merged is not None and not out.dead and not out.journal_errors
    assert out.foreign_hellos.get("plant-9", 0) > 0
    # Plant 1's genuine hellos made it ready; the forged ones (another process id) did not.
    forged = (genuine_pid[0] + 1) % 256
    assert f"plant-1 (pid byte {forged}, not {genuine_pid[0]})" in out.foreign_hellos
    starts = [jd.get("/start")[0][1] for name, jd in out.merged.journals.items()
              if name.startswith("plant")]  # fmt: skip
    # The forger was on plant 1's channel (per-vehicle): plant 1 heard and ignored its starts.
    assert out.merged.journals["plant-1"].get("/start")[0][1]["ignored_starts"] >= 1, starts
    # They started at the supervisor's time zero, not an hour from now.
    assert len({s["t0_unix_ns"] for s in starts}) == 1
    assert abs(starts[0]["t0_unix_ns"] - time.time_ns()) < 600 * 10**9
    assert not out.merged.metrics["collided"]


def test_without_the_mac_a_plausible_forged_start_voids_the_run_by_name(tmp_path: Path) -> None:
    """No MAC: a start 1 s ahead on plant 1's channel, before the supervisor's, is taken by
    plant 1; the run then refuses its figures and says why, in one line."""
    sc = load_scenario("paper-dos", ("scenario.duration_s=1", "metrics.window_s=[0.5,1]"),
                       env={})  # fmt: skip
    done = threading.Event()

    def forge(bus: BusSpec) -> None:
        def run() -> None:
            port = open_transport("can", **bus.can_config(bus.channel("plant", 1)))
            try:
                while not done.is_set():  # until the run ends
                    port.send_frame(frames.RunStart(time.time_ns() + 10**9))
                    port.recv(0.02)  # (what it hears does not matter)
            finally:
                port.close()

        threading.Thread(target=run, daemon=True).start()

    sup = Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("can", "udp_multicast"),
                     speed=0.5, workdir=tmp_path / "journals", on_bus=forge)  # fmt: skip
    try:
        with pytest.raises(
            NvscError, match=r"a forged RunStart: plant-1 started at another time zero.*e2e\.mac"
        ):
            sup.run(tmp_path / "run.mcap")
    finally:
        done.set()


def test_with_the_mac_a_plausible_forged_start_and_hello_are_refused(tmp_path: Path) -> None:
    """e2e.mac: the forger sends plant 1's hello with the right process id byte but no MAC,
    and a start 2 s ahead (within the plausible window) with a made-up authenticator: the
    hello makes nothing ready and is named, the start is ignored, the run starts at the
    supervisor's time zero."""
    key_file = tmp_path / "run.key"
    key_file.write_bytes(bytes(range(1, 33)))
    key_file.chmod(0o600)
    sets = ("scenario.duration_s=1", "metrics.window_s=[0.5,1]", "e2e.mac=true",
            f'e2e.mac_key_file="{key_file}"')  # fmt: skip
    sc = load_scenario("paper-dos", sets, env={})
    setup = build_setup(sc)
    started = threading.Event()
    forged_t0: list[int] = []
    sups: list[Supervisor] = []

    def forge(bus: BusSpec) -> None:
        def run() -> None:
            port = open_transport("can", **bus.can_config(bus.channel("plant", 1)))
            try:
                while not started.is_set() and len(forged_t0) < 2000:
                    pid = _pid_bytes_of(sups, "plant-1")
                    if pid:
                        port.send_frame(frames.NodeHello(frames.ROLES["plant"], 1, 0, pid[0]))
                    t0 = time.time_ns() + 2 * 10**9
                    port.send_frame(frames.RunStart(t0))
                    port.send_frame(frames.RunStartAuth(0xDEADBEEF))
                    forged_t0.append(t0)
                    f = port.recv(0.05)
                    while f is not None:
                        if f.can_id == ids.RUN_AUTH.can_id():
                            started.set()  # the supervisor's start went out
                        f = port.recv(0.0)
            finally:
                port.close()

        threading.Thread(target=run, daemon=True).start()

    sup = Supervisor(setup, dump_toml(sc), BusSpec.local("can", "udp_multicast"), speed=0.5,
                     workdir=tmp_path / "journals", on_bus=forge)  # fmt: skip
    sups.append(sup)
    out = sup.run(tmp_path / "run.mcap")
    assert started.is_set() and forged_t0
    assert out.merged is not None and not out.dead and not out.journal_errors
    assert out.foreign_hellos.get("plant-1 (no valid MAC)", 0) > 0, out.foreign_hellos
    st = out.merged.journals["plant-1"].get("/start")[0][1]
    assert st["ignored_starts"] >= 1
    assert min(abs(st["t0_unix_ns"] - t) for t in forged_t0) > 0  # not a forged time zero
    starts = {jd.get("/start")[0][1]["t0_unix_ns"] for jd in out.merged.journals.values()}
    assert len(starts) == 1 and not out.merged.metrics["collided"]


def test_per_vehicle_channels_carry_their_vehicles_frames_only(udp_run: RunOutcome) -> None:
    """bus.layout per-vehicle: each channel carries one vehicle's command and broadcast (3
    frames a period), not the platoon's, and the nodes heard their channels only."""
    assert udp_run.merged is not None
    n_ticks = udp_run.merged.result.setup.n_ticks
    control = {ids.NODE_HELLO.can_id(), ids.RUN_START.can_id()}
    for _, r in raw_frames(udp_run.merged.journals["logger"]):
        side, _, v = r["channel"].partition("/")
        assert side == r["side"]
        if r["id"] in control:
            continue
        kind, of = ids.lookup(r["id"])
        assert of == int(v), r  # the leader's frames (vehicle 0) on the leader's channels
        assert int(v) > 0 or kind in (ids.LEADER_STATE, ids.LEADER_REF), r
    load = udp_run.merged.bus["bus_load"]
    for side in ("ctrl", "plant"):
        assert load[side]["channels"] == 6, load
        assert sorted(load[side]["per_channel"]) == [f"{side}/{v}" for v in range(6)]
        assert max(load[side]["per_channel"].values()) == load[side]["busiest"]["share_of_500kbit"]
    # ctrl/v: Command_v and the broadcast of v, 3 a period, and the run-control frames.
    top = load["ctrl"]["busiest"]
    assert 3 * n_ticks * 0.95 <= top["frames"] <= 3 * n_ticks + 100, top


def test_a_platoon_beyond_the_dbcs_32_followers_runs_on_per_vehicle_channels(
    tmp_path: Path,
) -> None:
    """33 followers: the shared CAN layout cannot carry them (its DBC lists 32); per-vehicle
    channels reuse the identifiers, so the run goes and tracks the quantised simulation."""
    n = 33
    sets = ("scenario.duration_s=0.3", "metrics.window_s=[0.15,0.3]", f"platoon.n_followers={n}",
            "platoon.initial_position_error_m=[]", "platoon.initial_velocity_error_mps=[]",
            "timing.check_sampling=false")  # fmt: skip
    # Speed 0.05: 67 nodes on one scheduler thread (python-can virtual) need the time (0.1
    # was enough alone, not always beside other tests).
    out = _run("paper-nodos", sets, BusSpec.local("can", "virtual"), 0.05, tmp_path)
    assert out.merged is not None and not out.dead, out.dead
    assert out.merged.bus["bus_load"]["plant"]["channels"] == n + 1
    heard = out.merged.bus["links"][f"command/{n}"]
    assert heard["accepted"] >= 0.9 * heard["sent"] > 0, heard
    sim = simulate(build_setup(load_scenario("paper-nodos", (*sets, "bus.quantise=true"), env={})))
    # Exact until the first late frame (a shared machine may bring one early, on 67 nodes of
    # one thread), close after it.
    k = _first_miss(out)
    res = out.merged.result
    assert np.abs(res.x[:k] - sim.x[:k]).max(initial=0.0) < 1e-9
    assert np.abs(res.x[:, :, 0] - sim.x[:, :, 0]).max() < 0.01


def test_with_the_mac_no_forged_command_or_state_pair_is_applied(tmp_path: Path) -> None:
    """e2e.mac on, udp_multicast: an outside sender without the keys (python-can's own
    can.Bus on vehicle 2's controller-side channel) answers each of vehicle 2's genuine
    pairs with a forged pair for the next tick (5 m ahead, CRC from the DBC, counter right,
    a made-up authenticator) and each genuine command with a forged one (+20 m/s^2, CRC and
    counter right). None is applied, every one raises an alert, nobody collides."""
    import can

    key_file = tmp_path / "run.key"
    key_file.write_bytes(bytes(range(32)))
    key_file.chmod(0o600)
    bus = BusSpec.local("can", "udp_multicast").for_run("per-vehicle", 5)
    wire_status, wire_cmd = ids.PLANT_STATUS.base_id, ids.COMMAND.base_id
    sent = {"pairs": 0, "commands": 0}

    def forge(sup: Supervisor) -> None:
        ctrl, plant = bus.can_config("ctrl/2"), bus.can_config("plant/2")
        with (can.Bus(interface="udp_multicast", channel=ctrl["channel"], port=ctrl["port"],
                      hop_limit=0) as bc,
              can.Bus(interface="udp_multicast", channel=plant["channel"], port=plant["port"],
                      hop_limit=0) as bp):  # fmt: skip
            t_end = time.monotonic() + 90  # a bound against hanging, not a claim of speed
            last_state: bytes | None = None
            while min(sent.values()) < 30 and time.monotonic() < t_end:
                for b in (bc, bp):
                    m = b.recv(0.01)
                    if m is None or m.channel is None:  # its own frames, looped back
                        continue
                    if b is bc and m.arbitration_id == ids.VEHICLE_STATE.base_id:
                        last_state = bytes(m.data)
                    elif b is bc and m.arbitration_id == wire_status and last_state:
                        st = frames.decode(ids.PLANT_STATUS.can_id(2), bytes(m.data), last_state)
                        xs = frames.decode(ids.VEHICLE_STATE.can_id(2), last_state)
                        assert isinstance(st, frames.PlantStatus)
                        assert isinstance(xs, frames.VehicleState)
                        t = (st.tick + 1) % 65536
                        fake = frames.VehicleState(2, xs.p_m + 5.0, xs.v_mps, xs.a_mps2,
                                                   tag=t % 4)  # fmt: skip
                        fst = frames.PlantStatus(2, st.hold, st.last_seq, st.u_applied_mps2,
                                                 tick=t, valid=st.valid, alive=(st.alive + 1) % 16)  # fmt: skip
                        (_, d1), (_, d2) = frames.encode_pair(fake, fst)
                        _, d3 = frames.encode(frames.VehicleAuth(2, t, 0x123456789ABC))
                        for wid, d in ((ids.VEHICLE_STATE.base_id, d1), (wire_status, d2),
                                       (ids.VEHICLE_AUTH.base_id, d3)):  # fmt: skip
                            bc.send(can.Message(arbitration_id=wid, data=d, is_extended_id=False))
                        sent["pairs"] += 1
                    elif b is bp and m.arbitration_id == wire_cmd:
                        c = frames.decode(ids.COMMAND.can_id(2), bytes(m.data))
                        assert isinstance(c, frames.Command)
                        f = frames.Command(2, (c.seq + 1) % 65536, c.u_mps2 + 20.0,
                                           (c.alive + 1) % 16, mac=c.mac)  # fmt: skip
                        bp.send(can.Message(arbitration_id=wire_cmd, data=frames.encode(f)[1],
                                            is_extended_id=False))  # fmt: skip
                        sent["commands"] += 1

    sets = ("scenario.duration_s=2", "metrics.window_s=[1,2]", "e2e.mac=true",
            f'e2e.mac_key_file="{key_file}"')  # fmt: skip
    out = _run("paper-dos", sets, bus, 0.5, tmp_path, forge)
    assert out.merged is not None and not out.dead, out.dead
    assert min(sent.values()) >= 30, sent
    b = out.merged.bus
    m = out.merged.metrics
    assert not m["collided"] and m["diverged"] is None
    # Every forgery failed its MAC and raised an alert, at the plant and at both listeners.
    assert b["links"]["command/2"]["invalid_by_reason"]["mac"] >= sent["commands"] - 2
    assert b["links"]["state/2"]["invalid_by_reason"]["mac"] >= 2 * (sent["pairs"] - 2), (
        json.dumps(b["links"]["state/2"]),
        sent,
    )
    assert b["security"]["by_kind"].get("mac", 0) >= sent["commands"] + sent["pairs"] - 4
    assert set(b["security"]["by_link"]) == {"command/2", "state/2"}, b["security"]
    # Nothing forged was applied: the plant applied the controller's commands only, and the
    # controllers computed with vehicle 2's true positions only.
    j = out.merged.journals
    u_sent = {r["k"]: r["u"] for _, r in j["controller-2"].get("/tick")}
    wrong = [r["k"] for _, r in j["plant-2"].get("/tick") if r["rx"]
             and abs(r["u_rx"] - float(quant.command(np.array(u_sent[r["k"]])))) > 1e-9]  # fmt: skip
    assert not wrong
    p_true = {r["k"]: r["x"][0] for _, r in j["plant-2"].get("/tick")}
    for node in ("controller-2", "controller-3"):
        used = [(h[1], h[2]) for _, r in j[node].get("/tick") for h in r["heard"] if h[0] == 2]
        bad = [(k, p) for k, p in used if k in p_true and abs(p - p_true[k]) > 0.01]
        assert not bad, (node, bad[:5])
    # The alerts are in the log, on their channel.
    alerts = [
        msg for msg in iter_messages(tmp_path / "run.mcap") if msg.topic == "/security/alerts"
    ]
    assert alerts and {a.data["link"] for a in alerts} == {"command/2", "state/2"}
    # No key is in the log or a journal, raw or as hex.
    from transport import secoc

    run_key = key_file.read_bytes()
    secrets_ = [run_key] + [secoc.derive(run_key, link) for link in
                            ("command/2", "state/2", "state/0", "start", "hello/plant/2")]  # fmt: skip
    for f in [tmp_path / "run.mcap", *(tmp_path / "journals").glob("*")]:
        if f.is_file():
            blob = f.read_bytes()
            for k in secrets_:
                assert k not in blob and k.hex().encode() not in blob, f
