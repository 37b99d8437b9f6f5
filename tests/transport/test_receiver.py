"""Injected bad command frames are counted and never applied; timeouts resynchronise."""

from __future__ import annotations

from plants.deadline import DeadlineMonitor
from transport import frames, ids
from transport.base import RawFrame
from transport.receiver import ATTACK_TICKS, RATE_FACTOR, CommandReceiver

P = 10_000_000


def raw(cmd: frames.Command) -> RawFrame:
    return RawFrame(*frames.encode(cmd), t_ns=0)


def receiver(action="hold") -> CommandReceiver:
    return CommandReceiver(2, DeadlineMonitor.start(1, 0, 3 * P, action))


def test_valid_stream_is_applied_and_echoed():
    r = receiver()
    for k in range(5):
        assert r.on_frame(raw(frames.Command(2, k, 1.0 + k, k % 16))) is not None
        assert r.tick(k * P) == 1.0 + k
    st = r.status()
    assert st.last_seq == 4 and not st.hold and st.u_applied_mps2 == 5.0 and r.counts.invalid == 0
    assert r.state == "valid"


def test_corrupted_truncated_replayed_and_forged_frames_are_counted_and_ignored():
    r = receiver()
    good = raw(frames.Command(2, 0, 2.0, 0))
    r.on_frame(good)
    assert r.tick(0) == 2.0
    bad = bytearray(raw(frames.Command(2, 1, 9.0, 1)).data)
    bad[4] ^= 0x10
    assert r.on_frame(RawFrame(good.can_id, bytes(bad), 0)) is None  # corrupted
    assert r.on_frame(RawFrame(good.can_id, good.data[:5], 0)) is None  # truncated
    assert r.on_frame(good) is None  # replayed: same alive counter
    assert r.on_frame(raw(frames.Command(2, 9, 9.0, 9))) is None  # counter jumps too far
    other = frames.encode(frames.Command(3, 1, 9.0, 1))[1]
    assert r.on_frame(RawFrame(good.can_id, other, 0)) is None  # another vehicle's frame
    assert r.on_frame(RawFrame(ids.COMMAND.can_id(3), other, 0)) is None  # not our id: ignored
    assert r.tick(P) == 2.0  # nothing invalid was applied
    c = r.counts
    assert (c.crc, c.length, c.repeated, c.wrong_sequence, c.accepted) == (2, 1, 1, 1, 1)
    assert c.invalid == 5 and r.state == "invalid"  # two errors within the window of 3


def test_timeout_then_resync_on_the_next_valid_frame():
    r = receiver("zero")
    r.on_frame(raw(frames.Command(2, 0, 3.0, 0)))
    r.tick(0)
    for k in (1, 2):
        assert r.tick(k * P) == 3.0
    assert r.tick(3 * P) == 0.0 and r.status().hold
    # The attacker kept the link for a while: the counter is far ahead, yet accepted once.
    assert r.on_frame(raw(frames.Command(2, 40, 4.0, 40 % 16))) is not None
    assert r.tick(4 * P) == 4.0 and not r.status().hold


def test_stale_command_is_rejected_before_the_counter_moves() -> None:
    """A replayed old frame whose alive counter happens to be acceptable must neither be
    applied nor make the next genuine frame look out of sequence."""
    from plants.deadline import DeadlineMonitor
    from transport import frames, ids
    from transport.base import RawFrame
    from transport.receiver import CommandReceiver

    rx = CommandReceiver(1, DeadlineMonitor.start(1, 0, 30_000_000, "hold"), max_delta=3)
    cid = ids.COMMAND.can_id(1)

    def raw(seq: int) -> RawFrame:
        return RawFrame(cid, frames.encode(frames.Command(1, seq, 0.5, seq % 16))[1], 0)

    assert rx.on_frame(raw(20), expect_seq=20) is not None
    old = raw(5)  # alive 5 = 21 mod 16: a counter step of 1, but tick 5, not 21
    assert rx.on_frame(old, expect_seq=21) is None and rx.counts.stale == 1
    assert rx.on_frame(raw(21), expect_seq=21) is not None
    assert rx.counts.wrong_sequence == 0 and rx.counts.accepted == 2


def test_two_different_valid_commands_for_one_tick_raise_an_alert() -> None:
    # An on-bus forger with the DBC's CRC and a guessed counter beats the genuine frame of
    # tick 1; the genuine one, read at the next tick, is stale, and the pair is the alert.
    r = receiver()
    r.on_frame(raw(frames.Command(2, 0, 1.0, 0)), expect_seq=0)
    r.tick(0)
    forged = raw(frames.Command(2, 1, 20.0, 1))
    genuine = raw(frames.Command(2, 1, 1.1, 1))
    assert r.on_frame(forged, expect_seq=1) is not None  # E2E alone cannot tell
    r.tick(P)
    assert r.counts.conflict == 0
    assert r.on_frame(genuine, expect_seq=2) is None  # stale by now ...
    assert r.counts.conflict == 1 and r.counts.stale == 1  # ... and the second of its tick
    # Repeats and duplicates of one frame are no alert (a duplicating bus, a replay).
    for _ in range(3):
        r.on_frame(genuine, expect_seq=2)
    assert r.counts.conflict == 1


