"""wandb logging: morl-baselines' keys plus EMOS's under emos/; log=False never touches wandb."""

import numpy as np
import pytest
import wandb

from emos_plugin import EMOS
from tests.conftest import tiny_budget


def test_logged_keys(tmp_path, tiny_kwargs, logged_rows):
    logged = logged_rows
    agent = EMOS("mo-hopper-2d-v4", seed=0, **{**tiny_kwargs, "log": True}, wandb_mode="offline",
                 wandb_dir=str(tmp_path))
    agent.train(tiny_budget(agent, 2), ref_point=np.array([-100.0, -100.0]))
    keys = set().union(*logged)
    for key in ["eval/hypervolume", "eval/eum", "eval/cardinality", "eval/sparsity", "eval/front",
                "emos/selected", "emos/regret", "emos/uncertainty", "emos/alpha", "emos/omega", "emos/novelty",
                "emos/fitness_max", "emos/mutation_rate", "emos/crossover", "emos/replaced"]:
        assert key in keys, key
    hv = [d["eval/hypervolume"] for d in logged if "eval/hypervolume" in d]
    assert len(hv) == 4 and all(np.isfinite(hv))  # initial, after warm-up, 2 generations
    assert wandb.run is None  # the run was finished


def test_log_false_never_calls_wandb(tiny_kwargs, monkeypatch):
    def boom(*args, **kwargs):
        raise AssertionError("wandb was called with log=False")

    for name in ("init", "log", "finish"):
        monkeypatch.setattr(wandb, name, boom)
    agent = EMOS("mo-hopper-2d-v4", seed=0, **tiny_kwargs)
    agent.train(tiny_budget(agent, 1), ref_point=np.array([-100.0, -100.0]))
    assert agent.generation == 1
