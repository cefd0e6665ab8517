"""Fitness wiring (4.3) and the thesis preset's literal Algorithm 3, checked with numbers computed by hand."""

import numpy as np
import pytest

from emos_plugin import EMOS
from emos_plugin import evolution as ev
from emos_plugin.config import PRESETS

REF = np.array([-100.0, -100.0])
SMALL = dict(num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1,
             num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False)
EVALS = np.array([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0], [0.0, 10.0]])
ARCHIVE = [np.array([0.0, 3.0]), np.array([4.0, 0.0])]


def _agent(**kw):
    agent = EMOS("mo-hopper-2d-v4", seed=0, **{**SMALL, **kw})
    agent.evaluations = EVALS.copy()
    agent.archive.evaluations = [a.copy() for a in ARCHIVE]
    agent.archive.individuals = [None, None]
    return agent


def test_mutation_fitness_uses_the_novelty_neighbours_pool():
    # range-scaled fitness, neighbours from the archive, k = 1, static omega = 0.5: the adaptive
    # mutation's raw-return fitness takes its novelty among the raw archive points
    agent = _agent(fitness_scale="range", novelty_neighbours="archive", novelty_k=1, adaptive_novelty=False,
                   novelty_weight=0.5)
    agent.compute_fitness(10**6)
    nearest = np.array([3.0, np.sqrt(10.0), np.sqrt(61.0), 7.0])  # distance to the nearest archive point
    np.testing.assert_allclose(agent.mutation_fitness, 0.5 * EVALS.sum(axis=1) + 0.5 * nearest)
    # "both": the archive and the other members, k = 2
    both = _agent(fitness_scale="range", novelty_neighbours="both", novelty_k=2, adaptive_novelty=False,
                  novelty_weight=0.5)
    both.compute_fitness(10**6)
    two = np.array([(3 + 4) / 2, (np.sqrt(10) + np.sqrt(17)) / 2, (5 + np.sqrt(40)) / 2, (np.sqrt(40) + np.sqrt(45)) / 2])
    np.testing.assert_allclose(both.mutation_fitness, 0.5 * EVALS.sum(axis=1) + 0.5 * two)


def test_novelty_scale_sets_the_adaptive_novelty_weight():
    agent = _agent(novelty_scale=0.3, novelty_k=1)
    agent.global_step = 250
    agent.compute_fitness(1000)
    omega = 0.3 * np.exp(-0.25)
    assert agent.omega == pytest.approx(omega)
    nearest = np.array([5.0, 5.0, 5.0, np.sqrt(40.0)])  # k = 1 among the other members
    np.testing.assert_allclose(agent.fitness_values, (1 - omega) * EVALS.sum(axis=1) + omega * nearest)


def test_the_thesis_preset_replaces_the_argmin_of_the_fitness_even_if_just_updated():
    assert PRESETS["thesis"]["protect_updated"] is False
    agent = EMOS("mo-hopper-2d-v4", seed=0, preset="thesis", **SMALL)
    assert agent.config.protect_updated is False
    agent.fitness_values = np.array([1.0, 5.0, 3.0, 0.0])  # parents 1, 2; the weakest is member 3
    step = agent.evolve([3] if agent.config.protect_updated else None)
    assert step.replaced.tolist() == [3]
    default = EMOS("mo-hopper-2d-v4", seed=0, **SMALL)
    default.fitness_values = np.array([1.0, 5.0, 3.0, 0.0])
    assert default.evolve([3]).replaced.tolist() == [0]  # the default protects the updated member 3


@pytest.mark.slow
def test_the_thesis_preset_trains_end_to_end():
    agent = EMOS("mo-hopper-2d-v4", seed=1, preset="thesis", **SMALL)
    batch = agent.num_envs * agent.steps_per_iteration
    fitness = []  # the fitness each generation's evolve ranked by (not recomputed after it)
    agent.train(agent.warmup_steps_needed() + 3 * batch, ref_point=REF,
                callback=lambda a: fitness.append(a.fitness_values.copy()) if a.generation else None)
    gens = [h for h in agent.history if "replaced" in h]
    assert agent.generation == 3 and len(gens) == 3 and len(fitness) == 3
    for h, f in zip(gens, fitness):  # Algorithm 3: the argmin of the fitness over P outside the parents
        assert h["replaced"] == int(ev.select_weakest(f, np.array(h["parents"]))[0])
    assert len(agent.children) == 3 and all(c["finetune_iterations"] == 0 for c in agent.children)
    assert np.all(np.isfinite(agent.evaluations)) and len(agent.archive.evaluations) >= 1
