"""Resilience maps: where a platoon under DoS stops being safe (docs/resilience.md).

A map is a sweep over two axes of an attack, for each of its panels (by default the timeout
actions: hold, zero, the on-board fallback), over a few seeds. :func:`plot_map` draws, per action, the share of unsafe
runs (a collision, or a divergence that stopped the run first) and the smallest gap, with
the limits of the paper's guarantee drawn from the rows themselves: Lemma 1's bound on a
jam's length, and the cells where Assumptions 1 and 2 fail.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nvsc.campaigns.sweep import Sweep

ACTIONS = ("hold", "zero", "fallback")


@dataclass(frozen=True)
class Map:
    """A resilience map: ``x`` and ``y`` are label columns (``@...``) of its cases.

    ``panels`` is the scenario key each panel of the figure fixes and its values (the timeout
    actions by default); ``dos_limits``: draw the paper's limits on the DoS of
    ``dos.links.0`` (Lemma 1's bound, Assumptions 1 and 2) from the rows.
    """

    name: str
    title: str
    scenario: str
    x: tuple[str, str, tuple[float, ...]]  # label, axis title, values
    y: tuple[str, str, tuple[float, ...]]
    keys: Callable[[float, float], tuple[tuple[str, Any], ...]]
    seeds: tuple[int, ...]
    sets: tuple[str, ...] = ()
    panels: tuple[str, tuple[Any, ...]] = ("plant.timeout_action", ACTIONS)
    dos_limits: bool = True

    def sweep(self) -> Sweep:
        """The sweep of this map: every (x, y) cell x every panel x every seed."""
        cases = tuple(((self.x[0], x), (self.y[0], y), *self.keys(x, y))
                      for x in self.x[2] for y in self.y[2])  # fmt: skip
        return Sweep((self.scenario,), grid=(self.panels,), seeds=self.seeds, sets=self.sets,
                     cases=cases)  # fmt: skip

    def panel_title(self, value: Any) -> str:
        """How a panel is named in the figure."""
        return str(value) if self.panels[0] == "plant.timeout_action" else (
            f"{self.panels[0].split('.')[-1]} = {value}")  # fmt: skip


def _periodic(jam_s: float, duty: float) -> tuple[tuple[str, Any], ...]:
    # A fixed duty: every period starts with a jam of jam_s, period jam_s / duty.
    return (("dos.links.0.period_s", round(jam_s / duty, 9)), ("dos.links.0.duty_min", duty),
            ("dos.links.0.duty_max", duty))  # fmt: skip


def _state_delay(delay_ms: float, length_s: float) -> tuple[tuple[str, Any], ...]:
    # Vehicle 1's state pairs held delay_ms from 2 s on, for length_s.
    return (("faults.0.delay_s", round(delay_ms * 1e-3, 9)),
            ("faults.0.windows", [[2.0, round(2.0 + length_s, 9)]]))  # fmt: skip


def _onset(onset_s: float, jam_s: float) -> tuple[tuple[str, Any], ...]:
    start = 10.0 + onset_s  # emergency-braking-dos brakes at 10 s
    return (("dos.links.0.schedule", "windows"),
            ("dos.links.0.windows", [[round(start, 9), round(start + jam_s, 9)]]))  # fmt: skip


MAPS: dict[str, Map] = {
    m.name: m
    for m in (
        Map("jam-duty", "paper-dos: jam length x duty cycle (vehicle 1's command link)",
            "paper-dos", ("@jam_s", "jam length (s)", (0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0)),
            ("@duty", "duty cycle", (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)),
            _periodic, seeds=(0, 1, 2)),
        Map("onset-braking", "emergency-braking-dos: one jam, its onset against the leader's "
            "braking at 10 s", "emergency-braking-dos",
            ("@onset_s", "jam onset - braking onset (s)",
             (-3.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 3.0, 5.0)),
            ("@jam_s", "jam length (s)", (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)),
            _onset, seeds=(0,)),
        Map("state-delay", "paper-nodos: vehicle 1's state pairs held (delay x how long), "
            "late own samples predicted from or taken as fresh", "paper-nodos",
            ("@delay_ms", "delay of vehicle 1's state pairs (ms)",
             (5.0, 12.0, 20.0, 25.0, 32.0, 36.0, 40.0, 60.0)),
            ("@length_s", "how long (s)", (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 37.0)),
            _state_delay, seeds=(0,),
            sets=('faults=[{vehicle=1, link="state", mode="delay", delay_s=0.01, '
                  'schedule="windows", windows=[[2,3]]}]',),
            panels=("controller.stale_state_periods", (1, 4)), dos_limits=False),
    )
}  # fmt: skip


def unsafe(row: dict[str, Any]) -> bool:
    """A collision, or a divergence (the run stopped before it could collide)."""
    return bool(row.get("collided")) or bool(row.get("diverged"))


def min_gap(row: dict[str, Any]) -> float:
    """The smallest gap of any follower (m)."""
    return min(v for k, v in row.items() if k.startswith("min_gap_m.") and v is not None)


def cells(rows: list[dict[str, Any]], m: Map, action: Any) -> dict[str, Any]:
    """Per cell of ``m`` for the panel ``action`` (a value of ``m.panels``): the share of
    unsafe seeds, the smallest gap, and whether Assumptions 1 and 2 hold; the Lemma 1 bound
    (s)."""
    import numpy as np

    xs, ys = m.x[2], m.y[2]
    share = np.full((len(ys), len(xs)), np.nan)
    gap = np.full_like(share, np.nan)
    a1 = np.zeros_like(share, dtype=bool)
    a2 = np.zeros_like(share, dtype=bool)
    bound = None
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            sel = [r for r in rows if r.get(m.panels[0]) == action
                   and r.get(m.x[0]) == x and r.get(m.y[0]) == y and r.get("error") is None]  # fmt: skip
            if not sel:
                continue
            share[j, i] = sum(unsafe(r) for r in sel) / len(sel)
            gap[j, i] = min(min_gap(r) for r in sel)
            a1[j, i] = all(r.get("dos.0.assumption1_holds") for r in sel)
            a2[j, i] = all(r.get("dos.0.assumption2_holds") for r in sel)
            bound = sel[0].get("dos.0.lemma1_bound_s", bound)
    return {"unsafe": share, "gap": gap, "a1": a1, "a2": a2, "lemma1_bound_s": bound}


def plot_map(rows: list[dict[str, Any]], m: Map, out_dir: Path) -> list[Path]:
    """The map's figure (``NAME.png``) and its cells (``NAME.json``) in ``out_dir``."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from nvsc.logtools import staged

    xs, ys = m.x[2], m.y[2]
    panels = m.panels[1]
    fig, ax = plt.subplots(2, len(panels), figsize=(5.2 * len(panels), 8.4), squeeze=False)
    by = "actions" if m.panels[0] == "plant.timeout_action" else "panels"
    summary: dict[str, Any] = {"map": m.name, "title": m.title, "x": m.x[:2], "y": m.y[:2],
                               "x_values": list(xs), "y_values": list(ys), by: {}}  # fmt: skip
    if by == "panels":
        summary["panel_key"] = m.panels[0]
    for c, action in enumerate(panels):
        cl = cells(rows, m, action)
        for r, (key, cmap, label, lim) in enumerate(
            (("unsafe", "Reds", "share of unsafe runs", (0, 1)),
             ("gap", "viridis", "smallest gap (m)", (-5, 7)))):  # fmt: skip
            a = ax[r, c]
            im = a.imshow(np.clip(cl[key], *lim), origin="lower", cmap=cmap, vmin=lim[0],
                          vmax=lim[1], aspect="auto")  # fmt: skip
            for j in range(len(ys)):
                for i in range(len(xs)):
                    v = cl[key][j, i]
                    if np.isfinite(v):
                        a.text(i, j, f"{v:.2g}" if key == "unsafe" else f"{v:.1f}",
                               ha="center", va="center", fontsize=7)  # fmt: skip
            # Where Assumption 1 fails: hatched //; Assumption 2: dotted; Lemma 1's bound on a
            # jam: a dashed line.
            if m.dos_limits:
                for held, hatch in ((cl["a1"], "//"), (cl["a2"], "..")):
                    a.contourf(_edges(len(xs)), _edges(len(ys)), _cellwise(~held),
                               levels=[0.5, 1.5], hatches=[hatch], colors="none")  # fmt: skip
                _bound_line(a, m, cl["lemma1_bound_s"])
            a.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
            a.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
            a.set_xlabel(m.x[1])
            a.set_ylabel(m.y[1])
            a.set_title(f"{m.panel_title(action)}: {label}", fontsize=10)
            fig.colorbar(im, ax=a, shrink=0.8)
        got: dict[str, Any] = {"unsafe": _nan_list(cl["unsafe"]),
                               "min_gap_m": _nan_list(cl["gap"])}  # fmt: skip
        if m.dos_limits:
            got |= {"assumption1_holds": cl["a1"].tolist(),
                    "assumption2_holds": cl["a2"].tolist(),
                    "lemma1_bound_s": cl["lemma1_bound_s"]}  # fmt: skip
        summary[by][str(action)] = got
    limits = ("; //: Assumption 1 fails, dots: Assumption 2 fails; dashed: Lemma 1's bound on "
              "a jam") if m.dos_limits else ""  # fmt: skip
    fig.suptitle(f"{m.title}{limits}", fontsize=11)
    fig.tight_layout()
    out = Path(out_dir)
    with staged(out) as tmp:
        fig.savefig(tmp / f"{m.name}.png", dpi=100)
        (tmp / f"{m.name}.json").write_text(json.dumps(summary, indent=1) + "\n")
    plt.close(fig)
    return [out / f"{m.name}.png", out / f"{m.name}.json"]


def _bound_line(a: Any, m: Map, bound: float | None) -> None:
    """Lemma 1's largest jam (s) as a dashed line across the jam-length axis."""
    import numpy as np

    if bound is None:
        return
    for axis, (label, _, vals) in (("x", m.x), ("y", m.y)):
        if label != "@jam_s":
            continue
        pos = float(np.interp(bound, vals, np.arange(len(vals)), left=-0.5, right=len(vals) - 0.5))
        (a.axvline if axis == "x" else a.axhline)(pos, color="k", linestyle="--", linewidth=1.2)


def _edges(n: int) -> Any:
    """Cell edges of ``n`` cells centred on 0..n-1, doubled so contourf fills whole cells."""
    import numpy as np

    return np.repeat(np.arange(n + 1) - 0.5, 2)[1:-1]


def _cellwise(mask: Any) -> Any:
    """``mask`` (rows x cols) on the doubled edge grid of :func:`_edges`."""
    import numpy as np

    return np.repeat(np.repeat(mask.astype(float), 2, axis=0), 2, axis=1)


def _nan_list(a: Any) -> list[list[float | None]]:
    return [[None if v != v else round(float(v), 4) for v in row] for row in a]
