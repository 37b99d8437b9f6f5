"""Figures of a run log like the paper's (``nvsc log plot`` and ``nvsc log compare``).

- ``dos.png``: the DoS signal of each attacked link (Fig. 5);
- ``observer.png``: observer errors ``X - Xhat`` (Fig. 6);
- ``states.png``: positions, velocities and accelerations, the leader dashed (Figs. 7-8);
- ``spacing.png``: spacing errors ``e_1i`` (Fig. 9);
- ``gaps.png``: bumper-to-bumper gaps with the collision line;
- ``input.png``: the applied input with the plant's hold periods shaded.

:func:`log_arrays` returns the arrays behind them, so tests can check what is drawn.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nvsc.errors import LogError
from nvsc.mcaplog import iter_messages, read_metadata, read_summary

NS = 1_000_000_000
FIGURES = ("dos", "observer", "states", "spacing", "gaps", "input")


def log_arrays(path: str | Path) -> dict[str, Any]:
    """Per-tick arrays of a log: ``t`` (s), leader ``x0`` (K, 3), and per follower ``x``,
    ``e``, ``gap``, ``eo`` (NaN where missing), ``u_applied``, ``hold``; attack ``windows``."""
    p = Path(path)
    meta = read_metadata(p)
    t: list[int] = []
    x0: list[list[float]] = []
    for m in iter_messages(p, ["/leader/state"]):
        t.append(m.log_time_ns)
        x0.append([m.data["p_m"], m.data["v_mps"], m.data["a_mps2"]])
    if not t:
        raise LogError(f"{p}: no /leader/state messages")
    index = {tk: k for k, tk in enumerate(t)}
    k_n = len(t)
    vehicles = _vehicles(p)
    n = len(vehicles)
    x = np.full((k_n, n, 3), np.nan)
    e = np.full((k_n, n, 3), np.nan)
    gap = np.full((k_n, n), np.nan)
    eo = np.full((k_n, n, 3), np.nan)
    u = np.full((k_n, n), np.nan)
    hold = np.zeros((k_n, n), np.bool_)
    # The column comes from the topic: a message's own vehicle field may disagree with it.
    col = {f"/vehicle/{v}/{kind}": (c, kind) for c, v in enumerate(vehicles)
           for kind in ("state", "error", "input", "estimator")}  # fmt: skip
    for m in iter_messages(p, list(col)):
        k = index.get(m.log_time_ns)
        if k is None:
            continue
        c, kind = col[m.topic]
        d = m.data
        if kind == "state":
            x[k, c] = (d["p_m"], d["v_mps"], d["a_mps2"])
        elif kind == "error":
            e[k, c] = (d["e_p_m"], d["e_v_mps"], d["e_a_mps2"])
            gap[k, c] = d["gap_m"]
        elif kind == "input":
            u[k, c] = d["u_applied_mps2"]
            hold[k, c] = d["hold"]
        else:
            eo[k, c] = d["eo"]
    windows = [m.data for m in iter_messages(p, ["/dos/windows"])]
    return {
        "meta": meta["nvsc"],
        "t": np.asarray(t, np.float64) / NS,
        "x0": np.asarray(x0),
        "vehicles": vehicles,
        "x": x,
        "e": e,
        "gap": gap,
        "eo": eo,
        "u_applied": u,
        "hold": hold,
        "windows": windows,
    }


_STATE_TOPIC = re.compile(r"/vehicle/([0-9]+)/state")


def _vehicles(p: Path) -> list[int]:
    summ = read_summary(p)
    if summ is not None:
        topics = {c.topic for c in summ.channels.values()}
    else:
        topics = {m.topic for m in iter_messages(p)}
    return sorted({int(m.group(1)) for tp in topics if (m := _STATE_TOPIC.fullmatch(tp))})


def _dos_signal(t: NDArray[np.float64], windows: list[dict[str, Any]], vehicle: int,
                link: str, receiver: int = 0) -> NDArray[np.float64]:  # fmt: skip
    s = np.zeros_like(t)
    for w in windows:
        if (w["vehicle"], w["link"], w.get("receiver", 0)) == (vehicle, link, receiver):
            s[(t >= w["start_ns"] / NS) & (t < w["end_ns"] / NS)] = 1.0
    return s


def plot(runs: list[tuple[str, dict[str, Any]]], out_dir: str | Path) -> list[Path]:
    """Write the figures of one run, or several overlaid (solid, dashed, dotted)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nvsc.logtools import staged

    out = Path(out_dir)
    with staged(out) as tmp:  # a failed figure (a full disk) leaves none behind
        written = _plot(runs, tmp, plt)
    return [out / f.name for f in written]


