"""``nvsc sweep``: many simulations, one row each, on every core or a Dask cluster.

A :class:`Sweep` expands to :class:`Point` runs: every scenario x every grid combination x
every random sample x every seed. A run is :func:`run_point` in a warm worker process (the
compiled code loaded once per worker, not per run); its row is the point (``scenario``,
``seed``, each varied key), the metrics flattened (``min_gap_m.1``, ``collided``,
``diverged``, ``chattering_index.3``, ...), the resolved scenario's hash and the run's wall
time. Rows do not depend on the executor: ``local`` and ``dask`` give identical rows
(timing columns aside).
"""

from __future__ import annotations

import hashlib
import itertools
import math
import re
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nvsc.errors import ConfigError, NvscError

#: Columns that depend on the machine, not on the run (left out of comparisons).
TIMING_COLUMNS = ("wall_s", "worker")


def toml_value(v: Any) -> str:
    """``v`` as the TOML value of a ``--set``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(v)


@dataclass(frozen=True)
class Point:
    """One run of a sweep: a scenario, a seed, the values of the varied keys."""

    index: int
    scenario: str
    seed: int
    values: tuple[tuple[str, Any], ...]

    def sets(self) -> list[str]:
        """The ``--set`` overrides of the varied keys (a key ``@name`` is a label of the
        point, a column of its row only)."""
        return [f"{k}={toml_value(v)}" for k, v in self.values if not k.startswith("@")]

    def key(self) -> tuple[Any, ...]:
        """What makes a row this point's (``--resume`` skips points whose key is there)."""
        return (self.scenario, self.seed, *(_hashable(v) for _, v in self.values))


@dataclass(frozen=True)
class Sweep:
    """What to run.

    Parameters
    ----------
    scenarios
        Built-in names or scenario files.
    grid
        ``(key, values)``: every combination is run.
    random
        ``(key, lo, hi)``: ``samples`` points of a Latin hypercube over these ranges
        (scipy's ``qmc.LatinHypercube``, seeded by ``sample_seed``), crossed with the grid.
    samples
        Number of random points (with ``random`` only).
    seeds
        Scenario seeds to run each point with.
    sets
        Overrides applied to every run (``KEY=VALUE``).
    cases
        Explicit points, each ``((key, value), ...)``, crossed with the rest: keys varied
        together (a map's axes and the keys they set); a key ``@name`` only labels the row.
    env
        The caller's ``NVSC_*`` variables ``(name, value)``: every run reads them as a
        scenario loaded in the caller's process would (below ``sets``), on any worker.
    """

    scenarios: tuple[str, ...]
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    random: tuple[tuple[str, float, float], ...] = ()
    samples: int = 0
    seeds: tuple[int, ...] = (0,)
    sets: tuple[str, ...] = ()
    sample_seed: int = 0
    cases: tuple[tuple[tuple[str, Any], ...], ...] = ()
    env: tuple[tuple[str, str], ...] = ()

    def run_sets(self) -> tuple[str, ...]:
        """The overrides every run applies: the ``NVSC_*`` ones, then ``sets``."""
        from scenarios.loader import env_sets

        return (*env_sets(dict(self.env)), *self.sets)

    def varied(self) -> list[str]:
        """The varied keys, in column order."""
        case_keys = list(dict.fromkeys(k for c in self.cases for k, _ in c))
        return case_keys + [k for k, _ in self.grid] + [k for k, _, _ in self.random]

    def points(self) -> list[Point]:
        """Every run, in a fixed order (the ``run`` column)."""
        combos = list(itertools.product(*(vals for _, vals in self.grid))) or [()]
        draws: list[tuple[float, ...]] = [()]
        if self.random:
            from scipy.stats import qmc

            lhs = qmc.LatinHypercube(d=len(self.random), seed=self.sample_seed)
            unit = lhs.random(self.samples)
            lo = [r[1] for r in self.random]
            hi = [r[2] for r in self.random]
            draws = [tuple(float(x) for x in row) for row in qmc.scale(unit, lo, hi)]
        keys = [k for k, _ in self.grid] + [k for k, _, _ in self.random]
        cases = self.cases or ((),)
        out = []
        for scenario, case, combo, draw, seed in itertools.product(
            self.scenarios, cases, combos, draws, self.seeds
        ):
            values = (*case, *zip(keys, (*combo, *draw), strict=True))
            out.append(Point(len(out), scenario, seed, tuple(values)))
        return out


