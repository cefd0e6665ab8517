"""A member's normalization state: the running moments of MOPPO's training wrappers, and their frozen view.

MOPPO's ``make_env`` wraps every training sub-environment in gymnasium's ``NormalizeObservation``
and one mo-gymnasium ``MONormalizeReward`` per objective (the "per-env" stack); the "vector" stack
of :mod:`emos_plugin.vecenv` holds one pooled set of the same moments for all sub-environments.
:class:`NormalizerState` holds those moments as plain numpy arrays (one entry per sub-environment,
or a single entry for the vector stack), can be swapped into and out of a vector env of either stack (:meth:`NormalizerState.apply`, :meth:`NormalizerState.capture`), and gives the frozen
observation normalization used to evaluate a policy (:meth:`NormalizerState.obs_stats`) and the
reward scales that turn a critic's normalized values into raw returns (:meth:`NormalizerState.reward_scale`).
:func:`frozen_statistics` trains on an env whose moments stay as they are (the children's fine-tune with
``finetune_updates_statistics=False``).
EMOS, evaluation, persistence and inference all use this module; it imports none of them.
"""

from __future__ import annotations

import contextlib
import copy
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.wrappers.utils import RunningMeanStd

from emos_plugin.vecenv import OBS_CLIP, vector_wrappers


@dataclass(frozen=True)
class ObservationStats:
    """Frozen observation normalization: clip((obs - mean) / sqrt(var + epsilon), -clip, clip)."""

    mean: np.ndarray
    var: np.ndarray
    epsilon: float = 1e-8
    clip: float = OBS_CLIP

    def transform(self, obs: np.ndarray) -> np.ndarray:
        """Normalize a batch (or a single) observation exactly as MOPPO's training wrappers do."""
        normed = np.float32((obs - self.mean) / np.sqrt(self.var + self.epsilon))
        return np.clip(normed, -self.clip, self.clip)

    def to_dict(self) -> dict:
        """Plain-array form (for checkpoints)."""
        return {"mean": np.asarray(self.mean), "var": np.asarray(self.var), "epsilon": self.epsilon, "clip": self.clip}


