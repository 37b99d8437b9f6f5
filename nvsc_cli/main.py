"""Entry point of the ``nvsc`` command (click)."""

from __future__ import annotations

import contextlib
import os

# Multi-threaded BLAS on 2 cores made a 3x3 Riccati solve 25 times slower: pin it before
# numpy is imported anywhere.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import ipaddress
import json
import math
import re
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import click
import click.shell_completion

from nvsc import __version__
from nvsc.errors import EXIT_DIVERGED, ConfigError, NvscError

if TYPE_CHECKING:
    from nvsc.runtime.busspec import BusSpec

EXIT_USER_ERROR = 2


def _usage_error(exc: click.UsageError) -> NoReturn:
    """A click usage error as one line, like every other user mistake."""
    hint = f"; see '{exc.ctx.command_path} --help'" if exc.ctx is not None else ""
    msg = " ".join(exc.format_message().split()).rstrip(".")
    click.echo(f"nvsc: error: {msg}{hint}", err=True)
    raise click.exceptions.Exit(exc.exit_code)


class NvscGroup(click.Group):
    """A click group that turns every :class:`NvscError` and every click usage error into
    one line on stderr and exit code 2."""

    def make_context(
        self, info_name: str | None, args: list[str], parent: click.Context | None = None,
        **extra: Any,
    ) -> click.Context:  # fmt: skip
        try:
            return super().make_context(info_name, args, parent, **extra)
        except click.exceptions.NoArgsIsHelpError:
            raise
        except click.UsageError as exc:
            _usage_error(exc)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except NvscError as exc:
            click.echo(f"nvsc: error: {exc}", err=True)
            ctx.exit(EXIT_USER_ERROR)
        except click.exceptions.NoArgsIsHelpError:
            raise
        except click.UsageError as exc:
            _usage_error(exc)


class InputFile(click.ParamType):
    """A file the command reads: regular, at most ``limit`` bytes (a FIFO would block,
    ``/dev/zero`` would never end); refused in one line naming the option."""

    name = "file"

    def __init__(self, limit: int) -> None:
        self.limit = limit

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> str:
        from nvsc.files import input_problem

        why = input_problem(str(value), self.limit)
        if why is not None:
            self.fail(f"{value}: {why}", param, ctx)
        return str(value)


