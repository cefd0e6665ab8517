"""The one evaluation protocol of the benchmark: batched discounted raw-reward rollouts, fronts and metrics."""

from __future__ import annotations

from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
from morl_baselines.common.pareto import filter_pareto_dominated
from morl_baselines.common.performance_indicators import cardinality, expected_utility, hypervolume, igd, sparsity
from morl_baselines.common.weights import equally_spaced_weights

from benchmarks.counting import StepCount, StepCounter

# act(obs, policy_index) -> actions: obs (N, obs_dim) raw observations of N running episodes,
# policy_index (N,) which of the evaluated policies each row belongs to.
BatchPolicy = Callable[[np.ndarray, np.ndarray], np.ndarray]
METRICS = ("hypervolume", "eum", "sparsity", "cardinality")


@lru_cache(maxsize=16)
def _weights(dim: int, n: int) -> tuple:
    return tuple(np.asarray(w, dtype=np.float64) for w in equally_spaced_weights(dim, n))


def eval_weights(dim: int, n: int) -> np.ndarray:
    """``n`` equally spaced weights of the ``dim``-simplex (morl-baselines' Riesz-energy set), shape (n, dim)."""
    return np.array(_weights(int(dim), int(n)))


class EnvPool:
    """Reusable evaluation envs of one id (creating MuJoCo envs is slow); ``count.steps`` counts their steps."""

    def __init__(self, make_env: Callable[[], object]):
        self.make_env = make_env
        self.envs: list = []
        self.count = StepCount()

    def get(self, n: int) -> list:
        """``n`` envs (created on first need)."""
        while len(self.envs) < n:
            self.envs.append(StepCounter(self.make_env(), self.count))
        return self.envs[:n]

    def close(self) -> None:
        """Close all envs."""
        for env in self.envs:
            env.close()
        self.envs = []


def check_horizons(horizons: Sequence[int]) -> tuple[int, ...]:
    """``horizons`` as sorted distinct ints; ``ValueError`` naming ``horizons`` unless each is an integer >= 1."""
    out = []
    for h in horizons:
        if isinstance(h, (bool, np.bool_)) or not isinstance(h, (int, np.integer)) or h < 1:
            raise ValueError(f"horizons must be integers >= 1 (environment steps); got {h!r} in {list(horizons)!r}")
        out.append(int(h))
    return tuple(sorted(set(out)))


class DiscountedReturns:
    """Discounted vector returns of ``n`` episodes fed one reward at a time, shape (n, m), and with ``horizons``
    the discounted return of each episode's first H rewards for each H (an episode shorter than H: its full return).

    A horizon-H return is the running return snapshot taken right after the episode's H-th reward, so it costs
    one dictionary look-up per step; rewards in the env's units, horizons in environment steps (integers >= 1).
    """

    def __init__(self, n: int, m: int, gamma: float, horizons: Sequence[int] = ()):
        self.gamma = float(gamma)
        self.full, self.discount = np.zeros((n, m)), np.ones(n)
        self._lengths = [0] * n  # python ints: the per-step update stays cheap
        self.horizons = check_horizons(horizons)
        self._slot = {h: k for k, h in enumerate(self.horizons)}
        self._cut = np.zeros((len(self.horizons), n, m))

    @property
    def lengths(self) -> np.ndarray:
        """Rewards added so far per episode (environment steps), shape (n,)."""
        return np.array(self._lengths, dtype=np.int64)

    def add(self, j: int, reward: np.ndarray) -> None:
        """Add the next reward of episode ``j`` (discounted by gamma^t, t its step index from 0)."""
        self.full[j] += self.discount[j] * np.asarray(reward, dtype=np.float64)
        self.discount[j] *= self.gamma
        t = self._lengths[j] = self._lengths[j] + 1
        k = self._slot.get(t)
        if k is not None:
            self._cut[k, j] = self.full[j]

    def truncated(self) -> dict[int, np.ndarray]:
        """Per horizon H, the discounted returns of the first H rewards of every episode, shape (n, m)."""
        short = self.lengths[:, None]
        return {h: np.where(short < h, self.full, self._cut[k]) for h, k in self._slot.items()}


