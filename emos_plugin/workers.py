"""Members trained and evaluated side by side: MOPPO iterations and evaluations in worker processes or Ray actors.

A task carries what a member's update needs as tensors and plain values (network and optimizer
state, weight, normalizer moments, the state of the member's learner generator, run-wide iteration
numbers). A worker owns a vector env built as PGMORL builds its own and one MOPPO learner; it loads
the task into them, runs the iterations and returns the new state. The minibatch order comes from
the member's own generator, carried by the task (as in process); action sampling is seeded from (run
seed, iteration number), an evaluation's from (evaluation seed, member index): a result does not
depend on which worker ran it, nor on how many workers there are.

Backends: ``"process"`` (spawned local processes, :class:`ProcessPool`) and ``"ray"`` (Ray actors,
:class:`RayPool`, on a local Ray instance or a cluster at ``address``). This module imports neither
EMOS nor persistence.
"""

from __future__ import annotations

import contextlib
import io
import logging
import multiprocessing
import os
import socket
import types
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Optional
from urllib.parse import urlparse

import numpy as np
import torch as th

from emos_plugin import lifecycle
from emos_plugin.config import DEFAULT_ENV_STACK
from emos_plugin.evaluation import evaluate_networks
from emos_plugin.normalization import NormalizerState, ObservationStats, frozen_statistics
from emos_plugin.seeding import TRAIN_SEEDS, derived_seed, iteration_seeds, stream_seed
from emos_plugin.vecenv import EnvStepCounter, counted_steps, make_training_env  # noqa: F401 (re-exported)

logger = logging.getLogger(__name__)
BACKENDS = ("inline", "process", "ray")


@dataclass
class TrainTask:
    """``len(iterations)`` MOPPO iterations of one member, in a worker.

    ``iterations`` are run-wide iteration numbers (0-based): they seed the fresh start states, the
    action sampling and the minibatch order, and drive learning-rate annealing (``k + 1`` of
    ``max_iterations``). ``network``/``optimizer`` are state dicts; ``normalizer`` is
    :meth:`NormalizerState.to_list`.
    """

    member: int
    network: dict
    optimizer: dict
    weight: np.ndarray
    normalizer: list
    iterations: list[int]
    max_iterations: int
    global_step: int = 0
    start_time: float = 0.0
    rng_state: Optional[dict] = None  # the member's learner generator (minibatch order); None: derived from (seed, member)
    update_statistics: bool = True  # False: the normalizer moments stay frozen during the task


@dataclass
class TrainResult:
    """A member's state after a :class:`TrainTask`, the real env steps it took and MOPPO's wandb rows."""

    member: int
    network: dict
    optimizer: dict
    normalizer: list
    steps: int
    logs: list = field(default_factory=list)
    rng_state: Optional[dict] = None  # the member's learner generator after the task


@dataclass
class EvalTask:
    """An evaluation of some members (:func:`emos_plugin.evaluation.evaluate_networks`): state dicts and frozen
    observation statistics (:meth:`ObservationStats.to_dict`), one per member."""

    networks: list[dict]
    obs_stats: list[dict]
    num_episodes: int
    gamma: float
    seed: int
    deterministic: bool
    members: Optional[list[int]] = None  # the members' indices in the population (seed their sampled actions)
    horizon: Optional[int] = None  # steps per episode at most (None: the whole episode)


@dataclass(frozen=True)
class WorkerSpec:
    """What every worker builds once: the vector env (the run's ``env_stack``: the vector-level stack by default,
    or PGMORL's ``make_env`` per sub-env) and a MOPPO learner, both from the run's learner configuration
    (:meth:`emos_plugin.learner.LearnerConfig.to_dict`)."""

    env_id: str
    seed: Optional[int]
    gamma: float  # the training discount (LearnerConfig.training_gamma)
    experiment_name: str
    fresh_starts: bool
    log: bool
    learner: dict

    @property
    def num_envs(self) -> int:
        """Training sub-environments per worker (the learner's)."""
        return int(self.learner["num_envs"])
    env_stack: str = DEFAULT_ENV_STACK  # emos_plugin.vecenv.ENV_STACKS


