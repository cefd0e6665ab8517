"""Evaluation of MOPPO policies as they were trained (thesis 5.2; fixes reference fact 6).

Policies see observations normalized with the training environment's statistics, frozen
while evaluating; rewards are the raw vector rewards, discounted with gamma. All policies and
episodes of one call run side by side with one batched forward pass per policy and step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np
import torch
from gymnasium.wrappers.utils import RunningMeanStd

OBS_CLIP = 10.0  # morl-baselines' MOPPO make_env clips normalized observations to [-10, 10]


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


def _find_normalizer(env: gym.Env) -> gym.wrappers.NormalizeObservation:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.NormalizeObservation):
            return env
        env = env.env
    raise ValueError("environment has no gymnasium NormalizeObservation wrapper")


def training_obs_stats(vector_env: gym.vector.SyncVectorEnv) -> ObservationStats:
    """Snapshot of the training observation statistics, pooled over the sub-environments.

    MOPPO's ``make_env`` gives each sub-environment its own NormalizeObservation; their running
    moments are merged (count-weighted, the parallel variance formula) into one frozen copy.
    """
    normalizers = [_find_normalizer(e) for e in vector_env.envs]
    first = normalizers[0].obs_rms
    pooled = RunningMeanStd(shape=first.mean.shape, dtype=np.float64)
    pooled.mean, pooled.var, pooled.count = first.mean.astype(np.float64), first.var.astype(np.float64), first.count
    for n in normalizers[1:]:
        pooled.update_from_moments(n.obs_rms.mean, n.obs_rms.var, n.obs_rms.count)
    return ObservationStats(pooled.mean.copy(), pooled.var.copy(), float(normalizers[0].epsilon))


def act(network: torch.nn.Module, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
    """Actions of a MOPPONet for a batch of (already normalized) observations, as a numpy array."""
    device = next(network.parameters(), torch.empty(0)).device
    with torch.no_grad():
        x = torch.as_tensor(obs, dtype=torch.float32, device=device)
        if deterministic:
            return network.actor_mean(x).cpu().numpy()
        return network.get_action_and_value(x)[0].cpu().numpy()


def evaluate_networks(
    networks: Sequence[torch.nn.Module],
    env_id: str,
    obs_stats: ObservationStats | None,
    num_episodes: int = 5,
    gamma: float = 0.99,
    seed: int = 0,
    deterministic: bool = True,
    env_kwargs: dict | None = None,
) -> np.ndarray:
    """Discounted raw vector returns of every network over ``num_episodes`` episodes; shape (P, E, m).

    ``obs_stats=None`` feeds raw observations (how morl-baselines' PGMORL evaluates). Episode e
    of every policy starts from ``reset(seed=seed + e)`` so policies are compared on the same
    initial states. Actions are clipped to the action space, as MOPPO's ClipAction does.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1; got {num_episodes}")
    P, E = len(networks), int(num_episodes)
    envs = [mo_gym.make(env_id, **(env_kwargs or {})) for _ in range(P * E)]
    low, high = envs[0].action_space.low, envs[0].action_space.high
    m = envs[0].unwrapped.reward_space.shape[0]
    obs = np.stack([env.reset(seed=seed + (j % E))[0] for j, env in enumerate(envs)]).astype(np.float64)
    returns = np.zeros((P * E, m))
    discount = np.ones(P * E)
    active = np.ones(P * E, dtype=bool)
    while active.any():
        x = obs if obs_stats is None else obs_stats.transform(obs)
        actions = np.zeros((P * E,) + envs[0].action_space.shape, dtype=np.float32)
        for p, net in enumerate(networks):
            rows = np.arange(p * E, (p + 1) * E)
            rows = rows[active[rows]]
            if rows.size:
                actions[rows] = act(net, x[rows], deterministic)
        for j in np.flatnonzero(active):
            o, r, terminated, truncated, _ = envs[j].step(np.clip(actions[j], low, high))
            returns[j] += discount[j] * np.asarray(r, dtype=np.float64)
            discount[j] *= gamma
            obs[j] = o
            if terminated or truncated:
                active[j] = False
    for env in envs:
        env.close()
    return returns.reshape(P, E, m)
