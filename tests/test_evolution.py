"""Evolutionary operators (thesis 4.3, Algorithm 3) against numbers computed by hand."""

import math

import numpy as np
import pytest
import torch

from emos_plugin import evolution as ev

LINE = np.array([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]])  # consecutive distances 5, total 10


def test_novelty_k_nearest_in_population():
    assert ev.novelty(LINE, 1) == pytest.approx([5.0, 5.0, 5.0])
    assert ev.novelty(LINE, 2) == pytest.approx([7.5, 5.0, 7.5])
    assert ev.novelty(LINE, 10) == pytest.approx([7.5, 5.0, 7.5])  # k clipped to the 2 neighbours


def test_novelty_against_external_neighbours_skips_own_point():
    archive = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 3.0]])
    # policy (0, 0): the archive's (0, 0) is itself; nearest others are at 1 and 3
    assert ev.novelty(np.array([[0.0, 0.0]]), 2, archive) == pytest.approx([2.0])


def test_novelty_rejects_bad_k():
    for k in (0, -1, 1.5):
        with pytest.raises(ValueError, match="k must"):
            ev.novelty(LINE, k)


def test_novelty_weight_decay():
    assert ev.novelty_weight(0, 10) == pytest.approx(0.8)
    assert ev.novelty_weight(10, 10) == pytest.approx(0.8 * math.exp(-1))


def test_fitness_by_hand():
    # (1 - 0.2) * (3 + 4) + 0.2 * 5 = 6.6
    assert ev.fitness(np.array([[3.0, 4.0]]), np.array([5.0]), 0.2) == pytest.approx([6.6])
    assert ev.fitness(np.array([[3.0, 4.0]]), np.array([5.0]), 0.0) == pytest.approx([7.0])
    with pytest.raises(ValueError, match="weight"):
        ev.fitness(np.array([[3.0, 4.0]]), np.array([5.0]), 1.5)


def test_mutation_rate_follows_thesis_for_positive_fitness():
    assert ev.mutation_rate(1.0, 0.05) == pytest.approx(0.025)
    assert ev.mutation_rate(3.0, 0.05) == pytest.approx(0.0125)
    assert ev.mutation_rate(0.0, 0.05) == pytest.approx(0.05)


@pytest.mark.parametrize("f", [-1.0, -0.5, -5.0, -1e9, 1e12])
def test_mutation_rate_is_finite_and_never_above_base(f):
    m = ev.mutation_rate(f, 0.05)
    assert np.isfinite(m) and 0 < m <= 0.05


def test_mutation_rate_vectorised_and_validated():
    assert ev.mutation_rate(np.array([-1.0, 1.0]), 0.05) == pytest.approx([0.05, 0.025])
    with pytest.raises(ValueError, match="base_rate"):
        ev.mutation_rate(1.0, 0.0)
    with pytest.raises(ValueError, match="fitness"):
        ev.mutation_rate(float("nan"), 0.05)


def test_parents_and_weakest():
    f = np.array([1.0, 5.0, 3.0, 0.0])
    assert ev.select_parents(f, 2).tolist() == [1, 2]
    assert ev.select_weakest(f, np.array([1, 2])).tolist() == [3]
    assert ev.select_weakest(f, np.array([1, 3]), n=2).tolist() == [0, 2]


def test_two_point_crossover_by_hand():
    a, b = torch.arange(10.0), torch.arange(10.0, 20.0)
    child = ev.two_point_crossover(a, b, (2, 5))
    assert child.tolist() == [0, 1, 12, 13, 14, 5, 6, 7, 8, 9]
    assert a.tolist() == list(range(10))  # parents untouched
    with pytest.raises(ValueError, match="points"):
        ev.two_point_crossover(a, b, (5, 11))
    with pytest.raises(ValueError, match="equal length"):
        ev.two_point_crossover(a, torch.zeros(3), (1, 2))


def test_crossover_points_are_sorted_distinct_and_inside():
    rng = np.random.default_rng(0)
    for _ in range(200):
        i1, i2 = ev.crossover_points(7, rng)
        assert 1 <= i1 < i2 <= 6


def test_recombine_crossover_and_clone_paths():
    a, b = torch.zeros(50), torch.ones(50)
    child, info = ev.recombine(a, b, 1.0, np.random.default_rng(1))
    i1, i2 = info["points"]
    assert info["crossover"] and child[i1:i2].eq(1).all() and child[:i1].eq(0).all() and child[i2:].eq(0).all()
    child, info = ev.recombine(a, b, 0.0, np.random.default_rng(1))
    assert not info["crossover"] and torch.equal(child, a if info["clone_of"] == 0 else b)
    picks = [ev.recombine(a, b, 0.0, np.random.default_rng(s))[1]["clone_of"] for s in range(400)]
    assert 0.4 < np.mean(picks) < 0.6  # 50/50 clone


