"""The iteration size and schedule of a benchmark spec (benchmarks/schedule.py): a spec without its own rollout
trains with the env's learner and keeps its warm-up and generations in env steps; one with its own keeps its counts;
plain PGMORL is untouched."""

from __future__ import annotations

import dataclasses

import pytest

import benchmarks.adapters
from benchmarks import tune
from benchmarks.config import parse_overrides, resolve_algo, resolved_config, scheduled_params, validate_spec
from benchmarks.schedule import REFERENCE_BATCH, rescaled, schedule_counts
from emos_plugin.learner import LEARNER_PRESETS, LearnerConfig
from tests.benchmark_helpers import ENV, tiny_env

SCHEDULE = ("warmup_iterations", "evolutionary_iterations")


def emos_agent(spec):
    """The EMOS the benchmark adapter of ``spec`` builds on ENV (nothing trained)."""
    from benchmarks.adapters.emos import EMOSAdapter, IndependentMOPPOAdapter

    adapter = object.__new__(IndependentMOPPOAdapter if spec.algo == "moppo-indep" else EMOSAdapter)
    adapter.spec, adapter.env, adapter.seed = spec, tiny_env(ENV), 0
    return adapter.make_agent()


def counts(obj) -> tuple:
    return tuple(obj[k] if isinstance(obj, dict) else getattr(obj, k) for k in SCHEDULE)


def test_rescaled_counts_by_hand():
    assert REFERENCE_BATCH == 4 * 2048
    assert rescaled(10, 8192, 2048) == 40 and rescaled(2, 8192, 2048) == 8 and rescaled(1, 8192, 2048) == 4
    assert rescaled(10, 8192, 3000) == 27  # 81,920 / 3,000 = 27.3
    assert rescaled(1, 8192, 32768) == 1 and rescaled(10, 8192, 32768) == 2  # >= 1; 2.5 rounds to 2
    assert rescaled(None, 8192, 2048) is None and rescaled(7, 2048, 2048) == 7


@pytest.mark.parametrize("algo, gen", [("emos", 8), ("moppo-indep", 4)])
def test_an_env_preset_rollout_keeps_the_m1_schedule_in_env_steps(monkeypatch, algo, gen):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {"steps_per_iteration": 512})
    spec = resolve_algo(algo, "m1")
    resolved = resolved_config(spec, ENV)
    assert (resolved["learner"]["num_envs"], resolved["learner"]["steps_per_iteration"]) == (4, 512)
    assert resolved["schedule"] == {"warmup_iterations": 40, "evolutionary_iterations": gen}
    agent = emos_agent(spec)
    assert (agent.num_envs, agent.steps_per_iteration, agent.learner.steps_per_iteration) == (4, 512, 512)
    assert counts(agent) == (40, gen)
    assert agent.learner == LearnerConfig.from_dict(resolved["learner"])
    # the same env steps per warm-up and generation as the 8,192-step iterations the preset states them for
    assert agent.warmup_iterations * agent.learner.batch_size == spec.params["warmup_iterations"] * REFERENCE_BATCH


@pytest.mark.parametrize("name, preset, sets, learner, want", [
    ("emos@zoo-learner", "m1", [], (4, 512), (40, 8)),            # its own rollout and its own 4x counts
    ("moppo-indep@zoo-learner-training", "m1", [], (4, 512), (40, 4)),
    ("emos", "m1", ["steps_per_iteration=2048"], (4, 2048), (10, 2)),  # a --set rollout keeps the counts
    ("emos", "m1", ["num_envs=2"], (2, 1024), (10, 2)),            # either size argument sets the size
    ("emos", "laptop", [], (4, 512), (4, 4)),
    ("moppo-indep", "tiny", [], (2, 64), (1, 1)),
])
def test_a_spec_that_sets_its_iteration_size_keeps_its_counts(monkeypatch, name, preset, sets, learner, want):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {"steps_per_iteration": 1024})
    over = parse_overrides([f"{name}.{s}" for s in sets])
    spec = resolve_algo(name, preset, over)
    validate_spec(spec, over)
    resolved = resolved_config(spec, ENV)
    assert (resolved["learner"]["num_envs"], resolved["learner"]["steps_per_iteration"]) == learner
    assert counts(resolved["schedule"]) == want == counts(spec.params)


