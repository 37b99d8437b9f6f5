"""BusSpec: the channels of each layout, how they are named, and the identifiers on them."""

from __future__ import annotations

from pathlib import Path

import pytest

from nvsc.errors import ConfigError, TransportError
from nvsc.runtime.busspec import LAYOUTS, BusSpec, side_of, vehicle_of
from scenarios import dump_toml, load_scenario
from scenarios.schema import BusCfg
from transport import ids
from transport.base import open_transport


def test_layout_choices_are_the_scenario_schemas():
    assert LAYOUTS == BusCfg.__dataclass_fields__["layout"].metadata["choices"]
    assert BusCfg().layout == "auto"
    # auto: per-vehicle channels on CAN, the shared key space on zenoh.
    assert BusSpec.local("can", "udp_multicast").for_run("auto", 3).layout == "per-vehicle"
    assert BusSpec.local("zenoh").for_run("auto", 3).layout == "shared"


def test_channels_per_layout():
    shared = BusSpec.local("can", "udp_multicast").for_run("shared", 20)
    assert shared.channels() == ("ctrl", "plant")
    assert shared.channel("ctrl", 3) == "ctrl"
    pv = BusSpec.local("can", "udp_multicast").for_run("per-vehicle", 3)
    assert pv.channels() == tuple(f"{s}/{v}" for s in ("ctrl", "plant") for v in range(4))
    assert pv.channel("plant", 2) == "plant/2"
    assert [side_of(c) for c in pv.channels()] == ["ctrl"] * 4 + ["plant"] * 4
    assert [vehicle_of(c) for c in pv.channels()] == [0, 1, 2, 3] * 2
    # udp_multicast: one group per side, a port per channel, consecutive (a node started by
    # hand names the first), all distinct.
    assert len(set(pv.can_channels[:4])) == 1 and len(set(pv.can_channels[4:])) == 1
    assert list(pv.can_ports) == list(range(pv.can_ports[0], pv.can_ports[0] + 8))
    # Laying out again changes nothing (the supervisor does it after the CLI).
    assert pv.for_run("per-vehicle", 3) == pv
    assert BusSpec.from_json(pv.to_json()) == pv


def test_v2v_links_attacked_apart_get_channels_of_their_own():
    pv = BusSpec.local("can", "udp_multicast").for_run("per-vehicle", 3, ((2, 3), (1, 1), (2, 3)))
    assert pv.v2v == ((1, 1), (2, 3))
    assert pv.channels()[8:] == ("ctrl/1@1", "ctrl/2@3")
    assert [vehicle_of(c) for c in pv.channels()[8:]] == [1, 2]
    assert pv.heard_on(2, 3) == "ctrl/2@3" and pv.heard_on(2, 1) == "ctrl/2"
    # On the controllers' group, a port each, consecutive after the others.
    assert set(pv.can_channels[8:]) == set(pv.can_channels[:4]) != set(pv.can_channels[4:8])
    assert list(pv.can_ports) == list(range(pv.can_ports[0], pv.can_ports[0] + 10))
    # Vehicle 2's frames on it: its own identifiers, as on ctrl/2 (its E2E data IDs hold).
    assert pv.can_config("ctrl/2@3")["id_map"] == pv.can_config("ctrl/2")["id_map"]
    assert pv.for_run("per-vehicle", 3, pv.v2v) == pv
    assert BusSpec.from_json(pv.to_json()) == pv
    assert any(line.startswith("ctrl/2@3: vehicle 2's broadcast as controller 3 hears it")
               for line in pv.describe())  # fmt: skip
    # What nvsc log info says of a log of such a run.
    from nvsc.logtools import _layout_of

    assert _layout_of(pv.to_json()) == {"layout": "per-vehicle", "channels": 10}
    # A run without such links has none (and the shared layout cannot have them).
    assert BusSpec.local("can", "virtual").for_run("per-vehicle", 3).v2v == ()
    with pytest.raises(TransportError, match=r"needs bus\.layout = per-vehicle"):
        BusSpec.local("can", "virtual").for_run("shared", 3, ((2, 3),))


def test_per_vehicle_channels_reuse_identifiers_on_the_wire():
    pv = BusSpec.local("can", "udp_multicast").for_run("per-vehicle", 40)
    for v in (1, 7, 40):
        m = pv.can_config(f"ctrl/{v}")["id_map"]
        assert m == {k.can_id(v): k.base_id for k in ids.KINDS if k.per_vehicle}
    assert "id_map" not in pv.can_config("plant/0")  # the leader's identifiers are its own
    # A bus.dbc override that moves the channels' Command moves it on every vehicle's.
    moved = BusSpec(**{**vars(pv), "can_id_map": ((ids.COMMAND.base_id, 0x123),)})
    assert moved.can_config("plant/9")["id_map"][ids.COMMAND.can_id(9)] == 0x123


