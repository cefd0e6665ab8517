"""scripts/bench_throughput.py and scripts/bench_parallel.py measure a named learner (default morl-baselines'
MOPPO values, the learner of docs/throughput.md and docs/parallel.md), not the env's LEARNER_PRESETS entry."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import pytest

from emos_plugin.learner import LEARNER_PRESETS, LearnerConfig

ROOT = Path(__file__).resolve().parents[1]
ENV = "mo-hopper-2d-v4"
PRESET = {"num_envs": 2, "steps_per_iteration": 256, "num_minibatches": 8, "actor_hidden": [32, 32],
          "scalarization": "raw"}


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"script_{name}", ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_throughput_measures_morl_baselines_at_its_documented_rollout_whatever_the_preset(monkeypatch):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(PRESET))
    bt = _script("bench_throughput")

    def learner(name, steps=None):
        return bt._learner(argparse.Namespace(learner=name, steps_per_iteration=steps), ENV)

    assert learner("morl-baselines") == LearnerConfig(steps_per_iteration=512)  # docs/throughput.md's 4 x 512
    assert learner("morl-baselines", 128) == LearnerConfig(steps_per_iteration=128)
    assert learner(ENV) == LearnerConfig.from_dict({**LearnerConfig().to_dict(), **PRESET})  # the preset's own
    assert learner(ENV, 512) == LearnerConfig.from_dict({**LearnerConfig().to_dict(), **PRESET,
                                                         "steps_per_iteration": 512})


def test_parallel_measures_morl_baselines_at_its_documented_sizes_whatever_the_preset(monkeypatch):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(PRESET))
    bp = _script("bench_parallel")

    def learner(name, num_envs=None, steps=None):
        return bp.learner_of(argparse.Namespace(env=ENV, learner=name, num_envs=num_envs, steps_per_iteration=steps))

    assert learner("morl-baselines") == LearnerConfig(num_envs=4, steps_per_iteration=1024)  # docs/parallel.md's
    assert learner(ENV) == LearnerConfig.from_dict({**LearnerConfig().to_dict(), **PRESET})
    assert learner(ENV, num_envs=4).batch_size == 4 * 256


@pytest.mark.parametrize("argv, needle", [(["--learner", "pgmorl"], "--learner must be 'morl-baselines' or an env"),
                                          (["--steps-per-iteration", "3"], "num_minibatches must be <=")])
def test_a_bad_learner_or_size_is_refused_before_anything_runs(capsys, argv, needle):
    with pytest.raises(SystemExit) as exc:
        _script("bench_parallel").main(argv)
    assert exc.value.code == 2 and needle in capsys.readouterr().err