class FiniteFloat(click.FloatRange):
    """A :class:`click.FloatRange` that also refuses NaN (which passes any bound, as every
    comparison with it is false) and infinities."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{rv} is not a finite number", param, ctx)
        return rv


# ---------------------------------------------------------------------------------------
# Checks of options that would otherwise fail late: after the work, or in node processes.


def refuse_nvsc_settings(what: str) -> None:
    """A command whose runs are fixed (a campaign's, a resilience map's: its figures are of
    those) refuses ``NVSC_*`` settings, which it would ignore."""
    from scenarios.loader import nvsc_env

    for name, _ in nvsc_env(os.environ):
        raise ConfigError(name, "", f"{what} runs its own scenarios and reads no NVSC_* "
                          "setting: unset it")  # fmt: skip


def note_bus_only(sc: Any) -> None:
    """Say on stderr that a simulation leaves out the scenario's ``[[faults]]`` and
    ``[[kills]]`` (the bus proxy and the supervisor make them; the simulation models drops
    and what delay faults make late), rather than ignore them without a word."""
    left = {"faults": [f for f in sc.faults if not f.simulated],
            "kills": sc.kills}  # fmt: skip
    parts = [f"[[{name}]] ({len(v)})" for name, v in left.items() if v]
    if left["faults"] and len(left["faults"]) < len(sc.faults):
        parts[0] += " other than delays"
    if parts:
        click.echo(f"nvsc: warning: {' and '.join(parts)} act in bus runs only (nvsc run); "
                   "this simulation leaves them out", err=True)  # fmt: skip


def refuse_given(names: Iterable[str], why: str) -> None:
    """Refuse the first of the current command's options ``names`` the user gave (on the
    command line or through its environment variable): this invocation would not read it.
    ``why`` ends the one-line error."""
    from click.core import ParameterSource

    ctx = click.get_current_context()
    for name in names:
        if ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE,
                                             ParameterSource.ENVIRONMENT):  # fmt: skip
            opt = next(p for p in ctx.command.params if p.name == name)
            flag = max(opt.opts, key=len)
            raise ConfigError(flag, "", f"not read {why}")


def setup_of(sc: Any, sets: Sequence[str], seed: int | None, **kw: Any) -> Any:
    """The run set-up of the loaded scenario ``sc``; a mistake it finds in a key that
    ``--set``, ``NVSC_*`` or ``--seed`` gave is blamed on that, not on the scenario file."""
    from nvsc.setup import build_setup

    with blamed_on_overrides(sc, sets, seed):
        return build_setup(sc, **kw)


@contextlib.contextmanager
def blamed_on_overrides(sc: Any, sets: Sequence[str], seed: int | None) -> Iterator[None]:
    """A :class:`ConfigError` that a check of the loaded scenario ``sc`` raises in the body,
    blamed on the ``--set``, ``NVSC_*`` variable or ``--seed`` that gave its key, if one did
    (:func:`scenarios.loader.reblame`)."""
    from scenarios.loader import reblame

    try:
        yield
    except ConfigError as exc:
        better = reblame(exc, sc, sets, seed)
        if better is exc:
            raise
        raise better from exc


def check_output_file(option: str, path: str | None, inputs: Sequence[str] = ()) -> None:
    """Refuse an output file whose directory cannot be written (checked by creating and
    removing a temporary file there), or that is one of the command's ``inputs`` (writing
    it would destroy what the command reads)."""
    if path is None:
        return
    if not path:
        raise ConfigError(option, "", "an empty path")
    out = Path(path)
    from nvsc.files import output_problem

    if (why := output_problem(out)) is not None:
        raise ConfigError(option, "", f"{path}: {why}")
    for src in inputs:
        p = Path(src)
        if not p.is_file():  # a built-in scenario's name, say: no file to destroy
            continue
        try:
            same = out.resolve() == p.resolve() or (out.exists() and out.samefile(p))
        except OSError:
            same = False
        if same:
            raise ConfigError(option, "", f"{path} is an input of this command: "
                              "writing it would destroy it")  # fmt: skip
    _check_writable(option, out.parent)


def check_distinct_outputs(*outputs: tuple[str, str | None]) -> None:
    """Refuse two outputs of one command that are one file (the second would replace the
    first: a report written over the study database), existing or not."""
    seen: dict[Path, str] = {}
    for option, path in outputs:
        if not path:
            continue
        key = Path(path).resolve()
        if key in seen:
            raise ConfigError(option, "", f"{path} is also the {seen[key]} file: name another")
        seen[key] = option


def check_output_dir(option: str, path: str | None) -> None:
    """Create an output directory (as the command would) and check it can be written."""
    if path is None:
        return
    if not path:
        raise ConfigError(option, "", "an empty path")
    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(option, "", f"cannot create {d}: {exc.strerror or exc}") from exc
    _check_writable(option, d)


def check_output_place(option: str, path: str) -> None:
    """Refuse an output directory that cannot be made or written: an empty path, an
    existing file, or no writable directory above it (the command makes it later)."""
    if not path:
        raise ConfigError(option, "", "an empty path")
    d = Path(path)
    if d.exists():
        if not d.is_dir():
            raise ConfigError(option, "", f"{path}: not a directory")
        _check_writable(option, d)
        return
    above = next((a for a in d.parents if a.exists()), Path("."))
    if not above.is_dir():
        raise ConfigError(option, "", f"cannot create {path}: {above} is not a directory")
    _check_writable(option, above)


def _check_writable(option: str, d: Path) -> None:
    try:
        with tempfile.TemporaryFile(dir=d):
            pass
    except OSError as exc:
        raise ConfigError(option, "", f"cannot write in {d}: {exc.strerror or exc}") from exc


#: zenoh protocols whose address is HOST:PORT.
_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def check_zenoh_endpoint(
    option: str, endpoint: str, listen: bool = False, allow_network: bool = False
) -> None:
    """Refuse a malformed zenoh endpoint, or one that is not on this host.

    Accepted: ``PROTOCOL/HOST:PORT`` (tcp, udp, tls, quic, ws) with a loopback host
    (``127.0.0.0/8``, ``[::1]``, ``localhost``), optionally with zenoh's ``?metadata`` and
    ``#config`` parts, and ``unixsock-stream/PATH``. Port 0 (any free port) only to listen on.
    """
    proto, sep, rest = endpoint.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not sep or not proto or not address:
        raise ConfigError(option, "", f"{endpoint!r} is not a zenoh endpoint "
                          "(PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447)")  # fmt: skip
    if proto == "unixsock-stream":
        return
    if proto not in _HOST_PORT_PROTOCOLS:
        raise ConfigError(option, "", f"{endpoint!r}: protocol {proto!r} is none of "
                          f"{', '.join(_HOST_PORT_PROTOCOLS)}, unixsock-stream")  # fmt: skip
    host, colon, port = address.rpartition(":")
    lowest = 0 if listen else 1
    if not colon or not (port.isascii() and port.isdigit()) or not lowest <= int(port) <= 65535:
        raise ConfigError(option, "", f"{endpoint!r}: expected HOST:PORT, the port in "
                          f"{lowest}..65535")  # fmt: skip
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if host == "localhost":
        return
    try:
        ip = ipaddress.ip_address(host)
    except ValueError as exc:
        raise ConfigError(option, "", f"{endpoint!r}: {host!r} is not an IP address "
                          "or localhost") from exc  # fmt: skip
    if not ip.is_loopback and not allow_network:
        raise ConfigError(option, "", f"{endpoint!r} is not on this host: endpoints must be "
                          "loopback (127.0.0.1, [::1], localhost) unless --allow-network "
                          "says that this run may use the network")  # fmt: skip


def check_zenoh_endpoints(
    connect: Iterable[str],
    listen: Iterable[str],
    config: str | None = None,
    mode: str = "peer",
    allow_network: bool = False,
) -> None:
    """Check ``--zenoh-connect``/``--zenoh-listen`` and, if given, the ``--zenoh-config``
    file: readable, with loopback endpoints wherever the options do not replace them, and
    multicast scouting off (so that the sessions stay on this host)."""
    connect, listen = list(connect), list(listen)
    for ep in connect:
        check_zenoh_endpoint("--zenoh-connect", ep, allow_network=allow_network)
    for ep in listen:
        check_zenoh_endpoint("--zenoh-listen", ep, listen=True, allow_network=allow_network)
    if config is None:
        return
    import zenoh

    try:
        c = zenoh.Config.from_file(config)
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise ConfigError(config, "", "not a readable zenoh configuration: "
                          + " ".join(str(exc).split())) from exc  # fmt: skip
    for key, given, is_listen in (("connect/endpoints", connect, False),
                                  ("listen/endpoints", listen, True)):  # fmt: skip
        if given:
            continue  # the options replace the file's endpoints
        eps = json.loads(c.get_json(key))
        if isinstance(eps, dict):  # per mode; the default listens on every interface
            eps = eps.get(mode, [])
        for ep in eps or []:
            check_zenoh_endpoint(f"--zenoh-config {config}: {key}", str(ep), listen=is_listen,
                                 allow_network=allow_network)  # fmt: skip
    if json.loads(c.get_json("scouting/multicast/enabled")) is not False:
        raise ConfigError(config, "scouting/multicast/enabled", "must be false: multicast "
                          "scouting would leave this host")  # fmt: skip


def check_can_bus(bus: BusSpec) -> None:
    """Open and close each side's endpoint of a CAN bus given by name, so that an unknown
    interface or a missing channel is one line now, not dead nodes later."""
    if bus.transport != "can" or bus.can_interface in ("udp_multicast", "virtual"):
        return  # fresh groups or buses of this run
    from transport.base import open_transport

    for channel in bus.channels():
        open_transport("can", **bus.can_config(channel)).close()


def exit_if_diverged(metrics: dict[str, Any]) -> None:
    """A run whose state left physical bounds: one line on stderr and exit code 4."""
    d = metrics.get("diverged")
    if d:
        click.echo(f"nvsc: diverged: vehicle {d['vehicle']} at {d['t_s']:g} s: {d['reason']}",
                   err=True)  # fmt: skip
        sys.exit(EXIT_DIVERGED)


def _json_default(o: Any) -> Any:
    if isinstance(o, complex):
        return [o.real, o.imag]
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _dump_json(obj: Any) -> None:
    click.echo(json.dumps(obj, indent=2, default=_json_default))


def scenario_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``SCENARIO``, ``--set`` and ``--seed``, shared by every command that loads one."""
    fn = click.option(
        "--seed",
        type=int,
        default=None,
        help="Reseed every random stream (overrides scenario.seed).",
    )(fn)
    fn = click.option(
        "--set",
        "sets",
        multiple=True,
        metavar="KEY=VALUE",
        help="Override a scenario key, e.g. --set controller.k_u=[50,50,50]; repeatable.",
    )(fn)
    return click.argument("scenario", metavar="SCENARIO", shell_complete=_complete_scenario)(fn)


