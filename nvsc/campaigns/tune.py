"""Gain tuning of the NVSC controller on optuna: ``nvsc tune`` (docs/tuning.md).

A trial draws the controller's gains from :data:`SPACE` (log-uniform ranges around the
default preset; a vector gain gets three equal entries) and is scored by runs over seeds:

1. ``paper-nodos`` (the scenario's own seed): tracking without attacks;
2. ``paper-dos`` for every seed of ``seeds``: the paper's DoS, hold input.

Its score (minimised; see :meth:`Score.value`) counts, in this order of weight, the runs
that collided or ran away, the targets a run missed (paper-nodos tracking: every follower's
max |spacing error| < 0.1 m and max |velocity error| < 0.05 m/s; every run: chattering index
< 0.2), the share of the paper's theorem conditions (:func:`nvsc.checks.check`, per vehicle)
that do not hold in every run, and vehicle 1's largest |spacing error| under DoS (m).

After each paper-dos seed the running score is reported to optuna, whose pruner (median by
default) stops a trial that is already worse than the earlier ones were at that step. The
study lives in a SQLite file: the same command again resumes it (only the trials still
missing run), and ``jobs`` processes share it. Trial 0 is the default preset, so every
study says how far tuning moved from it.
"""

from __future__ import annotations

import math
import os
import shlex
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nvsc.errors import ConfigError, NvscError

#: Tuned keys of ``[controller]``: (low, high), drawn log-uniformly.
SPACE: dict[str, tuple[float, float]] = {
    "psi": (1.0, 100.0),
    "k_u": (10.0, 1000.0),
    "k_o": (10.0, 1000.0),
    "boundary_layer": (0.3, 100.0),
    "k_eta": (0.01, 10.0),
}
#: Keys that are one value per state (x, v, a): three equal entries.
VECTOR_KEYS = frozenset({"k_u", "k_o"})
#: The targets (docs/tuning.md).
MAX_SPACING_M = 0.1
MAX_VELOCITY_MPS = 0.05
MAX_CHATTER = 0.2
#: Weights of the score's terms: a run that is unsafe outweighs any number of missed
#: targets, a missed target any share of conditions, a condition any tracking error.
W_UNSAFE, W_TARGET, W_CONDITIONS = 100.0, 10.0, 1.0
SAMPLERS = ("tpe", "random", "cmaes", "qmc")
PRUNERS = ("median", "none")
NODOS, DOS = "paper-nodos", "paper-dos"


@dataclass(frozen=True)
class TuneConfig:
    """One tuning study.

    Attributes
    ----------
    study
        The SQLite file of the study (created, or resumed).
    trials
        Trials to have (complete or pruned) when done, the default preset's included.
    seeds
        Seeds of the paper-dos runs of each trial.
    sets
        Overrides for every run (``--set``), e.g. a shorter ``scenario.duration_s``.
    sampler, pruner
        Of :data:`SAMPLERS`, :data:`PRUNERS`.
    sampler_seed
        Seed of the sampler (with one job a study is then reproducible).
    jobs
        Processes that run trials against the study at once.
    name
        The study's name in its file.
    """

    study: Path
    trials: int = 40
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    sets: tuple[str, ...] = ()
    sampler: str = "tpe"
    pruner: str = "median"
    sampler_seed: int = 0
    jobs: int = 1
    name: str = "nvsc-gains"

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ConfigError("--sampler", "", f"unknown sampler {self.sampler!r}; known: "
                              f"{', '.join(SAMPLERS)}")  # fmt: skip
        if self.pruner not in PRUNERS:
            raise ConfigError("--pruner", "", f"unknown pruner {self.pruner!r}; known: "
                              f"{', '.join(PRUNERS)}")  # fmt: skip
        if not self.seeds:
            raise ConfigError("--seeds", "", "at least one seed")

    @property
    def url(self) -> str:
        return f"sqlite:///{self.study.resolve()}"


