"""EMOS.evolve(): the child really replaces the weakest member, the parents stay bit-identical (Algorithm 3)."""

import copy

import numpy as np
import pytest
import torch
from torch.nn.utils import parameters_to_vector

from emos_plugin import EMOS
from emos_plugin import evolution as ev


def _vec(agent):
    return parameters_to_vector(agent.networks.parameters()).detach().clone()


@pytest.fixture
def population(tiny_kwargs):
    agent = EMOS("mo-hopper-2d-v4", seed=3, **tiny_kwargs)
    agent.fitness_values = np.array([1.0, 5.0, 3.0, 0.0])  # parents 1, 2; weakest 3
    return agent


def test_crossover_child_replaces_weakest(population):
    agent = population
    # the thesis's crossover of any two parents (the default crosses only relatives)
    agent.config = type(agent.config)(**{**agent.config.to_dict(), "recombination_rate": 1.0, "crossover_mode": "any",
                                         "child_weight": "slot"})
    before = [_vec(a) for a in agent.agents]
    rng = copy.deepcopy(agent.np_random)
    step = agent.evolve()
    assert step.parents.tolist() == [1, 2] and step.replaced.tolist() == [3]
    assert step.crossover == [True]
    # expected child rebuilt with the same random stream: crossover of parents 1, 2, then mutation
    child, info = ev.recombine(before[1], before[2], 1.0, rng)
    assert info["points"] == step.points[0]
    rate = 0.05 / (1 + 4.0)  # adaptive rate of the parents' mean fitness (5 + 3) / 2
    assert step.mutation_rates == [pytest.approx(rate)]
    expected = ev.mutate(child, rate, rng)
    after = [_vec(a) for a in agent.agents]
    assert torch.allclose(after[3], expected)
    assert not torch.equal(after[3], before[3])
    for i in (0, 1, 2):  # parents and the untouched member are bit-identical
        assert torch.equal(after[i], before[i])
    # the optimizer of the replaced member is fresh (no stale Adam moments)
    assert len(agent.agents[3].optimizer.state) == 0


def test_clone_path_when_no_crossover(population):
    agent = population
    agent.config = type(agent.config)(**{**agent.config.to_dict(), "recombination_rate": 0.0,
                                         "adaptive_mutation": False, "base_mutation_rate": 0.01})
    before = [_vec(a) for a in agent.agents]
    rng = copy.deepcopy(agent.np_random)
    step = agent.evolve()
    assert step.crossover == [False] and step.clone_of[0] in (1, 2)
    rng.random()
    parent = [1, 2][int(rng.integers(2))]
    assert step.clone_of[0] == parent
    expected = ev.mutate(before[parent], 0.01, rng)
    after = _vec(agent.agents[3])
    assert torch.allclose(after, expected)
    assert (after - before[parent]).std().item() == pytest.approx(0.01, rel=0.2)
    assert torch.equal(_vec(agent.agents[1]), before[1]) and torch.equal(_vec(agent.agents[2]), before[2])


def test_child_acts_differently_from_replaced_member(population):
    agent = population
    obs = torch.zeros(1, agent.observation_shape[0])
    old = agent.agents[3].networks.actor_mean(obs).detach().clone()
    agent.evolve()
    assert not torch.allclose(agent.agents[3].networks.actor_mean(obs), old)


def test_just_updated_member_is_not_replaced(population):
    agent = population  # fitness [1, 5, 3, 0]: parents 1, 2; weakest 3
    before = _vec(agent.agents[3])
    step = agent.evolve(protected=[3])
    assert step.replaced.tolist() == [0]
    assert torch.equal(_vec(agent.agents[3]), before)


def test_protection_gives_way_when_no_other_member_is_left(population):
    step = population.evolve(protected=[0, 3])
    assert step.replaced.tolist() == [3]


def _layout(agent, i):
    """(parameter objects, data pointers, storage sizes in bytes) of member ``i``'s network."""
    params = list(agent.agents[i].networks.parameters())
    return ([id(p) for p in params], [p.data_ptr() for p in params],
            [p.untyped_storage().nbytes() for p in params], [p.numel() * p.element_size() for p in params])


def test_child_is_written_into_the_existing_parameters(population):
    """The child's values go into the slot's own parameter tensors: no parameter becomes a view of one flat buffer,
    the layout a checkpoint restore gives (a view layout rounds later updates differently: resume not bit-identical)."""
    agent = population
    ids, ptrs, _, sizes = _layout(agent, 3)
    step = agent.evolve()
    assert step.replaced.tolist() == [3]
    ids_after, ptrs_after, storages, sizes_after = _layout(agent, 3)
    assert ids_after == ids and ptrs_after == ptrs  # the same tensors, written in place
    assert storages == sizes_after == sizes  # each parameter owns exactly its storage


def test_write_parameters_copies_in_place_and_checks_the_length():
    net = torch.nn.Linear(3, 2)
    ptrs = [p.data_ptr() for p in net.parameters()]
    vec = torch.arange(8, dtype=torch.float32)
    ev.write_parameters(vec, net.parameters())
    assert [p.data_ptr() for p in net.parameters()] == ptrs
    assert net.weight.tolist() == [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]] and net.bias.tolist() == [6.0, 7.0]
    vec[0] = 99.0  # no aliasing of the vector
    assert net.weight[0, 0].item() == 0.0
    with pytest.raises(ValueError, match="8 entries"):
        ev.write_parameters(torch.zeros(7), net.parameters())
