"""``nvsc run`` (a scenario over a bus) and ``nvsc node`` (one node, e.g. on another host)."""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from nvsc.errors import EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_NODE_DIED, EXIT_OVERRUN, ConfigError
from nvsc.files import SMALL_LIMIT
from nvsc.runtime.signals import stop_on_signals
from nvsc_cli.main import InputFile

if TYPE_CHECKING:
    from nvsc.runtime.busspec import BusSpec


#: The fastest CAN bitrate any controller runs (CAN FD data phases reach 8 Mbit/s).
MAX_BITRATE = 10_000_000


def bus_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Options that say where the nodes meet."""
    opts = [
        click.option("--transport", type=click.Choice(["can", "zenoh"]), default="can",
                     show_default=True, help="Bus the nodes talk over."),
        click.option("-i", "--can-interface", default="udp_multicast", show_default=True,
                     help="python-can interface: udp_multicast (processes on this host), "
                     "virtual (threads of one process), socketcan, or any other."),
        click.option("-c", "--can-channel", default=None, metavar="CHANNELS",
                     help="python-can channels, comma-separated: bus.layout shared: CTRL,PLANT "
                     "(e.g. vcan0,vcan1; udp_multicast: two ff11:: groups); per-vehicle: one "
                     "per channel (ctrl/0..N, then plant/0..N), or for udp_multicast one or "
                     "two ff11:: groups (each channel on a port of its own); default: fresh "
                     "ones for udp_multicast and virtual."),
        click.option("--can-port", default=None, metavar="PORTS",
                     help="udp_multicast: the UDP ports of the channels (shared: CTRL,PLANT; "
                     "per-vehicle: one per channel, or the first of consecutive ones); "
                     "default: free ones."),
        click.option("-b", "--can-bitrate", type=click.IntRange(1, MAX_BITRATE), default=None,
                     help="Bitrate for real buses."),
        click.option("--bus-kwargs", "bus_kwargs", multiple=True, metavar="KEY=VALUE ...",
                     help="More python-can Bus arguments, as python-can's tools take them "
                     "(port=43113 is --can-port, bitrate= is -b; e.g. fd=true for socketcan); "
                     "several in one value or repeated. hop_limit can only be 0."),
        click.option("--zenoh-connect", multiple=True, metavar="ENDPOINT",
                     help="zenoh endpoint to connect to (repeatable); default: this run's router."),
        click.option("--zenoh-listen", multiple=True, metavar="ENDPOINT",
                     help="zenoh endpoint to listen on (repeatable)."),
        click.option("--zenoh-mode", type=click.Choice(["client", "peer"]), default="client",
                     show_default=True, help="zenoh session mode of the nodes."),
        click.option("--zenoh-config", type=InputFile(SMALL_LIMIT),
                     default=None, help="zenoh configuration file (JSON5) for the nodes."),
    ]  # fmt: skip
    for o in reversed(opts):
        fn = o(fn)
    return fn


def bus_kwargs_options(
    pairs: tuple[str, ...], can_interface: str, can_port: str | None, can_bitrate: int | None
) -> tuple[str | None, int | None, dict[str, Any]]:
    """``--bus-kwargs`` as python-can's tools read them (``KEY=VALUE``, values cast to int,
    float or bool where they read as one): ``port`` and ``bitrate`` become ``--can-port`` and
    ``--can-bitrate``; the rest go to :class:`can.Bus`. Returns the port, bitrate and rest."""
    rest: dict[str, Any] = {}
    for item in (x for v in pairs for x in v.replace(",", " ").split()):
        key, eq, raw = item.partition("=")
        if not eq or not key.isidentifier():
            raise ConfigError("--bus-kwargs", "", f"expected KEY=VALUE, got {item!r}")
        value: Any = raw
        low = raw.lower()
        if low in ("true", "false"):
            value = low == "true"
        else:
            for cast in (int, float):
                try:
                    value = cast(raw)
                    break
                except ValueError:
                    continue
        if key in ("interface", "bustype", "channel"):
            opt = "-i/--can-interface" if key != "channel" else "-c/--can-channel"
            raise ConfigError("--bus-kwargs", key, f"give it with {opt}")
        if key == "hop_limit" and value != 0:
            raise ConfigError("--bus-kwargs", key, "must be 0: frames must stay on this host")
        if key == "port":
            if can_port is not None and str(value) != can_port:
                raise ConfigError(
                    "--bus-kwargs", key, f"{raw} disagrees with --can-port {can_port}"
                )
            can_port = raw
        elif key == "bitrate":
            if (
                not isinstance(value, int)
                or isinstance(value, bool)
                or not 1 <= value <= MAX_BITRATE
            ):
                raise ConfigError("--bus-kwargs", key, f"expected a bitrate of 1..{MAX_BITRATE} "
                                  f"bit/s, got {raw!r}")  # fmt: skip
            if can_bitrate is not None and value != can_bitrate:
                raise ConfigError("--bus-kwargs", key, f"{raw} disagrees with -b {can_bitrate}")
            can_bitrate = value
        elif key != "hop_limit":  # 0, which nvsc sets anyway
            rest[key] = value
    if rest and can_interface == "udp_multicast":
        raise ConfigError("--bus-kwargs", next(iter(rest)), "udp_multicast takes only port and "
                          "hop_limit=0 here (nvsc sets its groups and ports)")  # fmt: skip
    return can_port, can_bitrate, rest


#: Options of one transport that the other does not read (``nvsc run``, ``nvsc node``).
CAN_OPTIONS = ("can_interface", "can_channel", "can_port", "can_bitrate", "bus_kwargs")
ZENOH_OPTIONS = (
    "zenoh_connect",
    "zenoh_listen",
    "zenoh_mode",
    "zenoh_config",
    "zenoh_prefix",
    "prefix",
)  # (nvsc run's --zenoh-prefix is nvsc node's --prefix)


def refuse_other_transport(transport: str) -> None:
    """A CAN option given with ``--transport zenoh``, or a zenoh one with CAN: an error (each
    would be ignored)."""
    from nvsc_cli.main import refuse_given

    if transport == "can":
        refuse_given(ZENOH_OPTIONS, "with --transport can (a zenoh option)")
    else:
        refuse_given(CAN_OPTIONS, "with --transport zenoh (a CAN option)")


def check_bitrate(can_interface: str, can_bitrate: int | None) -> None:
    """A bitrate for an interface without one (it would be ignored)."""
    if can_bitrate is not None and can_interface in ("udp_multicast", "virtual"):
        raise ConfigError("--can-bitrate", "", f"{can_interface} has no bitrate (it sets a "
                          "real bus's; loads are reported against 500 kbit/s)")  # fmt: skip


def make_bus(
    transport: str,
    can_interface: str,
    can_channel: str | None,
    can_bitrate: int | None,
    zenoh_connect: tuple[str, ...],
    zenoh_listen: tuple[str, ...],
    zenoh_mode: str,
    zenoh_config: str | None = None,
    can_port: str | None = None,
    can_extra: dict[str, Any] | None = None,
) -> BusSpec:
    """The :class:`BusSpec` of the command-line options (``can_extra``: more arguments of
    :class:`can.Bus`, from ``--bus-kwargs``)."""
    from dataclasses import replace

    from nvsc.runtime.busspec import BusSpec

    if transport == "zenoh":
        bus = BusSpec.local("zenoh")
        return replace(
            bus, zenoh_connect=zenoh_connect, zenoh_listen=zenoh_listen, zenoh_mode=zenoh_mode,
            zenoh_config=zenoh_config or "",
        )  # fmt: skip
    opts = {**(can_extra or {}), **({"bitrate": can_bitrate} if can_bitrate else {})}
    ports: tuple[int, ...] | None = None
    if can_port is not None:
        if can_interface != "udp_multicast":
            raise ConfigError("--can-port", "", "only udp_multicast has ports")
        items = [p.strip() for p in can_port.split(",")]
        bad = next((p for p in items if not p.isdigit() or not 1 <= int(p) <= 65535), None)
        if bad is not None:
            raise ConfigError("--can-port", "", f"{bad!r} is not a UDP port (1-65535), in "
                              f"{can_port!r}")  # fmt: skip
        ports = tuple(int(p) for p in items)
        if len(set(ports)) != len(ports):
            raise ConfigError("--can-port", "", f"expected distinct ports (shared: CTRL,PLANT), "
                              f"got {can_port!r}")  # fmt: skip
    bus = BusSpec.local("can", can_interface) if can_channel is None or can_interface in (
        "udp_multicast", "virtual") else BusSpec("can", can_interface)  # fmt: skip
    if can_channel is not None:
        parts = tuple(p.strip() for p in can_channel.split(","))
        if not all(parts):
            raise ConfigError("--can-channel", "", f"an empty channel in {can_channel!r}")
        if len(set(parts)) != len(parts):
            raise ConfigError("--can-channel", "", f"every channel needs its own name, got "
                              f"{can_channel!r}")  # fmt: skip
        if can_interface == "udp_multicast":
            from transport.can_bus import local_group_error

            why = next((w for p in parts if (w := local_group_error(p)) is not None), None)
            if why is not None:
                raise ConfigError("--can-channel", "", f"{why}: frames must stay on this host")
        bus = replace(bus, can_channels=parts)
    if ports is not None:
        bus = replace(bus, can_ports=ports, fixed_ports=True)
    return replace(bus, can_options=opts)


def lay_out(bus: BusSpec, setup: Any) -> BusSpec:
    """``bus`` laid out for the run of ``setup`` (``bus.layout``): a channel list or port
    list that does not fit is a one-line error naming the option."""
    from nvsc.errors import TransportError

    try:
        return bus.for_run(setup.scenario.bus.layout, setup.n, setup.v2v_links())
    except TransportError as exc:
        if not str(exc).startswith("--"):
            raise
        opt, _, why = str(exc).partition(": ")
        raise ConfigError(opt, "", why) from exc


def _auto_speed(
    scenario: str, sets: tuple[str, ...], seed: int | None, bus: BusSpec, can_interface: str,
    transport: str, rt_priority: int, quiet: bool, allow_overrun: bool, placement: str = "node",
) -> tuple[float, list[Any]]:  # fmt: skip
    """``--speed auto``: the fastest speed whose probe held real time (exit 3 if none did)."""
    from dataclasses import replace

    from nvsc.runtime.autospeed import SPEEDS, choose_speed, probe_sets
    from nvsc.runtime.busspec import BusSpec
    from nvsc.runtime.supervisor import Supervisor
    from nvsc.setup import build_setup
    from scenarios import dump_toml, load_scenario

    base = load_scenario(scenario, sets, seed)
    psc = load_scenario(scenario, (*sets, *probe_sets(base.scenario.duration_s)), seed)
    psetup = build_setup(psc)

    def run_at(sp: float) -> Any:
        # A fresh bus per probe: no probe's late frames reach the next one.
        fresh = bus.transport == "zenoh" or bus.can_interface in ("udp_multicast", "virtual")
        b = bus
        if fresh:
            b = replace(BusSpec.local(bus.transport, bus.can_interface),
                        can_options=bus.can_options, zenoh_connect=bus.zenoh_connect,
                        zenoh_listen=bus.zenoh_listen, zenoh_mode=bus.zenoh_mode,
                        zenoh_config=bus.zenoh_config)  # fmt: skip
        sup = Supervisor(psetup, dump_toml(psc), b, speed=sp, rt_priority=rt_priority,
                         placement=placement,
                         threads=can_interface == "virtual" and transport == "can")  # fmt: skip
        return sup.run(None)

    chosen, probes = choose_speed(run_at)
    if not quiet:
        for p in probes:
            verdict = "held" if p.held else f"did not hold ({p.why})"
            click.echo(f"speed auto: {p.speed:g} {verdict}", err=True)
    if chosen is None:
        if not allow_overrun:
            click.echo(f"nvsc: real time not held at any speed down to {SPEEDS[-1]:g} "
                       "(--speed auto)", err=True)  # fmt: skip
            sys.exit(EXIT_OVERRUN)
        chosen = SPEEDS[-1]
    if not quiet:
        click.echo(f"speed auto: running at {chosen:g}", err=True)
    return chosen, probes


def _print_bus(bus: BusSpec) -> None:
    """Where the run's sides are, before it starts (stderr: stdout stays the result)."""
    for line in bus.describe():
        click.echo(line, err=True)