#: The largest seed (``scenario.seed``'s bound).
MAX_SEED = 2**63 - 1

#: The most seeds a sweep takes (a range a digit too long would fill the memory first).
MAX_SEEDS = 1_000_000


def parse_seeds(text: str) -> tuple[int, ...]:
    """``0-9``, ``3``, ``1,4,7`` or ``0-4,10`` as seeds."""
    out: list[int] = []
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise ConfigError("--seeds", "", f"expected A-B, N or a comma list, got {text!r}")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b > MAX_SEED:
            raise ConfigError("--seeds", "", f"{b} is beyond the largest seed ({MAX_SEED})")
        if len(out) + b - a + 1 > MAX_SEEDS:
            raise ConfigError("--seeds", "", f"{text!r}: more than {MAX_SEEDS:,} seeds")
        out += range(a, b + 1)
    if len(set(out)) != len(out):
        raise ConfigError("--seeds", "", f"a seed twice in {text!r}")
    return tuple(out)


def parse_grid(items: Iterable[str]) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """``KEY=V1,V2,...`` (TOML values; an array value in brackets stays one value)."""
    from scenarios.loader import parse_value

    out = []
    for item in items:
        key, eq, raw = item.partition("=")
        if not eq or not key.strip() or not raw.strip():
            raise ConfigError("--grid", item, "expected KEY=V1,V2,...")
        vals = tuple(parse_value(v.strip(), "--grid", key.strip()) for v in _split_top(raw))
        seen = [(isinstance(v, bool), _hashable(v)) for v in vals]  # (true is not 1)
        twice = next((raw_v for raw_v, h in zip(_split_top(raw), seen, strict=True)
                      if seen.count(h) > 1), None)  # fmt: skip
        if twice is not None:  # every run of it would be made twice
            raise ConfigError("--grid", key.strip(), f"the value {twice.strip()} twice")
        out.append((key.strip(), vals))
    _distinct([k for k, _ in out], "--grid")
    return tuple(out)


def parse_random(items: Iterable[str]) -> tuple[tuple[str, float, float], ...]:
    """``KEY=LO:HI`` (numbers, LO < HI)."""
    out = []
    for item in items:
        key, eq, raw = item.partition("=")
        lo, colon, hi = raw.partition(":")
        try:
            a, b = float(lo), float(hi)
        except ValueError:
            a = b = math.nan
        if not eq or not colon or not key.strip() or not (math.isfinite(a) and math.isfinite(b)
                                                          and a < b):  # fmt: skip
            raise ConfigError("--random", item, "expected KEY=LO:HI with LO < HI")
        out.append((key.strip(), a, b))
    _distinct([k for k, _, _ in out], "--random")
    return tuple(out)


def check_varied(sweep: Sweep) -> None:
    """What a sweep may not vary or set: a key both in the grid and drawn at random (the
    draw would replace the grid's values), and the seed (a run's seed is its point's:
    ``--seeds``)."""
    grid = {k for k, _ in sweep.grid}
    both = next((k for k, _, _ in sweep.random if k in grid), None)
    if both is not None:
        raise ConfigError("--random", both, "also in --grid: vary a key one way")
    env = {n: ["scenario.seed"] for n, _ in sweep.env if n in ("NVSC_SEED", "NVSC_SCENARIO__SEED")}
    for opt, keys in (("--grid", grid), ("--random", [k for k, _, _ in sweep.random]),
                      ("--set", [s.partition("=")[0].strip() for s in sweep.sets]),
                      *env.items()):  # fmt: skip
        if "scenario.seed" in keys:
            raise ConfigError(opt, "scenario.seed", "a sweep's seeds are --seeds (each run's "
                              "seed is its row's)")  # fmt: skip
    if not sweep.scenarios:
        raise ConfigError("scenarios", "", "no scenario to sweep")
    twice = next((sc for sc in sweep.scenarios if sweep.scenarios.count(sc) > 1), None)
    if twice is not None:
        raise ConfigError("SCENARIO", twice, "given twice (each of its runs would be made twice)")


