"""The run's real-time verdict from its bus figures (``bus.max_miss_rate``), and the
controller-to-plant latencies of a run over several hosts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nvsc.errors import LogError
from nvsc.recover import clock_offsets_of
from nvsc.runtime.clocksync import ClockOffset
from nvsc.runtime.journal import JournalData
from nvsc.runtime.merge import merge_run, real_time
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario


def _bus(rate: float, skipped: dict[str, int]) -> dict:
    return {"deadline_misses": {"count": 0, "rate": rate}, "skipped_controller_ticks": skipped}


@pytest.mark.parametrize(
    ("rate", "skipped", "held"),
    [
        (0.0, {"1": 0, "2": 0}, True),
        (0.001, {"1": 0}, True),  # at the bound: held
        (0.0010001, {"1": 0}, False),
        (0.0, {"1": 0, "2": 3}, False),  # a skipped tick alone is enough
        (0.5, {"1": 2}, False),
    ],
)
def test_real_time_is_held_within_the_miss_rate_and_without_skipped_ticks(
    rate: float, skipped: dict[str, int], held: bool
) -> None:
    rt = real_time(_bus(rate, skipped), 0.001)
    assert rt["held"] is held and (rt["why"] is None) is held
    assert rt["skipped_ticks"] == sum(skipped.values()) and rt["miss_rate"] == rate


def test_the_verdict_names_both_causes() -> None:
    rt = real_time(_bus(0.25, {"1": 2, "3": 1}), 0.001)
    assert rt["why"] == (
        "deadline misses 25.000 % of the commands the proxy let through "
        "(bus.max_miss_rate 0.1 %); 3 controller ticks skipped (woke a whole period late)"
    )


# -- controller-to-plant latencies across hosts -------------------------------------------


def _journals_of_a_simulation(plant_mono0: int, plant_unix_off: int, lat_ns: np.ndarray):
    """Plant and controller journals of a short simulated run, as the nodes write them, with
    the plants on a host whose monotonic clock starts ``plant_mono0`` ns later and whose Unix
    clock is ``plant_unix_off`` ns ahead; command ``k`` of vehicle ``v`` takes
    ``lat_ns[k, v]`` ns from its controller's send to its plant's receive."""
    sc = load_scenario("paper-dos", ["scenario.duration_s=0.5", "metrics.window_s=[0.25,0.5]"],
                       env={})  # fmt: skip
    setup = build_setup(sc)
    res = simulate(setup)
    t0_unix = 1_800_000_000_000_000_000
    mono0_a = 40_000_000_000  # the supervisor's host: monotonic at the run's time zero
    # The plants' host starts its run clock when its Unix clock says t0_unix, which is the
    # supervisor's t0_unix - plant_unix_off, so plant_unix_off earlier.
    mono0_b = mono0_a + plant_mono0 - plant_unix_off
    out = {}
    for v in range(1, setup.n + 1):
        ctrl, plant = [], []
        for k in range(setup.n_ticks):
            send = mono0_a + int(setup.tick_ns[k]) + 200_000
            # the receive, on the supervisor's clock, lat_ns after the send; on host B's
            # monotonic clock: shifted by its origin
            rx_b = send + int(lat_ns[k, v - 1]) - mono0_a + mono0_b + plant_unix_off
            ctrl.append((send, {"k": k, "u": float(res.u_cmd[k, v - 1]), "eo": [0.0] * 3,
                                "uhat": [0.0] * 3, "u_d": [0.0] * 3, "fhat": 0.0,
                                "eta_norm": 0.0, "frozen": False, "stale": [],
                                "send_mono_ns": send, "late_ns": 0}))  # fmt: skip
            plant.append((rx_b, {"k": k, "x": res.x[k, v - 1].tolist(),
                                 "u_applied": float(res.u_applied[k, v - 1]), "hold": False,
                                 "rx": True, "rx_mono_ns": rx_b, "late_ns": 0}))  # fmt: skip
        start_a = {"t0_unix_ns": t0_unix, "t0_mono_ns": mono0_a, "routers": ["a" * 32]}
        start_b = {"t0_unix_ns": t0_unix, "t0_mono_ns": mono0_b, "routers": ["b" * 32]}
        out[f"controller-{v}"] = JournalData(
            {"role": "controller", "index": str(v)},
            {"/start": [(mono0_a, start_a)], "/tick": ctrl},
            True,
        )
        out[f"plant-{v}"] = JournalData(
            {"role": "plant", "index": str(v)},
            {"/start": [(mono0_b, start_b)], "/tick": plant},
            True,
        )
    return setup, out


def test_latencies_across_hosts_are_put_on_the_supervisors_clock_by_the_measured_offset() -> None:
    rng = np.random.default_rng(3)
    lat = rng.integers(100_000, 900_000, size=(50, 5))
    setup, js = _journals_of_a_simulation(7 * 3600 * 10**9, 4_000_000, lat)
    offsets = {"host-b": ClockOffset("host-b", 4_000_000, 180_000, 16, "b" * 32)}
    m = merge_run(setup, js, 1.0, offsets)
    got = m.bus["latency_us"]
    assert got["n"] == lat.size
    assert got["p50"] == pytest.approx(np.percentile(lat, 50) / 1e3, abs=1e-3)
    assert got["p99"] == pytest.approx(np.percentile(lat, 99) / 1e3, abs=1e-3)
    assert got["max"] == pytest.approx(lat.max() / 1e3, abs=1e-3)
    lc = m.bus["latency_clock"]
    assert lc["cross_host_commands"] == lat.size and lc["uncertainty_us"] == 90.0
    assert lc["hosts"] == {f"plant-{v}": "host-b" for v in range(1, 6)}
    # Without the offsets the plants' host is unknown: its monotonic stamps are taken as the
    # supervisor host's, and the "latencies" are the two clocks' origins apart.
    raw = merge_run(setup, js, 1.0)
    assert raw.bus["latency_us"]["p50"] > 7 * 3600 * 1e6
    assert raw.bus["latency_clock"]["cross_host_commands"] == 0


def test_an_offset_measured_wrong_moves_cross_host_latencies_by_that_error() -> None:
    lat = np.full((50, 5), 300_000)
    setup, js = _journals_of_a_simulation(123_456_789, -2_500_000, lat)
    offsets = {"host-b": ClockOffset("host-b", -2_500_000 + 40_000, 80_000, 16, "b" * 32)}
    got = merge_run(setup, js, 1.0, offsets).bus["latency_us"]
    assert got["p50"] == pytest.approx(300.0 - 40.0, abs=1e-3)  # within rtt/2 = 40 us


def test_a_recovered_run_takes_the_offsets_its_run_json_recorded(tmp_path: Path) -> None:
    off = ClockOffset("host-b", -1_234, 90_000, 16, "b" * 32)
    run = json.loads(json.dumps({"clock_offsets": {"host-b": vars(off)}}))
    assert clock_offsets_of(run, tmp_path / "run.json") == {"host-b": off}
    # a run.json of an earlier version has no router id: the host is then never matched
    old = {"clock_offsets": {"host-b": {"host": "host-b", "offset_ns": 5, "rtt_ns": 8,
                                        "samples": 3}}}  # fmt: skip
    assert clock_offsets_of(old, tmp_path / "run.json")["host-b"].router_zid == ""
    for bad in ({"host-b": 3}, {"host-b": {"host": "host-b"}}):
        with pytest.raises(LogError, match=r"run\.json: clock_offsets\.host-b: "):
            clock_offsets_of({"clock_offsets": bad}, tmp_path / "run.json")


def test_a_command_a_fault_delayed_past_the_plants_wait_is_no_deadline_miss() -> None:
    """Commands the proxy altered on purpose (a ``[[faults]]`` delay, say) that the plant then
    lacked are the fault's doing, not a late bus: counted in ``faulted_ticks``, never in the
    misses that decide "real time not held". The same lacks without the proxy's record of
    the fault are misses."""
    from transport import frames

    setup, js = _journals_of_a_simulation(0, 0, np.full((50, 5), 300_000))
    late = range(10, 22)  # vehicle 2's commands of these ticks came after the plant's wait
    plant = js["plant-2"].topics["/tick"]
    for k in late:
        t, r = plant[k]
        plant[k] = (t, {**r, "rx": False})
    faults = []
    for k in late:
        cid, data = frames.encode(frames.Command(2, k, 0.5, k % 16))
        faults.append((0, {"id": cid, "t_run_ns": int(setup.tick_ns[k]) + 300_000,
                           "in": data.hex(), "out": [[cid, data.hex(), 12_000_000]]}))  # fmt: skip
    without = merge_run(setup, js, 1.0).bus
    js["proxy"] = JournalData({"role": "proxy"}, {"/fault": faults}, True)
    with_faults = merge_run(setup, js, 1.0).bus
    assert without["deadline_misses"]["per_vehicle"]["2"] == len(late)
    assert without["real_time"]["held"] is False
    dm = with_faults["deadline_misses"]
    assert dm["count"] == 0 and dm["faulted_ticks"] == len(late)
    assert with_faults["real_time"]["held"] is True