@contextlib.contextmanager
def _captured_wandb(rows: Optional[list]):
    """Route MOPPO's ``wandb.log`` calls into ``rows`` (the driving process logs them), or drop them (None)."""
    import morl_baselines.common.evaluation as mb_eval
    import morl_baselines.single_policy.ser.mo_ppo as mb_ppo

    shim = types.SimpleNamespace(log=(lambda row, *a, **k: rows.append(dict(row))) if rows is not None
                                 else (lambda *a, **k: None))
    saved = mb_ppo.wandb, mb_eval.wandb
    mb_ppo.wandb = mb_eval.wandb = shim
    try:
        yield
    finally:
        mb_ppo.wandb, mb_eval.wandb = saved


class MemberWorker:
    """One worker: a vector env and a MOPPO learner that takes on any member's state for a task."""

    def __init__(self, spec: WorkerSpec):
        from emos_plugin.learner import LearnerConfig, LearnerNet, build_learner, make_learner_env

        self.spec = spec
        learner = LearnerConfig.from_dict(spec.learner)
        self.env = make_learner_env(spec.env_id, spec.seed, learner, spec.gamma, spec.experiment_name, spec.env_stack)
        obs_shape = self.env.single_observation_space.shape
        action_shape = self.env.single_action_space.shape
        self.reward_dim = self.env.unwrapped.reward_space.shape[0]
        self._net = lambda: LearnerNet(obs_shape, action_shape, self.reward_dim, learner)
        self.agent = build_learner(0, self._net(), np.full(self.reward_dim, 1.0 / self.reward_dim, dtype=np.float32),
                                   self.env, learner, spec.gamma, spec.log, "cpu", spec.seed,
                                   np.random.default_rng(spec.seed))
        self._eval_nets: list = []

    def train(self, task: TrainTask) -> TrainResult:
        """Run the task's iterations on the member's state; returns the new state (copies)."""
        agent, spec = self.agent, self.spec
        agent.id = task.member
        agent.networks.load_state_dict(task.network)
        agent.optimizer.load_state_dict(task.optimizer)
        agent.change_weights(np.asarray(task.weight, dtype=np.float32))  # nominal weight (ConfiguredMOPPO)
        NormalizerState.from_list(task.normalizer).apply(self.env)
        # minibatch order: the member's own generator, as in process (seeding.learner_generators)
        agent.np_random = np.random.default_rng(None if spec.seed is None else stream_seed(spec.seed, "learner",
                                                                                             task.member))
        if task.rng_state is not None:
            agent.np_random.bit_generator.state = task.rng_state
        before = counted_steps(self.env)
        rows: Optional[list] = [] if spec.log else None
        frozen = contextlib.nullcontext() if task.update_statistics else frozen_statistics(self.env)
        with _captured_wandb(rows), contextlib.redirect_stdout(io.StringIO()), frozen:  # MOPPO.train prints its SPS
            for k in task.iterations:
                agent.global_step = task.global_step + counted_steps(self.env) - before
                if spec.seed is None:
                    agent.seed = None
                else:
                    agent.seed = derived_seed(spec.seed, TRAIN_SEEDS, k) if spec.fresh_starts else spec.seed
                    th.manual_seed(iteration_seeds(spec.seed, k)[0])  # action sampling: per iteration
                agent.train(task.start_time, k + 1, task.max_iterations)
        return TrainResult(task.member, {k: v.clone() for k, v in agent.networks.state_dict().items()},
                           _clone_optimizer_state(agent.optimizer.state_dict()),
                           NormalizerState.capture(self.env).to_list(), counted_steps(self.env) - before, rows or [],
                           agent.np_random.bit_generator.state)

    def evaluate(self, task: EvalTask) -> tuple[np.ndarray, np.ndarray]:
        """(returns (P, E, m), lengths (P, E)) of the task's members over its episodes."""
        while len(self._eval_nets) < len(task.networks):
            self._eval_nets.append(self._net())
        nets = self._eval_nets[:len(task.networks)]
        for net, state in zip(nets, task.networks):
            net.load_state_dict(state)
        stats = [ObservationStats(**s) for s in task.obs_stats]
        return evaluate_networks(nets, self.spec.env_id, stats, task.num_episodes, task.gamma, task.seed,
                                 task.deterministic, return_lengths=True, members=task.members,
                                 horizon=task.horizon)


