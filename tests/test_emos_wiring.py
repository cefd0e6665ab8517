"""EMOS's wiring: what is selected, evaluated, counted and inherited is what the code says and logs."""

import dataclasses

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np
import pytest
import torch

from emos_plugin import EMOS
from emos_plugin import evaluation as evaluation_module
from emos_plugin import evolution as ev
from emos_plugin import selection as sel
from emos_plugin.config import PRESETS, EMOSConfig
from emos_plugin.evaluation import evaluate_networks
from emos_plugin.normalization import NormalizerState
from emos_plugin.weights import candidate_weights

REF = np.array([-100.0, -100.0])
# morl-baselines' learner (normalized scalarization) whatever the env's LEARNER_PRESETS entry: the weights
# computed by hand below are the ones handed to the learner unconverted
SMALL = dict(num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1,
             num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False,
             learner="morl-baselines")


def _agent(env_id="mo-hopper-2d-v4", seed=0, **kw):
    return EMOS(env_id, seed=seed, **{**SMALL, **kw})


def _warmed(seed=0, **kw):
    """An agent after its warm-up and a first evaluation, ready for run_generation by hand."""
    agent = _agent(seed=seed, **kw)
    agent.train(agent.warmup_steps_needed(), ref_point=REF)
    agent.total_timesteps = agent.global_step + 10**6
    return agent


class _StepCounter(gym.Wrapper):
    """Counts env.step calls of one training sub-environment and remembers the start state of each
    iteration (resets from a seed; autoresets inside an iteration pass none)."""

    def __init__(self, env):
        super().__init__(env)
        self.steps, self.resets = 0, []

    def step(self, action):
        self.steps += 1
        return self.env.step(action)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if kwargs.get("seed") is not None:
            self.resets.append(np.concatenate([self.env.unwrapped.data.qpos, self.env.unwrapped.data.qvel]))
        return obs, info


def _count_steps(agent):
    counters = []
    base = agent.env.unwrapped  # the sub-envs' vector env, under the vector stack's wrappers
    for k, env in enumerate(base.envs):
        counters.append(_StepCounter(env))
        base.envs[k] = counters[-1]
    return counters


# ----------------------------------------------------------------------------------------- selection
def test_updated_member_is_argmin_of_the_logged_scores():
    agent = _warmed(seed=3)
    for _ in range(3):
        evals, archive = agent.evaluations.copy(), np.array(agent.archive.evaluations)
        ranges = sel.objective_ranges(np.vstack([evals, archive]))
        ideal = np.vstack([evals, archive]).max(axis=0)
        expected = sel.selection_scores(sel.rescale(evals, ranges), sel.rescale(ideal, ranges), agent.global_step,
                                        agent.total_timesteps, agent.config.exploration_scale)
        info = agent.run_generation(REF)
        assert np.allclose(info["scores"], expected)
        assert info["selected"] == int(np.argmin(expected)) == int(np.argmin(info["scores"]))


def test_scale_aware_selection_does_not_always_pick_the_most_unbalanced():
    # Objective 1 spans 300 units, objective 2 only 30: raw variance is all objective 1's imbalance.
    evals = np.array([[300.0, 0.0], [0.0, 30.0], [60.0, 6.0], [280.0, 28.0]])
    ideal = evals.max(axis=0)
    raw = sel.selection_scores(evals, ideal, 200, 100, 0.8)
    assert int(np.argmin(raw)) == 0 == int(np.argmax(np.abs(evals[:, 0] - evals[:, 1])))  # the thesis form
    ranges = sel.objective_ranges(evals)
    scaled = sel.selection_scores(sel.rescale(evals, ranges), sel.rescale(ideal, ranges), 200, 100, 0.8)
    # by hand: alpha = 0.8 e^-2 = 0.10827; on [0, 1]^2 member 2 is (0.2, 0.2): R = 0.8 sqrt(2) = 1.13137,
    # U = 0, S = -0.89173 * 1.13137 = -1.00888; member 0 is (1, 0): R = 1, U = 0.25, S = -0.91880
    assert scaled[2] == pytest.approx(-1.00888, abs=1e-4) and scaled[0] == pytest.approx(-0.91880, abs=1e-4)
    assert int(np.argmin(scaled)) == 2


