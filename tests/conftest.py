"""Shared test fixtures: no wandb network, small CPU-friendly EMOS configurations."""

import os

os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("WANDB_SILENT", "true")

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

TINY = dict(num_envs=2, steps_per_iteration=128, warmup_iterations=1, evolutionary_iterations=1,
            num_minibatches=4, update_epochs=2, num_eval_episodes=2, log=False, progress_bar=False)


def tiny_budget(agent, generations: int) -> int:
    """Steps for the warm-up plus ``generations`` generations of a TINY agent (children's fine-tuning included).

    An upper bound: ``global_step`` counts real env steps, a little fewer than the vector steps.
    """
    batch = agent.num_envs * agent.steps_per_iteration
    cfg = agent.config
    per_generation = agent.evolutionary_iterations * cfg.num_updates
    if cfg.evolution:
        per_generation += cfg.child_finetune_iterations * cfg.num_offspring
    return agent.warmup_steps_needed() + generations * batch * per_generation


@pytest.fixture
def tiny_kwargs():
    return dict(TINY)


@pytest.fixture
def ref2():
    return np.array([-100.0, -100.0])


@pytest.fixture
def logged_rows(monkeypatch) -> list:
    """Every row logged to a wandb run during the test (the rows still reach the run)."""
    import wandb

    logged: list[dict] = []
    real_log = wandb.sdk.wandb_run.Run.log

    def record(run, data, *args, **kwargs):
        logged.append(dict(data))
        return real_log(run, data, *args, **kwargs)

    # wandb.init rebinds the module-level wandb.log to the run's log method, so patch the class
    monkeypatch.setattr(wandb.sdk.wandb_run.Run, "log", record)
    return logged