def _distinct(keys: list[str], opt: str) -> None:
    dup = next((k for k in keys if keys.count(k) > 1), None)
    if dup is not None:
        raise ConfigError(opt, dup, "given twice")


def _split_top(raw: str) -> list[str]:
    """``raw`` split at commas outside brackets and quotes."""
    parts, depth, quote, cur = [], 0, "", ""
    for ch in raw:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        cur += ch
    return [*parts, cur]


def check_points(sweep: Sweep, points: list[Point]) -> dict[str, Any]:
    """Load every point's scenario before anything runs: a bad key or value is one line now,
    not a failed row an hour in. Returns each swept scenario's first point's scenario."""
    from scenarios import load_scenario

    first: dict[str, Any] = {}
    src = {k: "--grid" for k, _ in sweep.grid} | {k: "--random" for k, _, _ in sweep.random}
    seen: set[tuple[str, ...]] = set()
    for p in points:
        key = (p.scenario, *p.sets())
        if key in seen:
            continue
        seen.add(key)
        # Each varied value blamed on the option it came from, in an error.
        labelled = [(src.get(item.partition("=")[0], "a case of the sweep"), item)
                    for item in p.sets()]  # fmt: skip
        sc = load_scenario(p.scenario, sweep.sets, p.seed, env=dict(sweep.env),
                           labelled=labelled)  # fmt: skip
        first.setdefault(p.scenario, sc)
    return first


def flatten_metrics(m: dict[str, Any]) -> dict[str, Any]:
    """The metrics as flat columns: ``min_gap_m.1``, ``dos.0.attacked_fraction``, ...;
    ``diverged`` a boolean (``diverged_reason`` says why), ``collisions`` a count (with the
    first one's time), timing left out."""
    out: dict[str, Any] = {}
    for k, v in m.items():
        if k in ("wall_s", "real_time_factor", "sim_s"):
            continue
        if k == "diverged":
            out["diverged"] = v is not None
            out["diverged_t_s"] = None if v is None else v.get("t_s")
            out["diverged_reason"] = None if v is None else str(v.get("reason"))
        elif k == "collisions":
            out["collisions"] = len(v)
            out["first_collision_t_s"] = min((c["t"] for c in v), default=None)
        elif k == "evaluation_window_s":
            out["window_start_s"], out["window_end_s"] = (v or [None, None])[:2]
        else:
            _flat(out, k, v)
    return out


def _flat(out: dict[str, Any], key: str, v: Any) -> None:
    if isinstance(v, dict):
        for k, x in v.items():
            _flat(out, f"{key}.{k}", x)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _flat(out, f"{key}.{i}", x)
    else:
        out[key] = v


def run_point(point: Point, sets: tuple[str, ...]) -> dict[str, Any]:
    """One run's row (in a worker process). A run that fails is a row with ``error``."""
    import os

    from nvsc.metrics import result_metrics
    from nvsc.setup import build_setup
    from nvsc.sim import simulate
    from scenarios import load_scenario

    t0 = time.perf_counter()
    row: dict[str, Any] = {"run": point.index, "scenario": point.scenario, "seed": point.seed,
                           **dict(point.values)}  # fmt: skip
    try:
        sc = load_scenario(point.scenario, [*sets, *point.sets()], point.seed, env={})
        row["scenario_hash"] = scenario_hash(sc)
        m = flatten_metrics(result_metrics(simulate(build_setup(sc), histories=False)))
        # The point's columns stay its own: the metrics' "scenario" is the scenario's name
        # (a file's differs from its path, which --resume matches rows by).
        m["scenario_name"] = m.pop("scenario", None)
        row.update({k: v for k, v in m.items() if k not in row})
        row["error"] = None
    except NvscError as exc:
        row["error"] = str(exc)
    row["wall_s"] = round(time.perf_counter() - t0, 4)
    row["worker"] = os.getpid()
    return row


def warm_up() -> None:
    """Load and compile what a run needs, once per worker (a 0.1 s run)."""
    from nvsc.metrics import result_metrics
    from nvsc.setup import build_setup
    from nvsc.sim import simulate
    from scenarios import load_scenario

    sc = load_scenario("paper-dos", ["scenario.duration_s=0.1", "metrics.window_s=[]"], env={})
    result_metrics(simulate(build_setup(sc), internals=False))


