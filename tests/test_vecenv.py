"""The vector-level env stack: batch normalization as gymnasium's vector wrappers compute it, the per-env
stack's numbers with one sub-env, normalizer state, real env steps, and the evaluation horizon."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector.vector_env import AutoresetMode, VectorEnv
from gymnasium.wrappers.utils import RunningMeanStd

from emos_plugin import EMOS
from emos_plugin.config import EMOSConfig
from emos_plugin.evaluation import evaluate_networks, truncation_horizon
from emos_plugin.normalization import NormalizerState
from emos_plugin.vecenv import (ClippedNormalizeObservation, MONormalizeRewardVector, counted_steps,
                                make_per_env_stack, make_training_env, make_vector_env)


class FakeVectorEnv(VectorEnv):
    """Replays fixed (T, n, ...) observation, reward and done arrays (next-step autoreset metadata)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, obs, rewards, terminated=None, truncated=None):
        self._obs, self._rew = np.asarray(obs, dtype=np.float64), np.asarray(rewards, dtype=np.float64)
        T, n = self._rew.shape[:2]
        self._term = np.zeros((T, n), bool) if terminated is None else np.asarray(terminated, bool)
        self._trunc = np.zeros((T, n), bool) if truncated is None else np.asarray(truncated, bool)
        self.num_envs, self.t = n, 0
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, self._obs.shape[2:], np.float64)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, n)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, n)
        if self._rew.ndim == 3:
            self.reward_space = gym.spaces.Box(-np.inf, np.inf, self._rew.shape[2:])

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return self._obs[0].copy(), {}

    def step(self, actions):
        self.t += 1
        k = self.t - 1
        return self._obs[self.t].copy(), self._rew[k].copy(), self._term[k].copy(), self._trunc[k].copy(), {}


def _sequence(T=30, n=3, m=2, d=4, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(T + 1, n, d)) * 5 + 2, rng.normal(size=(T, n, m)) * 3 + 1


def test_batch_normalization_equals_gymnasiums_vector_wrappers_on_the_same_batches():
    obs, rew = _sequence()
    T, n, m = rew.shape
    ours = MONormalizeRewardVector(ClippedNormalizeObservation(FakeVectorEnv(obs, rew), clip=1.5), gamma=0.9, clip=None)
    theirs_obs = gym.wrappers.vector.NormalizeObservation(FakeVectorEnv(obs, rew[:, :, 0]))
    theirs_rew = [gym.wrappers.vector.NormalizeReward(FakeVectorEnv(obs, rew[:, :, j]), gamma=0.9) for j in range(m)]
    o, _ = ours.reset()
    o2, _ = theirs_obs.reset()
    for env in theirs_rew:
        env.reset()
    np.testing.assert_allclose(o, np.clip(o2, -1.5, 1.5), rtol=1e-6)
    act = np.zeros((n, 1), np.float32)
    for _ in range(T):
        o, r, *_ = ours.step(act)
        o2, *_ = theirs_obs.step(act)
        np.testing.assert_allclose(o, np.clip(o2, -1.5, 1.5), rtol=1e-5, atol=1e-6)
        expected = np.stack([env.step(act)[1] for env in theirs_rew], axis=1)
        np.testing.assert_allclose(r, expected, rtol=1e-5)
    assert np.abs(o).max() == pytest.approx(1.5)  # the clip acted
    obs_n = ours.env
    np.testing.assert_allclose(obs_n.obs_rms.mean, theirs_obs.obs_rms.mean)
    np.testing.assert_allclose(ours.return_rms.var, [env.return_rms.var for env in theirs_rew], rtol=1e-5)


def test_discounted_returns_restart_with_each_episode_and_skip_the_autoreset_step():
    # 2 sub-envs, 1 objective, gamma 0.5; sub-env 0 terminates at step 2 (step 3 is its autoreset step)
    rew = np.array([[[1.0], [2.0]], [[3.0], [4.0]], [[0.0], [6.0]], [[8.0], [10.0]]])
    term = np.array([[0, 0], [1, 0], [0, 0], [0, 0]], bool)
    env = MONormalizeRewardVector(FakeVectorEnv(np.zeros((5, 2, 1)), rew, term), gamma=0.5, clip=2.0)
    env.reset()
    act = np.zeros((2, 1), np.float32)
    out = [env.step(act)[1] for _ in range(4)]
    # by hand: G after each step = [1, 2], [3.5, 5], [-, 8.5] (sub-env 0 skipped), [8, 14.25]
    rms = RunningMeanStd(shape=(1,))
    for batch in ([[1.0], [2.0]], [[3.5], [5.0]], [[8.5]], [[8.0], [14.25]]):
        rms.update(np.array(batch))
    np.testing.assert_allclose(env.return_rms.mean, rms.mean)
    np.testing.assert_allclose(env.return_rms.var, rms.var)
    assert env.return_rms.count == pytest.approx(1e-4 + 7)
    np.testing.assert_allclose(out[-1][:, 0], np.clip(np.array([8.0, 10.0]) / np.sqrt(rms.var + 1e-8), -2, 2), rtol=1e-6)


