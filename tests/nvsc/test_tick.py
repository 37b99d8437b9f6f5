"""The tick core: one core per vehicle, as the bus nodes run it, talking through the DBC's
frames, computes bit for bit what the vectorised simulation computes with ``bus.quantise``.

This is the bus run's claim without the bus's timing: what a bus run adds to it is only when
frames arrive (tests/nvsc/runtime/test_bus_runs.py checks a slow run against it)."""

from __future__ import annotations

import numpy as np
import pytest

from nvsc.setup import build_setup
from nvsc.sim import simulate
from nvsc.tick import ControllerTick, PlantTick
from plants.deadline import DeadlineMonitor
from scenarios import load_scenario
from transport import frames, quant

SETS = ("scenario.duration_s=6", "metrics.window_s=[3,6]", "bus.quantise=true")


def _over_frames(name: str, sets: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Every vehicle's controller and plant as separate cores, in lockstep, exchanging
    encoded frames; commands of attacked ticks are dropped as the DoS proxy drops them."""
    setup = build_setup(load_scenario(name, sets, env={}))
    n, n_sub = setup.n, setup.n_sub
    pc = setup.scenario.plant
    attacked = setup.command_attacked()
    ctrls = [ControllerTick(setup, [i], quantise=True) for i in range(1, n + 1)]
    plants = [PlantTick(setup, [i - 1]) for i in range(1, n + 1)]
    monitors = [
        DeadlineMonitor.start(
            1, 0, pc.deadline_periods * setup.period_ns, pc.timeout_action, pc.substitute_value_mps2
        )
        for _ in range(n)
    ]
    x = [setup.x_init[i : i + 1].copy() for i in range(n)]
    states = [c.initial_state(quant.state(x[i])) for i, c in enumerate(ctrls)]
    u_prev = [0.0] * n
    lx = setup.leader.x[::n_sub][: setup.n_ticks]
    lf0 = setup.leader.f0[::n_sub][: setup.n_ticks]
    xs = np.empty((setup.n_ticks, n, 3))
    u_app = np.empty((setup.n_ticks, n))
    for k in range(setup.n_ticks):
        t_k = k * setup.period_ns
        # Leader and plants send their pairs; every controller decodes what it hears.
        sent = [frames.encode_pair(frames.LeaderState(*map(float, lx[k]), tag=k % 4),
                                   frames.LeaderRef(quant.f0(float(lf0[k])), k % 65536))]  # fmt: skip
        for i in range(n):
            m = monitors[i]
            seq = int(m.last_seq[0])
            sent.append(frames.encode_pair(
                frames.VehicleState(i + 1, *map(float, quant.state(x[i][0])), tag=k % 4),
                frames.PlantStatus(i + 1, bool(m.timed_out[0]), seq % 65536 if seq >= 0 else 0,
                                   float(np.clip(u_prev[i], *quant.APPLIED_LIMITS)),
                                   tick=k % 65536, valid=seq >= 0)))  # fmt: skip
        heard = [(frames.decode(*s), frames.decode(*st, companion=s[1])) for s, st in sent]
        x_heard = np.array([[h.p_m, h.v_mps, h.a_mps2] for h, _ in heard])  # type: ignore[union-attr]
        f0 = heard[0][1].f0_mps3  # type: ignore[union-attr]
        for i in range(n):
            own = heard[i + 1][1]
            assert isinstance(own, frames.PlantStatus)
            last_acc = k - ((k - own.last_seq) % 65536) if own.valid else -1
            c = ctrls[i]
            u_sent, _ = c.step(states[i], k, x_heard[i + 1][None, :], f0, c.sums(x_heard, None),
                               np.array([own.hold]), np.array([last_acc], np.int64),
                               np.array([own.u_applied_mps2]))  # fmt: skip
            cmd = frames.decode(*frames.encode(frames.Command(i + 1, k % 65536,
                                                              float(u_sent[0]), k % 16)))  # fmt: skip
            assert isinstance(cmd, frames.Command)
            m = monitors[i]
            if attacked[k, i]:
                u = m.update(t_k, np.zeros(1, np.bool_), np.zeros(1), 0)
            else:
                u = m.update(t_k, np.ones(1, np.bool_), np.array([cmd.u_mps2]), k)
            ahead = lx[k][None, :] if i == 0 else xs[k, i - 1][None, :]
            u = plants[i].actuate(k, u, m.timed_out, x[i], ahead)
            xs[k, i] = x[i][0]
            u_app[k, i] = u[0]
            x[i] = plants[i].advance(x[i], u, t_k)
            u_prev[i] = float(u[0])
    return {"x": xs, "u_applied": u_app}


@pytest.mark.parametrize("name", ["paper-dos", "paper-nodos", "sinusoidal-dos"])
def test_per_vehicle_cores_over_frames_equal_the_quantised_simulation(name: str) -> None:
    ref = simulate(build_setup(load_scenario(name, SETS, env={})))
    got = _over_frames(name, SETS)
    assert ref.diverged is None
    assert np.array_equal(got["x"], ref.x)
    assert np.array_equal(got["u_applied"], ref.u_applied)
    if name == "paper-dos":
        assert ref.hold.any(), "the attack must make a plant hold within the run"
