"""PGMORL-frozen with a configured learner: ConfiguredMOPPO members from a LearnerConfig, kept through PGMORL's
archive and offspring copies, the raw-scalarization weight, the stock members without a learner, and bad
learner values refused before any env is built."""

from __future__ import annotations

import math
import time

import mo_gymnasium
import numpy as np
import pytest
import torch
from morl_baselines.single_policy.ser import mo_ppo
from morl_baselines.single_policy.ser.mo_ppo import MOPPO, MOPPONet
from mo_gymnasium.wrappers import MONormalizeReward

import benchmarks.adapters
import benchmarks.adapters.pgmorl
from benchmarks.config import parse_overrides, resolve_algo, validate_spec
from benchmarks.runner import run_one, seed_everything
from emos_plugin.learner import LEARNER_PRESETS, ConfiguredMOPPO, LearnerNet
from tests.benchmark_helpers import ENV, task, tiny_env

# a fast zoo learner: its networks, log-std, gamma and coefficients, a 1-env x 64-step rollout, raw scalarization
FAST_ZOO = ["num_envs=1", "steps_per_iteration=64", "num_minibatches=4", "update_epochs=1",
            "learner.scalarization=raw", "learner.obs_clip=5"]


def build(name: str, sets=(), seed: int = 0, env=None):
    """The adapter of ``name`` with the tiny preset and ``--set NAME.X`` values (nothing trained)."""
    over = parse_overrides([f"{name}.{s}" for s in sets])
    spec = resolve_algo(name, "tiny", over)
    validate_spec(spec, over)
    seed_everything(seed)
    return benchmarks.adapters.make_adapter(spec, env or tiny_env(), seed)


def linear_widths(seq: torch.nn.Sequential) -> list[int]:
    return [m.out_features for m in seq if isinstance(m, torch.nn.Linear)]


def reward_sigma_by_hand(vector_env) -> np.ndarray:
    """sqrt(var + eps) of each objective's MONormalizeReward of a one-sub-env training env."""
    (env,) = vector_env.envs
    found = {}
    while hasattr(env, "env"):
        if isinstance(env, MONormalizeReward):
            found[env.idx] = math.sqrt(float(env.return_rms.var) + env.epsilon)
        env = env.env
    return np.array([found[j] for j in sorted(found)])


def assert_zoo_network(net) -> None:
    assert type(net) is LearnerNet
    assert linear_widths(net.actor_mean)[:-1] == [256, 256] and linear_widths(net.critic)[:-1] == [256, 256]
    assert any(isinstance(m, torch.nn.ReLU) for m in net.actor_mean) and not any(
        isinstance(m, torch.nn.Tanh) for m in net.modules())


def test_zoo_learner_members_are_configured_moppo_with_its_networks_and_coefficients():
    adapter = build("pgmorl-frozen@zoo-learner")
    a = adapter.agent
    assert adapter.learner.actor_hidden == (256, 256) and adapter.summary()["config"]["learner"]["gamma"] == 0.98
    assert len(a.agents) == a.pop_size == 4
    for m in a.agents:
        assert type(m) is ConfiguredMOPPO and m.learner == adapter.learner and m.envs is a.env
        assert_zoo_network(m.networks)
        assert torch.equal(m.networks.actor_logstd, torch.full_like(m.networks.actor_logstd, -2.0))
        w = m.networks.actor_mean[0].weight.detach()  # no orthogonal init: W^T W is not 2 I
        assert not torch.allclose(w.T @ w, 2 * torch.eye(w.shape[1]), atol=1e-3)
        assert m.gamma == 0.98 and m.optimizer.param_groups[0]["lr"] == pytest.approx(2.0633e-5)
        assert (m.clip_coef, m.update_epochs, m.steps_per_iteration, m.num_minibatches) == (0.1, 20, 512, 32)
        assert (m.gae_lambda, m.ent_coef, m.vf_coef, m.max_grad_norm) == (0.92, 4.01762e-4, 0.58096, 0.8)
    # the shared training env normalizes rewards at the training discount; the own evaluation uses the run's
    rewards = [w for e in a.env.envs for w in _chain(e) if isinstance(w, MONormalizeReward)]
    assert rewards and all(w.gamma == 0.98 for w in rewards)
    assert a.eval_gamma == tiny_env().gamma == 0.99
    assert (a.num_envs, a.steps_per_iteration) == (2, 512)  # the tiny preset's envs, the variant's rollout


def _chain(env):
    while hasattr(env, "env"):
        yield env
        env = env.env


EVAL_CALLS: list[dict] = []