@pytest.mark.parametrize("option,values", [
    ("regret_reference", ("ideal", "ref_point")),
    ("uncertainty_mode", ("objectives", "episodes")),
    ("selection_scale", ("range", "raw")),
])
def test_selection_options_change_the_scores(option, values):
    agent = _warmed(seed=1)
    agent.episode_returns = agent.episode_returns + np.random.default_rng(0).normal(0, 5, agent.episode_returns.shape)
    scores = []
    for v in values:
        object.__setattr__(agent.config, option, v)
        scores.append(agent.selection(REF)["scores"])
    assert not np.allclose(scores[0], scores[1])


def test_novelty_neighbours_change_the_novelty():
    agent = _warmed(seed=1)
    novelty = {}
    for v in ("population", "archive", "both"):
        object.__setattr__(agent.config, "novelty_neighbours", v)
        agent.compute_fitness(agent.total_timesteps)
        novelty[v] = agent.novelty_values.copy()
    assert not np.allclose(novelty["population"], novelty["archive"])
    assert not np.allclose(novelty["archive"], novelty["both"]) or len(agent.archive.evaluations) == 0


# ----------------------------------------------------------------------------------------- weights
def test_weight_strategies():
    keep = _warmed(seed=2, weight_strategy="keep", evolution=False)
    before = [a.np_weights.copy() for a in keep.agents]
    info = keep.run_generation(REF)
    assert np.array_equal(keep.agents[info["selected"]].np_weights, before[info["selected"]])

    gap = _warmed(seed=2, weight_strategy="gap", evolution=False)
    _hand_front(gap)  # a front with a gap, whatever the learner's warm-up reached
    target = gap.gap_target()
    info = gap.run_generation(REF)
    assert target is not None and np.allclose(gap.agents[info["selected"]].np_weights, target[0])

    rnd = _warmed(seed=2, weight_strategy="random", evolution=False)
    info = rnd.run_generation(REF)
    cands = candidate_weights(rnd.delta_weight, 2)
    w = rnd.agents[info["selected"]].np_weights
    assert np.min(np.abs(cands - w).sum(axis=1)) < 1e-6


def _hand_front(agent):
    """Members and archive on a hand-built front; the largest gap (on [0, 1]^2) is between (50, 90) and (200, 0)."""
    agent.evaluations = np.array([[10.0, 95.0], [60.0, 80.0], [190.0, 5.0], [100.0, 40.0]])
    front = [np.array(p) for p in ([0.0, 100.0], [50.0, 90.0], [200.0, 0.0])]
    agent.archive.evaluations = front
    agent.archive.individuals = agent.archive.individuals[:1] * len(front)


def test_gap_target_on_a_hand_built_front():
    agent = _warmed(seed=4)
    _hand_front(agent)
    w, (a, b) = agent.gap_target()
    # by hand: ranges low (0, 0), span (200, 100); on [0, 1]^2 the front is (0, 1), (0.25, 0.9), (1, 0);
    # gaps 0.269 and 1.172; w = (0.9 - 0, 1 - 0.25) / 1.65 = (0.54545, 0.45455)
    assert np.allclose(a, [50, 90]) and np.allclose(b, [200, 0])
    assert w == pytest.approx([0.54545, 0.45455], abs=1e-5)


def test_child_takes_the_gap_weight_and_its_parents_statistics():
    agent = _warmed(seed=4, child_weight="gap", crossover_mode="related", child_finetune_iterations=0,
                    member_normalizers=True)
    _hand_front(agent)
    agent.compute_fitness(agent.total_timesteps)
    target = agent.gap_target()
    step = agent.evolve()
    slot, source = int(step.replaced[0]), step.parent_pairs[0][0]
    assert np.allclose(agent.agents[slot].np_weights, target[0])
    assert not step.crossover[0]  # warm-up members come from different initialisations: a clone
    assert agent.roots[slot] == agent.roots[source]
    a, b = agent.normalizers[slot].envs, agent.normalizers[source].envs
    assert all(np.array_equal(x["obs_mean"], y["obs_mean"]) and x["obs_count"] == y["obs_count"] for x, y in zip(a, b))
    # the source is the parent nearest to the middle of the gap, (125, 45): member 3 (100, 40) if it is a parent
    mid = np.array([125.0, 45.0])
    ranges = agent.view().ranges  # the selection scale ("range", the default)
    d = [np.linalg.norm(sel.rescale(agent.evaluations[p], ranges) - sel.rescale(mid, ranges)) for p in step.parent_pairs[0]]
    assert d[0] <= d[1]


