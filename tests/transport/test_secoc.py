"""SecOC keys and MACs: per-link keys from one run key (HKDF), key files only their owner
reads, the authenticators of state pairs, hellos and starts; and the state receiver's use of
them and its intrusion alerts."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from nvsc.errors import ConfigError
from transport import frames, ids, secoc
from transport.base import RawFrame
from transport.receiver import ATTACK_TICKS, RATE_FACTOR, SEEN_TICKS, StateReceiver

RUN_KEY = bytes(range(32))


def test_hkdf_matches_rfc5869_test_case_1() -> None:
    # RFC 5869 A.1 through the same primitive derive() uses (salt and info differ there).
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.kdf.hkdf import HKDF

    okm = HKDF(hashes.SHA256(), 42, bytes(range(13)), bytes(range(0xF0, 0xFA))).derive(
        b"\x0b" * 22
    )  # fmt: skip
    assert okm.hex().startswith("3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf")


def test_every_link_has_its_own_key() -> None:
    links = [secoc.command_link(1), secoc.command_link(2), secoc.state_link(0),
             secoc.state_link(1), secoc.hello_link("plant", 1), secoc.START_LINK]  # fmt: skip
    keys = [secoc.derive(RUN_KEY, link) for link in links]
    assert len(set(keys)) == len(keys) and all(len(k) == 16 for k in keys)
    assert secoc.derive(bytes(32), links[0]) != keys[0]


def test_a_restricted_ring_has_only_its_links_and_never_shows_a_key(tmp_path: Path) -> None:
    ring = secoc.KeyRing.from_run_key(RUN_KEY).restrict(["command/2", "state/2"])
    assert ring.key("command/2") == secoc.derive(RUN_KEY, "command/2")
    with pytest.raises(ConfigError, match="command/3: this node was given no key"):
        ring.key("command/3")
    path = tmp_path / "node.keys"
    ring.write(path)
    assert path.stat().st_mode & 0o777 == 0o600
    assert secoc.KeyRing.read(path).keys == ring.keys
    assert RUN_KEY.hex() not in path.read_text()  # the run key never leaves the supervisor
    assert ring.key("state/2").hex() not in repr(ring)


def test_key_files_others_can_read_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "node.keys"
    secoc.KeyRing.from_run_key(RUN_KEY).restrict(["start"]).write(path)
    path.chmod(0o640)
    with pytest.raises(ConfigError, match="mode 0640: other users can read it"):
        secoc.KeyRing.read(path)
    path.chmod(0o600)
    path.write_text("{}")
    with pytest.raises(ConfigError, match="not a key file"):
        secoc.KeyRing.read(path)


@given(st.integers(0, 3), st.integers(0, 255), st.integers(0, 2), st.integers(0, 255))
def test_hello_macs_round_trip_and_bind_every_field(role: int, index: int, state: int, pid: int):
    key = secoc.derive(RUN_KEY, "hello/plant/1")
    h = secoc.authenticate_hello(key, frames.NodeHello(role + 1, index, state, pid))
    assert secoc.verify_hello(key, frames.decode(*frames.encode(h)))  # type: ignore[arg-type]
    assert not secoc.verify_hello(
        key, frames.NodeHello(role + 1, index, (state + 1) % 3, pid, h.mac)
    )
    assert not secoc.verify_hello(secoc.derive(RUN_KEY, "hello/plant/2"), h)


def test_start_auth_binds_the_time_zero() -> None:
    key = secoc.derive(RUN_KEY, secoc.START_LINK)
    data = frames.encode(frames.RunStart(1_800_000_000_000_000_000))[1]
    auth = secoc.start_auth(key, data)
    assert secoc.verify_start(key, data, auth)
    other = frames.encode(frames.RunStart(1_800_000_000_000_000_001))[1]
    assert not secoc.verify_start(key, other, auth)


# -- the state receiver ------------------------------------------------------------------


def _pair(source: int, k: int, p: float, key: bytes | None) -> list[RawFrame]:
    if source == 0:
        state: frames.LeaderState | frames.VehicleState = frames.LeaderState(p, 20.0, 0.5, k % 4)
        status: frames.LeaderRef | frames.PlantStatus = frames.LeaderRef(0.1, k, k % 16)
    else:
        state = frames.VehicleState(source, p, 20.0, 0.5, k % 4)
        status = frames.PlantStatus(source, False, k, 0.5, tick=k, alive=k % 16)
    (a, da), (b, db) = frames.encode_pair(state, status)
    out = [RawFrame(a, da, k), RawFrame(b, db, k)]
    if key is not None:
        out.append(RawFrame(*frames.encode(secoc.authenticate_pair(key, source, k, da, db)), k))
    return out


def _keys() -> dict[int, bytes]:
    return {j: secoc.derive(RUN_KEY, secoc.state_link(j)) for j in (0, 2)}


@pytest.mark.parametrize("order", list(itertools.permutations(range(3))))
def test_an_authentic_pair_is_used_in_any_arrival_order(order: tuple[int, ...]) -> None:
    rx = StateReceiver((2,), keys=_keys())
    triple = _pair(2, 5, 10.0, _keys()[2])
    got = [rx.on_frame(triple[i], 5) for i in order]
    assert got[:2] == [None, None] and got[2] is not None and got[2].x[0] == 10.0
    assert rx.links[2].counts.accepted == 1 and rx.links[2].counts.alerts == 0


def test_with_keys_a_forged_pair_is_never_used_and_raises_mac_alerts() -> None:
    keys = _keys()
    rx = StateReceiver((2,), keys=keys)
    used = []
    for k in range(10):
        # The forger's pair first (CRC and counter right, its own key), then the genuine one.
        for f in _pair(2, k, 99.0, bytes(16)) + _pair(2, k, 10.0 + k, keys[2]):
            h = rx.on_frame(f, k)
            if h is not None:
                used.append(h.x[0])
        rx.end_period()
    for k in range(10, 15):
        rx.end_period()  # the parked forgeries age out as MAC failures
        rx._now = k
    assert used == [10.0 + k for k in range(10)]
    c = rx.links[2].counts
    assert c.mac == 10 and c.conflict == 0 and c.accepted == 10


def _close(rx: StateReceiver, k: int) -> None:
    rx.end_period()
    rx._now = k


def test_a_forgers_next_tick_pairs_each_fail_their_mac_and_none_is_used() -> None:
    """As the bus test's forger does: each genuine pair of tick k is answered at once by a
    forged pair for tick k + 1 (CRC and counter right, a made-up authenticator), which
    arrives while the receiver is still at tick k, before the genuine pair of k + 1."""
    keys = _keys()
    rx = StateReceiver((2,), keys=keys)
    used = []
    n = 20
    for k in range(n):
        for f in _pair(2, k, 10.0 + 0.2 * k, keys[2]) + _pair(2, k + 1, 99.0, bytes(16)):
            h = rx.on_frame(f, k)
            if h is not None:
                used.append((h.tick, round(h.x[0], 3)))
        _close(rx, k + 1)
    for k in range(n + 1, n + 6):  # the last forgeries age out
        _close(rx, k)
    assert used == [(k, round(10.0 + 0.2 * k, 3)) for k in range(n)]
    c = rx.links[2].counts
    assert (c.mac, c.unauthenticated, c.accepted, c.conflict) == (n, 0, n, 0)


def test_a_pair_whose_authenticator_is_lost_is_a_loss_not_a_mac_alert() -> None:
    keys = _keys()
    rx = StateReceiver((2,), keys=keys)
    late = max(3, rx.max_late)
    for k in range(12):
        triple = _pair(2, k, 10.0 + 0.2 * k, keys[2])
        if k % 3 == 1:
            triple = triple[:2]  # the authenticator was dropped
        for f in triple:
            rx.on_frame(f, k)
        _close(rx, k + 1)
    for k in range(12, 12 + late + 2):
        _close(rx, k)
    c = rx.links[2].counts
    assert (c.accepted, c.unauthenticated, c.mac, c.alerts) == (8, 4, 0, 0)
    assert c.rejected == 4


@pytest.mark.parametrize("forged_first", [True, False])
def test_a_second_pair_of_an_authenticated_tick_is_a_mac_failure(forged_first: bool) -> None:
    """A forged pair for the tick of a genuine one, without an authenticator of its own (a
    proxy forging the counter): once the genuine pair's MAC verifies, the other cannot be
    the source's, before or after it."""
    keys = _keys()
    rx = StateReceiver((2,), keys=keys)
    for k in range(10):
        genuine = _pair(2, k, 10.0 + 0.2 * k, keys[2])
        forged = _pair(2, k, 60.0, None)
        seq = forged + genuine if forged_first else genuine[:2] + forged + genuine[2:]
        used = [h for f in seq if (h := rx.on_frame(f, k)) is not None]
        assert [round(h.x[0], 3) for h in used] == [round(10.0 + 0.2 * k, 3)]
        _close(rx, k + 1)
    for k in range(10, 15):
        _close(rx, k)
    c = rx.links[2].counts
    assert (c.accepted, c.mac, c.unauthenticated, c.conflict) == (10, 10, 0, 0)


