"""The whole-run kernel (:func:`nvsc.sim._run_kernel`): the same closed loop as the tick-by-tick
loop, bit for bit, on every shipped scenario it runs and on the cases that stress its paths."""

from __future__ import annotations

import numpy as np
import pytest

from nvsc.metrics import result_metrics
from nvsc.setup import build_setup
from nvsc.sim import kernel_unsupported, simulate
from scenarios import SCENARIOS, load_scenario

SHORT = ("scenario.duration_s=12", "metrics.window_s=[6,12]")
BIG = ("platoon.n_followers=40", "topology.kind=TPF", "platoon.initial_position_error_m=[]",
       "platoon.initial_velocity_error_mps=[]")  # fmt: skip
CASES = [(name, ()) for name in SCENARIOS] + [
    ("paper-dos", (*SHORT, 'plant.timeout_action="zero"')),
    (
        "paper-dos",
        (*SHORT, 'plant.timeout_action="substitute"', "plant.substitute_value_mps2=-1.5"),
    ),
    ("paper-dos", (*SHORT, 'controller.kind="linear"')),
    ("paper-dos", (*SHORT, "platoon.grade_profile=[[0,0],[100,2],[300,-1]]")),
    ("paper-dos", SHORT + BIG),
    ("emergency-braking-dos", (*SHORT, "disturbance.amplitude=0", "disturbance.noise=0")),
    # the plants' limits and fallback (PlantTick.actuate) in the kernel
    (
        "highway-fallback",
        (
            "dos.links.0.vehicle=5",
            "dos.links.1.vehicle=5",
            "plant.fallback.response_s=0",
            "plant.fallback.handback_s=0",
        ),
    ),
    ("highway-fallback", ('plant.timeout_action="hold"',)),
    ("highway-fallback", ("plant.fallback.radar_latency_s=0", "plant.fallback.radar_range_m=5")),
    (
        "emergency-braking-dos",
        (
            'plant.timeout_action="fallback"',
            "plant.jerk_limit_mps3=30",
            'dos.links.0.schedule="windows"',
            "dos.links.0.windows=[[9.5,12.5]]",
        ),
    ),
    ("paper-dos-zim", ("plant.accel_limits_mps2=[-3, 2]",)),
    # commands a delay fault makes late (nvsc.runtime.faults.commands_delayed_past_the_wait)
    (
        "paper-dos",
        (
            *SHORT,
            'faults=[{vehicle=3, link="command", mode="delay", delay_s=0.007, '
            'jitter_s=0.004, schedule="windows", windows=[[2, 6]]}]',
        ),
    ),
    ("paper-dos", (*SHORT, *BIG, 'plant.timeout_action="fallback"', "dos.links.0.vehicle=17")),
    # state links attacked: what the controllers hear, and the stale-measurement rule
    ("paper-dos", ('dos.links.0.link="state"', "dos.links.0.vehicle=3")),
    (
        "paper-dos",
        (
            *SHORT,
            'dos.links.0.link="state"',
            "dos.links.0.vehicle=3",
            "dos.links.0.period_s=0.03",
            "dos.links.0.duty_min=0.3",
            "dos.links.0.duty_max=0.4",
        ),
    ),
    ("paper-dos", (*SHORT, 'dos.links.0.link="state"', "controller.stale_rule=false")),
    (
        "paper-dos",
        (
            *SHORT,
            'dos.links.0.link="state"',
            "dos.links.0.vehicle=2",
            "controller.stale_state_periods=3",
            "controller.neighbour_timeout_s=0.05",
        ),
    ),
    (
        "paper-dos",
        (
            *SHORT,
            'dos.links=[{vehicle=1, link="state"}, {vehicle=4, link="command", '
            'schedule="windows", windows=[[3,5]]}]',
            'topology.kind="BD"',
        ),
    ),
    ("paper-dos", (*SHORT, *BIG, 'dos.links.0.link="state"', "dos.links.0.vehicle=20")),
    (
        "paper-dos",
        (
            "scenario.duration_s=6",
            "metrics.window_s=[3,6]",
            "platoon.n_followers=140",
            "topology.kind=TPF",
            "platoon.initial_position_error_m=[]",
            "platoon.initial_velocity_error_mps=[]",
            'dos.links.0.link="state"',
            "dos.links.0.vehicle=70",
        ),
    ),  # (rows of 141: numpy's pairwise sums' halves)
    ("paper-dos-zim", ('dos.links.0.link="state"',)),
    ("highway-fallback", ('dos.links.0.link="state"',)),
    # bus.quantise: what the controllers hear and send rounded as the DBC rounds
    ("paper-dos", ("bus.quantise=true",)),
    ("paper-dos", (*SHORT, "bus.quantise=true", 'dos.links.0.link="state"')),
    ("highway-fallback", ("bus.quantise=true",)),
    ("paper-dos", (*SHORT, *BIG, "bus.quantise=true")),
    # the leader's broadcast attacked: the last one heard, dead-reckoned by the rule
    ("paper-dos", ('dos.links.0.link="state"', "dos.links.0.vehicle=0")),
    (
        "paper-dos",
        (*SHORT, 'dos.links.0.link="state"', "dos.links.0.vehicle=0", "bus.quantise=true"),
    ),
    (
        "paper-dos",
        (
            *SHORT,
            'dos.links.0.link="state"',
            "dos.links.0.vehicle=0",
            "controller.stale_rule=false",
        ),
    ),
    (
        "paper-dos",
        (
            *SHORT,
            'dos.links=[{vehicle=0, link="state"}, {vehicle=2, link="state", '
            'schedule="random"}, {vehicle=3}]',
        ),
    ),
    # (from tick 0: a broadcast never heard, the scenario's initial state and f_0 = 0)
    (
        "paper-dos",
        (*SHORT, 'dos.links=[{vehicle=0, link="state", schedule="windows", windows=[[0,1.5]]}]'),
    ),
    # state pairs a delay fault makes late: used one and three ticks late (the latter with
    # the counter's refusals after its window), quantised, and with a drop on the same link
    (
        "paper-dos",
        (
            *SHORT,
            "bus.quantise=true",
            'faults=[{vehicle=2, link="state", mode="delay", delay_s=0.0135, '
            'schedule="windows", windows=[[1,3]]}, {vehicle=4, link="state", mode="delay", '
            'delay_s=0.032, schedule="windows", windows=[[2,2.5],[5,6]]}]',
        ),
    ),
    (
        "paper-dos",
        (
            *SHORT,
            'dos.links=[{vehicle=3, link="state", schedule="windows", windows=[[2,2.2]]}]',
            'faults=[{vehicle=3, link="state", mode="delay", delay_s=0.02, '
            'schedule="windows", windows=[[1,4]]}]',
        ),
    ),
]
ARRAYS = ("t_ns", "x0", "f0", "x", "u_cmd", "u_applied", "hold", "dropped", "frozen", "e", "eo",
          "fhat", "uhat", "u_d", "eta_norm", "f_true", "predicted", "gap_min", "contact_ns")  # fmt: skip


