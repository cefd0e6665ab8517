"""PopulationPolicy: every strategy picks the right member on hand-built populations; schedules, dwell
time, observation transforms, eval_mo / policy_evaluation_mo on a trained population; bad arguments."""

import mo_gymnasium as mo_gym
import numpy as np
import pytest
import torch
from morl_baselines.common.evaluation import eval_mo, policy_evaluation_mo

from emos_plugin import EMOS
from emos_plugin.evaluation import ObservationStats
from emos_plugin.inference import (Member, Population, PopulationPolicy, critic_choice, parse_schedule,
                                   piecewise_schedule, preference_choice, regret_choice, rollout, uncertainty_choice)

EVALS = np.array([[10.0, 0.0], [6.0, 6.0], [0.0, 10.0]])
IDENTITY = ObservationStats(np.zeros(2), np.ones(2) - 1e-8)


class _Const(torch.nn.Module):
    def __init__(self, out):
        super().__init__()
        self.out = torch.as_tensor(out, dtype=torch.float32)

    def forward(self, x):
        return self.out.expand(x.shape[0], -1)


class _Identity(torch.nn.Module):
    def forward(self, x):
        return x


class FakeNet(torch.nn.Module):
    """Actor = constant action (or the normalized observation itself); critic = value_fn(normalized obs)."""

    def __init__(self, action=None, value_fn=None):
        super().__init__()
        self.actor_mean = _Identity() if action is None else _Const(action)
        self.value_fn = value_fn or (lambda x: torch.zeros(x.shape[0], 2))

    def get_value(self, x):
        return self.value_fn(x)


def hand_population(value_fns=None, evals=EVALS, scale=(1.0, 1.0), stats=IDENTITY, actions=None):
    n = len(evals)
    value_fns = value_fns or [None] * n
    actions = actions or [[float(i)] * 2 for i in range(n)]  # member i acts (i, i): the action names the actor
    members = [Member(FakeNet(actions[i], value_fns[i]), stats, np.asarray(evals[i], float), np.ones(2) / 2, f"m{i}")
               for i in range(n)]
    return Population(members, "mo-hopper-2d-v4", 0.99, np.asarray(scale, float), np.full(2, -10.0), np.full(2, 10.0))


# ------------------------------------------------------------------ pure strategy functions
@pytest.mark.parametrize("w,expected", [((1, 0), 0), ((0.5, 0.5), 1), ((0, 1), 2), ((0.7, 0.3), 0), ((0.3, 0.7), 2)])
def test_preference_choice(w, expected):
    assert preference_choice(EVALS, np.array(w, float)) == expected


@pytest.mark.parametrize("target,expected", [((0, 10), 2), ((6, 6), 1), ((12, 1), 0), ((100, 100), 1)])
def test_regret_choice_picks_closest_to_target(target, expected):
    assert regret_choice(EVALS, np.array(target, float)) == expected


def test_uncertainty_choice_trades_regret_against_variance():
    target = np.array([10.0, 0.0])
    assert uncertainty_choice(EVALS, target, alpha=0.0) == 0  # pure regret: closest to the target
    assert uncertainty_choice(EVALS, target, alpha=1.0) == 1  # pure uncertainty: the balanced member
    # thesis score S = -(1 - a) R - a Var, computed by hand for a = 0.05
    r = np.linalg.norm(EVALS - target, axis=1)
    s = -0.95 * r - 0.05 * EVALS.var(axis=1)
    assert uncertainty_choice(EVALS, target, alpha=0.05) == int(np.argmax(s))


def test_critic_choice():
    values = np.array([[1.0, 5.0], [4.0, 0.0]])
    assert critic_choice(values, np.array([0.5, 0.5])) == 0
    assert critic_choice(values, np.array([1.0, 0.0])) == 1


def test_piecewise_schedule_and_parser():
    s = piecewise_schedule([(0, (1, 0)), (5, (0, 1))])
    assert s(0).tolist() == [1, 0] and s(4).tolist() == [1, 0] and s(5).tolist() == [0, 1] and s(99).tolist() == [0, 1]
    p = parse_schedule("0:0.9,0.1; 3:0.2,0.8")
    assert p(2).tolist() == [0.9, 0.1] and p(3).tolist() == [0.2, 0.8]
    with pytest.raises(ValueError, match="breakpoint at step 0"):
        piecewise_schedule([(2, (1, 0))])
    with pytest.raises(ValueError, match="STEP:W1,W2"):
        parse_schedule("0=1,0")


# ------------------------------------------------------------------ PopulationPolicy on hand-built populations
def test_preference_policy_acts_with_the_chosen_member():
    obs = np.zeros(2)
    for w, expected in [((1, 0), 0), ((0.5, 0.5), 1), ((0, 1), 2)]:
        policy = PopulationPolicy(hand_population(), "preference", weights=w)
        action = policy.eval(obs)
        assert policy.acting == [expected] and action.tolist() == [expected, expected]