def test_a_forgers_late_pair_still_fails_its_mac() -> None:
    """A forger slower than the receiver: its pair (with a made-up authenticator) for a tick
    already more than max_late ticks past is a MAC failure, not a loss."""
    keys = _keys()
    rx = StateReceiver((2,), keys=keys)
    for k in range(10):
        late = _pair(2, k - 5, 99.0, bytes(16)) if k >= 5 else []
        for f in _pair(2, k, 10.0 + 0.2 * k, keys[2]) + late:
            rx.on_frame(f, k)
        _close(rx, k + 1)
    c = rx.links[2].counts
    assert (c.accepted, c.mac, c.stale, c.unauthenticated) == (10, 5, 0, 0)


def test_a_replayed_pair_without_its_authenticator_is_stale() -> None:
    keys = _keys()
    rx = StateReceiver((2,), keys=keys)
    old = _pair(2, 0, 10.0, keys[2])
    for k in range(10):
        for f in _pair(2, k, 10.0 + 0.2 * k, keys[2]) + (old[:2] if k >= 5 else []):
            rx.on_frame(f, k)
        _close(rx, k + 1)
    c = rx.links[2].counts
    assert (c.accepted, c.stale, c.mac, c.unauthenticated, c.alerts) == (10, 5, 0, 0, 0)


