"""How EMOS's members are trained and evaluated: in this process or on a worker pool (thesis Algorithm 1's
MOPPO updates and evaluations, :mod:`emos_plugin.workers`).

:class:`MemberExecution` is a mixin of :class:`~emos_plugin.emos.EMOS`: it runs training iterations of members
(:meth:`MemberExecution._train_round`: member after member in this process, or one
:class:`~emos_plugin.workers.TrainTask` per member on the pool) and evaluations (:meth:`MemberExecution.evaluate_members`),
and keeps their counters (``global_step``, ``eval_steps``, ``train_iterations``, ``evaluations_done``, ``timings``).
It reads the run's members (:mod:`emos_plugin.population`), env, configuration and pool from the instance.
"""

from __future__ import annotations

import contextlib
import io
import time
from typing import List, Optional

import numpy as np
import torch as th

from emos_plugin.evaluation import evaluate_networks
from emos_plugin.normalization import NormalizerState, ObservationStats, frozen_statistics
from emos_plugin.seeding import EVAL_SEEDS, SEED_SPACE, TRAIN_SEEDS, derived_seed, iteration_seeds
from emos_plugin.vecenv import counted_steps
from emos_plugin.workers import TrainTask, WorkerSpec, eval_tasks, merge_evaluations


class MemberExecution:
    """Training and evaluation of the members of an EMOS run (a mixin; see the module docstring)."""

    _bar = None
    _pool = None

    @property
    def normalizers(self) -> List[NormalizerState]:
        """Each member's normalizer moments (:attr:`Member.normalizer`): with ``member_normalizers`` its own,
        else a copy of the population's shared statistics as they are now (never stale)."""
        return [m.normalizer for m in self.members]

    def member_normalizer(self, i: int) -> NormalizerState:
        """Normalizer moments member ``i`` trains with: its own, or the population's shared ones (the training env's)."""
        return self.members[i].normalizer

    def member_obs_stats(self, i: int) -> ObservationStats:
        """Frozen observation statistics member ``i`` is evaluated with (its own training statistics)."""
        return self.members[i].obs_stats()

    def obs_stats(self) -> ObservationStats:
        """Frozen copy of the observation statistics currently in the training env (the shared ones without
        ``member_normalizers``; with it, those of the member trained last)."""
        return self.learner.obs_stats(NormalizerState.capture(self.env))

    @property
    def budget_used(self) -> int:
        """Env steps charged to ``total_timesteps``: training steps, plus the evaluation steps when
        ``budget_counts_evaluations``."""
        return int(self.global_step) + (int(self.eval_steps) if self.config.budget_counts_evaluations else 0)

    def _next_eval_seed(self) -> int:
        self.evaluations_done += 1
        if self.seed is None:
            return int(EVAL_SEEDS + self.np_random.integers(SEED_SPACE))
        return derived_seed(self.seed, EVAL_SEEDS, self.evaluations_done)

    def evaluate_members(self, members: Optional[List[int]] = None) -> np.ndarray:
        """Evaluate members (all by default), each with its own frozen training statistics; updates ``evaluations``.

        All members of one call share the evaluation seed (the same start states); evaluation steps are
        counted in ``eval_steps``. Every evaluated member is offered to the Pareto ``archive``.
        """
        members = list(range(len(self.members))) if members is None else list(members)
        t0 = time.perf_counter()
        norms = [self.members[i].normalizer for i in members]
        stats = [self.learner.obs_stats(n) for n in norms]
        seed = self._next_eval_seed()
        E, det = self.config.num_eval_episodes, self.config.deterministic_eval
        if self._pool is None:
            returns, lengths = evaluate_networks([self.members[i].network for i in members], self.env_id, stats, E,
                                                 self.gamma, seed, det, return_lengths=True, members=members,
                                                 horizon=self.config.eval_horizon)
        else:
            parts = eval_tasks([self.members[i].network.state_dict() for i in members], stats, E, self.workers,
                               self.gamma, seed, det, members, self.config.eval_horizon)
            returns, lengths = merge_evaluations(parts, self._pool.map("evaluate", [t for _, t in parts]),
                                                 len(members), E, self.reward_dim)
        self.eval_steps += int(lengths.sum())
        for row, i in enumerate(members):
            member = self.members[i]
            member.record_evaluation(returns[row], seed)
            policy = member.policy(stats[row], norms[row], self.global_step, self.gamma, self.action_space)
            self.archive.add(policy, member.evaluation.copy())
        self.timings["eval"] += time.perf_counter() - t0
        return self.evaluations[members]

    def _train_agent(self, i: int) -> None:
        """One MOPPO iteration of member ``i`` with its own normalizer moments (swapped in and out of the env).

        With ``fresh_starts`` the envs reset from a seed derived from (seed, iteration count); the
        learning rate anneals (``anneal_lr``) over the run's iterations, total_timesteps // batch.
        """
        member, cfg = self.members[i], self.config
        agent = member.learner
        agent.global_step = self.global_step
        if not member.shared:
            member.normalizer.apply(self.env)
        iteration = self.train_iterations
        if cfg.fresh_starts:
            agent.seed = None if self.seed is None else derived_seed(self.seed, TRAIN_SEEDS, iteration)
        self.train_iterations += 1
        max_iterations = max(1, self.total_timesteps // (self.steps_per_iteration * self.num_envs))
        before = self.env_steps()
        t0 = time.perf_counter()
        # action sampling: torch's stream seeded from (seed, run-wide iteration), as in a worker, so one seed gives
        # one run in process and on any pool; the caller's global torch stream is left as it was
        with th.random.fork_rng(devices=[]), contextlib.redirect_stdout(io.StringIO()):  # MOPPO.train prints its SPS
            if self.seed is not None:
                th.manual_seed(iteration_seeds(self.seed, iteration)[0])
            agent.train(self.start_time, self.train_iterations, max_iterations)
        self.timings["train"] += time.perf_counter() - t0
        if not member.shared:
            member.normalizer = NormalizerState.capture(self.env)
        taken = self.env_steps() - before
        self.global_step += taken
        if self._bar is not None:
            self._bar.update(taken)

    def _train_round(self, members: List[int], iterations: int, *, update_statistics: bool = True) -> None:
        """``iterations`` training iterations of each of ``members`` (Algorithm 1), one :class:`TrainTask` per member
        (run-wide iteration numbers interleaved member by member): run in this process on the members' own
        learners (:meth:`_run_inline`), or on the worker pool, the members side by side.

        ``update_statistics`` False trains with the normalizer moments frozen (the children's fine-tune with
        ``finetune_updates_statistics=False``): every member's moments, shared or its own, stay as they were."""
        members = [int(i) for i in members]
        if iterations <= 0 or not members:
            return
        base, n = self.train_iterations, len(members)
        max_iterations = max(1, self.total_timesteps // (self.steps_per_iteration * self.num_envs))
        tasks = [self.members[i].train_task([base + r * n + p for r in range(iterations)], max_iterations,
                                            self.global_step, self.start_time, update_statistics)
                 for p, i in enumerate(members)]
        if self._pool is None:
            self._run_inline(tasks)
            return
        self.train_iterations += iterations * n
        t0 = time.perf_counter()
        results = self._pool.map("train", tasks)
        self.timings["train"] += time.perf_counter() - t0
        for res in results:
            self.global_step += res.steps
            self.members[res.member].take_result(res, self.global_step)
            if self.log and res.logs:
                import wandb

                for row in res.logs:
                    wandb.log(row)
            if self._bar is not None:
                self._bar.update(res.steps)
        self.members[members[-1]].normalizer.apply(self.env)  # as after the last member's update in this process

    def _run_inline(self, tasks: List[TrainTask]) -> None:
        """Run ``tasks`` in this process: iteration r of every task in turn, on the member's own learner and the
        training env (:meth:`_train_agent`), so shared statistics move as Algorithm 1 interleaves the members."""
        for r in range(len(tasks[0].iterations)):
            for task in tasks:
                if task.iterations[r] != self.train_iterations:
                    raise RuntimeError(f"task of member {task.member} is at iteration {task.iterations[r]}, "
                                       f"the run at {self.train_iterations}")
                if task.update_statistics:
                    self._train_agent(task.member)
                else:
                    self._train_frozen(task.member)

    def _train_frozen(self, i: int) -> None:
        """:meth:`_train_agent` of member ``i`` on the training env with its normalizer moments frozen
        (:func:`~emos_plugin.normalization.frozen_statistics`, undone also on an exception): the member's moments,
        its own or the shared ones, are those it started with."""
        member = self.members[i]
        if not member.shared:
            member.normalizer.apply(self.env)
        with frozen_statistics(self.env):
            self._train_agent(i)
        if not member.shared:  # the entry state, written back on leaving the block
            member.normalizer = NormalizerState.capture(self.env)

    def _worker_spec(self) -> WorkerSpec:
        return WorkerSpec(self.env_id, self.seed, self.train_gamma, getattr(self, "experiment_name", "EMOS"),
                          self.config.fresh_starts, bool(self.log), self.learner.to_dict(),
                          self.config.env_stack)

    def env_steps(self) -> int:
        """Real environment steps taken by the training sub-environments of this process since construction."""
        return counted_steps(self.env)
