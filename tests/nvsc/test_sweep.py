"""``nvsc sweep``: the points of a sweep, its rows, executors that agree, Ctrl-C and --resume."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from nvsc.campaigns.sweep import (
    Sweep,
    flatten_metrics,
    parse_grid,
    parse_random,
    parse_seeds,
    read_rows,
    run_sweep,
    same_rows,
    write_rows,
)
from nvsc.errors import ConfigError
from nvsc_cli.main import cli

#: Seeds of paper-dos-zim whose 40 s run collides (measured; the same whatever BLAS kernels
#: the CPU gets, since the ARE is solved without BLAS): 6 of 10, where issue 12 asks for at
#: least 8. The other four diverge first (an acceleration beyond 100 m/s^2) and stop there:
#: every zero-input run is unsafe, 6 of them by a collision. Which way a seed ends is not
#: robust: P of the ARE moved by a few ulps (scipy's solver on another CPU's OpenBLAS
#: kernels) turned seed 6 into a collision and seed 9 into a divergence (docs/sweep.md).
ZIM_COLLIDING_SEEDS = {0, 2, 4, 5, 7, 8}


def invoke(*args: str) -> Any:
    return CliRunner().invoke(cli, list(args), env={"NVSC_SEED": None})


def test_points_cross_scenarios_grid_samples_and_seeds() -> None:
    sw = Sweep(("paper-dos", "paper-dos-zim"), grid=(("controller.psi", (10.0, 20.0)),),
               random=(("dos.links.0.duty_max", 0.2, 0.6),), samples=3, seeds=(0, 1))  # fmt: skip
    pts = sw.points()
    assert len(pts) == 2 * 2 * 3 * 2
    assert [p.index for p in pts] == list(range(len(pts)))
    assert {p.key() for p in pts} == {p.key() for p in sw.points()}  # reproducible
    duty = sorted({dict(p.values)["dos.links.0.duty_max"] for p in pts})
    assert len(duty) == 3 and all(0.2 <= d <= 0.6 for d in duty)
    # A Latin hypercube: one sample in each third of the range.
    assert sorted(int((d - 0.2) / (0.4 / 3)) for d in duty) == [0, 1, 2]
    assert pts[0].sets()[0] == "controller.psi=10.0"


@pytest.mark.parametrize(
    ("text", "want"),
    [("0-9", tuple(range(10))), ("3", (3,)), ("1,4,7", (1, 4, 7)), ("0-2,10", (0, 1, 2, 10))],
)
def test_seeds(text: str, want: tuple[int, ...]) -> None:
    assert parse_seeds(text) == want


@pytest.mark.parametrize("text", ["", "a", "3-1", "1,,2", "1-2-3", "1,1", "-1"])
def test_bad_seeds(text: str) -> None:
    with pytest.raises(ConfigError, match="--seeds"):
        parse_seeds(text)


@given(st.lists(st.integers(0, 10**6), min_size=1, max_size=8, unique=True))
def test_seed_lists_round_trip(seeds: list[int]) -> None:
    assert parse_seeds(",".join(map(str, seeds))) == tuple(seeds)


def test_grid_and_random_values() -> None:
    assert parse_grid(["a.b=1,2.5,true", 'c="x,y","z"', "d=[1,2],[3]"]) == (
        ("a.b", (1, 2.5, True)), ("c", ("x,y", "z")), ("d", ([1, 2], [3])))  # fmt: skip
    assert parse_random(["k=1:2.5"]) == (("k", 1.0, 2.5),)
    for bad in ("k=2:1", "k=1", "k=a:b", "=1:2", "k=nan:1"):
        with pytest.raises(ConfigError, match="--random"):
            parse_random([bad])
    with pytest.raises(ConfigError, match="given twice"):
        parse_grid(["a=1", "a=2"])


def test_metrics_flatten_to_columns() -> None:
    m = {"collided": True, "collisions": [{"t": 3.0, "i": 1, "j": 2}, {"t": 2.0, "i": 2, "j": 3}],
         "diverged": None, "min_gap_m": {"1": 1.5}, "dos": [{"vehicle": 1, "n": 2}],
         "evaluation_window_s": [10.0, 40.0], "wall_s": 1.0, "real_time_factor": 40.0}  # fmt: skip
    assert flatten_metrics(m) == {
        "collided": True, "collisions": 2, "first_collision_t_s": 2.0, "diverged": False,
        "diverged_t_s": None, "diverged_reason": None, "min_gap_m.1": 1.5, "dos.0.vehicle": 1, "dos.0.n": 2,
        "window_start_s": 10.0, "window_end_s": 40.0,
    }  # fmt: skip


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    out = tmp_path_factory.mktemp("sweep") / "r.parquet"
    r = invoke("sweep", "paper-dos", "paper-dos-zim", "--seeds", "0-9", "-o", str(out), "--json")
    assert r.exit_code == 0, r.output
    body = json.loads(r.stdout)
    assert body["rows"] == body["ran"] == 20 and body["failed"] == 0
    return out, read_rows(out)


def test_the_papers_platoon_never_collides_and_zero_input_mostly_does(
    local_rows: tuple[Path, list[dict[str, Any]]],
) -> None:
    _, rows = local_rows
    assert len(rows) == 20
    assert [(r["scenario"], r["seed"]) for r in rows] == [
        (s, k) for s in ("paper-dos", "paper-dos-zim") for k in range(10)]  # fmt: skip
    dos = [r for r in rows if r["scenario"] == "paper-dos"]
    zim = [r for r in rows if r["scenario"] == "paper-dos-zim"]
    assert not any(r["collided"] for r in dos)
    assert min(r["min_gap_m.1"] for r in dos) > 6.0  # of the 7 m standstill gap
    assert {r["seed"] for r in zim if r["collided"]} == ZIM_COLLIDING_SEEDS
    # Every row names its resolved scenario: a seed is part of it.
    assert len({r["scenario_hash"] for r in rows}) == 20
    assert all(r["error"] is None for r in rows)
    assert not any(r["diverged"] for r in dos) and all(r["diverged"] for r in zim)
    for r in zim:  # a run stops where it diverges: at or before its collision
        assert r["first_collision_t_s"] is None or r["first_collision_t_s"] <= r["diverged_t_s"]
    assert {"min_gap_m.5", "chattering_index.3", "dos.0.lemma1_violations"} <= set(rows[0])


def test_zero_input_runs_not_stopped_at_the_physical_bounds_all_collide(
    local_rows: tuple[Path, list[dict[str, Any]]],
) -> None:
    """The zero-input rows that diverge first (an acceleration beyond 100 m/s^2 ends the
    run) collide if the run goes on: the issue's "at least 8 of 10 collide" holds for runs
    that are not stopped at the bounds, and the colliding rows collide at the same time."""
    from nvsc.metrics import result_metrics
    from nvsc.setup import build_setup
    from nvsc.sim import simulate
    from scenarios import load_scenario

    default = {r["seed"]: r for r in local_rows[1] if r["scenario"] == "paper-dos-zim"}
    unbounded = ("metrics.diverged_accel_mps2=1e9", "metrics.diverged_input_mps2=1e9")
    for seed in range(10):
        m = result_metrics(simulate(build_setup(load_scenario("paper-dos-zim", unbounded, seed,
                                                              env={})), internals=False))  # fmt: skip
        assert m["collided"], seed
        t = min(c["t"] for c in m["collisions"])
        if seed in ZIM_COLLIDING_SEEDS:
            assert t == default[seed]["first_collision_t_s"], seed
        else:  # after the moment the default bounds stopped it
            assert default[seed]["first_collision_t_s"] is None
            assert t > default[seed]["diverged_t_s"], seed


def test_dask_gives_the_same_rows(local_rows: tuple[Path, list[dict[str, Any]]],
                                  tmp_path: Path) -> None:  # fmt: skip
    out = tmp_path / "d.parquet"
    r = invoke("sweep", "paper-dos", "paper-dos-zim", "--seeds", "0-9", "-o", str(out),
               "--executor", "dask", "--jobs", "2", "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["workers"] == 2
    assert same_rows(read_rows(out), local_rows[1])


def _loopback_only_namespace() -> str | None:
    """Why a network namespace with only loopback cannot be made here (``None``: it can)."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip (util-linux, iproute2) is missing"
    r = subprocess.run(["unshare", "-n", "ip", "link", "set", "lo", "up"], capture_output=True,
                       text=True, check=False)  # fmt: skip
    return None if r.returncode == 0 else f"cannot make a network namespace: {r.stderr.strip()}"


@pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                    reason="ray is not installed (an optional extra: pip install 'nvsc[ray]')")  # fmt: skip
def test_ray_gives_the_same_rows_in_a_namespace_with_only_loopback(
    local_rows: tuple[Path, list[dict[str, Any]]], tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    """A local Ray cluster listens on every interface it has (docs/sweep.md), so the sweep
    runs where loopback is the only one: nothing it opens can be reached from, or reach,
    anywhere else."""
    why = _loopback_only_namespace()
    if why is not None:
        pytest.skip(why)
    out = tmp_path / "r.parquet"
    home = tmp_path / "home"  # Ray keeps a token in ~/.ray
    home.mkdir()
    # Ray's sockets live under TMPDIR, and a socket's path has at most 107 bytes.
    short = Path(tempfile.mkdtemp(prefix="nvray", dir="/tmp"))
    request.addfinalizer(lambda: shutil.rmtree(short, ignore_errors=True))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NVSC_", "RAY_"))}
    env.update(HOME=str(home), OPENBLAS_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0",
               TMPDIR=str(short))  # fmt: skip
    nvsc = str(Path(sys.executable).with_name("nvsc"))
    script = ('ip link set lo up && ip -o link show && exec "$0" sweep paper-dos paper-dos-zim '
              '--seeds 0-9 -o "$1" --executor ray --jobs 2 --json')  # fmt: skip
    r = subprocess.run(["unshare", "-n", "sh", "-c", script, nvsc, str(out)], env=env,
                       capture_output=True, text=True, check=False, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    links, _, body = r.stdout.partition("{")
    assert [ln.split(":")[1].strip() for ln in links.strip().splitlines()] == ["lo"]
    assert json.loads("{" + body)["workers"] == 2
    assert same_rows(read_rows(out), local_rows[1])


def test_an_executor_that_is_not_installed_is_one_line(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # as if it were not installed
    r = invoke("sweep", "paper-dos", "--seeds", "0", "-o", str(tmp_path / "r.parquet"),
               "--executor", "dask")  # fmt: skip
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [
        "nvsc: error: --executor: dask needs dask.distributed: pip install 'nvsc[dask]'"]  # fmt: skip


@pytest.mark.parametrize(
    ("address", "why"),
    [("notanaddress", "missing port"), ("tcp://127.0.0.1:abc", "invalid literal"),
     ("foo://127.0.0.1:8786", "unknown address scheme")],
)  # fmt: skip
def test_a_malformed_dask_address_is_one_line(tmp_path: Path, address: str, why: str) -> None:
    r = invoke("sweep", "paper-dos", "--seeds", "0", "-o", str(tmp_path / "r.parquet"),
               "--executor", "dask", "--address", address)  # fmt: skip
    assert r.exit_code == 2, r.output
    (line,) = r.output.strip().splitlines()
    assert line.startswith(f"nvsc: error: --address: {address}: not a dask address: ")
    assert why in line and not (tmp_path / "r.parquet").exists()


def test_ray_not_installed_is_one_line(tmp_path: Path, monkeypatch) -> None:
    for mod in ("ray", "ray.util"):
        monkeypatch.setitem(sys.modules, mod, None)  # import fails as if not installed
    r = invoke("sweep", "paper-dos", "--seeds", "0", "-o", str(tmp_path / "r.parquet"),
               "--executor", "ray")  # fmt: skip
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [
        "nvsc: error: --executor: ray is not installed: pip install 'nvsc[ray]'"]  # fmt: skip


def test_the_executor_choices_are_the_registry() -> None:
    from nvsc.campaigns.sweep import EXECUTORS

    r = invoke("sweep", "paper-dos", "-o", "x.parquet", "--executor", "nope")
    assert r.exit_code == 2
    assert all(f"'{name}'" in r.output for name in EXECUTORS)


def test_ctrl_c_keeps_the_finished_rows_and_resume_runs_only_the_rest(tmp_path: Path) -> None:
    sw = Sweep(("paper-dos-zim",), seeds=tuple(range(6)),
               sets=("scenario.duration_s=4", "metrics.window_s=[2,4]"))  # fmt: skip
    out = tmp_path / "r.parquet"
    saved: list[int] = []

    def save(rows: list[dict[str, Any]]) -> None:
        write_rows(out, rows)
        saved.append(len(rows))

    def interrupt_after_two(done: int, total: int | None) -> None:
        if done == 2:
            raise KeyboardInterrupt

    first = run_sweep(sw, jobs=1, save=save, progress=interrupt_after_two)
    assert first.interrupted and first.ran == 2 and saved[-1] == 2
    assert first.workers == 1  # known at the start, not only from a runner that returned
    kept = read_rows(out)
    assert [r["seed"] for r in kept] == [0, 1]
    second = run_sweep(sw, jobs=2, previous=kept, save=save)
    assert not second.interrupted and second.skipped == 2 and second.ran == 4
    whole = run_sweep(sw, jobs=2)
    assert same_rows(read_rows(out), whole.rows)  # nothing lost, nothing run twice
    assert len(read_rows(out)) == 6


def test_a_sweep_file_and_bad_sweeps(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nscenarios = ["paper-dos"]\nseeds = [0, 1]\n'
                 'grid = {"controller.psi" = [10.0, 20.0]}\n'
                 'sets = ["scenario.duration_s=1", "metrics.window_s=[]"]\n')  # fmt: skip
    out = tmp_path / "r.parquet"
    r = invoke("sweep", str(f), "-o", str(out), "--jobs", "1")
    assert r.exit_code == 0, r.output
    rows = read_rows(out)
    assert [(r["seed"], r["controller.psi"]) for r in rows] == [(0, 10.0), (1, 10.0),
                                                                (0, 20.0), (1, 20.0)]  # fmt: skip
    bad = tmp_path / "b.toml"
    bad.write_text('[sweep]\nscenarios = ["paper-dos"]\ngird = {}\n')
    r = invoke("sweep", str(bad), "-o", str(out))
    assert r.exit_code == 2 and "sweep.gird: unknown key" in r.output
    # A bad key is refused before anything runs.
    r = invoke(
        "sweep", "paper-dos", "--grid", "controller.nope=1,2", "-o", str(tmp_path / "x.parquet")
    )
    assert (
        r.exit_code == 2 and "controller.nope" in r.output and not (tmp_path / "x.parquet").exists()
    )
    r = invoke("sweep", "paper-dos", "--random", "controller.psi=1:2", "-o", str(out))
    assert r.exit_code == 2 and "--random needs --samples" in r.output