def test_an_authenticator_that_comes_a_tick_after_its_pair_still_completes_it() -> None:
    """A sender a tick ahead of the receiver: its pair for tick k + 1 comes while the
    receiver is at k, its authenticator after the receiver's period ended; neither is
    dropped at that period's end (a tick ahead is not 65535 ticks old)."""
    keys = _keys()
    rx = StateReceiver((2,), keys=keys)
    a, b, auth = _pair(2, 1, 10.0, keys[2])
    assert rx.on_frame(a, 0) is None and rx.on_frame(b, 0) is None
    _close(rx, 1)
    h = rx.on_frame(auth, 1)
    assert h is not None and (h.tick, h.x[0]) == (1, 10.0)
    assert rx.links[2].counts.alerts == 0


def test_without_keys_two_valid_pairs_for_a_tick_are_a_conflict_and_quarantine() -> None:
    rx = StateReceiver((2,))
    assert rx.on_frame(_pair(2, 0, 10.0, None)[0], 0) is None
    h = rx.on_frame(_pair(2, 0, 10.0, None)[1], 0)
    assert h is not None
    rx.end_period()
    forged, genuine = _pair(2, 1, 99.0, None), _pair(2, 1, 10.2, None)
    used = [rx.on_frame(f, 1) for f in forged + genuine]
    assert used[1] is not None and used[1].x[0] == 99.0  # the first valid one won, once
    assert used[3] is None and rx.links[2].counts.conflict == 1
    # What was used from ALARM_MARGIN ticks before the disputed one is retracted: here
    # everything, so the controller goes back to the source's known initial state.
    assert rx.take_rollbacks() == {2: None} and rx.take_rollbacks() == {}
    rx.end_period()
    # Attacked: the source's pairs are not used (the controller predicts) for ATTACK_TICKS.
    for k in range(2, 6):
        assert all(rx.on_frame(f, k) is None for f in _pair(2, k, 10.0 + k / 10, None))
        rx.end_period()
    # The genuine pair of tick 1 (behind the forgery) and those of ticks 2-5: not used.
    assert rx.links[2].counts.quarantined == 5 and rx.attacked(2, 1 + ATTACK_TICKS - 1)
    assert not rx.attacked(2, 1 + ATTACK_TICKS)


