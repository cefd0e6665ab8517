"""One benchmark run: train an algorithm under a budget, evaluate it at regular points, return its record."""

from __future__ import annotations

import logging
import os
import platform
import random
import re
import shutil
import time
import traceback
from dataclasses import asdict, dataclass, field
from functools import cached_property, partial
from pathlib import Path
from typing import Callable

import mo_gymnasium as mo_gym
import numpy as np

from emos_plugin import persistence
from benchmarks.archive import population_entry
from benchmarks.config import AlgoSpec, EnvProtocol, config_hash
from benchmarks.protocol import EnvPool, front_metrics, pareto_front, rollout
from benchmarks.provenance import code_version
from benchmarks.truncation import horizons_for, truncation_errors, truncation_field

logger = logging.getLogger(__name__)
PACKAGES = ("emos-plugin", "morl-baselines", "mo-gymnasium", "gymnasium", "mujoco", "torch", "numpy", "wandb")


@dataclass(frozen=True)
class RunTask:
    """Everything one run needs (picklable: it travels to pool and Ray workers)."""

    algo: AlgoSpec
    env: EnvProtocol
    seed: int
    steps: int | None = None
    minutes: float | None = None
    eval_every_steps: int | None = None
    eval_every_seconds: float | None = None
    wandb_mode: str = "offline"
    wandb_project: str = "emos-benchmark"
    wandb_entity: str | None = None
    wandb_dir: str | None = None
    extra_tags: tuple = field(default_factory=tuple)
    code: dict = field(default_factory=code_version)  # git commit / dirty state of the grid's code
    command: str = ""  # the command line that made the grid
    timeout_minutes: float | None = None  # the runner kills the run after this long (None: never)

    @property
    def budget_tag(self) -> str:
        """``steps40000`` or ``min4``."""
        if self.steps is not None:
            return f"steps{self.steps}"
        return f"min{self.minutes:g}"

    @property
    def run_id(self) -> str:
        """Stable identity: env, algorithm, budget, seed, code version (commit, dirty diff) and a hash of
        every setting that changes results; changed code never reuses an old result."""
        h = config_hash(asdict(self.algo), self.env.to_dict(), self.eval_every_steps, self.eval_every_seconds)
        return f"{self.env.env_id}__{self.algo.key}__{self.budget_tag}__s{self.seed}__{self.code['tag']}__{h}"

    def to_dict(self) -> dict:
        """Plain dict (JSON), with derived names."""
        d = asdict(self)
        d.update(run_id=self.run_id, budget_tag=self.budget_tag, label=self.algo.label)
        return d


def package_versions() -> dict:
    """Installed versions of the packages that matter for the numbers."""
    return persistence.package_versions(PACKAGES)


def _rss_mb() -> float:
    try:
        import psutil

        return psutil.Process().memory_info().rss / 2**20
    except ImportError:  # pragma: no cover - psutil ships with ray; resource gives the process-lifetime peak
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _load() -> float:
    """The machine's 1-minute load average (NaN where the OS has none)."""
    try:
        return float(os.getloadavg()[0])
    except OSError:  # pragma: no cover - not on Linux/macOS
        return float("nan")


class RunStopped(Exception):
    """Raised by the evaluator when its ``on_eval`` hook asks to stop the run (e.g. a pruned sweep trial)."""


# A wall-clock run whose training took less than this share of its minutes ended at the step total its
# adapter estimated (minutes x 60 x nominal_steps_per_second), not at the clock: recorded and logged.
CLOCK_USED_FLOOR = 0.95

# on_eval(rows) -> True to stop the run; called after every intermediate (not the final) evaluation.
EvalHook = Callable[[list], bool]