def _arr(x: Any) -> np.ndarray:
    """numpy copy of an array-like (numpy array, CPU tensor, number); 0-d stays 0-d."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.array(x, copy=True)


def _wrappers(env: gym.Env) -> tuple[gym.wrappers.NormalizeObservation, list]:
    from mo_gymnasium.wrappers import MONormalizeReward

    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(env)
        env = env.env
    obs = [w for w in chain if isinstance(w, gym.wrappers.NormalizeObservation)]
    rew = sorted((w for w in chain if isinstance(w, MONormalizeReward)), key=lambda w: w.idx)
    if len(obs) != 1:
        raise ValueError("a training sub-environment must have exactly one gymnasium NormalizeObservation wrapper")
    return obs[0], rew


def pooled_moments(means: Sequence[np.ndarray], variances: Sequence[np.ndarray], counts: Sequence[float]):
    """Count-weighted pooled (mean, var, count) of several running moments (the parallel variance formula)."""
    pooled = RunningMeanStd(shape=np.shape(means[0]), dtype=np.float64)
    pooled.mean = np.asarray(means[0], dtype=np.float64).copy()
    pooled.var = np.asarray(variances[0], dtype=np.float64).copy()
    pooled.count = float(counts[0])
    for m, v, c in zip(means[1:], variances[1:], counts[1:]):
        pooled.update_from_moments(np.asarray(m, dtype=np.float64), np.asarray(v, dtype=np.float64), float(c))
    return pooled.mean, pooled.var, pooled.count


@dataclass
class NormalizerState:
    """Observation and reward normalizer moments of the training sub-environments, one dict per sub-env.

    Each entry: ``obs_mean``, ``obs_var`` (obs_dim,), ``obs_count``, ``obs_epsilon`` and ``reward``, a
    list (one per objective, by ``idx``) of ``mean``, ``var``, ``count``, ``discounted_reward`` and
    ``epsilon`` of MONormalizeReward's running discounted return. A vector-level stack
    (:func:`emos_plugin.vecenv.make_vector_env`) gives one entry, its ``discounted_reward`` of shape
    (num_envs,) (one running return per sub-env); with one sub-env both stacks have the same layout.
    """

    envs: list[dict]

    @classmethod
    def capture(cls, vector_env: gym.vector.VectorEnv) -> "NormalizerState":
        """Copy of the moments currently held by ``vector_env``'s normalizers (either stack)."""
        vec = vector_wrappers(vector_env)
        if vec is not None:
            obs_n, rew_n = vec
            rms = rew_n.return_rms
            return cls([{
                "obs_mean": _arr(obs_n.obs_rms.mean), "obs_var": _arr(obs_n.obs_rms.var),
                "obs_count": float(obs_n.obs_rms.count), "obs_epsilon": float(obs_n.epsilon),
                "reward": [{"idx": j, "mean": _arr(rms.mean[j]), "var": _arr(rms.var[j]), "count": float(rms.count),
                            "discounted_reward": _arr(rew_n.accumulated_reward[:, j]), "epsilon": float(rew_n.epsilon)}
                           for j in range(rew_n.reward_dim)],
            }])
        out = []
        for env in vector_env.envs:
            obs_n, rew_n = _wrappers(env)
            out.append({
                "obs_mean": _arr(obs_n.obs_rms.mean), "obs_var": _arr(obs_n.obs_rms.var),
                "obs_count": float(obs_n.obs_rms.count), "obs_epsilon": float(obs_n.epsilon),
                "reward": [{"idx": int(w.idx), "mean": _arr(w.return_rms.mean), "var": _arr(w.return_rms.var),
                            "count": float(w.return_rms.count), "discounted_reward": _arr(w.discounted_reward),
                            "epsilon": float(w.epsilon)} for w in rew_n],
            })
        return cls(out)

    def apply(self, vector_env: gym.vector.VectorEnv) -> None:
        """Write these moments (copies) into ``vector_env``'s wrappers; the env then trains with them."""
        vec = vector_wrappers(vector_env)
        if vec is not None:
            self._apply_vector(*vec)
            return
        if len(self.envs) != len(vector_env.envs):
            raise ValueError(f"normalizer state has {len(self.envs)} sub-environments, the env {len(vector_env.envs)}")
        for env, s in zip(vector_env.envs, self.envs):
            obs_n, rew_n = _wrappers(env)
            obs_n.obs_rms.mean, obs_n.obs_rms.var = _arr(s["obs_mean"]), _arr(s["obs_var"])
            obs_n.obs_rms.count = s["obs_count"]
            if len(rew_n) != len(s["reward"]):
                raise ValueError(f"normalizer state has {len(s['reward'])} reward normalizers, the env {len(rew_n)}")
            for w, r in zip(rew_n, s["reward"]):
                w.return_rms.mean, w.return_rms.var = _arr(r["mean"]), _arr(r["var"])
                w.return_rms.count = r["count"]
                w.discounted_reward = _arr(r["discounted_reward"])

    def _apply_vector(self, obs_n, rew_n) -> None:
        if len(self.envs) != 1:
            raise ValueError(f"normalizer state has {len(self.envs)} sub-environments' moments (env_stack 'per-env'); "
                             "the env's stack is 'vector' (one pooled set)")
        s = self.envs[0]
        if len(s["reward"]) != rew_n.reward_dim:
            raise ValueError(f"normalizer state has {len(s['reward'])} reward normalizers, the env {rew_n.reward_dim}")
        n = rew_n.num_envs
        runs = [_arr(r["discounted_reward"]).reshape(-1) for r in s["reward"]]
        if any(r.size not in (1, n) for r in runs):
            raise ValueError(f"normalizer state's running returns have sizes {[r.size for r in runs]}, the env has "
                             f"{n} sub-environments")
        acc = np.stack([np.broadcast_to(r, (n,)) for r in runs], axis=1)
        obs_n.obs_rms.mean, obs_n.obs_rms.var = _arr(s["obs_mean"]), _arr(s["obs_var"])
        obs_n.obs_rms.count = s["obs_count"]
        rms = rew_n.return_rms
        rms.mean = np.array([float(r["mean"]) for r in s["reward"]])
        rms.var = np.array([float(r["var"]) for r in s["reward"]])
        rms.count = float(s["reward"][0]["count"])
        rew_n.accumulated_reward = np.array(acc, dtype=np.float64)

    def copy(self) -> "NormalizerState":
        """Deep copy (a child inherits its parent's state through this)."""
        return NormalizerState(copy.deepcopy(self.envs))

    def obs_stats(self) -> ObservationStats:
        """Frozen observation normalization, the sub-environments' moments pooled count-weighted."""
        mean, var, _ = pooled_moments([s["obs_mean"] for s in self.envs], [s["obs_var"] for s in self.envs],
                                      [s["obs_count"] for s in self.envs])
        return ObservationStats(mean.copy(), var.copy(), float(self.envs[0]["obs_epsilon"]))

    def reward_scale(self) -> np.ndarray:
        """(m,) factors from MOPPO's normalized rewards back to raw rewards: sqrt(pooled var + eps) per objective.

        MONormalizeReward divides reward j by the standard deviation of its running discounted return;
        a critic V(s) trained on normalized rewards times this factor estimates the raw discounted return.
        """
        m = len(self.envs[0]["reward"])
        scale = np.ones(m)
        for j in range(m):
            rs = [s["reward"][j] for s in self.envs]
            _, var, _ = pooled_moments([r["mean"] for r in rs], [r["var"] for r in rs], [r["count"] for r in rs])
            scale[j] = np.sqrt(float(var) + rs[0]["epsilon"])
        return scale

    def to_list(self) -> list[dict]:
        """Plain nested lists/dicts of numpy arrays and numbers (persistence turns them into tensors)."""
        return copy.deepcopy(self.envs)

    @classmethod
    def from_list(cls, envs: list[dict]) -> "NormalizerState":
        """Inverse of :meth:`to_list`; array-likes (numpy arrays or CPU tensors) become numpy arrays."""
        out = []
        for s in envs:
            out.append({"obs_mean": _arr(s["obs_mean"]), "obs_var": _arr(s["obs_var"]), "obs_count": float(s["obs_count"]),
                        "obs_epsilon": float(s["obs_epsilon"]),
                        "reward": [{"idx": int(r["idx"]), "mean": _arr(r["mean"]), "var": _arr(r["var"]),
                                    "count": float(r["count"]), "discounted_reward": _arr(r["discounted_reward"]),
                                    "epsilon": float(r["epsilon"])} for r in s["reward"]]})
        return cls(out)


