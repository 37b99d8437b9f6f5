"""The simulation's models of a bus run: DBC quantisation and attacks on state links."""

from __future__ import annotations

import numpy as np

from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario
from transport import frames, quant

SHORT = ("scenario.duration_s=6", "metrics.window_s=[3,6]")


def test_quantised_states_match_the_frame_codec() -> None:
    rng = np.random.default_rng(1)
    for x in rng.uniform([-1e4, -60, -30], [1e4, 60, 30], size=(200, 3)):
        f = frames.decode(*frames.encode(frames.VehicleState(1, *map(float, x))))
        assert np.allclose(quant.state(x), [f.p_m, f.v_mps, f.a_mps2], atol=1e-12)
    u = rng.uniform(-400, 400, 200)
    for v, q in zip(u, quant.command(u), strict=True):
        lo, hi = quant.COMMAND_LIMITS
        f = frames.decode(*frames.encode(frames.Command(1, 0, float(np.clip(v, lo, hi)), 0)))
        assert abs(f.u_mps2 - q) < 1e-9


def test_quantisation_changes_little_and_commands_sit_on_the_grid() -> None:
    exact = simulate(build_setup(load_scenario("paper-dos", SHORT, env={})))
    q = simulate(build_setup(load_scenario("paper-dos", (*SHORT, "bus.quantise=true"), env={})))
    assert np.allclose(np.round(q.u_cmd / 0.01) * 0.01, q.u_cmd, atol=1e-9)
    d = np.abs(exact.x[:, :, 0] - q.x[:, :, 0]).max()
    assert 0 < d < 0.05


def test_state_link_attack_leaves_controllers_with_stale_frames() -> None:
    sets = (*SHORT, "dos.links.0.link=state")
    # Without the stale-measurement rule the controller computes with the frozen sample.
    setup = build_setup(load_scenario("paper-dos", (*sets, "controller.stale_rule=false"), env={}))
    r = simulate(setup)
    blocked = setup.state_blocked()[:, 0]
    assert blocked.any()
    # No command is dropped, so no plant ever holds...
    assert not r.hold.any() and not r.dropped.any()
    # ...but vehicle 1's controller sees a frozen measurement: its error estimate E is
    # built from the last state it heard, which differs from the true one while blocked.
    true_e = r.x[:, 0, 0] - r.x0[:, 0] - setup.delta[0, 0]
    gap = np.abs(r.e[:, 0, 0] - true_e)
    assert gap[~blocked].max() < 1e-9
    assert gap[blocked].max() > 0.1
    # With the rule, the blocked ticks are exactly the predicted ones, the weights do not
    # move while predicting, and the predicted position stays near the true one.
    setup = build_setup(load_scenario("paper-dos", sets, env={}))
    r = simulate(setup)
    assert np.array_equal(r.predicted[:, 0], blocked)
    eta_moves = np.abs(np.diff(r.eta_norm[:, 0])) > 0
    assert not (eta_moves & blocked[1:]).any()
    pred_err = np.abs(r.e[:, 0, 0] - (r.x[:, 0, 0] - r.x0[:, 0] - setup.delta[0, 0]))
    assert pred_err[blocked].max() < 0.5 * gap[blocked].max()