def test_frames_on_a_per_vehicle_channel_carry_the_base_identifier():
    """What a python-can tool on vehicle 2's channel sees: the DBC's per-vehicle-channel
    messages; what the endpoint delivers: nvsc's identifiers of vehicle 2."""
    pv = BusSpec.local("can", "virtual").for_run("per-vehicle", 3)
    cfg = pv.can_config("plant/2")
    import can

    with open_transport("can", **cfg) as port, can.Bus(interface="virtual",
                                                       channel=cfg["channel"]) as tool:  # fmt: skip
        port.send(ids.COMMAND.can_id(2), bytes(8))
        msg = tool.recv(1.0)
        assert msg is not None and msg.arbitration_id == ids.COMMAND.base_id
        tool.send(can.Message(arbitration_id=ids.VEHICLE_STATE.base_id, data=bytes(8),
                              is_extended_id=False))  # fmt: skip
        got = port.recv(1.0)
        assert got is not None and got.can_id == ids.VEHICLE_STATE.can_id(2)


def test_layouts_refuse_what_does_not_fit():
    with pytest.raises(TransportError, match="at most 32 followers"):
        BusSpec.local("can", "udp_multicast").for_run("shared", 33)
    BusSpec.local("zenoh").for_run("shared", 33)  # keys carry the vehicle
    with pytest.raises(TransportError, match="at most 127"):
        BusSpec.local("can", "udp_multicast").for_run("per-vehicle", 128)
    with pytest.raises(TransportError, match=r"bus\.layout 'ring'"):
        BusSpec.local("zenoh").for_run("ring", 3)
    with pytest.raises(TransportError, match="8 channels"):
        BusSpec("can", "socketcan", ("vcan0", "vcan1")).for_run("per-vehicle", 3)
    fixed = BusSpec(**{**vars(BusSpec.local("can", "udp_multicast")), "can_ports": (40000, 40001),
                       "fixed_ports": True})  # fmt: skip
    with pytest.raises(TransportError, match="8 channels need 8 ports"):
        fixed.for_run("per-vehicle", 3)
    first = BusSpec(**{**vars(fixed), "can_ports": (40000,)}).for_run("per-vehicle", 3)
    assert first.can_ports == tuple(range(40000, 40008))


def test_auto_takes_the_shared_sides_when_two_are_named():
    two = BusSpec("can", "socketcan", ("vcan0", "vcan1")).for_run("auto", 5)
    assert two.layout == "shared" and two.channels() == ("ctrl", "plant")
    udp = BusSpec(**{**vars(BusSpec.local("can", "udp_multicast")), "can_ports": (40000, 40001),
                     "fixed_ports": True}).for_run("auto", 5)  # fmt: skip
    assert udp.layout == "shared" and udp.can_ports == (40000, 40001)
    with pytest.raises(TransportError, match="12 channels"):  # two names, not a base: refused
        BusSpec("can", "virtual", ("x-ctrl", "y")).for_run("per-vehicle", 5)


def test_a_dbc_move_of_one_vehicles_message_applies_on_its_channel():
    pv = BusSpec.local("can", "udp_multicast").for_run("per-vehicle", 3)
    moved = BusSpec(**{**vars(pv), "can_id_map": ((ids.COMMAND.can_id(1), 0x401),
                                                   (ids.COMMAND.base_id, 0x123))})  # fmt: skip
    assert moved.can_config("ctrl/1")["id_map"][ids.COMMAND.can_id(1)] == 0x401
    assert moved.can_config("ctrl/2")["id_map"][ids.COMMAND.can_id(2)] == 0x123


@pytest.mark.parametrize("text", ["garbage", "[]", '{"transport": "can"}', '{"x": 1}', "null"])
def test_a_bad_bus_json_is_a_one_line_error(text: str) -> None:
    with pytest.raises(ConfigError, match=r"--bus-json.*not a bus spec of nvsc run"):
        BusSpec.from_json(text)


def test_the_node_server_refuses_a_bad_bus_json_in_one_line(tmp_path: Path) -> None:
    """``nvsc node-server`` (started by the supervisor, never by hand) still answers bad
    arguments as every command does."""
    import socket
    import subprocess
    import sys

    toml = tmp_path / "s.toml"
    toml.write_text(dump_toml(load_scenario("paper-dos", (), env={})))
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    with a, b:
        r = subprocess.run([sys.executable, "-m", "nvsc_cli", "node-server", str(toml),
                            "--bus-json", "garbage", "--fd", str(b.fileno())],
                           pass_fds=(b.fileno(),), capture_output=True, text=True)  # fmt: skip
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "--bus-json" in lines[0], r.stderr
