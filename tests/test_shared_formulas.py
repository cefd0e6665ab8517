"""Each formula lives in one place: the annealed weights, the score S, the warm-up budget, Pareto
dominance, and the objective ranges of one evolutionary step."""

import math

import numpy as np
import pytest

from emos_plugin import EMOS
from emos_plugin import evolution as ev
from emos_plugin import selection as sel
from emos_plugin.config import warmup_steps
from emos_plugin.inference import uncertainty_choice

SMALL = dict(num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1,
             num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False)


def test_alpha_and_omega_are_one_annealed_weight():
    assert sel.exploration_weight is sel.annealed_weight and ev.novelty_weight is sel.annealed_weight
    assert sel.annealed_weight(30, 60, 0.4) == pytest.approx(0.4 * math.exp(-0.5))


def test_weighted_scores_by_hand_and_the_inference_choice_uses_them():
    e, r = np.array([[4.0, 0.0], [2.0, 2.0]]), np.array([4.0, 4.0])
    # R = (4, 2.828427), U = (4, 0); alpha = 0.25: S = -0.75 R - 0.25 U
    s = sel.weighted_scores(e, r, 0.25)
    np.testing.assert_allclose(s, [-0.75 * 4 - 1.0, -0.75 * math.sqrt(8)])
    np.testing.assert_allclose(sel.selection_scores(e, r, 50, 100, 0.5), sel.weighted_scores(e, r, 0.5 * math.exp(-0.5)))
    assert uncertainty_choice(e, r, 0.25) == int(np.argmax(s)) == 1
    # alpha = 0: the lowest regret
    assert uncertainty_choice(np.array([[4.0, 3.9], [2.0, 2.0]]), r, 0.0) == 0
    with pytest.raises(ValueError, match="alpha must lie in"):
        sel.weighted_scores(e, r, 1.5)


def test_the_warmup_budget_is_one_formula():
    agent = EMOS("mo-hopper-2d-v4", seed=0, pop_size=3, **SMALL)
    assert warmup_steps(1, 3, 2, 64) == 384 == agent.warmup_steps_needed()


def test_dominance_is_morl_baselines():
    assert ev.dominated_by(np.array([1.0, 1.0]), np.array([[1.0, 2.0], [0.0, 5.0]]))
    assert not ev.dominated_by(np.array([1.0, 1.0]), np.array([[1.0, 1.0], [0.0, 5.0]]))  # equal is not dominance
    assert ev.replaceable(np.array([[1.0, 1.0], [1.0, 1.0], [2.0, 0.0], [0.0, 0.5]])).tolist() == [False, True, False, True]


def test_one_evolutionary_step_computes_the_objective_ranges_once(monkeypatch):
    agent = EMOS("mo-hopper-2d-v4", seed=0, num_offspring=2, pop_size=5, **SMALL)  # default: gap children
    agent.evaluations = np.array([[0.0, 9.0], [3.0, 7.0], [5.0, 5.0], [9.0, 0.0], [1.0, 1.0]])
    agent.archive.evaluations = [e.copy() for e in agent.evaluations[:4]]
    agent.archive.individuals = [None] * 4
    agent.fitness_values = np.array([1.0, 5.0, 4.0, 2.0, 0.0])
    calls = []
    real = sel.objective_ranges
    monkeypatch.setattr(sel, "objective_ranges", lambda p: calls.append(len(p)) or real(p))
    step = agent.evolve()
    assert calls == [9] and len(step.replaced) == 2  # population (5) and archive (4), once for the gap and both pairs