@pytest.mark.parametrize("name, preset, want", [("emos", "m1", (10, 2)), ("moppo-indep", "m1", (10, 1)),
                                                ("emos", None, (80, 20)), ("moppo-indep", None, (80, 1)),
                                                ("emos@thesis", "m1", (10, 2))])
def test_with_empty_presets_the_resolved_configuration_is_the_one_of_4_x_2048_steps(monkeypatch, name, preset, want):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {})
    spec = resolve_algo(name, preset)
    assert "num_envs" not in spec.params and "steps_per_iteration" not in spec.params
    resolved = resolved_config(spec, ENV)
    assert counts(resolved["schedule"]) == want
    assert resolved["learner"] == LearnerConfig().to_dict()
    # the same as with the sections' former explicit 4 x 2048 rollout
    explicit = dataclasses.replace(spec, params={**spec.params, "num_envs": 4, "steps_per_iteration": 2048})
    assert resolved_config(explicit, ENV) == resolved
    assert scheduled_params(spec, ENV) == spec.params


@pytest.mark.parametrize("name", ["pgmorl", "pgmorl-frozen"])
def test_plain_pgmorl_keeps_its_rollout_and_schedule_whatever_the_env_preset(monkeypatch, name):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {"steps_per_iteration": 512})
    spec = resolve_algo(name, "m1")
    assert scheduled_params(spec, ENV) == spec.params
    agent = benchmarks.adapters.make_adapter(spec, tiny_env(), 0).agent
    assert (agent.num_envs, agent.steps_per_iteration, agent.pop_size) == (4, 2048, 6)
    assert (agent.warmup_iterations, agent.evolutionary_iterations) == (8, 4)
    assert (agent.num_minibatches, agent.update_epochs) == (32, 10)


@pytest.mark.parametrize("preset_entry, size, want", [({"steps_per_iteration": 512}, (4, 512), (32, 16)),
                                                      ({}, (4, 2048), (8, 4))])
def test_pgmorl_frozen_tuned_takes_the_env_preset_rollout_on_the_same_env_steps(monkeypatch, preset_entry, size, want):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, preset_entry)
    adapter = benchmarks.adapters.make_adapter(resolve_algo("pgmorl-frozen@tuned", "m1"), tiny_env(), 0)
    agent = adapter.agent
    assert (agent.num_envs, agent.steps_per_iteration) == size == (adapter.learner.num_envs,
                                                                  adapter.learner.steps_per_iteration)
    assert (agent.warmup_iterations, agent.evolutionary_iterations) == want
    assert all(m.steps_per_iteration == size[1] for m in agent.agents)


def test_a_trial_keeps_the_base_schedule_in_env_steps_under_an_env_preset(monkeypatch):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {"steps_per_iteration": 512})
    over = parse_overrides(["moppo-indep.budget_counts_evaluations=true", "moppo-indep.env_stack=vector"])
    base = resolve_algo("moppo-indep", "m1", over)
    objective = tune.Objective(base=base, env=tiny_env(ENV), space=(), steps=1_000_000)
    assert counts(resolved_config(base, ENV)["schedule"]) == (40, 4)  # the base on the env's 512-step rollout
    for drawn, want in (({"steps_per_iteration": 512}, (40, 4)), ({"steps_per_iteration": 2048}, (10, 1)),
                        ({"steps_per_iteration": 1024}, (20, 2)), ({"learner.gamma": 0.99}, (40, 4))):
        spec = objective.task(drawn).algo
        assert counts(resolved_config(spec, ENV)["schedule"]) == want, drawn
    assert counts(objective.task({"learner.gamma": 0.99}).algo.params) == (10, 1)  # stated for 8,192 steps


def test_schedule_counts_of_a_learner_name_ignore_the_env_preset(monkeypatch):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {"steps_per_iteration": 512})
    spec = resolve_algo("moppo-indep@eval-budget-morl-baselines-training", "m1")
    assert schedule_counts(spec.params, ENV) == {"warmup_iterations": 10, "evolutionary_iterations": 1}
    assert counts(schedule_counts(resolve_algo("moppo-indep", "m1").params, ENV)) == (40, 4)