def test_a_flood_on_a_state_link_is_a_rate_alert() -> None:
    rx = StateReceiver((2,), keys=_keys())
    triple = _pair(2, 0, 10.0, _keys()[2])
    for _ in range(RATE_FACTOR * 3 + 1):
        rx.on_frame(triple[0], 0)
    rx.end_period()
    assert rx.links[2].counts.rate == 1 and rx.attacked(2, 1)
    assert rx.links[0].counts.rate == 0


def test_a_node_that_slept_through_periods_finds_their_frames_queued_and_no_flood() -> None:
    """An overloaded controller skips to the current tick; the genuine pairs of the periods
    it slept through are read in one go. That is their rate, not a flood; a real flood
    after a sleep still is one."""
    keys = _keys()

    def backlog(rx: StateReceiver, periods: int, now: int) -> None:
        for k in range(now - periods + 1, now + 1):
            for f in _pair(2, k, 10.0 + k / 100, keys[2]) + _pair(0, k, 10.0, keys[0]):
                rx.on_frame(f, now)

    woke = StateReceiver((2,), keys=keys)
    woke.slept(11)
    backlog(woke, 12, 20)
    woke.end_period()
    assert woke.links[2].counts.rate == woke.links[0].counts.rate == 0
    assert not woke.attacked(2, 21)
    # Twelve periods' worth of one tick's frames in one period the node did not sleep
    # through: a flood.
    awake = StateReceiver((2,), keys=keys)
    for _ in range(12):
        for f in _pair(2, 20, 10.2, keys[2]):
            awake.on_frame(f, 20)
    awake.end_period()
    assert awake.links[2].counts.rate == 1 and awake.attacked(2, 21)
    # Exactly the slept periods' worth and the current one's: one frame more is a flood.
    for extra, alerts in ((0, 0), (1, 1)):
        edge = StateReceiver((2,), keys=keys)
        edge.slept(11)
        for _ in range(RATE_FACTOR * 3 * 12 + extra):
            edge.on_frame(_pair(2, 20, 10.0, keys[2])[0], 20)
        edge.end_period()
        assert edge.links[2].counts.rate == alerts
    # Two sleeps before one check add up; a check spends them.
    twice = StateReceiver((2,), keys=keys)
    twice.slept(1)
    twice.slept(1)
    for _ in range(RATE_FACTOR * 3 * 3):
        twice.on_frame(_pair(2, 20, 10.0, keys[2])[0], 20)
    twice.end_period()
    assert twice.links[2].counts.rate == 0
    # A sleep allows for its own periods only, once.
    flood = StateReceiver((2,), keys=keys)
    flood.slept(1)
    triple = _pair(2, 0, 10.0, keys[2])
    for _ in range(RATE_FACTOR * 3 * 2 + 1):
        flood.on_frame(triple[0], 0)
    flood.end_period()
    assert flood.links[2].counts.rate == 1
    for _ in range(RATE_FACTOR * 3 + 1):
        flood.on_frame(triple[0], 1)
    flood.end_period()
    assert flood.links[2].counts.rate == 2


