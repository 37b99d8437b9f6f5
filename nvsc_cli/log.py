"""``nvsc log``: inspect, export, re-run and plot the MCAP log of a simulation or a bus run."""

from __future__ import annotations

import click

LOG = click.Path(dir_okay=False)


def _info_text(i: dict) -> str:
    from nvsc_cli.format import table

    head = [
        f"file       {i['file']}",
        f"source     {i['source']}" + (f" over {i['transport']}" if i["transport"] else ""),
        f"scenario   {i['scenario']}  seed {i['seed']}",
        f"time       {i['start_s']:.3f} .. {i['end_s']:.3f} s ({i['duration_s']:.3f} s)",
    ]
    if i["dead_nodes"]:
        head.append(f"dead nodes {', '.join(i['dead_nodes'])}")
    if not i["summary_present"]:
        head.append("summary    missing (an unfinished file): counted by reading it through")
    rows = [
        [t, c["schema"], str(c["messages"]), "-" if c["rate_hz"] is None else f"{c['rate_hz']:g}"]
        for t, c in i["channels"].items()
    ]
    out = ["\n".join(head), table(["channel", "schema", "messages", "rate_hz"], rows)]
    if i["attack_windows"]:
        w = i["attack_windows"]
        longest = max(x["duration_s"] for x in w)
        out.append(f"attack windows: {len(w)}, longest {longest:.3f} s")
    if i["plant_events"]:
        n_t = sum(e["kind"] == "timeout" for e in i["plant_events"])
        out.append(f"plant events: {len(i['plant_events'])} ({n_t} timeouts)")
    if i["metrics"]:
        from nvsc_cli.format import metrics_text

        out.append(metrics_text(i["metrics"], timing=False))
    return "\n".join(out)


def register(cli: click.Group) -> None:
    """Add the ``log`` group to ``nvsc``."""
    from nvsc_cli.main import _dump_json

    @cli.group()
    def log() -> None:
        """Inspect, export, re-run and plot run logs (MCAP)."""

    @log.command()
    @click.argument("path", type=LOG)
    @click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
    def info(path: str, as_json: bool) -> None:
        """Scenario, duration, channels, attack windows, events, collisions and metrics.

        \b
        Example:
          nvsc log info run.mcap --json
        """
        from nvsc.logtools import log_info

        i = log_info(path)
        if as_json:
            _dump_json(i)
        else:
            click.echo(_info_text(i))

    @log.command()
    @click.argument("path", type=LOG)
    @click.option("--format", "fmt", type=click.Choice(["csv", "ndjson", "parquet"]),
                  default="csv", show_default=True, help="Table format.")  # fmt: skip
    @click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True,
                  help="Directory for the tables.")  # fmt: skip
    @click.option("--topics", default=None, metavar="GLOB", help="Only channels matching GLOB.")
    @click.option("--start", type=float, default=None, help="From this log time (s).")
    @click.option("--end", type=float, default=None, help="Up to this log time (s).")
    @click.option("--can-format", type=click.Choice(["asc", "blf", "log", "csv"]), default=None,
                  help="Also write the raw CAN frames of a bus log with python-can "
                  "(asc: CANoe, blf, log: candump, csv).")  # fmt: skip
    def export(
        path: str, fmt: str, out_dir: str, topics: str | None, start: float | None,
        end: float | None, can_format: str | None,
    ) -> None:  # fmt: skip
        """One table per channel, fields flattened (names carry SI units).

        \b
        Examples:
          nvsc log export run.mcap -o out/
          nvsc log export run.mcap --format ndjson --topics '/vehicle/1/*' -o out/
          nvsc log export bus.mcap -o out/ --can-format blf   # then: cantools decode
        """
        from nvsc.logtools import export as run_export
        from nvsc.logtools import export_can

        files = run_export(path, fmt, out_dir, topics, start, end)
        if can_format:
            files += export_can(path, can_format, out_dir, start, end)
        for f in files:
            click.echo(str(f))

    @log.command()
    @click.argument("path", type=LOG)
    @click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
    def rerun(path: str, as_json: bool) -> None:
        """Re-simulate the scenario and seed embedded in a log and compare the metrics.

        A simulation log gives identical metrics (timing excluded); exit code 1 otherwise.

        \b
        Example:
          nvsc log rerun run.mcap
        """
        import sys

        from nvsc.logtools import rerun as do_rerun

        r = do_rerun(path)
        if as_json:
            _dump_json({k: r[k] for k in ("identical", "differences", "source")})
        elif r["identical"]:
            click.echo(f"identical: the re-run of {path} reproduces every recorded metric")
        else:
            click.echo(f"{len(r['differences'])} metric(s) differ (recorded -> re-run):")
            for k, (a, b) in r["differences"].items():
                click.echo(f"  {k}: {a} -> {b}")
        if not r["identical"] and r["source"] == "simulate":
            sys.exit(1)

    @log.command()
    @click.argument("path", type=LOG)
    @click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True)
    def plot(path: str, out_dir: str) -> None:
        """PNG figures like the paper's: DoS signal, observer errors, states with the leader
        dashed, spacing errors, gaps with the collision line, input with holds shaded.

        \b
        Example:
          nvsc log plot run.mcap -o figures/
        """
        from nvsc.plots import log_arrays
        from nvsc.plots import plot as draw

        for f in draw([(path, log_arrays(path))], out_dir):
            click.echo(str(f))

    @log.command()
    @click.argument("a", type=LOG)
    @click.argument("b", type=LOG)
    @click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True)
    def compare(a: str, b: str, out_dir: str) -> None:
        """Overlay two runs (A solid, B dashed) in the same figures.

        \b
        Example:
          nvsc log compare hold.mcap zim.mcap -o figures/
        """
        from nvsc.plots import log_arrays
        from nvsc.plots import plot as draw

        for f in draw([(a, log_arrays(a)), (b, log_arrays(b))], out_dir):
            click.echo(str(f))
