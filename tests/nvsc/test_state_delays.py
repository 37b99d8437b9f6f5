"""What ``nvsc simulate`` models of state pairs a ``delay`` fault makes late
(:meth:`nvsc.setup.RunSetup.state_heard`, :func:`nvsc.runtime.faults.state_pairs_used`);
the bus run that agrees with it is in tests/nvsc/runtime/test_bus_runs.py."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from nvsc.metrics import result_metrics
from nvsc.seeding import STREAM_FAULTS, stream
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import load_scenario

SHORT = ("scenario.duration_s=6", "metrics.window_s=[3,6]")


def _delay(delay_s: float, windows: str = "[[1,3]]", vehicle: int = 2, extra: str = "") -> str:
    return (f'faults=[{{vehicle={vehicle}, link="state", mode="delay", delay_s={delay_s}, '
            f'schedule="windows", windows={windows}{extra}}}]')  # fmt: skip


def _setup(*sets: str, name: str = "paper-dos"):
    return build_setup(load_scenario(name, (*SHORT, *sets), env={}))


def _lag(setup) -> np.ndarray:
    """How many ticks old each controller tick's newest pair of each vehicle is."""
    used = np.maximum.accumulate(setup.state_heard(), axis=0)
    return np.arange(setup.n_ticks)[:, None] - used


def test_a_pair_that_comes_after_the_wait_is_used_at_the_next_tick() -> None:
    # 13.5 ms: after the controller's wait (7 ms of the 10 ms period), before the next one's.
    s = _setup(_delay(0.0135))
    heard, lag = s.state_heard(), _lag(s)
    assert heard[100, 1] == -1  # the window's first pair is not there at its tick
    assert set(lag[101:300, 1]) == {1} and lag[300, 1] == 0  # the fresh pair after it
    assert not np.delete(lag, 1, axis=1).any()  # the other vehicles' pairs come in time
    assert (heard[301:, 1] == np.arange(301, s.n_ticks)).all()


def test_a_delay_within_the_wait_changes_nothing() -> None:
    plain = simulate(_setup("bus.quantise=true"))
    late = simulate(_setup("bus.quantise=true", _delay(0.005)))
    assert not _lag(_setup(_delay(0.005))).any()
    assert np.array_equal(plain.x, late.x) and np.array_equal(plain.u_cmd, late.u_cmd)


def test_a_pair_too_old_to_use_is_as_if_dropped() -> None:
    # 45 ms: 4 ticks late, past the receivers' max_late (3): never used, as a jam of the link.
    late = _setup(_delay(0.045), name="paper-nodos")
    jam = _setup(
        'dos.links=[{vehicle=2, link="state", schedule="windows", windows=[[1,3]]}]',
        name="paper-nodos",
    )
    assert np.array_equal(late.state_heard(), jam.state_heard())
    a, b = simulate(late), simulate(jam)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u_cmd, b.u_cmd)


def test_a_fresh_pair_behind_a_delayed_run_can_jump_the_alive_counter() -> None:
    """32 ms: three ticks late. At the window's end the fresh pair comes before the
    delayed one of three ticks before it, four ahead of the last used on the alive counter,
    past MaxDeltaCounter (3): the receivers refuse it and re-synchronise, the delayed ones
    that follow are out of sequence too, and the state machine goes invalid for a while."""
    s = _setup(_delay(0.032))
    heard, lag = s.state_heard(), _lag(s)
    assert set(lag[103:300, 1]) == {3}
    after = heard[300:320, 1]
    assert (after == -1).sum() >= 4  # ticks with nothing used after the window
    assert lag[330:, 1].max() == 0  # and then in sequence again
    # With a counter that allows the jump, the fresh pair is used at once.
    wide = _setup(_delay(0.032), "bus.max_delta_counter=4")
    assert _lag(wide)[300, 1] == 0


def test_the_first_fault_active_on_the_link_acts() -> None:
    # a corruption (a bus-only fault) first in the list: the delay never acts in its window
    corrupt = '{vehicle=2, link="state", mode="corrupt", schedule="windows", windows=[[1,2]]}'
    delay = '{vehicle=2, link="state", mode="delay", delay_s=0.0135, schedule="windows", windows=[[1,3]]}'
    s = _setup(f"faults=[{corrupt}, {delay}]")
    lag = _lag(s)
    assert not lag[:200, 1].any() and set(lag[201:300, 1]) == {1}


