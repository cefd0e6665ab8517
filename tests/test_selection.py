"""Selection heuristics (thesis 4.2) against numbers computed by hand from the equations."""

import math

import numpy as np
import pytest

from emos_plugin import selection as sel


def test_regret_is_euclidean_distance_to_reference():
    e = np.array([[3.0, 4.0], [0.0, 0.0], [-97.0, -96.0]])
    assert sel.regret(e, np.zeros(2)) == pytest.approx([5.0, 0.0, math.sqrt(97**2 + 96**2)])
    assert sel.regret(e[2:], np.array([-100.0, -100.0])) == pytest.approx([5.0])


def test_uncertainty_is_variance_across_objectives():
    # var([1, 3]) = 1; var([2, 2]) = 0; var([0, 4, 8]) = (16 + 0 + 16) / 3
    assert sel.uncertainty(np.array([[1.0, 3.0], [2.0, 2.0]])) == pytest.approx([1.0, 0.0])
    assert sel.uncertainty(np.array([[0.0, 4.0, 8.0]])) == pytest.approx([32.0 / 3.0])


def test_episode_uncertainty_is_variance_across_episodes_mean_over_objectives():
    # policy 0: objective 1 episodes (0, 2) var 1; objective 2 episodes (5, 5) var 0 -> 0.5
    r = np.array([[[0.0, 5.0], [2.0, 5.0]]])
    assert sel.episode_uncertainty(r) == pytest.approx([0.5])
    with pytest.raises(ValueError, match="episode_returns"):
        sel.episode_uncertainty(np.zeros((2, 1, 2)))


def test_exploration_weight_decays_from_scale():
    assert sel.exploration_weight(0, 100) == pytest.approx(0.8)
    assert sel.exploration_weight(100, 100) == pytest.approx(0.8 * math.exp(-1))  # 0.29430355...
    assert sel.exploration_weight(50, 100, scale=0.5) == pytest.approx(0.5 * math.exp(-0.5))


def test_selection_score_by_hand():
    # alpha = 0.8 e^-1 = 0.2943035529, beta = 0.7056964471, R = 5, U = var(3, 4) = 0.25
    s = sel.selection_scores(np.array([[3.0, 4.0]]), np.zeros(2), 100, 100)
    assert s == pytest.approx([-5 * 0.7056964471 - 0.25 * 0.2943035529])
    assert s[0] == pytest.approx(-3.6020581236)


def test_selection_score_uses_given_uncertainties():
    s = sel.selection_scores(np.array([[3.0, 4.0]]), np.zeros(2), 0, 100, uncertainties=np.array([10.0]))
    assert s == pytest.approx([-5 * 0.2 - 10 * 0.8])


def test_select_worst_takes_lowest_score_and_best_the_highest():
    scores = np.array([-1.0, -7.0, -3.0, 0.5])
    assert sel.select_policies(scores, "worst", 1).tolist() == [1]
    assert sel.select_policies(scores, "worst", 2).tolist() == [1, 2]
    assert sel.select_policies(scores, "best", 1).tolist() == [3]
    with pytest.raises(ValueError, match="strategy"):
        sel.select_policies(scores, "median")
    with pytest.raises(ValueError, match="n must"):
        sel.select_policies(scores, "worst", 5)


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="reference"):
        sel.regret(np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="evaluations"):
        sel.uncertainty(np.zeros(3))
    with pytest.raises(ValueError, match="total_timesteps"):
        sel.exploration_weight(0, 0)


def test_ideal_point_is_componentwise_max():
    assert sel.ideal_point(np.array([[1.0, 5.0], [3.0, 2.0]])).tolist() == [3.0, 5.0]


def test_gap_weight_of_a_hand_built_front():
    from emos_plugin.weights import gap_weight, largest_gap

    front = np.array([[0.0, 1.0], [0.2, 0.95], [0.3, 0.9], [0.9, 0.2], [1.0, 0.0], [0.1, 0.1]])  # last: dominated
    assert largest_gap(front) == (2, 3)
    w, gap = gap_weight(front)
    # normal to the segment (0.3, 0.9) -> (0.9, 0.2): (0.9 - 0.2, 0.9 - 0.3) / 1.3
    assert gap == (2, 3) and w == pytest.approx([0.7 / 1.3, 0.6 / 1.3])
    assert float(w @ front[2]) == pytest.approx(float(w @ front[3]))
    assert gap_weight(np.array([[1.0, 1.0], [0.5, 0.5]])) is None  # one non-dominated point: no gap


def test_least_covered_weight():
    from emos_plugin.weights import least_covered_weight

    cands = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1 / 3, 1 / 3, 1 / 3]])
    members = np.array([[0.9, 0.1, 0], [0, 0.9, 0.1], [0.3, 0.3, 0.4]])
    assert np.array_equal(least_covered_weight(cands, members), np.float32([0, 0, 1]))


def test_rescale_puts_objectives_on_unit_range():
    pts = np.array([[0.0, 10.0], [300.0, 40.0], [150.0, 25.0]])
    r = sel.objective_ranges(pts)
    assert np.allclose(sel.rescale(pts, r), [[0, 0], [1, 1], [0.5, 0.5]])
    flat = sel.objective_ranges(np.array([[1.0, 5.0], [2.0, 5.0]]))
    assert flat[1][1] == 1.0  # a zero span is not divided by
