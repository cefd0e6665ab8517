"""The generation's steps: chosen once from the configuration, fed plain arrays, extended by one registration."""

import numpy as np
import pytest

from emos_plugin import EMOS
from emos_plugin import config as config_module
from emos_plugin import pipeline
from emos_plugin.config import EMOSConfig, preset_config
from emos_plugin.evolution import select_weakest
from emos_plugin.pipeline import Pipeline, View


def _view(evaluations, archive=(), roots=None, ref=None, budget=0, total=100):
    e = np.asarray(evaluations, dtype=np.float64)
    return View(e, e[:, None, :].repeat(2, axis=1), np.asarray(archive, dtype=np.float64).reshape(-1, e.shape[1]),
                np.full(e.shape, 0.5), np.arange(len(e)) if roots is None else np.asarray(roots), budget, total,
                None if ref is None else np.asarray(ref, dtype=np.float64), 0.2)


def test_each_preset_is_its_list_of_steps():
    thesis = Pipeline.from_config(preset_config("thesis", 4)).steps()
    assert thesis == ["select:worst", "weights:random", "update", "evaluate", "fitness:thesis", "replace:weakest",
                      "crossover:any", "child_weight:slot", "mutate", "finetune", "evaluate", "accept:always"]
    default = Pipeline.from_config(preset_config("default", 4)).steps()
    assert default[1] == "weights:keep" and "crossover:related" in default and "child_weight:gap" in default
    assert Pipeline.from_config(preset_config("independent", 4)).steps() == \
        ["select:worst", "weights:keep", "update", "evaluate", "fitness:thesis"]
    variant = Pipeline.from_config(EMOSConfig(fitness_mode="hv-contribution", child_acceptance="hypervolume",
                                              replacement="dominated"))
    assert variant.fitness is pipeline.hv_contribution_fitness and variant.acceptance is pipeline.keeps_hypervolume
    assert variant.replacement is pipeline.dominated


def test_view_ranges_span_population_and_archive():
    view = _view([[0.0, 10.0], [4.0, 2.0]], archive=[[8.0, 0.0]])
    low, span = view.ranges
    assert np.allclose(low, [0.0, 0.0]) and np.allclose(span, [8.0, 10.0])
    assert np.allclose(view.ideal(), [8.0, 10.0])


def test_thesis_fitness_by_hand():
    # raw returns, population novelty with k = 1: each member's nearest other member
    cfg = EMOSConfig(pop_size=3, novelty_k=1, adaptive_novelty=False, novelty_weight=0.5)
    fit = pipeline.thesis_fitness(_view([[0.0, 0.0], [3.0, 4.0], [3.0, 0.0]]), cfg)
    assert np.allclose(fit.novelty, [3.0, 4.0, 3.0])
    assert np.allclose(fit.values, [0.5 * 0 + 0.5 * 3, 0.5 * 7 + 0.5 * 4, 0.5 * 3 + 0.5 * 3])
    assert fit.omega == 0.5 and fit.mutation is fit.values and fit.hv_contributions is None


def test_replacement_steps_keep_parents_and_protected_members():
    cfg = EMOSConfig(pop_size=4)
    view = _view([[1.0, 1.0], [5.0, 5.0], [4.0, 4.0], [0.5, 0.5]])
    fitness = np.array([2.0, 10.0, 8.0, 1.0])
    parents = np.array([1, 2])
    assert pipeline.weakest(view, fitness, parents, None, cfg).tolist() == [3]
    assert pipeline.weakest(view, fitness, parents, [3], cfg).tolist() == [0]  # 3 protected, 0 remains
    # every non-parent protected: protection is dropped rather than creating no child
    assert pipeline.weakest(view, fitness, parents, [0, 3], cfg).tolist() == [3]
    # "dominated": member 0 (1, 1) and member 3 (0.5, 0.5) are dominated; the first two points are not
    front = _view([[1.0, 9.0], [5.0, 5.0], [9.0, 1.0], [0.5, 0.5]])
    assert pipeline.dominated(front, fitness, parents, None, cfg).tolist() == [3]
    # member 3 protected, the others on the front or parents: no child this generation
    assert pipeline.dominated(front, fitness, parents, [3], cfg).tolist() == []


