"""``nvsc log``: inspect, export, re-run and plot the MCAP log of a simulation or a bus run."""

from __future__ import annotations

import dataclasses
import sys
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    from nvsc.logcheck import LogCheck

LOG = click.Path(dir_okay=False)
#: ``nvsc log info --check`` found a problem (as ``mcap doctor``'s exit status).
EXIT_CHECK_FAILED = 1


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
    if i.get("real_time"):
        rt = i["real_time"]
        why = rt.removeprefix("not held: ")
        head.append("real time  held" if rt == "held" else f"real time  NOT HELD: {why}")
    if i.get("run_start_utc"):
        head.append(f"started    {i['run_start_utc']} (the wall clock at run time 0)")
    if i.get("placement"):
        head.append(f"placement  {i['placement']}")
    if i.get("layout"):
        head.append(f"layout     {i['layout']['layout']} ({i['layout']['channels']} channels)")
    for h, o in sorted((i.get("clock_offsets") or {}).items()):
        head.append(f"clock      host {h}: {o['offset_ns'] / 1e6:+.3f} ms "
                    f"(within {o['rtt_ns'] / 2e6:.3f} ms)")  # fmt: skip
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


def _files_out(files: list, as_json: bool, key: str) -> None:
    """The files a command wrote: one per line, or ``{key: [{path, bytes}]}``."""
    from nvsc_cli.main import _dump_json

    if as_json:
        _dump_json({key: [{"path": str(f), "bytes": f.stat().st_size} for f in files]})
    else:
        for f in files:
            click.echo(str(f))


def _check_text(c: LogCheck) -> str:
    if c.ok:
        return (f"check: ok ({c.chunks} chunks, {c.messages} messages in log-time order; CRCs, "
                "indexes and statistics agree; Foxglove parses every schema and message)")  # fmt: skip
    return "\n".join([f"check: {len(c.problems)} problems", *(f"  {q}" for q in c.problems)])


