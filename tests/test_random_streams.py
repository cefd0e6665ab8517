"""Random streams are apart: EMOS's operators, each member's learner and each member's evaluation actions.

Changing how much training draws (update_epochs) leaves the operators' draws alone; a member's
sampled evaluation does not depend on which other members are evaluated with it or how they are
split over workers; checkpoints carry every generator.
"""

import logging

import numpy as np
import pytest
import torch
from torch.nn.utils import parameters_to_vector

from emos_plugin import EMOS
from emos_plugin import persistence
from emos_plugin.evaluation import evaluate_networks
from emos_plugin.seeding import learner_generators, stream_seed
from emos_plugin.workers import MemberWorker, eval_tasks, merge_evaluations

REF = np.array([-100.0, -100.0])
SMALL = dict(num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1,
             num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False)
THESIS_CROSSOVER = dict(recombination_rate=1.0, crossover_mode="any", child_weight="slot", adaptive_mutation=False)


def _warmed(**kw):
    agent = EMOS("mo-hopper-2d-v4", seed=0, **{**SMALL, **kw})
    agent.train(agent.warmup_steps_needed(), ref_point=REF)
    return agent


def _vec(agent, i):
    return parameters_to_vector(agent.agents[i].networks.parameters()).detach().clone()


def test_learner_generators_are_derived_per_member():
    a, b = learner_generators(5, 3), learner_generators(5, 3)
    draws = [g.integers(2**32, size=4).tolist() for g in a]
    assert draws == [g.integers(2**32, size=4).tolist() for g in b]  # from the seed
    assert len({tuple(d) for d in draws}) == 3  # one stream per member
    assert stream_seed(5, "learner", 0) != stream_seed(5, "eval_actions", 0)
    with pytest.raises(ValueError, match="stream must be one of"):
        stream_seed(5, "operators", 0)


def test_update_epochs_do_not_change_the_operators_draws():
    one, two = _warmed(update_epochs=1, **THESIS_CROSSOVER), _warmed(update_epochs=3, **THESIS_CROSSOVER)
    assert one.agents[0].np_random is not one.np_random  # training shuffles with the member's own generator
    assert one.np_random.bit_generator.state == two.np_random.bit_generator.state
    assert not torch.equal(_vec(one, 0), _vec(two, 0))  # the training did differ
    # the same population in both runs: the first evolve draws the same parents, cut points and noise
    for i in range(one.pop_size):
        two.agents[i].networks.load_state_dict(one.agents[i].networks.state_dict())
    for agent in (one, two):
        agent.fitness_values = np.array([1.0, 5.0, 3.0, 0.0])
    s1, s2 = one.evolve(), two.evolve()
    assert s1.points == s2.points and s1.crossover == s2.crossover == [True]
    assert s1.replaced.tolist() == s2.replaced.tolist() == [3]
    assert torch.equal(_vec(one, 3), _vec(two, 3))


def test_checkpoints_carry_every_learners_generator(tmp_path, caplog):
    agent = _warmed()
    path = agent.save(tmp_path / "run.pt")
    loaded = EMOS.load(path, progress_bar=False)
    assert loaded.np_random.bit_generator.state == agent.np_random.bit_generator.state
    for a, b in zip(agent.agents, loaded.agents):
        assert b.np_random is not loaded.np_random
        assert b.np_random.bit_generator.state == a.np_random.bit_generator.state
    # a file of format 2 (one generator for operators and learners) still loads, with a warning
    old = persistence.read_checkpoint(path)
    del old["random"]["learners"]
    old["format_version"] = 2
    persistence.atomic_torch_save(persistence.seal(old), tmp_path / "old.pt")
    with caplog.at_level(logging.WARNING, logger="emos_plugin.persistence"):
        again = EMOS.load(tmp_path / "old.pt", progress_bar=False)
    assert "no learner generators" in caplog.text
    assert again.np_random.bit_generator.state == agent.np_random.bit_generator.state


# ----------------------------------------------------------------------------------------- sampled evaluations
@pytest.fixture(scope="module")
def fresh():
    return EMOS("mo-hopper-2d-v4", seed=4, **SMALL)


def _stochastic(nets, stats, members, seed=7):
    return evaluate_networks(nets, "mo-hopper-2d-v4", stats, 2, 0.99, seed, deterministic=False, members=members)


def test_a_members_sampled_returns_do_not_depend_on_its_company_or_chunking(fresh):
    nets = [a.networks for a in fresh.agents]
    stats = [fresh.member_obs_stats(i) for i in range(fresh.pop_size)]
    together = _stochastic(nets, stats, [0, 1, 2, 3])
    alone = _stochastic([nets[2]], [stats[2]], [2])
    np.testing.assert_array_equal(alone[0], together[2])
    np.testing.assert_array_equal(_stochastic(nets[1:3], stats[1:3], [1, 2])[1], together[2])
    # chunked over two workers (run here, one task after the other)
    worker = MemberWorker(fresh._worker_spec())
    parts = eval_tasks([n.state_dict() for n in nets], stats, 2, 2, 0.99, 7, False, [0, 1, 2, 3])
    assert [rows for rows, _ in parts] == [[0, 1], [2, 3]] and parts[1][1].members == [2, 3]
    results = [worker.evaluate(task) for _, task in parts]
    chunked, _ = merge_evaluations(parts, results, 4, 2, 2)
    np.testing.assert_array_equal(chunked, together)
    # the draws are samples: another seed or the mean action give other returns
    assert not np.array_equal(_stochastic([nets[2]], [stats[2]], [2], seed=8)[0], alone[0])
    mean = evaluate_networks([nets[2]], "mo-hopper-2d-v4", stats[2], 2, 0.99, 7, deterministic=True)
    assert not np.array_equal(mean[0], alone[0])


def test_emos_evaluates_with_sampled_actions_when_asked(fresh):
    for det in (True, False):
        agent = EMOS("mo-hopper-2d-v4", seed=4, deterministic_eval=det, **SMALL)
        agent.evaluate_members([1, 3])
        seed = int(agent.eval_seeds[1])
        nets = [agent.agents[i].networks for i in (1, 3)]
        stats = [agent.member_obs_stats(i) for i in (1, 3)]
        expected = evaluate_networks(nets, agent.env_id, stats, 2, agent.gamma, seed, deterministic=det, members=[1, 3])
        np.testing.assert_array_equal(agent.episode_returns[[1, 3]], expected)
        other = evaluate_networks(nets, agent.env_id, stats, 2, agent.gamma, seed, deterministic=not det, members=[1, 3])
        assert not np.array_equal(agent.episode_returns[[1, 3]], other)


@pytest.mark.slow
def test_sampled_evaluations_are_the_same_with_one_or_two_worker_processes():
    runs = []
    for workers, backend in ((1, "process"), (2, None)):
        agent = EMOS("mo-hopper-2d-v4", seed=3, member_normalizers=True, deterministic_eval=False, workers=workers,
                     backend=backend, **SMALL)
        agent.train(agent.warmup_steps_needed() + 2 * 2 * agent.num_envs * agent.steps_per_iteration, ref_point=REF)
        runs.append(agent)
    one, two = runs
    assert two.generation == 2
    np.testing.assert_array_equal(one.episode_returns, two.episode_returns)
    np.testing.assert_array_equal(np.array(one.archive.evaluations), np.array(two.archive.evaluations))
