"""``bus.dbc``: a DBC that moves nvsc's frames to other identifiers. Good overrides give the
map and the CAN endpoints translate both ways; bad ones are one error naming file, message
and signal; a fuzzed DBC is accepted or refused with a DbcError, never anything else."""

from __future__ import annotations

import re
import uuid
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nvsc.errors import TransportError
from transport import frames, ids
from transport.base import open_transport
from transport.dbcmap import DbcError, read_id_map

DBC = frames.DBC_PATH.read_text()
CMD1 = ids.COMMAND.can_id(1)  # 0x301
REF = ids.LEADER_REF.can_id()


def moved(text: str, name: str, new_id: int) -> str:
    out, n = re.subn(rf"^BO_ \d+ {name}:", f"BO_ {new_id} {name}:", text, flags=re.M)
    assert n == 1, name
    return out


def write(tmp_path: Path, text: str | bytes, name: str = "o.dbc") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def test_the_built_in_dbc_moves_nothing(tmp_path: Path) -> None:
    assert read_id_map(frames.DBC_PATH) == {}


def test_a_full_dbc_with_moved_identifiers(tmp_path: Path) -> None:
    text = moved(moved(DBC, "Command_1", 0x401), "LeaderRef", 0x0F0)
    assert read_id_map(write(tmp_path, text)) == {CMD1: 0x401, REF: 0x0F0}


def test_a_partial_dbc_moves_only_what_it_names(tmp_path: Path) -> None:
    db = cantools.database.load_string(DBC, strict=True)
    keep = db.get_message_by_name("Command_2")
    keep.frame_id = 0x555
    part = cantools.database.can.Database(messages=[keep], nodes=db.nodes)
    p = write(tmp_path, part.as_dbc_string())
    assert read_id_map(p) == {ids.COMMAND.can_id(2): 0x555}


@pytest.mark.parametrize(
    ("edit", "needles"),
    [
        (lambda t: moved(t, "Command_1", 0x302), ["'Command_1'", "'Command_2'", "0x302"]),
        (lambda t: moved(t, "Command_1", 0x001), ["'Command_1'", "junk", "0x001"]),
        (
            lambda t: t.replace("BO_ 769 Command_1:", "BO_ 2147484417 Command_1:"),
            ["'Command_1'", "11-bit"],
        ),
        (
            lambda t: t.replace("BO_ 769 Command_1:", "BO_ 769 Comand_1:"),
            ["'Comand_1'", "not an nvsc frame"],
        ),
        (
            lambda t: t.replace("BO_ 769 Command_1: 8", "BO_ 769 Command_1: 7", 1),
            ["Command_1", "does not fit"],
        ),
        (
            lambda t: t.replace("BO_ 769 Command_1: 8", "BO_ 769 Command_1: 12", 1),
            ["'Command_1'", "12 bytes"],
        ),
    ],
    ids=["collision", "flood-id", "extended", "unknown-name", "too-short", "too-long"],
)
def test_bad_messages_are_named(tmp_path: Path, edit, needles) -> None:
    with pytest.raises(DbcError) as e:
        read_id_map(write(tmp_path, edit(DBC)))
    msg = str(e.value)
    assert "\n" not in msg and str(tmp_path) in msg
    for n in needles:
        assert n in msg, msg


def _command_1_block(text: str) -> tuple[int, int]:
    a = text.index("BO_ 769 Command_1:")
    return a, text.index("\n\n", a)


@pytest.mark.parametrize(
    ("old", "new", "needles"),
    [
        (" SG_ u_mps2 : ", " SG_ u_ms2 : ", ["'u_ms2'", "not in nvsc's"]),
        (" SG_ crc : 0|8@1+", " SG_ crc : 7|8@0+", ["'crc'", "start bit 7", "byte order"]),
        ("(0.01,0)", "(0.02,0)", ["scale 0.02 (nvsc's 0.01)"]),
        ("(0.01,0)", "(0.01,1)", ["offset 1"]),
        ("|16@1-", "|15@1-", ["length 15"]),
    ],
    ids=["renamed-signal", "byte-order", "scale", "offset", "length"],
)
def test_a_layout_unlike_nvscs_is_named_by_signal(tmp_path: Path, old, new, needles) -> None:
    a, b = _command_1_block(DBC)
    block = DBC[a:b]
    assert old in block, (old, block)
    text = DBC[:a] + block.replace(old, new, 1) + DBC[b:]
    with pytest.raises(DbcError) as e:
        read_id_map(write(tmp_path, text))
    msg = str(e.value)
    assert "Command_1" in msg and "\n" not in msg
    for n in needles:
        assert n in msg, msg