def register(cli: click.Group) -> None:
    """Add the ``log`` group to ``nvsc``."""
    from nvsc_cli.main import FiniteFloat, _dump_json, check_output_place, json_option
    from nvsc_cli.progress import progress_bar

    log_time = FiniteFloat(min=0.0, max=(2**63 - 1) / 1e9)  # s: what int64 ns can hold

    @cli.group()
    def log() -> None:
        """Inspect, export, re-run and plot run logs (MCAP)."""

    @log.command()
    @click.argument("path", type=LOG)
    @click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
    @click.option("--check", is_flag=True,
                  help="Also check the file record by record, as mcap doctor does: CRCs, "
                  "log-time order in chunks, message and chunk indexes, statistics, and that "
                  "Foxglove parses every schema and message; exit 1 on a problem.")  # fmt: skip
    def info(path: str, as_json: bool, check: bool) -> None:
        """Scenario, duration, channels, attack windows, events, collisions and metrics.

        \b
        Examples:
          nvsc log info run.mcap --json
          nvsc log info run.mcap --check
        """
        from nvsc.errors import LogError
        from nvsc.logcheck import check_log
        from nvsc.logtools import log_info

        if not check:
            i = log_info(path)
            if as_json:
                _dump_json(i)
            else:
                click.echo(_info_text(i))
            return
        c = check_log(path)  # before the info: a damaged file still gets its report
        try:
            i = log_info(path)
        except LogError as exc:
            i, c = {"file": path}, dataclasses.replace(c, problems=(*c.problems, str(exc)))
        if as_json:
            _dump_json({**i, "check": c.as_dict()})
        else:
            if len(i) > 1:
                click.echo(_info_text(i))
            click.echo(_check_text(c))
        if not c.ok:
            sys.exit(EXIT_CHECK_FAILED)

    @log.command()
    @click.argument("path", type=LOG)
    @click.option("--format", "fmt", type=click.Choice(["csv", "ndjson", "parquet"]),
                  default="csv", show_default=True, help="Table format.")  # fmt: skip
    @click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True,
                  help="Directory for the tables.")  # fmt: skip
    @click.option("--topics", default=None, metavar="GLOB", help="Only channels matching GLOB.")
    @click.option("--start", type=log_time, default=None, help="From this log time (s).")
    @click.option("--end", type=log_time, default=None, help="Up to this log time (s).")
    @click.option("--can-format", type=click.Choice(["asc", "blf", "log", "csv"]), default=None,
                  help="Also write the raw CAN frames of a bus log with python-can "
                  "(asc: CANoe, blf, log: candump, csv).")  # fmt: skip
    @json_option
    def export(
        path: str, fmt: str, out_dir: str, topics: str | None, start: float | None,
        end: float | None, can_format: str | None, as_json: bool,
    ) -> None:  # fmt: skip
        """One table per channel, fields flattened (names carry SI units).

        \b
        Examples:
          nvsc log export run.mcap -o out/
          nvsc log export run.mcap --format ndjson --topics '/vehicle/1/*' -o out/
          nvsc log export bus.mcap -o out/ --can-format blf   # then: cantools decode
        """
        from pathlib import Path

        from nvsc.errors import ConfigError, LogError
        from nvsc.logtools import export as run_export
        from nvsc.logtools import export_can, staged

        if start is not None and end is not None and start > end:
            raise ConfigError("--start", "", f"{start:g} s is after --end {end:g} s")
        check_output_place("--output", out_dir)
        out = Path(out_dir)
        with staged(out) as tmp:  # the tables and the CAN files land together, or neither
            with progress_bar("exporting", "messages") as bar:
                files = run_export(path, fmt, tmp, topics, start, end, bar)
            if can_format:
                with progress_bar(f"exporting CAN ({can_format})", "frames") as bar:
                    files += export_can(path, can_format, tmp, start, end, bar)
            if not files:
                sel = [f"{o} {v!r}" for o, v in (("--topics", topics), ("--start", start),
                                                 ("--end", end)) if v is not None]  # fmt: skip
                raise LogError(f"{path}: no message matches {' '.join(sel)}" if sel
                               else f"{path}: holds no message")  # fmt: skip
        files = [out / f.name for f in files]
        _files_out(files, as_json, "files")

    @log.command()
    @click.argument("path", type=click.Path())
    @click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
                  help="Finished file (default: RUN.mcap for RUN.mcap.journals or "
                  "RUN.mcap.part, else NAME.recovered.mcap).")  # fmt: skip
    @click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
    def recover(path: str, output: str | None, as_json: bool) -> None:
        """Finish a log whose writer was killed: an MCAP file cut short (a node journal,
        a RUN.mcap.part) or a run directory of node journals (RUN.mcap.journals, left when
        the supervisor died), merged into the run log. A killed node loses at most its last
        bus.flush_interval_s of messages.

        \b
        Examples:
          nvsc log recover run.mcap.journals          # -> run.mcap
          nvsc log recover logger.mcap -o logger-fixed.mcap
        """
        from nvsc.recover import recover as do_recover
        from nvsc_cli.main import check_output_file

        check_output_file("--output", output)

        with progress_bar("recovering", "records") as bar:
            r = do_recover(path, output, bar)
        if as_json:
            _dump_json(
                {
                    "output": str(r.output),
                    "complete": r.complete,
                    "messages": r.messages,
                    "last_log_time_ns": r.last_log_time_ns,
                    "bytes_read": r.bytes_read,
                    "bytes_total": r.bytes_total,
                    "journals": r.journals,
                    "damaged_chunks": r.damaged_chunks,
                }
            )
            return
        n = sum(r.messages.values())
        if r.journals:
            cut = sum(not j["complete"] for j in r.journals.values())
            state = f"{len(r.journals)} journals ({cut} cut short) merged"
        else:
            state = "was complete" if r.complete else "was cut short"
            if r.damaged_chunks:
                whole = "finished" if r.bytes_read == r.bytes_total else "cut short"
                state = f"was {whole}, {r.damaged_chunks} damaged chunks skipped"
        click.echo(f"{path}: {state}: {n} messages recovered into {r.output}")
        if r.last_log_time_ns is not None and not r.journals:
            click.echo(f"last message at log time {r.last_log_time_ns / 1e9:.3f} s; "
                       f"{r.bytes_read} of {r.bytes_total} bytes readable")  # fmt: skip
        for name, j in sorted(r.journals.items()):
            if not j["complete"]:
                click.echo(f"  journal {name} was cut short ({j['messages']} messages kept)")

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
    @json_option
    def plot(path: str, out_dir: str, as_json: bool) -> None:
        """PNG figures like the paper's: DoS signal, observer errors, states with the leader
        dashed, spacing errors, gaps with the collision line, input with holds shaded.

        \b
        Example:
          nvsc log plot run.mcap -o figures/
        """
        from pathlib import Path

        from nvsc.plots import log_arrays
        from nvsc.plots import plot as draw

        check_output_place("--output", out_dir)
        _files_out(draw([(Path(path).stem, log_arrays(path))], out_dir), as_json, "figures")

    @log.command()
    @click.argument("a", type=LOG)
    @click.argument("b", type=LOG)
    @click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True)
    @json_option
    def compare(a: str, b: str, out_dir: str, as_json: bool) -> None:
        """Overlay two runs (A solid, B dashed) in the same figures.

        \b
        Example:
          nvsc log compare hold.mcap zim.mcap -o figures/
        """
        from pathlib import Path

        from nvsc.plots import log_arrays
        from nvsc.plots import plot as draw

        check_output_place("--output", out_dir)
        runs = [(Path(a).stem, log_arrays(a)), (Path(b).stem, log_arrays(b))]
        _files_out(draw(runs, out_dir), as_json, "figures")

    @log.command()
    @click.argument("path", type=LOG)
    @click.option("--transport", type=click.Choice(["can", "zenoh"]), default="can",
                  show_default=True)  # fmt: skip
    @click.option("-i", "--can-interface", default="udp_multicast", show_default=True,
                  help="python-can interface (udp_multicast stays on this host).")  # fmt: skip
    @click.option(
        "-c",
        "--can-channel",
        default=None,
        help="Channel (udp_multicast: an ff11:: group; default: a fresh one).",
    )
    @click.option("--can-port", type=click.IntRange(1, 65535), default=43113, show_default=True,
                  help="udp_multicast port.")  # fmt: skip
    @click.option("--zenoh-listen", multiple=True, default=("tcp/127.0.0.1:7447",),
                  show_default=True, help="zenoh endpoint to listen on.")  # fmt: skip
    @click.option("--zenoh-connect", multiple=True, help="zenoh endpoint to connect to.")
    @click.option("--prefix", default="nvsc/replay", show_default=True, help="zenoh key prefix.")
    @click.option("--rate", type=FiniteFloat(0.01, 100.0), default=1.0, show_default=True,
                  help="Replay speed (2 = twice as fast).")  # fmt: skip
    @click.option("--loop", "loops", type=click.IntRange(1, 10_000), default=1, show_default=True)
    @click.option("--start-offset", type=log_time, default=0.0, help="Skip the first S seconds.")
    @click.option("--side", type=click.Choice(["both", "ctrl", "plant"]), default="both",
                  show_default=True, help="Bus log: frames of which proxy side.")  # fmt: skip
    @click.option("--ignore-timestamps", is_flag=True, help="Send as fast as possible.")
    @click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
    def replay(
        path: str, transport: str, can_interface: str, can_channel: str | None, can_port: int,
        zenoh_listen: tuple[str, ...], zenoh_connect: tuple[str, ...], prefix: str,
        rate: float, loops: int, start_offset: float, side: str, ignore_timestamps: bool,
        as_json: bool,
    ) -> None:  # fmt: skip
        """Put a log's frames back on a bus with their original timing, so a third-party tool
        (python -m can.viewer, cantools monitor) watches the run as if live.

        A bus log replays its raw frames; a simulation log replays its states and commands
        encoded with the project's DBC. The timing error of every frame is reported.

        \b
        Examples:
          nvsc log replay run.mcap                       # prints the group to watch
          python -m can.viewer -i udp_multicast -c ff11::... --bus-kwargs port=43113 hop_limit=0
          nvsc log replay run.mcap --transport zenoh --rate 2 --loop 3
        """
        import re
        import secrets
        import signal
        import threading

        from nvsc.errors import ConfigError, LogError
        from nvsc.logtools import replay_frames, wire_ids
        from nvsc.mcaplog import read_metadata
        from nvsc.replay import replay as do_replay
        from nvsc_cli.main import check_zenoh_endpoints, refuse_given
        from transport.base import open_transport

        if transport == "can":
            refuse_given(("zenoh_listen", "zenoh_connect", "prefix"),
                         "with --transport can (a zenoh option)")  # fmt: skip
            if can_interface != "udp_multicast":
                refuse_given(("can_port",), f"with --can-interface {can_interface} (only "
                             "udp_multicast has ports)")  # fmt: skip
        else:
            refuse_given(("can_interface", "can_channel", "can_port"),
                         "with --transport zenoh (a CAN option)")  # fmt: skip
        if transport == "zenoh":
            check_zenoh_endpoints(zenoh_connect, zenoh_listen)
            if not re.fullmatch(r"[^/*$?#]+(/[^/*$?#]+)*", prefix):
                raise ConfigError("--prefix", "", f"{prefix!r} is not a zenoh key prefix "
                                  "(non-empty chunks between '/', no wildcards)")  # fmt: skip
        read_metadata(path)
        sides = ("ctrl", "plant") if side == "both" else (side,)
        # Read (and encode) every frame once before sending any: a damaged log is one line
        # now, not an error half-way through a replay someone is watching.
        n_frames = sum(1 for _ in replay_frames(path, sides, start_offset))
        if n_frames == 0:
            raise LogError(f"{path}: no frame to replay (--side {side}, --start-offset "
                           f"{start_offset:g})")  # fmt: skip
        if transport == "can":
            # On the identifiers the run's wire used (a bus.dbc override's), as it was.
            cfg: dict = {"interface": can_interface, "id_map": wire_ids(path)}
            if can_interface == "udp_multicast":
                ch = can_channel or f"ff11::4e56:{secrets.token_hex(2)}:{secrets.token_hex(2)}:7"
                cfg.update(channel=ch, port=can_port, hop_limit=0)
                where = (f"udp_multicast group {ch} port {can_port} (watch it: python -m "
                         f"can.viewer -i udp_multicast -c {ch} --bus-kwargs port={can_port} "
                         "hop_limit=0)")  # fmt: skip
            else:
                cfg["channel"] = can_channel or "nvsc-replay"
                where = f"{can_interface} channel {cfg['channel']}"
            port = open_transport("can", **cfg)
        else:
            port = open_transport("zenoh", prefix=prefix, listen=list(zenoh_listen),
                                  connect=list(zenoh_connect))  # fmt: skip
            where = f"zenoh {prefix}/** ({', '.join(zenoh_listen or zenoh_connect)})"
        stop = threading.Event()
        from nvsc.runtime.signals import stop_on_signals

        relay = stop_on_signals(stop, (signal.SIGINT,))
        try:
            if not as_json:
                click.echo(f"replaying {path} on {where}", err=True)
            with progress_bar("replaying", "frames") as bar:
                rep = do_replay(port, lambda: replay_frames(path, sides, start_offset), rate,
                                loops, ignore_timestamps, stop,
                                lambda n: bar(n, n_frames * loops))  # fmt: skip
        finally:
            relay.restore()
            port.close()
        body = {"frames": rep.frames, "loops": rep.loops, "wall_s": round(rep.wall_s, 3),
                "timing_error_us": rep.error_us, "interrupted": rep.interrupted}  # fmt: skip
        if as_json:
            _dump_json(body)
        else:
            e = rep.error_us
            timing = ("sent as fast as possible (--ignore-timestamps)" if e["p50"] is None
                      else f"timing error p50 {e['p50']} us, p99 {e['p99']} us, max "
                      f"{e['max']} us")  # fmt: skip
            click.echo(f"{rep.frames} frames in {rep.wall_s:.2f} s ({rep.loops} loop(s)); "
                       f"{timing}")  # fmt: skip

    @cli.command()
    @click.argument("paths", nargs=-1, required=True, type=LOG)
    @click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
                  help="HTML file to write.")  # fmt: skip
    @json_option
    def report(paths: tuple[str, ...], output: str, as_json: bool) -> None:
        """One self-contained HTML page for one or more run logs: metrics, verdicts on the
        paper's claims, the figures (embedded) and the scenario of each.

        \b
        Example:
          nvsc report hold.mcap zim.mcap -o report.html
        """
        from nvsc.report import write_report
        from nvsc_cli.main import check_output_file

        check_output_file("--output", output, paths)  # before the figures are drawn
        out = write_report(list(paths), output)
        if as_json:
            _dump_json({"output": str(out), "bytes": out.stat().st_size, "logs": list(paths)})
        else:
            click.echo(str(out))