def test_related_crossover_only_between_relatives():
    agent = _warmed(seed=4, recombination_rate=1.0, crossover_mode="related", child_weight="slot")
    agent.compute_fitness(agent.total_timesteps)
    assert not agent.evolve().crossover[0]  # unrelated warm-up members: cloned
    for member in agent.members:
        member.root = 0
    assert agent.evolve().crossover[0]  # relatives: crossed
    thesis = _warmed(seed=4, recombination_rate=1.0, crossover_mode="any", child_weight="slot")
    thesis.compute_fitness(thesis.total_timesteps)
    assert thesis.evolve().crossover[0]


def test_more_than_two_parents():
    agent = _warmed(seed=5, pop_size=5, num_parents=3)
    agent.compute_fitness(agent.total_timesteps)
    step = agent.evolve()
    assert len(step.parents) == 3 and set(step.parent_pairs[0]) <= set(step.parents.tolist())
    assert int(step.replaced[0]) not in step.parents


# ----------------------------------------------------------------------------------------- normalizers
def test_idle_member_evaluation_is_unchanged_when_another_member_trains():
    agent = _warmed(seed=6, member_normalizers=True)
    nets = [agent.agents[1].networks]
    before = evaluate_networks(nets, agent.env_id, agent.member_obs_stats(1), 2, agent.gamma, 77)
    for _ in range(2):
        agent._train_agent(0)
    after = evaluate_networks(nets, agent.env_id, agent.member_obs_stats(1), 2, agent.gamma, 77)
    assert np.array_equal(before, after)
    # with one shared set of statistics (the thesis) the idle member's inputs drift
    shared = _warmed(seed=6, member_normalizers=False)
    b = shared.member_obs_stats(1)
    for _ in range(2):
        shared._train_agent(0)
    assert not np.allclose(b.mean, shared.member_obs_stats(1).mean)


def test_each_member_trains_with_its_own_statistics():
    agent = _warmed(seed=6, member_normalizers=True)
    mine = agent.normalizers[2].copy()
    other = agent.normalizers[3].copy()
    agent._train_agent(2)
    grown = agent.normalizers[2]
    # the vector stack's one pooled set: every vector step (and the reset) adds an observation of each sub-env
    assert grown.envs[0]["obs_count"] == mine.envs[0]["obs_count"] + agent.num_envs * (agent.steps_per_iteration + 1)
    assert agent.normalizers[3].envs[0]["obs_count"] == other.envs[0]["obs_count"]


@pytest.mark.parametrize("member_normalizers", [False, True])
def test_stored_evaluations_equal_a_rerun_with_own_statistics_and_seeds(member_normalizers):
    agent = _warmed(seed=7, member_normalizers=member_normalizers)
    for _ in range(2):
        agent.run_generation(REF)
    for i in range(agent.pop_size):
        again = evaluate_networks([agent.agents[i].networks], agent.env_id, agent.member_obs_stats(i),
                                  agent.config.num_eval_episodes, agent.gamma, int(agent.eval_seeds[i]))[0]
        assert np.array_equal(agent.episode_returns[i], again)
        assert np.allclose(agent.evaluations[i], again.mean(axis=0))


# ----------------------------------------------------------------------------------------- starts and steps
def test_iterations_start_from_fresh_states():
    agent = _warmed(seed=8)
    counters = _count_steps(agent)
    agent._train_agent(1)
    agent._train_agent(1)
    first, second = counters[0].resets[-2], counters[0].resets[-1]
    assert not np.allclose(first, second)
    fixed = _warmed(seed=8, fresh_starts=False)
    counters = _count_steps(fixed)
    fixed._train_agent(1)
    fixed._train_agent(1)
    assert np.allclose(counters[0].resets[-2], counters[0].resets[-1])  # MOPPO's own reset(seed=seed)


def test_train_and_evaluation_seeds_are_disjoint():
    from emos_plugin.seeding import EVAL_SEEDS as _EVAL_SEEDS, TRAIN_SEEDS as _TRAIN_SEEDS, derived_seed

    train = {derived_seed(0, _TRAIN_SEEDS, k) for k in range(200)}
    evals = {derived_seed(0, _EVAL_SEEDS, k) for k in range(200)}
    assert max(train) + 64 < min(evals) and len(train) == 200 and len(evals) == 200


