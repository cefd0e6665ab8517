"""One record per population member: its learner, normalizer state, lineage, evaluation and fitness (thesis 4.1).

A :class:`Member` holds everything that makes one member of EMOS's population: its learner (a
MOPPO agent: network, optimizer, weight), its normalizer moments (its own with
``member_normalizers``, else a view of the training env's shared statistics, read when asked, so
it can never be stale), the root of its lineage (thesis 4.3, ``crossover_mode="related"``), its
last evaluation (mean and per-episode returns, the evaluation's seed) and its fitness. It
snapshots and restores itself (a child rejected by hypervolume acceptance), takes a child's
parameters from a parent (:meth:`Member.clone_from`), turns into a worker's training task and
back, into a frozen :class:`ArchivedPolicy`, and into the plain checkpoint entry of
:mod:`emos_plugin.persistence` (:meth:`Member.to_state` / :meth:`Member.load_state`).

:func:`stacked` gives the population's arrays (``EMOS.evaluations``, ``EMOS.roots``, ...) as
read-only stacks of the members' fields; assigning a whole array writes each member's row.
This module imports neither EMOS nor persistence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
import torch as th
from torch.nn.utils import parameters_to_vector

from emos_plugin.evaluation import act
from emos_plugin.evolution import write_parameters
from emos_plugin.learner_protocol import Learner
from emos_plugin.normalization import NormalizerState, ObservationStats
from emos_plugin.workers import TrainResult, TrainTask


@dataclass
class ArchivedPolicy:
    """A policy of the Pareto archive: a copy of its network, the observation statistics it was evaluated with
    and the discount factor of the run.

    Implements morl-baselines' ``MOPolicy.eval(obs, w)`` (deterministic mean action on the
    normalized observation), so ``eval_mo`` / ``policy_evaluation_mo`` accept it directly.
    """

    network: th.nn.Module
    obs_stats: ObservationStats
    weights: np.ndarray
    global_step: int
    member: int
    gamma: float = 0.99
    action_low: Optional[np.ndarray] = None
    action_high: Optional[np.ndarray] = None
    reward_scale: Optional[np.ndarray] = None  # (m,) normalized-to-raw reward factors of its training statistics
    eval_seed: Optional[int] = None  # reset seed of episode 0 of the evaluation that archived it

    def eval(self, obs: np.ndarray, w: Optional[np.ndarray] = None) -> np.ndarray:
        """Action (float32 array) for one raw observation, clipped to the action bounds as in training."""
        a = act(self.network, self.obs_stats.transform(np.asarray(obs))[None])[0]
        if self.action_low is not None:
            a = np.clip(a, self.action_low, self.action_high).astype(np.float32)
        return a


def _np(t: Any) -> np.ndarray:
    if isinstance(t, th.Tensor):
        return t.numpy().copy()
    return np.asarray(t)


class Member:
    """Member ``index`` of the population (thesis 4.1): learner, normalizer, lineage root, evaluation, fitness.

    Args:
        index: the member's slot in the population (0-based).
        learner: its learner (:class:`emos_plugin.learner_protocol.Learner`; MOPPO by default).
        env: the training vector env; with ``own_normalizer`` None the member's normalizer is this
            env's (shared) statistics, read on every access.
        own_normalizer: the member's own moments (``member_normalizers``), or None (shared).
        num_episodes: episodes per evaluation (rows of ``episode_returns``).
        reward_dim: number of objectives m.
        obs_stats_of: the frozen observation statistics of normalizer moments (the run's
            :meth:`~emos_plugin.learner.LearnerConfig.obs_stats`, which applies its clip).
    """

    def __init__(self, index: int, learner: Learner, env: gym.vector.VectorEnv,
                 own_normalizer: Optional[NormalizerState], num_episodes: int, reward_dim: int,
                 obs_stats_of: Callable[[NormalizerState], ObservationStats]):
        self.index = int(index)
        self.learner = learner
        self._obs_stats_of = obs_stats_of
        self._env = env
        self._own = own_normalizer
        self.root = int(index)
        self.evaluation = np.zeros(reward_dim)
        self.episode_returns = np.zeros((num_episodes, reward_dim))
        self.eval_seed = 0
        self.fitness = 0.0

    # ------------------------------------------------------------------ learner
    @property
    def network(self) -> th.nn.Module:
        """The member's actor-critic (the learner's ``networks``)."""
        return self.learner.networks

    @property
    def weight(self) -> np.ndarray:
        """The member's (nominal) weight vector, float32 (m,)."""
        return self.learner.np_weights

    def set_weight(self, weight: np.ndarray) -> None:
        """Give the learner ``weight`` (float32); ``np_weights`` follows (MOPPO's ``change_weights`` leaves it stale)."""
        w = np.asarray(weight, dtype=np.float32)
        self.learner.change_weights(w)
        self.learner.np_weights = w

    def parameters(self) -> th.Tensor:
        """The network's parameters as one flat vector (a view: detach/clone before changing)."""
        return parameters_to_vector(self.learner.networks.parameters())

    def reset_optimizer(self) -> None:
        """A fresh Adam (MOPPO's eps) on the member's network, at the learner's learning rate."""
        self.learner.optimizer = th.optim.Adam(self.learner.networks.parameters(), lr=self.learner.learning_rate,
                                               eps=1e-5)

    # ------------------------------------------------------------------ normalizer
    @property
    def shared(self) -> bool:
        """Whether the member trains on the population's shared normalizer statistics (the training env's)."""
        return self._own is None

    @property
    def normalizer(self) -> NormalizerState:
        """The normalizer moments the member trains with: its own, or a copy of the shared ones as they are now."""
        return NormalizerState.capture(self._env) if self._own is None else self._own

    @normalizer.setter
    def normalizer(self, state: NormalizerState) -> None:
        if self._own is None:
            raise ValueError("a member on shared normalizer statistics has no own moments to set "
                             "(they are the training env's; member_normalizers=True gives each member its own)")
        self._own = state

    def obs_stats(self) -> ObservationStats:
        """Frozen observation statistics the member is evaluated with (its training statistics, the learner's clip)."""
        return self._obs_stats_of(self.normalizer)

    # ------------------------------------------------------------------ evaluation
    def record_evaluation(self, returns: np.ndarray, seed: int) -> None:
        """Store an evaluation: per-episode returns (E, m), their mean, and the seed of its episode 0."""
        self.episode_returns = np.array(returns, dtype=np.float64)
        self.evaluation = self.episode_returns.mean(axis=0)
        self.eval_seed = int(seed)

    def policy(self, obs_stats: ObservationStats, normalizer: NormalizerState, global_step: int, gamma: float,
               action_space: gym.spaces.Box) -> ArchivedPolicy:
        """The member as an :class:`ArchivedPolicy` of its last evaluation (network shared: the archive copies it)."""
        return ArchivedPolicy(self.network, obs_stats, self.weight.copy(), global_step, self.index, gamma,
                              np.asarray(action_space.low), np.asarray(action_space.high), normalizer.reward_scale(),
                              self.eval_seed)

    # ------------------------------------------------------------------ snapshots and children
    def snapshot(self) -> dict:
        """What makes the member (parameters, optimizer, weight, normalizer, root, evaluation), for :meth:`restore`."""
        return {"params": self.parameters().detach().clone(), "optimizer": self.learner.optimizer,
                "weight": self.weight.copy(), "normalizer": self.normalizer.copy(), "root": self.root,
                "evaluation": self.evaluation.copy(), "episodes": self.episode_returns.copy(),
                "eval_seed": self.eval_seed}

    def restore(self, snap: dict) -> None:
        """Put the member back to a :meth:`snapshot` (shared statistics are the env's, not restored)."""
        write_parameters(snap["params"], self.learner.networks.parameters())
        self.learner.optimizer = snap["optimizer"]
        self.set_weight(snap["weight"])
        if self._own is not None:
            self._own = snap["normalizer"]
        self.root = snap["root"]
        self.evaluation, self.episode_returns, self.eval_seed = snap["evaluation"], snap["episodes"], snap["eval_seed"]

    def clone_from(self, source: "Member", parameters: th.Tensor) -> None:
        """Become a child of ``source`` (Algorithm 3): ``parameters``, a fresh optimizer, ``source``'s lineage root
        and (own normalizers) a copy of its moments."""
        write_parameters(parameters, self.learner.networks.parameters())
        self.reset_optimizer()
        if self._own is not None:
            self._own = source.normalizer.copy()
        self.root = source.root

    # ------------------------------------------------------------------ worker tasks
    def train_task(self, iterations: list[int], max_iterations: int, global_step: int, start_time: float,
                   update_statistics: bool = True) -> TrainTask:
        """The member's training iterations as a worker task (tensors and plain values); ``update_statistics`` False
        trains with its normalizer moments frozen."""
        a = self.learner
        return TrainTask(self.index, a.networks.state_dict(), a.optimizer.state_dict(),
                         np.asarray(a.np_weights, dtype=np.float32), self.normalizer.to_list(), iterations,
                         max_iterations, global_step, start_time, a.np_random.bit_generator.state,
                         bool(update_statistics))

    def take_result(self, result: TrainResult, global_step: int) -> None:
        """Load a worker's :class:`TrainResult` of this member (network, optimizer, normalizer moments, generator)."""
        self.learner.networks.load_state_dict(result.network)
        self.learner.optimizer.load_state_dict(result.optimizer)
        self.normalizer = NormalizerState.from_list(result.normalizer)
        if result.rng_state is not None:
            self.learner.np_random.bit_generator.state = result.rng_state
        self.learner.global_step = global_step

    # ------------------------------------------------------------------ checkpoint entry
    def to_state(self) -> dict:
        """The member's checkpoint entry: network and optimizer state dicts, weight, step counter, normalizer
        moments (the shared ones in shared mode), lineage root and evaluation seed (numpy where arrays)."""
        a = self.learner
        return {"network": a.networks.state_dict(), "optimizer": a.optimizer.state_dict(),
                "weights": np.asarray(a.np_weights, dtype=np.float32), "global_step": int(a.global_step),
                "normalization": self.normalizer.to_list(), "root": self.root, "eval_seed": int(self.eval_seed)}

    def load_state(self, state: dict) -> None:
        """Inverse of :meth:`to_state` (a file without ``root`` / ``eval_seed`` keeps index / 0); the own normalizer
        is set from the entry, shared statistics are the env's (restored with it)."""
        a = self.learner
        a.networks.load_state_dict(state["network"])
        self.reset_optimizer()
        a.optimizer.load_state_dict(state["optimizer"])
        self.set_weight(_np(state["weights"]))
        a.global_step = state["global_step"]
        if self._own is not None:
            self._own = NormalizerState.from_list(state["normalization"]) if "normalization" in state \
                else NormalizerState.capture(self._env)
        self.root = int(state.get("root", self.index))
        self.eval_seed = int(state.get("eval_seed", 0))


def stacked(field: str, dtype: Any = np.float64, doc: str = "") -> property:
    """A property of an object with ``members``: the members' ``field`` stacked into a read-only array;
    assigning an array (one row per member) writes each member's ``field``."""

    def get(self) -> np.ndarray:
        out = np.array([getattr(m, field) for m in self.members], dtype=dtype)
        out.flags.writeable = False
        return out

    def put(self, value: Any) -> None:
        rows = np.asarray(value, dtype=dtype)
        if len(rows) != len(self.members):
            raise ValueError(f"{field}: expected {len(self.members)} rows (one per member), got {len(rows)}")
        for m, row in zip(self.members, rows):
            setattr(m, field, row.copy() if isinstance(row, np.ndarray) and row.ndim else row.item())

    return property(get, put, doc=doc or f"(P, ...) array of the members' ``{field}`` (read-only; assign whole).")
