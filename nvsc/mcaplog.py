"""MCAP logs of runs: JSON-schema channels that Foxglove reads (schema: docs/mcap-schema.md).

A simulation and a bus run write the same channels. Files are written to ``NAME.part`` and
renamed when finished, so an interrupted write never leaves a truncated file under the
requested name.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from nvsc import __version__
from nvsc.errors import LogError

if TYPE_CHECKING:
    from nvsc.sim import SimResult

SCHEMA_VERSION = "1"
#: What the mcap reader raises on a file that is not (or no longer) valid MCAP.
_BAD_FILE = (McapError, ValueError, EOFError, struct.error)


def _obj(props: dict[str, Any], title: str, desc: str) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": desc,
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


def _num(desc: str) -> dict[str, str]:
    return {"type": "number", "description": desc}


def _vec3(desc: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": {"type": "number"},
        "minItems": 3,
        "maxItems": 3,
        "description": desc,
    }


SCHEMAS: dict[str, dict[str, Any]] = {
    "nvsc.LeaderState": _obj(
        {
            "p_m": _num("position (m)"),
            "v_mps": _num("velocity (m/s)"),
            "a_mps2": _num("acceleration (m/s^2)"),
            "f0_mps3": _num("broadcast f_0 (m/s^3)"),
        },
        "nvsc.LeaderState",
        "Leader state X_0 and f_0 at a control tick.",
    ),
    "nvsc.VehicleState": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number, 1-based"},
            "p_m": _num("position of the front bumper (m)"),
            "v_mps": _num("velocity (m/s)"),
            "a_mps2": _num("acceleration (m/s^2)"),
        },
        "nvsc.VehicleState",
        "Follower state X_i sampled at a control tick.",
    ),
    "nvsc.VehicleInput": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number, 1-based"},
            "seq": {"type": "integer", "description": "command counter (tick index)"},
            "u_cmd_mps2": {
                "type": ["number", "null"],
                "description": "command computed by the controller (m/s^2); null if none",
            },
            "u_applied_mps2": _num("input the plant applies until the next tick (m/s^2)"),
            "dropped": {"type": "boolean", "description": "command blocked by the DoS"},
            "hold": {"type": "boolean", "description": "plant deadline timeout active"},
        },
        "nvsc.VehicleInput",
        "Computed and applied input of a follower at a control tick.",
    ),
    "nvsc.VehicleError": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number, 1-based"},
            "e_p_m": _num("spacing error p_i - p_0 - delta_i (m)"),
            "e_v_mps": _num("velocity error (m/s)"),
            "e_a_mps2": _num("acceleration error (m/s^2)"),
            "gap_m": _num("bumper-to-bumper gap to the predecessor (m)"),
        },
        "nvsc.VehicleError",
        "Tracking error E_i and gap of a follower.",
    ),
    "nvsc.Estimator": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number, 1-based"},
            "fhat_mps3": _num("neural estimate of f_i (m/s^3)"),
            "f_true_mps3": {
                "type": ["number", "null"],
                "description": "true f_i (m/s^3); only a simulation knows it",
            },
            "eta_norm": _num("Frobenius norm of the estimator weights"),
            "uhat": _vec3("disturbance estimate uhat_d"),
            "u_d": _vec3("virtual disturbance u_d"),
            "eo": _vec3("observer error X - Xhat (m, m/s, m/s^2)"),
            "frozen": {"type": "boolean", "description": "adaptation frozen (link attacked)"},
        },
        "nvsc.Estimator",
        "Controller internals of a follower at a control tick.",
    ),
    "nvsc.AttackWindow": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower whose link is attacked"},
            "link": {"type": "string", "description": "attacked link kind, e.g. command"},
            "start_ns": {"type": "integer", "description": "window start (ns)"},
            "end_ns": {"type": "integer", "description": "window end, exclusive (ns)"},
            "duration_s": _num("window length (s)"),
        },
        "nvsc.AttackWindow",
        "One DoS window of the schedule, logged at its start time.",
    ),
    "nvsc.Metrics": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "nvsc.Metrics",
        "description": "The SPEC 10 metrics of the run (see docs/metrics).",
        "type": "object",
    },
    "nvsc.RawFrame": _obj(
        {
            "side": {"type": "string", "description": "ctrl or plant side of the DoS proxy"},
            "id": {"type": "integer", "description": "CAN identifier"},
            "data": {"type": "string", "description": "payload, hex"},
            "t_mono_ns": {"type": "integer", "description": "receive time, logger's clock (ns)"},
        },
        "nvsc.RawFrame",
        "One frame as the logger received it (bus runs only).",
    ),
    "nvsc.Drop": _obj(
        {
            "side": {"type": "string", "description": "side the frame came from"},
            "id": {"type": "integer", "description": "CAN identifier"},
            "link": {"type": "string", "description": "attacked link kind"},
            "vehicle": {"type": "integer", "description": "follower of the link"},
            "t_run_ns": {"type": "integer", "description": "run time the proxy received it (ns)"},
            "data": {"type": "string", "description": "payload, hex"},
        },
        "nvsc.Drop",
        "A frame the DoS proxy dropped (bus runs only).",
    ),
    "nvsc.NodeTiming": _obj(
        {
            "k": {"type": "integer", "description": "tick"},
            "late_ns": {"type": "integer", "description": "wake-up lateness vs the deadline (ns)"},
            "busy_ns": {"type": "integer", "description": "work time of the tick (ns)"},
        },
        "nvsc.NodeTiming",
        "Per-tick timing of one node of a bus run.",
    ),
    "nvsc.PlantEvent": _obj(
        {
            "vehicle": {"type": "integer", "description": "follower number"},
            "k": {"type": "integer", "description": "tick"},
            "kind": {"type": "string", "description": "timeout, recovered or non-finite"},
            "t_ns": {"type": "integer", "description": "run time of the event (ns)"},
        },
        "nvsc.PlantEvent",
        "A plant's deadline-monitor event (bus runs only).",
    ),
    "nvsc.BusMetrics": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "nvsc.BusMetrics",
        "description": "Bus figures of a run: frames per link, latency, misses (docs/runtime).",
        "type": "object",
    },
}

TOPICS = {
    "/leader/state": "nvsc.LeaderState",
    "/vehicle/{i}/state": "nvsc.VehicleState",
    "/vehicle/{i}/input": "nvsc.VehicleInput",
    "/vehicle/{i}/error": "nvsc.VehicleError",
    "/vehicle/{i}/estimator": "nvsc.Estimator",
    "/dos/windows": "nvsc.AttackWindow",
    "/run/metrics": "nvsc.Metrics",
}


class RunLogWriter:
    """Streaming writer of an nvsc MCAP log.

    Parameters
    ----------
    path
        Final file name; data go to ``path + ".part"`` until :meth:`close`.
    source
        ``"simulate"`` or ``"run"``.
    scenario_toml
        The resolved scenario, stored as metadata ``scenario``.
    """

    def __init__(
        self, path: str | Path, source: str, scenario_toml: str, extra: dict[str, str]
    ) -> None:
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + ".part")
        try:
            self._fh = self.part.open("wb")
        except OSError as exc:
            raise LogError(f"{self.path}: cannot write: {exc.strerror}") from exc
        self._w = Writer(self._fh, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=f"nvsc {__version__}")
        self._schema_ids = {
            name: self._w.register_schema(name, "jsonschema", json.dumps(s).encode())
            for name, s in SCHEMAS.items()
        }
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._w.add_metadata(
            "nvsc",
            {"version": __version__, "schema_version": SCHEMA_VERSION, "source": source, **extra},
        )
        self._w.add_metadata("scenario", {"toml": scenario_toml})

    def channel(self, topic: str, schema: str) -> int:
        """The channel id of ``topic`` (registered on first use)."""
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._w.register_channel(topic, "json", self._schema_ids[schema])
            self._channels[topic] = cid
            self._seq[cid] = 0
        return cid

    def write(self, cid: int, t_ns: int, msg: dict[str, Any]) -> None:
        """Write one message at log time ``t_ns``."""
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._w.add_message(
            cid, int(t_ns), json.dumps(msg, separators=(",", ":")).encode(), int(t_ns), seq
        )

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """Add a metadata record (indexed in the summary: readable without the messages)."""
        self._w.add_metadata(name, values)

    def close(self) -> Path:
        """Finish the file and move it to its final name."""
        self._w.finish()
        self._fh.close()
        os.replace(self.part, self.path)
        return self.path

    def abort(self) -> None:
        """Finish what was written (readable) and leave it as ``.part``."""
        try:
            self._w.finish()
        finally:
            self._fh.close()


def write_simulation(
    path: str | Path,
    result: SimResult,
    metrics: dict[str, Any],
    scenario_toml: str,
    source: str = "simulate",
    extra: Callable[[RunLogWriter], None] | None = None,
    has_ctrl: np.ndarray | None = None,
    meta: dict[str, str] | None = None,
) -> Path:
    """Write a :class:`~nvsc.sim.SimResult` and its metrics as an MCAP log.

    A bus run (``source="run"``) passes ``extra`` to add its own channels, and
    ``has_ctrl`` (K, N) to mark the ticks a controller journalled (estimator messages and
    commands exist only there).
    """
    from nvsc.metrics import gaps

    setup = result.setup
    sc = setup.scenario
    w = RunLogWriter(
        path,
        source,
        scenario_toml,
        {"scenario": sc.scenario.name, "seed": str(sc.scenario.seed), **(meta or {})},
    )
    try:
        n = setup.n
        t = result.t_ns
        g = gaps(setup, result.x0, result.x)
        lead = w.channel("/leader/state", "nvsc.LeaderState")
        chans = [
            (
                w.channel(f"/vehicle/{i + 1}/state", "nvsc.VehicleState"),
                w.channel(f"/vehicle/{i + 1}/input", "nvsc.VehicleInput"),
                w.channel(f"/vehicle/{i + 1}/error", "nvsc.VehicleError"),
                w.channel(f"/vehicle/{i + 1}/estimator", "nvsc.Estimator"),
            )
            for i in range(n)
        ]
        win = w.channel("/dos/windows", "nvsc.AttackWindow")
        events = sorted(
            (int(s), link.vehicle, link.link, int(e))
            for link in setup.links
            for s, e in link.schedule.windows_ns
        )
        ev = 0
        x = result.x.tolist()
        e = result.e.tolist()
        x0 = result.x0.tolist()
        for k in range(len(t)):
            tk = int(t[k])
            while ev < len(events) and events[ev][0] <= tk:
                s, veh, lk, en = events[ev]
                w.write(
                    win,
                    s,
                    {
                        "vehicle": veh,
                        "link": lk,
                        "start_ns": s,
                        "end_ns": en,
                        "duration_s": (en - s) / 1e9,
                    },
                )
                ev += 1
            w.write(
                lead,
                tk,
                {
                    "p_m": x0[k][0],
                    "v_mps": x0[k][1],
                    "a_mps2": x0[k][2],
                    "f0_mps3": float(result.f0[k]),
                },
            )
            for i in range(n):
                cs, ci, ce, cest = chans[i]
                xi = x[k][i]
                ei = e[k][i]
                w.write(cs, tk, {"vehicle": i + 1, "p_m": xi[0], "v_mps": xi[1], "a_mps2": xi[2]})
                ctrl_ok = has_ctrl is None or bool(has_ctrl[k, i])
                w.write(
                    ci,
                    tk,
                    {
                        "vehicle": i + 1,
                        "seq": k,
                        "u_cmd_mps2": float(result.u_cmd[k, i]) if ctrl_ok else None,
                        "u_applied_mps2": float(result.u_applied[k, i]),
                        "dropped": bool(result.dropped[k, i]),
                        "hold": bool(result.hold[k, i]),
                    },
                )
                w.write(
                    ce,
                    tk,
                    {
                        "vehicle": i + 1,
                        "e_p_m": ei[0],
                        "e_v_mps": ei[1],
                        "e_a_mps2": ei[2],
                        "gap_m": float(g[k, i]),
                    },
                )
                if not ctrl_ok:
                    continue
                w.write(
                    cest,
                    tk,
                    {
                        "vehicle": i + 1,
                        "fhat_mps3": float(result.fhat[k, i]),
                        "f_true_mps3": float(result.f_true[k, i]),
                        "eta_norm": float(result.eta_norm[k, i]),
                        "uhat": result.uhat[k, i].tolist(),
                        "u_d": result.u_d[k, i].tolist(),
                        "eo": result.eo[k, i].tolist(),
                        "frozen": bool(result.frozen[k, i]),
                    },
                )
        if extra is not None:
            extra(w)
        w.write(w.channel("/run/metrics", "nvsc.Metrics"), int(t[-1]) if len(t) else 0, metrics)
        # The summary's metadata index makes these readable without reading the messages
        # (``nvsc log info`` on a long log).
        wins = [
            {"vehicle": veh, "link": lk, "start_ns": s, "end_ns": en, "duration_s": (en - s) / 1e9}
            for s, veh, lk, en in events
        ]
        w.metadata("run", {"metrics": json.dumps(metrics), "windows": json.dumps(wins)})
    except BaseException:
        w.abort()
        raise
    return w.close()


@dataclass(frozen=True)
class LogMessage:
    """One decoded message of a log."""

    topic: str
    schema: str
    log_time_ns: int
    data: dict[str, Any]


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Metadata records of an nvsc log; raises :class:`LogError` for foreign or bad files."""
    try:
        with Path(path).open("rb") as fh:
            reader = make_reader(fh)
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from exc
    except _BAD_FILE as exc:
        raise LogError(f"{path}: not a readable MCAP file ({exc})") from exc
    if "nvsc" not in meta:
        raise LogError(f"{path}: an MCAP file, but not an nvsc log (no 'nvsc' metadata)")
    return meta


def iter_messages(path: str | Path, topics: list[str] | None = None) -> Iterator[LogMessage]:
    """Decoded messages in log-time order."""
    try:
        with Path(path).open("rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages(
                topics=topics, log_time_order=True
            ):
                yield LogMessage(
                    channel.topic,
                    schema.name if schema else "",
                    message.log_time,
                    json.loads(message.data),
                )
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from exc
    except _BAD_FILE as exc:
        raise LogError(f"{path}: not a readable MCAP file ({exc})") from exc


def as_arrays(path: str | Path, topic: str, fields: list[str]) -> dict[str, np.ndarray]:
    """Columns of one topic (``log_time_ns`` plus ``fields``)."""
    cols: dict[str, list[Any]] = {"log_time_ns": []}
    for f in fields:
        cols[f] = []
    for m in iter_messages(path, [topic]):
        cols["log_time_ns"].append(m.log_time_ns)
        for f in fields:
            cols[f].append(m.data[f])
    return {k: np.asarray(v) for k, v in cols.items()}
