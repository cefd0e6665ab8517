"""LearnerConfig, its network and MOPPO, raw-unit scalarization, and their wiring into EMOS, workers, checkpoints."""

import numpy as np
import pytest
import torch

from emos_plugin import EMOS
from emos_plugin import learner as L
from emos_plugin import persistence as P
from emos_plugin.normalization import NormalizerState
from emos_plugin.workers import MemberWorker, TrainTask, WorkerSpec

ENV = "mo-hopper-2d-v4"
SMALL = dict(pop_size=3, num_envs=2, steps_per_iteration=16, num_minibatches=2, update_epochs=1, warmup_iterations=1,
             evolutionary_iterations=1, num_eval_episodes=1, log=False, progress_bar=False)


# ----------------------------------------------------------------------------------------- configuration
def test_defaults_are_morl_baselines_moppo():
    from morl_baselines.single_policy.ser.mo_ppo import MOPPO
    import inspect

    c = L.LearnerConfig()
    sig = inspect.signature(MOPPO.__init__).parameters
    for name in ("steps_per_iteration", "num_minibatches", "update_epochs", "learning_rate", "anneal_lr", "clip_coef",
                 "ent_coef", "vf_coef", "clip_vloss", "max_grad_norm", "norm_adv", "target_kl", "gae", "gae_lambda"):
        assert getattr(c, name) == sig[name].default, name
    assert (c.actor_hidden, c.critic_hidden, c.activation, c.log_std_init, c.ortho_init) == ((64, 64), (64, 64), "tanh", 0.0, True)
    assert (c.num_envs, c.obs_clip, c.reward_clip, c.scalarization, c.gamma) == (4, 10.0, 10.0, "normalized", None)


@pytest.mark.parametrize("field, value, message", [
    ("actor_hidden", [], r"actor_hidden must be a non-empty list of integer widths >= 1; got \[\]"),
    ("critic_hidden", [64, 0], r"critic_hidden must be a non-empty list"),
    ("activation", "elu", r"activation must be one of \['tanh', 'relu'\]; got 'elu'"),
    ("log_std_init", 3.0, r"log_std_init must be a number in \[-20.0, 2.0\]"),
    ("ortho_init", 1, r"ortho_init must be True or False"),
    ("num_envs", 0, r"num_envs must be an integer >= 1"),
    ("steps_per_iteration", 2.5, r"steps_per_iteration must be an integer >= 1"),
    ("update_epochs", 0, r"update_epochs must be an integer >= 1"),
    ("num_minibatches", 10**6, r"num_minibatches must be <= num_envs x steps_per_iteration = 4 x 2048 = 8192"),
    ("learning_rate", 0.0, r"learning_rate must be a number in \(0.0, 1.0\)"),
    ("anneal_floor", 0.0, r"anneal_floor must be a number in \(0.0, 1.0\]"),
    ("gamma", 1.5, r"gamma must be a number in \(0.0, 1.0\] or None"),
    ("gae_lambda", -0.1, r"gae_lambda must be a number in \[0.0, 1.0\]"),
    ("clip_coef", 0.0, r"clip_coef must be a number in \(0.0, 1.0\]"),
    ("ent_coef", -1.0, r"ent_coef must be a number in \[0.0, 1.0\]"),
    ("vf_coef", float("nan"), r"vf_coef must be a number in \[0.0, 10.0\]"),
    ("max_grad_norm", 0.0, r"max_grad_norm must be a number in \(0.0, 1000.0\]"),
    ("target_kl", 0.0, r"target_kl must be a number in \(0.0, 1.0\] or None"),
    ("obs_clip", -1.0, r"obs_clip must be a number in \(0.0, 1000000.0\] or None"),
    ("reward_clip", 0.0, r"reward_clip must be a number"),
    ("scalarization", "unit", r"scalarization must be one of \['normalized', 'raw'\]; got 'unit'"),
])
def test_bad_values_are_refused_naming_field_and_range(field, value, message):
    with pytest.raises(ValueError, match=message):
        L.LearnerConfig(**{field: value})


