"""``python -m benchmarks tune``: an Optuna study over EMOS's parameters (thesis section 6.1.2).

Each trial is one benchmark run (:func:`benchmarks.runner.run_one`) at the given budget; its value is the
final hypervolume of the benchmark protocol, its intermediate hypervolumes feed the pruner (a pruned run
stops at that evaluation). The study lives in an RDB storage (sqlite): trials are heartbeated, so the
trials a killed process left running are failed and retried by the next run of the same command.
The study's report and exports (trials table, figures, variant files) are :mod:`benchmarks.tune_report`'s.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import sqlite3
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from benchmarks.config import SCHEDULE, AlgoSpec, EnvProtocol, resolved_changes, validate_spec
from benchmarks.runner import RunTask, run_one
from benchmarks.schedule import keep_schedule_in_steps
from benchmarks.space import Param, grid_space, nest_params, space_fingerprint
from emos_plugin import lifecycle

logger = logging.getLogger(__name__)
PRIMARY_PROTOCOL = "frozen-obs"  # EMOS's protocol of the benchmark
HEARTBEAT_S, GRACE_S = 10, 30


@dataclass(frozen=True)
class Objective:
    """A trial's run: the space's values over the base spec, one benchmark run, its final hypervolume."""

    base: AlgoSpec
    env: EnvProtocol
    space: tuple
    seed: int = 0
    steps: int | None = None
    minutes: float | None = None
    eval_every_steps: int | None = None
    eval_every_seconds: float | None = None
    command: str = ""
    code: dict = field(default_factory=dict)
    run_fn: Callable = run_one  # run_one(task, on_eval) -> record (tests pass fakes)

    def task(self, params: dict) -> RunTask:
        """The benchmark run of ``params`` (checked as the runner's ``--set`` would be); the base's warm-up and
        generation lengths keep their env steps when ``params`` change the iteration's size."""
        nested = keep_schedule_in_steps(nest_params(params, self.base.params), self.base.params, params,
                                        self.env.env_id)
        spec = replace(self.base, params=nested)
        validate_spec(spec)
        return RunTask(algo=spec, env=self.env, seed=self.seed, steps=self.steps, minutes=self.minutes,
                       eval_every_steps=self.eval_every_steps, eval_every_seconds=self.eval_every_seconds,
                       wandb_mode="disabled", command=self.command, code=self.code)

    def point(self, row: dict) -> int:
        """The pruner's step of an evaluation: the last scheduled point it passed (same across trials)."""
        if self.eval_every_steps:
            return int(row["global_step"] // self.eval_every_steps * self.eval_every_steps)
        return int(row["train_seconds"] // self.eval_every_seconds * self.eval_every_seconds)

    def __call__(self, trial) -> float:
        import optuna

        params = {p.name: p.suggest(trial) for p in self.space}
        try:
            task = self.task(params)
        except ValueError as err:  # e.g. pop_size < num_parents + num_offspring
            trial.set_user_attr("error", str(err))
            raise
        trial.set_user_attr("run_id", task.run_id)

        def on_eval(rows: list) -> bool:
            row = _primary(rows)
            trial.report(float(row["hypervolume"]), self.point(row))
            return trial.should_prune()

        rec = self.run_fn(task, on_eval)
        trial.set_user_attr("status", rec["status"])
        for key in ("global_step", "train_seconds", "total_seconds"):
            if rec.get(key) is not None:
                trial.set_user_attr(key, rec[key])
        if rec["status"] == "stopped":
            raise optuna.TrialPruned(rec.get("error", "pruned"))
        if rec["status"] != "finished":
            trial.set_user_attr("error", rec.get("error"))
            raise RuntimeError(f"run {task.run_id} {rec['status']}: {rec.get('error')}")
        final = rec["final"].get(PRIMARY_PROTOCOL) or next(iter(rec["final"].values()))
        for key in ("eum", "cardinality"):
            trial.set_user_attr(key, final[key])
        return float(final["hypervolume"])


def _primary(rows: list) -> dict:
    return next((r for r in rows if r["protocol"] == PRIMARY_PROTOCOL), rows[0])


# ----------------------------------------------------------------------------------------- storage
def check_storage(url: str) -> None:
    """Refuse a storage that cannot hold a study, before anything opens it (``ValueError``, one line).

    sqlite: the folder must exist and be writable; an existing file must be an sqlite database that is
    empty or Optuna's (another program's database is never written to).
    """
    if not url.startswith("sqlite:///"):
        if "://" not in url:
            raise ValueError(f"--storage {url!r} is not a database URL; use e.g. sqlite:///benchmarks/tuning/study.db")
        return  # other databases: their own connection errors are reported when opened
    path = Path(url[len("sqlite:///"):])
    if str(path) in ("", ":memory:"):
        raise ValueError(f"--storage {url!r}: an in-memory database cannot be resumed; give a file path")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ValueError(f"--storage {url!r}: folder {str(folder)!r} does not exist")
    if not path.exists():
        if not os.access(folder, os.W_OK):
            raise ValueError(f"--storage {url!r}: folder {str(folder)!r} is not writable")
        return
    if path.is_dir() or not os.access(path, os.R_OK | os.W_OK):
        raise ValueError(f"--storage {url!r}: {str(path)!r} is not a readable and writable file")
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        finally:
            con.close()
    except sqlite3.Error as err:
        raise ValueError(f"--storage {url!r}: {str(path)!r} is not an sqlite database ({err})") from None
    if tables and not {"studies", "alembic_version"} <= tables:
        raise ValueError(f"--storage {url!r}: {str(path)!r} is a database of another program (no Optuna tables)")


def open_storage(url: str, heartbeat_s: int = HEARTBEAT_S, grace_s: int = GRACE_S):
    """Optuna's RDB storage with heartbeats: a trial silent for ``grace_s`` is failed and retried once."""
    import optuna
    from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback

    check_storage(url)
    kwargs = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
    try:
        with quiet_experimental():
            return RDBStorage(url, engine_kwargs=kwargs, heartbeat_interval=heartbeat_s, grace_period=grace_s,
                              heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=1))
    except (optuna.exceptions.StorageInternalError, RuntimeError, ImportError, ValueError) as err:
        raise ValueError(f"--storage {url!r} cannot be opened: {str(err).splitlines()[0]}") from None
    except Exception as err:  # sqlalchemy's connection/operational errors
        raise ValueError(f"--storage {url!r} cannot be opened: {type(err).__name__}: "
                         f"{str(err).splitlines()[0]}") from None


class quiet_experimental:
    """Silence Optuna's ExperimentalWarning of the heartbeat arguments."""

    def __enter__(self):
        import warnings

        import optuna

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


RESOLVED = "resolved"  # the settings' key of the base's resolved configuration (benchmarks.config.resolved_config)
PROTOCOL = "protocol"  # its section of the env's evaluation protocol (benchmarks.config.EnvProtocol)
# Sections of the resolved configuration recorded later than the rest (with what they hold): a study stored
# without one resumes, is not compared on it, and records it (with a warning).
LATER_SECTIONS = {PROTOCOL: "evaluation protocol", SCHEDULE: "iteration schedule"}


def protocol_settings(env: EnvProtocol) -> dict:
    """The fields of an env's evaluation protocol a trial's value depends on (all but its thesis-curves file)."""
    return {k: v for k, v in env.to_dict().items() if k != "thesis_curves"}


def study_settings(algo: str, env: str, budget_tag: str, preset: str | None, seed: int, space: list[Param],
                   sampler: str, overrides: dict | None = None, resolved: dict | None = None) -> dict:
    """What defines a study: stored with it and compared on resume (plain JSON values); ``overrides`` (the
    base's ``--set`` values) only when given, so studies made without them resume as before; ``resolved``
    (:func:`benchmarks.config.resolved_config` of the base, the code's defaults included) when given."""
    settings = {"algo": algo, "env": env, "budget": budget_tag, "preset": preset, "seed": seed,
                "sampler": sampler, "space": space_fingerprint(space)}
    if overrides:
        settings["overrides"] = overrides
    if resolved is not None:
        settings[RESOLVED] = resolved
    return json.loads(json.dumps(settings))


def _summary(storage, name: str):
    return next((s for s in storage.get_all_studies() if s.study_name == name), None)


def existing_study_conflict(storage, name: str, settings: dict) -> str | None:
    """Why an existing study of that name cannot be continued with ``settings`` (None: it can, or none exists).

    Every key is compared, but ``resolved``: compared field by field when the stored settings have it; settings
    stored before it existed lack it and are not refused (:func:`run_study` records it and warns); the same for its
    :data:`LATER_SECTIONS`: ``protocol`` (the env's evaluation protocol: reference point, episodes, seeds, gamma)
    and ``schedule`` (the warm-up and generation iterations the base trains with on the env)."""
    import optuna

    summary = _summary(storage, name)
    if summary is None:
        return None
    if summary.directions != [optuna.study.StudyDirection.MAXIMIZE]:
        return f"study {name!r} exists with direction {[d.name for d in summary.directions]}, not MAXIMIZE"
    stored = summary.user_attrs.get("tune")
    if stored is None:
        return f"study {name!r} exists but was not made by `benchmarks tune` (no settings recorded)"
    diff = sorted(k for k in (set(stored) | set(settings)) - {RESOLVED} if stored.get(k) != settings.get(k))
    if diff:
        return (f"study {name!r} exists with other {', '.join(diff)} "
                f"(stored: {', '.join(f'{k}={stored.get(k)!r}' for k in diff if k != 'space')}"
                f"{' and another search space' if 'space' in diff else ''}); use another --study-name")
    now = {k: v for k, v in (settings.get(RESOLVED) or {}).items()
           if k not in _unrecorded_sections(stored, settings)}  # recorded before the section was: not compared
    changed = resolved_changes(stored[RESOLVED], now) if RESOLVED in stored else []
    if changed:
        return (f"study {name!r} was made with another resolved base configuration (defaults of the code or of "
                f"configs/algorithms.toml changed since): {'; '.join(changed)} (stored -> now); its trials would "
                f"mix both: use another --study-name, or resume it with the code it was made with")
    return None


def _unrecorded_sections(stored: dict, settings: dict) -> list[str]:
    """The :data:`LATER_SECTIONS` that ``settings``' resolved configuration has and the stored one (which has one)
    lacks."""
    if RESOLVED not in stored:
        return []
    return [k for k in LATER_SECTIONS if k in settings.get(RESOLVED, {}) and k not in stored[RESOLVED]]


def done_trials(study) -> int:
    """Trials that count toward ``--trials``: complete, pruned, and failed ones that are not being retried."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    retried = {t.system_attrs.get("failed_trial") for t in trials}  # RetryHeartbeatStaleTrialCallback's mark
    return sum(t.state in (TrialState.COMPLETE, TrialState.PRUNED) or
               (t.state == TrialState.FAIL and t.number not in retried) for t in trials)


def make_sampler(kind: str, space: list[Param], seed: int, startup: int):
    """TPE (seeded) or a grid over the space's ``grid`` values."""
    import optuna

    if kind == "grid":
        return optuna.samplers.GridSampler(grid_space(space), seed=seed)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=startup)


def make_pruner(startup: int, warmup_steps: int):
    """Median pruner on the intermediate hypervolume (none before ``startup`` trials or ``warmup_steps``)."""
    import optuna

    return optuna.pruners.MedianPruner(n_startup_trials=startup, n_warmup_steps=warmup_steps)


def optimize(url: str, name: str, objective: Objective, trials: int, sampler: str, sampler_seed: int,
             startup: int, warmup_steps: int, heartbeat_s: int = HEARTBEAT_S, grace_s: int = GRACE_S) -> None:
    """One worker: run trials of study ``name`` until ``trials`` count as done (every worker together)."""
    import optuna

    storage = open_storage(url, heartbeat_s, grace_s)
    study = optuna.load_study(study_name=name, storage=storage,
                              sampler=make_sampler(sampler, list(objective.space), sampler_seed, startup),
                              pruner=make_pruner(startup, warmup_steps))

    def stop_when_done(study, _trial) -> None:
        if done_trials(study) >= trials:
            study.stop()
    if done_trials(study) < trials:
        study.optimize(objective, callbacks=[stop_when_done], catch=(Exception,), gc_after_trial=True)


def _worker(level: int, args: tuple) -> None:
    """Body of a study's worker process (under :func:`emos_plugin.lifecycle.entry`, which dies with the parent)."""
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s[%(process)d]: %(message)s")
    optimize(*args)


def run_study(url: str, name: str, objective: Objective, settings: dict, trials: int, workers: int = 1,
              startup: int | None = None, heartbeat_s: int = HEARTBEAT_S, grace_s: int = GRACE_S,
              start_points: tuple = ()):
    """Create (or continue) study ``name`` and run it to ``trials`` done trials with ``workers`` processes.

    ``start_points`` (full points of the space) are queued to run first, each once per study (a point the
    study already holds, queued or run, is not queued again).

    Refuses (``ValueError``) before writing anything when a study of that name has other settings.
    """
    import optuna

    storage = open_storage(url, heartbeat_s, grace_s)
    conflict = existing_study_conflict(storage, name, settings)
    if conflict:
        raise ValueError(conflict)
    summary = _summary(storage, name)
    stored = summary.user_attrs["tune"] if summary is not None else None
    unrecorded = stored is not None and RESOLVED in settings and RESOLVED not in stored
    missing = ["resolved base configuration"] if unrecorded else \
        [LATER_SECTIONS[k] for k in _unrecorded_sections(stored or {}, settings)]
    study = optuna.create_study(storage=storage, study_name=name, direction="maximize", load_if_exists=True)
    for what in missing:
        logger.warning("study %r: its settings had no %s; it is recorded now, but its %d earlier trials ran before "
                       "it was recorded, so a change of it before this resume cannot be detected", name, what,
                       len(study.trials))
    study.set_user_attr("tune", settings)
    for point in start_points:
        study.enqueue_trial(point, skip_if_exists=True)
    before = len(study.trials)
    logger.info("study %r in %s: %d trials done of %d", name, url, done_trials(study), trials)
    startup = startup if startup is not None else max(2, min(10, trials // 3))
    every = objective.eval_every_steps or objective.eval_every_seconds
    warmup = int(2 * every)  # the first evaluation point is never pruned on
    base_seed = settings["seed"] + before  # a resumed TPE draws new startup points, not the first run's again
    args = [(url, name, objective, trials, settings["sampler"], base_seed + 1000 * i, startup, warmup,
             heartbeat_s, grace_s) for i in range(workers)]
    if workers == 1:
        optimize(*args[0])
    else:
        ctx = mp.get_context("spawn")
        level = logging.getLogger().getEffectiveLevel()
        procs = [lifecycle.process(ctx, _worker, (level, a), name=f"tune-worker-{i}") for i, a in enumerate(args)]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
            if p.exitcode:
                logger.error("%s ended with exit code %s (its running trial is retried by the heartbeat)",
                             p.name, p.exitcode)
    return optuna.load_study(study_name=name, storage=storage)

