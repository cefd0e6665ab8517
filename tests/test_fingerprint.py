"""The default run is pinned: a short fixed-seed run's final networks and evaluations against committed hashes.

tests/fingerprints.json holds the sha256 of the run of tests/fingerprint_helpers.py (morl-baselines' learner,
whatever the env's LEARNER_PRESETS entry holds; default preset, the
independent control, the default with member normalizers on two worker processes, and the default on the per-env
stack, the default before the vector stack); a change of the training path that alters either must update it and say why.
"""

import json
from pathlib import Path

import pytest

from fingerprint_helpers import run_fingerprint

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
    # env_stack="per-env" is the default of before the vector stack: its run is the one the default's hashes pinned then
    assert run_fingerprint("default", env_stack="per-env") == EXPECTED["default-per-env"]
    assert EXPECTED["default-per-env"] != EXPECTED["default"]


@pytest.mark.slow
def test_fingerprint_sees_a_learner_change():
    # the fingerprint can fail: another learner setting gives other networks and evaluations
    from emos_plugin.learner import LearnerConfig

    changed = run_fingerprint("default", learner=LearnerConfig(log_std_init=-0.5))  # morl-baselines' but the log-std
    assert changed["parameters"] != EXPECTED["default"]["parameters"]
    assert changed["evaluations"] != EXPECTED["default"]["evaluations"]
