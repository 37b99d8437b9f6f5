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
                    applied.append((k, c.u_mps2))
            rx.tick(k * 10_000_000)
        want = [(k, float(quant.command(np.array([1.0 + k / 1000]))[0])) for k in range(100, 180)]
        assert [(k, round(u, 2)) for k, u in applied] == [(k, round(u, 2)) for k, u in want], spec
        assert rx.counts.invalid + rx.counts.stale > 0, spec


def test_faults_on_state_links_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"faults\.0\.link"):
        load_scenario("paper-dos", ['faults=[{mode="corrupt", link="state"}]'], env={})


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
    assert b["faults"] == {"corrupt": 100, "forge": 100}
    assert b["links"]["command/2"]["invalid_by_reason"]["crc"] == 100
    j = out.merged.journals
    for v in (2, 3):
        sent = {r["k"]: r["u"] for _, r in j[f"controller-{v}"].get("/tick")}
        for _, r in j[f"plant-{v}"].get("/tick"):
            if r["rx"]:
                assert abs(r["u_rx"] - round(sent[r["k"]], 2)) < 0.006, (v, r["k"])
    assert not out.merged.metrics["collided"]