def _complete_scenario(
    ctx: click.Context, param: click.Parameter, incomplete: str
) -> list[click.shell_completion.CompletionItem]:
    """Shell completion of SCENARIO: the built-in names, then files (docs/cli.md)."""
    from click.shell_completion import CompletionItem

    from scenarios import describe_scenarios

    names = [CompletionItem(n, help=d) for n, d in describe_scenarios() if n.startswith(incomplete)]
    return [*names, CompletionItem(incomplete, type="file")]


@click.group(cls=NvscGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="nvsc")
def cli() -> None:
    """Resilient neural-variable-structure consensus control of a CAV platoon under DoS.

    \b
    Examples:
      nvsc scenarios
      nvsc simulate paper-dos --seed 3 --json
      nvsc simulate my.toml --set controller.k_u=[50,50,50] -o run.mcap
      nvsc check paper-dos
    """


def command_paths(group: click.Group) -> list[tuple[str, ...]]:
    """Every command of ``group`` as its path of names (``("log", "export")``); a group that
    does nothing on its own (``nvsc log``) is no command, one that does (``nvsc scenarios``)
    is; a hidden one (``nvsc node-server``: plumbing a run starts itself) is not. For the
    tests that go through every command."""
    out: list[tuple[str, ...]] = []

    def walk(cmd: click.Command, path: tuple[str, ...]) -> None:
        if cmd.hidden:
            return
        if path and (not isinstance(cmd, click.Group) or cmd.invoke_without_command):
            out.append(path)
        if isinstance(cmd, click.Group):
            for name, sub in cmd.commands.items():
                walk(sub, (*path, name))

    walk(group, ())
    return out


