"""morl-baselines' MORL/D with MOSAC policies as a benchmark algorithm."""

from __future__ import annotations

import contextlib
import io

import numpy as np

from benchmarks.adapters.base import BIG_STEPS, Hook
from benchmarks.adapters.conditioned import HookedTrainingAdapter
from benchmarks.protocol import sac_policies
from benchmarks.registry import register


@register("morld", "MORL/D")
class MORLDAdapter(HookedTrainingAdapter):
    """MORL/D (``MORLD``, MOSAC policies) on one hooked training env shared by its population.

    Settings: configs/algorithms.toml ``[morld]`` (morl-baselines' ``examples/morld_cheetah.py``).
    MORL/D evaluates every policy after every exchange (``num_eval_episodes_for_front`` episodes on
    the eval env, here the protocol's ``num_episodes``); those steps are counted. Its policies are
    fixed-weight, not weight-conditioned: the protocol's front is the rollout of its archive and
    current population with the actors' deterministic (mean) actions.
    """

    protocols = ("policies",)

    def __init__(self, spec, env, seed: int):
        super().__init__(spec, env, seed)
        from morl_baselines.multi_policy.morld.morld import MORLD

        quiet = type("QuietMORLD", (MORLD,), {"close_wandb": lambda self: None})
        with contextlib.redirect_stdout(io.StringIO()):
            self.agent = quiet(self.make_train_env(), gamma=env.gamma, log=False, seed=seed, device="cpu",
                               **spec.params)

    def train(self, total: int, hook: Hook) -> None:
        """MORLD.train (no checkpoints) until the hook stops it inside a training step."""
        eval_env = self.make_eval_env()
        self.run_until_budget(lambda: self.agent.train(BIG_STEPS, eval_env, np.array(self.env.ref_point),
                                                       num_eval_episodes_for_front=self.env.num_episodes,
                                                       num_eval_weights_for_eval=self.env.num_eum_weights,
                                                       checkpoints=False, **self.spec.train), hook)
        eval_env.close()

    def candidates(self, final: bool = True) -> dict:
        """Archived copies and the current population, each its MOSAC actor."""
        a = self.agent
        actors = [p.wrapped.actor for p in a.archive.individuals] + [p.wrapped.actor for p in a.population]
        return {"policies": (sac_policies(actors), len(actors))}

    def current_policies(self, protocol: str) -> int | None:
        """The current population: the last ``len(population)`` candidates."""
        return len(self.agent.population)