def _placements() -> list[str]:
    from nvsc.runtime.placement import PLACEMENTS

    return list(PLACEMENTS)


def _placement_summaries() -> dict[str, str]:
    from nvsc.runtime.placement import summaries

    return summaries()


def register(cli: click.Group) -> None:
    """Add ``run`` and ``node`` to the ``nvsc`` group."""
    from nvsc_cli.main import FiniteFloat, _dump_json, json_option, scenario_options

    class Speed(click.ParamType):
        """A speed, or ``auto``."""

        name = "speed"

        def convert(self, value: Any, param: Any, ctx: Any) -> Any:
            if isinstance(value, str) and value.strip().lower() == "auto":
                return "auto"
            return FiniteFloat(0.05, 20.0).convert(value, param, ctx)

    @cli.command()
    @scenario_options
    @bus_options
    @click.option("--speed", type=Speed(), default="1.0", show_default=True,
                  help="Run time per wall time (0.25 = four times slower), or auto: probe "
                  "1, 0.5, 0.25, 0.1 with 3 s runs and take the first that holds real time.")  # fmt: skip
    @click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
                  help="Write the run's MCAP log.")  # fmt: skip
    @click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
    @click.option("--keep-journals", type=click.Path(file_okay=False), default=None,
                  help="Keep the nodes' journals and stderr in this directory.")  # fmt: skip
    @click.option("--rt-priority", type=click.IntRange(0, 99), default=10, show_default=True,
                  help="Run the node processes SCHED_FIFO at this priority where allowed "
                  "(CAP_SYS_NICE or root; otherwise normal scheduling); 0 = never.")  # fmt: skip
    @click.option("--restart", is_flag=True,
                  help="Keep a warm standby controller process; the controllers of a "
                  "process that dies (one, or a host's with --placement side or cores) "
                  "are replaced by it at the next tick (not with vehicle or single, whose "
                  "controllers share a process with nodes no restart brings back).")  # fmt: skip
    @click.option("--allow-overrun", is_flag=True,
                  help="A run that did not hold real time (bus.max_miss_rate) warns instead "
                  "of exiting 3.")  # fmt: skip
    @click.option("--remote", default="", metavar="NAME,...",
                  help="Nodes started elsewhere (nvsc node on other hosts): not started here; "
                  "the run starts once they said hello. Their journals go into "
                  "--keep-journals (or are merged later with nvsc log recover).")  # fmt: skip
    @click.option("--allow-network", is_flag=True,
                  help="Let --zenoh-listen/--zenoh-connect name addresses of other hosts "
                  "(default: loopback only, so that nothing leaves this host).")  # fmt: skip
    @click.option("--zenoh-prefix", default=None,
                  help="zenoh key prefix of the run (default: a fresh one), for nodes started "
                  "elsewhere to join with nvsc node --prefix.")  # fmt: skip
    @click.option("--placement", type=click.Choice(["auto", *_placements()]), default="auto",
                  show_default=True,
                  help="Which nodes share a process: " + "; ".join(
                      f"{k}: {v[0].lower()}{v[1:]}" for k, v in _placement_summaries().items())
                  + "; auto: side, or node when [[kills]] or --restart need a process per "
                  "node. Shared processes run their nodes on one scheduler thread; virtual "
                  "hosts every node in this process.")  # fmt: skip
    def run(
        scenario: str, sets: tuple[str, ...], seed: int | None, transport: str,
        can_interface: str, can_channel: str | None, can_port: str | None,
        can_bitrate: int | None, bus_kwargs: tuple[str, ...], zenoh_connect: tuple[str, ...],
        zenoh_listen: tuple[str, ...], zenoh_mode: str,
        zenoh_config: str | None, speed: float, output: str | None, as_json: bool, keep_journals: str | None,
        rt_priority: int, restart: bool, allow_overrun: bool, remote: str,
        allow_network: bool, zenoh_prefix: str | None, placement: str,
    ) -> None:  # fmt: skip
        """Run SCENARIO as separate leader, plant, controller, DoS-proxy and logger nodes
        that talk only over a bus, and print its metrics and bus figures.

        Exit codes: 0 a healthy run; 1 a node died or lost journal records; 3 real time not
        held (deadline misses beyond bus.max_miss_rate, or skipped controller ticks); 4 the
        platoon left physical bounds (the run was stopped there); 130 interrupted.

        \b
        Examples:
          nvsc run paper-dos                          # CAN over udp_multicast on this host
          nvsc run paper-dos --transport zenoh -o run.mcap
          nvsc run paper-dos --can-interface virtual --speed 0.25 --json
          nvsc run paper-dos --can-interface socketcan --can-channel vcan0,vcan1
        """
        from nvsc.runtime.supervisor import (
            Supervisor,
            install_signal_handlers,
            restore_signal_handlers,
        )
        from nvsc_cli.format import bus_text, metrics_text
        from nvsc_cli.main import (
            blamed_on_overrides,
            check_can_bus,
            check_output_dir,
            check_output_file,
            check_zenoh_endpoints,
            exit_if_diverged,
            setup_of,
        )
        from scenarios import dump_toml, load_scenario

        refuse_other_transport(transport)
        if (
            transport == "can"
            and can_interface == "virtual"
            and placement not in ("auto", "single")
        ):
            raise ConfigError("--placement", "", f"{placement}: python-can's virtual bus reaches "
                              "only its own process, so every node runs in this one (single)")  # fmt: skip
        can_port, can_bitrate, extra = bus_kwargs_options(bus_kwargs, can_interface, can_port,
                                                          can_bitrate)  # fmt: skip
        check_bitrate(can_interface, can_bitrate)
        if not (can_interface == "virtual" and transport == "can") and not remote.strip():
            # (With --remote, the supervisor starts one only if some node is local.)
            from nvsc.runtime.forkserver import warm_parent
            from nvsc.runtime.supervisor import node_env

            warm_parent(node_env())  # it imports and warms while this process sets up
        sc = load_scenario(scenario, sets, seed)
        setup = setup_of(sc, sets, seed)
        bus = make_bus(transport, can_interface, can_channel, can_bitrate,
                       zenoh_connect, zenoh_listen, zenoh_mode, zenoh_config, can_port, extra)  # fmt: skip
        if zenoh_prefix:
            from dataclasses import replace

            bus = replace(bus, prefix=zenoh_prefix.strip("/"))
        from nvsc.runtime.supervisor import check_layout

        with blamed_on_overrides(sc, sets, seed):
            check_layout(setup)
        bus = lay_out(bus, setup)
        remote_nodes = tuple(x.strip() for x in remote.split(",") if x.strip())
        # Before any node starts: these would otherwise fail in the nodes or after the run.
        check_output_file("--output", output, [scenario])
        check_zenoh_endpoints(zenoh_connect, zenoh_listen, zenoh_config, zenoh_mode,
                              allow_network)  # fmt: skip
        check_can_bus(bus)
        check_output_dir("--keep-journals", keep_journals)  # last: it creates the directory
        from nvsc.runtime.placement import resolve

        placement = resolve(placement, setup, restart,
                            can_interface == "virtual" and transport == "can")  # fmt: skip
        if not as_json:
            from nvsc.runtime.placement import PLACEMENTS

            procs = len(PLACEMENTS[placement](setup))
            where = ("every node in this process" if can_interface == "virtual" and transport == "can"
                     else f"{procs} node process{'es' if procs > 1 else ''}")  # fmt: skip
            click.echo(f"placement: {placement} ({where})", err=True)
        end_s = setup.n_ticks * setup.period_ns / 1e9
        probes = None
        if speed == "auto":
            speed, probes = _auto_speed(scenario, sets, seed, bus, can_interface, transport,
                                        rt_priority, as_json, allow_overrun, placement)  # fmt: skip
        progress = None
        bar = None
        if sys.stderr.isatty() and not as_json:
            from rich.progress import Progress

            bar = Progress(transient=True)
            task = bar.add_task(f"{sc.scenario.name} over {transport}", total=end_s)

            def progress(t: float) -> None:
                bar.update(task, completed=t)

        sup = Supervisor(
            setup, dump_toml(sc), bus, speed=speed, threads=can_interface == "virtual"
            and transport == "can", workdir=Path(keep_journals) if keep_journals else None,
            progress=progress, rt_priority=rt_priority, restart=restart,
            on_bus=_print_bus, placement=placement, remote=remote_nodes,
        )  # fmt: skip
        old = install_signal_handlers(sup)
        try:
            if bar is not None:
                with bar:
                    out = sup.run(Path(output) if output else None)
            else:
                out = sup.run(Path(output) if output else None)
        finally:
            restore_signal_handlers(old)
        dead = [
            {"node": d.name, "returncode": d.returncode, "stderr": d.stderr_tail} for d in out.dead
        ]
        if as_json:
            body = {
                "transport": transport,
                "interface": can_interface if transport == "can" else None,
                "speed": speed,
                "placement": placement,
                "interrupted": out.interrupted,
                "dead_nodes": dead,
                "kills": [vars(k) for k in out.kills],
                "restarts": [vars(r) for r in out.restarts],
                "journal_errors": out.journal_errors,
                "speed_auto": [vars(p) for p in probes] if probes is not None else None,
                "remote": list(remote_nodes),
                "clock_offsets": {h: vars(o) for h, o in out.clock_offsets.items()},
                "foreign_hellos": out.foreign_hellos,
                "stopped_by": vars(out.stopped_by) if out.stopped_by else None,
                "wall_s": round(out.wall_s, 3),
                "bus_spec": json.loads(out.bus.to_json()) if out.bus is not None else None,
            }
            if out.merged is not None:
                body.update(metrics=out.merged.metrics, bus=out.merged.bus)
            if out.log_path is not None:
                body["log"] = str(out.log_path)
            _dump_json(body)
        else:
            if out.merged is not None:
                click.echo(metrics_text(out.merged.metrics, timing=False))
                click.echo(bus_text(out.merged.bus))
            if out.log_path is not None:
                click.echo(f"log written to {out.log_path}")
            if out.foreign_hellos:
                names = ", ".join(f"{k} x{v}" for k, v in sorted(out.foreign_hellos.items()))
                click.echo(f"hellos not from this run's nodes (ignored): {names}", err=True)
            for h, o in sorted(out.clock_offsets.items()):
                click.echo(f"clock of host {h}: {o.offset_ns / 1e6:+.3f} ms against this one "
                           f"(within {o.rtt_ns / 2e6:.3f} ms; {o.samples} exchanges)")  # fmt: skip
            for kr in out.kills:
                click.echo(f"process fault: {kr.node} killed (SIGKILL) at {kr.run_s:.3f} s")
            for r in out.restarts:
                click.echo(
                    f"node {r.name} died (exit code {r.returncode}) at {r.died_run_s:.3f} s; "
                    f"the standby took over at {r.resumed_run_s:.3f} s ({r.journal})"
                )
            for d in out.dead:
                click.echo(f"node {d.name} died (exit code {d.returncode})", err=True)
                for line in d.stderr_tail:
                    click.echo(f"  {line}", err=True)
            if out.stopped_by is not None:
                click.echo(f"run stopped: {out.stopped_by.node} left physical bounds; every node "
                           f"was stopped at {out.stopped_by.run_s:.2f} s", err=True)  # fmt: skip
            for e in out.journal_errors:
                click.echo(f"journal lost records: {e}", err=True)
            if out.interrupted:
                click.echo("interrupted: the run was stopped early", err=True)
        status = out.exit_status(allow_overrun)
        rt = out.merged.bus["real_time"] if out.merged is not None else None
        if status == EXIT_OVERRUN:
            click.echo(f"nvsc: real time not held: {rt['why']}", err=True)  # type: ignore[index]
        elif status not in (EXIT_INTERRUPTED, EXIT_NODE_DIED) and rt is not None and not rt["held"]:
            click.echo(f"nvsc: warning: real time not held: {rt['why']}", err=True)
        if status == EXIT_DIVERGED and out.merged is not None:
            exit_if_diverged(out.merged.metrics)
        if status:
            sys.exit(status)

    @cli.command()
    @click.option(
        "--zenoh-listen",
        multiple=True,
        metavar="ENDPOINT",
        required=True,
        help="Endpoint to listen on (repeatable), e.g. tcp/[fd00::1]:7447.",
    )
    @click.option(
        "--zenoh-connect",
        multiple=True,
        metavar="ENDPOINT",
        help="Another host's router to connect to (repeatable).",
    )
    @click.option(
        "--zenoh-config",
        type=InputFile(SMALL_LIMIT),
        default=None,
        help="zenoh configuration file (JSON5).",
    )
    @click.option("--name", default=None, help="This host's name in clock offsets "
                  "(default: the host name).")  # fmt: skip
    @click.option(
        "--allow-network",
        is_flag=True,
        help="Let the endpoints name addresses of other hosts (default: loopback).",
    )
    @json_option
    def router(
        zenoh_listen: tuple[str, ...],
        zenoh_connect: tuple[str, ...],
        zenoh_config: str | None,
        name: str | None,
        allow_network: bool,
        as_json: bool,
    ) -> None:
        """Run a zenoh router for the nodes of this host, until SIGTERM or Ctrl-C.

        It also answers the supervisor's clock queries (nvsc/clock/NAME), so that a run
        over several hosts records their clock offsets.

        \b
        Example (the second host of a run whose supervisor listens on fd00::1):
          nvsc router --zenoh-listen tcp/[fd00::2]:7447 \\
              --zenoh-connect tcp/[fd00::1]:7447 --allow-network --name bench-b
        """
        import socket

        from nvsc.runtime.clocksync import clock_key
        from nvsc_cli.main import check_zenoh_endpoints

        check_zenoh_endpoints(zenoh_connect, zenoh_listen, zenoh_config, "router", allow_network)
        stop = threading.Event()
        stop_on_signals(stop)
        host = name or socket.gethostname()
        if as_json:  # one object, at the start: a router runs until it is stopped
            _dump_json({"router": host, "listen": list(zenoh_listen),
                        "connect": list(zenoh_connect), "clock_key": clock_key(host)})  # fmt: skip
            sys.stdout.flush()
        else:
            click.echo(f"router {host}: listening on {', '.join(zenoh_listen)}", err=True)
        _router(zenoh_listen, zenoh_connect, host, zenoh_config, stop)

    @cli.command("node-server", hidden=True)
    @click.argument("scenario_toml", type=click.Path(dir_okay=False, exists=True),
                    required=False)  # fmt: skip
    @click.option("--bus-json")
    @click.option("--fd", type=int, required=True, help="Its end of the supervisor's socket.")
    def node_server(scenario_toml: str | None, bus_json: str | None, fd: int) -> None:
        """Fork the node processes of a run (started by ``nvsc run``, one per run); without
        a scenario, fork runs' servers (a warm parent)."""
        if (scenario_toml is None) != (bus_json is None):
            raise ConfigError(
                "node-server", "--bus-json", "goes with a scenario file, and only with one"
            )
        _node_server(scenario_toml, bus_json, fd)

    @cli.command()
    @click.argument(
        "role", type=click.Choice(["leader", "plant", "controller", "proxy", "logger", "host"])
    )
    @scenario_options
    @click.option("--index", type=int, default=0, help="Follower number (plant, controller).")
    @bus_options
    @click.option("--bus-json", default=None, hidden=True)
    @click.option("--prefix", default=None, help="zenoh key prefix shared by the run's nodes.")
    @click.option("--journal", type=click.Path(dir_okay=False), default=None,
                  help="Write this node's journal (MCAP) here.")  # fmt: skip
    @click.option("--speed", type=FiniteFloat(0.05, 20.0), default=1.0, show_default=True)
    @click.option(
        "--rt-priority",
        type=click.IntRange(0, 99),
        default=0,
        show_default=True,
        help="SCHED_FIFO priority of this node (needs CAP_SYS_NICE); 0 = normal.",
    )
    @click.option("--nodes", default=None, metavar="NAME,...",
                  help="host: the nodes this process runs, on one scheduler thread (e.g. "
                  "plant-1,controller-1).")  # fmt: skip
    @click.option("--journal-dir", type=click.Path(file_okay=False), default=None,
                  help="host: write each node's journal NAME.mcap (and its exit status "
                  "NAME.exit) here.")  # fmt: skip
    @click.option("--keys", type=click.Path(dir_okay=False), default=None,
                  help="e2e.mac: this node's link keys (a key file nvsc run writes, mode "
                  "0600); without it a node derives them from e2e.mac_key_file.")  # fmt: skip
    @click.option("--standby", type=click.Path(dir_okay=False), default=None, hidden=True,
                  help="Warm standby controller: touch this file when ready, then read "
                  '{"t0_ns", "controllers": [{"index", "journal"}...]} from stdin and join '
                  "the run as those controllers.")  # fmt: skip
    @json_option
    def node(
        role: str, scenario: str, sets: tuple[str, ...], seed: int | None, index: int,
        transport: str, can_interface: str, can_channel: str | None, can_port: str | None,
        can_bitrate: int | None, bus_kwargs: tuple[str, ...],
        zenoh_connect: tuple[str, ...], zenoh_listen: tuple[str, ...], zenoh_mode: str,
        zenoh_config: str | None, bus_json: str | None, prefix: str | None, journal: str | None, speed: float,
        rt_priority: int, nodes: str | None, journal_dir: str | None, keys: str | None,
        standby: str | None, as_json: bool,
    ) -> None:  # fmt: skip
        """Run one node of a bus run, or with ROLE host several (``nvsc run`` starts these
        itself, by its --placement).

        The node says hello on its side(s) of the bus and starts at the run time zero the
        supervisor broadcasts. SIGTERM stops it with its journal finished.

        \b
        Example (nodes on two hosts, through a zenoh router):
          nvsc node plant paper-dos --index 1 --transport zenoh \\
              --zenoh-connect tcp/192.0.2.10:7447 --prefix nvsc/bench1
        """
        from dataclasses import replace

        from nvsc.runtime.busspec import BusSpec
        from nvsc.runtime.nodes import NODES
        from nvsc.setup import build_setup
        from scenarios import load_scenario
        from transport.secoc import KeyRing

        setup = build_setup(load_scenario(scenario, sets, seed))
        ring = KeyRing.read(keys) if keys is not None else None
        hosted = _hosted_nodes(nodes, setup.n) if role == "host" else []
        if role == "host" and journal_dir is None:
            raise ConfigError("--journal-dir", "", "a host needs a directory for its journals")
        if journal_dir is not None and not Path(journal_dir).is_dir():
            raise ConfigError("--journal-dir", "", f"{journal_dir}: no such directory")
        if role != "host" and (nodes is not None or journal_dir is not None):
            raise ConfigError("--nodes" if nodes is not None else "--journal-dir", "",
                              "only for ROLE host")  # fmt: skip
        if standby is not None:
            if role != "controller":
                raise ConfigError("--standby", "", "only a controller can stand by")
        elif role in ("plant", "controller") and not 1 <= index <= setup.n:
            raise ConfigError("--index", "", f"{role} needs 1 <= --index <= {setup.n}")
        if bus_json is not None:
            bus = BusSpec.from_json(bus_json)
        else:
            if can_channel is None and transport == "can":
                raise ConfigError("--can-channel", "", "a node needs the run's channels "
                                  "(nvsc run prints them)")  # fmt: skip
            if transport == "can" and can_interface == "virtual":  # it would wait for ever
                raise ConfigError("--can-interface", "", "python-can's virtual bus reaches "
                                  "only its own process: a node started alone hears no run "
                                  "(udp_multicast, socketcan or zenoh)")  # fmt: skip
            refuse_other_transport(transport)
            can_port, can_bitrate, extra = bus_kwargs_options(bus_kwargs, can_interface,
                                                              can_port, can_bitrate)  # fmt: skip
            check_bitrate(can_interface, can_bitrate)
            if can_port is None and transport == "can" and can_interface == "udp_multicast":
                raise ConfigError("--can-port", "", "a udp_multicast node needs the run's "
                                  "ports (nvsc run prints them)")  # fmt: skip
            bus = make_bus(transport, can_interface, can_channel, can_bitrate,
                           zenoh_connect, zenoh_listen, zenoh_mode, zenoh_config, can_port,
                           extra)  # fmt: skip
            if prefix:
                bus = replace(bus, prefix=prefix)
            bus = lay_out(bus.with_dbc(setup.scenario.bus.dbc), setup)  # as the supervisor does
        if rt_priority and standby is None:  # a standby loads at normal priority
            import os

            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            except PermissionError:
                click.echo(
                    f"nvsc node {role}: warning: SCHED_FIFO needs CAP_SYS_NICE (or root); "
                    "running with normal scheduling",
                    err=True,
                )
        # The proxy and logger pump one thread per side: a thread woken by a frame must get
        # the GIL back within a fraction of a period, not CPython's default 5 ms.
        sys.setswitchinterval(1e-4)
        import gc

        gc.collect()
        gc.freeze()  # the setup's objects never need the cyclic collector again
        stop = threading.Event()
        stop_on_signals(stop)  # never a handler that sets it: a host gets one per node
        status = 0
        try:
            if standby is not None:
                status = _stand_by(setup, bus, speed, standby, stop, rt_priority, ring)
                sys.exit(status)
            if role == "host":
                assert journal_dir is not None
                status = _host(setup, bus, speed, hosted, Path(journal_dir), stop, ring)
                sys.exit(status)
            n = NODES[role](setup, bus, index if role in ("plant", "controller") else 0, journal,
                            speed)  # fmt: skip
            n.keys = ring
            n.run(stop)
            if getattr(n, "diverged", None) is not None:
                status = EXIT_DIVERGED
                sys.exit(EXIT_DIVERGED)  # the supervisor stops the run on this status
        finally:
            if as_json:  # what ended, on stdout (the supervisor reads none of it)
                _dump_json({"role": role, "index": index, "nodes": nodes, "journal": journal,
                            "journal_dir": journal_dir, "standby": standby is not None,
                            "exit_code": status})  # fmt: skip