def test_a_delayed_vehicle_heard_on_a_v2v_link_of_its_own_loses_that_links_windows() -> None:
    """Vehicle 2's pairs held 13.5 ms over [1, 3) s, and its V2V link towards controller 3
    attacked apart over [2, 2.5) s: controller 3 gets the same late pairs as the rest (the
    proxy copies each as it forwards it), less those sent inside its link's window."""
    link = (
        'dos.links=[{vehicle=2, link="state", receiver=3, schedule="windows", windows=[[2,2.5]]}]'
    )
    s = _setup(_delay(0.0135), link, name="paper-nodos")
    heard, apart = s.state_heard(), s.state_heard_for()
    assert set(apart) == {(3, 2)}
    read = np.arange(s.n_ticks)
    read[100:300] += 1  # one period late inside the delay's window
    want = np.full(s.n_ticks, -1)
    newest = -1
    for k in range(s.n_ticks):
        got = [j for j in range(max(0, k - 3), k + 1) if read[j] == k and not 200 <= j < 250]
        if got and max(got) > newest:
            newest = want[k] = max(got)
    np.testing.assert_array_equal(apart[(3, 2)], want)
    assert (heard[:, 1] != want).sum() == 50  # the broadcast view misses none of them
    # The simulation runs it (tick by tick in Python), and controller 3 sees it.
    r, plain = simulate(s), simulate(_setup(_delay(0.0135), name="paper-nodos"))
    assert np.abs(r.u_cmd[:, 2] - plain.u_cmd[:, 2]).max() > 1e-3
    assert np.array_equal(r.u_cmd[:200, 2], plain.u_cmd[:200, 2])


def test_with_macs_the_authenticators_wait_for_their_delayed_pairs(tmp_path: Path) -> None:
    """``e2e.mac``: a state fault holds the state and status frames, not their
    authenticator, which comes first and waits at the receivers; every pair is used as
    without MACs, the counter's refusals after a three-period delay included."""
    key = tmp_path / "key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o600)
    mac = ("e2e.mac=true", f'e2e.mac_key_file="{key}"')
    for fault in (_delay(0.0135), _delay(0.032), _delay(0.0135, extra=", jitter_s=0.006")):
        plain, signed = _setup(fault).state_heard(), _setup(fault, *mac).state_heard()
        assert (plain[100:300, 1] != np.arange(100, 300)).any()  # the delay acts
        np.testing.assert_array_equal(signed, plain)


def test_a_jittered_delay_draws_as_the_proxy_does_and_pairs_as_the_receivers_do() -> None:
    """5 ms plus up to 5 ms: each frame of a pair drawn apart from the fault's own stream
    (state, then status, each tick), the pair complete when its second frame comes, read at
    the tick whose wait (7 ms) that falls in; a pair that comes with a newer one is stale.
    An independent transcription of that against the model."""
    s = _setup(_delay(0.005, extra=", jitter_s=0.005"), name="paper-nodos")
    assert s.faults[0].cfg.simulated
    rng = stream(s.scenario.scenario.seed, STREAM_FAULTS, 0)
    p, wait = s.period_ns, round(s.scenario.bus.sensor_wait * s.period_ns)
    read = np.arange(s.n_ticks)
    for j in range(100, 300):  # the window [1, 3) s
        due = max(j * p + round((0.005 + rng.uniform(0.0, 0.005)) * 1e9) for _ in range(2))
        read[j] = (due - wait) // p + 1
    want = np.full(s.n_ticks, -1)
    newest = -1
    for k in range(s.n_ticks):
        got = [j for j in range(max(0, k - 3), k + 1) if read[j] == k]
        if got and max(got) > newest:
            newest = want[k] = max(got)
    np.testing.assert_array_equal(s.state_heard()[:, 1], want)
    lag = _lag(s)[100:300, 1]
    assert set(lag) == {0, 1}  # some pairs in time, some a period late