def test_unseeded_run_stays_unseeded():
    agent = EMOS("mo-hopper-2d-v4", seed=None, **SMALL)
    agent.total_timesteps = 10**6
    agent.start_time = 0.0
    agent._train_agent(0)
    assert agent.agents[0].seed is None


@pytest.mark.parametrize("base_iterations", [0, 1])
def test_step_counter_equals_real_env_steps(base_iterations):
    agent = _agent(seed=9, evolutionary_iterations=2, num_updates=2, child_finetune_iterations=1,
                   base_iterations=base_iterations)
    counters = _count_steps(agent)
    batch = agent.num_envs * agent.steps_per_iteration
    total = agent.warmup_steps_needed() + 7 * batch + 37  # does not divide evenly
    agent.train(total, ref_point=REF)
    real = sum(c.steps for c in counters)
    assert agent.global_step == real <= total
    # the run stops only when another generation's update could pass the budget
    assert total - real < 2 * batch * agent.config.num_updates + batch
    assert agent.generation >= 1 and agent.history[-1]["global_step"] == real


def test_a_budget_that_counts_evaluations_charges_them_to_the_total():
    batch = SMALL["num_envs"] * SMALL["steps_per_iteration"]
    plain, charged = _agent(seed=12), _agent(seed=12, budget_counts_evaluations=True)
    total = plain.warmup_steps_needed() + 20 * batch + 37
    for agent in (plain, charged):
        agent.train(total, ref_point=REF)
    assert plain.budget_used == plain.global_step and charged.budget_used == charged.global_step + charged.eval_steps
    # the same warm-up, then the evaluations take their share: fewer generations and training steps
    assert 1 <= charged.generation < plain.generation and charged.global_step < plain.global_step
    # it stops only when another generation's update would pass training + evaluation steps
    assert charged.budget_used + batch > total
    assert charged.history[-2]["global_step"] + charged.history[-2]["eval_steps"] + batch <= total


def test_the_schedules_of_a_budget_that_counts_evaluations_use_its_steps():
    agent = _warmed(seed=13, budget_counts_evaluations=True)
    agent.total_timesteps = 10_000
    g, e = agent.global_step, agent.eval_steps
    assert e > 0
    # thesis 4.2: alpha = 0.8 exp(-step / total); 4.3: omega = 0.8 exp(-step / total), step = training + evaluation
    assert agent.selection(REF)["alpha"] == pytest.approx(0.8 * np.exp(-(g + e) / 10_000))
    agent.compute_fitness(10_000)
    assert agent.omega == pytest.approx(0.8 * np.exp(-(g + e) / 10_000))
    assert agent.omega < 0.8 * np.exp(-g / 10_000)


def test_evaluation_steps_are_counted(monkeypatch):
    import types

    made = []

    def counting_make(*args, **kwargs):
        made.append(_StepCounter(mo_gym.make(*args, **kwargs)))
        return made[-1]

    agent = _warmed(seed=10)
    before = agent.eval_steps
    monkeypatch.setattr(evaluation_module, "mo_gym", types.SimpleNamespace(make=counting_make))
    agent.run_generation(REF)
    assert agent.eval_steps - before == sum(c.steps for c in made) > 0
    assert agent.history[-1]["eval_steps"] == agent.eval_steps


def test_learning_rate_anneals_over_the_runs_iterations():
    agent = _agent(seed=11, anneal_lr=True, warmup_iterations=2)
    agent.train(agent.warmup_steps_needed() * 2, ref_point=REF)
    batch = agent.num_envs * agent.steps_per_iteration
    max_iterations = agent.total_timesteps // batch
    last = agent.agents[3]  # trained in the last warm-up iteration (iteration 8 of the run's 16)
    lr = last.optimizer.param_groups[0]["lr"]
    k = 2 * agent.pop_size  # warm-up iterations of the whole population
    assert agent.train_iterations >= k
    assert any(lr == pytest.approx((1 - (j - 1) / max_iterations) * agent.learning_rate) for j in range(k, agent.train_iterations + 1))
    assert lr < agent.learning_rate * 0.9  # annealed against the run, not restarted per warm-up round


