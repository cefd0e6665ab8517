"""The default run is pinned: a short fixed-seed run's final networks and evaluations against committed hashes.

tests/fingerprints.json holds the sha256 of the run of tests/fingerprint_helpers.py (morl-baselines' learner,
whatever the env's LEARNER_PRESETS entry holds; default preset, the
independent control, the default with member normalizers on two worker processes, the default with full-length
evaluations (the default before the lean evaluations), and that on the per-env stack (the default before the
vector stack)); a change of the training path that alters either must update it and say why.
"""

import json
from pathlib import Path

import pytest

from fingerprint_helpers import FULL_EVALUATIONS, run_fingerprint

EXPECTED = json.loads((Path(__file__).parent / "fingerprints.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["default", "independent"])
def test_fixed_seed_run_matches_its_fingerprint(preset):
    assert run_fingerprint(preset) == EXPECTED[preset]


@pytest.mark.slow
def test_worker_processes_match_their_fingerprint():
    # the same run with each member's own normalizers on two spawned worker processes (MemberWorker's learner)
    assert run_fingerprint("default", member_normalizers=True, workers=2, backend="process") == \
        EXPECTED["default-process-2workers"]


@pytest.mark.slow
def test_the_former_default_stack_matches_its_fingerprint():
    # env_stack="per-env" with full evaluations is the default of before the vector stack: its run is the one the
    # default's hashes pinned then
    assert run_fingerprint("default", env_stack="per-env", **FULL_EVALUATIONS) == EXPECTED["default-per-env"]
    assert EXPECTED["default-per-env"] != EXPECTED["default"]


@pytest.mark.slow
def test_the_former_default_evaluations_match_their_fingerprint():
    # fine-tunes that move the shared statistics and full-length episodes are the default of before the lean
    # evaluations: the run the default's hashes pinned then; the frozen fine-tune changes the members and evaluations
    assert run_fingerprint("default", **FULL_EVALUATIONS) == EXPECTED["default-full-evaluations"]
    assert EXPECTED["default-full-evaluations"]["parameters"] != EXPECTED["default"]["parameters"]


@pytest.mark.slow
def test_fingerprint_sees_a_learner_change():
    # the fingerprint can fail: another learner setting gives other networks and evaluations
    from emos_plugin.learner import LearnerConfig

    changed = run_fingerprint("default", learner=LearnerConfig(log_std_init=-0.5))  # morl-baselines' but the log-std
    assert changed["parameters"] != EXPECTED["default"]["parameters"]
    assert changed["evaluations"] != EXPECTED["default"]["evaluations"]
