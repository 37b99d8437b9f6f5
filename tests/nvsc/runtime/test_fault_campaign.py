"""Every fault type over a bus: on the in-process bus (virtual CAN, node threads) and in a
shortened multi-process run (udp_multicast). Nothing altered is ever used: each plant applies
only its controller's commands for that tick, each controller only states its sources sent
for the tick it takes them as; every altered frame is counted."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from nvsc.campaigns import faults as rel
from nvsc.runtime.busspec import BusSpec
from nvsc.runtime.supervisor import RunOutcome, Supervisor
from nvsc.setup import RunSetup, build_setup
from scenarios import dump_toml, load_scenario

WIN = 'schedule="windows", windows=[[0.5,1.5]]'


def faults(link: str, modes: list[str]) -> str:
    items = [f'{{{m}, vehicle={v}, link="{link}", {WIN}}}' for v, m in enumerate(modes, 1)]
    return "faults=[" + ", ".join(items) + "]"


def run(tmp: Path, sets: list[str], iface: str = "virtual", speed: float = 0.5,
        seconds: float = 2.0, placement: str = "auto") -> tuple[RunOutcome, RunSetup]:  # fmt: skip
    base = [f"scenario.duration_s={seconds}", f"metrics.window_s=[{seconds / 2},{seconds}]",
            "dos.links=[]"]  # fmt: skip
    sc = load_scenario("paper-dos", [*base, *sets], env={})
    setup = build_setup(sc)
    sup = Supervisor(setup, dump_toml(sc), BusSpec.local("can", iface), speed=speed,
                     threads=iface == "virtual", workdir=tmp, placement=placement)  # fmt: skip
    out = sup.run()
    assert out.merged is not None and not out.dead, out.dead
    return out, setup


def check_nothing_invalid_used(
    out: RunOutcome, setup: RunSetup, collision_free: bool = True
) -> None:
    """Nothing invalid used; no collision unless states went missing (outside the paper's
    model: the NVSC has no rule for stale measurements, docs/design.md)."""
    assert out.merged is not None
    j = out.merged.journals
    for v in range(1, setup.n + 1):
        assert rel.applied_while_invalid_command(j, v) == 0, v
    assert rel.applied_while_invalid_state(j, setup) == 0
    if collision_free:
        assert not out.merged.metrics["collided"]


CMD_A = ['mode="delay", delay_s=0.004, jitter_s=0.004', 'mode="duplicate", copies=3',
         'mode="reorder"', 'mode="replay", replay_age_s=0.3', 'mode="flood", flood_frames=10']  # fmt: skip
CMD_B = ['mode="corrupt", bit_flips=1', 'mode="corrupt", bit_flips=8',
         'mode="forge", forge="counter"', 'mode="forge", forge="data_id"',
         'mode="forge", forge="valid"']  # fmt: skip
STATE_A = ['mode="delay", delay_s=0.004, jitter_s=0.004', 'mode="duplicate", copies=3',
           'mode="reorder"', 'mode="corrupt", bit_flips=2', 'mode="replay", replay_age_s=0.3']  # fmt: skip
STATE_B = ['mode="forge", forge="counter"', 'mode="forge", forge="data_id"',
           'mode="flood", flood_frames=10']  # fmt: skip


@pytest.fixture
def key_file(tmp_path: Path) -> str:
    f = tmp_path / "mac.key"
    f.write_bytes(os.urandom(32))
    f.chmod(0o600)  # a key other users can read is refused
    return str(f)


def test_command_faults_a_on_the_in_process_bus(tmp_path: Path) -> None:
    out, setup = run(tmp_path, [faults("command", CMD_A)])
    check_nothing_invalid_used(out, setup)
    b = out.merged.bus
    assert set(b["faults"]) == {"delay", "duplicate", "reorder", "replay", "flood"}
    lk = b["links"]
    assert lk["command/2"]["invalid_by_reason"]["repeated"] + lk["command/2"]["stale"] >= 90
    assert lk["command/4"]["stale"] >= 90  # every replayed frame is for another tick


def test_command_faults_b_with_the_mac_on_the_in_process_bus(tmp_path: Path, key_file: str) -> None:
    out, setup = run(tmp_path, [faults("command", CMD_B), "e2e.mac=true",
                                f'e2e.mac_key_file="{key_file}"'])  # fmt: skip
    check_nothing_invalid_used(out, setup)
    lk = out.merged.bus["links"]
    for v in (1, 2):
        assert lk[f"command/{v}"]["invalid_by_reason"]["crc"] >= 90, v
    # A forged counter comes right after the genuine command: the plant reads it in the same
    # tick (it drains what is queued before applying) and the MAC refuses it; read a tick
    # later it is stale. Either way never used, and no alert (it is not authentic).
    c3, why = lk["command/3"], lk["command/3"]["invalid_by_reason"]
    assert c3["stale"] + why["wrong_sequence"] + why["mac"] >= 90, c3
    assert c3["conflict"] == 0, c3
    assert lk["command/4"]["invalid_by_reason"]["crc"] >= 90
    assert lk["command/5"]["invalid_by_reason"]["mac"] >= 90  # valid CRC, counter, sequence
    # The receivers distrust the links with E2E errors: good frames are not used there
    # either. A frame that fails its MAC is dropped before the state machine (as SecOC
    # does): an alert, never an E2E error, so it cannot take the link down.
    assert all(lk[f"command/{v}"]["sm_rejected"] > 0 for v in (1, 2, 4)), lk
    assert lk["command/5"]["sm_rejected"] == 0, lk["command/5"]
    assert out.merged.bus["security"]["by_link"].get("command/5", 0) >= 90


def test_state_faults_on_the_in_process_bus(tmp_path: Path) -> None:
    out, setup = run(tmp_path, [faults("state", STATE_A)])
    check_nothing_invalid_used(out, setup, collision_free=False)
    lk = out.merged.bus["links"]
    # A held state comes after the next one: the pair tag still matches it with its status
    # (no broken pair), and it is used late (newer than the last used) or dropped as stale.
    assert lk["state/3"]["invalid"] == 0
    assert lk["state/3"]["late"] + lk["state/3"]["stale"] >= 90
    assert lk["state/4"]["invalid_by_reason"]["crc"] >= 90
    # About 100 replayed pairs: each that pairs is stale (or fails its CRC if it pairs with a
    # genuine half); one whose halves come more than a period apart on a loaded machine is
    # not paired at all and is dropped uncounted (87-95 seen on a quiet machine, 88 in CI).
    # What must hold exactly, that none is used, is checked above.
    assert lk["state/5"]["invalid_by_reason"]["crc"] + lk["state/5"]["stale"] >= 75
    out, setup = run(tmp_path / "b", [faults("state", STATE_B)])
    check_nothing_invalid_used(out, setup, collision_free=False)
    lk = out.merged.bus["links"]
    # The forged pair follows the genuine one (valid CRC, another counter, the same tick):
    # two valid pairs for one tick are an intrusion alert, and the link is then treated as
    # attacked: its pairs are not used (the controllers predict) until the alerts stop.
    s1 = lk["state/1"]
    assert s1["conflict"] >= 1 and s1["quarantined"] >= 90, s1
    assert out.merged.bus["security"]["by_link"].get("state/1", 0) >= 1
    assert lk["state/2"]["invalid_by_reason"]["crc"] >= 90


@pytest.mark.parametrize("placement", ["side", "vehicle", "node"])
def test_faults_of_every_kind_in_a_multi_process_run(
    tmp_path: Path, key_file: str, placement: str
) -> None:
    """udp_multicast, separate processes (in every placement: which nodes share one): a mix
    of command and state faults with the MAC."""
    sets = ['faults=[{mode="corrupt", vehicle=1, ' + WIN + '}, {mode="forge", forge="valid", '
            f"vehicle=2, {WIN}}}, {{mode=\"replay\", vehicle=3, link=\"state\", {WIN}}}, "
            f'{{mode="forge", forge="counter", vehicle=4, link="state", {WIN}}}, '
            f'{{mode="flood", flood_frames=10, vehicle=5, {WIN}}}]',
            "e2e.mac=true", f'e2e.mac_key_file="{key_file}"']  # fmt: skip
    out, setup = run(tmp_path, sets, iface="udp_multicast", speed=0.5, seconds=3.0,
                     placement=placement)  # fmt: skip
    assert json.loads((tmp_path / "run.json").read_text())["placement"] == placement
    check_nothing_invalid_used(out, setup, collision_free=False)
    lk = out.merged.bus["links"]
    assert lk["command/1"]["invalid_by_reason"]["crc"] >= 90
    assert lk["command/2"]["invalid_by_reason"]["mac"] >= 90
    assert lk["state/3"]["invalid"] + lk["state/3"]["stale"] >= 90, json.dumps(lk["state/3"])
    # With the MAC the forged pair (another counter) matches no authenticator: a MAC
    # failure at each controller that listens to vehicle 4, never a conflict.
    assert lk["state/4"]["invalid_by_reason"]["mac"] >= 90, json.dumps(lk["state/4"])
    assert lk["state/4"]["conflict"] == 0