class Evaluator:
    """Budget clock + evaluation schedule. Training time excludes the time spent evaluating."""

    def __init__(self, task: RunTask, adapter, wandb_run=None, on_eval: EvalHook | None = None):
        self.task, self.adapter, self.wandb_run, self.on_eval = task, adapter, wandb_run, on_eval
        self.pool = EnvPool(partial(mo_gym.make, task.env.env_id))
        self.t0 = time.perf_counter()
        self.eval_seconds = 0.0
        self.rows: list[dict] = []
        self.next_step = task.eval_every_steps or None
        self.next_time = task.eval_every_seconds or None
        self.peak_rss_mb = _rss_mb()
        self.last_step = -1
        self.loads = [_load()]
        self.truncation: dict[str, dict] = {}  # protocol -> truncation errors of the last evaluated step's rollouts

    @cached_property
    def horizons(self) -> tuple[int, ...]:
        """Horizons (env steps) whose truncated returns every rollout also accumulates (:mod:`benchmarks.truncation`)."""
        return horizons_for(self.adapter.eval_horizon())

    def train_seconds(self) -> float:
        """Seconds spent training so far (evaluation excluded)."""
        return time.perf_counter() - self.t0 - self.eval_seconds

    def budget_reached(self, step: int) -> bool:
        """True once the step or wall-clock budget is used up."""
        if self.task.steps is not None:
            return step >= self.task.steps
        return self.train_seconds() >= 60.0 * self.task.minutes

    def __call__(self, step: int) -> bool:
        """The adapters' hook: evaluate when a point is due; True when the budget is reached."""
        if self.budget_reached(step):
            return True
        due = (self.next_step is not None and step >= self.next_step) or \
              (self.next_time is not None and self.train_seconds() >= self.next_time)
        if due:
            self.evaluate(step)
            if self.next_step is not None:
                while self.next_step <= step:
                    self.next_step += self.task.eval_every_steps
            if self.next_time is not None:
                while self.next_time <= self.train_seconds():
                    self.next_time += self.task.eval_every_seconds
        return False

    def evaluate(self, step: int, final: bool = False, train_seconds: float | None = None) -> list[dict]:
        """Evaluate the adapter's candidates under every protocol; appends (and returns) one row per protocol.
        ``train_seconds``: the training time to record in the rows (default: the clock's now; the final point
        passes the time training ended, the record's, so that no row reads later than its record)."""
        if step == self.last_step:  # nothing trained since the last point: reuse it, unless the final
            last = [r for r in self.rows if r["global_step"] == step]  # point evaluates other candidates
            if not (final and self.adapter.final_candidates_differ()):
                for r in last:
                    r["final"] = r["final"] or final
                return last
            self.rows = [r for r in self.rows if r["global_step"] != step]
        start = time.perf_counter()
        train_s = self.train_seconds() if train_seconds is None else train_seconds
        env, rows = self.task.env, []
        self.truncation = {}
        for protocol, cand in self.adapter.candidates(final=final).items():
            if isinstance(cand, tuple):
                act, n = cand
                returns, cut = rollout(act, n, self.pool, env.num_episodes, env.gamma, env.eval_seed, self.horizons)
                self.truncation[protocol] = truncation_errors(returns, cut)
                points = returns.mean(axis=1)
            else:
                points = np.asarray(cand, dtype=np.float64)
            metrics = front_metrics(points, env.ref_point, env.num_eum_weights)
            population = population_entry(points, self.adapter.current_policies(protocol), env.ref_point,
                                          env.num_eum_weights)
            rows.append({"run_id": self.task.run_id, "algo": self.task.algo.algo, "variant": self.task.algo.variant,
                         "label": self.task.algo.label, "env": env.env_id, "seed": self.task.seed,
                         "budget": self.task.budget_tag, "protocol": protocol, "global_step": int(step),
                         "train_steps": int(self.adapter.train_steps()), "eval_steps": int(self.adapter.eval_steps()), "train_seconds": round(train_s, 3), "final": bool(final), "num_candidates": int(len(points)),
                         **metrics, "front": pareto_front(points).round(4).tolist(),
                         **({"population": population} if population is not None else {})})
        self.eval_seconds += time.perf_counter() - start
        self.peak_rss_mb = max(self.peak_rss_mb, _rss_mb())
        self.loads.append(_load())
        self.rows.extend(rows)
        self.last_step = step
        if self.wandb_run is not None:
            for r in rows:
                prefix = "eval" if r["protocol"] != "raw-obs" else "eval-raw-obs"
                self.wandb_run.log({f"{prefix}/{k}": r[k] for k in ("hypervolume", "eum", "sparsity", "cardinality")}
                                   | {"global_step": r["global_step"], "train_seconds": r["train_seconds"]})
        logger.info("%s step %d: %s", self.task.run_id, step,
                    ", ".join(f"{r['protocol']} HV {r['hypervolume']:.0f} EUM {r['eum']:.1f}" for r in rows))
        if not final and self.on_eval is not None and self.on_eval(rows):
            raise RunStopped(f"stopped by its evaluation hook at step {step}")
        return rows


def _init_wandb(task: RunTask):
    import wandb

    mode = task.wandb_mode
    tags = [task.algo.label, task.algo.algo, task.env.env_id, task.budget_tag, *task.extra_tags]
    return wandb.init(project=task.wandb_project, entity=task.wandb_entity, mode=mode, dir=task.wandb_dir,
                      group=f"{task.env.env_id}__{task.algo.label}", job_type=task.budget_tag,
                      name=f"{task.env.env_id}__{task.algo.label}__{task.budget_tag}__{task.seed}",
                      tags=tags, config=task.to_dict() | {"algo": task.algo.label, "env_id": task.env.env_id},
                      reinit="finish_previous")