def test_a_long_delay_of_one_to_three_periods_keeps_every_gap_a_pair_too_old_does_not() -> None:
    """30 s of vehicle 3's pairs held 13.5-33.5 ms (one to three periods late): its
    controller predicts its state from the newest sample it has, and every gap is kept.
    Held 45 ms the pairs are too old to use: 30 s without its own state, as a jam of the
    link, and vehicle 3 collides."""
    win = "[[5,35]]"
    # One period late, the late samples predicted to the tick feed the observer and the
    # adaptation (controllers.nvsc.LATE_ADAPT_PERIODS): as good as no delay (0.029 m);
    # three periods late, the adaptation holds (0.655 m on vehicle 3).
    for d, lag, bound in ((0.0135, 1, 0.1), (0.0335, 3, 1.0)):
        setup = build_setup(load_scenario("paper-dos", [_delay(d, win, vehicle=3)], env={}))
        assert set(_lag(setup)[600:3400, 2]) == {lag}
        r = simulate(setup)
        assert r.diverged is None and (r.gap_min > 6.0).all()
        assert r.predicted[600:3400, 2].all()  # predicted throughout, from late samples
        m = result_metrics(r)  # over [20, 40] s
        assert max(m["max_abs_spacing_error_m"].values()) < bound, m
    setup = build_setup(load_scenario("paper-dos", [_delay(0.045, win, vehicle=3)], env={}))
    r = simulate(setup)
    assert r.diverged is not None and r.gap_min.min() < 0


@pytest.mark.parametrize(
    ("fault", "late", "verdict"),
    [
        (_delay(0.005), [0, 0], "every pair comes within the controllers' wait"),
        (_delay(0.0135), [1, 1], "pairs read 1 period late"),
        (_delay(0.005, extra=", jitter_s=0.01"), [0, 1], "pairs read 0-1 period late"),
        (_delay(0.032), [3, 3], "may jump the alive counter past MaxDeltaCounter (3)"),
        (_delay(0.03, extra=", jitter_s=0.02"), [3, 5], "more than 3 periods late are never used: some"),
        (_delay(0.045), [4, 4], "too old to use: a jam of the link"),
    ],
)  # fmt: skip
def test_nvsc_check_says_how_late_a_state_delay_makes_the_pairs(fault, late, verdict) -> None:
    """``nvsc check`` reads a delay against the bus's waits (the rule the simulation's model
    reads frames by), and the model agrees with the periods it names."""
    from nvsc.checks import check

    s = _setup(fault, name="paper-nodos")
    f = check(s, None)["faults"][0]
    assert f["periods_late"] == late and verdict in f["verdict"], f
    # Each pair sent in the window [1, 3) s that is used, is used as late as check says.
    src = s.state_heard()[:, 1]
    k = np.nonzero((src >= 100) & (src < 300))[0]
    assert set(k - src[k]) <= set(range(late[0], late[1] + 1))
    assert len(k) > 0 if late[0] <= 3 else len(k) == 0


def test_nvsc_check_reads_command_delays_against_the_plants_wait() -> None:
    from nvsc.checks import check

    for d, jitter, verdict in ((0.005, 0.0, "every command comes within"),
                               (0.0095, 0.0, "lost, a jam"), (0.0085, 0.001, "some do")):  # fmt: skip
        fault = _delay(d, extra=f", jitter_s={jitter}").replace('link="state"', 'link="command"')
        f = check(_setup(fault, name="paper-nodos"), None)["faults"][0]
        assert f["link"] == "command" and verdict in f["verdict"], (d, f)


def test_nvsc_simulate_says_what_it_made_of_each_delay() -> None:
    from click.testing import CliRunner

    from nvsc_cli.main import cli

    r = CliRunner().invoke(cli, ["simulate", "paper-nodos", *(a for kv in SHORT for a in ("--set", kv)),
                                 "--set", _delay(0.0135)], env={"NVSC_SEED": None})  # fmt: skip
    assert r.exit_code == 0, r.output
    assert ("modelled: faults.0 vehicle 2 state delay 13.5 ms: 1 windows, longest 2.000 s: "
            "pairs read 1 period late") in r.stdout  # fmt: skip