# ----------------------------------------------------------------------------------------- archive
def test_archived_policy_eval_mo_agrees_with_archive_on_halfcheetah():
    from morl_baselines.common.evaluation import eval_mo

    # eval_mo acts on one observation at a time and runs the episode to its end (eval_horizon None)
    agent = _agent("mo-halfcheetah-v4", seed=12, num_eval_episodes=1, eval_horizon=None)
    with torch.no_grad():  # push the mean actions far outside [-1, 1]: the energy objective sees the clip
        agent.agents[0].networks.actor_mean[-1].weight.mul_(1000.0)
    agent.total_timesteps = 10**6
    agent.evaluate_members([0])
    k = [p.member for p in agent.archive.individuals].index(0)
    policy, value = agent.archive.individuals[k], agent.archive.evaluations[k]
    seed = int(agent.eval_seeds[0])
    disc_return = eval_mo(policy, _FixedSeedReset(mo_gym.make("mo-halfcheetah-v4"), seed), np.array([0.5, 0.5]))[3]
    assert np.allclose(disc_return, value)
    unclipped = dataclasses.replace(policy, action_low=None, action_high=None)  # the archive before clipping
    raw = eval_mo(unclipped, _FixedSeedReset(mo_gym.make("mo-halfcheetah-v4"), seed), np.array([0.5, 0.5]))[3]
    assert raw[1] < value[1] - 100  # the energy objective pays for the unclipped actions


class _FixedSeedReset(gym.Wrapper):
    def __init__(self, env, seed):
        super().__init__(env)
        self._seed = seed

    def reset(self, **kwargs):
        kwargs["seed"] = self._seed
        return self.env.reset(**kwargs)


# ----------------------------------------------------------------------------------------- presets
def test_presets():
    thesis = _agent(preset="thesis")
    for k, v in PRESETS["thesis"].items():
        assert getattr(thesis.config, k) == SMALL.get(k, v)  # the small agent's own evaluation episodes win
    former = EMOSConfig(**PRESETS["thesis"])  # the evaluations of the default before the lean ones
    assert (former.num_eval_episodes, former.eval_horizon, former.finetune_updates_statistics) == (5, None, True)
    # shared normalizers by default (docs/ablation.md), as in the thesis; fresh starts are the default's own
    assert not EMOSConfig().member_normalizers and not thesis.config.member_normalizers
    assert EMOSConfig().fresh_starts and not thesis.config.fresh_starts
    control = _agent(preset="independent")
    assert control.config.num_updates == control.pop_size and not control.config.evolution
    assert _agent(preset="thesis", weight_strategy="keep").config.weight_strategy == "keep"  # overrides win
    with pytest.raises(ValueError, match="preset must be one of"):
        _agent(preset="fast")


def test_independent_control_trains_every_member_on_its_own_weight():
    agent = _agent(seed=13, preset="independent", member_normalizers=True)
    weights = [a.np_weights.copy() for a in agent.agents]
    before = [torch.nn.utils.parameters_to_vector(a.networks.parameters()).clone() for a in agent.agents]
    batch = agent.num_envs * agent.steps_per_iteration
    agent.train(agent.warmup_steps_needed() + 3 * agent.pop_size * batch, ref_point=REF)
    assert agent.generation == 3 and agent.children == []
    assert all(np.array_equal(a.np_weights, w) for a, w in zip(agent.agents, weights))
    counts = [n.envs[0]["obs_count"] for n in agent.normalizers]
    assert len(set(counts)) == 1  # every member trained the same number of iterations
    assert all(not torch.equal(b, torch.nn.utils.parameters_to_vector(a.networks.parameters()))
               for a, b in zip(agent.agents, before))
    assert np.array_equal(agent.roots, np.arange(agent.pop_size))