def test_a_late_sources_backlog_is_its_rate_and_a_replay_flood_is_not() -> None:
    """A source that fell behind sends the pairs of the ticks it owes in one burst: one new
    tick per pair, so they count as the periods they stand for. Replays claim ticks already
    claimed, and claims ahead of the receiver or older than SEEN_TICKS stand for nothing."""
    keys = _keys()
    per_period = 3  # state, status, authenticator
    state_only = _pair(2, 0, 10.0, keys[2])[0]  # claims no tick

    def burst(rx: StateReceiver, ticks: range, now: int, total: int) -> None:
        sent = 0
        for k in ticks:
            for f in _pair(2, k, 10.0 + k / 100, keys[2]):
                rx.on_frame(f, now)
                sent += 1
        for _ in range(total - sent):
            rx.on_frame(state_only, now)
        rx.end_period()

    def steady(rx: StateReceiver) -> None:
        for k in range(8):
            burst(rx, range(k, k + 1), k, per_period)

    # Twelve new ticks (8..19) at tick 19: exactly their periods' worth passes, one more not.
    for extra, alerts in ((0, 0), (1, 1)):
        rx = StateReceiver((2,), keys=keys)
        steady(rx)
        burst(rx, range(8, 20), 19, RATE_FACTOR * per_period * 12 + extra)
        assert rx.links[2].counts.rate == alerts
        assert rx.attacked(2, 20) == bool(alerts)
    # The same pairs replayed in the next period: ticks claimed before stand for nothing.
    rx = StateReceiver((2,), keys=keys)
    steady(rx)
    burst(rx, range(8, 20), 19, 12 * per_period)
    burst(rx, range(8, 20), 20, 12 * per_period)
    assert rx.links[2].counts.rate == 1
    # Claims of ticks ahead: only the next one stands for a period.
    for extra, alerts in ((0, 0), (1, 1)):
        rx = StateReceiver((2,), keys=keys)
        steady(rx)
        burst(rx, range(8, 16), 7, RATE_FACTOR * per_period + extra)
        assert rx.links[2].counts.rate == alerts
    # A receiver that starts late: of ticks 0..99 claimed at tick 99, the last SEEN_TICKS.
    for extra, alerts in ((0, 0), (1, 1)):
        rx = StateReceiver((2,), keys=keys)
        burst(rx, range(100), 99, RATE_FACTOR * per_period * SEEN_TICKS + extra)
        assert rx.links[2].counts.rate == alerts


def test_authenticators_are_laid_out_by_the_dbc() -> None:
    db = frames.database()
    assert db.get_message_by_frame_id(ids.VEHICLE_AUTH.base_id).length == 8
    assert db.get_message_by_name("VehicleAuth_3").frame_id == ids.VEHICLE_AUTH.can_id(3)
    a = frames.VehicleAuth(3, 65535, 2**48 - 1)
    assert frames.decode(*frames.encode(a)) == a


def test_a_valid_pair_its_source_cannot_have_reached_is_dropped_not_a_conflict() -> None:
    rx = StateReceiver((2,), period_s=0.01)
    used = []
    for k in range(6):
        # Vehicle 2 at 20 m/s; from tick 2 a forger's valid pair 5 m ahead comes first.
        frames_k = _pair(2, k, 10.0 + 0.2 * k, None)
        if k >= 2:
            frames_k = _pair(2, k, 15.0 + 0.2 * k, None) + frames_k
        for f in frames_k:
            h = rx.on_frame(f, k)
            if h is not None:
                used.append(round(h.x[0], 3))
        rx.end_period()
    assert used == [round(10.0 + 0.2 * k, 3) for k in range(6)]
    c = rx.links[2].counts
    assert (c.implausible, c.conflict, c.quarantined) == (4, 0, 0) and c.alerts == 4
