"""``nvsc sweep``: run many simulations and write one Parquet row per run."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import click

from nvsc.campaigns.maps import MAPS
from nvsc.campaigns.sweep import EXECUTORS
from nvsc_cli.main import _dump_json, check_output_file, json_option

EXIT_INTERRUPTED = 130


def _sweep_file(path: Path) -> dict[str, Any] | None:
    """The ``[sweep]`` table of a TOML file, or None if ``path`` is a scenario."""
    import tomllib

    from nvsc.errors import ConfigError
    from nvsc.files import SCENARIO_LIMIT, read_input

    if not path.suffix == ".toml" or not path.is_file():
        return None
    try:
        data = tomllib.loads(read_input(path, SCENARIO_LIMIT).decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), "", f"invalid TOML: {exc}") from exc
    except RecursionError as exc:
        raise ConfigError(str(path), "", "invalid TOML: values nested too deeply") from exc
    sw = data.get("sweep")
    if sw is None:
        return None
    known = {"scenarios", "grid", "random", "samples", "seeds", "sets", "sample_seed"}
    if set(data) - {"sweep"}:
        raise ConfigError(str(path), sorted(set(data) - {"sweep"})[0],
                          "unknown key (a sweep file holds one [sweep] table)")  # fmt: skip
    if not isinstance(sw, dict):
        raise ConfigError(str(path), "sweep", "expected a table ([sweep])")
    if set(sw) - known:
        raise ConfigError(str(path), f"sweep.{sorted(set(sw) - known)[0]}",
                          f"unknown key (known: {', '.join(sorted(known))})")  # fmt: skip
    _check_types(path, sw)
    return sw


def _beside(sweep_file: Path, scenario: str) -> str:
    """A sweep file's scenario: a built-in name, or a path relative to the sweep file (as a
    scenario's ``bus.dbc`` is to the scenario)."""
    from scenarios.loader import SCENARIOS

    if scenario in SCENARIOS:
        return scenario
    p = Path(scenario).expanduser()
    # Resolved: a row's scenario is the same however the sweep file's path was typed.
    return str((p if p.is_absolute() else sweep_file.parent / p).resolve())


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_types(path: Path, sw: dict[str, Any]) -> None:
    """The value types of a ``[sweep]`` table, each error naming the file and key."""
    from nvsc.errors import ConfigError

    def bad(key: str, want: str) -> ConfigError:
        return ConfigError(str(path), f"sweep.{key}", f"expected {want}, got {sw[key]!r}")

    def strings(key: str) -> None:
        if key in sw and not (isinstance(sw[key], list)
                              and all(isinstance(x, str) for x in sw[key])):  # fmt: skip
            raise bad(key, "an array of strings")

    if not sw.get("scenarios"):  # missing or empty
        raise ConfigError(str(path), "sweep.scenarios", "no scenario to sweep")
    strings("scenarios")
    strings("sets")
    for key in ("samples", "sample_seed"):
        lo = 1 if key == "samples" else 0
        if key in sw and not (isinstance(sw[key], int) and not isinstance(sw[key], bool)
                              and sw[key] >= lo):  # fmt: skip
            raise bad(key, f"an integer >= {lo}")

    def seed(x: Any) -> bool:
        return isinstance(x, int) and not isinstance(x, bool) and x >= 0

    seeds = sw.get("seeds")
    ok = (
        isinstance(seeds, str) or seed(seeds) or (isinstance(seeds, list) and all(map(seed, seeds)))
    )
    if seeds is not None and not ok:
        raise bad("seeds", '"A-B", a seed or an array of seeds')
    if "grid" in sw:
        g = sw["grid"]
        if not isinstance(g, dict) or not all(isinstance(v, list) and v for v in g.values()):
            raise bad("grid", "a table of non-empty arrays ({KEY = [V1, V2]})")
    if "random" in sw:
        r = sw["random"]
        if not isinstance(r, dict) or not all(
            isinstance(v, list) and len(v) == 2 and all(map(_num, v)) for v in r.values()
        ):
            raise bad("random", "a table of [LO, HI] number pairs")