@dataclass
class Score:
    """What a trial's runs found, and its score."""

    runs: int = 0
    unsafe: int = 0
    targets_missed: int = 0
    #: Per (vehicle, condition): whether it held in every run so far.
    conditions: dict[str, bool] = field(default_factory=dict)
    dos_error_v1_m: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def conditions_failed(self) -> float:
        """Share of (vehicle, condition) pairs that did not hold in every run."""
        if not self.conditions:
            return 0.0
        return sum(not h for h in self.conditions.values()) / len(self.conditions)

    def value(self) -> float:
        """The score (lower is better)."""
        return (W_UNSAFE * self.unsafe + W_TARGET * self.targets_missed
                + W_CONDITIONS * self.conditions_failed + min(self.dos_error_v1_m, 1e6))  # fmt: skip

    def add(self, scenario: str, seed: int, m: dict[str, Any] | None, conds: list[Any]) -> None:
        """Fold in one run's metrics (``None``: it could not run) and theorem conditions."""
        self.runs += 1
        tag = f"{scenario}/{seed}"
        for i, rows in enumerate(conds):
            for c in rows:
                key = f"{i + 1}|{c['condition']}"
                self.conditions[key] = self.conditions.get(key, True) and bool(c["holds"])
        if m is None:
            self.unsafe += 1
            self.notes.append(f"{tag}: did not run")
            if scenario == DOS:
                self.dos_error_v1_m = math.inf
            return
        if m["collided"] or m["diverged"] is not None:
            self.unsafe += 1
            self.notes.append(f"{tag}: {'collided' if m['collided'] else 'ran away'}")
        if max(m["chattering_index"].values(), default=0.0) >= MAX_CHATTER:
            self.targets_missed += 1
            self.notes.append(f"{tag}: chattering")
        if scenario == NODOS and not (
            max(m["max_abs_spacing_error_m"].values()) < MAX_SPACING_M
            and max(m["max_abs_velocity_error_mps"].values()) < MAX_VELOCITY_MPS
        ):
            self.targets_missed += 1
            self.notes.append(f"{tag}: tracking")
        if scenario == DOS:
            e = float(m["max_abs_spacing_error_m"]["1"])
            self.dos_error_v1_m = max(self.dos_error_v1_m, e if math.isfinite(e) else math.inf)


def run_command(sets: Sequence[str]) -> str:
    """The shell command that simulates the attacked scenario with ``sets`` (quoted, so it
    pastes: a gain vector holds spaces and brackets)."""
    return shlex.join(["nvsc", "simulate", DOS, *(a for x in sets for a in ("--set", x))])


def controller_sets(params: dict[str, float]) -> list[str]:
    """``--set`` overrides of one trial's gains."""
    out = []
    for k, v in params.items():
        value = f"[{v!r}, {v!r}, {v!r}]" if k in VECTOR_KEYS else repr(v)
        out.append(f"controller.{k}={value}")
    return out


def default_params() -> dict[str, float]:
    """The default preset's values of the tuned keys (trial 0 of every study)."""
    from scenarios import load_scenario

    c = load_scenario(DOS, (), env={}).controller
    out = {}
    for k in SPACE:
        v = getattr(c, k)
        out[k] = float(v[0] if isinstance(v, list | tuple) else v)
    return out


def run_one(
    scenario: str, seed: int, sets: Sequence[str]
) -> tuple[dict[str, Any] | None, list[Any]]:
    """One run's metrics (``None`` if it could not run) and theorem conditions per vehicle."""
    from nvsc.checks import check
    from nvsc.metrics import result_metrics
    from nvsc.setup import build_setup
    from nvsc.sim import simulate
    from scenarios import load_scenario

    try:
        setup = build_setup(load_scenario(scenario, list(sets), seed, env={}))
    except NvscError:
        return None, []
    try:
        res = simulate(setup)
    except NvscError:
        return None, [v["conditions"] for v in check(setup, None)["vehicles"]]
    return result_metrics(res), [v["conditions"] for v in check(setup, res)["vehicles"]]


def evaluate(
    params: dict[str, float], seeds: Sequence[int], sets: Sequence[str] = (),
    report: Callable[[float, int], bool] | None = None,
) -> Score:  # fmt: skip
    """Score the gains ``params``; ``report(running_score, step)`` after each paper-dos seed
    returns whether to stop (optuna's pruning)."""
    s = Score()
    trial_sets = [*sets, *controller_sets(params)]
    m, conds = run_one(NODOS, 0, trial_sets)
    s.add(NODOS, 0, m, conds)
    for step, seed in enumerate(seeds):
        m, conds = run_one(DOS, seed, trial_sets)
        s.add(DOS, seed, m, conds)
        if report is not None and report(s.value(), step):
            break
    return s