def _node_server(scenario_toml: str | None, bus_json: str | None, fd: int) -> None:
    """The fork server of one run's node processes, or without a scenario the warm parent
    of runs' servers (``nvsc/runtime/forkserver.py``)."""
    import socket

    from nvsc.runtime import forkserver
    from nvsc.runtime.busspec import BusSpec
    from nvsc.setup import build_setup
    from nvsc_cli.main import main as cli_main
    from scenarios import load_scenario

    try:
        sock = socket.socket(fileno=fd)
    except OSError as exc:
        raise ConfigError("--fd", "", f"{fd}: not a socket ({exc.strerror})") from exc
    if scenario_toml is None or bus_json is None:
        forkserver.preload_any()
    else:
        forkserver.preload(build_setup(load_scenario(scenario_toml)), BusSpec.from_json(bus_json))

    def run_child(argv: list[str]) -> int:
        sys.argv = argv
        cli_main()
        return 0

    forkserver.serve(sock, run_child)


def _router(
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    name: str,
    config: str | None,
    stop: threading.Event,
) -> None:
    """A zenoh router that also answers clock queries for host ``name``."""
    from nvsc.runtime.clocksync import serve_clock
    from transport.zenoh_bus import open_session

    router = open_session(list(listen), list(connect), "router", config)
    sess = router.acquire()
    q = serve_clock(sess, name)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        q.undeclare()
        router.release()