def test_preference_uses_eval_w_when_no_weights_given():
    policy = PopulationPolicy(hand_population(), "preference")
    assert policy.eval(np.zeros(2), np.array([0.0, 1.0])).tolist() == [2, 2]
    with pytest.raises(ValueError, match="needs weights"):
        policy.eval(np.zeros(2))


def test_schedule_switches_member_mid_episode():
    policy = PopulationPolicy(hand_population(), "preference", weights=parse_schedule("0:1,0;3:0.5,0.5;6:0,1"))
    actions = [policy.eval(np.zeros(2))[0] for _ in range(8)]
    assert policy.acting == [0, 0, 0, 1, 1, 1, 2, 2] and actions == policy.acting
    assert policy.switches == 2
    policy.reset()
    assert policy.t == 0 and policy.acting == [] and policy.episodes[-1] == [0, 0, 0, 1, 1, 1, 2, 2]


def test_regret_and_uncertainty_policies_use_target():
    assert PopulationPolicy(hand_population(), "regret", target=(0, 9)).eval(np.zeros(2))[0] == 2
    assert PopulationPolicy(hand_population(), "regret", target=(9, 1)).eval(np.zeros(2))[0] == 0
    assert PopulationPolicy(hand_population(), "uncertainty", target=(9, 1), alpha=1.0).eval(np.zeros(2))[0] == 1
    # default target: the ideal point (10, 10); (6, 6) is the closest member
    assert PopulationPolicy(hand_population(), "regret").eval(np.zeros(2))[0] == 1


def _state_values():
    # member 0's value grows with obs[0]; member 1's is flat; member 2 is never best
    return [lambda x: torch.stack([2 * x[:, 0], torch.zeros(len(x))], 1),
            lambda x: torch.ones(len(x), 2),
            lambda x: torch.full((len(x), 2), -5.0)]


def test_critic_policy_is_state_dependent_and_uses_reward_scale():
    policy = PopulationPolicy(hand_population(_state_values()), "critic", weights=(0.5, 0.5))
    assert policy.eval(np.array([2.0, 0.0]))[0] == 0  # w.V0 = 2 > w.V1 = 1
    assert policy.eval(np.array([0.0, 0.0]))[0] == 1  # w.V0 = 0 < 1
    assert policy.acting == [0, 1]
    # raw-unit rescaling: objective 2 weighs 10x, member 1 (V = (1, 1) -> (1, 10)) wins at obs[0] = 2
    scaled = PopulationPolicy(hand_population(_state_values(), scale=(1.0, 10.0)), "critic", weights=(0.5, 0.5))
    assert scaled.eval(np.array([2.0, 0.0]))[0] == 1
    np.testing.assert_allclose(scaled.population.values(np.array([2.0, 0.0]))[:2], [[4.0, 0.0], [1.0, 10.0]])


def test_min_dwell_limits_switching():
    states = [np.array([2.0, 0.0]), np.array([0.0, 0.0])] * 5  # critic's choice alternates 0, 1, 0, 1, ...
    free = PopulationPolicy(hand_population(_state_values()), "critic", weights=(0.5, 0.5))
    held = PopulationPolicy(hand_population(_state_values()), "critic", weights=(0.5, 0.5), min_dwell=3)
    for s in states:
        free.eval(s)
        held.eval(s)
    assert free.acting == [0, 1] * 5 and free.switches == 9
    runs = np.diff(np.flatnonzero(np.diff(held.acting)))  # lengths between switches
    assert held.switches >= 1 and (runs >= 3).all()
    first_switch = int(np.flatnonzero(np.diff(held.acting))[0]) + 1
    assert first_switch >= 3 and held.acting[:3] == [0, 0, 0]


def test_user_callable_strategy():
    seen = []

    def chooser(obs, t, population):
        seen.append((t, len(population)))
        return t % 3

    policy = PopulationPolicy(hand_population(), chooser)
    assert [policy.eval(np.zeros(2))[0] for _ in range(4)] == [0, 1, 2, 0]
    assert seen == [(0, 3), (1, 3), (2, 3), (3, 3)]
    with pytest.raises(ValueError, match="returned 7"):
        PopulationPolicy(hand_population(), lambda o, t, p: 7).eval(np.zeros(2))


def test_each_member_sees_its_own_observation_transform():
    stats = [ObservationStats(np.array([5.0, 5.0]), np.array([4.0, 4.0]) - 1e-8), IDENTITY]
    members = [Member(FakeNet(None), stats[i], EVALS[i], np.ones(2) / 2, f"m{i}") for i in range(2)]
    pop = Population(members, "x", 0.99, np.ones(2), np.full(2, -10.0), np.full(2, 10.0))
    obs = np.array([7.0, 1.0])
    a0 = PopulationPolicy(pop, "preference", weights=(1, 0)).eval(obs)  # member 0: (obs - 5) / 2
    a1 = PopulationPolicy(pop, "preference", weights=(0.5, 0.5)).eval(obs)  # member 1: identity
    np.testing.assert_allclose(a0, [1.0, -2.0], atol=1e-6)
    np.testing.assert_allclose(a1, [7.0, 1.0], atol=1e-6)
    clipped = Population(members, "x", 0.99, np.ones(2), np.full(2, -1.0), np.full(2, 1.0))
    np.testing.assert_allclose(PopulationPolicy(clipped, weights=(0.5, 0.5)).eval(obs), [1.0, 1.0])