def rollout(act: BatchPolicy, num_policies: int, pool: EnvPool, num_episodes: int, gamma: float,
            seed: int, horizons: Sequence[int] | None = None) -> np.ndarray | tuple[np.ndarray, dict[int, np.ndarray]]:
    """Discounted raw vector returns of ``num_policies`` policies x ``num_episodes`` episodes, shape (P, E, m).

    All P*E episodes run side by side, one ``act`` call per step; episode e of every policy starts
    from ``reset(seed=seed + e)``; actions are clipped to the action space. With ``horizons`` (environment
    steps, integers >= 1) also returns, per horizon H, the discounted returns of the first H rewards of the
    same episodes, shape (P, E, m) (an episode shorter than H: its full return): what an evaluation that stops
    every episode after H steps gives for a deterministic policy, without extra env steps.
    """
    if num_policies < 1 or num_episodes < 1:
        raise ValueError(f"num_policies and num_episodes must be >= 1; got {num_policies}, {num_episodes}")
    P, E = int(num_policies), int(num_episodes)
    acc_horizons = () if horizons is None else check_horizons(horizons)
    envs = pool.get(P * E)
    low, high = envs[0].action_space.low, envs[0].action_space.high
    m = envs[0].unwrapped.reward_space.shape[0]
    obs = np.stack([np.asarray(env.reset(seed=seed + (j % E))[0], dtype=np.float64) for j, env in enumerate(envs)])
    index = np.repeat(np.arange(P), E)
    acc = DiscountedReturns(P * E, m, gamma, acc_horizons)
    active = np.ones(P * E, dtype=bool)
    while active.any():
        rows = np.flatnonzero(active)
        actions = np.asarray(act(obs[rows], index[rows]), dtype=np.float32).reshape(len(rows), -1)
        for a, j in zip(actions, rows):
            o, r, terminated, truncated, _ = envs[j].step(np.clip(a, low, high))
            acc.add(j, r)
            obs[j] = o
            if terminated or truncated:
                active[j] = False
    returns = acc.full.reshape(P, E, -1)
    if horizons is None:
        return returns
    return returns, {h: cut.reshape(P, E, -1) for h, cut in acc.truncated().items()}


def pareto_front(points: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
    """Non-dominated subset (duplicates removed), shape (k, m); empty input gives shape (0, 0)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.size == 0:
        return np.zeros((0, pts.shape[1] if pts.ndim == 2 else 0))
    return np.asarray(filter_pareto_dominated(np.atleast_2d(pts)), dtype=np.float64)


def front_metrics(points: Sequence[np.ndarray] | np.ndarray, ref_point: Sequence[float], num_eum_weights: int) -> dict:
    """Hypervolume (w.r.t. ``ref_point``), EUM over equally spaced weights, sparsity and cardinality of the front."""
    ref = np.asarray(ref_point, dtype=np.float64)
    front = pareto_front(points)
    if front.shape[0] == 0:
        return {"hypervolume": 0.0, "eum": float("nan"), "sparsity": 0.0, "cardinality": 0}
    if front.shape[1] != ref.shape[0]:
        raise ValueError(f"ref_point has {ref.shape[0]} coordinates but the front has {front.shape[1]} objectives")
    pts = list(front)
    return {"hypervolume": float(hypervolume(ref, pts)),
            "eum": float(expected_utility(pts, list(eval_weights(ref.shape[0], num_eum_weights)))),
            "sparsity": float(sparsity(pts)), "cardinality": int(cardinality(pts))}


def igd_to(union_front: np.ndarray, front: np.ndarray) -> float:
    """Inverted generational distance of ``front`` to the reference ``union_front`` (lower is better)."""
    if len(front) == 0 or len(union_front) == 0:
        return float("nan")
    return float(igd(list(np.asarray(union_front)), list(np.asarray(front))))


def conditioned_policy(agent, weights: np.ndarray) -> BatchPolicy:
    """Batch policy of a weight-conditioned agent (CAPQL, GPI-LS): row i acts with ``weights[index[i]]``."""
    import torch as th

    w_all = th.as_tensor(np.asarray(weights), dtype=th.float32)

    def act(obs: np.ndarray, index: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return agent.eval(th.as_tensor(obs, dtype=th.float32), w_all[index])
    return act


def network_policies(networks: Sequence, stats: Sequence) -> BatchPolicy:
    """Batch policy of MOPPO networks; policy p normalizes observations with ``stats[p]`` (None = raw)."""
    from emos_plugin.evaluation import act as moppo_act

    def act(obs: np.ndarray, index: np.ndarray) -> np.ndarray:
        out = None
        for p in np.unique(index):
            rows = index == p
            x = obs[rows] if stats[p] is None else stats[p].transform(obs[rows])
            a = moppo_act(networks[p], x)
            if out is None:
                out = np.zeros((len(obs), a.shape[1]), dtype=np.float32)
            out[rows] = a
        return out
    return act


def sac_policies(actors: Sequence) -> BatchPolicy:
    """Batch policy of SAC actors (morl-baselines' MOSAC ``Actor``): policy p acts with the deterministic
    action ``tanh(mean) * action_scale + action_bias`` of ``actors[p]`` (``Actor.get_action``'s third
    output, computed without drawing from torch's random generator)."""
    import torch as th

    def act(obs: np.ndarray, index: np.ndarray) -> np.ndarray:
        out = None
        with th.no_grad():
            for p in np.unique(index):
                rows = index == p
                actor = actors[p]
                mean, _ = actor(th.as_tensor(obs[rows], dtype=th.float32))
                a = (th.tanh(mean) * actor.action_scale + actor.action_bias).numpy()
                if out is None:
                    out = np.zeros((len(obs), a.shape[1]), dtype=np.float32)
                out[rows] = a
        return out
    return act