def _hosted_nodes(spec: str | None, n: int) -> list[tuple[str, int]]:
    """``--nodes plant-1,controller-1`` as ``(role, index)``; a one-line error otherwise."""
    from nvsc.runtime.nodes import NODES

    if not spec:
        raise ConfigError(
            "--nodes", "", "a host needs the nodes it runs (e.g. plant-1,controller-1)"
        )
    out: list[tuple[str, int]] = []
    for name in (p.strip() for p in spec.split(",")):
        role, _, idx = name.partition("-")
        per_vehicle = role in ("plant", "controller")
        if role not in NODES or per_vehicle != bool(idx):
            raise ConfigError("--nodes", "", f"{name!r} is no node (known: "
                              f"{', '.join(NODES)}; plant-I, controller-I for 1 <= I <= {n})")  # fmt: skip
        i = 0
        if per_vehicle:
            if not idx.isdigit() or not 1 <= int(idx) <= n:
                raise ConfigError("--nodes", "", f"{name!r}: needs 1 <= I <= {n}")
            i = int(idx)
        if (role, i) in out:
            raise ConfigError("--nodes", "", f"{name!r} is named twice")
        out.append((role, i))
    return out


def _host(
    setup: Any,
    bus: BusSpec,
    speed: float,
    hosted: list[tuple[str, int]],
    journal_dir: Path,
    stop: threading.Event,
    ring: Any = None,
) -> int:
    """Run ``hosted`` on one scheduler; returns the process's exit status (4: a plant ran
    away, 1: a node failed; each node's own status is in ``NAME.exit``)."""
    from nvsc.runtime.nodes import NODES, warm_up

    warm_up(setup)
    nodes = []
    for role, index in hosted:
        node = NODES[role](setup, bus, index, journal_dir / f"{_node_name(role, index)}.mcap",
                           speed)  # fmt: skip
        node.keys = ring
        nodes.append(node)
    return _run_hosted(nodes, bus, stop)