def test_base_iterations_train_every_member_then_the_selected():
    agent = _warmed(seed=15, base_iterations=1, evolutionary_iterations=2, child_finetune_iterations=1)
    order, train = [], agent._train_agent
    agent._train_agent = lambda i: (order.append(i), train(i))
    before = agent.evaluations.copy()
    info = agent.run_generation(REF)
    sel_, child = info["selected"], info["replaced"]
    assert order == [0, 1, 2, 3, sel_, sel_, child]
    assert (info["base_iterations"], info["iterations"]) == (1, 2)
    idle = [i for i in range(agent.pop_size) if i not in (sel_, child)]
    assert all(not np.array_equal(agent.evaluations[i], before[i]) for i in idle)  # re-evaluated after training
    # without base iterations only the selected member and the child train
    plain = _warmed(seed=15, evolutionary_iterations=2, child_finetune_iterations=1)
    order, train = [], plain._train_agent
    plain._train_agent = lambda i: (order.append(i), train(i))
    info = plain.run_generation(REF)
    assert order == [info["selected"]] * 2 + [info["replaced"]] and info["base_iterations"] == 0


def _with_evaluations(agent, evaluations):
    agent.evaluations = np.array(evaluations, dtype=np.float64)
    agent.compute_fitness(agent.total_timesteps)


def test_dominated_replacement_keeps_every_front_point():
    # fitness = the sum of returns (no novelty), so the least fit member is known by hand
    agent = _warmed(seed=16, replacement="dominated", adaptive_novelty=False, novelty_weight=0.0)
    # member 3 is dominated by member 0, and the least fit non-elite: it is the one replaced
    _with_evaluations(agent, [[200.0, 50.0], [120.0, 150.0], [60.0, 210.0], [150.0, 40.0]])
    assert agent.evolve().replaced.tolist() == [3]
    # sums 250, 210, 185, 310: the least fit non-elite (2) is on the front; the dominated member 1 is replaced
    _with_evaluations(agent, [[200.0, 50.0], [150.0, 60.0], [5.0, 180.0], [210.0, 100.0]])
    weakest = ev.select_weakest(agent.fitness_values, ev.select_parents(agent.fitness_values, 2))
    assert weakest.tolist() == [2] and agent.evolve().replaced.tolist() == [1]
    # a front of four: no child, no fine-tune steps, nothing recorded
    _with_evaluations(agent, [[200.0, 50.0], [150.0, 120.0], [100.0, 160.0], [40.0, 210.0]])
    assert agent.evolve().replaced.tolist() == []
    agent.evaluate_members = lambda members=None: None  # keep the hand-set evaluations through the generation
    params = [torch.nn.utils.parameters_to_vector(a.networks.parameters()).clone() for a in agent.agents]
    step, children = agent.global_step, len(agent.children)
    info = agent._evolution_phase(np.array([0]), agent.num_envs * agent.steps_per_iteration)
    assert info["replaced"] == -1 and len(agent.children) == children and agent.global_step == step
    assert all(torch.equal(p, torch.nn.utils.parameters_to_vector(a.networks.parameters()))
               for p, a in zip(params, agent.agents))
    # the thesis's rule replaces the least fit member of that front
    thesis = _warmed(seed=16, adaptive_novelty=False, novelty_weight=0.0)
    _with_evaluations(thesis, [[200.0, 50.0], [150.0, 120.0], [100.0, 160.0], [40.0, 210.0]])
    assert thesis.evolve().replaced.tolist() == [int(ev.select_weakest(thesis.fitness_values,
                                                                       ev.select_parents(thesis.fitness_values, 2))[0])]


def test_children_are_recorded_against_their_parents():
    agent = _warmed(seed=14)
    for _ in range(3):
        agent.run_generation(REF)
    assert len(agent.children) == 3
    for c in agent.children:
        child, parents = np.array(c["evaluation"]), np.array(c["parent_evaluations"])
        dominated = bool(np.any(np.all(parents >= child, axis=1) & np.any(parents > child, axis=1)))
        assert c["dominated"] == dominated
    assert agent.children_dominated_share() == pytest.approx(np.mean([c["dominated"] for c in agent.children]))


def test_normalizer_state_round_trip_through_the_env():
    agent = _warmed(seed=15, member_normalizers=True)
    state = agent.normalizers[1]
    state.apply(agent.env)
    again = NormalizerState.capture(agent.env)
    assert all(np.array_equal(a["obs_var"], b["obs_var"]) and a["reward"][1]["count"] == b["reward"][1]["count"]
               for a, b in zip(state.envs, again.envs))
    assert np.allclose(state.reward_scale(), again.reward_scale())