def _wandb_marker(task: RunTask) -> Path:
    """File naming the wandb folder of ``task``'s run while it is open (removed when the run finishes its wandb run)."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", task.run_id)
    return Path(task.wandb_dir or os.getcwd()) / f".{name}.wandb-run"


def start_wandb(task: RunTask):
    """:func:`_init_wandb`, then write the run's wandb folder into :func:`_wandb_marker` (so that a killed run's
    folder can be found and removed: :func:`remove_wandb_leftovers`)."""
    run = _init_wandb(task)
    folder = Path(run.dir).parent if getattr(run, "dir", None) and task.wandb_mode != "disabled" else None
    if folder is not None and folder.is_dir():
        marker = _wandb_marker(task)
        tmp = marker.with_name(marker.name + ".tmp")
        tmp.write_text(str(folder))
        os.replace(tmp, marker)
    return run


def remove_wandb_leftovers(task: RunTask) -> Path | None:
    """Remove the wandb folder of a run of ``task`` that was killed (its marker is still there); returns it.

    Only a folder inside the marker's folder is removed; a finished run removes its own marker.
    """
    marker = _wandb_marker(task)
    try:
        folder = Path(marker.read_text().strip())
    except OSError:
        return None
    root = marker.parent.resolve()
    if folder.is_dir() and root in folder.resolve().parents:
        shutil.rmtree(folder, ignore_errors=True)
        logger.info("removed the wandb folder %s of the killed run %s", folder, task.run_id)
    marker.unlink(missing_ok=True)
    return folder


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (CAPQL/GPI-LS draw from torch's global generator)."""
    import torch as th

    random.seed(seed)
    np.random.seed(seed)
    th.manual_seed(seed)


def pin_threads() -> None:
    """One torch/BLAS thread per worker (runs are processes; more threads only contend)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import torch as th

    th.set_num_threads(1)


def run_one(task: RunTask, on_eval: EvalHook | None = None) -> dict:
    """Run ``task``; always returns a record (status "finished", "failed" with the error, or "stopped" when
    ``on_eval`` stopped it), never raises."""
    from benchmarks.adapters import make_adapter

    pin_threads()
    started = time.time()
    record = {"run_id": task.run_id, "task": task.to_dict(), "code": task.code, "command": task.command,
              "versions": package_versions(),
              "host": platform.node(), "pid": os.getpid(), "niceness": os.nice(0), "started": started, "status": "running"}
    evaluator, run = None, None
    try:
        if task.steps is None and task.minutes is None:
            raise ValueError("no budget: give steps or minutes")
        run = start_wandb(task)
        seed_everything(task.seed)
        adapter = make_adapter(task.algo, task.env, task.seed)
        total = adapter.total_steps(task.steps, task.minutes)
        evaluator = Evaluator(task, adapter, run, on_eval)
        adapter.train(total, evaluator)
        train_s = evaluator.train_seconds()
        step = adapter.global_step()
        short = task.minutes is not None and train_s < CLOCK_USED_FLOOR * 60.0 * task.minutes
        if short:  # the algorithm reached the step total it was given before the clock ran out
            logger.warning("run %s ended its training after %.0f s of a %.0f s budget, at step %d of the %d it was "
                           "given: raise its nominal_steps_per_second", task.run_id, train_s, 60.0 * task.minutes,
                           step, total)
        record["ended_before_budget"] = bool(short)
        final = evaluator.evaluate(step, final=True, train_seconds=train_s)
        if evaluator.truncation:  # the final rows' rollouts (also when they reuse the last intermediate point)
            record["truncation"] = truncation_field(task.env.gamma, adapter.eval_horizon(), evaluator.truncation)
        record.update(status="finished", global_step=step, train_steps=adapter.train_steps(),
                      algo_summary=adapter.summary(),
                      eval_steps=adapter.eval_steps(),
                      benchmark_eval_steps=evaluator.pool.count.steps, train_seconds=train_s,
                      steps_per_second=adapter.train_steps() / train_s if train_s > 0 else float("nan"),  # real steps
                      final={r["protocol"]: {k: r[k] for k in ("hypervolume", "eum", "sparsity", "cardinality",
                                                                "front")} for r in final})
    except RunStopped as stop:
        record.update(status="stopped", error=str(stop))
    except Exception as err:  # a failed run is a result: recorded, the grid goes on
        record.update(status="failed", error=f"{type(err).__name__}: {err}", traceback=traceback.format_exc())
        logger.error("run %s failed: %s", task.run_id, record["error"])
    finally:
        if evaluator is not None:
            loads = evaluator.loads + [_load()]
            record.update(evaluations=evaluator.rows, eval_seconds=evaluator.eval_seconds,
                          peak_rss_mb=evaluator.peak_rss_mb, load_1min_mean=float(np.mean(loads)),
                          load_1min_max=float(np.max(loads)))
            evaluator.pool.close()
        else:
            record.update(evaluations=[], peak_rss_mb=_rss_mb())
        record.update(finished=time.time(), total_seconds=time.time() - started)
        if run is not None:
            run.summary.update({"status": record["status"], "steps_per_second": record.get("steps_per_second")})
            run.finish(exit_code=0 if record["status"] == "finished" else 1)
            _wandb_marker(task).unlink(missing_ok=True)  # a complete wandb run: kept
    return record