def command_of(group: click.Group, path: tuple[str, ...]) -> click.Command:
    """The command at ``path`` (see :func:`command_paths`)."""
    cmd: click.Command = group
    for name in path:
        assert isinstance(cmd, click.Group)
        cmd = cmd.commands[name]
    return cmd


def json_option(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``--json``: the command prints one JSON object (on stdout) instead of its text."""
    return click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")(fn)


@cli.group(invoke_without_command=True)
@json_option
@click.pass_context
def scenarios(ctx: click.Context, as_json: bool) -> None:
    """List the built-in scenarios (or show one with `scenarios show NAME`)."""
    if ctx.invoked_subcommand is None:
        from nvsc_cli.format import table
        from scenarios import describe_scenarios

        rows = [[n, d] for n, d in describe_scenarios()]
        if as_json:
            _dump_json({"scenarios": [{"name": n, "description": d} for n, d in rows]})
        else:
            click.echo(table(["name", "description"], rows))


@scenarios.command("show")
@scenario_options
@json_option
def scenarios_show(scenario: str, sets: tuple[str, ...], seed: int | None, as_json: bool) -> None:
    """Print the resolved TOML of SCENARIO (a built-in name or a file).

    Every key is explicit, the gain preset applied; the output loads back unchanged.
    With --json: the same as an object ({"scenario": NAME, "resolved": {...}, "toml": ...}).

    \b
    Example:
      nvsc scenarios show paper-dos --set dos.links.0.duty_max=0.4 > mine.toml
    """
    import tomllib

    from scenarios import dump_toml, load_scenario

    sc = load_scenario(scenario, sets, seed)
    text = dump_toml(sc)
    if as_json:
        _dump_json({"scenario": sc.scenario.name, "resolved": tomllib.loads(text), "toml": text})
    else:
        click.echo(text, nl=False)


@cli.command()
@scenario_options
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object of metrics.")
@click.option(
    "-o", "--output", type=click.Path(dir_okay=False), default=None, help="Write an MCAP log."
)
def simulate(
    scenario: str, sets: tuple[str, ...], seed: int | None, as_json: bool, output: str | None
) -> None:
    """Run SCENARIO in process (deterministic, seeded) and print its metrics.

    \b
    Examples:
      nvsc simulate paper-dos
      nvsc simulate paper-dos-zim --seed 4 --json
      nvsc simulate paper-nodos -o nodos.mcap
    """
    from nvsc.metrics import result_metrics
    from nvsc.sim import simulate as run
    from nvsc_cli.format import metrics_text
    from scenarios import dump_toml, load_scenario

    check_output_file("--output", output, [scenario])
    sc = load_scenario(scenario, sets, seed)
    setup = setup_of(sc, sets, seed)
    note_bus_only(sc)
    res = run(setup, internals=bool(output), histories=bool(output))
    m = result_metrics(res)
    if output:
        from nvsc.mcaplog import write_simulation

        write_simulation(output, res, m, dump_toml(sc))
    if as_json:
        _dump_json(m)
    else:
        click.echo(metrics_text(m))
        if any(f.cfg.simulated for f in setup.faults):
            from nvsc.checks import fault_summary
            from nvsc_cli.format import fault_line

            for i, f in enumerate(setup.faults):  # what the simulation made of its delays
                if f.cfg.simulated:
                    click.echo(f"modelled: {fault_line(fault_summary(setup, i))}")
        if output:
            click.echo(f"log written to {output}")
    exit_if_diverged(m)


@cli.command()
@scenario_options
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.option(
    "--no-run", is_flag=True, help="Only the static checks (skip the run-dependent ones)."
)
def check(
    scenario: str, sets: tuple[str, ...], seed: int | None, as_json: bool, no_run: bool
) -> None:
    """ARE solutions, closed-loop eigenvalues, theorem conditions and Lemma 1 bounds.

    \b
    Example:
      nvsc check paper-dos
    """
    import dataclasses

    from nvsc.checks import check as run_check
    from nvsc.setup import build_setup
    from nvsc.sim import simulate as run
    from nvsc_cli.format import check_text
    from scenarios import load_scenario

    sc = load_scenario(scenario, sets, seed)
    setup = setup_of(sc, sets, seed, check_sampling=False, with_run=not no_run)
    res = None if no_run else run(setup)
    c = run_check(setup, res)
    top = c["sampling"]["largest_stable_period_s"]
    if not no_run and top:
        # Confirm the linear bound with a short run without DoS at that period.
        step = sc.timing.plant_step_s
        t = max(step, round(top / step) * step)
        short = dataclasses.replace(
            sc,
            scenario=dataclasses.replace(sc.scenario, duration_s=min(10.0, sc.scenario.duration_s)),
            timing=dataclasses.replace(sc.timing, control_period_s=t),
            dos=dataclasses.replace(sc.dos, links=[]),
            metrics=dataclasses.replace(sc.metrics, window_s=[]),
        )
        from nvsc.metrics import result_metrics

        m = result_metrics(run(build_setup(short, check_sampling=False), histories=False))
        c["sampling"]["confirming_run"] = {
            "period_s": t, "duration_s": short.scenario.duration_s,
            "diverged": m["diverged"], "collided": m["collided"],
            "max_abs_spacing_error_m": max(m["max_abs_spacing_error_m"].values()),
        }  # fmt: skip
    if as_json:
        _dump_json(c)
    else:
        click.echo(check_text(c))


def _register() -> None:
    from nvsc_cli import campaign, log, run, sweep

    run.register(cli)
    log.register(cli)
    sweep.register(cli)
    campaign.register(cli)


_register()


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="nvsc")
    sys.exit(0)
