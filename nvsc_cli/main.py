"""Entry point of the ``nvsc`` command (click)."""

from __future__ import annotations

import os

# Multi-threaded BLAS on 2 cores made a 3x3 Riccati solve 25 times slower: pin it before
# numpy is imported anywhere.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json
import sys
from collections.abc import Callable
from typing import Any

import click

from nvsc import __version__
from nvsc.errors import NvscError

EXIT_USER_ERROR = 2


class NvscGroup(click.Group):
    """A click group that turns every :class:`NvscError` into one line and exit code 2."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except NvscError as exc:
            click.echo(f"nvsc: error: {exc}", err=True)
            ctx.exit(EXIT_USER_ERROR)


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
    return click.argument("scenario", metavar="SCENARIO")(fn)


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


@cli.group(invoke_without_command=True)
@click.pass_context
def scenarios(ctx: click.Context) -> None:
    """List the built-in scenarios (or show one with `scenarios show NAME`)."""
    if ctx.invoked_subcommand is None:
        from nvsc_cli.format import table
        from scenarios import describe_scenarios

        rows = [[n, d] for n, d in describe_scenarios()]
        click.echo(table(["name", "description"], rows))


@scenarios.command("show")
@scenario_options
def scenarios_show(scenario: str, sets: tuple[str, ...], seed: int | None) -> None:
    """Print the resolved TOML of SCENARIO (a built-in name or a file).

    Every key is explicit, the gain preset applied; the output loads back unchanged.

    \b
    Example:
      nvsc scenarios show paper-dos --set dos.links.0.duty_max=0.4 > mine.toml
    """
    from scenarios import dump_toml, load_scenario

    click.echo(dump_toml(load_scenario(scenario, sets, seed)), nl=False)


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
    from nvsc.metrics import History, compute_metrics
    from nvsc.setup import build_setup
    from nvsc.sim import simulate as run
    from nvsc_cli.format import metrics_text
    from scenarios import dump_toml, load_scenario

    sc = load_scenario(scenario, sets, seed)
    setup = build_setup(sc)
    res = run(setup)
    m = compute_metrics(setup, History(res.t_ns, res.x0, res.x, res.u_cmd, res.hold), res.wall_s)
    if output:
        from nvsc.mcaplog import write_simulation

        write_simulation(output, res, m, dump_toml(sc))
    if as_json:
        _dump_json(m)
    else:
        click.echo(metrics_text(m))
        if output:
            click.echo(f"log written to {output}")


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
    from nvsc.checks import check as run_check
    from nvsc.setup import build_setup
    from nvsc.sim import simulate as run
    from nvsc_cli.format import check_text
    from scenarios import load_scenario

    setup = build_setup(load_scenario(scenario, sets, seed))
    res = None if no_run else run(setup)
    c = run_check(setup, res)
    if as_json:
        _dump_json(c)
    else:
        click.echo(check_text(c))


def _register() -> None:
    from nvsc_cli import log, run

    run.register(cli)
    log.register(cli)


_register()


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="nvsc")
    sys.exit(0)