def _clone_optimizer_state(state: dict) -> dict:
    out = {"param_groups": [dict(g) for g in state["param_groups"]], "state": {}}
    for key, s in state["state"].items():
        out["state"][key] = {k: (v.clone() if isinstance(v, th.Tensor) else v) for k, v in s.items()}
    return out


def eval_tasks(networks: list[dict], stats: list[ObservationStats], num_episodes: int, workers: int, gamma: float,
               seed: int, deterministic: bool, members: Optional[list[int]] = None,
               horizon: Optional[int] = None) -> list[tuple[list[int], EvalTask]]:
    """Split an evaluation of P members into up to ``workers`` tasks of whole members; returns (member rows, task).

    ``members`` (default 0..P-1) are the population indices of the networks: they seed each member's
    sampled actions (:func:`emos_plugin.evaluation.action_generator`), so chunking does not change them.

    Episodes are not split: a policy's forward pass over a batch of E observations can differ in the
    last float bits from batches of other sizes, and a member's returns must not depend on ``workers``.
    """
    plain = [s.to_dict() for s in stats]
    ids = list(range(len(networks))) if members is None else [int(k) for k in members]
    chunks = [list(map(int, c)) for c in np.array_split(np.arange(len(networks)), workers) if len(c)]
    return [(rows, EvalTask([networks[r] for r in rows], [plain[r] for r in rows], num_episodes, gamma, seed,
                            deterministic, [ids[r] for r in rows], horizon)) for rows in chunks]


def merge_evaluations(parts: list[tuple[list[int], EvalTask]], results: list[tuple], P: int, E: int, m: int):
    """Inverse of :func:`eval_tasks`: (P, E, m) returns and (P, E) lengths from the tasks' results."""
    returns, lengths = np.zeros((P, E, m)), np.zeros((P, E), dtype=np.int64)
    for (rows, _), (ret, length) in zip(parts, results):
        returns[rows], lengths[rows] = ret, length
    return returns, lengths


# ----------------------------------------------------------------------------------------- local processes
_WORKER: Optional[MemberWorker] = None


def _init_process(spec: WorkerSpec) -> None:
    """Pool initializer, run under :func:`emos_plugin.lifecycle.entry` (the death signal is armed first)."""
    global _WORKER
    th.set_num_threads(1)
    _WORKER = MemberWorker(spec)


def _call(method: str, task: Any) -> Any:
    return getattr(_WORKER, method)(task)


class ProcessPool:
    """``workers`` spawned local processes, one :class:`MemberWorker` each."""

    def __init__(self, spec: WorkerSpec, workers: int):
        self.workers = workers
        self._executor = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=lifecycle.entry,
                                             initargs=lifecycle.deferred(_init_process, (spec,)))

    def map(self, method: str, tasks: list) -> list:
        """Results of ``MemberWorker.<method>(task)`` for every task, in order."""
        try:
            return list(self._executor.map(_call, [method] * len(tasks), tasks))
        except BrokenProcessPool as err:
            raise RuntimeError(f"an EMOS worker process died ({err}); the run's state is that of its last "
                               "checkpoint") from None

    def close(self) -> None:
        """Stop the processes."""
        self._executor.shutdown(wait=True, cancel_futures=True)


