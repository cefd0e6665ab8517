"""The benchmark's evaluation protocol against hand-computed returns, fronts and metrics."""

import gymnasium as gym
import numpy as np
import pytest

from benchmarks.protocol import (EnvPool, conditioned_policy, eval_weights, front_metrics, igd_to, network_policies,
                                 pareto_front, rollout)
from benchmarks.report import band
from benchmarks.tables import mean_ci


class ToyMOEnv(gym.Env):
    """Reward (1 + a, 2) per step for `length` steps; `a` is the clipped first action."""

    def __init__(self, length: int = 3):
        self.length = length
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gym.spaces.Box(-10, 10, (2,), np.float64)
        self.reward_space = gym.spaces.Box(-10, 10, (2,), np.float64)
        self.t = 0
        self.resets: list = []

    def reset(self, seed=None, options=None):
        self.t = 0
        self.resets.append(seed)
        return np.array([0.0, float(seed or 0)]), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t, 0.0]), np.array([1.0 + float(action[0]), 2.0]), self.t >= self.length, False, {}


def test_pareto_front_hand_computed():
    pts = np.array([[1, 2], [2, 1], [0, 0], [1, 1], [2, 1]], dtype=float)
    front = pareto_front(pts)
    assert sorted(map(tuple, front)) == [(1.0, 2.0), (2.0, 1.0)]
    assert pareto_front(np.zeros((0, 2))).shape[0] == 0


def test_front_metrics_hand_computed():
    pts = np.array([[1, 2], [2, 1], [0, 0], [1, 1]], dtype=float)
    m = front_metrics(pts, ref_point=[0.0, 0.0], num_eum_weights=2)
    # union of the boxes [0,1]x[0,2] and [0,2]x[0,1]: 2 + 2 - 1
    assert m["hypervolume"] == pytest.approx(3.0)
    # weights (1,0) and (0,1) (the two equally spaced weights): max utilities 2 and 2
    assert sorted(map(tuple, eval_weights(2, 2).round(6))) == [(0.0, 1.0), (1.0, 0.0)]
    assert m["eum"] == pytest.approx(2.0)
    # PGMORL sparsity: sum over objectives of squared gaps of the sorted front / (n - 1) = (1 + 1) / 1
    assert m["sparsity"] == pytest.approx(2.0)
    assert m["cardinality"] == 2
    with pytest.raises(ValueError, match="ref_point has 3 coordinates"):
        front_metrics(pts, ref_point=[0.0, 0.0, 0.0], num_eum_weights=2)


def test_igd_hand_computed():
    union = np.array([[0.0, 2.0], [2.0, 0.0]])
    # distances of the union points to the estimate {(0, 1)}: 1 and sqrt(5); mean
    assert igd_to(union, np.array([[0.0, 1.0]])) == pytest.approx((1 + np.sqrt(5)) / 2)
    assert igd_to(union, union) == pytest.approx(0.0)


def test_rollout_discounted_returns_and_seeds():
    pool = EnvPool(lambda: ToyMOEnv(length=3))
    actions = {0: 0.0, 1: 0.5, 2: 5.0}  # policy 2's action is clipped to 1

    def act(obs, index):
        return np.array([[actions[int(i)]] for i in index], dtype=np.float32)

    returns = rollout(act, 3, pool, num_episodes=2, gamma=0.5, seed=10)
    assert returns.shape == (3, 2, 2)
    disc = 1 + 0.5 + 0.25
    np.testing.assert_allclose(returns[0, :, 0], [disc, disc])
    np.testing.assert_allclose(returns[1, :, 0], [1.5 * disc] * 2)
    np.testing.assert_allclose(returns[2, :, 0], [2 * disc] * 2)
    np.testing.assert_allclose(returns[:, :, 1], 2 * disc)
    # episode e of every policy starts from seed + e
    assert [env.unwrapped.resets[-1] for env in pool.envs] == [10, 11, 10, 11, 10, 11]
    assert pool.count.steps == 3 * 2 * 3  # every step of every pooled env is counted


def test_conditioned_policy_uses_each_rows_weight():
    class Agent:
        def eval(self, obs, w):
            return (obs[:, :1] * 0 + w[:, :1]).numpy()

    w = np.array([[0.1, 0.9], [0.7, 0.3]])
    act = conditioned_policy(Agent(), w)
    out = act(np.zeros((3, 2)), np.array([1, 0, 1]))
    np.testing.assert_allclose(out[:, 0], [0.7, 0.1, 0.7], rtol=1e-6)


def test_network_policies_normalize_per_policy():
    import torch

    from emos_plugin.evaluation import ObservationStats

    class Net(torch.nn.Module):
        def actor_mean(self, x):
            return x[:, :1]

    stats = [None, ObservationStats(mean=np.array([1.0, 0.0]), var=np.array([4.0, 1.0]), epsilon=0.0)]
    act = network_policies([Net(), Net()], stats)
    out = act(np.array([[3.0, 0.0], [3.0, 0.0]]), np.array([0, 1]))
    np.testing.assert_allclose(out[:, 0], [3.0, 1.0])  # raw, then (3 - 1) / 2


def test_mean_ci_and_band():
    mean, half, n = mean_ci([1.0, 3.0])
    # t(0.975, 1) = 12.706; std = sqrt(2); half = 12.706 * sqrt(2) / sqrt(2)
    assert (mean, n) == (2.0, 2) and half == pytest.approx(12.7062, rel=1e-4)
    x, m, h = band([(np.array([0.0, 10.0]), np.array([0.0, 10.0])), (np.array([0.0, 5.0]), np.array([2.0, 7.0]))], 6)
    covered = np.isfinite(m)
    assert x[covered].max() == 5.0 and x.max() == 10.0  # values only where both seeds have data
    np.testing.assert_allclose(m[covered], (x[covered] + (2 + x[covered])) / 2)
    np.testing.assert_allclose(h[covered], 12.7062 * np.sqrt(2) / np.sqrt(2), rtol=1e-4)  # |diff| = 2 everywhere
