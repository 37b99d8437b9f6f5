"""``nvsc report``: one self-contained HTML page (figures embedded) for one or more run logs:
the metrics table, the scenario and the reproduction verdicts of each run."""

from __future__ import annotations

import base64
import html
import tempfile
from pathlib import Path
from typing import Any

from nvsc.errors import LogError
from nvsc.files import atomic_output
from nvsc.logtools import log_info
from nvsc.mcaplog import read_metadata
from nvsc.plots import FIGURES, log_arrays, plot

#: The paper's claims as checks on one run: (name, what it claims, test on the metrics).
CLAIMS = (
    ("platoon intact", "no collision (Theorem 2, Figs. 7-8)", lambda m: not m["collided"]),
    (
        "consensus tracking",
        "max |e_p| <= 0.1 m over the evaluation window (Fig. 9)",
        lambda m: max(m["max_abs_spacing_error_m"].values()) <= 0.1,
    ),
    (
        "smooth input",
        "chattering index < 0.2 (no sign-flipping of the sampled tanh terms)",
        lambda m: max(m["chattering_index"].values()) < 0.2,
    ),
    (
        "attack detected",
        "every detected window within the deadline plus one period (Remark 4)",
        lambda m: all(
            d["detection_latency_s"]["max"] is None or d["detection_latency_s"]["max"] <= 0.04
            for d in m["dos"]
        ),
    ),
)


def verdicts(metrics: dict[str, Any]) -> list[dict[str, Any]]:
    """Each claim of :data:`CLAIMS` with ``holds`` for this run's metrics."""
    return [{"claim": n, "means": d, "holds": bool(f(metrics))} for n, d, f in CLAIMS]


def _table(headers: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _f(v: Any, nd: int = 4) -> str:
    return "-" if v is None else f"{v:.{nd}f}" if isinstance(v, float) else html.escape(str(v))


CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px;color:#222}
table{border-collapse:collapse;margin:0.6em 0}td,th{border:1px solid #ccc;padding:3px 8px;
text-align:right}th{background:#f2f2f2}td:first-child{text-align:left}
.ok{color:#14662a;font-weight:600}.no{color:#a11;font-weight:600}
img{max-width:100%;border:1px solid #ddd;margin:0.4em 0}pre{background:#f7f7f7;padding:0.6em;
overflow:auto;max-height:30em}h2{border-bottom:2px solid #ddd;padding-bottom:0.2em}
"""


def render(paths: list[str | Path], title: str = "nvsc report") -> str:
    """The HTML page for the logs ``paths``."""
    if not paths:
        raise LogError("no log given")
    for p in paths:
        read_metadata(p)  # strict: log_info alone would read an unfinished file through
    infos = [log_info(p) for p in paths]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>"]  # fmt: skip
    # Summary across runs.
    rows = []
    for i in infos:
        m = i["metrics"]
        if not m:
            raise LogError(f"{i['file']}: no recorded metrics (/run/metrics)")
        v = verdicts(m)
        rows.append(
            [html.escape(Path(i["file"]).name), html.escape(str(i["source"])),
             html.escape(f"{i['scenario']} / {i['seed']}"), html.escape(m["controller"]),
             _f(min(m["min_gap_m"].values()), 3),
             _f(max(m["max_abs_spacing_error_m"].values())),
             _f(max(m["chattering_index"].values()), 3)]
            + [f"<span class='{'ok' if c['holds'] else 'no'}'>{'holds' if c['holds'] else 'fails'}"
               "</span>" for c in v]
        )  # fmt: skip
    parts.append("<h2>Runs</h2>")
    parts.append(_table(["log", "source", "scenario / seed", "controller", "min gap (m)",
                         "max |e_p| (m)", "chattering"] + [n for n, _, _ in CLAIMS], rows))  # fmt: skip
    parts.append("<ul>" + "".join(f"<li><b>{html.escape(n)}</b>: {html.escape(d)}</li>"
                                  for n, d, _ in CLAIMS) + "</ul>")  # fmt: skip
    # Every log read in full before the first figure is drawn: a damaged one fails at once.
    arrays = [log_arrays(p) for p in paths]
    with tempfile.TemporaryDirectory() as d:
        for k, (p, i) in enumerate(zip(paths, infos, strict=True)):
            m = i["metrics"]
            parts.append(f"<h2>{html.escape(Path(p).name)}</h2>")
            per = [[v, _f(m["min_gap_m"][v], 3), _f(m["rms_spacing_error_m"][v]),
                    _f(m["max_abs_spacing_error_m"][v]), _f(m["max_abs_velocity_error_mps"][v]),
                    _f(m["chattering_index"][v], 3)] for v in m["min_gap_m"]]  # fmt: skip
            parts.append(_table(["vehicle", "min gap (m)", "rms e_p (m)", "max |e_p| (m)",
                                 "max |e_v| (m/s)", "chattering"], per))  # fmt: skip
            if m["collisions"]:
                parts.append("<p class='no'>collisions: " + ", ".join(
                    f"{c['i']}-{c['j']} at {c['t']:.2f} s" for c in m["collisions"][:10]) + "</p>")  # fmt: skip
            for dd in m["dos"]:
                lat = dd["detection_latency_s"]
                what = ("the leader broadcast" if dd["vehicle"] == 0
                        else f"vehicle {dd['vehicle']} {html.escape(dd['link'])}")  # fmt: skip
                parts.append(
                    f"<p>DoS on {what}: "
                    f"{dd['n_windows']} windows, {100 * dd['attacked_fraction']:.1f} % attacked, "
                    f"longest {dd['longest_window_s']:.3f} s; detection latency max "
                    f"{_f(lat['max'], 3)} s</p>"
                )
            out = Path(d) / str(k)
            for fp in plot([(Path(p).stem, arrays[k])], out):
                b64 = base64.b64encode(fp.read_bytes()).decode()
                parts.append(f"<img alt='{fp.stem}' src='data:image/png;base64,{b64}'>")
            toml = read_metadata(p).get("scenario", {}).get("toml", "")
            parts.append(f"<details><summary>scenario</summary><pre>{html.escape(toml)}</pre>"
                         "</details>")  # fmt: skip
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(paths: list[str | Path], out: str | Path) -> Path:
    """Render and write the report; returns its path."""
    text = render(paths)
    o = Path(out)
    with atomic_output(o, "w") as fh:  # a full disk leaves no half page behind
        fh.write(text)
    return o


__all__ = ["CLAIMS", "FIGURES", "render", "verdicts", "write_report"]
