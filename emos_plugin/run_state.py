"""An EMOS run as one plain payload (tensors and plain values) and back: what a checkpoint holds.

:class:`RunState` is a mixin of :class:`~emos_plugin.emos.EMOS`: :meth:`RunState.state_dict` gathers the
constructor arguments, the configuration, every member's entry (:meth:`emos_plugin.population.Member.to_state`),
the population's evaluations and fitness, the archive, the training env's normalizer moments, the progress
counters, the history and the random states; :meth:`RunState.load_state_dict` checks a payload against the
run's own (:func:`emos_plugin.persistence.check_fits`) and restores it. The files are
:mod:`emos_plugin.persistence`'s, which is given these payloads and never reads the run.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch as th

from emos_plugin import persistence as P


def _archived_to_plain(policy: Any, evaluation: np.ndarray) -> dict:
    entry = {"network": policy.network.state_dict(), "obs_stats": P._plain(policy.obs_stats.to_dict()),
             "evaluation": P._plain(np.asarray(evaluation, dtype=np.float64))}
    for f in dataclasses.fields(policy):
        if f.name not in ("network", "obs_stats"):
            entry[f.name] = P._plain(getattr(policy, f.name))
    return entry


class RunState:
    """The payload of a run's checkpoint, and its restore (a mixin; see the module docstring)."""

    def init_args(self) -> dict:
        """Constructor arguments as plain values (everything but logging/display); the learner's settings are its
        ``learner`` (:meth:`LearnerConfig.to_dict`), warm-up / generation lengths as given (None: from the budget)."""
        warmup, evolutionary = getattr(self, "_schedule_given", (self.warmup_iterations, self.evolutionary_iterations))
        return {
            "env_id": self.env_id, "origin": np.asarray(self.origin, dtype=float).tolist(),
            "pop_size": self.pop_size, "warmup_iterations": warmup, "evolutionary_iterations": evolutionary,
            "num_weight_candidates": self.num_weight_candidates, "num_performance_buffer": self.num_performance_buffer,
            "performance_buffer_size": self.performance_buffer_size, "min_weight": self.min_weight,
            "max_weight": self.max_weight, "delta_weight": self.delta_weight, "sparsity_coef": self.sparsity_coef,
            "gamma": self.gamma, "seed": self.seed, "device": str(self.device), "learner": self.learner.to_dict(),
        }

    def state_dict(self) -> dict:
        """Everything needed to rebuild the run and resume its training, as plain values and tensors."""
        space = self.action_space
        return {
            "format": P.CHECKPOINT_FORMAT, "format_version": P.FORMAT_VERSION, "versions": P.package_versions(),
            "init_args": self.init_args(), "emos_config": self.config.to_dict(),
            "spaces": {"obs_shape": list(self.observation_shape), "action_shape": list(space.shape),
                       "action_low": P._plain(np.asarray(space.low)), "action_high": P._plain(np.asarray(space.high)),
                       "reward_dim": int(self.reward_dim)},
            "preset": self.preset, P.LEARNER_KEY: P.learner_source(type(self)),
            "members": [{k: v if k in ("network", "optimizer") else P._plain(v) for k, v in m.to_state().items()}
                        for m in self.members],
            "evaluations": P._plain(np.asarray(self.evaluations, dtype=np.float64)),
            "episode_returns": P._plain(np.asarray(self.episode_returns, dtype=np.float64)),
            "fitness_values": P._plain(np.asarray(self.fitness_values, dtype=np.float64)),
            "novelty_values": P._plain(getattr(self, "novelty_values", None)),
            "omega": P._plain(getattr(self, "omega", None)),
            "archive": [_archived_to_plain(p, e) for p, e in zip(self.archive.individuals, self.archive.evaluations)],
            "env_statistics": P.env_statistics(self.env),
            "children": P._plain(self.children, arrays="list"),
            "progress": {"global_step": int(self.global_step), "generation": int(self.generation),
                         "warmup_done": int(getattr(self, "warmup_done", 0)), "eval_steps": int(self.eval_steps),
                         "train_iterations": int(self.train_iterations), "evaluations_done": int(self.evaluations_done),
                         "total_timesteps": getattr(self, "total_timesteps", None)},
            "history": P._plain(self.history, arrays="list"),
            "timings": P._plain(getattr(self, "timings", None)),
            "random": {**P.random_states(self.np_random),
                       "learners": [P._plain(m.learner.np_random.bit_generator.state) for m in self.members]},
        }

    def _archive_template(self) -> Any:
        """None for EMOS's own learner (archived networks are rebuilt as the checkpoint's LearnerNet); else a member's
        network, whose copies hold the archived states of another learner's networks."""
        return None if P.learner_source(type(self)) == P.DEFAULT_LEARNER else self.members[0].network

    def load_state_dict(self, ckpt: dict, allow_changes: bool = False) -> None:
        """Restore a checkpoint's payload (read by :func:`~emos_plugin.persistence.read_checkpoint`) in place.

        A payload whose members another class's ``make_learner`` built, or of other sizes or structure, is refused,
        one of other settings (seed, preset, EMOS configuration,
        constructor arguments) too unless ``allow_changes`` (then the differences are logged):
        :class:`~emos_plugin.persistence.CheckpointError`, before anything is restored.
        """
        P.check_fits(self.state_dict(), ckpt, allow_changes)
        P.restore_env_statistics(self.env, ckpt["env_statistics"])  # the shared statistics, before members read them
        for member, m in zip(self.members, ckpt["members"]):
            member.load_state(m)
        self.evaluations = P._np(ckpt["evaluations"])
        self.episode_returns = P._np(ckpt["episode_returns"])
        self.fitness_values = P._np(ckpt["fitness_values"])
        if ckpt.get("novelty_values") is not None:
            self.novelty_values = P._np(ckpt["novelty_values"])
        if ckpt.get("omega") is not None:
            self.omega = ckpt["omega"]
        policy_class = type(self).archived_policy_class
        names = {f.name for f in dataclasses.fields(policy_class)}
        self.archive.individuals, self.archive.evaluations = [], []
        for e in P.archive_entries(ckpt, self._archive_template()):
            kwargs = {k: (P._np(v) if isinstance(v, th.Tensor) else v) for k, v in e.items() if k in names}
            self.archive.individuals.append(policy_class(**kwargs))
            self.archive.evaluations.append(e["evaluation"])
        self.children = list(ckpt.get("children", []))
        prog = ckpt["progress"]
        self.eval_steps = int(prog.get("eval_steps", 0))
        self.train_iterations = int(prog.get("train_iterations", 0))
        self.evaluations_done = int(prog.get("evaluations_done", 0))
        self.global_step, self.generation, self.warmup_done = prog["global_step"], prog["generation"], prog["warmup_done"]
        if prog.get("total_timesteps") is not None:
            self.total_timesteps = prog["total_timesteps"]
        self.history = list(ckpt["history"])
        if ckpt.get("timings") is not None:
            self.timings = dict(ckpt["timings"])
        P.restore_random_states(self.np_random, ckpt["random"])
        P.restore_learner_states([m.learner for m in self.members], ckpt["random"].get("learners"))
