"""The per-env learner presets are the committed second-stage sweeps' best trials, field for field."""
from pathlib import Path

import optuna
import pytest

from benchmarks.space import nest_params
from emos_plugin.learner import LEARNER_PRESETS, LearnerConfig, learner_for

TUNING = Path(__file__).resolve().parents[1] / "benchmarks" / "tuning"
STUDY_FILES = {"mo-halfcheetah-v4": "learner-halfcheetah.db", "mo-hopper-2d-v4": "learner-hopper.db"}
FILLED = sorted(env for env, entry in LEARNER_PRESETS.items() if entry)


def second_stage_best(env: str) -> optuna.trial.FrozenTrial:
    url = f"sqlite:///{TUNING / STUDY_FILES[env]}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name=f"moppo-indep-{env}-steps1000000-m1", storage=url)
    return study.best_trial


def test_every_filled_preset_has_a_committed_study():
    assert FILLED, "no env has tuned learner values"
    assert set(FILLED) <= set(STUDY_FILES)


@pytest.mark.parametrize("env", FILLED)
def test_a_filled_preset_is_its_second_stage_best_trial(env):
    best = second_stage_best(env)
    tuned = nest_params(best.params)
    values = {**tuned.get("learner", {}), **{k: v for k, v in tuned.items() if k != "learner"}}
    resolved = learner_for(env).to_dict()
    fields = set(LearnerConfig().to_dict())
    assert set(values) <= fields
    assert {k: resolved[k] for k in values} == {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    # the preset sets exactly the trial's fields, nothing the sweep did not choose
    assert set(LEARNER_PRESETS[env]) == set(values)