def _sampler(cfg: TuneConfig, worker: int = 0) -> Any:
    import optuna

    seed = cfg.sampler_seed + worker  # workers of one study must not draw the same points
    if cfg.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if cfg.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed)
    if cfg.sampler == "qmc":
        return optuna.samplers.QMCSampler(seed=seed, scramble=True)
    return optuna.samplers.TPESampler(seed=seed)


def _pruner(cfg: TuneConfig) -> Any:
    import optuna

    if cfg.pruner == "none":
        return optuna.pruners.NopPruner()
    # A trial is judged after two seeds at least; the first five trials are never pruned.
    return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=1)


def _storage(cfg: TuneConfig) -> Any:
    import optuna

    # Several processes write one SQLite file: wait for its lock rather than fail.
    return optuna.storages.RDBStorage(cfg.url, engine_kwargs={"connect_args": {"timeout": 120}})


def open_study(cfg: TuneConfig, worker: int = 0) -> Any:
    """The study of ``cfg`` (created with the default preset as trial 0, or resumed)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        study = optuna.create_study(study_name=cfg.name, storage=_storage(cfg),
                                    sampler=_sampler(cfg, worker), pruner=_pruner(cfg),
                                    direction="minimize", load_if_exists=True)  # fmt: skip
    except Exception as exc:  # optuna and SQLAlchemy raise many kinds; all mean the file
        # SQLAlchemy's message runs over lines (the SQL, a link): its first line says it
        why = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        raise ConfigError("--study", "", f"{cfg.study}: not a study file ({why})") from exc
    if worker == 0 and not study.trials:
        study.set_user_attr("seeds", list(cfg.seeds))
        study.set_user_attr("sets", list(cfg.sets))
        study.enqueue_trial(default_params(), user_attrs={"preset": "default"})
    elif study.user_attrs.get("seeds") != list(cfg.seeds) or study.user_attrs.get("sets") != list(
        cfg.sets
    ):
        raise ConfigError("--study", "", f"{cfg.study}: a study of seeds "
                          f"{study.user_attrs.get('seeds')} and sets {study.user_attrs.get('sets')}: "
                          "resume it with those, or start another file")  # fmt: skip
    return study


def _objective(cfg: TuneConfig) -> Callable[[Any], float]:
    import optuna

    def objective(trial: optuna.Trial) -> float:
        params = {k: trial.suggest_float(k, lo, hi, log=True) for k, (lo, hi) in SPACE.items()}

        def report(value: float, step: int) -> bool:
            trial.report(value, step)
            return trial.should_prune()

        t0 = time.perf_counter()
        s = evaluate(params, cfg.seeds, cfg.sets, report)
        for k, v in (("runs", s.runs), ("unsafe", s.unsafe), ("targets_missed", s.targets_missed),
                     ("conditions_failed", round(s.conditions_failed, 4)),
                     ("dos_error_v1_m", s.dos_error_v1_m if math.isfinite(s.dos_error_v1_m) else None),
                     ("notes", s.notes[:10]), ("wall_s", round(time.perf_counter() - t0, 3))):  # fmt: skip
            trial.set_user_attr(k, v)
        if s.runs < 1 + len(cfg.seeds):
            raise optuna.TrialPruned()
        return s.value()

    return objective


def _counted(study: Any) -> int:
    import optuna

    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    return sum(t.state in done for t in study.get_trials(deepcopy=False))


def _run_trials(
    study: Any, cfg: TuneConfig, after: Callable[[Any, Any], None] | None = None
) -> None:
    """Trials until ``study`` has ``cfg.trials`` complete or pruned ones (counted over every
    process that shares it); ``after(study, trial)`` after each."""
    import optuna

    stop = optuna.study.MaxTrialsCallback(
        cfg.trials, states=(optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    )
    left = cfg.trials - _counted(study)
    if left > 0:
        study.optimize(_objective(cfg), n_trials=left, catch=(),
                       callbacks=[stop] + ([after] if after is not None else []))  # fmt: skip


def _work(cfg: TuneConfig, worker: int) -> None:
    """One worker process of a study with ``jobs > 1``."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    _run_trials(open_study(cfg, worker), cfg)