def test_a_missing_signal_is_named(tmp_path: Path) -> None:
    a, b = _command_1_block(DBC)
    lines = DBC[a:b].splitlines()
    gone = next(ln for ln in lines if " SG_ alive " in ln)
    text = DBC[:a] + "\n".join(ln for ln in lines if ln != gone) + DBC[b:]
    with pytest.raises(DbcError, match=r"'Command_1': signal 'alive' is missing"):
        read_id_map(write(tmp_path, text))


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (None, "cannot read"),
        (b"", "not a valid dbc"),
        (b"\x00\x01\x02garbage", "binary"),
        ("BO_ x y\n", "line 1"),
        (
            'VERSION ""\nBO_ 769 Command_1: 8 Controller\n SG_ a : 0|8@1+ (1,0) [0|1] "" X\n'
            ' SG_ b : 4|8@1+ (1,0) [0|1] "" X\n',
            "overlap",
        ),
    ],
    ids=["missing", "empty", "binary", "syntax", "overlapping-signals"],
)
def test_unreadable_files(tmp_path: Path, content, needle) -> None:
    p = tmp_path / "o.dbc"
    if content is not None:
        write(tmp_path, content)
    with pytest.raises(DbcError) as e:
        read_id_map(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)
    assert needle in str(e.value).lower(), str(e.value)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    cuts=st.lists(
        st.tuples(st.integers(0, len(DBC) - 1), st.integers(0, 12), st.text(max_size=6)),
        min_size=1, max_size=4,
    )
)  # fmt: skip
def test_fuzzed_dbc_text_is_accepted_or_refused_cleanly(tmp_path: Path, cuts) -> None:
    text = DBC
    for at, n, ins in cuts:
        text = text[:at] + ins + text[at + n :]
    p = tmp_path / "fuzz.dbc"
    p.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        m = read_id_map(p)
    except DbcError as e:
        assert "\n" not in str(e) and str(p) in str(e)
        return
    # Accepted: a one-to-one map of nvsc identifiers to 11-bit ones, none on the junk id.
    nvsc_ids = {msg.frame_id for msg in frames.database().messages}
    assert set(m) <= nvsc_ids
    wire = {m.get(i, i) for i in nvsc_ids}
    assert len(wire) == len(nvsc_ids) and ids.FLOOD_ID not in wire
    assert all(0 <= w <= 0x7FF for w in wire)


def _virtual_pair(id_map: dict[int, int]):
    ch = f"nvsc-{uuid.uuid4().hex[:8]}"
    mapped = open_transport("can", interface="virtual", channel=ch, id_map=id_map)
    raw = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    return mapped, raw


def test_the_can_endpoint_translates_both_ways() -> None:
    mapped, raw = _virtual_pair({CMD1: 0x401})
    try:
        cid, data = frames.encode(frames.Command(1, 7, 0.5, 7))
        mapped.send(cid, data)
        m = raw.recv(1.0)
        assert m is not None and m.arbitration_id == 0x401 and bytes(m.data) == data
        st_id, st_data = frames.encode(frames.VehicleState(1, 1.0, 2.0, 0.0), None)[:2]
        mapped.send(st_id, st_data)  # not moved: on its own identifier
        m = raw.recv(1.0)
        assert m is not None and m.arbitration_id == st_id
        raw.send(can.Message(arbitration_id=0x401, data=data, is_extended_id=False))
        f = mapped.recv(1.0)
        assert f is not None and f.can_id == CMD1 and frames.decode(f.can_id, f.data).seq == 7
        # Other traffic on the identifier Command_1 left is not Command_1.
        raw.send(can.Message(arbitration_id=CMD1, data=data, is_extended_id=False))
        raw.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        f = mapped.recv(1.0)
        assert f is not None and f.can_id == 0x123
    finally:
        mapped.close()
        raw.shutdown()


def test_filters_are_given_in_nvsc_identifiers() -> None:
    ch = f"nvsc-{uuid.uuid4().hex[:8]}"
    flt = [{"can_id": CMD1, "can_mask": 0x7FF, "extended": False}]
    mapped = open_transport("can", interface="virtual", channel=ch, id_map={CMD1: 0x401},
                            can_filters=flt)  # fmt: skip
    raw = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        raw.send(can.Message(arbitration_id=0x302, data=bytes(8), is_extended_id=False))
        raw.send(can.Message(arbitration_id=0x401, data=bytes(8), is_extended_id=False))
        f = mapped.recv(1.0)
        assert f is not None and f.can_id == CMD1
        assert mapped.recv(0.1) is None
    finally:
        mapped.close()
        raw.shutdown()


def test_a_map_that_is_not_one_to_one_is_refused() -> None:
    with pytest.raises(TransportError, match="one-to-one"):
        open_transport("can", interface="virtual", channel="nvsc-x", id_map={1: 5, 2: 5})