@pytest.mark.parametrize(("name", "sets"), CASES, ids=[f"{n}{'+' if s else ''}{i}"
                                                      for i, (n, s) in enumerate(CASES)])  # fmt: skip
def test_the_kernel_equals_the_tick_loop_bit_for_bit(name: str, sets: tuple[str, ...]) -> None:
    setup = build_setup(load_scenario(name, list(sets), env={}))
    loop = simulate(setup, kernel=False)
    if kernel_unsupported(setup) is not None:
        assert not simulate(setup).kernel
        with pytest.raises(ValueError, match="does not run"):
            simulate(setup, kernel=True)
        return
    fast = simulate(setup)
    assert fast.kernel and not loop.kernel
    for a in ARRAYS:
        assert np.array_equal(getattr(fast, a), getattr(loop, a)), a
    assert fast.diverged == loop.diverged
    m1, m2 = result_metrics(fast), result_metrics(loop)
    for m in (m1, m2):
        m.pop("wall_s", None)
        m.pop("real_time_factor", None)
    assert m1 == m2


def test_every_shipped_scenario_runs_in_the_kernel_and_the_rest_say_why() -> None:
    why = {n: kernel_unsupported(build_setup(load_scenario(n, [], env={}))) for n in SCENARIOS}
    assert all(w is None for w in why.values()), why
    q = build_setup(load_scenario("paper-dos", ["bus.quantise=true"], env={}))
    assert kernel_unsupported(q) is None
    st = build_setup(load_scenario("paper-dos", ['dos.links.0.link="state"'], env={}))
    assert kernel_unsupported(st) is None
    one = build_setup(load_scenario("paper-dos", ['dos.links.0.link="state"',
                                                  "dos.links.0.receiver=2"], env={}))  # fmt: skip
    assert kernel_unsupported(one) == (
        "state links attacked towards one controller (dos.links.N.receiver)")  # fmt: skip


def test_a_diverging_run_stops_at_the_same_tick_with_the_same_reason() -> None:
    setup = build_setup(load_scenario("paper-dos-zim", [], env={}))
    fast, loop = simulate(setup), simulate(setup, kernel=False)
    assert fast.kernel and fast.diverged is not None
    assert fast.diverged == loop.diverged
    assert len(fast.t_ns) == len(loop.t_ns) < setup.n_ticks


@pytest.mark.parametrize("kernel", [True, False])
def test_a_run_without_internals_has_the_same_metrics_and_keeps_a_third(kernel: bool) -> None:
    setup = build_setup(load_scenario("paper-dos", list(SHORT), env={}))
    full = simulate(setup, kernel=kernel)
    lean = simulate(setup, kernel=kernel, internals=False)
    for a in ("x", "u_cmd", "u_applied", "hold", "frozen", "predicted", "gap_min"):
        assert np.array_equal(getattr(full, a), getattr(lean, a)), a
    assert all(getattr(lean, a) is None for a in ("e", "eo", "fhat", "uhat", "u_d", "eta_norm",
                                                  "f_true"))  # fmt: skip
    m1, m2 = result_metrics(full), result_metrics(lean)
    for m in (m1, m2):
        m.pop("wall_s")
        m.pop("real_time_factor")
    assert m1 == m2

    def nbytes(r: object) -> int:
        return sum(getattr(r, a).nbytes for a in ARRAYS if getattr(r, a) is not None)

    assert nbytes(lean) < 0.4 * nbytes(full)


def test_a_run_without_internals_cannot_be_logged(tmp_path) -> None:
    from nvsc.mcaplog import write_simulation

    setup = build_setup(load_scenario("paper-dos", list(SHORT), env={}))
    lean = simulate(setup, internals=False)
    with pytest.raises(ValueError, match="without its internals"):
        write_simulation(tmp_path / "x.mcap", lean, result_metrics(lean), "")