def test_with_one_sub_env_the_vector_stack_gives_the_per_env_stacks_numbers():
    per_env = make_per_env_stack("mo-hopper-2d-v4", 1, 3, 0.99)
    vector = make_vector_env("mo-hopper-2d-v4", 1, 3, 0.99)
    o1, _ = per_env.reset(seed=5)
    o2, _ = vector.reset(seed=5)
    np.testing.assert_allclose(o1, o2, rtol=1e-6)
    actions = np.random.default_rng(0).uniform(-1.5, 1.5, (300, 1, 3)).astype(np.float32)  # some out of bounds
    ends = 0
    for a in actions:
        s1, s2 = per_env.step(a), vector.step(a)
        np.testing.assert_allclose(s1[0], s2[0], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(s1[1], s2[1], rtol=1e-5, atol=1e-6)
        assert (s1[2], s1[3]) == (s2[2], s2[3])
        if "episode" in s1[4]:
            ends += 1
            for key in ("r", "dr", "l"):  # what MOPPO logs
                np.testing.assert_allclose(s1[4]["episode"][key], s2[4]["episode"][key], rtol=1e-5)
            np.testing.assert_array_equal(s1[4]["_episode"], s2[4]["_episode"])
    assert ends >= 3  # random actions end hopper episodes early: the restarts were compared too
    a, b = NormalizerState.capture(per_env), NormalizerState.capture(vector)
    np.testing.assert_allclose(a.obs_stats().mean, b.obs_stats().mean, rtol=1e-6)
    np.testing.assert_allclose(a.obs_stats().var, b.obs_stats().var, rtol=1e-6)
    np.testing.assert_allclose(a.reward_scale(), b.reward_scale(), rtol=1e-6)
    assert counted_steps(per_env) == counted_steps(vector) == 300 - ends


def test_normalizer_state_round_trip_on_the_vector_stack():
    env = make_vector_env("mo-hopper-2d-v4", 3, 0, 0.99)
    env.reset(seed=1)
    for a in np.random.default_rng(1).uniform(-1, 1, (50, 3, 3)):
        env.step(a)
    state = NormalizerState.capture(env)
    assert len(state.envs) == 1 and state.envs[0]["reward"][0]["discounted_reward"].shape == (3,)
    assert state.envs[0]["obs_count"] == pytest.approx(1e-4 + 3 * 52)  # 2 resets + 50 vector steps, 3 obs each
    restored = NormalizerState.from_list(state.to_list())
    fresh = make_vector_env("mo-hopper-2d-v4", 3, 0, 0.99)
    restored.apply(fresh)
    again = NormalizerState.capture(fresh)
    np.testing.assert_allclose(again.obs_stats().mean, state.obs_stats().mean)
    np.testing.assert_allclose(again.reward_scale(), state.reward_scale())
    np.testing.assert_allclose(again.envs[0]["reward"][1]["discounted_reward"], state.envs[0]["reward"][1]["discounted_reward"])
    # both envs now normalize the same transition the same way
    a = np.full((3, 3), 0.3)
    env.reset(seed=2)
    fresh.reset(seed=2)
    s1, s2 = env.step(a), fresh.step(a)
    np.testing.assert_allclose(s1[0], s2[0])
    np.testing.assert_allclose(s1[1], s2[1])
    with pytest.raises(ValueError, match="per-env"):
        NormalizerState.capture(make_per_env_stack("mo-hopper-2d-v4", 3, 0, 0.99)).apply(fresh)


@pytest.mark.slow
def test_vector_stack_members_share_or_own_normalizers_and_count_real_steps(tmp_path):
    kw = dict(num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1, num_minibatches=2,
              update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False, env_stack="vector")
    for member_normalizers in (False, True):
        agent = EMOS("mo-hopper-2d-v4", seed=4, member_normalizers=member_normalizers, **kw)
        assert all(a.envs is agent.env for a in agent.agents)
        base = agent.env.unwrapped
        counters = [_Counter(e) for e in base.envs]
        base.envs = counters
        agent.train(agent.warmup_steps_needed() + 2 * 128, ref_point=np.array([-100.0, -100.0]))
        assert agent.global_step == sum(c.steps for c in counters) == agent.env_steps()
        assert agent.global_step < agent.warmup_steps_needed() + 2 * 128 + 1
        states = [agent.member_normalizer(i) for i in range(agent.pop_size)]
        assert all(len(s.envs) == 1 for s in states)
        if member_normalizers:  # each member trained with its own moments: counts differ from the env's
            counts = {round(s.envs[0]["obs_count"]) for s in states}
            assert len(counts) > 1
        # evaluation used the members' frozen statistics
        policy = agent.archive.individuals[0]
        assert policy.obs_stats.mean.shape == (agent.observation_shape[0],)
        # a checkpoint keeps the stack and its moments (shared and per member)
        loaded = EMOS.load(agent.save(tmp_path / f"ckpt-{member_normalizers}.pt"))
        assert loaded.config.env_stack == "vector" and all(a.envs is loaded.env for a in loaded.agents)
        for i in range(agent.pop_size):
            np.testing.assert_array_equal(loaded.member_obs_stats(i).mean, agent.member_obs_stats(i).mean)
            np.testing.assert_array_equal(loaded.member_normalizer(i).reward_scale(), agent.member_normalizer(i).reward_scale())
        np.testing.assert_array_equal(NormalizerState.capture(loaded.env).obs_stats().var,
                                      NormalizerState.capture(agent.env).obs_stats().var)


class _Counter(gym.Wrapper):
    def __init__(self, env):
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        self.steps += 1
        return self.env.step(action)


def test_the_default_stack_is_vector_and_the_thesis_preset_keeps_per_env():
    from emos_plugin.config import preset_config
    from emos_plugin.learner import LearnerConfig, make_learner_env
    from emos_plugin.vecenv import vector_wrappers
    from emos_plugin.workers import WorkerSpec

    assert EMOSConfig().env_stack == "vector"
    assert preset_config("default", 4).env_stack == preset_config("independent", 4).env_stack == "vector"
    assert preset_config("thesis", 4).env_stack == "per-env"  # PGMORL's stack, as the thesis trained
    assert WorkerSpec("mo-hopper-2d-v4", 0, 0.99, "EMOS", True, False, {}).env_stack == "vector"
    assert vector_wrappers(make_learner_env("mo-hopper-2d-v4", 0, LearnerConfig(num_envs=2), 0.99)) is not None
    kw = dict(pop_size=3, num_envs=2, steps_per_iteration=64, log=False, progress_bar=False)
    default, thesis = EMOS("mo-hopper-2d-v4", seed=0, **kw), EMOS("mo-hopper-2d-v4", seed=0, preset="thesis", **kw)
    assert vector_wrappers(default.env) is not None and all(a.envs is default.env for a in default.agents)
    assert vector_wrappers(thesis.env) is None and len(thesis.env.envs) == 2  # MOPPO's wrappers per sub-env


def test_a_learner_the_vector_stack_cannot_apply_is_refused_before_wandb_or_an_env(monkeypatch):
    def opened(*args, **kwargs):
        raise AssertionError("wandb was set up")

    monkeypatch.setattr(EMOS, "setup_wandb", opened)
    with pytest.raises(ValueError, match=r"env_stack='vector' \(the default\) .*\['normalize_reward', 'reward_clip'\] "
                                         r"must keep their defaults there, or use env_stack='per-env'"):
        EMOS("mo-hopper-2d-v4", seed=0, learner={"normalize_reward": False, "reward_clip": None}, log=True)


def test_env_stack_and_eval_horizon_are_validated():
    with pytest.raises(ValueError, match="env_stack"):
        EMOSConfig(env_stack="async")
    with pytest.raises(ValueError, match="eval_horizon"):
        EMOSConfig(eval_horizon=0)
    with pytest.raises(ValueError, match="env_stack"):
        make_training_env("fast", "mo-hopper-2d-v4", 1, 0, 0.99)


# ----------------------------------------------------------------------------------------- evaluation horizon
class ConstantMOEnv(gym.Env):
    """Reward (1, 2) on every step, 10 steps per episode, observation 0."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.reward_space = gym.spaces.Box(0.0, 2.0, (2,))
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2), np.array([1.0, 2.0]), self.t >= 10, False, {}


class _Net(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.actor_mean = torch.nn.Linear(2, 1)


def test_evaluation_horizon_gives_the_hand_computed_truncated_discounted_return():
    gym.register("ConstantMO-v0", entry_point=ConstantMOEnv)
    try:
        ret, lengths = evaluate_networks([_Net(), _Net()], "ConstantMO-v0", None, 3, gamma=0.5, horizon=4,
                                         return_lengths=True)
        full, full_lengths = evaluate_networks([_Net()], "ConstantMO-v0", None, 1, gamma=0.5, return_lengths=True)
    finally:
        gym.registry.pop("ConstantMO-v0")
    # 1 + 0.5 + 0.25 + 0.125 = 1.875 per unit reward; the full 10 steps: (1 - 0.5^10) / 0.5 = 1.998046875
    np.testing.assert_allclose(ret, np.broadcast_to([1.875, 3.75], (2, 3, 2)))
    assert (lengths == 4).all() and (full_lengths == 10).all()
    np.testing.assert_allclose(full[0, 0], [1.998046875, 3.99609375])
    with pytest.raises(ValueError, match="horizon"):
        evaluate_networks([_Net()], "mo-hopper-2d-v4", None, 1, horizon=0)


def test_truncation_horizon_is_the_smallest_horizon_within_the_bound():
    h = truncation_horizon(0.99, 0.1, 1.0)
    assert h == 688  # ceil(log(0.1 * 0.01) / log(0.99)) = ceil(687.3)
    assert 0.99 ** h / 0.01 <= 0.1 < 0.99 ** (h - 1) / 0.01
    assert truncation_horizon(0.5, 0.25, 1.0) == 3  # 0.5^3 / 0.5 = 0.25
    assert math.isclose(0.5 ** 3 / 0.5, 0.25)
    with pytest.raises(ValueError, match="gamma"):
        truncation_horizon(1.0, 0.1, 1.0)
