"""Options of a run that the other tests leave out: several children per generation, a known front."""

import numpy as np
import pytest
import torch
from torch.nn.utils import parameters_to_vector

from emos_plugin import EMOS

REF = np.array([-100.0, -100.0])
SMALL = dict(num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1,
             num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False)


def _vec(agent, i):
    return parameters_to_vector(agent.agents[i].networks.parameters()).detach().clone()


def test_two_children_replace_the_two_weakest_non_elites():
    agent = EMOS("mo-hopper-2d-v4", seed=0, pop_size=5, num_offspring=2, child_weight="slot", **SMALL)
    agent.fitness_values = np.array([2.0, 5.0, 0.0, 4.0, 1.0])  # parents 1, 3; weakest 2, then 4
    before = [_vec(agent, i) for i in range(5)]
    step = agent.evolve()
    assert step.parents.tolist() == [1, 3] and step.replaced.tolist() == [2, 4]
    assert len(step.mutation_rates) == len(step.parent_pairs) == len(step.crossover) == 2
    assert all(pair == [1, 3] for pair in step.parent_pairs)
    after = [_vec(agent, i) for i in range(5)]
    for i in (0, 1, 3):
        assert torch.equal(after[i], before[i])
    assert not torch.equal(after[2], before[2]) and not torch.equal(after[4], before[4])
    assert not torch.equal(after[2], after[4])  # two draws, two children
    # the updated member 4 is protected while enough others remain: member 0 goes instead
    agent.fitness_values = np.array([2.0, 5.0, 0.0, 4.0, 1.0])
    assert agent.evolve([4]).replaced.tolist() == [2, 0]
    # with too few others left, protection gives way (pop 5 - 2 parents - 2 protected < 2 children)
    assert agent.evolve([2, 4]).replaced.tolist() == [2, 4]


@pytest.mark.slow
def test_a_generation_with_two_children_fine_tunes_and_records_both():
    agent = EMOS("mo-hopper-2d-v4", seed=1, pop_size=4, num_offspring=2, **SMALL)
    batch = agent.num_envs * agent.steps_per_iteration
    agent.train(agent.warmup_steps_needed() + (1 + 2) * batch, ref_point=REF)  # one update, two fine-tunes
    assert agent.generation == 1 and len(agent.children) == 2
    slots = [c["slot"] for c in agent.children]
    assert len(set(slots)) == 2 and not set(slots) & set(agent.history[-1]["parents"])
    assert all(c["finetune_iterations"] == 1 for c in agent.children)


@pytest.mark.slow
def test_known_pareto_front_gives_the_logged_igd(tmp_path, logged_rows):
    logged = logged_rows
    agent = EMOS("mo-hopper-2d-v4", seed=0, **{**SMALL, "log": True}, wandb_mode="offline", wandb_dir=str(tmp_path))
    known = [np.array([200.0, 0.0]), np.array([0.0, 150.0])]
    agent.train(agent.warmup_steps_needed(), ref_point=REF, known_pareto_front=known)
    igd = [d["eval/igd"] for d in logged if "eval/igd" in d]
    assert len(igd) == 2  # at step 0 and after the warm-up
    # IGD: mean over the known points of the distance to the nearest point of the logged (non-dominated) front
    front = np.array(agent.history[-1]["front"])
    dist = np.linalg.norm(np.array(known)[:, None, :] - front[None, :, :], axis=2).min(axis=1)
    assert igd[-1] == pytest.approx(dist.mean(), rel=1e-9)