def fake_returns(nets, env_id, stats, episodes, gamma, seed, deterministic):
    """(P, E, 2) returns that differ per policy and per call (seed), instead of rolling episodes out."""
    EVAL_CALLS.append({"gamma": gamma, "clip": stats.clip})
    k = seed // 10_000
    return np.array([[[10.0 + i + 5 * k, 20.0 - i + 3 * k]] * episodes for i in range(len(nets))])


@pytest.fixture(scope="module")
def generation():
    """A fast zoo-learner PGMORL-frozen after PGMORL's first evaluation, one iteration, its second evaluation, its
    task-weight selection (offspring copies) and one iteration of the offspring, with each scalarization weight
    MOPPO used recorded (evaluation returns faked: the slow tests below evaluate for real)."""
    from emos_plugin import evaluation

    mp = pytest.MonkeyPatch()
    mp.setattr(evaluation, "evaluate_networks", fake_returns)  # the frozen class binds it when built
    adapter = build("pgmorl-frozen@zoo-learner", FAST_ZOO)
    a = adapter.agent
    used = []
    original = MOPPO._MOPPO__compute_advantages

    def spy(self, next_obs, next_done):
        used.append((self, self.weights.detach().cpu().numpy().copy(), reward_sigma_by_hand(self.envs),
                     np.array(self.np_weights, dtype=np.float64)))
        return original(self, next_obs, next_done)

    mp.setattr(MOPPO, "_MOPPO__compute_advantages", spy)
    for w in (w for w in _chain(a.env.envs[0]) if isinstance(w, MONormalizeReward)):
        w.return_rms.var = np.array(9.0 if w.idx == 0 else 0.25)  # sigma far from uniform
    ref = np.array(tiny_env().ref_point)
    evals = [np.zeros(2) for _ in a.agents]
    a.start_time = time.time()
    a._PGMORL__eval_all_agents(None, evals, ref, add_to_prediction=False)
    a._PGMORL__train_all_agents(0, 4)
    a._PGMORL__eval_all_agents(None, evals, ref)
    parents = [(p, {k: v.clone() for k, v in p.networks.state_dict().items()}) for p in a.population.individuals]
    a._PGMORL__task_weight_selection(ref)
    offspring = [(c, {k: v.clone() for k, v in c.networks.state_dict().items()}) for c in a.agents]
    a._PGMORL__train_all_agents(1, 4)
    mp.undo()
    return {"adapter": adapter, "used": used, "parents": parents, "offspring": offspring}


def test_archive_and_offspring_copies_keep_the_learner(generation, monkeypatch):
    a, learner = generation["adapter"].agent, generation["adapter"].learner
    assert len(a.archive.individuals) > 0
    for copy in list(a.archive.individuals) + list(a.population.individuals):
        assert type(copy) is ConfiguredMOPPO and copy.learner == learner
        assert_zoo_network(copy.networks)
    assert all(copy.bench_obs_stats.clip == 5.0 for copy in a.archive.individuals)
    parents = generation["parents"]
    for child, state in generation["offspring"]:
        assert type(child) is ConfiguredMOPPO and child.learner == learner and child.envs is a.env
        assert_zoo_network(child.networks)
        assert all(child.networks is not p.networks for p, _ in parents)
        assert any(all(torch.equal(state[k], ps[k]) for k in state) for _, ps in parents)  # a population policy's copy
    assert a.member_obs_stats().clip == 5.0  # the frozen evaluation clips at the learner's obs_clip
    # and discounts with the run's gamma, not the learner's training gamma 0.98
    assert EVAL_CALLS and all(c == {"gamma": 0.99, "clip": 5.0} for c in EVAL_CALLS)
    # the benchmark's candidates: archive copies and current members, all at the learner's clip
    monkeypatch.setattr(benchmarks.adapters.pgmorl, "network_policies", lambda nets, stats: (nets, stats))
    (nets, stats), count = generation["adapter"].candidates()["frozen-obs"]
    assert count == len(a.archive.individuals) + len(a.agents) == len(stats)
    assert all(s.clip == 5.0 for s in stats)


def test_raw_scalarization_weight_is_the_effective_weight_of_the_members_normalizer(generation):
    used = generation["used"]
    n = len(generation["offspring"])
    assert len(used) == 2 * n  # warm-up members, then the offspring, one iteration each
    assert [u[0] for u in used[n:]] == [c for c, _ in generation["offspring"]]
    assert {tuple(u[3]) for u in used[n:]} != {tuple(u[3]) for u in used[:n]}  # the offspring's new weights
    for _, weight, sigma, nominal in used:
        expected = nominal * sigma / np.sum(nominal * sigma)  # effective_weight, by hand
        np.testing.assert_allclose(weight, expected, rtol=1e-6, atol=1e-7)
    assert any(not np.allclose(u[1], u[3] / u[3].sum(), atol=1e-4) for u in used)  # sigma not uniform


