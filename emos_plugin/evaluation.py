"""Evaluation of MOPPO policies as they were trained (thesis 5.2; fixes reference fact 6).

Policies see observations normalized with the training environment's statistics, frozen
while evaluating; rewards are the raw vector rewards, discounted with gamma. All policies and
episodes of one call run side by side with one batched forward pass per policy and step.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np
import torch

from emos_plugin.normalization import OBS_CLIP, NormalizerState, ObservationStats  # noqa: F401 (re-exported)
from emos_plugin.seeding import stream_seed


def training_obs_stats(vector_env: gym.vector.SyncVectorEnv) -> ObservationStats:
    """Snapshot of the training observation statistics currently in ``vector_env``, pooled over its sub-environments."""
    return NormalizerState.capture(vector_env).obs_stats()


def truncation_horizon(gamma: float, eps: float, r_max: float) -> int:
    """Smallest H with gamma^H r_max / (1 - gamma) <= eps: the steps after which a discounted return is
    known to within ``eps`` (absolute) when every reward component is bounded by ``r_max`` in magnitude.

    Bound: |sum_{t >= H} gamma^t r_t| <= r_max gamma^H / (1 - gamma), so H = ceil(log(eps (1 - gamma) / r_max)
    / log(gamma)); gamma in (0, 1), eps > 0, r_max > 0. Example: gamma 0.99, eps/r_max = 0.1 gives H = 688.
    """
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must lie in (0, 1) for a finite horizon; got {gamma!r}")
    if eps <= 0 or r_max <= 0:
        raise ValueError(f"eps and r_max must be > 0; got eps={eps!r}, r_max={r_max!r}")
    return max(1, math.ceil(math.log(eps * (1.0 - gamma) / r_max) / math.log(gamma)))


def act(network: torch.nn.Module, obs: np.ndarray, deterministic: bool = True,
        generator: torch.Generator | None = None) -> np.ndarray:
    """Actions of a MOPPONet for a batch of (already normalized) observations, as a numpy array.

    Not ``deterministic``: a sample of the Gaussian policy N(mean, exp(logstd)), drawn from ``generator``
    (a CPU generator) when given, else from torch's global generator (as MOPPO samples).
    """
    device = next(network.parameters(), torch.empty(0)).device
    with torch.no_grad():
        x = torch.as_tensor(obs, dtype=torch.float32, device=device)
        if deterministic:
            return network.actor_mean(x).cpu().numpy()
        if generator is None:
            return network.get_action_and_value(x)[0].cpu().numpy()
        mean = network.actor_mean(x)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype).to(device)
        return (mean + torch.exp(network.actor_logstd.expand_as(mean)) * noise).cpu().numpy()


def action_generator(seed: int, member: int) -> torch.Generator:
    """Generator of member ``member``'s sampled actions in the evaluation of seed ``seed`` (whoever evaluates it)."""
    return torch.Generator().manual_seed(stream_seed(seed, "eval_actions", member))


def evaluate_networks(
    networks: Sequence[torch.nn.Module],
    env_id: str,
    obs_stats: ObservationStats | Sequence[ObservationStats | None] | None,
    num_episodes: int = 5,
    gamma: float = 0.99,
    seed: int = 0,
    deterministic: bool = True,
    env_kwargs: dict | None = None,
    return_lengths: bool = False,
    members: Sequence[int] | None = None,
    horizon: Optional[int] = None,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Discounted raw vector returns of every network over ``num_episodes`` episodes; shape (P, E, m).

    ``obs_stats`` is one frozen normalization for all networks or a sequence of one per network;
    None feeds raw observations (how morl-baselines' PGMORL evaluates). Episode e of every policy
    starts from ``reset(seed=seed + e)`` so policies are compared on the same initial states.
    Actions are clipped to the action space, as MOPPO's ClipAction does. With ``return_lengths``
    also returns the (P, E) episode lengths (environment steps). Not ``deterministic``, network p samples
    its actions from :func:`action_generator` of (``seed``, ``members[p]``) (default ``members``: 0..P-1),
    so a member's returns do not depend on the other networks of the call. ``horizon`` (>= 1) ends every episode
    after at most that many steps (the discounted return of its first ``horizon`` rewards; see
    :func:`truncation_horizon` for the error bound); None runs every episode to its end.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1; got {num_episodes}")
    if horizon is not None and (isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1):
        raise ValueError(f"horizon must be None or an integer >= 1; got {horizon!r}")
    P, E = len(networks), int(num_episodes)
    stats = list(obs_stats) if isinstance(obs_stats, (list, tuple)) else [obs_stats] * P
    if len(stats) != P:
        raise ValueError(f"obs_stats must be one statistics object or one per network ({P}); got {len(stats)}")
    ids = list(range(P)) if members is None else [int(k) for k in members]
    if len(ids) != P:
        raise ValueError(f"members must name one member per network ({P}); got {len(ids)}")
    gens = [None] * P if deterministic else [action_generator(seed, k) for k in ids]
    envs = [mo_gym.make(env_id, **(env_kwargs or {})) for _ in range(P * E)]
    low, high = envs[0].action_space.low, envs[0].action_space.high
    m = envs[0].unwrapped.reward_space.shape[0]
    obs = np.stack([env.reset(seed=seed + (j % E))[0] for j, env in enumerate(envs)]).astype(np.float64)
    returns = np.zeros((P * E, m))
    lengths = np.zeros(P * E, dtype=np.int64)
    discount = np.ones(P * E)
    active = np.ones(P * E, dtype=bool)
    while active.any():
        actions = np.zeros((P * E,) + envs[0].action_space.shape, dtype=np.float32)
        for p, net in enumerate(networks):
            rows = np.arange(p * E, (p + 1) * E)
            rows = rows[active[rows]]
            if rows.size:
                x = obs[rows] if stats[p] is None else stats[p].transform(obs[rows])
                actions[rows] = act(net, x, deterministic, gens[p])
        for j in np.flatnonzero(active):
            o, r, terminated, truncated, _ = envs[j].step(np.clip(actions[j], low, high))
            returns[j] += discount[j] * np.asarray(r, dtype=np.float64)
            discount[j] *= gamma
            lengths[j] += 1
            obs[j] = o
            if terminated or truncated or (horizon is not None and lengths[j] >= horizon):
                active[j] = False
    for env in envs:
        env.close()
    if return_lengths:
        return returns.reshape(P, E, m), lengths.reshape(P, E)
    return returns.reshape(P, E, m)