# ----------------------------------------------------------------------------------------- Ray
def check_ray_address(address: Optional[str], timeout: float = 5.0) -> None:
    """Refuse (``ValueError``) a Ray ``address`` (``host:port`` or ``ray://host:port``) where nothing answers."""
    if address in (None, "auto", "local"):
        return
    parsed = urlparse(address if "://" in address else f"tcp://{address}")
    if not parsed.hostname or parsed.port is None:
        raise ValueError(f"address must be 'host:port' or 'ray://host:port' (a Ray cluster); got {address!r}")
    try:
        socket.create_connection((parsed.hostname, parsed.port), timeout=timeout).close()
    except OSError as err:
        raise ValueError(f"address: no Ray cluster answers at {address} ({err}); start one with `ray start --head` "
                         "or leave address unset for a local Ray instance") from None


def init_ray(address: Optional[str] = None, **kwargs: Any) -> None:
    """``ray.init`` for a cluster at ``address``, or a new local instance whose workers run at the
    driver's niceness (Ray's default adds 15: ``RAY_worker_niceness``, unless set already)."""
    import ray

    if address is None:
        os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING, **kwargs)


class RayPool:
    """``workers`` Ray actors (1 CPU each), one :class:`MemberWorker` each; starts a local Ray instance
    when none is running and no ``address`` is given."""

    def __init__(self, spec: WorkerSpec, workers: int, address: Optional[str] = None):
        import ray
        from ray.util import ActorPool

        self._ray, self.workers = ray, workers
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            kwargs = {"num_cpus": workers} if address is None else {}
            init_ray(address, **kwargs)
        actor = ray.remote(num_cpus=1)(_RayWorker)
        self._actors = [actor.remote(spec) for _ in range(workers)]
        self._pool = ActorPool(self._actors)

    def map(self, method: str, tasks: list) -> list:
        """Results of ``MemberWorker.<method>(task)`` for every task, in order."""
        return list(self._pool.map(lambda a, t: a.call.remote(method, t), tasks))

    def close(self) -> None:
        """Kill the actors (and the local Ray instance this pool started)."""
        for a in self._actors:
            self._ray.kill(a)
        if self._owns_ray:
            self._ray.shutdown()


class _RayWorker:
    def __init__(self, spec: WorkerSpec):
        th.set_num_threads(1)
        self.worker = MemberWorker(spec)

    def call(self, method: str, task: Any) -> Any:
        return getattr(self.worker, method)(task)


def make_pool(backend: str, workers: int, spec: WorkerSpec, address: Optional[str] = None):
    """The pool of ``backend`` ("process" or "ray") with ``workers`` workers."""
    if backend == "process":
        return ProcessPool(spec, workers)
    if backend == "ray":
        return RayPool(spec, workers, address)
    raise ValueError(f"backend must be one of {list(BACKENDS[1:])} for a worker pool; got {backend!r}")


def check_parallel(workers: int, backend: Optional[str], address: Optional[str], member_normalizers: bool) -> str:
    """Validate the parallel settings (``ValueError`` naming the parameter); returns the backend to use."""
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1; got {workers!r}")
    backend = backend or ("inline" if workers == 1 else "process")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}; got {backend!r}")
    if backend == "inline" and workers > 1:
        raise ValueError(f"backend 'inline' trains in this process (workers = 1); got workers={workers}")
    if address is not None and backend != "ray":
        raise ValueError(f"address is the Ray cluster of backend 'ray'; got backend={backend!r}")
    if backend != "inline" and not member_normalizers:
        raise ValueError("workers > 1 or backend 'process'/'ray' needs member_normalizers=True (shared normalizer "
                         "statistics are updated by every member in turn, which parallel members cannot do)")
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError("backend 'ray' needs Ray: pip install 'emos-plugin[ray]' (or pip install 'ray[default]')") from None
        check_ray_address(address)
    return backend
