"""Evaluation with frozen training observation statistics (fixes reference fact 6)."""

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np
import pytest
import torch

from emos_plugin import EMOS
from emos_plugin.evaluation import ObservationStats, evaluate_networks, training_obs_stats

GAMMA = 0.99


@pytest.fixture(scope="module")
def trained():
    # the per-env stack: each sub-env's moments apart, pooled for evaluation (the vector stack pools them in training)
    agent = EMOS("mo-hopper-2d-v4", seed=0, num_envs=2, steps_per_iteration=512, num_minibatches=4,
                 update_epochs=2, log=False, progress_bar=False, env_stack="per-env")
    agent.start_time, agent.total_timesteps = 0.0, 4 * 2 * 512
    for _ in range(2):
        agent._train_agent(3)
    return agent


def _hand_built_episode(network, stats: ObservationStats, seed: int) -> np.ndarray:
    env = mo_gym.make("mo-hopper-2d-v4")
    env = gym.wrappers.ClipAction(env)
    env = gym.wrappers.NormalizeObservation(env)
    env.update_running_mean = False
    env.obs_rms.mean, env.obs_rms.var = stats.mean.copy(), stats.var.copy()
    env = gym.wrappers.TransformObservation(env, lambda o: np.clip(o, -10, 10), env.observation_space)
    obs, _ = env.reset(seed=seed)
    ret, disc, done = np.zeros(2), 1.0, False
    while not done:
        with torch.no_grad():
            a = network.actor_mean(torch.as_tensor(obs[None], dtype=torch.float32))[0].numpy()
        obs, r, term, trunc, _ = env.step(a)
        ret += disc * r
        disc *= GAMMA
        done = term or trunc
    return ret


def test_training_stats_are_pooled_over_sub_envs(trained):
    rms = []
    for e in trained.env.envs:  # walk down the wrapper chain to NormalizeObservation
        while not isinstance(e, gym.wrappers.NormalizeObservation):
            e = e.env
        rms.append(e.obs_rms)
    stats = training_obs_stats(trained.env)
    n = np.array([r.count for r in rms])
    mean = (n[0] * rms[0].mean + n[1] * rms[1].mean) / n.sum()
    delta = rms[1].mean - rms[0].mean
    var = (n[0] * rms[0].var + n[1] * rms[1].var + delta**2 * n[0] * n[1] / n.sum()) / n.sum()
    assert np.allclose(stats.mean, mean) and np.allclose(stats.var, var, rtol=1e-5)
    assert not np.allclose(stats.mean, 0.0)  # statistics were really collected


def test_frozen_evaluation_matches_hand_built_wrapper(trained):
    net, stats = trained.agents[3].networks, trained.obs_stats()
    ours = evaluate_networks([net], "mo-hopper-2d-v4", stats, num_episodes=2, gamma=GAMMA, seed=7)[0]
    for e in range(2):
        assert ours[e] == pytest.approx(_hand_built_episode(net, stats, 7 + e), rel=1e-4, abs=1e-3)


def test_frozen_evaluation_differs_from_raw_observations(trained):
    net, stats = trained.agents[3].networks, trained.obs_stats()
    frozen = evaluate_networks([net], "mo-hopper-2d-v4", stats, 2, GAMMA, seed=7)
    raw = evaluate_networks([net], "mo-hopper-2d-v4", None, 2, GAMMA, seed=7)
    assert not np.allclose(frozen, raw)


def test_evaluation_does_not_touch_training_statistics(trained):
    before = trained.obs_stats()
    trained.evaluate_members()
    after = trained.obs_stats()
    assert np.array_equal(before.mean, after.mean) and np.array_equal(before.var, after.var)


def test_batched_evaluation_equals_one_policy_at_a_time(trained):
    nets, stats = [a.networks for a in trained.agents], trained.obs_stats()
    together = evaluate_networks(nets, "mo-hopper-2d-v4", stats, 2, GAMMA, seed=11)
    alone = np.stack([evaluate_networks([n], "mo-hopper-2d-v4", stats, 2, GAMMA, seed=11)[0] for n in nets])
    assert together.shape == (4, 2, 2)
    assert np.allclose(together, alone)


def test_rewards_are_raw_and_discounted():
    class Zero(torch.nn.Module):
        def actor_mean(self, x):
            return torch.zeros(x.shape[0], 3)

    env = mo_gym.make("mo-hopper-2d-v4")
    env.reset(seed=5)
    ret, disc, done = np.zeros(2), 1.0, False
    while not done:
        _, r, term, trunc, _ = env.step(np.zeros(3, dtype=np.float32))
        ret += disc * r
        disc *= 0.9
        done = term or trunc
    ours = evaluate_networks([Zero()], "mo-hopper-2d-v4", None, 1, 0.9, seed=5)[0, 0]
    assert ours == pytest.approx(ret)
