"""EMOS: Evolutionary Multi-Objective Selector as a subclass of morl-baselines' PGMORL (thesis ch. 4)."""

from __future__ import annotations

import contextlib
import io
import logging
import os
import time
from typing import Any, Callable, List, Optional, Union

import gymnasium as gym
import numpy as np
import torch as th
from morl_baselines.multi_policy.pgmorl.pgmorl import PGMORL
from morl_baselines.single_policy.ser.mo_ppo import MOPPO
from tqdm.auto import tqdm

from emos_plugin import persistence
from emos_plugin.arguments import check_emos_kwargs, check_run, check_schedule
from emos_plugin.config import DEFAULT_GAMMA, budget_schedule, preset_config, warmup_steps
from emos_plugin.execution import MemberExecution
from emos_plugin.generation import EvolutionStep, Generation  # noqa: F401 (EvolutionStep re-exported)
from emos_plugin.learner import (LearnerConfig, LearnerNet, build_learner, check_stack_learner, configure_env,
                                 learner_for)
from emos_plugin.learner_protocol import Learner
from emos_plugin.normalization import NormalizerState
from emos_plugin.population import ArchivedPolicy, Member, stacked
from emos_plugin.reference import check_ref_point, env_return_bound
from emos_plugin.run_logging import RunLogging
from emos_plugin.run_state import RunState
from emos_plugin.seeding import learner_generators
from emos_plugin.weights import warmup_weights
from emos_plugin.vecenv import EnvStepCounter, make_training_env
from emos_plugin.workers import check_parallel, make_pool

logger = logging.getLogger(__name__)