@dataclass
class Outcome:
    """What :func:`run_sweep` did: the rows (previous ones of ``--resume`` included, in
    ``run`` order), how many it ran and skipped, whether it was interrupted."""

    rows: list[dict[str, Any]]
    ran: int = 0
    skipped: int = 0
    failed: int = 0
    interrupted: bool = False
    wall_s: float = 0.0
    executor: str = "local"
    workers: int = 0
    per_run_s: list[float] = field(default_factory=list)


def run_sweep(
    sweep: Sweep,
    executor: str = "local",
    jobs: int | None = None,
    address: str | None = None,
    previous: list[dict[str, Any]] | None = None,
    save: Callable[[list[dict[str, Any]]], None] | None = None,
    progress: Callable[[int, int | None], None] | None = None,
    save_every_s: float = 5.0,
    checked: Callable[[dict[str, Any]], None] | None = None,
) -> Outcome:
    """Run every point of ``sweep`` not already in ``previous`` (``--resume``).

    ``save(rows)`` is called with all rows so far at most every ``save_every_s`` and at the
    end, also after Ctrl-C (which ends the sweep with ``interrupted``): finished rows are
    never lost. ``progress(done, total)`` counts the runs; ``checked(scenarios)`` gets each
    swept scenario's first point's scenario once every point loaded, before any run.
    """
    runner = EXECUTORS.get(executor)
    if runner is None:
        raise ConfigError("--executor", "", f"unknown {executor!r}; known: {', '.join(EXECUTORS)}")
    check_varied(sweep)
    points = sweep.points()
    first = check_points(sweep, points)
    if checked is not None:
        checked(first)
    rows = {r["run"]: r for r in _resumable(previous or [], sweep, points)}
    have = {_row_key(r, sweep) for r in rows.values()}
    todo = [p for p in points if _point_key(p, sweep) not in have]
    out = Outcome([], skipped=len(points) - len(todo), executor=executor)
    t0 = time.monotonic()
    last_save = t0
    ran = 0
    if progress is not None:
        progress(0, len(todo))

    def done(row: dict[str, Any]) -> None:
        nonlocal ran, last_save
        rows[row["run"]] = row
        ran += 1
        out.failed += row.get("error") is not None
        out.per_run_s.append(row["wall_s"])
        if progress is not None:
            progress(ran, len(todo))
        if save is not None and time.monotonic() - last_save >= save_every_s:
            save(_ordered(rows))
            last_save = time.monotonic()

    def started(n: int) -> None:  # known before the first row (an interrupted sweep says it)
        out.workers = n

    try:
        if todo:
            runner(todo, sweep.run_sets(), jobs, address, done, started)
    except KeyboardInterrupt:
        out.interrupted = True
    finally:
        out.rows = _ordered(rows)
        out.ran = ran
        out.wall_s = time.monotonic() - t0
        if save is not None and (out.rows or previous):  # no empty file for a failed start
            save(out.rows)
    return out


def _resumable(previous: list[dict[str, Any]], sweep: Sweep,
               points: list[Point]) -> list[dict[str, Any]]:  # fmt: skip
    """The rows ``--resume`` keeps: every one must be a row of one of this sweep's points
    (rows of another sweep would be dropped from the file it rewrites)."""
    need = ("run", "scenario", "seed", *sweep.varied())
    missing = next((c for c in need if previous and c not in previous[0]), None)
    if missing is not None:
        raise ConfigError("--resume", "", f"the file's rows are not this sweep's (no column "
                          f"{missing!r}): name another --output")  # fmt: skip
    want = {_point_key(p, sweep): p.index for p in points}
    foreign = [r for r in previous if _row_key(r, sweep) not in want]
    if foreign:
        raise ConfigError("--resume", "", f"{len(foreign)} of the file's {len(previous)} rows "
                          "are not points of this sweep (another sweep's rows; resuming "
                          "would drop them): name another --output")  # fmt: skip
    _check_same_runs(previous, sweep, {_point_key(p, sweep): p for p in points})
    # A sweep grown since (more seeds, values) numbers its points anew: a kept row takes
    # its point's number, so no new row lands on it.
    return [{**r, "run": want[_row_key(r, sweep)]} for r in previous]


