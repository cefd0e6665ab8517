"""End-to-end EMOS runs on short budgets: archive, determinism, wandb offline files, warm-up weights."""

from pathlib import Path

import numpy as np
import pytest
from morl_baselines.common.pareto import ParetoArchive
from morl_baselines.multi_policy.pgmorl.pgmorl import PGMORL

from emos_plugin import EMOS, ArchivedPolicy
from tests.conftest import tiny_budget


def _run(env_id, seed=0, generations=2, **kw):
    agent = EMOS(env_id, seed=seed, **kw)
    ref = np.full(agent.reward_dim, -100.0)
    agent.train(tiny_budget(agent, generations), ref_point=ref)
    return agent


def test_is_a_pgmorl_with_thesis_defaults():
    agent = EMOS("mo-hopper-2d-v4", log=False, progress_bar=False)
    assert isinstance(agent, PGMORL)
    c = agent.config
    assert (agent.pop_size, c.num_parents, c.recombination_rate, c.base_mutation_rate) == (4, 2, 0.8, 0.05)
    assert c.adaptive_mutation and c.adaptive_novelty and c.update_strategy == "worst"
    assert len(agent.agents) == 4 and agent.predictor is None


def test_warmup_weights_span_the_simplex():
    w2 = np.array([a.np_weights for a in EMOS("mo-hopper-2d-v4", log=False).agents])
    assert w2 == pytest.approx(np.array([[0, 1], [1 / 3, 2 / 3], [2 / 3, 1 / 3], [1, 0]]), abs=1e-6)
    w3 = np.array([a.np_weights for a in EMOS("mo-hopper-v4", log=False).agents])
    assert w3.shape == (4, 3) and np.allclose(w3.sum(axis=1), 1)
    assert (w3.max(axis=0) > 0.9).all()  # every objective, the first included, is someone's extreme
    torch_w = np.array([a.weights.numpy() for a in EMOS("mo-hopper-2d-v4", log=False).agents])
    assert np.allclose(torch_w, w2)  # the weights MOPPO scalarizes with, not only np_weights


@pytest.mark.parametrize("env_id", ["mo-hopper-2d-v4", "mo-halfcheetah-v4", "mo-hopper-v4"])
@pytest.mark.slow
def test_end_to_end_archive_and_offline_wandb(env_id, tmp_path, tiny_kwargs):
    kw = {**tiny_kwargs, "log": True}
    agent = _run(env_id, wandb_mode="offline", wandb_dir=str(tmp_path), **kw)
    assert isinstance(agent.archive, ParetoArchive) and len(agent.archive.evaluations) > 0
    front = np.array(agent.archive.evaluations)
    assert front.shape[1] == agent.reward_dim and np.isfinite(front).all()
    assert all(isinstance(p, ArchivedPolicy) for p in agent.archive.individuals)
    assert agent.generation == 2 and 0.8 * tiny_budget(agent, 2) < agent.global_step <= tiny_budget(agent, 2)
    runs = list(Path(tmp_path, "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and list(runs[0].glob("*.wandb"))
    assert np.isfinite(agent.fitness_values).all()


def test_same_seed_same_archive(tiny_kwargs):
    a = _run("mo-hopper-2d-v4", seed=5, **tiny_kwargs)
    b = _run("mo-hopper-2d-v4", seed=5, **tiny_kwargs)
    c = _run("mo-hopper-2d-v4", seed=6, **tiny_kwargs)
    assert np.array_equal(np.array(a.archive.evaluations), np.array(b.archive.evaluations))
    assert np.array_equal(a.evaluations, b.evaluations)
    assert not np.array_equal(a.evaluations, c.evaluations)


def test_generation_records_selection_and_evolution(tiny_kwargs):
    agent = _run("mo-hopper-2d-v4", generations=3, **tiny_kwargs)
    gens = [h for h in agent.history if "selected" in h]
    assert len(gens) == 3
    for h in gens:
        assert 0 <= h["selected"] < 4 and h["replaced"] not in h["parents"]
        assert h["replaced"] not in h["selected_all"]  # protect_updated: the update is not thrown away
        assert 0 < h["mutation_rate"] <= 0.05 and h["crossover"] in (0, 1)
        assert 0 < h["alpha"] <= 0.8 and h["beta"] == pytest.approx(1 - h["alpha"])


def test_archived_policy_works_in_morl_baselines_eval(tiny_kwargs):
    import mo_gymnasium as mo_gym
    from morl_baselines.common.evaluation import policy_evaluation_mo

    agent = _run("mo-hopper-2d-v4", generations=1, **tiny_kwargs)
    policy = agent.archive.individuals[0]
    out = policy_evaluation_mo(policy, mo_gym.make("mo-hopper-2d-v4"), np.array([0.5, 0.5]), rep=1)
    assert np.isfinite(out[-1]).all()


def test_selected_policy_is_the_only_one_trained(tiny_kwargs):
    import torch
    from torch.nn.utils import parameters_to_vector

    agent = EMOS("mo-hopper-2d-v4", seed=2, **tiny_kwargs)
    ref = np.array([-100.0, -100.0])
    agent.train(tiny_budget(agent, 1), ref_point=ref, callback=lambda a: False)
    # one more generation by hand, with evolution disabled by making the replaced slot observable
    agent.total_timesteps = agent.global_step + 10**6
    before = [parameters_to_vector(a.networks.parameters()).detach().clone() for a in agent.agents]
    info = agent.run_generation(ref)
    after = [parameters_to_vector(a.networks.parameters()).detach() for a in agent.agents]
    changed = {i for i in range(4) if not torch.equal(before[i], after[i])}
    assert changed == {info["selected"], info["replaced"]} and len(changed) == 2


def test_callback_stops_training(tiny_kwargs):
    agent = EMOS("mo-hopper-2d-v4", seed=0, **tiny_kwargs)
    agent.train(tiny_budget(agent, 5), ref_point=np.array([-100.0, -100.0]), callback=lambda a: a.generation >= 1)
    assert agent.generation == 1