def test_register_refuses_unknown_stages_and_non_callables():
    with pytest.raises(ValueError, match="stage must be one of"):
        pipeline.register("mutation", "x", lambda *a: None)
    with pytest.raises(ValueError, match="callable"):
        pipeline.register("replacement", "x", 3)
    with pytest.raises(ValueError, match="replacement"):
        EMOSConfig(replacement="oldest")  # not registered


def test_a_registered_replacement_is_one_function_and_one_call(monkeypatch, tiny_kwargs):
    table = pipeline.REGISTRIES["replacement"][1]
    monkeypatch.setitem(pipeline.REGISTRIES, "replacement", ("replacement", dict(table)))
    monkeypatch.setattr(config_module, "REPLACEMENTS", config_module.REPLACEMENTS)
    seen = {}

    def highest_root(view, fitness, parents, protected, cfg):
        """Replace the member of the highest lineage root outside the exclusions (a test rule)."""
        seen["evaluations"] = view.evaluations
        exclude = pipeline.replacement_exclusions(view, parents, protected, cfg)
        return select_weakest(-view.roots.astype(float), exclude, cfg.num_offspring)

    pipeline.register("replacement", "highest-root", highest_root)
    agent = EMOS("mo-hopper-2d-v4", seed=1, pop_size=5, replacement="highest-root", **tiny_kwargs)
    assert agent.pipeline.replacement is highest_root and "replace:highest-root" in agent.pipeline.steps()
    agent.fitness_values = np.array([5.0, 4.0, 0.0, 1.0, 2.0])  # parents 0, 1; the weakest would be 2
    step = agent.evolve()
    assert step.replaced.tolist() == [4]  # the highest root outside the parents
    assert isinstance(seen["evaluations"], np.ndarray)  # fed plain arrays


@pytest.mark.slow
def test_emos_trains_end_to_end_with_another_learner(tiny_kwargs, ref2):
    # the learner seam: a linear-Gaussian REINFORCE learner instead of MOPPO, through warm-up and generations
    from tiny_learner import LinearGaussian, TinyEMOS, TinyLearner

    from emos_plugin.learner_protocol import Learner, PolicyNetwork

    agent = TinyEMOS("mo-hopper-2d-v4", seed=5, pop_size=4, **{**tiny_kwargs, "steps_per_iteration": 32})
    assert all(isinstance(a, TinyLearner) and isinstance(a, Learner) for a in agent.agents)
    assert all(isinstance(m.network, LinearGaussian) and isinstance(m.network, PolicyNetwork) for m in agent.members)
    before = [m.parameters().detach().clone() for m in agent.members]
    batch = agent.num_envs * agent.steps_per_iteration
    agent.train(agent.warmup_steps_needed() + 3 * 2 * batch, ref_point=ref2)
    assert agent.generation >= 2 and len(agent.children) >= 2  # generations ran, children were made
    assert all(a.iterations >= 1 for a in agent.agents)
    assert all(not th_equal(b, m.parameters()) for b, m in zip(before, agent.members))
    assert np.all(np.isfinite(agent.evaluations)) and len(agent.archive.evaluations) >= 1
    with pytest.raises(ValueError, match="trains in process"):
        TinyEMOS("mo-hopper-2d-v4", seed=5, member_normalizers=True, workers=2, **tiny_kwargs)


def th_equal(a, b):
    import torch

    return torch.equal(a.detach(), b.detach())


def test_iterations_within_the_budget_by_hand():
    from emos_plugin.pipeline import iterations_within

    assert iterations_within(2, 100_000, 8192, 1) == 2  # room for both
    assert iterations_within(2, 20_000, 8192, 2) == 1  # 20,000 // 16,384
    assert iterations_within(1, 8191, 8192, 1) == 0  # less than one iteration left
    # charged evaluations can overspend the budget: no negative iteration count (records, fine-tune rules)
    assert iterations_within(1, -5000, 8192, 1) == 0
