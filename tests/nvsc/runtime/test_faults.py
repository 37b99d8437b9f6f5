"""The proxy's fault modes (pure logic) and one shortened bus run with corrupted and forged
commands: every altered frame is rejected, none is applied."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nvsc.errors import ConfigError
from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.faults import FLOOD_ID, FaultInjector
from nvsc.runtime.supervisor import Supervisor
from nvsc.setup import build_setup
from scenarios import dump_toml, load_scenario
from transport import frames, quant
from transport.base import RawFrame
from transport.receiver import CommandReceiver

NS = 1_000_000_000


def injector(spec: str) -> FaultInjector:
    sets = ["dos.links=[]", f'faults=[{{{spec}, vehicle=1, schedule="windows", windows=[[1,2]]}}]']
    return FaultInjector(build_setup(load_scenario("paper-dos", sets, env={})))


def cmd(k: int, u: float = 1.5) -> tuple[int, bytes]:
    return frames.encode(frames.Command(1, k, u, k % 16))


def test_outside_the_window_frames_pass_unchanged() -> None:
    inj = injector('mode="corrupt"')
    cid, d = cmd(50)
    (e,) = inj.process(cid, d, 0, round(0.5 * NS))
    assert (e.can_id, e.data, e.altered) == (cid, d, False)


def test_each_mode_does_what_it_says() -> None:
    t = round(1.5 * NS)
    cid, d = cmd(150)
    (e,) = injector('mode="delay", delay_s=0.004').process(cid, d, 1000, t)
    assert e.due_ns == 1000 + 4_000_000 and e.data == d
    assert len(injector('mode="duplicate", copies=3').process(cid, d, 0, t)) == 3
    (e,) = injector('mode="corrupt", bit_flips=3').process(cid, d, 0, t)
    flipped = sum(bin(a ^ b).count("1") for a, b in zip(e.data, d, strict=True))
    assert flipped == 3
    with pytest.raises(frames.CrcError):
        frames.decode(cid, e.data)
    ems = injector('mode="flood", flood_frames=5').process(cid, d, 0, t)
    assert sum(e.can_id == FLOOD_ID for e in ems) == 5 and ems[-1].data == d
    inj = injector('mode="reorder"')
    first = inj.process(cid, d, 0, t)
    assert first[0].data == b""  # held back, with a release timer
    cid2, d2 = cmd(151)
    assert [e.data for e in inj.process(cid2, d2, 0, t + 10_000_000)] == [d2, d]


def test_replay_and_forgeries_are_rejected_by_the_receiver() -> None:
    from plants.deadline import DeadlineMonitor

    for spec in ('mode="replay", replay_age_s=0.2', 'mode="forge", forge="counter"',
                 'mode="forge", forge="data_id"'):  # fmt: skip
        inj = injector(spec)
        rx = CommandReceiver(1, DeadlineMonitor.start(1, 0, 30_000_000, "hold"), max_delta=3)
        applied = []
        for k in range(100, 180):
            cid, d = cmd(k, u=1.0 + k / 1000)
            for e in inj.process(cid, d, 0, k * 10_000_000):
                c = rx.on_frame(RawFrame(e.can_id, e.data, 0), expect_seq=k)
                if c is not None:
                    applied.append((k, round(c.u_mps2, 2)))
            rx.tick(k * 10_000_000)
        want = [(k, round(float(quant.command(np.array([1.0 + k / 1000]))[0]), 2))
                for k in range(100, 180)]  # fmt: skip
        assert set(applied) <= set(want), spec  # only genuine commands, each for its tick
        if "replay" in spec:  # stale frames are not errors: every genuine command is used
            assert applied == want and rx.counts.stale > 0, spec
        elif "data_id" in spec:  # a CRC error every period: INVALID after two, the plant holds
            assert applied == want[:2] and rx.counts.sm_rejected == 78, spec
            assert rx.counts.crc == 80 and rx.state == "invalid", spec
        else:  # a forged counter with a valid CRC is a second valid frame for the tick:
            # an intrusion alert per tick, and the link is treated as attacked from the
            # first one on (nothing applied after the first genuine command)
            c = rx.counts
            assert applied == want[:1] and c.conflict == 80 and c.quarantined == 159, spec
            assert rx.status().hold, spec


STATE_MODES = ('mode="delay", delay_s=0.004, jitter_s=0.004', 'mode="duplicate", copies=3',
               'mode="reorder"', 'mode="corrupt", bit_flips=2', 'mode="replay", replay_age_s=0.2',
               'mode="forge", forge="counter"', 'mode="forge", forge="data_id"',
               'mode="flood", flood_frames=5')  # fmt: skip


@pytest.mark.parametrize("spec", STATE_MODES)
def test_state_link_faults_never_reach_a_controller(spec: str) -> None:
    """Every fault mode on vehicle 1's state pairs: what a controller's receiver uses is
    always the true state of the tick it claims, and each altered pair is counted."""
    import heapq

    from transport.receiver import StateReceiver

    sets = ["dos.links=[]", f'faults=[{{{spec}, vehicle=1, link="state", schedule="windows", '
            "windows=[[1,2]]}]"]  # fmt: skip
    inj = FaultInjector(build_setup(load_scenario("paper-dos", sets, env={})))
    rx = StateReceiver((1,))
    period = 10_000_000
    true_x: dict[int, tuple[float, float, float]] = {}
    due: list[tuple[int, int, int, bytes]] = []
    used: list[int] = []
    n = 0
    for k in range(90, 220):
        t = k * period
        x = (100.0 + 0.2 * k, 20.0 + 0.001 * k, 0.01 * (k % 7))
        true_x[k % 65536] = tuple(float(v) for v in quant.state(np.array(x)))
        pair = frames.encode_pair(frames.VehicleState(1, *true_x[k % 65536], k % 4),
                                  frames.PlantStatus(1, False, k, 0.5, k, True, k % 16))  # fmt: skip
        for cid, data in pair:
            for e in inj.process(cid, data, t, t):
                n += 1  # an empty emission is the release timer of a held frame, as in the proxy
                heapq.heappush(due, (e.due_ns, n, e.can_id, e.data))
        while due and due[0][0] < t + period // 2:  # what arrives within the sensor wait
            _, _, cid, data = heapq.heappop(due)
            data = data or inj.release(cid) or b""
            if data:
                h = rx.on_frame(RawFrame(cid, data, 0), k)
                if h is not None:
                    # The newest genuine state there is: this tick's, or a late one.
                    assert h.tick <= k and h.x == true_x[h.tick % 65536], (spec, k)
                    used.append(k)
        rx.end_period()
    c = rx.counts()["1"]
    assert inj.counts, spec
    outside = [k for k in range(90, 220) if not 100 <= k < 200]
    if 'forge="counter"' in spec:
        # A valid CRC with another counter for the same tick: two valid pairs for one tick,
        # an intrusion alert each; the link is then attacked until ATTACK_TICKS after the
        # last one, so nothing after the window is used within this test either.
        assert c["conflict"] >= 90 and set(range(90, 100)) <= set(used), (spec, c)
        # (The genuine pair of the first disputed tick came first and was used.)
        assert not [k for k in used if k > 100], (spec, used)
        return
    assert set(outside) - {200, 201, 202} <= set(used), (spec, c)  # untouched outside
    if "flood" in spec or "duplicate" in spec:  # copies are repeated, not errors
        assert c["crc"] + c["wrong_sequence"] + c["length"] == 0 and len(used) == 130, (spec, c)
    elif "delay" not in spec:
        assert c["invalid"] + c["stale"] > 0, (spec, c)


def test_valid_forgeries_need_a_mac() -> None:
    with pytest.raises(ConfigError, match=r"faults\.0\.forge"):
        load_scenario("paper-dos", ['faults=[{mode="forge", forge="valid", link="state"}]'],
                      env={})  # fmt: skip


def test_corrupted_and_forged_commands_over_a_bus_are_never_applied(tmp_path: Path) -> None:
    win = 'schedule="windows", windows=[[0.5,1.5]]'
    sets = ["scenario.duration_s=2", "metrics.window_s=[1,2]", "dos.links=[]",
            f'faults=[{{mode="corrupt", vehicle=2, {win}}}, '
            f'{{mode="forge", forge="counter", vehicle=3, {win}}}]']  # fmt: skip
    sc = load_scenario("paper-dos", sets, env={})
    sup = Supervisor(build_setup(sc), dump_toml(sc), BusSpec.local("can", "virtual"), speed=0.25,
                     threads=True, workdir=tmp_path)  # fmt: skip
    out = sup.run()
    assert out.merged is not None and not out.dead
    b = out.merged.bus
    # The proxy judges each frame by its receive time: a window's edge may move by a frame.
    assert set(b["faults"]) == {"corrupt", "forge"}
    assert all(98 <= n <= 102 for n in b["faults"].values()), b["faults"]
    assert b["links"]["command/2"]["invalid_by_reason"]["crc"] == b["faults"]["corrupt"]
    j = out.merged.journals
    for v in (2, 3):
        sent = {r["k"]: r["u"] for _, r in j[f"controller-{v}"].get("/tick")}
        for _, r in j[f"plant-{v}"].get("/tick"):
            if r["rx"]:
                assert abs(r["u_rx"] - round(sent[r["k"]], 2)) < 0.006, (v, r["k"])
    assert not out.merged.metrics["collided"]
