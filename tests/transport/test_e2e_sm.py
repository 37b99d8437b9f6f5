"""The E2E state machine, the counter's no-new-data rule, state-pair receivers and the MAC."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plants.deadline import DeadlineMonitor
from transport import frames, ids, secoc
from transport.base import RawFrame
from transport.e2e import (
    CheckStatus,
    CounterCheck,
    CounterStatus,
    SmConfig,
    SmState,
    StateMachine,
)
from transport.receiver import CommandReceiver, StateReceiver

OK, ERR, REP, NND = (CheckStatus.OK, CheckStatus.ERROR, CheckStatus.REPEATED,
                     CheckStatus.NO_NEW_DATA)  # fmt: skip
P = 10_000_000
KEY = bytes(range(32))


def run(cfg: SmConfig, seq: list[CheckStatus]) -> list[SmState]:
    sm = StateMachine(cfg)
    return [sm.update(s) for s in seq]


def test_state_machine_walks_the_autosar_states():
    cfg = SmConfig(window_size=3, min_ok_init=2, max_error_init=0, min_ok_valid=1,
                   max_error_valid=1, min_ok_invalid=2, max_error_invalid=0)  # fmt: skip
    states = run(cfg, [NND, ERR, OK, OK, ERR, OK, ERR, OK, OK, OK])
    assert [s.value for s in states] == [
        "nodata", "nodata",  # errors and silence keep NODATA
        "init", "valid",  # two good frames
        "valid",  # one error in the window is allowed
        "valid", "invalid",  # the second one is not
        "invalid", "invalid",  # an error still in the window
        "valid",  # two good ones and the error gone
    ]  # fmt: skip


def test_init_with_too_many_errors_goes_invalid():
    cfg = SmConfig(window_size=4, min_ok_init=3, max_error_init=0)
    assert run(cfg, [OK, ERR])[-1] is SmState.INVALID


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from([OK, NND, REP]), min_size=1, max_size=200))
def test_default_machine_uses_every_good_frame_without_errors(seq):
    """With the defaults, no error means every good frame is usable (as in the simulation)."""
    sm = StateMachine()
    for s in seq:
        state = sm.update(s)
        if s is OK:
            assert state is SmState.VALID


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from([OK, ERR, NND, REP]), min_size=1, max_size=200),
       st.integers(1, 6), st.integers(0, 3))  # fmt: skip
def test_valid_only_when_the_window_allows_it(seq, window, max_err):
    cfg = SmConfig(window_size=window, min_ok_init=1, max_error_init=max_err, min_ok_valid=1,
                   max_error_valid=max_err, min_ok_invalid=1, max_error_invalid=max_err)  # fmt: skip
    sm = StateMachine(cfg)
    hist: list[CheckStatus] = []
    started = False
    for s in seq:
        started = started or s in (OK, REP)
        if started:
            hist.append(s)
        state = sm.update(s)
        win = hist[-window:]
        if state is SmState.VALID:
            assert win.count(ERR) <= max_err and win.count(OK) >= 1


def test_counter_accepts_frames_lost_while_no_data_came():
    c = CounterCheck(max_delta=1)
    assert c.check(0) is CounterStatus.INITIAL
    for _ in range(5):
        c.no_new_data()
    assert c.check(6) is CounterStatus.OK_SOME_LOST  # 6 steps after 5 silent periods
    for _ in range(20):
        c.no_new_data()  # more than a 4-bit counter can tell apart: re-synchronise
    assert c.last is None and c.check(3) is CounterStatus.INITIAL


def pair(j: int, tick: int, p: float = 10.0, alive: int | None = None) -> list[RawFrame]:
    a = tick % 16 if alive is None else alive
    if j == 0:
        x: frames.LeaderState | frames.VehicleState = frames.LeaderState(p, 20.0, 0.0, tick % 4)
        s: frames.LeaderRef | frames.PlantStatus = frames.LeaderRef(0.1, tick, a)
    else:
        x = frames.VehicleState(j, p, 20.0, 0.0, tick % 4)
        s = frames.PlantStatus(j, False, tick, 0.5, tick, True, a)
    return [RawFrame(cid, data, 0) for cid, data in frames.encode_pair(x, s)]


def feed(rx: StateReceiver, raws: list[RawFrame], k: int) -> list[frames.Frame]:
    return [h for f in raws if (h := rx.on_frame(f, k)) is not None]


def test_state_receiver_accepts_good_pairs_and_counts_bad_ones():
    rx = StateReceiver((1, 2))
    for k in range(3):
        got = feed(rx, pair(0, k) + pair(1, k, 5.0 + k) + pair(2, k), k)
        assert [h.source for h in got] == [0, 1, 2] and got[1].x[0] == 5.0 + k
        rx.end_period()
    # tick 3: a flipped bit, a status without its state, another tick's pair, a forged counter
    s1, t1 = pair(1, 3)
    bad = bytearray(s1.data)
    bad[0] ^= 1
    assert feed(rx, [RawFrame(s1.can_id, bytes(bad), 0), t1], 3) == []
    assert feed(rx, [pair(2, 3, p=11.0)[1]], 3) == []  # its state frame never came: lost
    assert feed(rx, pair(0, 2), 3) == []  # a replay of tick 2: stale
    assert feed(rx, pair(0, 3, alive=(3 + 7) % 16), 3) == []  # counter jumps 8
    c = rx.counts()
    assert (c["1"]["crc"], c["2"]["crc"], c["0"]["stale"], c["0"]["wrong_sequence"]) == (1, 0, 1, 1)
    assert all(c[s]["accepted"] == 3 for s in "012")


def test_a_status_pairs_only_with_its_own_ticks_state():
    """In either order, within the age limit: never the state of another tick."""
    rx = StateReceiver((1,), max_age_ns=10)
    s0, t0 = pair(1, 0)
    assert feed(rx, [s0, t0], 0)  # t_ns 0 for both: fresh
    for _ in range(4):  # ticks 0..3 end; 1..3 bring nothing
        rx.end_period()
    # Tick 4's status comes first: tick 0's state has the same tag, but is too old for it.
    s4, t4 = pair(1, 4, p=14.0)
    assert rx.on_frame(RawFrame(t4.can_id, t4.data, 20), 4) is None
    h = rx.on_frame(RawFrame(s4.can_id, s4.data, 22), 4)  # its state, two ns later: a pair
    assert h is not None and h.tick == 4 and h.x[0] == 14.0
    # A status whose state never comes is lost, not paired with anything else.
    _, t5 = pair(1, 5, p=15.0)
    assert rx.on_frame(RawFrame(t5.can_id, t5.data, 30), 5) is None
    assert rx.counts()["1"]["crc"] == 0 and rx.counts()["1"]["accepted"] == 2


def test_state_receiver_distrusts_a_source_after_errors_and_recovers():
    rx = StateReceiver((1,))
    feed(rx, pair(1, 0), 0)
    rx.end_period()
    for k in (1, 2):  # two corrupted pairs in a row: INVALID (defaults allow one)
        s, t = pair(1, k)
        assert feed(rx, [s, RawFrame(t.can_id, bytes(b ^ 0xFF for b in t.data), 0)], k) == []
        rx.end_period()
    assert rx.states()[1] == "invalid"
    used = []
    for k in (3, 4, 5):
        used.append(bool(feed(rx, pair(1, k), k)))
        rx.end_period()
    # Good pairs are rejected until the window (3) holds no error.
    assert used == [False, False, True] and rx.counts()["1"]["sm_rejected"] == 2


def test_mac_round_trip_freshness_and_forgery():
    cmd = secoc.authenticate(frames.Command(2, 70000 % 65536, 1.25, 3), KEY, 70000)
    cid, data = frames.encode(cmd)
    got = frames.decode(cid, data)
    assert isinstance(got, frames.Command) and got.mac == cmd.mac
    assert secoc.verify(got, data, KEY, 70000)
    assert not secoc.verify(got, data, KEY, 70000 + 65536)  # same seq, another epoch
    assert not secoc.verify(got, data, bytes(32), 70000)
    forged = frames.Command(2, cmd.seq, 4.25, 3, cmd.mac)  # another input, the same MAC
    fid, fdata = frames.encode(forged)
    assert not secoc.verify(frames.decode(fid, fdata), fdata, KEY, 70000)


def test_command_receiver_with_mac_rejects_e2e_valid_forgeries():
    rx = CommandReceiver(2, DeadlineMonitor.start(1, 0, 3 * P, "hold"), mac_key=KEY)
    cid = ids.COMMAND.can_id(2)
    applied = []
    for k in range(20):
        # The forger sends first: valid CRC, counter and sequence, a MAC it had to guess.
        fake = frames.Command(2, k, 3.0, k % 16, (7919 * k) % 65536)
        real = secoc.authenticate(frames.Command(2, k, -1.0, k % 16), KEY, k)
        for c in (fake, real):
            rx.on_frame(RawFrame(cid, frames.encode(c)[1], 0), expect_seq=k)
        applied.append(rx.tick(k * P))
    # Every genuine command passes: a frame that fails its MAC is dropped before the E2E
    # state machine (as SecOC does), so a forger without the key raises alerts (20) but
    # neither commands nor takes the link down. (Counted as E2E errors, they once put the
    # link INVALID after two ticks and the plant held: a denial of service by forgery.)
    assert (rx.counts.mac, rx.counts.accepted, rx.counts.sm_rejected) == (20, 20, 0)
    assert rx.counts.alerts == 20 and rx.state == "valid"
    assert applied == [-1.0] * 20
    # Without the key the same forgeries are applied: E2E alone cannot tell them apart.
    plain = CommandReceiver(2, DeadlineMonitor.start(1, 0, 3 * P, "hold"))
    plain.on_frame(RawFrame(cid, frames.encode(frames.Command(2, 0, 3.0, 0, 1))[1], 0), 0)
    assert plain.tick(0) == 3.0


def test_key_file_errors_name_the_file(tmp_path):
    from nvsc.errors import ConfigError

    short = tmp_path / "k"
    short.write_bytes(b"x" * 15)
    with pytest.raises(ConfigError, match=r"k: e2e.mac_key_file: mode 0644: other users can"):
        secoc.load_key(short)
    short.chmod(0o600)
    with pytest.raises(ConfigError, match="15 bytes; needs >= 16"):
        secoc.load_key(short)
    with pytest.raises(ConfigError, match="cannot read"):
        secoc.load_key(tmp_path / "missing")