@pytest.mark.parametrize("member_normalizers", [False, True])
def test_checkpoint_keeps_member_state(tmp_path, member_normalizers):
    agent = _warmed(seed=16, member_normalizers=member_normalizers)
    agent.run_generation(REF)
    path = agent.save(tmp_path / "c.pt")
    loaded = EMOS.load(path)
    assert loaded.preset == agent.preset and loaded.config == agent.config
    for a, b in zip(agent.normalizers, loaded.normalizers):
        assert all(np.array_equal(x["obs_mean"], y["obs_mean"]) and x["obs_count"] == y["obs_count"]
                   and np.array_equal(x["reward"][0]["var"], y["reward"][0]["var"]) for x, y in zip(a.envs, b.envs))
    assert np.array_equal(agent.roots, loaded.roots) and np.array_equal(agent.eval_seeds, loaded.eval_seeds)
    assert (loaded.eval_steps, loaded.train_iterations, loaded.evaluations_done) == \
        (agent.eval_steps, agent.train_iterations, agent.evaluations_done)
    assert loaded.children == agent.children
    for i in range(agent.pop_size):  # each member's frozen view, hence its evaluation, survives the round trip
        assert np.array_equal(agent.member_obs_stats(i).mean, loaded.member_obs_stats(i).mean)


def test_scaled_fitness_lets_novelty_count():
    raw = _warmed(seed=17)
    scaled = _warmed(seed=17, fitness_scale="range")
    for a in (raw, scaled):  # a knee cluster and one extreme member (speed only) with the smallest sum
        a.evaluations = np.array([[200.0, 220.0], [205.0, 215.0], [198.0, 225.0], [230.0, 40.0]])
        a.archive.evaluations = [e.copy() for e in a.evaluations]
        a.archive.individuals = a.archive.individuals[:1] * 4
        a.compute_fitness(a.global_step)  # at the end of a run: omega = 0.8 exp(-1) = 0.294
    # raw: knee ~ 0.706 * 420 + 0.294 * 65 = 316, extreme ~ 0.706 * 270 + 0.294 * 182 = 244: the extreme
    # is the weakest and is replaced by a clone of the knee, which is how the population collapses
    assert int(np.argmin(raw.fitness_values)) == 3
    # on [0, 1]^2 the extreme's novelty (~1.4 against ~0.6) outweighs its sum
    ranges = sel.objective_ranges(scaled.evaluations)
    e = sel.rescale(scaled.evaluations, ranges)
    nov = np.array([np.sort(np.linalg.norm(e - e[i], axis=1))[1:4].mean() for i in range(4)])
    w = scaled.omega
    assert np.allclose(scaled.fitness_values, (1 - w) * e.sum(axis=1) + w * nov)
    assert int(np.argmin(scaled.fitness_values)) != 3
    assert np.allclose(scaled.mutation_fitness, raw.fitness_values)  # mutation keeps the raw-return fitness


def test_hv_fitness_replaces_the_least_contributing_member():
    agent = _warmed(seed=18, fitness_mode="hv-contribution", protect_updated=False)
    # two extremes, a knee and a member just behind the knee (dominated: contributes 0)
    agent.evaluations = np.array([[230.0, 40.0], [200.0, 220.0], [40.0, 240.0], [199.0, 219.0]])
    agent.compute_fitness(agent.global_step)
    hvc = ev.hypervolume_contributions(agent.evaluations, REF)
    assert agent.hv_contributions.tolist() == pytest.approx(hvc.tolist()) and hvc[3] == 0.0
    thesis = ev.fitness(agent.evaluations, agent.novelty_values, agent.omega)
    assert int(np.argmin(thesis)) == 0  # 4.3's fitness would replace the speed extreme (smallest sum)
    step = agent.evolve()
    assert sorted(step.parents.tolist()) == sorted(np.argsort(-hvc)[:2].tolist())
    assert step.replaced.tolist() == [3]
    assert np.allclose(agent._mutation_fitness(), thesis)  # the mutation rate keeps 4.3's fitness


def test_hv_fitness_generation_logs_the_contributions_it_ranked_by():
    agent = _warmed(seed=19, fitness_mode="hv-contribution")
    extra = agent.run_generation(REF)
    assert extra["hv_contributions"] == agent.hv_contributions.tolist() == agent.history[-1]["hv_contributions"]
    # the fitness the evolution used is the rank by those contributions (ties by 4.3's fitness)
    ranks = agent.fitness_values
    assert sorted(ranks.tolist()) == list(range(agent.pop_size))
    assert extra["replaced"] not in extra["parents"] and all(ranks[p] >= ranks[extra["replaced"]] for p in extra["parents"])
    assert "hv_contributions" not in _warmed(seed=19).run_generation(REF)  # the thesis mode logs none