def tune(cfg: TuneConfig, progress: Callable[[int, int], None] | None = None) -> Any:
    """Run (or resume) the study until it has ``cfg.trials`` trials; returns it.

    With ``jobs > 1`` the trials run in that many processes sharing the study's file. An
    interrupted trial is left failed in the study and runs again on resume.
    """
    study = open_study(cfg)  # creates it (and trial 0) before any worker joins
    if cfg.jobs <= 1:
        if progress is None:
            _run_trials(study, cfg)
        else:
            progress(_counted(study), cfg.trials)
            _run_trials(study, cfg, lambda st, _t: progress(_counted(st), cfg.trials))
        return study
    import multiprocessing as mp

    import optuna

    # Enqueued trials (the default preset) run here, before the workers start: on SQLite,
    # optuna's pop of a waiting trial is not atomic, and two workers took the same one
    # ("Cannot tell a COMPLETE trial", optuna issue 4621).
    waiting = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,))
    if waiting and _counted(study) < cfg.trials:
        study.optimize(_objective(cfg), n_trials=len(waiting), catch=())
        if progress is not None:
            progress(_counted(study), cfg.trials)
    ctx = mp.get_context("spawn")  # a clean interpreter each: no inherited SQLite handles
    procs = [ctx.Process(target=_work, args=(cfg, w), daemon=True) for w in range(cfg.jobs)]
    for p in procs:
        p.start()
    try:
        while any(p.is_alive() for p in procs):
            for p in procs:
                p.join(0.5)
            if progress is not None:
                progress(_counted(study), cfg.trials)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join()
    bad = [p.exitcode for p in procs if p.exitcode not in (0, None)]
    if bad:
        raise NvscError(f"a tuning worker failed (exit code {bad[0]})")
    return study


# -- the report --------------------------------------------------------------------------


def summary(study: Any) -> dict[str, Any]:
    """The study in numbers: trials by state, the best, the default preset's trial."""
    import optuna

    trials = study.get_trials(deepcopy=False)
    states = {s.name.lower(): sum(t.state == s for t in trials) for s in optuna.trial.TrialState}
    done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = min(done, key=lambda t: (t.value, t.number)) if done else None
    preset = next((t for t in done if t.user_attrs.get("preset") == "default"), None)

    def row(t: Any) -> dict[str, Any]:
        return {"number": t.number, "score": t.value, "params": dict(t.params),
                **{k: v for k, v in t.user_attrs.items() if k != "preset"}}  # fmt: skip

    return {
        "study": study.study_name,
        "seeds": study.user_attrs.get("seeds"),
        "sets": study.user_attrs.get("sets"),
        "trials": states,
        "best": row(best) if best else None,
        "default_preset": row(preset) if preset else None,
        "top": [row(t) for t in sorted(done, key=lambda t: (t.value, t.number))[:10]],
        "sets_of_best": controller_sets(best.params) if best else [],
    }


def importances(study: Any) -> dict[str, float]:
    """optuna's parameter importances (fANOVA) over the complete trials; empty if there
    are too few."""
    import optuna

    done = [t for t in study.get_trials(deepcopy=False)
            if t.state == optuna.trial.TrialState.COMPLETE]  # fmt: skip
    if len(done) < 4:
        return {}
    try:
        return {k: round(float(v), 3) for k, v in
                optuna.importance.get_param_importances(study).items()}  # fmt: skip
    except (RuntimeError, ValueError):
        return {}


