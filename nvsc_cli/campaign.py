"""``nvsc campaign``: the bus campaigns that write the project's reliability figures."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from nvsc_cli.main import FiniteFloat, _dump_json, check_output_dir, check_output_file, json_option

#: Transports a soak runs over (as ``nvsc run --transport``).
SOAK_TRANSPORTS = ("can", "zenoh")


def register(cli: click.Group) -> None:
    """Add ``campaign`` (``soak``, ``faults``) to ``nvsc``."""

    @cli.group()
    def campaign() -> None:
        """Bus campaigns: a bounded soak, and every fault, attack and process fault
        (docs/reliability.md).

        \b
        Examples:
          nvsc campaign soak --minutes 10 --transport can
          nvsc campaign faults --only kills
        """

    @campaign.command()
    @click.option("--minutes", type=FiniteFloat(0.1, 24 * 60), default=10.0,
                  show_default=True, help="Run time (min).")  # fmt: skip
    @click.option("--transport", type=click.Choice(SOAK_TRANSPORTS), default="can",
                  show_default=True)  # fmt: skip
    @click.option("--seed", type=int, default=0, show_default=True)
    @click.option("--no-state-faults", is_flag=True, help="Faults on command links only.")
    @click.option("--speed", type=FiniteFloat(0.05, 20.0), default=None,
                  help="Run time per wall time (default 0.5).")  # fmt: skip
    @click.option("--report", type=click.Path(dir_okay=False), default=None,
                  help="Write the whole report (with the sampled series) as JSON here.")  # fmt: skip
    @click.option("--keep-journals", type=click.Path(file_okay=False), default=None,
                  help="Keep the node journals in this directory.")  # fmt: skip
    @click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
                  help="Write the run's MCAP log here.")  # fmt: skip
    @json_option
    def soak(
        minutes: float, transport: str, seed: int, no_state_faults: bool, speed: float | None,
        report: str | None, keep_journals: str | None, output: str | None, as_json: bool,
    ) -> None:  # fmt: skip
        """A bounded soak: paper-dos for MINUTES with random faults on every follower's
        links, every node's memory and descriptors sampled once a second, their trends
        judged. Prints a markdown section (or, with --json, the report without the
        series); exits 1 unless every verdict is "pass"."""
        from nvsc.campaigns.soak import soak as run_soak
        from nvsc.campaigns.soak import to_markdown
        from nvsc_cli.progress import progress_bar

        check_output_file("--report", report)
        check_output_file("--output", output)
        check_output_dir("--keep-journals", keep_journals)  # last: it creates the directory
        with progress_bar("soak", "s of run time") as bar:  # on a terminal only
            r = run_soak(minutes, transport, seed, state_faults=not no_state_faults,
                         speed=speed, workdir=Path(keep_journals) if keep_journals else None,
                         log_path=Path(output) if output else None, progress=bar)  # fmt: skip
        if report is not None:
            Path(report).write_text(json.dumps(r, indent=1) + "\n")
        if as_json:
            _dump_json({k: v for k, v in r.items() if k != "samples"})
        else:
            click.echo(to_markdown(r, "## Soak"))
        sys.exit(0 if r["verdict"] == "pass" else 1)

    @campaign.command()
    @click.option("--seconds", type=FiniteFloat(4.5, 600.0), default=6.0, show_default=True,
                  help="Run time of each fault and kill run (s).")  # fmt: skip
    @click.option("--soak-minutes", type=FiniteFloat(0.1, 24 * 60), default=10.0,
                  show_default=True, help="The CAN soak's run time (min).")  # fmt: skip
    @click.option("--soak-minutes-zenoh", type=FiniteFloat(0.1, 24 * 60), default=10.0,
                  show_default=True, help="The zenoh soak's run time (min).")  # fmt: skip
    @click.option("--only", type=click.Choice(["faults", "kills", "soak"]), default=None,
                  help="Redo one section (the others are kept from the report).")  # fmt: skip
    @click.option("--transports", default=None, metavar="can,zenoh",
                  help="Redo the fault tables of these transports only.")  # fmt: skip
    @click.option("-o", "--output", type=click.Path(dir_okay=False),
                  default="docs/reliability.md", show_default=True)  # fmt: skip
    @json_option
    def faults(
        seconds: float, soak_minutes: float, soak_minutes_zenoh: float, only: str | None,
        transports: str | None, output: str, as_json: bool,
    ) -> None:  # fmt: skip
        """Every fault type on command and state links over CAN and zenoh, the message
        authentication, process faults and the soaks: runs them all and writes the report
        (every number in it measured by the run that writes it)."""
        from nvsc.campaigns.faults import TRANSPORTS, Campaign, regenerate
        from nvsc.errors import ConfigError
        from nvsc_cli.progress import Steps, progress_bar

        names = tuple(transports.split(",")) if transports else None
        known = [t[1] for t in TRANSPORTS]
        for t in names or ():
            if t not in known:
                raise ConfigError("--transports", "", f"unknown transport {t!r}; known: "
                                  f"{', '.join(known)}")  # fmt: skip
        check_output_file("--output", output)
        c = Campaign(Path(output), seconds, soak_minutes, soak_minutes_zenoh, only, names)
        written: list[str] = []

        def wrote(stage: str) -> None:
            written.append(stage)
            if not as_json:
                click.echo(f"wrote {output} ({stage})", err=True)

        with progress_bar("reliability", "runs") as bar:  # a bar on a terminal, else a line per run
            regenerate(c, Steps(bar, c.runs()).step, wrote)
        if as_json:
            _dump_json({"output": output, "written": written, "runs": c.runs()})