def _phase_with_hand_fitness(agent, slot_evaluation):
    """One evolution phase with member 3 the weakest (fitness 3, 2, 1, 0) and ``slot_evaluation`` its evaluation."""
    agent.fitness_values = np.array([3.0, 2.0, 1.0, 0.0])
    agent.members[3].evaluation = np.asarray(slot_evaluation, dtype=np.float64)
    state = agent.members[3].snapshot()
    step0 = agent.global_step
    extra = agent._evolution_phase(np.array([0]), agent.num_envs * agent.steps_per_iteration)
    return state, step0, extra


def test_hv_acceptance_restores_the_member_a_worse_child_replaced():
    agent = _warmed(seed=20, child_acceptance="hypervolume", member_normalizers=True)
    before = agent.evaluations.copy()
    # the replaced member dominates every real policy: any child lowers the population's hypervolume
    state, step0, extra = _phase_with_hand_fitness(agent, np.array([1e4, 1e4]))
    child = agent.children[-1]
    assert extra["replaced"] == 3 and child["accepted"] is False and extra["child_accepted"] == 0
    with_child = agent.evaluations.copy()
    with_child[3] = child["evaluation"]
    before[3] = state["evaluation"]
    assert not ev.keeps_hypervolume(before, with_child, REF)
    restored = torch.nn.utils.parameters_to_vector(agent.agents[3].networks.parameters())
    assert torch.equal(restored, state["params"]) and agent.agents[3].optimizer is state["optimizer"]
    assert np.array_equal(agent.evaluations[3], [1e4, 1e4]) and np.array_equal(agent.agents[3].np_weights, state["weight"])
    assert agent.normalizers[3].envs[0]["obs_count"] == state["normalizer"].envs[0]["obs_count"]
    assert agent.roots[3] == state["root"]
    assert agent.global_step - step0 > 0  # the rejected child's fine-tune stays counted in the budget


def test_hv_acceptance_with_shared_statistics_re_evaluates_the_restored_member():
    # shared normalizers (the default), with a fine-tune that moves them
    agent = _warmed(seed=20, child_acceptance="hypervolume", finetune_updates_statistics=True)
    state, _, extra = _phase_with_hand_fitness(agent, np.array([1e4, 1e4]))
    assert agent.children[-1]["accepted"] is False and extra["replaced"] == 3
    restored = torch.nn.utils.parameters_to_vector(agent.agents[3].networks.parameters())
    assert torch.equal(restored, state["params"])
    # the child's fine-tune moved the shared statistics: the stored evaluation is a fresh one under them,
    # equal to a re-run, not the hand-set one from before the fine-tune
    again = evaluate_networks([agent.agents[3].networks], agent.env_id, agent.member_obs_stats(3),
                              agent.config.num_eval_episodes, agent.gamma, int(agent.eval_seeds[3]))[0]
    assert not np.array_equal(agent.evaluations[3], [1e4, 1e4])
    assert np.array_equal(agent.episode_returns[3], again) and np.allclose(agent.evaluations[3], again.mean(axis=0))


def test_hv_acceptance_keeps_a_child_that_does_not_lower_the_front():
    agent = _warmed(seed=21, child_acceptance="hypervolume")
    # the replaced member is below the reference point (contributes nothing): any child keeps the front
    state, _, extra = _phase_with_hand_fitness(agent, np.array([-1e4, -1e4]))
    child = agent.children[-1]
    assert child["accepted"] is True and extra["child_accepted"] == 1
    assert np.array_equal(agent.evaluations[3], child["evaluation"])
    assert not torch.equal(torch.nn.utils.parameters_to_vector(agent.agents[3].networks.parameters()), state["params"])
    assert agent.children_accepted_share() == 1.0
    # the thesis's rule keeps the child in the first case too
    always = _warmed(seed=20)
    _phase_with_hand_fitness(always, np.array([1e4, 1e4]))
    assert always.children[-1]["accepted"] is True and not np.array_equal(always.evaluations[3], [1e4, 1e4])