def test_prediction_model_records_the_nominal_weight_under_raw_scalarization(generation):
    a = generation["adapter"].agent
    recorded = np.array(a.predictor.used_weight)
    warmup = np.array([u[3] for u in generation["used"][:len(a.agents)]])
    np.testing.assert_array_equal(recorded[-len(a.agents):], warmup.astype(np.float32))
    assert not np.allclose(recorded[-len(a.agents):], np.array([u[1] for u in generation["used"][:len(a.agents)]]))


@pytest.mark.parametrize("name", ["pgmorl", "pgmorl-frozen"])
def test_without_a_learner_members_are_stock_moppo_with_morl_baselines_values(name):
    adapter = build(name, env=tiny_env())
    a = adapter.agent
    assert getattr(adapter, "learner", None) is None and adapter.summary() == {}
    assert not hasattr(a, "learner")
    for m in a.agents:
        assert type(m) is MOPPO and type(m.networks) is MOPPONet
        assert linear_widths(m.networks.actor_mean)[:-1] == [64, 64] == linear_widths(m.networks.critic)[:-1]
        assert any(isinstance(x, torch.nn.Tanh) for x in m.networks.actor_mean)
        assert torch.equal(m.networks.actor_logstd, torch.zeros_like(m.networks.actor_logstd))
        assert (m.learning_rate, m.clip_coef, m.ent_coef, m.vf_coef, m.max_grad_norm, m.gae_lambda) == \
            (3e-4, 0.2, 0.0, 0.5, 0.5, 0.95)
        assert m.gamma == a.gamma == 0.99 and not m.anneal_lr and m.target_kl is None


def test_tuned_with_empty_presets_draws_the_stock_networks(monkeypatch):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {})
    stock, tuned = build("pgmorl-frozen", seed=3).agent, build("pgmorl-frozen@tuned", seed=3).agent
    assert all(type(m) is ConfiguredMOPPO for m in tuned.agents) and all(type(m) is MOPPO for m in stock.agents)
    for s, t in zip(stock.agents, tuned.agents):
        assert s.networks.state_dict().keys() == t.networks.state_dict().keys()
        pairs = zip(s.networks.state_dict().values(), t.networks.state_dict().values())
        assert all(torch.equal(x, y) for x, y in pairs)
        np.testing.assert_array_equal(s.np_weights, t.np_weights)


@pytest.fixture
def no_env(monkeypatch):
    """Any env built from here on fails the test."""
    env = tiny_env()

    def refuse(*args, **kwargs):
        raise AssertionError("an env was built before the learner was checked")

    monkeypatch.setattr(mo_gymnasium, "make", refuse)
    monkeypatch.setattr(mo_ppo, "make_env", refuse)
    return env


@pytest.mark.parametrize("sets, message", [
    (["learner.activation=elu"], r"pgmorl-frozen@tuned: activation must be one of \['tanh', 'relu'\]; got 'elu'"),
    (["learner.width=3"], r"pgmorl-frozen@tuned: unknown learner field\(s\) \['width'\]"),
    (["learner.steps_per_iteration=512"],
     r"learner.steps_per_iteration = 512 contradicts PGMORL's argument steps_per_iteration = 64"),
    (["learner.critic_hidden=[32, 32]", "net_arch=[64, 64]"],
     r"learner.critic_hidden = \[32, 32\] contradicts PGMORL's argument net_arch = \[64, 64\]"),
    (["num_minibatches=1000"], r"num_minibatches must be <= num_envs x steps_per_iteration = 2 x 64 = 128"),
    (["learner=raw"], r"pgmorl-frozen@tuned: learner must be a table of emos_plugin.learner.LearnerConfig fields"),
])
def test_bad_learner_values_are_refused_before_any_env(sets, message, no_env):
    over = parse_overrides([f"pgmorl-frozen@tuned.{s}" for s in sets])
    spec = resolve_algo("pgmorl-frozen@tuned", "tiny", over)
    with pytest.raises(ValueError, match=message):
        validate_spec(spec, over)
    with pytest.raises(ValueError, match=message):
        benchmarks.adapters.make_adapter(spec, no_env, 0)


def test_pgmorl_as_launched_takes_no_learner(no_env):
    over = parse_overrides(["pgmorl.learner.scalarization=raw"])
    spec = resolve_algo("pgmorl", "tiny", over)
    with pytest.raises(ValueError, match=r"unknown parameter 'learner' of pgmorl \(--set pgmorl.learner\)"):
        validate_spec(spec, over)
    with pytest.raises(ValueError, match="pgmorl: PGMORL as morl-baselines launches it takes no learner"):
        benchmarks.adapters.make_adapter(spec, no_env, 0)