def _run_hosted(nodes: list[Any], bus: BusSpec, stop: threading.Event) -> int:
    """Run ``nodes`` on one scheduler thread; each node's exit status goes to its journal's
    path with ``.exit`` (the supervisor tells a node that ended from its host by it).

    Returns the process's exit status: 4 if a plant ran away, 1 if a node failed, else 0."""
    from nvsc.runtime.sched import Scheduler, Task

    external = bus.transport == "zenoh" or bus.can_interface != "virtual"
    sched = Scheduler(external=external)
    status: dict[str, int] = {}

    def done(t: Task, node: Any) -> None:
        diverged = getattr(node, "diverged", None) is not None
        status[t.name] = 1 if t.error else (EXIT_DIVERGED if diverged else 0)
        if t.error:
            click.echo(f"nvsc node host: {t.name} failed:\n{t.error}", err=True)
        if diverged:
            stop.set()  # a runaway ends the run: this host's other nodes stop now
        Path(node.journal_path).with_suffix(".exit").write_text(f"{status[t.name]}\n")

    for node in nodes:
        task = sched.add(node.name, node.body(stop), stop,
                         lambda t, node=node: done(t, node),
                         # Background only where its buffer is unbounded (virtual): a socket's
                         # or zenoh's would overflow while it waits, and lose records.
                         background=node.role == "logger" and not external)  # fmt: skip
        node.cpu_s = lambda t=task: t.cpu_ns / 1e9
    sched.run()
    if any(v == EXIT_DIVERGED for v in status.values()):
        return EXIT_DIVERGED
    return 1 if any(status.values()) else 0


