"""Resilience maps: the cells of a map's sweep, the figure and its numbers from the rows."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from click.testing import CliRunner

from nvsc.campaigns.maps import ACTIONS, MAPS, cells, plot_map
from nvsc.campaigns.sweep import write_rows
from nvsc_cli.main import cli
from scenarios import load_scenario


def test_jam_duty_cells_set_a_period_of_jam_over_duty() -> None:
    m = MAPS["jam-duty"]
    pts = m.sweep().points()
    assert len(pts) == len(m.x[2]) * len(m.y[2]) * len(ACTIONS) * len(m.seeds)
    for p in pts[:: len(pts) // 17]:
        v = dict(p.values)
        assert abs(v["dos.links.0.period_s"] * v["@duty"] - v["@jam_s"]) < 1e-9
        assert v["dos.links.0.duty_min"] == v["dos.links.0.duty_max"] == v["@duty"]
        assert "@jam_s" not in " ".join(p.sets())  # a label, not a scenario key
        load_scenario(p.scenario, p.sets(), p.seed, env={})  # every cell is a valid scenario


def test_onset_cells_are_one_window_around_the_braking() -> None:
    m = MAPS["onset-braking"]
    p = next(p for p in m.sweep().points() if dict(p.values)["@onset_s"] == -1.0)
    v = dict(p.values)
    assert v["dos.links.0.windows"] == [[9.0, 9.0 + v["@jam_s"]]]
    sc = load_scenario(p.scenario, p.sets(), p.seed, env={})
    assert sc.leader.brake_time_s == 10.0  # what the onset is measured from


def test_cells_count_collisions_and_divergences_as_unsafe(
    jam_duty_rows: list[dict[str, Any]],
) -> None:
    m = MAPS["jam-duty"]
    cl = cells(jam_duty_rows, m, "zero")
    i = m.x[2].index(1.0)
    assert cl["unsafe"][0, i] == 2 / 3  # seed 0 collided, seed 1 diverged, seed 2 safe
    assert cl["unsafe"][0, 0] == 0 and cl["gap"][0, 0] == 6.0 and cl["gap"][0, i] == -1.0
    assert cl["a1"][m.y[2].index(0.5), 0] and not cl["a1"][m.y[2].index(0.6), 0]
    assert cl["lemma1_bound_s"] == 0.239
    assert (cells(jam_duty_rows, m, "hold")["unsafe"] == 0).all()


def test_the_figure_and_its_numbers_from_a_parquet_file(
    tmp_path: Path, jam_duty_rows: list[dict[str, Any]]
) -> None:
    pq = tmp_path / "jam-duty.parquet"
    write_rows(pq, jam_duty_rows)
    r = CliRunner().invoke(cli, ["sweep", "plot", str(pq), "-o", str(tmp_path / "out"), "--json"])
    assert r.exit_code == 0, r.output
    files = json.loads(r.stdout)["files"]
    assert [Path(f).name for f in files] == ["jam-duty.png", "jam-duty.json"]
    assert Path(files[0]).stat().st_size > 30_000
    summary = json.loads(Path(files[1]).read_text())
    assert set(summary["actions"]) == set(ACTIONS)
    assert summary["actions"]["zero"]["unsafe"][0][MAPS["jam-duty"].x[2].index(2.0)] == 0.6667
    # The same from the library, and a file of no known map is one line.
    assert plot_map(jam_duty_rows, MAPS["jam-duty"], tmp_path / "lib")[0].exists()
    other = tmp_path / "x.parquet"
    write_rows(other, jam_duty_rows)
    r = CliRunner().invoke(cli, ["sweep", "plot", str(other), "-o", str(tmp_path / "o2")])
    assert r.exit_code == 2 and "which map?" in r.output