def test_a_forgery_failing_its_mac_is_a_mac_alert_not_a_conflict() -> None:
    from transport import secoc

    key = bytes(range(32))
    r = CommandReceiver(2, DeadlineMonitor.start(1, 0, 3 * P, "hold"), mac_key=key)
    good = frames.Command(2, 0, 1.0, 0)
    assert r.on_frame(raw(secoc.authenticate(good, key, 0)), expect_seq=0) is not None
    forged = frames.Command(2, 0, 20.0, 0)
    assert r.on_frame(raw(secoc.authenticate(forged, bytes(32), 0)), expect_seq=0) is None
    assert r.counts.mac == 1 and r.counts.conflict == 0 and r.counts.alerts == 1
    # A forgery for another tick fails its MAC too (for the tick it claims), not as stale.
    ahead = frames.Command(2, 1, 20.0, 1)
    assert r.on_frame(raw(secoc.authenticate(ahead, bytes(32), 1)), expect_seq=0) is None
    assert r.counts.mac == 2 and r.counts.stale == 0


def test_a_flood_of_a_links_frames_is_a_rate_alert_and_the_link_is_held() -> None:
    r = receiver()
    first = frames.Command(2, 0, 1.0, 0)
    assert r.on_frame(raw(first), expect_seq=0) is not None
    for _ in range(20):  # replays of the genuine frame: stale or repeated, never applied
        r.on_frame(raw(first), expect_seq=0)
    r.tick(0)
    assert r.counts.rate == 1 and r.attacked(1) and not r.attacked(ATTACK_TICKS)


def test_a_plant_that_woke_periods_late_finds_their_commands_queued_and_no_flood() -> None:
    """A plant's host that stalls finds the commands sent meanwhile (for ticks ahead of the
    one it is on) queued: their rate, not a flood. Exactly the late periods' worth and the
    current one's pass; one frame more is a flood; a check spends the allowance."""
    for extra, alerts in ((0, 0), (1, 1)):
        r = receiver()
        r.slept(11)
        queued = [raw(frames.Command(2, j, 1.0, j % 16)) for j in range(12)]
        n = 0
        for k in range(12 * RATE_FACTOR + extra):  # the queue, and repeats of it
            n += r.on_frame(queued[k % 12], expect_seq=0) is not None
        r.tick(0)
        assert n == 1 and r.counts.rate == alerts and r.attacked(1) == bool(alerts)
    r = receiver()
    r.slept(1)
    r.slept(1)
    for _ in range(3 * RATE_FACTOR):
        r.on_frame(raw(frames.Command(2, 0, 1.0, 0)), expect_seq=0)
    r.tick(0)
    assert r.counts.rate == 0
    for _ in range(RATE_FACTOR + 1):
        r.on_frame(raw(frames.Command(2, 1, 1.0, 1)), expect_seq=1)
    r.tick(P)
    assert r.counts.rate == 1


def test_a_stalled_forwarders_backlog_is_its_rate_and_replays_are_a_flood() -> None:
    """A DoS proxy (or controller host) that stalled delivers the commands of the ticks it
    owes at once, one new tick each: their periods' worth passes, one frame more does not.
    The same commands again claim no new tick: a flood."""
    cmds = [raw(frames.Command(2, k, 1.0, k % 16)) for k in range(20)]

    def steady(r: CommandReceiver) -> None:
        for k in range(8):
            r.on_frame(cmds[k], expect_seq=k)
            r.tick(k * P)

    for extra, alerts in ((0, 0), (1, 1)):
        r = receiver()
        steady(r)
        for k in range(12 * RATE_FACTOR + extra):  # ticks 8..19, at tick 19, and repeats
            r.on_frame(cmds[8 + k % 12], expect_seq=19)
        r.tick(19 * P)
        assert r.counts.rate == alerts
    r = receiver()
    steady(r)
    for k in range(8, 20):
        r.on_frame(cmds[k], expect_seq=19)
    r.tick(19 * P)
    for k in range(8, 20):
        r.on_frame(cmds[k], expect_seq=20)
    r.tick(20 * P)
    assert r.counts.rate == 1


def test_an_alert_makes_the_plant_hold_the_last_trusted_input() -> None:
    r = receiver("hold")
    for k in range(3):
        r.on_frame(raw(frames.Command(2, k, 1.0 + k, k % 16)), expect_seq=k)
        r.tick(k * P)
    # Tick 3: the forgery (+20 m/s^2, CRC and counter right) is applied, as E2E cannot tell.
    assert r.on_frame(raw(frames.Command(2, 3, 20.0, 3)), expect_seq=3) is not None
    assert r.tick(3 * P) == 20.0
    # The genuine frame of tick 3 comes late: the alert. The link is now attacked: the plant
    # times out at once and holds tick 1's input (ALARM_MARGIN before the disputed tick: the
    # forger's frames may have been queued ahead of two genuine ones), not the forgery.
    r.on_frame(raw(frames.Command(2, 3, 4.0, 3)), expect_seq=4)
    assert r.counts.conflict == 1
    assert r.tick(4 * P) == 2.0 and r.status().hold
    # Genuine and forged frames alike are not applied while the link is attacked ...
    for k in range(5, 5 + 50):
        assert r.on_frame(raw(frames.Command(2, k, 9.0, k % 16)), expect_seq=k) is None
        assert r.tick(k * P) == 2.0 and r.status().hold
    assert r.counts.quarantined == 50
    # ... and commands are applied again once the attack is over.
    k = 4 + ATTACK_TICKS
    for j in range(k, k + 10):
        r.on_frame(raw(frames.Command(2, j, 1.5, j % 16)), expect_seq=j)
        u = r.tick(j * P)
    assert u == 1.5 and not r.status().hold