def scenario_hash(sc: Any) -> str:
    """A row's ``scenario_hash``: of the resolved scenario's TOML."""
    from scenarios import dump_toml

    return hashlib.sha256(dump_toml(sc).encode()).hexdigest()[:16]


def _check_same_runs(previous: list[dict[str, Any]], sweep: Sweep,
                     points: dict[tuple[Any, ...], Point]) -> None:  # fmt: skip
    """A kept row must be what its point runs now: a point's key holds only the varied
    values, so another ``--set``, ``NVSC_*`` variable or scenario file would mix runs of two
    sweeps in one file. Checked on one row per scenario and varied values (the seed only
    changes ``scenario.seed``), by the resolved scenario's hash."""
    from scenarios import load_scenario

    seen: set[tuple[Any, ...]] = set()
    for r in previous:
        key = _row_key(r, sweep)
        if key[:1] + key[2:] in seen or not r.get("scenario_hash"):
            continue
        seen.add(key[:1] + key[2:])
        p = points[key]
        sc = load_scenario(p.scenario, [*sweep.sets, *p.sets()], p.seed, env=dict(sweep.env))
        if scenario_hash(sc) != r["scenario_hash"]:
            raise ConfigError("--resume", "", f"row {r.get('run')} ({p.scenario}, seed "
                              f"{p.seed}) ran another scenario than this sweep's point (its "
                              "scenario_hash differs: another --set, NVSC_* variable or "
                              "scenario file): name another --output")  # fmt: skip


def _hashable(v: Any) -> Any:
    """A value as a set member: arrays (attack windows) as their JSON."""
    import json

    return json.dumps(v, sort_keys=True) if isinstance(v, list | dict) else v


def _row_key(row: dict[str, Any], sweep: Sweep) -> tuple[Any, ...]:
    return (row.get("scenario"), row.get("seed"),
            *(_hashable(row.get(k)) for k in sweep.varied()))  # fmt: skip


def _point_key(p: Point, sweep: Sweep) -> tuple[Any, ...]:
    vals = dict(p.values)
    return (p.scenario, p.seed, *(_hashable(vals.get(k)) for k in sweep.varied()))


def _ordered(rows: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:
    return [rows[k] for k in sorted(rows)]


def _local(todo: list[Point], sets: tuple[str, ...], jobs: int | None, address: str | None,
           done: Callable[[dict[str, Any]], None], started: Callable[[int], None]) -> None:  # fmt: skip
    import multiprocessing as mp
    import os

    if address is not None:
        raise ConfigError("--address", "", "the local executor takes no address")
    n = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
    started(n)
    # spawn: a fork of this process would copy its threads' locks (the progress bar's).
    with ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"), initializer=_worker_init) as ex:
        pending: set[Future[dict[str, Any]]] = set()
        queue: Iterator[Point] = iter(todo)
        try:
            for p in itertools.islice(queue, 2 * n):  # a bounded queue: Ctrl-C stops soon
                pending.add(ex.submit(run_point, p, sets))
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    done(f.result())
                    nxt = next(queue, None)
                    if nxt is not None:
                        pending.add(ex.submit(run_point, nxt, sets))
        except KeyboardInterrupt:
            for f in pending:
                f.cancel()
            ex.shutdown(wait=False, cancel_futures=True)
            raise


def _worker_init() -> None:
    import os
    import signal

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    warm_up()


def _dask(todo: list[Point], sets: tuple[str, ...], jobs: int | None, address: str | None,
          done: Callable[[dict[str, Any]], None], started: Callable[[int], None]) -> None:  # fmt: skip
    import os

    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise ConfigError("--executor", "", "dask needs dask.distributed: pip install "
                          "'nvsc[dask]'") from exc  # fmt: skip
    cluster = None
    if address is None:
        # On loopback only, no dashboard: nothing listens beyond this machine.
        n = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None,
                               worker_dashboard_address=None)  # fmt: skip
        client = Client(cluster)
    else:
        from distributed.comm.addressing import get_address_host_port

        try:
            # Parsed first: a Client that fails in its constructor can deadlock the next
            # one when the garbage collector closes it (seen in the test suite).
            get_address_host_port(address)
        except (ValueError, TypeError) as exc:
            raise ConfigError("--address", address, f"not a dask address: {exc}") from exc
        try:
            client = Client(address, timeout=10)
        except OSError as exc:
            raise ConfigError("--address", "", f"no dask scheduler at {address}: {exc}") from exc
    try:
        client.run(_worker_init_dask)
        started(len(client.scheduler_info()["workers"]))
        futures = [client.submit(run_point, p, sets, pure=False) for p in todo]
        try:
            for f in as_completed(futures):
                done(f.result())
        except KeyboardInterrupt:
            client.cancel(futures)
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _worker_init_dask() -> None:
    import os

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    warm_up()