def test_one_step_minibatches_are_refused_with_norm_adv_only():
    # 2 x 8 = 16 steps in 16 minibatches: MOPPO's per-minibatch advantage std of one step is NaN
    assert torch.isnan(torch.tensor([0.5]).std())
    with pytest.raises(ValueError, match=r"num_minibatches must be <= num_envs x steps_per_iteration // 2 = 8 with "
                                         r"norm_adv .*got 16 for 2 x 8 steps"):
        L.LearnerConfig(num_envs=2, steps_per_iteration=8, num_minibatches=16)
    L.LearnerConfig(num_envs=2, steps_per_iteration=8, num_minibatches=8)  # 2-step minibatches
    L.LearnerConfig(num_envs=2, steps_per_iteration=8, num_minibatches=16, norm_adv=False)


def test_an_env_entry_with_small_given_sizes_is_refused_before_building(monkeypatch):
    """The hopper entry's 64 minibatches on a 2 x 32 rollout the caller gives: refused, not NaN updates."""
    import mo_gymnasium as mo_gym

    assert L.LEARNER_PRESETS["mo-hopper-2d-v4"]["num_minibatches"] == 64
    monkeypatch.setattr(mo_gym, "make", lambda *a, **k: pytest.fail("an env was built"))
    with pytest.raises(ValueError, match=r"num_minibatches must be <= num_envs x steps_per_iteration // 2 = 32"):
        EMOS("mo-hopper-2d-v4", pop_size=3, num_envs=2, steps_per_iteration=32, warmup_iterations=1)


def test_emos_refuses_a_bad_learner_before_building_anything(monkeypatch):
    import mo_gymnasium as mo_gym

    monkeypatch.setattr(mo_gym, "make", lambda *a, **k: pytest.fail("an env was built"))
    with pytest.raises(ValueError, match="scalarization must be one of"):
        EMOS(ENV, learner={"scalarization": "units"}, **SMALL)
    with pytest.raises(ValueError, match=r"unknown learner field\(s\) \['widths'\]"):
        EMOS(ENV, learner={"widths": [8]}, **SMALL)
    with pytest.raises(ValueError, match="warmup_iterations must be an integer >= 1"):
        EMOS(ENV, **{**SMALL, "warmup_iterations": 0})


def test_round_trip_through_plain_values():
    c = L.LearnerConfig(actor_hidden=[256, 256], critic_hidden=(128,), activation="relu", target_kl=0.02, gamma=0.98,
                        scalarization="raw")
    d = c.to_dict()
    assert d["actor_hidden"] == [256, 256] and d["critic_hidden"] == [128]
    assert L.LearnerConfig.from_dict(d) == c
    assert c.replace(learning_rate=1e-4).learning_rate == 1e-4 and c.replace().actor_hidden == (256, 256)


# ----------------------------------------------------------------------------------------- precedence, per-env presets
def test_learner_precedence_and_env_presets(monkeypatch):
    monkeypatch.setattr(L, "LEARNER_PRESETS", {"tuned-env": {"learning_rate": 5e-4, "activation": "relu"}})
    assert L.learner_for("unknown-env") == L.LearnerConfig()  # morl-baselines' values
    tuned = L.learner_for("tuned-env")
    assert (tuned.learning_rate, tuned.activation) == (5e-4, "relu")
    mixed = L.learner_for("tuned-env", {"activation": "tanh"}, learning_rate=1e-3, net_arch=[32])
    assert (mixed.learning_rate, mixed.activation, mixed.actor_hidden, mixed.critic_hidden) == (1e-3, "tanh", (32,), (32,))
    complete = L.learner_for("tuned-env", L.LearnerConfig(update_epochs=3))  # an instance is complete
    assert (complete.learning_rate, complete.activation, complete.update_epochs) == (3e-4, "tanh", 3)
    assert L.learner_for("tuned-env", None, learning_rate=None).learning_rate == 5e-4  # None: not given


def test_a_learner_name_picks_a_learner_whatever_the_env(monkeypatch):
    monkeypatch.setattr(L, "LEARNER_PRESETS", {"tuned-env": {"learning_rate": 5e-4, "activation": "relu"}})
    assert L.learner_for("tuned-env", "morl-baselines") == L.LearnerConfig()  # the preset does not apply
    other = L.learner_for("unknown-env", "tuned-env", update_epochs=3)  # another env's entry, explicit args win
    assert (other.learning_rate, other.activation, other.update_epochs) == (5e-4, "relu", 3)
    with pytest.raises(ValueError, match=r"learner must be 'morl-baselines' or an env of LEARNER_PRESETS "
                                         r"\(\['tuned-env'\]\); got 'zoo'"):
        L.learner_for("tuned-env", "zoo")