class _RunByDefault(click.Group):
    """``nvsc sweep SCENARIO...`` is ``nvsc sweep run SCENARIO...``; ``map`` and ``plot``
    are its other commands."""

    def resolve_command(
        self, ctx: click.Context, args: list[str]
    ) -> tuple[str | None, click.Command | None, list[str]]:
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            args = ["run", *args]
        return super().resolve_command(ctx, args)


def register(cli: click.Group) -> None:
    """Add ``sweep`` (``run``, ``map``, ``plot``) to ``nvsc``."""

    @cli.group(cls=_RunByDefault)
    def sweep() -> None:
        """Many simulations, one Parquet row each; resilience maps (docs/sweep.md).

        \b
        Examples:
          nvsc sweep paper-dos paper-dos-zim --seeds 0-9 -o r.parquet
          nvsc sweep map jam-duty -o maps/
          nvsc sweep plot maps/jam-duty.parquet -o maps/
        """

    @sweep.command("run")
    @click.argument("scenarios", nargs=-1, required=True, metavar="SCENARIO... | SWEEP.toml")
    @click.option("--grid", "grids", multiple=True, metavar="KEY=V1,V2,...",
                  help="Run every value of a scenario key (repeatable: every combination).")  # fmt: skip
    @click.option("--random", "randoms", multiple=True, metavar="KEY=LO:HI",
                  help="Draw a key from [LO, HI] (a Latin hypercube over all of them).")  # fmt: skip
    @click.option("--samples", type=click.IntRange(1, 1_000_000), default=None,
                  help="Number of random points (with --random).")  # fmt: skip
    @click.option("--seeds", default=None, metavar="A-B", help="Seeds: 0-9, 3 or 1,4,7 "
                  "(default: 0; each run's seed is its row's, whatever the scenario's).")  # fmt: skip
    @click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
                  help="An override for every run; repeatable.")  # fmt: skip
    @click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
                  help="Parquet file of the rows (DuckDB, polars and pandas read it).")  # fmt: skip
    @click.option("--executor", type=click.Choice(list(EXECUTORS)), default="local",
                  show_default=True, help="local: a warm process per core; dask: "
                  "dask.distributed (--address, or a LocalCluster on 127.0.0.1); ray: a ray "
                  "cluster (--address, or a local one, which listens on every interface: "
                  "docs/sweep.md; pip install 'nvsc[ray]').")  # fmt: skip
    @click.option("--address", default=None, help="A dask scheduler (tcp://HOST:PORT) or a "
                  "ray cluster (HOST:PORT).")  # fmt: skip
    @click.option("--jobs", type=click.IntRange(1, 4096), default=None,
                  help="Worker processes (default: every core).")  # fmt: skip
    @click.option("--resume", is_flag=True, help="Keep the rows already in --output and run "
                  "only the missing ones.")  # fmt: skip
    @json_option
    def run(
        scenarios: tuple[str, ...], grids: tuple[str, ...], randoms: tuple[str, ...],
        samples: int | None, seeds: str | None, sets: tuple[str, ...], output: str,
        executor: str, address: str | None, jobs: int | None, resume: bool, as_json: bool,
    ) -> None:  # fmt: skip
        """Run SCENARIO(s) over a grid, random samples and seeds, one Parquet row per run.

        A row: run, scenario, seed, every varied key, the metrics flattened (min_gap_m.1,
        collided, diverged, chattering_index.1, ...), scenario_hash, error, wall_s. Ctrl-C
        keeps the finished rows; --resume runs only those missing. SWEEP.toml holds the same
        as a [sweep] table (scenarios, grid = {KEY = [...]}, random = {KEY = [LO, HI]},
        samples, seeds, sets).

        \b
        Examples:
          nvsc sweep paper-dos paper-dos-zim --seeds 0-9 -o r.parquet
          nvsc sweep paper-dos --grid dos.links.0.duty_max=0.2,0.4,0.6 --seeds 0-4 -o d.parquet
          nvsc sweep paper-dos --random controller.psi=5:50 --samples 40 -o psi.parquet
          nvsc sweep paper-dos --seeds 0-199 --executor dask --jobs 2 -o s.parquet
        """
        from nvsc.campaigns.sweep import (
            Sweep,
            parse_grid,
            parse_random,
            parse_seeds,
            read_rows,
            run_sweep,
            write_rows,
        )
        from nvsc.errors import ConfigError
        from nvsc_cli.progress import progress_bar
        from scenarios.loader import nvsc_env

        check_output_file("--output", output, scenarios)
        spec = _sweep_file(Path(scenarios[0])) if len(scenarios) == 1 else None
        sample_seed = 0
        if spec is not None:
            # the scenarios it names are inputs too: -o must not be one of them
            named = tuple(_beside(Path(scenarios[0]), x) for x in spec["scenarios"])
            check_output_file("--output", output, (*scenarios, *named))
            sample_seed = spec.get("sample_seed", 0)
            grid_items = [f"{k}={','.join(map(_toml, v))}" for k, v in spec.get("grid", {}).items()]
            rnd_items = [f"{k}={lo}:{hi}" for k, (lo, hi) in spec.get("random", {}).items()]
            grids, randoms = (*grid_items, *grids), (*rnd_items, *randoms)
            scenarios = named
            samples = samples or spec.get("samples")
            raw = spec.get("seeds")
            if isinstance(raw, int):
                raw = [raw]
            seeds = seeds or (",".join(map(str, raw)) if isinstance(raw, list) else raw)
            sets = (*spec.get("sets", ()), *sets)
        if Path(output).suffix.lower() not in (".parquet", ".pq"):
            raise ConfigError("--output", "", f"{output}: a sweep writes Parquet; name a "
                              ".parquet file (DuckDB, polars and pandas read it)")  # fmt: skip
        rnd = parse_random(randoms)
        if rnd and not samples:
            raise ConfigError("--samples", "", "--random needs --samples N")
        if samples and not rnd:
            raise ConfigError("--samples", "", "only with --random")
        sw = Sweep(tuple(scenarios), parse_grid(grids), rnd, samples or 0,
                   parse_seeds(seeds) if seeds is not None else (0,), tuple(sets),
                   sample_seed=sample_seed, env=nvsc_env(os.environ))  # fmt: skip
        out = Path(output)
        from nvsc_cli.main import note_bus_only

        def checked(scenarios: dict[str, Any]) -> None:
            for sc in scenarios.values():  # ([[faults]] and [[kills]] are not in its runs)
                note_bus_only(sc)

        previous = read_rows(out) if resume and out.exists() else None
        with progress_bar("sweep", "runs") as bar:
            res = run_sweep(sw, executor, jobs, address, previous,
                            lambda rows: write_rows(out, rows), bar,
                            checked=None if as_json else checked)  # fmt: skip
        per = sorted(res.per_run_s)
        body = {
            "output": str(out), "rows": len(res.rows), "ran": res.ran, "skipped": res.skipped,
            "failed": res.failed, "interrupted": res.interrupted, "executor": res.executor,
            "workers": res.workers, "wall_s": round(res.wall_s, 3),
            "runs_per_s": round(res.ran / res.wall_s, 3) if res.wall_s > 0 else None,
            "median_run_s": per[len(per) // 2] if per else None,
            "collided": sum(bool(r.get("collided")) for r in res.rows),
        }  # fmt: skip
        if as_json:
            _dump_json(body)
        else:
            click.echo(f"{body['rows']} rows in {out} ({res.ran} run, {res.skipped} already "
                       f"there, {res.failed} failed; {body['collided']} collided) in "
                       f"{res.wall_s:.1f} s on {res.workers} {res.executor} workers")  # fmt: skip
        if res.interrupted:
            click.echo(f"nvsc: interrupted: {res.ran} runs kept in {out}; --resume runs the "
                       f"{len(sw.points()) - len(res.rows)} missing", err=True)  # fmt: skip
            sys.exit(EXIT_INTERRUPTED)

    @sweep.command("map")
    @click.argument("name", type=click.Choice(sorted(MAPS)))
    @click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True,
                  help="Directory for NAME.parquet, NAME.png and NAME.json.")  # fmt: skip
    @click.option("--executor", type=click.Choice(list(EXECUTORS)), default="local",
                  show_default=True)  # fmt: skip
    @click.option("--address", default=None, help="A dask scheduler (tcp://HOST:PORT) or a "
                  "ray cluster (HOST:PORT).")  # fmt: skip
    @click.option("--jobs", type=click.IntRange(1, 4096), default=None,
                  help="Worker processes (default: every core).")  # fmt: skip
    @click.option("--resume", is_flag=True, help="Run only the cells not in NAME.parquet.")
    @json_option
    def map_(name: str, out_dir: str, executor: str, address: str | None, jobs: int | None,
             resume: bool, as_json: bool) -> None:  # fmt: skip
        """Run a resilience map (every cell, panel and seed) and draw it.

        \b
        Example:
          nvsc sweep map jam-duty -o docs/figures/
        """
        from nvsc.campaigns.maps import plot_map
        from nvsc.campaigns.sweep import read_rows, run_sweep, write_rows
        from nvsc_cli.main import check_output_dir, refuse_nvsc_settings
        from nvsc_cli.progress import progress_bar

        refuse_nvsc_settings("a resilience map")
        check_output_dir("--output", out_dir)
        m = MAPS[name]
        pq_path = Path(out_dir) / f"{name}.parquet"
        previous = read_rows(pq_path) if resume and pq_path.exists() else None
        with progress_bar(f"map {name}", "runs") as bar:
            res = run_sweep(m.sweep(), executor, jobs, address, previous,
                            lambda rows: write_rows(pq_path, rows), bar)  # fmt: skip
        if res.interrupted:
            click.echo(f"nvsc: interrupted: {res.ran} runs kept in {pq_path}; --resume "
                       "runs the rest", err=True)  # fmt: skip
            sys.exit(EXIT_INTERRUPTED)
        files = [pq_path, *plot_map(res.rows, m, Path(out_dir))]
        if as_json:
            _dump_json({"map": name, "rows": len(res.rows), "ran": res.ran,
                        "wall_s": round(res.wall_s, 3), "files": [str(f) for f in files]})  # fmt: skip
        else:
            for f in files:
                click.echo(str(f))

    @sweep.command("plot")
    @click.argument("path", type=click.Path(dir_okay=False))
    @click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True)
    @click.option("--map", "name", type=click.Choice(sorted(MAPS)), default=None,
                  help="The map the rows are of (default: the file's name, NAME.parquet).")  # fmt: skip
    @json_option
    def plot(path: str, out_dir: str, name: str | None, as_json: bool) -> None:
        """Draw a resilience map from the rows of `nvsc sweep map` (no run).

        \b
        Example:
          nvsc sweep plot maps/jam-duty.parquet -o maps/
        """
        from nvsc.campaigns.maps import plot_map
        from nvsc.campaigns.sweep import read_rows
        from nvsc.errors import ConfigError
        from nvsc.files import input_problem

        out = Path(out_dir)
        if out.exists() and not out.is_dir():
            raise ConfigError("--output", "", f"{out_dir}: exists and is not a directory")
        if (why := input_problem(path, 2**40)) is not None:
            raise ConfigError(path, "", why)
        name = name or Path(path).stem
        if name not in MAPS:
            raise ConfigError("--map", "", f"{path}: which map? (known: {', '.join(MAPS)})")
        rows = read_rows(Path(path))
        m = MAPS[name]
        need = (m.x[0], m.y[0], m.panels[0])
        missing = next((c for c in need if not rows or c not in rows[0]), None)
        if missing is not None:  # any other Parquet file drew an empty map
            raise ConfigError(path, "", f"not the rows of map {name} (no column {missing!r}"
                              f"{'' if rows else ', no row'}): made by nvsc sweep map {name}")  # fmt: skip
        files = plot_map(rows, m, out)
        if as_json:
            _dump_json({"map": name, "files": [str(f) for f in files]})
        else:
            for f in files:
                click.echo(str(f))


def _toml(v: Any) -> str:
    from nvsc.campaigns.sweep import toml_value

    return toml_value(v)