def test_mutate_adds_scaled_standard_normal_noise():
    p = torch.zeros(20000, dtype=torch.float64)
    out = ev.mutate(p, 0.05, np.random.default_rng(0))
    expected = 0.05 * np.random.default_rng(0).standard_normal(20000)
    assert np.allclose(out.numpy(), expected)
    assert out.std().item() == pytest.approx(0.05, rel=0.05)
    assert p.abs().sum() == 0  # input unchanged
    assert torch.equal(ev.mutate(p, 0.0, np.random.default_rng(0)), p)


def test_hypervolume_contributions_by_hand():
    # ref (0, 0): HV{(1,4),(2,2),(4,1)} = 1*4 + 1*2 + 2*1 = 8; without (1,4): 2*2 + 2*1 = 6 -> 2;
    # without (2,2): 1*4 + 3*1 = 7 -> 1; without (4,1): 1*4 + 1*2 = 6 -> 2
    front = np.array([[1.0, 4.0], [2.0, 2.0], [4.0, 1.0]])
    assert ev.hypervolume_contributions(front, np.zeros(2)) == pytest.approx([2.0, 1.0, 2.0])
    # a dominated point and two copies of one point contribute 0; the others keep theirs
    more = np.vstack([front, [[1.0, 1.0]], [[4.0, 1.0]]])
    assert ev.hypervolume_contributions(more, np.zeros(2)) == pytest.approx([2.0, 1.0, 0.0, 0.0, 0.0])
    # ref (1.5, 0): (1,4) is not better than the reference; HV{(2,2),(4,1)} = 0.5*2 + 2*1 = 3,
    # without (2,2): 2.5*1 = 2.5 -> 0.5; without (4,1): 0.5*2 = 1 -> 2
    assert ev.hypervolume_contributions(front, np.array([1.5, 0.0])) == pytest.approx([0.0, 0.5, 2.0])
    with pytest.raises(ValueError, match="ref_point"):
        ev.hypervolume_contributions(front, np.zeros(3))


def test_keeps_hypervolume_by_hand():
    # ref (0, 0): HV{(2,1),(1,2)} = 2*1 + 1*2 - 1*1 = 3
    pop = np.array([[2.0, 1.0], [1.0, 2.0]])
    assert ev.front_hypervolume(pop, np.zeros(2)) == pytest.approx(3.0)
    # a clone of (2,1) in the slot of (1,2): HV 2 < 3, rejected
    assert not ev.keeps_hypervolume(pop, np.array([[2.0, 1.0], [2.0, 1.0]]), np.zeros(2))
    # (1.5,2) in that slot: HV = 2*1 + 1.5*2 - 1.5*1 = 3.5 >= 3, kept
    assert ev.keeps_hypervolume(pop, np.array([[2.0, 1.0], [1.5, 2.0]]), np.zeros(2))
    # a dominated member replaced by another dominated one: HV unchanged (3), kept
    three = np.vstack([pop, [[0.5, 0.5]]])
    assert ev.keeps_hypervolume(three, np.vstack([pop, [[0.4, 0.4]]]), np.zeros(2))
    # points not above the reference add nothing: HV{(2,1)} w.r.t. (1.5, 0) = 0.5
    assert ev.front_hypervolume(pop, np.array([1.5, 0.0])) == pytest.approx(0.5)


def test_replaceable_members_by_hand():
    # (3,1) and (1,3) are on the front; (2,0.5) is dominated by (3,1); the second (1,3) repeats the first
    pop = np.array([[3.0, 1.0], [1.0, 3.0], [2.0, 0.5], [1.0, 3.0]])
    assert ev.replaceable(pop).tolist() == [False, False, True, True]
    # a spread front: nothing to replace
    assert not ev.replaceable(np.array([[3.0, 0.0], [2.0, 2.0], [0.0, 3.0]])).any()
    # equal in one objective, lower in the other: dominated
    assert ev.replaceable(np.array([[2.0, 2.0], [2.0, 1.0]])).tolist() == [False, True]


def test_contribution_ranks_break_ties_by_fitness():
    # contributions 2, 0, 1, 0: the two zeros are ordered by the tie-break (3 < 5)
    ranks = ev.contribution_ranks(np.array([2.0, 0.0, 1.0, 0.0]), np.array([0.0, 5.0, 0.0, 3.0]))
    assert ranks.tolist() == [3.0, 1.0, 2.0, 0.0]
    assert ev.select_weakest(ranks, np.array([0, 2])).tolist() == [3]