def _ray(todo: list[Point], sets: tuple[str, ...], jobs: int | None, address: str | None,
         done: Callable[[dict[str, Any]], None], started: Callable[[int], None]) -> None:  # fmt: skip
    """Ray: a cluster at ``address`` (``HOST:PORT``, ``ray://HOST:PORT``, ``auto``), or a
    local one started for the sweep; one warm actor per worker.

    A local Ray cluster listens on every interface, whatever node address it is given
    (docs/sweep.md): where that must not happen, run the sweep in a network namespace that
    has only loopback (what the test does).
    """
    import os

    # Ray reports usage to its makers unless told not to: nothing leaves this machine.
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    try:
        import ray
        from ray.util import ActorPool
    except ImportError as exc:
        raise ConfigError("--executor", "", "ray is not installed: pip install "
                          "'nvsc[ray]'") from exc  # fmt: skip
    env = {"env_vars": {"OPENBLAS_NUM_THREADS": "1", "RAY_USAGE_STATS_ENABLED": "0"}}
    n = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
    try:
        if address is None:
            # A small object store: rows are small, and Ray's default takes 30 % of the RAM.
            ray.init(num_cpus=n, include_dashboard=False, log_to_driver=False,
                     configure_logging=False, runtime_env=env,
                     object_store_memory=RAY_OBJECT_STORE_BYTES)  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False,
                     runtime_env=env)  # fmt: skip
    except (OSError, RuntimeError, ValueError) as exc:  # ConnectionError is an OSError
        where = "a local ray cluster did not start" if address is None else (
            f"no ray cluster at {address}")  # fmt: skip
        raise ConfigError("--address" if address else "--executor", "", f"{where}: {exc}") from exc
    try:
        if address is not None:
            n = max(1, min(jobs or int(ray.cluster_resources().get("CPU", 1)), len(todo)))
        started(n)
        actor = ray.remote(num_cpus=1)(_RayWorker)
        pool = ActorPool([actor.remote() for _ in range(n)])
        # Ctrl-C: the shutdown below ends the actors (they die with their driver).
        for row in pool.map_unordered(lambda a, p: a.run.remote(p, sets), todo):
            done(row)
    finally:
        ray.shutdown()


#: The object store of a local Ray cluster (bytes).
RAY_OBJECT_STORE_BYTES = 100 * 1024 * 1024


class _RayWorker:
    """A ray actor: compiled code loaded once, then one :func:`run_point` per call."""

    def __init__(self) -> None:
        import os

        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        warm_up()

    def run(self, point: Point, sets: tuple[str, ...]) -> dict[str, Any]:
        return run_point(point, sets)


#: The executors of ``nvsc sweep --executor``: name -> runner.
EXECUTORS: dict[str, Callable[..., None]] = {"local": _local, "dask": _dask, "ray": _ray}


# ---------------------------------------------------------------------------------------
# Parquet


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a sweep's Parquet file (``--resume``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return list(pq.read_table(path).to_pylist())
    except (OSError, pa.ArrowException) as exc:
        raise ConfigError(str(path), "", f"not a sweep's Parquet file: {exc}") from exc


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    """All rows as one Parquet file, written whole or not at all (a column a row lacks is
    null in it)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from nvsc.files import atomic_output

    cols: dict[str, None] = {}
    for r in rows:
        cols.update(dict.fromkeys(r))
    table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows])
    with atomic_output(path) as fh:
        pq.write_table(table, fh)


def same_rows(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    """Whether two sweeps' rows are identical, timing columns aside."""

    def strip(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]

    return strip(a) == strip(b)
