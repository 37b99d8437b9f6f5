"""Load, merge and validate scenarios; the built-in registry."""

from __future__ import annotations

import dataclasses
import itertools
import os
import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import tomli_w

from controllers.nvsc import NvscConfig
from controllers.presets import PRESETS
from nvsc.errors import ConfigError
from nvsc.files import SCENARIO_LIMIT, SMALL_LIMIT, read_input
from scenarios.schema import (
    ControllerCfg,
    DosLinkCfg,
    PlatoonCfg,
    Scenario,
    ScenarioMeta,
    Sources,
    build,
    source_of,
    to_dict,
)

BUILTIN_DIR = Path(__file__).parent / "builtin"

#: Built-in scenarios by name -> file.
SCENARIOS: dict[str, Path] = {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.toml"))}

ENV_PREFIX = "NVSC_"


def describe_scenarios() -> list[tuple[str, str]]:
    """``(name, description)`` of every built-in scenario."""
    out = []
    for name, path in SCENARIOS.items():
        data = _read_toml(path)
        out.append((name, str(data.get("scenario", {}).get("description", ""))))
    return out


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        # A FIFO, /dev/zero or a directory: refused before it is opened (nvsc.files).
        data = tomllib.loads(read_input(path, SCENARIO_LIMIT).decode("utf-8"))
    except RecursionError as exc:  # tomllib descends one level of nesting per call
        raise ConfigError(str(path), "", "invalid TOML: values nested too deeply") from exc
    except ValueError as exc:
        if isinstance(exc, tomllib.TOMLDecodeError):
            raise ConfigError(str(path), "", f"invalid TOML: {exc}") from exc
        if isinstance(exc, UnicodeDecodeError):
            raise ConfigError(str(path), "", "not a text file (a scenario is TOML)") from exc
        raise ConfigError(str(path), "", str(exc)) from exc
    if not data:  # a failed write, or the wrong file: not the default scenario
        raise ConfigError(str(path), "", "an empty scenario (no key, no table)")
    return data


def parse_value(text: str, src: str = "--set", key: str = "") -> Any:
    """A ``--set`` or environment value: a TOML value, else a bare string (``src`` and
    ``key`` name it in an error)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError as exc:
        raise ConfigError(src, key, "a value nested too deeply") from exc


def _set_path(data: dict[str, Any], key: str, value: Any, src: str) -> None:
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise ConfigError(src, key, "empty key segment")
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        here = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(src, here, f"no element {part} (the array has {len(node)})")
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                nxt = node.get(part)
                if nxt is None:
                    nxt = node[part] = {}
                node = nxt
        else:
            raise ConfigError(src, here, "is not a table or array")


def _env_overrides(env: Mapping[str, str]) -> list[tuple[str, Any, str]]:
    out = []
    for name in sorted(env):
        if not name.startswith(ENV_PREFIX):
            continue
        if name == "NVSC_SEED":
            try:
                out.append(("scenario.seed", int(env[name]), name))
            except ValueError as exc:
                raise ConfigError(
                    name, "scenario.seed", f"expected an integer, got {env[name]!r}"
                ) from exc
        elif "__" in name:
            key = name[len(ENV_PREFIX) :].lower().replace("__", ".")
            out.append((key, parse_value(env[name], name, key), name))
        else:  # NVSC_CONTROLLER_PSI for NVSC_CONTROLLER__PSI would else be ignored
            raise ConfigError(name, "", "not a setting: NVSC_SEED, or NVSC_SECTION__KEY with "
                              "two underscores between levels (NVSC_CONTROLLER__PSI)")  # fmt: skip
    return out


def env_sets(env: Mapping[str, str]) -> tuple[str, ...]:
    """The ``NVSC_*`` settings of ``env`` as ``KEY=VALUE`` overrides: what runs in other
    processes (a sweep's workers, which load with ``env={}``) apply in their place, in
    front of the ``--set`` ones (which take precedence). Each is checked as it is read."""
    out = []
    for key, value, name in _env_overrides(env):
        # A bare word is a string; quoted, its spaces survive a --set's stripping.
        raw = env[name] if not isinstance(value, str) else _toml_string(value)
        out.append(f"{key}={raw}")
    return tuple(out)


def _toml_string(v: str) -> str:
    return tomli_w.dumps({"v": v})[len("v = ") :].rstrip("\n")


def nvsc_env(env: Mapping[str, str]) -> tuple[tuple[str, str], ...]:
    """The ``NVSC_*`` variables of ``env``, sorted (what a sweep carries to its workers)."""
    return tuple(sorted((k, v) for k, v in env.items() if k.startswith(ENV_PREFIX)))


def load_scenario(
    name_or_path: str | Path,
    sets: Sequence[str] = (),
    seed: int | None = None,
    env: Mapping[str, str] | None = None,
    labelled: Sequence[tuple[str, str]] = (),
) -> Scenario:
    """Resolve a scenario from its name or path, the environment and CLI overrides.

    Parameters
    ----------
    name_or_path
        A built-in name (see :data:`SCENARIOS`) or a TOML file.
    sets
        ``dotted.key=value`` overrides (values are TOML, bare words are strings).
    seed
        Replaces ``scenario.seed`` (highest precedence).
    env
        Environment to read ``NVSC_*`` from; ``os.environ`` by default.
    labelled
        ``(source, "dotted.key=value")`` overrides after ``sets``, each blamed on its own
        source in an error (a sweep's ``--grid`` and ``--random`` values).
    """
    key = str(name_or_path)
    if not key.strip():  # (Path("") is the working directory)
        raise ConfigError("SCENARIO", "", "an empty name: a built-in's or a file's")
    if key in SCENARIOS:
        path = SCENARIOS[key]
        src = f"scenario {key} ({path.name})"
    else:
        path = Path(key)
        if not path.exists():
            known = ", ".join(SCENARIOS)
            raise ConfigError(key, "", f"no such scenario file and not a built-in ({known})")
        src = str(path)
    data = _read_toml(path)
    sources: Sources = {}
    for k, v, s in _overrides(sets, seed, env, labelled):
        _set_path(data, k, v, s)
        sources[k] = s
    sc = build(Scenario, data, sources, default_src=src)
    _cross_checks(sc, sources, src)
    sc = _resolve_key_file(sc, path, sources, src)
    sc = _resolve_dbc(sc, path, sources, src)
    return dataclasses.replace(sc, controller=_resolved_controller_cfg(sc.controller, sources, src))


def _overrides(
    sets: Sequence[str],
    seed: int | None,
    env: Mapping[str, str] | None,
    labelled: Sequence[tuple[str, str]] = (),
) -> list[tuple[str, Any, str]]:
    """``(dotted key, value, source)`` of every override, in the order they apply:
    ``NVSC_*`` variables, ``--set`` items (and ``labelled`` ones), ``--seed``."""
    out = list(_env_overrides(os.environ if env is None else env))
    for src_i, item in [*(("--set", x) for x in sets), *labelled]:
        if "=" not in item:
            raise ConfigError(src_i, item, "expected dotted.key=value")
        k, _, v = item.partition("=")
        k = k.strip()
        out.append((k, parse_value(v.strip(), src_i, k), src_i))
    if seed is not None:
        out.append(("scenario.seed", seed, "--seed"))
    return out


def reblame(
    exc: ConfigError,
    sc: Scenario,
    sets: Sequence[str] = (),
    seed: int | None = None,
    env: Mapping[str, str] | None = None,
) -> ConfigError:
    """``exc``, raised for the loaded scenario ``sc`` by what reads it later (a run's
    set-up, which knows only the scenario), blamed on the override that set its key if one
    did (``--set``, an ``NVSC_*`` variable, ``--seed``); else ``exc`` itself."""
    if not exc.key or exc.source != f"scenario {sc.scenario.name}":
        return exc
    where = source_of({k: s for k, _, s in _overrides(sets, seed, env)}, exc.key, "")
    return ConfigError(where, exc.key, exc.message) if where else exc


#: Shortest MAC key accepted (bytes): 128 bits, as AES-CMAC's key in SecOC.
MIN_KEY_BYTES = 16


def _file_of(value: str, key: str, path: Path | None, sources: Sources) -> Path:
    """The file a path-valued key names: relative to the scenario file when it was set there
    (``--set`` and ``NVSC_*`` values are relative to the working directory)."""
    try:
        f = Path(value).expanduser()
    except RuntimeError as exc:  # ~user/ of a user this machine does not have
        raise ConfigError(sources.get(key, str(path) if path else "scenario"), key,
                          f"{value}: {exc}") from exc  # fmt: skip
    if not f.is_absolute() and key not in sources and path is not None:
        f = path.parent / f
    return f


def _resolve_key_file(sc: Scenario, path: Path | None, sources: Sources, src: str) -> Scenario:
    """Check ``e2e.mac_key_file`` and make it absolute (nodes load the scenario elsewhere)."""
    e = sc.e2e
    key = "e2e.mac_key_file"
    where = sources.get(key, src)
    if e.mac and not e.mac_key_file:
        raise ConfigError(sources.get("e2e.mac", src), "e2e.mac", f"needs {key}")
    if not e.mac_key_file:
        return sc
    f = _file_of(e.mac_key_file, key, path, sources)
    try:
        n = len(read_input(f, SMALL_LIMIT))
    except ValueError as exc:
        raise ConfigError(where, key, f"{f}: {exc}") from exc
    if n < MIN_KEY_BYTES:
        raise ConfigError(where, key, f"{f} holds {n} bytes; a key needs >= {MIN_KEY_BYTES}")
    if e.mac:  # the bus run's check, here too: a simulation took a key others can read
        from transport.secoc import check_private

        check_private(f, key)
    return dataclasses.replace(sc, e2e=dataclasses.replace(e, mac_key_file=str(f.resolve())))


def _resolve_dbc(sc: Scenario, path: Path | None, sources: Sources, src: str) -> Scenario:
    """Check ``bus.dbc`` against nvsc's frames and make it absolute."""
    if not sc.bus.dbc:
        return sc
    from transport.dbcmap import DbcError, read_id_map

    key = "bus.dbc"
    f = _file_of(sc.bus.dbc, key, path, sources)
    try:
        read_id_map(f)
    except DbcError as exc:
        raise ConfigError(sources.get(key, src), key, str(exc)) from exc
    return dataclasses.replace(sc, bus=dataclasses.replace(sc.bus, dbc=str(f.resolve())))


def _resolved_controller_cfg(c: ControllerCfg, sources: Sources, src: str) -> ControllerCfg:
    nv = resolve_controller(c, sources, src)
    vals = {}
    for f in dataclasses.fields(NvscConfig):
        v = getattr(nv, f.name)
        if isinstance(v, tuple):
            v = [list(x) if isinstance(x, tuple) else x for x in v]
        vals[f.name] = v
    return dataclasses.replace(c, **vals)


def resolve_controller(
    c: ControllerCfg, sources: Sources | None = None, src: str = "scenario"
) -> NvscConfig:
    """The :class:`NvscConfig` of a ``[controller]`` section: preset, then explicit keys."""
    sources = sources or {}
    base = PRESETS[c.preset]
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(NvscConfig):
        v = getattr(c, f.name)
        if v is None:
            continue
        key = f"controller.{f.name}"
        where = sources.get(key, src)
        if f.name in ("k_u", "k_o", "k_c", "eps"):
            if len(v) != 3 or any(x <= 0 for x in v):
                raise ConfigError(where, key, f"expected 3 positive numbers, got {v}")
            v = tuple(v)
        elif f.name == "centres_range":
            if len(v) != 3 or any(len(r) != 2 or not r[0] < r[1] for r in v):
                raise ConfigError(where, key, "expected [[lo, hi]] x 3 with lo < hi")
            v = tuple(tuple(r) for r in v)
        kw[f.name] = v
    return dataclasses.replace(base, **kw)


def _cross_checks(sc: Scenario, sources: Sources, src: str) -> None:
    def err(key: str, msg: str, *related: str) -> ConfigError:
        # A relation between keys is blamed on the one that was overridden, if any.
        for k in (key, *related):
            hit = [
                s
                for kk, s in sources.items()
                if kk == k or kk.startswith(k + ".") or k.startswith(kk + ".")
            ]
            if hit:  # (named by what was overridden; the message says what is wrong)
                return ConfigError(hit[0], k, msg if k == key else f"{key} {msg}")
        return ConfigError(src, key, msg)

    t = sc.timing
    ratio = t.control_period_s / t.plant_step_s
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise err(
            "timing.control_period_s",
            f"must be an integer multiple of timing.plant_step_s ({t.plant_step_s:g} s)",
            "timing.plant_step_s",
        )
    if sc.scenario.duration_s < 2 * t.control_period_s - 1e-12:
        # Every metric of a run is over at least two ticks (a rate of change needs two).
        raise err(
            "scenario.duration_s",
            f"must be at least two control periods ({2 * t.control_period_s:g} s)",
            "timing.control_period_s",
        )
    n = sc.platoon.n_followers
    if sc.platoon.vehicles and len(sc.platoon.vehicles) != n:
        raise err(
            "platoon.vehicles",
            f"has {len(sc.platoon.vehicles)} entries, expected {n}",
            "platoon.n_followers",
        )
    for key in ("initial_position_error_m", "initial_velocity_error_mps"):
        v = getattr(sc.platoon, key)
        if v and len(v) != n:
            raise err(
                f"platoon.{key}",
                f"has {len(v)} entries, expected {n} (one per follower)",
                "platoon.n_followers",
            )
    g_lo, g_hi = _bounds(PlatoonCfg, "grade_deg")
    for i, row in enumerate(sc.platoon.grade_profile):
        if len(row) != 2:
            raise err(f"platoon.grade_profile.{i}", "expected [position_m, grade_deg]")
        if not g_lo <= row[1] <= g_hi:
            raise err(f"platoon.grade_profile.{i}", f"grade {row[1]:g} deg: must be within "
                      f"{g_lo:g}..{g_hi:g} deg, as platoon.grade_deg")  # fmt: skip
    gp = [r[0] for r in sc.platoon.grade_profile]
    if any(b <= a for a, b in itertools.pairwise(gp)):
        raise err("platoon.grade_profile", "positions must increase")
    for i, row in enumerate(sc.leader.segments):
        if len(row) != 3 or not row[0] < row[1]:
            raise err(f"leader.segments.{i}", "expected [t_start_s, t_end_s, accel_mps2]")
    if sc.leader.profile == "piecewise":
        if not sc.leader.segments:
            raise err("leader.segments", "needs at least one segment with leader.profile = "
                      "'piecewise' ('constant' is the profile without any)", "leader.profile")  # fmt: skip
        segs = sorted((r[0], r[1], i) for i, r in enumerate(sc.leader.segments))
        for (_, e0, i0), (s1, _, i1) in itertools.pairwise(segs):
            if s1 < e0:  # the profile would add their accelerations: say so instead
                raise err(f"leader.segments.{i1}", f"overlaps segment {i0} (from {s1:g} s, "
                          f"before its end at {e0:g} s)")  # fmt: skip
    if (
        sc.leader.profile in ("emergency-braking", "accel-cruise-brake")
        and sc.leader.decel_mps2 <= 0
    ):
        raise err("leader.decel_mps2", f"must be > 0 for leader.profile = "
                  f"{sc.leader.profile!r} (it brakes)", "leader.profile")  # fmt: skip
    m = sc.topology.matrix
    if m and (len(m) != n + 1 or any(len(r) != n + 1 for r in m)):
        bad = next((i for i, r in enumerate(m) if len(r) != n + 1), None)
        where = f"row {bad} has {len(m[bad])} entries" if bad is not None else f"{len(m)} rows"
        raise err("topology.matrix", f"expected {n + 1} x {n + 1} (leader first, then "
                  f"platoon.n_followers = {n}): {where}", "platoon.n_followers")  # fmt: skip
    if (
        len(sc.disturbance.band_hz) != 2
        or not 0 < sc.disturbance.band_hz[0] <= sc.disturbance.band_hz[1]
    ):
        raise err("disturbance.band_hz", "expected [low, high] with 0 < low <= high")
    if sc.bus.command_wait <= sc.bus.sensor_wait:
        raise err(
            "bus.command_wait",
            f"must exceed bus.sensor_wait ({sc.bus.sensor_wait:g}): the controller sends after it",
            "bus.sensor_wait",
        )
    for i, fault in enumerate(sc.faults):
        if fault.vehicle > n:
            raise err(f"faults.{i}.vehicle", f"must be <= {n} (platoon.n_followers)",
                      "platoon.n_followers")  # fmt: skip
        if fault.receiver:
            raise err(f"faults.{i}.receiver", "must be 0: a fault acts on a link towards every "
                      "controller (dos.links.N.receiver drops one controller's reception)")  # fmt: skip
        if fault.link == "state" and fault.mode == "forge" and fault.forge == "valid":
            raise err(f"faults.{i}.forge", "'valid' forgeries need a MAC: only commands carry one",
                      f"faults.{i}.link")  # fmt: skip
        _check_schedule(fault, f"faults.{i}", err, sc.timing.control_period_s)
    for i, kill in enumerate(sc.kills):
        role, _, idx = kill.node.partition("-")
        ok = role in ("leader", "proxy", "logger") and not idx
        if role in ("plant", "controller"):
            ok = idx.isdigit() and 1 <= int(idx) <= n
        if not ok:
            raise err(f"kills.{i}.node", f"expected leader, proxy, logger, plant-I or "
                      f"controller-I with 1 <= I <= {n}; got {kill.node!r}")  # fmt: skip
        b = kill.between_s
        if b and (len(b) != 2 or not 0 <= b[0] < b[1]):
            raise err(f"kills.{i}.between_s", "expected [earliest_s, latest_s], earliest < latest")
        last = b[1] if b else kill.at_s
        if last >= sc.scenario.duration_s:
            raise err(f"kills.{i}", f"after the run's end (scenario.duration_s = "
                      f"{sc.scenario.duration_s:g})", "scenario.duration_s")  # fmt: skip
    e = sc.e2e
    for st in ("init", "valid", "invalid"):
        if getattr(e, f"min_ok_{st}") > e.window_size:
            raise err(f"e2e.min_ok_{st}", f"must be <= e2e.window_size ({e.window_size})",
                      "e2e.window_size")  # fmt: skip
    for i, link in enumerate(sc.dos.links):
        if link.vehicle > n:
            raise err(
                f"dos.links.{i}.vehicle",
                f"must be <= {n} (platoon.n_followers)",
                "platoon.n_followers",
            )
        _check_schedule(link, f"dos.links.{i}", err, sc.timing.control_period_s)
        if link.vehicle == 0 and link.link != "state":
            raise err(f"dos.links.{i}.link", "must be \"state\" for vehicle 0 (the leader has "
                      "no command link; its broadcast is a state link)", f"dos.links.{i}.vehicle")  # fmt: skip
        if link.vehicle == 0 and link.receiver:
            raise err(f"dos.links.{i}.receiver", "must be 0 for vehicle 0 (the leader's broadcast "
                      "is attacked towards every controller)", f"dos.links.{i}.vehicle")  # fmt: skip
        if link.receiver and link.link != "state":
            raise err(f"dos.links.{i}.receiver", "only state links have a receiver",
                      f"dos.links.{i}.link")  # fmt: skip
        if link.receiver > n:
            raise err(f"dos.links.{i}.receiver", f"must be <= {n} (platoon.n_followers)",
                      "platoon.n_followers")  # fmt: skip
    lim = sc.plant.accel_limits_mps2
    if lim and (len(lim) != 2 or not lim[0] < 0 < lim[1]):
        raise err("plant.accel_limits_mps2", f"expected [min, max] with min < 0 < max, got {lim}")
    w = sc.metrics.window_s
    if w and (len(w) != 2 or not 0 <= w[0] < w[1]):
        raise err("metrics.window_s", "expected [start_s, end_s] with 0 <= start < end")
    period = sc.timing.control_period_s
    if w and w[1] - w[0] < 2 * period - 1e-12:
        # (the second half of the run stands in only for a run cut short before it)
        raise err("metrics.window_s", f"shorter than two control periods ({2 * period:g} s): "
                  "no metric can be taken over it", "timing.control_period_s")  # fmt: skip
    if w and w[1] > sc.scenario.duration_s + 1e-9:
        raise err(
            "metrics.window_s",
            f"ends after the run (scenario.duration_s = {sc.scenario.duration_s:g})",
            "scenario.duration_s",
        )
    if sc.topology.kind == "explicit" and not sc.topology.matrix:
        raise err("topology.matrix", "is required when topology.kind = 'explicit'", "topology.kind")


def _check_schedule(link: DosLinkCfg, key: str, err: Callable[..., ConfigError],
                    control_period_s: float) -> None:  # fmt: skip
    """The relations between a DoS link's or a fault's schedule keys."""
    if link.schedule == "periodic-random-duty" and link.period_s < control_period_s:
        # (1e-6 s made a 40 s run take minutes: millions of windows no tick can tell apart)
        raise err(f"{key}.period_s", f"{link.period_s:g} s is shorter than a control period "
                  f"({control_period_s:g} s)")  # fmt: skip
    if link.duty_min > link.duty_max:
        raise err(f"{key}.duty_min", "must be <= duty_max", f"{key}.duty_max")
    if link.on_min_s > link.on_max_s:
        raise err(f"{key}.on_min_s", "must be <= on_max_s", f"{key}.on_max_s")
    if link.start_s >= link.end_s:  # no time is left to attack in
        raise err(f"{key}.start_s", f"start_s ({link.start_s:g} s) must be before end_s "
                  f"({link.end_s:g} s)", f"{key}.end_s")  # fmt: skip
    if link.schedule == "windows" and not link.windows:
        raise err(f"{key}.windows", "needs at least one window with schedule = 'windows' "
                  "(without one the link is never attacked)", f"{key}.schedule")  # fmt: skip
    t_max = _bounds(ScenarioMeta, "duration_s")[1]
    for j, w in enumerate(link.windows):
        if len(w) != 2 or not 0 <= w[0] < w[1] <= t_max:
            raise err(f"{key}.windows.{j}", f"expected [start_s, end_s], 0 <= start < end <= "
                      f"{t_max:g} s (the longest run)")  # fmt: skip


def _bounds(cls: type, name: str) -> tuple[float, float]:
    """The declared ``lo``, ``hi`` of a setting (one declaration per fact)."""
    meta = next(f.metadata for f in dataclasses.fields(cls) if f.name == name)
    return meta["lo"], meta["hi"]


def dump_toml(sc: Scenario) -> str:
    """The scenario as TOML (the resolved form: every key explicit)."""
    return tomli_w.dumps(to_dict(sc))
