"""Frame codecs against the DBC: round trips, E2E CRC and counter, strict errors."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nvsc.errors import FrameError
from transport import ids
from transport.dbcgen import render
from transport.e2e import CounterCheck, CounterStatus, crc8
from transport.frames import (
    DBC_PATH,
    Command,
    CrcError,
    LeaderRef,
    LeaderState,
    NodeHello,
    PlantStatus,
    RunStart,
    VehicleState,
    database,
    decode,
    encode,
    encode_pair,
    peek_tick,
)

vehicles = st.integers(1, ids.MAX_VEHICLE)
pos = st.floats(-500_000, 500_000)
vel = st.floats(-65, 65)
acc = st.floats(-32, 32)
cmd = st.floats(-327, 327)


def test_dbc_is_current_and_readable_by_cantools():
    assert DBC_PATH.read_text() == render(), "run: python -m transport.dbcgen > transport/nvsc.dbc"
    db = cantools.database.load_file(str(DBC_PATH))
    m = db.get_message_by_name("Command_5")
    assert m.frame_id == ids.COMMAND.can_id(5) and m.length == 8 and m.cycle_time == 10
    # Run control (3), leader (3), per vehicle 4 kinds for every follower and a channel's.
    assert len(db.messages) == 6 + 4 * (ids.MAX_FOLLOWERS + 1)


@given(st.integers(0, 0xFFFF), st.binary(max_size=16))
def test_crc8_table_equals_crccheck(data_id: int, payload: bytes):
    from crccheck.crc import Crc8SaeJ1850

    want = Crc8SaeJ1850.calc(data_id.to_bytes(2, "little") + payload)
    assert crc8(data_id, payload) == want


def test_crc8_sae_j1850_check_value():
    # The catalogue check value of CRC-8/SAE-J1850 is 0x4B for "123456789"; with a data ID
    # prefix the same routine runs over the ID bytes first.
    from crccheck.crc import Crc8SaeJ1850

    assert Crc8SaeJ1850.calc(b"123456789") == 0x4B
    assert crc8(0x3231, b"3456789") == 0x4B  # "12" as a little-endian data ID


@settings(max_examples=200, deadline=None)
@given(v=vehicles, p=pos, vv=vel, a=acc, tag=st.integers(0, 3))
def test_state_round_trip_within_half_lsb(v, p, vv, a, tag):
    out = decode(*encode(VehicleState(v, p, vv, a, tag)))
    assert out.vehicle == v and out.tag == tag
    assert abs(out.p_m - p) <= 0.0005 + 1e-9
    assert abs(out.v_mps - vv) <= 0.001 + 1e-9
    assert abs(out.a_mps2 - a) <= 0.0005 + 1e-9
    lead = decode(*encode(LeaderState(p, vv, a)))
    assert isinstance(lead, LeaderState) and abs(lead.p_m - p) <= 0.0005 + 1e-9


@settings(max_examples=200, deadline=None)
@given(v=vehicles, seq=st.integers(0, 65535), u=cmd, alive=st.integers(0, 15))
def test_command_round_trip(v, seq, u, alive):
    out = decode(*encode(Command(v, seq, u, alive)))
    assert (out.vehicle, out.seq, out.alive) == (v, seq, alive)
    assert abs(out.u_mps2 - u) <= 0.005 + 1e-9


@settings(max_examples=300, deadline=None)
@given(
    v=vehicles, seq=st.integers(0, 65535), u=cmd, alive=st.integers(0, 15), bit=st.integers(0, 63)
)
def test_every_single_bit_flip_of_a_command_is_caught(v, seq, u, alive, bit):
    cid, data = encode(Command(v, seq, u, alive))
    bad = bytearray(data)
    bad[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(CrcError):
        decode(cid, bytes(bad))


def test_command_for_another_vehicle_fails_its_crc():
    _, data = encode(Command(3, 10, 1.0, 2))
    with pytest.raises(CrcError, match="Command_4"):
        decode(ids.COMMAND.can_id(4), data)


def test_status_and_ref_round_trip():
    x = VehicleState(7, 1.0, 2.0, 3.0)
    s = PlantStatus(7, True, 1234, -12.34, tick=65535, valid=False, alive=9)
    (_, xd), (sid, sd) = encode_pair(x, s)
    assert decode(sid, sd, companion=xd) == s
    for hello in (NodeHello(3, 32, 2, 255), NodeHello(5, 0, 0, 0)):
        assert decode(*encode(hello)) == hello
    start = RunStart(1_797_134_884_745_203_651)  # 64-bit exact, no float rounding
    assert decode(*encode(start)) == start
    r = LeaderRef(-51.2345, 65535, alive=15)
    (_, ld), (rid, rd) = encode_pair(LeaderState(1.0, 2.0, 3.0), r)
    out = decode(rid, rd, companion=ld)
    assert (out.tick, out.alive) == (65535, 15) and abs(out.f0_mps3 - r.f0_mps3) < 5e-5


def test_a_pair_frame_needs_the_state_it_protects():
    with pytest.raises(FrameError, match="PlantStatus_2: needs the payload"):
        encode(PlantStatus(2, False, 0, 0.0))


@settings(max_examples=300, deadline=None)
@given(v=vehicles, tick=st.integers(0, 65535), alive=st.integers(0, 15), bit=st.integers(0, 127),
       p=pos, u=cmd)  # fmt: skip
def test_every_single_bit_flip_of_a_state_pair_is_caught(v, tick, alive, bit, p, u):
    (_, xd), (sid, sd) = encode_pair(VehicleState(v, p, 1.0, -0.5),
                                     PlantStatus(v, False, 3, u, tick, True, alive))  # fmt: skip
    pair = bytearray(xd + sd)
    pair[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(CrcError):
        decode(sid, bytes(pair[8:]), companion=bytes(pair[:8]))


def test_a_status_with_another_vehicles_or_ticks_state_fails_its_crc():
    (_, x2), (sid, sd) = encode_pair(VehicleState(2, 10.0, 1.0, 0.0), PlantStatus(2, False, 0, 0.0))
    (_, x3), _ = encode_pair(VehicleState(3, 10.0, 1.0, 0.0), PlantStatus(3, False, 0, 0.0))
    (_, x2b), _ = encode_pair(VehicleState(2, 10.001, 1.0, 0.0), PlantStatus(2, False, 0, 0.0))
    assert x2 == x3  # the state frames alone are identical: the status tells them apart
    decode(sid, sd, companion=x2)
    with pytest.raises(CrcError):
        decode(ids.PLANT_STATUS.can_id(3), sd, companion=x2)
    with pytest.raises(CrcError):
        decode(sid, sd, companion=x2b)


def test_strict_errors_name_the_frame():
    with pytest.raises(FrameError, match="Command_2"):
        encode(Command(2, 1, 400.0, 0))  # out of the int16 range at 0.01
    with pytest.raises(FrameError, match="Command_2"):
        encode(Command(2, 1, float("inf"), 0))
    with pytest.raises(FrameError, match="unknown frame id 0x7FF"):
        decode(0x7FF, bytes(8))
    cid, data = encode(VehicleState(1, 0.0, 0.0, 0.0))
    with pytest.raises(FrameError, match=r"VehicleState_1 \(0x201\): length 7, expected 8"):
        decode(cid, data[:7])
    with pytest.raises(FrameError, match="VehicleState_128"):
        encode(VehicleState(ids.MAX_VEHICLE + 1, 0.0, 0.0, 0.0))
    # Beyond the DBC's shared-bus list: laid out as the per-vehicle channels' message.
    cid, data = encode(VehicleState(ids.MAX_FOLLOWERS + 1, 1.5, 0.0, 0.0))
    assert cid == ids.VEHICLE_STATE.base_id + ids.MAX_FOLLOWERS + 1
    assert decode(cid, data) == VehicleState(ids.MAX_FOLLOWERS + 1, 1.5, 0.0, 0.0)


def test_alive_counter_states():
    c = CounterCheck(max_delta=3)
    assert c.check(14) is CounterStatus.INITIAL
    assert c.check(15) is CounterStatus.OK
    assert c.check(15) is CounterStatus.REPEATED
    assert c.check(1) is CounterStatus.OK_SOME_LOST  # wraps: 15 -> 1 is +2
    assert c.check(6) is CounterStatus.WRONG_SEQUENCE
    assert c.last == 6  # Profile 1 re-synchronises on the counter it received
    c.resync()
    assert c.check(6) is CounterStatus.INITIAL
    assert all(
        s.accepted for s in (CounterStatus.INITIAL, CounterStatus.OK, CounterStatus.OK_SOME_LOST)
    )
    assert not CounterStatus.REPEATED.accepted and not CounterStatus.WRONG_SEQUENCE.accepted


def test_zenoh_keys_and_ids_come_from_one_map():
    assert ids.COMMAND.key("nvsc/run1", 3) == "nvsc/run1/vehicle/3/command"
    assert ids.lookup(ids.PLANT_STATUS.can_id(9)) == (ids.PLANT_STATUS, 9)
    assert ids.lookup(ids.LEADER_REF.can_id()) == (ids.LEADER_REF, 0)
    seen = {
        k.can_id(v)
        for k in ids.KINDS
        for v in (range(1, ids.MAX_FOLLOWERS + 1) if k.per_vehicle else [0])
    } | {k.base_id for k in ids.KINDS if k.per_vehicle}  # the per-vehicle channels' messages
    assert len(seen) == len(database().messages)


@given(vehicles, st.integers(0, 65535), st.booleans())
def test_peek_tick_reads_what_decode_reads(v: int, tick: int, leader: bool):
    state = LeaderState(1.0, 2.0, 0.5) if leader else VehicleState(v, 1.0, 2.0, 0.5)
    status = LeaderRef(0.25, tick, 3) if leader else PlantStatus(v, False, 7, 0.5, tick, True, 3)
    _, (cid, data) = encode_pair(state, status)
    assert peek_tick(cid, data) == tick == decode(cid, data).tick
    assert peek_tick(cid, data[:7]) is None
    assert peek_tick(ids.COMMAND.can_id(v), bytes(8)) is None


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 32), st.integers(0, 65535), st.floats(-15, 15), st.integers(0, 15),
       st.integers(0, 7), st.integers(0, 255))  # fmt: skip
def test_a_frame_decoded_again_is_the_same_and_a_corrupt_one_fails_every_time(
    v: int, seq: int, u: float, alive: int, byte: int, flip: int
) -> None:
    from transport import frames as fr

    cid, data = encode(Command(v, seq, u, alive))
    first = decode(cid, data)
    assert decode(cid, bytearray(data)) == first == decode(cid, data)
    bad = bytearray(data)
    bad[byte] ^= flip or 1
    # one flipped byte: the CRC (or a signal's range) refuses it, however often it comes
    for _ in range(2):
        try:
            got = decode(cid, bytes(bad))
        except FrameError:
            continue
        assert got != first  # never the good frame's value under a corrupt payload
    # a full memo starts again and still decodes
    fr._DECODED.clear()
    fr._DECODED.update({(i, b"", None): first for i in range(fr._DECODED_MAX)})
    assert decode(cid, data) == first and len(fr._DECODED) == 1


def _strict(msg, sig):
    try:
        return msg.encode(sig, strict=True, scaling=True)
    except (
        cantools.database.errors.EncodeError,
        ValueError,
        KeyError,
        TypeError,
        OverflowError,
    ) as exc:
        return type(exc)


_value = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**40), 2**40), st.booleans(),
    st.just("1"), st.none(),
)  # fmt: skip


@settings(max_examples=400)
@given(st.sampled_from([k for k in ids.KINDS]), st.data())
def test_the_fast_strict_check_passes_only_what_cantools_strict_mode_encodes(kind, data):
    """The encoder's own range check lets cantools skip its strict one only where that one
    passes, and the bytes are then the strict ones; everything else goes to cantools."""
    from transport.frames import _codec, _encodable

    msg = _codec(kind, kind.can_id(1) if kind.per_vehicle else kind.can_id())
    names = [s.name for s in msg.signals]
    sig = {}
    for s in msg.signals:
        lo, hi = s.minimum, s.maximum
        near = st.floats(lo - abs(hi - lo) * 1e-3 - 1, hi + abs(hi - lo) * 1e-3 + 1)
        sig[s.name] = data.draw(st.one_of(near, near.map(float), _value) if lo is not None
                                else _value)  # fmt: skip
    if data.draw(st.booleans()) and names:  # a missing or an extra signal
        if data.draw(st.booleans()):
            del sig[data.draw(st.sampled_from(names))]
        else:
            sig["extra"] = 0
    if _encodable(msg, sig):
        assert msg.encode(sig, strict=False, scaling=True) == _strict(msg, sig)
    # and the encoder as a whole is cantools' strict encoder where that one fails
    if not isinstance(_strict(msg, sig), bytes):
        assert not _encodable(msg, sig)