def _plot(runs: list[tuple[str, dict[str, Any]]], out: Path, plt: Any) -> list[Path]:
    styles = ["-", "--", ":", "-."]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    written = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fp = out / f"{name}.png"
        try:
            fig.savefig(fp, dpi=110)  # an OSError: staged() names the directory
        finally:
            plt.close(fig)
        written.append(fp)

    # Fig. 5: DoS signal.
    links = sorted({(w["vehicle"], w["link"], w.get("receiver", 0))
                    for _, a in runs for w in a["windows"]})  # fmt: skip
    fig, ax = plt.subplots(max(1, len(links)), 1, figsize=(8, 1.6 + 1.2 * len(links)),
                           squeeze=False)  # fmt: skip
    for r, (label, a) in enumerate(runs):
        for row, (v, lk, rx) in enumerate(links):
            ax[row, 0].step(a["t"], _dos_signal(a["t"], a["windows"], v, lk, rx), where="post",
                            ls=styles[r % 4], label=label)  # fmt: skip
            ax[row, 0].set_ylabel("DoS leader" if v == 0 else
                                  f"DoS {lk} {v}" + (f" to {rx}" if rx else ""))  # fmt: skip
    if not links:
        ax[0, 0].text(0.5, 0.5, "no attack", ha="center", transform=ax[0, 0].transAxes)
    ax[-1, 0].set_xlabel("t (s)")
    if links:
        ax[0, 0].legend(loc="upper right", fontsize="small")
    save(fig, "dos")

    def per_vehicle(name: str, key: str, comp: int | None, ylabel: str, leader: bool = False,
                    shade_hold: bool = False, zero_line: bool = False) -> None:  # fmt: skip
        fig, ax = plt.subplots(figsize=(8, 4))
        for r, (label, a) in enumerate(runs):
            arr = a[key] if comp is None else a[key][:, :, comp]
            for c, v in enumerate(a["vehicles"]):
                ax.plot(a["t"], arr[:, c], ls=styles[r % 4], color=colours[c % len(colours)],
                        lw=1.0, label=f"{label} {v}" if len(runs) > 1 else f"vehicle {v}")  # fmt: skip
                if shade_hold and r == 0:
                    h = a["hold"][:, c]
                    ax.fill_between(a["t"], 0, 1, where=h, step="post", alpha=0.12,
                                    color=colours[c % len(colours)],
                                    transform=ax.get_xaxis_transform())  # fmt: skip
            if leader:
                ax.plot(a["t"], a["x0"][:, comp], ls="--", color="k", lw=1.0, label="leader")
        if zero_line:
            ax.axhline(0.0, color="r", lw=0.8, label="collision")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize="x-small", ncol=3)
        save(fig, name)

    # Fig. 6: observer errors (one panel per component).
    def three_panels(name: str, key: str, ylabels: tuple[str, ...], leader: bool) -> None:
        fig, ax = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
        for r, (label, a) in enumerate(runs):
            for comp, ylabel in enumerate(ylabels):
                for c, v in enumerate(a["vehicles"]):
                    ax[comp].plot(a["t"], a[key][:, c, comp], ls=styles[r % 4], lw=0.9,
                                  color=colours[c % len(colours)], label=f"{label} {v}")  # fmt: skip
                if leader:
                    ax[comp].plot(a["t"], a["x0"][:, comp], ls="--", color="k", lw=1.0,
                                  label="leader")  # fmt: skip
                ax[comp].set_ylabel(ylabel)
        ax[-1].set_xlabel("t (s)")
        ax[0].legend(fontsize="x-small", ncol=3)
        save(fig, name)

    three_panels("observer", "eo", ("X - Xhat [0] (m)", "X - Xhat [1] (m/s)",
                                    "X - Xhat [2] (m/s^2)"), leader=False)  # fmt: skip
    # Figs. 7-8: states with the leader dashed.
    three_panels("states", "x", ("position (m)", "velocity (m/s)", "acceleration (m/s^2)"),
                 leader=True)  # fmt: skip

    per_vehicle("spacing", "e", 0, "spacing error e_1i (m)")
    per_vehicle("gaps", "gap", None, "gap to predecessor (m)", zero_line=True)
    per_vehicle("input", "u_applied", None, "applied input (m/s^2); hold shaded",
                shade_hold=True)  # fmt: skip
    return written