class EMOS(Generation, MemberExecution, RunLogging, RunState, PGMORL):
    """Evolutionary Multi-Objective Selector (thesis chapter 4): PGMORL's warm-up, then generations of
    regret/uncertainty selection (4.2) + MOPPO updates + one evolutionary step (4.3).

    Every PGMORL constructor argument keeps its meaning (``pop_size`` defaults to the thesis's 4;
    ``origin`` may be omitted, the arguments of PGMORL's prediction model are accepted and unused).
    EMOS's own arguments are keyword-only and documented in :class:`emos_plugin.config.EMOSConfig`.
    After :meth:`train`, ``archive`` (a ``ParetoArchive`` of :class:`ArchivedPolicy`) and ``agents``
    (the MOPPO population) hold the result; ``evaluations`` (P, m) and ``fitness_values`` (P,) the
    population's last evaluation and fitness.

    This module builds the run and drives it (:meth:`train`, Algorithm 1); its parts are the members
    (:mod:`emos_plugin.population`), one generation (:class:`~emos_plugin.generation.Generation` over the
    steps of :mod:`emos_plugin.pipeline`), training and evaluation (:class:`~emos_plugin.execution.MemberExecution`),
    logging (:class:`~emos_plugin.run_logging.RunLogging`) and the checkpoint payload
    (:class:`~emos_plugin.run_state.RunState`).
    """

    def __init__(
        self,
        env_id: str,
        origin: Optional[np.ndarray] = None,
        num_envs: Optional[int] = None,
        pop_size: int = 4,
        warmup_iterations: Optional[int] = None,
        steps_per_iteration: Optional[int] = None,
        evolutionary_iterations: Optional[int] = None,
        num_weight_candidates: int = 7,
        num_performance_buffer: int = 100,
        performance_buffer_size: int = 2,
        min_weight: float = 0.0,
        max_weight: float = 1.0,
        delta_weight: float = 0.2,
        sparsity_coef: float = -1.0,
        env=None,
        gamma: float = DEFAULT_GAMMA,
        project_name: str = "MORL-baselines",
        experiment_name: str = "EMOS",
        wandb_entity: Optional[str] = None,
        seed: Optional[int] = None,
        log: bool = True,
        net_arch: Optional[List[int]] = None,
        num_minibatches: Optional[int] = None,
        update_epochs: Optional[int] = None,
        learning_rate: Optional[float] = None,
        anneal_lr: Optional[bool] = None,
        clip_coef: Optional[float] = None,
        ent_coef: Optional[float] = None,
        vf_coef: Optional[float] = None,
        clip_vloss: Optional[bool] = None,
        max_grad_norm: Optional[float] = None,
        norm_adv: Optional[bool] = None,
        target_kl: Optional[float] = None,
        gae: Optional[bool] = None,
        gae_lambda: Optional[float] = None,
        device: Union[th.device, str] = "cpu",
        group: Optional[str] = None,
        *,
        learner: Union[LearnerConfig, dict, str, None] = None,
        wandb_mode: Optional[str] = None,
        wandb_dir: Optional[str] = None,
        wandb_tags: Optional[List[str]] = None,
        progress_bar: bool = True,
        preset: str = "default",
        workers: int = 1,
        backend: Optional[str] = None,
        address: Optional[str] = None,
        **emos_kwargs: Any,
    ):
        """Builds the population. Raises ``ValueError`` on bad input before anything is trained or logged.

        PGMORL's MOPPO arguments (``num_envs``, ``steps_per_iteration``, ``net_arch``, ``num_minibatches``,
        ``update_epochs``, ``learning_rate``, ``anneal_lr``, ``clip_coef``, ``ent_coef``, ``vf_coef``,
        ``clip_vloss``, ``max_grad_norm``, ``norm_adv``, ``target_kl``, ``gae``, ``gae_lambda``) are fields
        of the learner: None (the default) takes the learner's value, a given value always wins.
        ``warmup_iterations`` / ``evolutionary_iterations`` left at None are derived from the budget
        by :meth:`train` (:meth:`schedule`); a given value is always kept.

        Args (beyond PGMORL's):
            learner: the base learner, a :class:`emos_plugin.learner.LearnerConfig` (complete) or a dict
                of its fields on top of the preset's learner (default: that learner; preset "thesis":
                morl-baselines' MOPPO values, :data:`emos_plugin.config.PRESET_LEARNERS`; the others: the env's
                entry of :data:`emos_plugin.learner.LEARNER_PRESETS`, else morl-baselines' MOPPO values), or a
                name, which wins over the preset's: "morl-baselines" (those values whatever the env) or an env
                id of LEARNER_PRESETS.
            wandb_mode: "online", "offline" or "disabled"; default: ``$WANDB_MODE`` or "offline".
            wandb_dir: folder of the wandb run files (default: wandb's, ./wandb).
            wandb_tags: tags of the wandb run.
            progress_bar: show a tqdm bar over the environment steps.
            preset: named configuration of :data:`emos_plugin.config.PRESETS` ("default", "thesis",
                "independent"); ``emos_kwargs`` override its values.
            workers: processes (or Ray actors) that train and evaluate members side by side (>= 1);
                1 with the default backend trains in this process, member after member.
            backend: "inline" (this process; the default for workers = 1), "process" (spawned local
                processes; the default for workers > 1) or "ray" (Ray actors). Parallel backends need
                ``member_normalizers`` and give the same result for the same seed whatever ``workers`` is
                (sampled actions are seeded per iteration there; minibatch order, as in process, from each member's own generator).
            address: Ray cluster address for backend "ray" (default: a local Ray instance).
            **emos_kwargs: fields of :class:`EMOSConfig` (pop_size is PGMORL's argument above).
        """
        check_emos_kwargs(emos_kwargs)
        self.config = preset_config(preset, pop_size, **emos_kwargs)
        self.preset = preset
        self.backend = check_parallel(workers, backend, address, self.config.member_normalizers)
        self.workers, self.address = int(workers), address
        if self.backend != "inline" and type(self).make_learner is not EMOS.make_learner:
            raise ValueError(f"backend {self.backend!r} trains MOPPO in its workers; a learner of make_learner "
                             "trains in process (workers=1)")
        self._pool = None
        check_schedule(warmup_iterations, evolutionary_iterations)
        self.learner = learner_for(
            env_id, learner, preset=preset, num_envs=num_envs, steps_per_iteration=steps_per_iteration, net_arch=net_arch,
            num_minibatches=num_minibatches, update_epochs=update_epochs, learning_rate=learning_rate,
            anneal_lr=anneal_lr, clip_coef=clip_coef, ent_coef=ent_coef, vf_coef=vf_coef, clip_vloss=clip_vloss,
            max_grad_norm=max_grad_norm, norm_adv=norm_adv, target_kl=target_kl, gae=gae, gae_lambda=gae_lambda)
        check_stack_learner(self.config.env_stack, self.learner)  # before any env or wandb run exists
        self._schedule_given = (warmup_iterations, evolutionary_iterations)
        self._eval_gamma = float(gamma)
        lrn = self.learner
        origin = check_run(env_id, origin, gamma, delta_weight, env, wandb_mode)

        self._wandb_mode = wandb_mode or os.environ.get("WANDB_MODE", "offline")
        self._wandb_dir, self._wandb_tags = wandb_dir, wandb_tags
        self.progress_bar = progress_bar
        if seed is not None:
            th.manual_seed(seed)  # MOPPO's networks and action sampling draw from torch's global generator
        # PGMORL's __init__ gives agent i the weight generate_weights(delta_weight)[i]; a grid fine
        # enough for pop_size rows keeps it valid, the warm-up weights are set right after.
        init_delta = min(delta_weight, 1.0 / pop_size)
        # PGMORL builds the env and its learners at the training discount; evaluation uses ``gamma``.
        train_gamma = lrn.training_gamma(gamma)
        with contextlib.redirect_stdout(io.StringIO()):
            super().__init__(
                env_id, origin, lrn.num_envs, pop_size, warmup_iterations or 1, lrn.steps_per_iteration,
                evolutionary_iterations or 1, num_weight_candidates, num_performance_buffer, performance_buffer_size,
                min_weight, max_weight, init_delta, sparsity_coef, None, train_gamma, project_name, experiment_name,
                wandb_entity, seed, log, list(lrn.actor_hidden), lrn.num_minibatches, lrn.update_epochs,
                lrn.learning_rate, lrn.anneal_lr, lrn.clip_coef, lrn.ent_coef, lrn.vf_coef, lrn.clip_vloss,
                lrn.max_grad_norm, lrn.norm_adv, lrn.target_kl, lrn.gae, lrn.gae_lambda, device, group,
            )
        self.gamma, self.train_gamma = float(gamma), train_gamma
        if self.config.env_stack == "vector":  # PGMORL built MOPPO's per-env stack; the members get the vector one
            self.env.close()
            self.env = make_training_env("vector", env_id, lrn.num_envs, seed, train_gamma)
        else:
            self.env.envs = [EnvStepCounter(e) for e in self.env.envs]  # global_step counts real env steps
        configure_env(self.env, lrn)
        # PGMORL's MOPPONets are kept when the learner's networks are MOPPONet's own (the same random draws)
        if lrn.default_network():
            nets = [a.networks for a in self._pgmorl_agents]
            with th.no_grad():
                for net in nets:
                    net.actor_logstd.fill_(float(lrn.log_std_init))
        else:
            nets = [LearnerNet(self.observation_shape, self.action_space.shape, self.reward_dim, lrn).to(self.device)
                    for _ in range(pop_size)]
        self.networks = nets
        # np_random (PGMORL's, from the seed) feeds EMOS's operators only; each learner shuffles with its own
        rngs = learner_generators(seed, pop_size)
        learners = [self.make_learner(i, nets[i], a.np_weights, rngs[i]) for i, a in enumerate(self._pgmorl_agents)]
        del self._pgmorl_agents
        # one record per member; with member_normalizers each starts from the fresh env's moments, else the
        # member's normalizer is a view of the env's shared statistics
        own = self.config.member_normalizers
        self.members = [Member(i, a, self.env, NormalizerState.capture(self.env) if own else None,
                               self.config.num_eval_episodes, self.reward_dim, lrn.obs_stats)
                        for i, a in enumerate(learners)]
        self.delta_weight = delta_weight
        # PGMORL's performance buffer and prediction model are not used by EMOS (thesis 4.1); its __init__ builds
        # them unconditionally (small and empty), so they are only dropped here
        self.predictor = self.population = None
        self.origin = origin
        for member, w in zip(self.members, warmup_weights(pop_size, self.reward_dim)):
            member.set_weight(w)
        self.train_iterations = 0  # MOPPO iterations run so far, all members (fresh starts, learning-rate annealing)
        self.eval_steps = 0  # environment steps spent in evaluations (not part of global_step)
        self.evaluations_done = 0
        self.children: list[dict] = []  # per child: parents' and child's evaluations, dominated by a parent or not
        self.generation = 0
        self.history: list[dict] = []
        self.timings = {"train": 0.0, "eval": 0.0, "evolve": 0.0}  # wall-clock seconds per phase

    @staticmethod
    def _set_weight(agent: MOPPO, weight: np.ndarray) -> None:
        """Give a learner ``weight`` (as :meth:`Member.set_weight`)."""
        w = np.asarray(weight, dtype=np.float32)
        agent.change_weights(w)
        agent.np_weights = w  # MOPPO.change_weights leaves np_weights stale

    # ----------------------------------------------------------------- the members
    def make_learner(self, i: int, network: th.nn.Module, weight: np.ndarray, rng: np.random.Generator) -> Learner:
        """Member ``i``'s learner on the training env (the seam, :class:`emos_plugin.learner_protocol.Learner`):
        :class:`~emos_plugin.learner.ConfiguredMOPPO` on ``network``; override to train members with another
        learner (in process: ``workers=1``). ``rng`` is the member's own numpy generator (from the seed).
        Checkpoints record the class that defines this hook ("module:qualname") and load only with a class of
        the same hook (:func:`emos_plugin.persistence.check_learner`)."""
        return build_learner(i, network, weight, self.env, self.learner, self.train_gamma, self.log, self.device,
                             self.seed, rng)

    @property
    def agents(self) -> List[MOPPO]:
        """The members' learners (MOPPO agents) in member order (a new list; the members are :attr:`members`)."""
        return [m.learner for m in self.members]

    @agents.setter
    def agents(self, value: List[MOPPO]) -> None:
        if "members" in self.__dict__:
            raise AttributeError("EMOS.agents is read-only: each member's learner lives in EMOS.members[i].learner")
        self._pgmorl_agents = list(value)  # PGMORL's __init__ builds learners that EMOS replaces with its own

    evaluations = stacked("evaluation", doc="(P, m) the members' last evaluations (mean discounted return).")
    episode_returns = stacked("episode_returns", doc="(P, E, m) per-episode returns of the members' last evaluations.")
    eval_seeds = stacked("eval_seed", np.int64, doc="(P,) reset seed of episode 0 of each member's last evaluation.")
    roots = stacked("root", np.int64, doc="(P,) the warm-up member each member descends from (lineage root).")
    fitness_values = stacked("fitness", doc="(P,) the members' fitness (4.3) of the last fitness step.")

    # ----------------------------------------------------------------- persistence
    def save(self, path: Union[str, os.PathLike]) -> "os.PathLike":
        """Write the whole state (networks, optimizers, statistics, config, random states) atomically to ``path``.

        The file holds only tensors and plain values; see :mod:`emos_plugin.persistence`.
        """
        return persistence.save_checkpoint(self.state_dict(), path)

    @classmethod
    def load(cls, path: Union[str, os.PathLike], allow_unsealed: bool = False, **overrides: Any) -> "EMOS":
        """Rebuild an EMOS from :meth:`save`'s file (or a checkpoint folder); ``overrides`` replace constructor args.

        Loads with ``torch.load(weights_only=True)``; a file that would unpickle objects raises
        :class:`emos_plugin.persistence.UnsafeCheckpointError`, one without a seal
        :class:`~emos_plugin.persistence.CheckpointError` unless ``allow_unsealed``. Logging is off
        unless ``log=True``.
        """
        return persistence.load_checkpoint(path, cls, allow_unsealed, **overrides)

    # ----------------------------------------------------------------- training
    def warmup_steps_needed(self) -> int:
        """Upper bound of the warm-up's environment steps: warmup_iterations * pop_size * num_envs * steps_per_iteration.

        MOPPO's iterations are num_envs * steps_per_iteration vector steps; ``global_step`` counts the
        real env steps among them (a vector step right after an episode end only resets that sub-env).
        With a derived warm-up (``warmup_iterations=None``) before :meth:`train`: that of one iteration
        per member, the smallest budget that runs.
        """
        return warmup_steps(self.warmup_iterations, self.pop_size, self.num_envs, self.steps_per_iteration)

    def schedule(self, total_timesteps: int) -> tuple[int, int]:
        """(warm-up iterations per member, iterations per generation) for a budget: the given values, else
        :func:`emos_plugin.config.budget_schedule`'s."""
        return budget_schedule(total_timesteps, self.pop_size, self.num_envs * self.steps_per_iteration,
                               *self._schedule_given)

    def check_train_args(self, total_timesteps: int, ref_point: np.ndarray) -> np.ndarray:
        """Validate :meth:`train`'s arguments; returns ``ref_point`` as an array.

        ``ref_point`` follows :mod:`emos_plugin.reference`'s rule: one finite value per objective, each
        below the largest return the env can reach (so that a return can dominate it).
        """
        ref = check_ref_point(ref_point, env_return_bound(self.env.unwrapped.envs[0]))
        need = self.warmup_steps_needed()
        if int(total_timesteps) != total_timesteps or total_timesteps < need:
            raise ValueError(
                f"total_timesteps must be >= {need} for the warm-up (warmup_iterations={self.warmup_iterations} x "
                f"pop_size={self.pop_size} x num_envs={self.num_envs} x steps_per_iteration={self.steps_per_iteration}); "
                f"got {total_timesteps!r}")
        return ref

    def train(
        self,
        total_timesteps: int,
        eval_env: Optional[gym.Env] = None,
        ref_point: Optional[np.ndarray] = None,
        known_pareto_front: Optional[List[np.ndarray]] = None,
        num_eval_weights_for_eval: int = 50,
        callback: Optional[Callable[["EMOS"], Optional[bool]]] = None,
        *,
        checkpoint_dir: Optional[Union[str, os.PathLike]] = None,
        checkpoint_every: int = 1,
        resume: Union[bool, str, os.PathLike] = False,
        resume_changes: bool = False,
        allow_unsealed: bool = False,
    ) -> None:
        """Warm-up, then generations until ``total_timesteps`` environment steps (Algorithm 1).

        Args:
            total_timesteps: environment steps over the whole population (>= :meth:`warmup_steps_needed`);
                training steps only, or training + evaluation steps with ``budget_counts_evaluations``.
            eval_env: only its id is used (must match ``env_id``); policies are evaluated on fresh
                ``mo_gym.make`` copies with raw rewards and frozen training observation statistics.
            ref_point: hypervolume reference point, length = reward dimension (also the regret reference r).
            known_pareto_front: for IGD/MUL logging, as in PGMORL.
            num_eval_weights_for_eval: weights of the EUM (>= 1).
            callback: called as ``callback(self)`` after every warm-up iteration (``self.generation == 0``)
                and every generation; returning True stops training cleanly (e.g. a wall-clock budget).
            checkpoint_dir: folder of ``latest.pt``, written atomically after every ``checkpoint_every``
                warm-up iterations and generations and at the end (see :mod:`emos_plugin.persistence`).
            checkpoint_every: checkpoint interval in warm-up iterations / generations (>= 1).
            resume: True continues from ``checkpoint_dir/latest.pt`` when it exists (else starts fresh);
                a checkpoint path continues from that file; the run then ends as the uninterrupted one.
                A checkpoint of another run (seed, preset, EMOS configuration or another constructor
                argument differs) is refused unless ``resume_changes``.
            resume_changes: resume even if the settings differ from the checkpoint's (each change is logged).
            allow_unsealed: resume from a checkpoint without a seal (its contents cannot be verified).
        """
        if ref_point is None:
            raise ValueError("ref_point is required (length = reward dimension)")
        if isinstance(total_timesteps, (int, np.integer)) and not isinstance(total_timesteps, bool):
            self.warmup_iterations, self.evolutionary_iterations = self.schedule(total_timesteps)
        ref = self.check_train_args(total_timesteps, ref_point)
        if eval_env is not None and eval_env.spec is not None and eval_env.spec.id != self.env_id:
            raise ValueError(f"eval_env must be an instance of {self.env_id}; got {eval_env.spec.id}")
        if num_eval_weights_for_eval < 1:
            raise ValueError(f"num_eval_weights_for_eval must be >= 1; got {num_eval_weights_for_eval}")
        self.num_eval_weights_for_eval = num_eval_weights_for_eval
        checkpointer = persistence.Checkpointer(checkpoint_dir, checkpoint_every)
        found = persistence.checkpoint_to_resume(resume, checkpoint_dir, allow_unsealed)
        if found is not None:
            self.load_state_dict(found[1], resume_changes)
            logger.info("resumed from %s at step %d (generation %d, warm-up iterations %d)", found[0], self.global_step,
                        self.generation, self.warmup_done)
        resumed = found is not None
        self.warmup_done = self.warmup_done if resumed else 0
        self.total_timesteps = int(total_timesteps)
        self.ref_point = ref
        if self.log:
            self.register_additional_config({"total_timesteps": total_timesteps, "ref_point": ref.tolist(),
                                             "known_front": known_pareto_front,
                                             "num_eval_weights_for_eval": num_eval_weights_for_eval})
        batch = self.steps_per_iteration * self.num_envs
        self.start_time = time.time()
        self._bar = tqdm(total=total_timesteps, initial=self.global_step, unit="step", desc="EMOS",
                         disable=not self.progress_bar)
        try:
            if self.backend != "inline":
                self._pool = make_pool(self.backend, self.workers, self._worker_spec(), self.address)
            if not resumed:
                self.evaluate_members()
                self._log_metrics(ref, known_pareto_front, {"phase": 0})
            stop = False
            for it in range(self.warmup_done, self.warmup_iterations):
                self._train_round(list(range(self.pop_size)), 1)
                self.warmup_done = it + 1
                checkpointer.step(self.state_dict, self.warmup_done)
                if callback is not None and callback(self):
                    stop = True
                    break
            if self.generation == 0:  # a checkpoint of a later generation has this step behind it
                self.evaluate_members()
                self.compute_fitness(total_timesteps)
                self._log_metrics(ref, known_pareto_front, {"phase": 1})
                logger.info("warm-up done at step %d; front %s", self.global_step, np.round(self.archive.evaluations, 1))
            while not stop and self.budget_used + batch * self.config.num_updates <= total_timesteps:
                self.run_generation(ref, known_pareto_front)
                checkpointer.step(self.state_dict, self.generation)
                stop = bool(callback is not None and callback(self))
            checkpointer.step(self.state_dict, 0, force=True)
        finally:
            self._bar.close()
            self._bar = None
            if self._pool is not None:
                self._pool.close()
                self._pool = None
        self.env.close()
        if self.log:
            self.close_wandb()

    _bar = None
    archived_policy_class = ArchivedPolicy  # what the archive holds (persistence rebuilds archives with it)