def normalizer_wrappers(vector_env: gym.vector.VectorEnv) -> list:
    """Every wrapper of ``vector_env`` (either stack) that keeps running moments, each with an ``update_running_mean``
    flag: per sub-env its NormalizeObservation and MONormalizeReward wrappers, or the two vector-level normalizers."""
    vec = vector_wrappers(vector_env)
    if vec is not None:
        return list(vec)
    out: list = []
    for env in vector_env.envs:
        obs_n, rew_n = _wrappers(env)
        out += [obs_n, *rew_n]
    return out


@contextlib.contextmanager
def frozen_statistics(vector_env: gym.vector.VectorEnv) -> Iterator[NormalizerState]:
    """Within the block ``vector_env``'s normalizers normalize with their moments but do not update them
    (``update_running_mean = False`` on each); yields the :class:`NormalizerState` captured on entry.

    On leaving the block, also by an exception, every flag gets its value of before and the entry state is
    written back (the running discounted returns too, which step on while frozen), so the env's
    :class:`NormalizerState` is the one it had on entry.
    """
    wrappers = normalizer_wrappers(vector_env)
    flags = [bool(w.update_running_mean) for w in wrappers]
    state = NormalizerState.capture(vector_env)
    try:
        for w in wrappers:
            w.update_running_mean = False
        yield state
    finally:
        for w, flag in zip(wrappers, flags):
            w.update_running_mean = flag
        state.apply(vector_env)