@pytest.mark.parametrize("kwargs,match", [
    (dict(strategy="greedy"), "unknown strategy 'greedy'"),
    (dict(weights=(0.5, 0.3, 0.2)), "weights must have length 2"),
    (dict(weights=(0.5, 0.6)), "weights must sum to 1"),
    (dict(weights=(1.5, -0.5)), ">= 0"),
    (dict(weights=lambda t: (1.0, 1.0)), "weights must sum to 1"),
    (dict(weights=piecewise_schedule([(0, (1, 0)), (100, (0.5, 0.3, 0.2))])), "weights must have length 2"),
    (dict(min_dwell=0), "min_dwell must be an integer >= 1"),
    (dict(alpha=1.5), "alpha must lie in"),
    (dict(target=(1, 2, 3)), "target must have length 2"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PopulationPolicy(hand_population(), **kwargs)


def test_bad_sources(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        PopulationPolicy(tmp_path / "missing.pt")
    with pytest.raises(TypeError, match="source must be"):
        PopulationPolicy(42)
    with pytest.raises(ValueError, match="members must be one of"):
        Population.from_checkpoint(tmp_path / "missing.pt", members="elite")


# ------------------------------------------------------------------ a trained population in eval_mo
@pytest.fixture(scope="module")
def trained():
    agent = EMOS("mo-hopper-2d-v4", seed=1, pop_size=3, num_envs=2, steps_per_iteration=64, warmup_iterations=2,
                 evolutionary_iterations=1, num_minibatches=2, update_epochs=1, gamma=0.99, log=False,
                 progress_bar=False, num_eval_episodes=2)
    agent.train(agent.warmup_steps_needed() + 2 * 128, ref_point=np.array([-100.0, -100.0]))
    return agent


def _seeded_env(seed):
    env = mo_gym.make("mo-hopper-2d-v4")
    env.reset(seed=seed)  # eval_mo resets without a seed: the next reset continues this generator
    return env


def test_population_policy_in_eval_mo_matches_the_chosen_member(trained):
    w = np.array([0.5, 0.5])
    policy = PopulationPolicy(trained, "preference")
    env = policy.wrap_env(_seeded_env(7))
    result = eval_mo(policy, env, w)
    k = preference_choice(np.array(trained.archive.evaluations), w)
    assert set(policy.acting) == {k} and len(policy.acting) > 0
    member = trained.archive.individuals[k]
    expected = eval_mo(member, _seeded_env(7), w)
    assert result[0] == pytest.approx(expected[0]) and np.allclose(result[2], expected[2])
    assert result[1] == pytest.approx(float(w @ result[3]))  # discounted with the population's gamma


def test_population_policy_in_policy_evaluation_mo_resets_between_episodes(trained):
    policy = PopulationPolicy(trained, "critic", members="population")
    env = policy.wrap_env(_seeded_env(3))
    avg = policy_evaluation_mo(policy, env, np.array([0.3, 0.7]), rep=3)
    assert np.all(np.isfinite(avg[2])) and len(policy.episodes) == 2  # the 3rd episode is the current one
    assert all(0 <= i < len(trained.agents) for ep in policy.episodes + [policy.acting] for i in ep)


def test_rollout_records_rewards_members_and_weights(trained):
    policy = PopulationPolicy(trained, "preference", weights=parse_schedule("0:1,0;5:0,1"))
    result = rollout(policy, mo_gym.make("mo-hopper-2d-v4"), seed=0)
    T = len(result.rewards)
    assert result.acting.shape == (T,) and result.weights.shape == (T, 2)
    assert result.weights[:5].tolist() == [[1.0, 0.0]] * min(5, T)
    assert result.scalarized_return() == pytest.approx(float((result.weights * result.rewards).sum()))


def test_reevaluate_measures_members_with_their_own_statistics(trained):
    from emos_plugin.evaluation import evaluate_networks

    pop = Population.from_emos(trained, members="population")
    fresh = pop.reevaluate(episodes=2, seed=11)
    expected = evaluate_networks([trained.agents[0].networks], trained.env_id, trained.obs_stats(), 2, 0.99, 11)[0]
    np.testing.assert_allclose(fresh.evaluations[0], expected.mean(axis=0))
    assert fresh.evaluations.shape == pop.evaluations.shape and len(fresh) == len(trained.agents)
    assert fresh.members[1].network is pop.members[1].network  # same policies, new evaluations
