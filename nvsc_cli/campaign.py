"""``nvsc campaign``: the bus campaigns that write the project's reliability figures."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click

from nvsc_cli.main import (
    FiniteFloat,
    _dump_json,
    check_distinct_outputs,
    check_output_dir,
    check_output_file,
    json_option,
)

#: Transports a soak runs over (as ``nvsc run --transport``).
SOAK_TRANSPORTS = ("can", "zenoh")


def register(cli: click.Group) -> None:
    """Add ``campaign`` (``soak``, ``faults``) and ``tune`` to ``nvsc``."""
    _register_tune(cli)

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
        from nvsc_cli.main import refuse_nvsc_settings
        from nvsc_cli.progress import progress_bar

        refuse_nvsc_settings("a campaign")

        check_output_file("--report", report)
        check_output_file("--output", output)
        check_distinct_outputs(("--output", output), ("--report", report))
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
    @click.option("--placements", default="auto", show_default=True, metavar="node,vehicle,...",
                  help="Placements the frame faults and the process faults run in (auto: "
                  "what nvsc run takes: side for frame faults, node for kills).")  # fmt: skip
    @click.option("-o", "--output", type=click.Path(dir_okay=False),
                  default="docs/reliability.md", show_default=True)  # fmt: skip
    @json_option
    def faults(
        seconds: float, soak_minutes: float, soak_minutes_zenoh: float, only: str | None,
        transports: str | None, placements: str, output: str, as_json: bool,
    ) -> None:  # fmt: skip
        """Every fault type on command and state links over CAN and zenoh, the message
        authentication, process faults and the soaks: runs them all and writes the report
        (every number in it measured by the run that writes it)."""
        from nvsc.campaigns.faults import TRANSPORTS, Campaign, regenerate
        from nvsc.errors import ConfigError
        from nvsc_cli.main import refuse_nvsc_settings
        from nvsc_cli.progress import Steps, progress_bar

        refuse_nvsc_settings("a campaign")

        names = tuple(transports.split(",")) if transports else None
        known = [t[1] for t in TRANSPORTS]
        for t in names or ():
            if t not in known:
                raise ConfigError("--transports", "", f"unknown transport {t!r}; known: "
                                  f"{', '.join(known)}")  # fmt: skip
        from nvsc.runtime.placement import PLACEMENTS

        where = tuple(placements.split(","))
        for p in where:
            if p != "auto" and p not in PLACEMENTS:
                raise ConfigError("--placements", "", f"unknown placement {p!r}; known: auto, "
                                  f"{', '.join(PLACEMENTS)}")  # fmt: skip
        check_output_file("--output", output)
        c = Campaign(Path(output), seconds, soak_minutes, soak_minutes_zenoh, only, names, where)
        written: list[str] = []

        def wrote(stage: str) -> None:
            written.append(stage)
            if not as_json:
                click.echo(f"wrote {output} ({stage})", err=True)

        with progress_bar("reliability", "runs") as bar:  # a bar on a terminal, else a line per run
            regenerate(c, Steps(bar, c.runs()).step, wrote)
        if as_json:
            _dump_json({"output": output, "written": written, "runs": c.runs()})


def _register_tune(cli: click.Group) -> None:
    from nvsc.campaigns.tune import PRUNERS, SAMPLERS

    @cli.command()
    @click.option("--study", type=click.Path(dir_okay=False), required=True,
                  help="The study's SQLite file (created, or resumed).")  # fmt: skip
    @click.option("--trials", type=click.IntRange(1, 100_000), default=40, show_default=True,
                  help="Trials the study has when done (the default preset's included).")  # fmt: skip
    @click.option("--seeds", default="0-4", show_default=True, metavar="A-B",
                  help="Seeds of each trial's paper-dos runs.")  # fmt: skip
    @click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
                  help="An override for every run (e.g. a shorter scenario.duration_s).")  # fmt: skip
    @click.option("--sampler", type=click.Choice(SAMPLERS), default="tpe", show_default=True)
    @click.option("--pruner", type=click.Choice(PRUNERS), default="median", show_default=True)
    @click.option("--sampler-seed", type=click.IntRange(0, 2**32 - 1), default=0,
                  show_default=True)  # fmt: skip
    @click.option("-j", "--jobs", type=click.IntRange(1, 256), default=1, show_default=True,
                  help="Processes running trials against the study at once.")  # fmt: skip
    @click.option("--report", type=click.Path(dir_okay=False), default=None,
                  help="Write the study's report (markdown, docs/tuning.md) here.")  # fmt: skip
    @json_option
    def tune(
        study: str, trials: int, seeds: str, sets: tuple[str, ...], sampler: str, pruner: str,
        sampler_seed: int, jobs: int, report: str | None, as_json: bool,
    ) -> None:  # fmt: skip
        """Tune the controller's gains on optuna: each trial runs paper-nodos and paper-dos
        over --seeds and is scored by collisions, runaways, missed targets, the theorem
        conditions and vehicle 1's error under DoS (docs/tuning.md). The same command
        resumes the study.

        \b
        Example:
          nvsc tune --study gains.db --trials 60 --jobs 2 --report docs/tuning.md
        """
        import shlex
        import time

        from nvsc.campaigns.sweep import parse_seeds
        from nvsc.campaigns.tune import (
            SPACE,
            TuneConfig,
            importances,
            run_command,
            summary,
            to_markdown,
        )
        from nvsc.campaigns.tune import tune as run_tune
        from nvsc.errors import ConfigError
        from nvsc_cli.progress import progress_bar
        from scenarios import load_scenario
        from scenarios.loader import env_sets, nvsc_env

        seed_list = parse_seeds(seeds)
        check_output_file("--study", study)
        check_output_file("--report", report)
        check_distinct_outputs(("--study", study), ("--report", report))
        load_scenario("paper-dos", list(sets))  # a bad --set or NVSC_* fails here, in one line
        env = dict(nvsc_env(os.environ))
        for src, item in [*zip(env, env_sets(env), strict=True), *(("--set", x) for x in sets)]:
            # Each trial sets the tuned gains and its seed: an override of one would be dropped.
            key = item.partition("=")[0].strip()
            if key.startswith("controller.") and key.split(".")[1] in SPACE:
                raise ConfigError(src, key, "a tuned gain: each trial draws it (tuned: "
                                  f"{', '.join(SPACE)})")  # fmt: skip
            if key == "scenario.seed":
                raise ConfigError(src, key, "a trial's seeds are --seeds")
        # The trials load their scenarios with env={}: the variables go with them as
        # overrides (and into the report's command).
        sets = (*env_sets(env), *sets)
        cfg = TuneConfig(Path(study), trials, seed_list, sets, sampler, pruner, sampler_seed,
                         jobs)  # fmt: skip
        t0 = time.perf_counter()
        interrupted = False
        with progress_bar("tune", "trials") as bar:  # on a terminal only
            try:
                st = run_tune(cfg, bar)
            except KeyboardInterrupt:
                interrupted = True
                from nvsc.campaigns.tune import open_study

                st = open_study(cfg)
        wall = time.perf_counter() - t0
        s = summary(st)
        imp = importances(st)
        if report is not None:
            command = "nvsc tune " + shlex.join(
                ["--study", Path(study).name, "--trials", str(trials), "--seeds", seeds,
                 *[a for x in sets for a in ("--set", x)], "--sampler", sampler, "--pruner",
                 pruner, "--sampler-seed", str(sampler_seed), "--jobs", str(jobs)])  # fmt: skip
            Path(report).write_text(to_markdown(s, imp, command, wall))
        if as_json:
            _dump_json({**s, "importances": imp, "wall_s": round(wall, 3),
                        "interrupted": interrupted})  # fmt: skip
        else:
            t = s["trials"]
            click.echo(f"study {study}: {t.get('complete', 0)} complete, {t.get('pruned', 0)} "
                       f"pruned, {t.get('fail', 0)} failed trials ({wall:.0f} s)")  # fmt: skip
            for label, r in (("best", s["best"]), ("default preset", s["default_preset"])):
                if r:
                    ps = ", ".join(f"{k}={v:.3g}" for k, v in r["params"].items())
                    click.echo(f"{label}: trial {r['number']}, score {r['score']:.4g}: {ps}")
            if s["sets_of_best"]:
                click.echo(f"run it: {run_command(s['sets_of_best'])}")
        if interrupted:
            sys.exit(130)