def test_emos_consults_the_env_preset_and_explicit_args_win(monkeypatch):
    monkeypatch.setattr(L, "LEARNER_PRESETS", {ENV: {"learning_rate": 5e-4, "update_epochs": 3}})
    agent = EMOS(ENV, seed=0, **{**SMALL, "update_epochs": None})
    assert (agent.learner.learning_rate, agent.learner.update_epochs) == (5e-4, 3)
    assert agent.agents[0].learning_rate == 5e-4 and agent.agents[0].update_epochs == 3
    explicit = EMOS(ENV, seed=0, learning_rate=1e-3, **{**SMALL, "update_epochs": None})
    assert explicit.learner.learning_rate == 1e-3 and explicit.agents[1].optimizer.param_groups[0]["lr"] == 1e-3
    assert explicit.learner.update_epochs == 3


# A filled env entry: several fields off morl-baselines' values (none of them sizes, so SMALL's sizes apply).
TUNED = {"learning_rate": 5e-4, "activation": "relu", "actor_hidden": [24, 24], "critic_hidden": [24, 24],
         "clip_coef": 0.1, "gae_lambda": 0.9, "ent_coef": 0.01}


def test_a_preset_that_names_a_learner_trains_with_it_whatever_the_env_entry(monkeypatch):
    from emos_plugin.config import PRESETS

    monkeypatch.setattr(L, "LEARNER_PRESETS", {"tuned-env": dict(TUNED)})
    tuned = L.LearnerConfig.from_dict({**L.LearnerConfig().to_dict(), **TUNED})
    assert L.learner_for("tuned-env", preset="thesis") == L.learner_for("tuned-env", "morl-baselines") \
        == L.LearnerConfig()
    for preset in ("default", "independent", None):  # no learner of their own: the env's entry
        assert L.learner_for("tuned-env", preset=preset) == tuned, preset
    assert set(PRESETS) >= {"default", "thesis", "independent"}
    # a dict goes on top of the preset's learner field by field; a name or a LearnerConfig wins over it
    on_thesis = L.learner_for("tuned-env", {"update_epochs": 3}, preset="thesis", learning_rate=1e-3)
    assert on_thesis == L.LearnerConfig(update_epochs=3, learning_rate=1e-3)
    assert L.learner_for("unknown-env", "tuned-env", preset="thesis") == tuned
    assert L.learner_for("tuned-env", L.LearnerConfig(update_epochs=3), preset="thesis") == \
        L.LearnerConfig(update_epochs=3)
    with pytest.raises(ValueError, match=r"preset must be one of \['default', 'thesis', 'independent'\]; got 'x'"):
        L.learner_for("tuned-env", preset="x")


def test_emos_thesis_preset_trains_morl_baselines_learner_under_a_filled_env_entry(monkeypatch):
    monkeypatch.setitem(L.LEARNER_PRESETS, ENV, dict(TUNED))
    sizes = {k: SMALL[k] for k in ("num_envs", "steps_per_iteration", "num_minibatches", "update_epochs")}
    thesis = EMOS(ENV, seed=0, preset="thesis", **SMALL)
    assert thesis.learner == L.learner_for(ENV, "morl-baselines", **sizes)
    assert thesis.learner.learning_rate == 3e-4 and thesis.agents[0].optimizer.param_groups[0]["lr"] == 3e-4
    default = EMOS(ENV, seed=0, **SMALL)  # the default preset takes the env's entry
    assert default.learner == L.LearnerConfig.from_dict({**L.LearnerConfig().to_dict(), **TUNED, **sizes})
    given = EMOS(ENV, seed=0, preset="thesis", learner={"learning_rate": 1e-3}, **SMALL)  # a dict on morl-baselines'
    assert given.learner == L.LearnerConfig.from_dict({**L.LearnerConfig().to_dict(), "learning_rate": 1e-3, **sizes})
    named = EMOS(ENV, seed=0, preset="thesis", learner=ENV, **SMALL)  # a learner name wins over the preset's
    assert named.learner == default.learner