def to_markdown(s: dict[str, Any], imp: dict[str, float], command: str, wall_s: float) -> str:
    """docs/tuning.md from :func:`summary` and :func:`importances`."""

    def g(v: Any, fmt: str = ".4g") -> str:
        return "-" if v is None else format(v, fmt)

    def params(p: dict[str, float]) -> str:
        return ", ".join(f"{k} = {g(v, '.3g')}" for k, v in p.items())

    t = s["trials"]
    best, base = s["best"], s["default_preset"]
    lines = [
        "# Gain tuning of the NVSC controller (`nvsc tune`, optuna)",
        "",
        f"Generated by `{command}` ({wall_s:.0f} s on this machine); every number on this page "
        "was measured by that run, and the same command resumes the study it left in its "
        "SQLite file (re-running it with more `--trials` adds trials).",
        "",
        "## Objective",
        "",
        "Each trial draws the tuned gains log-uniformly from the ranges below (a vector gain "
        "gets three equal entries; every other key is the default preset's) and runs "
        f"`paper-nodos` and `paper-dos` (hold input) for seeds {s['seeds']}"
        + (f" with `{' '.join('--set ' + x for x in s['sets'])}`" if s["sets"] else "")
        + ". Its score, minimised, is",
        "",
        f"    score = {W_UNSAFE:g} x unsafe runs (collided or ran away)",
        f"          + {W_TARGET:g} x targets missed (paper-nodos: every follower's max |spacing "
        f"error| < {MAX_SPACING_M:g} m and max |velocity error| < {MAX_VELOCITY_MPS:g} m/s; "
        f"every run: chattering index < {MAX_CHATTER:g})",
        f"          + {W_CONDITIONS:g} x share of the theorem conditions (`nvsc check`, per "
        "vehicle) not held in every run",
        "          + vehicle 1's largest |spacing error| under DoS over the seeds (m)",
        "",
        "After each paper-dos seed the running score goes to optuna's median pruner, which "
        "stops a trial already worse than the median of the earlier ones at that step (never "
        "in the first five trials). Trial 0 is the default preset.",
        "",
        "| key | low | high |",
        "| --- | --- | --- |",
        *(f"| `{k}` | {lo:g} | {hi:g} |" for k, (lo, hi) in SPACE.items()),
        "",
        "## Result",
        "",
        f"Trials: {t.get('complete', 0)} complete, {t.get('pruned', 0)} pruned, "
        f"{t.get('fail', 0)} failed.",
        "",
    ]
    if best:
        lines += [
            f"- Best (trial {best['number']}): score {g(best['score'])}: {params(best['params'])}; "
            f"unsafe runs {best.get('unsafe')}, targets missed {best.get('targets_missed')}, "
            f"conditions not held {g(best.get('conditions_failed'), '.1%')}, vehicle 1's DoS error "
            f"{g(best.get('dos_error_v1_m'))} m.",
            f"  Run it: `{run_command(s['sets_of_best'])}`",
        ]
    if base:
        lines.append(
            f"- The default preset (trial 0): score {g(base['score'])}: {params(base['params'])}; "
            f"unsafe runs {base.get('unsafe')}, targets missed {base.get('targets_missed')}, "
            f"conditions not held {g(base.get('conditions_failed'), '.1%')}, vehicle 1's DoS error "
            f"{g(base.get('dos_error_v1_m'))} m."
        )
    if best and base:
        if best["number"] == base["number"]:
            lines.append("- No trial scored better than the default preset.")
        else:
            lines.append(
                f"- Tuning lowered the score from {g(base['score'])} to {g(best['score'])}."
            )
    lines += ["", "### The ten best trials", "",
              "| trial | score | " + " | ".join(SPACE) + " | unsafe | targets missed | "
              "conditions not held | DoS error v1 (m) |",
              "| --- " * (6 + len(SPACE)) + "|"]  # fmt: skip
    for r in s["top"]:
        lines.append(
            f"| {r['number']} | {g(r['score'])} | "
            + " | ".join(g(r["params"].get(k), ".3g") for k in SPACE)
            + f" | {r.get('unsafe')} | {r.get('targets_missed')} | "
            f"{g(r.get('conditions_failed'), '.1%')} | {g(r.get('dos_error_v1_m'))} |"
        )
    if imp:
        lines += ["", "### Parameter importances (optuna, fANOVA over the complete trials)", "",
                  "| key | importance |", "| --- | --- |",
                  *(f"| `{k}` | {v:.3f} |" for k, v in imp.items())]  # fmt: skip
    return "\n".join(lines) + "\n"