def test_agreeing_values_and_the_argument_winning_over_the_env_preset(monkeypatch):
    from benchmarks.adapters.pgmorl_learner import resolve_learner

    monkeypatch.setitem(LEARNER_PRESETS, ENV, {"steps_per_iteration": 1024, "update_epochs": 5, "ent_coef": 0.01})
    rest, learner = resolve_learner(ENV, {"pop_size": 6, "steps_per_iteration": 2048, "num_minibatches": 32,
                                          "learner": {"num_minibatches": 32, "gae_lambda": 0.9}})
    assert rest == {"pop_size": 6}
    assert (learner.steps_per_iteration, learner.update_epochs, learner.ent_coef) == (2048, 5, 0.01)
    assert (learner.num_minibatches, learner.gae_lambda) == (32, 0.9)
    assert resolve_learner(ENV, {"pop_size": 6}) == ({"pop_size": 6}, None)


@pytest.mark.slow
def test_tuned_with_empty_presets_is_the_pgmorl_frozen_run_at_seed_42(monkeypatch):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {})
    stock = run_one(task("pgmorl-frozen", steps=730, seed=42))
    tuned = run_one(task("pgmorl-frozen@tuned", steps=730, seed=42))
    assert stock["status"] == tuned["status"] == "finished", (stock.get("traceback"), tuned.get("traceback"))
    assert tuned["algo_summary"]["config"]["learner"]["steps_per_iteration"] == 64
    assert (stock["train_steps"], stock["eval_steps"]) == (tuned["train_steps"], tuned["eval_steps"])
    assert stock["final"]["frozen-obs"]["front"] == tuned["final"]["frozen-obs"]["front"]
    assert [e["hypervolume"] for e in stock["evaluations"]] == [e["hypervolume"] for e in tuned["evaluations"]]


@pytest.mark.slow
def test_zoo_learner_run_finishes_with_its_learner_recorded():
    over = parse_overrides([f"pgmorl-frozen@zoo-learner.{s}" for s in FAST_ZOO])
    rec = run_one(task("pgmorl-frozen@zoo-learner", steps=730, overrides=over))
    assert rec["status"] == "finished", rec.get("traceback")
    learner = rec["algo_summary"]["config"]["learner"]
    assert (learner["actor_hidden"], learner["scalarization"], learner["obs_clip"]) == ([256, 256], "raw", 5)
    assert rec["eval_steps"] > 0 and rec["train_steps"] >= 730 * 0.8


def test_zoo_learner_variant_gives_pgmorl_frozen_emos_s_learner_on_pgmorl_s_m1_steps():
    from benchmarks.adapters.pgmorl_learner import resolve_learner
    from benchmarks.config import emos_configs

    pg, emos = resolve_algo("pgmorl-frozen@zoo-learner", "m1"), resolve_algo("emos@zoo-learner", "m1")
    control = resolve_algo("moppo-indep@zoo-learner-training", "m1")
    learner = resolve_learner(ENV, pg.params)[1]
    assert learner == emos_configs(emos, ENV)[1] == emos_configs(control, ENV)[1]
    assert (learner.actor_hidden, learner.activation, learner.gamma, learner.steps_per_iteration) == \
        ((256, 256), "relu", 0.98, 512)
    # the table under the variant's pgmorl-frozen key is PGMORL-frozen's only
    assert (emos.params["warmup_iterations"], emos.params["evolutionary_iterations"]) == (40, 8)
    assert "pgmorl-frozen" not in emos.params and "pgmorl-frozen" not in pg.params
    stock = resolve_algo("pgmorl-frozen", "m1").params

    def steps(p, key):  # PGMORL's default rollout (4 x 2048) where a section sets none
        return p[key] * p["pop_size"] * p.get("num_envs", 4) * p.get("steps_per_iteration", 2048)
    for key in ("warmup_iterations", "evolutionary_iterations"):  # the same env steps per warm-up and generation
        assert steps(pg.params, key) == steps(stock, key)


def test_a_variant_table_of_a_base_must_be_a_table(tmp_path):
    (tmp_path / "algorithms.toml").write_text('[pgmorl]\n[variants.x]\nbase = ["emos", "pgmorl-frozen"]\n'
                                              '"pgmorl-frozen" = 3\n')
    with pytest.raises(ValueError, match="variant values under 'pgmorl-frozen' must be a table"):
        resolve_algo("pgmorl-frozen@x", config_dir=tmp_path)
    assert "pgmorl-frozen" not in resolve_algo("emos@x", config_dir=tmp_path).params