def test_emos_builds_its_learners_and_env_from_the_config():
    import gymnasium as gym
    from mo_gymnasium.wrappers import MOClipReward, MONormalizeReward

    cfg = dict(actor_hidden=[32, 16], critic_hidden=[48], activation="relu", log_std_init=-1.0, ortho_init=False,
               gamma=0.9, clip_coef=0.1, normalize_reward=False, reward_clip=None, obs_clip=5.0)
    # the per-env stack: MOPPO's wrappers take a learner's normalization and clipping (the vector one refuses them)
    agent = EMOS(ENV, seed=0, gamma=0.99, learner=cfg, env_stack="per-env", **SMALL)
    a = agent.agents[2]
    assert isinstance(a, L.ConfiguredMOPPO) and isinstance(a.networks, L.LearnerNet)
    assert a.gamma == 0.9 and agent.gamma == 0.99 and a.clip_coef == 0.1  # training vs evaluation discount
    linears = [m for m in a.networks.actor_mean if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [32, 16, 3]
    assert any(isinstance(m, torch.nn.ReLU) for m in a.networks.critic)
    assert [m.out_features for m in a.networks.critic if isinstance(m, torch.nn.Linear)] == [48, 2]
    assert torch.all(a.networks.actor_logstd == -1.0)
    sub = agent.env.envs[0]
    chain = []
    while isinstance(sub, gym.Wrapper):
        chain.append(sub)
        sub = sub.env
    rew = [w for w in chain if isinstance(w, MONormalizeReward)]
    assert rew and all(w.gamma == 0.9 and not w.update_running_mean for w in rew)
    assert all(w.max_r == np.inf for w in chain if isinstance(w, MOClipReward))
    obs = [w for w in chain if isinstance(w, gym.wrappers.TransformObservation)][0]
    assert np.all(obs.func(np.full(11, 7.0)) == 5.0)
    assert agent.member_obs_stats(0).clip == 5.0


def test_network_init_follows_ortho_init():
    on = L.LearnerNet((11,), (3,), 2, L.LearnerConfig(actor_hidden=[16], critic_hidden=[16], activation="relu"))
    off = L.LearnerNet((11,), (3,), 2, L.LearnerConfig(actor_hidden=[16], critic_hidden=[16], ortho_init=False))
    w_on, w_off = on.critic[0].weight.detach(), off.critic[0].weight.detach()  # (16, 11): orthonormal columns x sqrt(2)
    assert torch.allclose(w_on.T @ w_on, 2 * torch.eye(11), atol=1e-5)
    assert not torch.allclose(w_off.T @ w_off, 2 * torch.eye(11), atol=1e-1)
    assert torch.all(on.critic[0].bias == 0)


# ----------------------------------------------------------------------------------------- scalarization
def _state(variances):
    """A 2-sub-env NormalizerState whose objective j has, in both sub-envs, mean 0, the given variance, count 10."""
    entry = {"obs_mean": np.zeros(11), "obs_var": np.ones(11), "obs_count": 10.0, "obs_epsilon": 1e-8,
             "reward": [{"idx": j, "mean": np.array(0.0), "var": np.array(v), "count": 10.0,
                         "discounted_reward": np.array([0.0]), "epsilon": 1e-8} for j, v in enumerate(variances)]}
    return NormalizerState([entry, NormalizerState.from_list([entry]).envs[0]])


def test_effective_weight_from_hand_set_sigma():
    sigma = _state([4.0, 100.0]).reward_scale()  # sqrt(4 + 1e-8), sqrt(100 + 1e-8)
    np.testing.assert_allclose(sigma, [2.0, 10.0], rtol=1e-8)
    # w * sigma = (0.5 * 2, 0.5 * 10) = (1, 5) -> (1/6, 5/6)
    np.testing.assert_allclose(L.effective_weight(np.array([0.5, 0.5]), sigma), [1 / 6, 5 / 6], rtol=1e-6)
    # (0.8 * 2, 0.2 * 10) = (1.6, 2) -> (1.6 / 3.6, 2 / 3.6)
    np.testing.assert_allclose(L.effective_weight(np.array([0.8, 0.2]), sigma), [1.6 / 3.6, 2 / 3.6], rtol=1e-6)


def test_sigma_pools_the_sub_environments():
    state = _state([1.0, 1.0])
    state.envs[1]["reward"][0].update(mean=np.array(2.0), var=np.array(3.0))
    for s in state.envs:
        s["reward"][0]["count"] = 1.0
    # pooled: (1 * 1 + 3 * 1 + (2 - 0)^2 * 1 * 1 / 2) / 2 = 3 -> sigma_0 = sqrt(3)
    np.testing.assert_allclose(state.reward_scale()[0], np.sqrt(3.0), rtol=1e-7)


def test_gap_weight_on_the_range_scale_becomes_a_raw_weight():
    # w . (x - low) / span with w = (0.5, 0.5), span = (10, 40): raw weight (0.05, 0.0125) -> (0.8, 0.2)
    np.testing.assert_allclose(L.raw_from_scaled(np.array([0.5, 0.5]), np.array([10.0, 40.0])), [0.8, 0.2])


def _vector_env(learner, gamma=0.99):
    return L.make_learner_env(ENV, 0, learner, gamma, stack="per-env")  # sub-envs' moments as _state builds them


def _advantages(agent, rewards, values):
    agent.batch.rewards[:] = torch.as_tensor(rewards, dtype=torch.float32)
    agent.batch.values[:] = torch.as_tensor(values, dtype=torch.float32)
    agent.batch.dones[:] = 0.0
    n = agent.num_envs
    obs = torch.zeros((n,) + agent.networks.obs_shape)
    _, adv = agent._MOPPO__compute_advantages(obs, torch.ones(n))  # episode ends after the batch
    return adv.numpy()


def test_scalarized_advantage_equals_the_raw_unit_one():
    cfg_raw = L.LearnerConfig(num_envs=2, steps_per_iteration=8, num_minibatches=2, scalarization="raw")
    cfg_norm = cfg_raw.replace(scalarization="normalized")
    env = _vector_env(cfg_raw)
    _state([4.0, 100.0]).apply(env)  # sigma = (2, 10)
    sigma = np.array([2.0, 10.0])
    w = np.array([0.5, 0.5], dtype=np.float32)
    rng = np.random.default_rng(0)
    raw_r, raw_v = rng.normal(size=(8, 2, 2)) * [1.0, 30.0], rng.normal(size=(8, 2, 2)) * [5.0, 100.0]
    net = L.LearnerNet((11,), (3,), 2, cfg_raw)
    raw_agent = L.build_learner(0, net, w, env, cfg_raw, 0.99, False, "cpu", 0, None)
    a_norm_units = _advantages(raw_agent, raw_r / sigma, raw_v / sigma)  # what MOPPO sees: normalized rewards
    ref_agent = L.build_learner(1, net, w, env, cfg_norm, 0.99, False, "cpu", 0, None)
    a_raw_units = _advantages(ref_agent, raw_r, raw_v)  # A_raw . w
    # A_norm . (w * sigma) / sum(w * sigma) = A_raw . w / sum(w * sigma); sum(w * sigma) = 6
    np.testing.assert_allclose(a_norm_units * 6.0, a_raw_units, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(raw_agent.weights.numpy(), [1 / 6, 5 / 6], rtol=1e-6)
    np.testing.assert_array_equal(raw_agent.np_weights, w)  # the nominal weight is kept
    # MOPPO's own scalarization of the normalized advantages is not the raw-unit one
    norm_agent = L.build_learner(2, net, w, env, cfg_norm, 0.99, False, "cpu", 0, None)
    plain = _advantages(norm_agent, raw_r / sigma, raw_v / sigma)
    assert not np.allclose(plain / np.abs(plain).max(), a_raw_units / np.abs(a_raw_units).max(), atol=1e-2)


def test_raw_scalarization_uses_the_member_statistics_after_the_rollout():
    cfg = L.LearnerConfig(num_envs=2, steps_per_iteration=32, num_minibatches=2, update_epochs=1, scalarization="raw")
    env = _vector_env(cfg)
    w = np.array([0.25, 0.75], dtype=np.float32)
    agent = L.build_learner(0, L.LearnerNet((11,), (3,), 2, cfg), w, env, cfg, 0.99, False, "cpu", 0, None)
    agent.train(0.0, 1, 10)
    sigma = NormalizerState.capture(env).reward_scale()  # the rollout moved the statistics; the update did not
    assert not np.allclose(sigma, 1.0)
    np.testing.assert_allclose(agent.weights.numpy(), L.effective_weight(w, sigma), rtol=1e-6)
    np.testing.assert_array_equal(agent.np_weights, w)


def test_worker_learner_takes_the_configuration():
    cfg = L.LearnerConfig(num_envs=2, steps_per_iteration=16, num_minibatches=2, update_epochs=1, scalarization="raw",
                          actor_hidden=[8], critic_hidden=[8])
    worker = MemberWorker(WorkerSpec(ENV, 0, 0.99, "EMOS", True, False, cfg.to_dict()))
    assert isinstance(worker.agent, L.ConfiguredMOPPO) and worker.agent.learner == cfg
    net = L.LearnerNet((11,), (3,), 2, cfg)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, eps=1e-5)
    w = np.array([0.5, 0.5], dtype=np.float32)
    task = TrainTask(0, net.state_dict(), opt.state_dict(), w, NormalizerState.capture(worker.env).to_list(), [0], 10)
    result = worker.train(task)
    sigma = NormalizerState.from_list(result.normalizer).reward_scale()
    np.testing.assert_allclose(worker.agent.weights.numpy(), L.effective_weight(w, sigma), rtol=1e-6)
    np.testing.assert_array_equal(worker.agent.np_weights, w)


def test_emos_under_raw_scalarization_hands_raw_gap_weights():
    agent = EMOS(ENV, seed=0, learner={"scalarization": "raw"}, **SMALL)
    agent.archive.evaluations = [np.array([0.0, 100.0]), np.array([10.0, 0.0])]
    agent.evaluations = np.array([[0.0, 100.0], [10.0, 0.0], [5.0, 50.0]])
    w, _ = agent.gap_target()
    # range-scaled gap normal (0.5, 0.5) over spans (10, 100): raw (0.05, 0.005) -> (10/11, 1/11)
    np.testing.assert_allclose(w, [10 / 11, 1 / 11])
    EMOS._set_weight(agent.agents[0], w)
    np.testing.assert_allclose(agent.agents[0].np_weights, w.astype(np.float32))


# ----------------------------------------------------------------------------------------- annealing
def test_annealed_learning_rate_never_reaches_zero():
    assert L.annealed_lr(1e-3, 1, 4, 0.01) == pytest.approx(1e-3)
    assert L.annealed_lr(1e-3, 3, 4, 0.01) == pytest.approx(0.5e-3)  # 1 - 2 / 4
    assert L.annealed_lr(1e-3, 5, 4, 0.01) == pytest.approx(1e-5)  # past the estimate: the floor, not 0
    assert L.annealed_lr(1e-3, 9, 4, 0.2) == pytest.approx(2e-4)


# ----------------------------------------------------------------------------------------- schedule
def test_schedule_is_derived_from_the_budget_unless_given():
    agent = EMOS(ENV, seed=0, pop_size=4, num_envs=4, steps_per_iteration=2048, log=False, progress_bar=False)
    assert agent.schedule(1_000_000) == (10, 2)  # 1M // (3 x 4 x 8192) = 10; 10 // 4 = 2
    assert agent.schedule(50_000_000) == (80, 20)  # PGMORL's values at most
    assert agent.schedule(40_000) == (1, 1)  # at least one iteration per member
    assert agent.warmup_steps_needed() == 4 * 8192  # before train: the smallest budget that runs
    given = EMOS(ENV, seed=0, warmup_iterations=80, evolutionary_iterations=5, log=False, progress_bar=False)
    assert given.schedule(1_000_000) == (80, 5)
    # the env's learner's iteration (its LEARNER_PRESETS entry, else morl-baselines' 4 x 2048): 80 x 4 members x batch
    need = 80 * 4 * L.learner_for(ENV).batch_size
    assert given.warmup_steps_needed() == need
    with pytest.raises(ValueError, match=rf"total_timesteps must be >= {need} for the warm-up \(warmup_iterations=80"):
        given.train(need - 1, ref_point=np.array([-100.0, -100.0]))
    with pytest.raises(ValueError, match=r"total_timesteps must be >= 32768 for the warm-up \(warmup_iterations=1"):
        agent.train(30_000, ref_point=np.array([-100.0, -100.0]))


@pytest.mark.slow
def test_a_default_schedule_runs_any_budget_of_one_iteration_per_member():
    kw = {k: v for k, v in SMALL.items() if k not in ("warmup_iterations", "evolutionary_iterations")}
    agent = EMOS(ENV, seed=0, **kw)
    batch = agent.num_envs * agent.steps_per_iteration
    agent.train(3 * batch * 7, ref_point=np.array([-100.0, -100.0]))  # a third: 2 warm-up iterations per member
    assert (agent.warmup_iterations, agent.evolutionary_iterations, agent.warmup_done) == (2, 1, 2)
    assert agent.generation >= 1


# ----------------------------------------------------------------------------------------- checkpoints
def test_checkpoint_stores_the_learner_and_old_checkpoints_load_with_todays_values(tmp_path):
    cfg = {"actor_hidden": [32], "critic_hidden": [24], "activation": "relu", "scalarization": "raw", "gamma": 0.9}
    agent = EMOS(ENV, seed=0, learner=cfg, **SMALL)
    path = agent.save(tmp_path / "c.pt")
    ckpt = P.read_checkpoint(path)
    assert ckpt["init_args"]["learner"] == agent.learner.to_dict() and "net_arch" not in ckpt["init_args"]
    loaded = EMOS.load(path)
    assert loaded.learner == agent.learner and isinstance(loaded.agents[0], L.ConfiguredMOPPO)
    assert P.member_networks(ckpt)[0].critic[0].out_features == 24
    for a, b in zip(agent.agents, loaded.agents):
        for x, y in zip(a.networks.parameters(), b.networks.parameters()):
            assert torch.equal(x, y)

    plain = EMOS(ENV, seed=1, learner="morl-baselines", **SMALL)  # the values checkpoints before LearnerConfig ran
    old = tmp_path / "old.pt"
    plain.save(old)

    def to_old_format(c):  # a checkpoint written before LearnerConfig: PGMORL's MOPPO arguments
        c["format_version"] = 2
        c["init_args"].pop("learner")
        c["init_args"].update(num_envs=2, steps_per_iteration=16, net_arch=[64, 64], num_minibatches=2, update_epochs=1,
                              learning_rate=3e-4, anneal_lr=False, clip_coef=0.2, ent_coef=0.0, vf_coef=0.5,
                              clip_vloss=True, max_grad_norm=0.5, norm_adv=True, target_kl=None, gae=True,
                              gae_lambda=0.95, warmup_iterations=1, evolutionary_iterations=1)

    payload = P.read_checkpoint(old)
    to_old_format(payload)
    torch.save(P.seal(payload), old)
    back = EMOS.load(old)
    assert back.learner == plain.learner == L.LearnerConfig(num_envs=2, steps_per_iteration=16, num_minibatches=2,
                                                            update_epochs=1)
    assert P.checkpoint_learner(P.read_checkpoint(old)) == plain.learner
    assert len(P.member_networks(P.read_checkpoint(old))) == 3


def test_a_copied_learner_keeps_its_configuration_and_nominal_weight():
    import copy

    cfg = L.LearnerConfig(num_envs=2, steps_per_iteration=8, num_minibatches=2, scalarization="raw", actor_hidden=[8])
    env = _vector_env(cfg)
    agent = L.build_learner(0, L.LearnerNet((11,), (3,), 2, cfg), np.array([0.3, 0.7]), env, cfg, 0.9, False, "cpu", 0, None)
    agent.global_step = 123
    twin = copy.deepcopy(agent)
    assert type(twin) is L.ConfiguredMOPPO and twin.learner == cfg and twin.gamma == 0.9 and twin.global_step == 123
    np.testing.assert_array_equal(twin.np_weights, agent.np_weights)
    assert twin.networks is not agent.networks and twin.envs is agent.envs
    for a, b in zip(agent.networks.parameters(), twin.networks.parameters()):
        assert torch.equal(a, b)