def _node_name(role: str, index: int) -> str:
    return f"{role}-{index}" if index else role


def _stand_by(
    setup: Any,
    bus: BusSpec,
    speed: float,
    ready: str,
    stop: threading.Event,
    rt_priority: int,
    ring: Any = None,
) -> int:
    """Warm up, say so, wait for the supervisor's order on stdin, then run as the controllers
    it names (at ``rt_priority`` once warm: its warm-up must not take a core from the running
    nodes). Returns the process's exit status.

    The order is one JSON line ``{"t0_ns": ..., "controllers": [{"index": I, "journal":
    PATH}, ...]}``: one controller (it replaces a node process) or every controller of a host
    process that died (``--placement side`` or ``cores``), which then run on one scheduler
    as in the host."""
    import contextlib
    import json
    import os

    from nvsc.runtime.nodes import ControllerNode, warm_up

    warm_up(setup)
    # Load the transport's code now (python-can's interface modules, zenoh's session), not
    # when the run needs this controller; and keep what warm-up made out of the collector.
    for t in bus.open_sides((bus.channel("ctrl", 0),)).values():
        t.close()
    import gc

    gc.collect()
    gc.freeze()
    if rt_priority:
        # Loaded: real-time while it waits (it uses no CPU then), so the order wakes it at
        # once rather than when the running nodes leave a core free. Without CAP_SYS_NICE:
        # normal scheduling, as the run's other nodes then have too.
        with contextlib.suppress(PermissionError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
    Path(ready).touch()
    line = sys.stdin.readline()
    if not line or stop.is_set():
        return 0  # the run ended without needing this standby
    order = json.loads(line)
    nodes = []
    for c in order["controllers"]:
        node = ControllerNode(setup, bus, int(c["index"]), c["journal"], speed)
        node.resume_t0_ns = int(order["t0_ns"])
        node.keys = ring
        nodes.append(node)
    if len(nodes) == 1:  # in the manner of the process it replaces: a node process
        nodes[0].run(stop)
        return 0
    # The controllers of a host process (side, cores): a host again, each node's status in
    # its .exit file.
    return _run_hosted(nodes, bus, stop)
