"""python-can's short flags and --bus-kwargs, and shell completion of scenario names."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from nvsc.errors import ConfigError
from nvsc_cli.main import cli
from nvsc_cli.run import bus_kwargs_options


def invoke(*args: str, env: dict[str, str] | None = None):
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None, **(env or {})},
                              prog_name="nvsc")  # fmt: skip


def test_short_flags_mean_the_long_ones() -> None:
    r = invoke("run", "paper-dos", "-c", "239.0.0.1,ff11::1")
    assert r.exit_code == 2 and "--can-channel: '239.0.0.1' is not an interface-local" in r.output
    r = invoke("run", "paper-dos", "-i", "udp_multicast", "-b", "0")
    assert r.exit_code == 2 and "'-b' / '--can-bitrate'" in r.output
    r = invoke("log", "replay", "x.mcap", "-i", "virtual", "-c", "a")
    assert r.exit_code == 2 and "x.mcap" in r.output  # the options parsed; the file is missing


@pytest.mark.parametrize(
    ("pairs", "iface", "want"),
    [
        (("port=43113",), "udp_multicast", ("43113", None, {})),
        (("port=43113 hop_limit=0",), "udp_multicast", ("43113", None, {})),
        (("bitrate=500000", "fd=true,receive_own_messages=False"), "socketcan",
         (None, 500000, {"fd": True, "receive_own_messages": False})),
        (("data_bitrate=2000000 sjw_abr=1.5 name=x",), "pcan",
         (None, None, {"data_bitrate": 2000000, "sjw_abr": 1.5, "name": "x"})),
    ],
)  # fmt: skip
def test_bus_kwargs_as_python_can_reads_them(pairs, iface, want) -> None:
    assert bus_kwargs_options(pairs, iface, None, None) == want


@pytest.mark.parametrize(
    ("pairs", "iface", "port", "message"),
    [
        (("hop_limit=1",), "udp_multicast", None, "hop_limit: must be 0"),
        (("channel=vcan0",), "socketcan", None, "channel: give it with -c/--can-channel"),
        (("interface=kvaser",), "socketcan", None, "interface: give it with -i"),
        (("port=1",), "udp_multicast", "2", "port: 1 disagrees with --can-port 2"),
        (("bitrate=fast",), "socketcan", None, "bitrate: expected a bitrate of 1..10000000"),
        (("fd=true",), "udp_multicast", None, "udp_multicast takes only port"),
        (("=3",), "socketcan", None, "expected KEY=VALUE, got '=3'"),
        (("port",), "socketcan", None, "expected KEY=VALUE, got 'port'"),
    ],
)  # fmt: skip
def test_bad_bus_kwargs_are_one_line_errors(pairs, iface, port, message) -> None:
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        bus_kwargs_options(pairs, iface, port, None)


def test_a_bad_bus_kwarg_on_the_command_line() -> None:
    r = invoke("run", "paper-dos", "--bus-kwargs", "hop_limit=2")
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [
        "nvsc: error: --bus-kwargs: hop_limit: must be 0: frames must stay on this host"
    ]


def test_scenario_names_complete() -> None:
    env = {"_NVSC_COMPLETE": "bash_complete", "COMP_WORDS": "nvsc simulate paper-d",
           "COMP_CWORD": "2"}  # fmt: skip
    r = invoke(env=env)
    items = r.output.splitlines()
    assert "plain,paper-dos" in items and "plain,paper-dos-zim" in items
    assert "file,paper-d" in items  # a scenario file completes too
    assert not any(i.startswith("plain,paper-nodos") for i in items)
    r = invoke(env={**env, "COMP_WORDS": "nvsc run x --can-i", "COMP_CWORD": "3"})
    assert "plain,--can-interface" in r.output.splitlines()


@pytest.mark.parametrize(
    ("args", "want"),
    [
        (("--can-channel", "ff11::zz,ff11::2"),
         "--can-channel: 'ff11::zz' is not an interface-local IPv6 group (ff11::/16): Only hex"),
        (("--can-channel", "ff11::1,ff02::1"),
         "--can-channel: 'ff02::1' is not an interface-local IPv6 group (ff11::/16): frames"),
        (("--can-channel", "ff11:1::1,ff11::2", "--can-port", "41000,41001,41002"),
         None),  # ff11:1::1 is in ff11::/16: the three ports for two groups are what fails
        (("--can-port", "70000"), "--can-port: '70000' is not a UDP port (1-65535), in '70000'"),
        (("--can-port", "43000,0"), "--can-port: '0' is not a UDP port (1-65535), in '43000,0'"),
        (("--bus-kwargs", "port=abc"), "--can-port: 'abc' is not a UDP port (1-65535)"),
        (("--can-port", "43000,43000"), "--can-port: expected distinct ports"),
    ],
)  # fmt: skip
def test_udp_multicast_groups_and_ports_are_checked_before_a_socket_opens(args, want) -> None:
    """Each bad value is one line naming the option (a group that is no IPv6 address used to
    pass the prefix check and fail at the socket, with python-can's shutdown warning)."""
    r = invoke("run", "paper-dos", "--transport", "can", *args)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1, r.output
    if want is None:
        assert "--can-channel" not in lines[0] and "--can-port" in lines[0], lines[0]
    else:
        assert lines[0].startswith(f"nvsc: error: {want}"), lines[0]


def test_the_placement_help_describes_every_placement_of_the_registry() -> None:
    from nvsc.runtime.placement import PLACEMENTS, summaries

    text = " ".join(invoke("run", "--help").output.split())
    for name in PLACEMENTS:
        assert f"{name}: {summaries()[name][:1].lower()}{summaries()[name][1:]}" in text, name
