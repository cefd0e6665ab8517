"""morl-baselines' weight-conditioned algorithms (CAPQL, GPI-LS): front from the conditioned policy."""

from __future__ import annotations

import contextlib
import io
from typing import Callable

import mo_gymnasium as mo_gym
import numpy as np

from benchmarks.adapters.base import BIG_STEPS, Adapter, BudgetReached, Hook, HookedEnv
from benchmarks.protocol import conditioned_policy, eval_weights
from benchmarks.registry import register


class HookedTrainingAdapter(Adapter):
    """An algorithm trained on one hooked env (the budget is checked after every step)."""

    def make_train_env(self) -> HookedEnv:
        """The training env: counted, hooked, first reset seeded with the run's seed."""
        self.train_env = HookedEnv(mo_gym.make(self.env.env_id), self.seed, self.train_count)
        return self.train_env

    def global_step(self) -> int:
        """Steps taken on the training env."""
        return int(self.train_env.count.steps)

    def run_until_budget(self, call: Callable[[], None], hook: Hook) -> None:
        """Run ``call`` (prints suppressed) until the hook raises :class:`BudgetReached` inside a step."""
        def check() -> None:
            if hook(self.global_step()):
                raise BudgetReached
        self.train_env.hook = check
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                call()
        except BudgetReached:
            pass
        finally:
            self.train_env.hook = None


class _ConditionedAdapter(HookedTrainingAdapter):
    """Shared part of CAPQL and GPI-LS: conditioned-policy front at the protocol's weights."""

    protocols = ("conditioned",)

    def _build(self, cls: type) -> None:
        """The hooked training env and the agent, whose wandb run the benchmark owns (no close)."""
        quiet = type(f"Quiet{cls.__name__}", (cls,), {"close_wandb": lambda self: None})
        self.agent = quiet(self.make_train_env(), gamma=self.env.gamma, log=False, seed=self.seed, device="cpu",
                           **self.spec.params)

    def num_weights(self, final: bool) -> int:
        """``num_conditioned_weights`` at the final point, ``num_conditioned_weights_intermediate`` (if set) before."""
        n = self.env.num_conditioned_weights_intermediate
        return int(self.env.num_conditioned_weights if final or n is None else n)

    def candidates(self, final: bool = True) -> dict:
        """The conditioned policy at :meth:`num_weights` equally spaced weights."""
        w = eval_weights(self.env.reward_dim, self.num_weights(final))
        return {"conditioned": (conditioned_policy(self.agent, w), len(w))}

    def final_candidates_differ(self) -> bool:
        """True when intermediate points use fewer weights."""
        return self.num_weights(True) != self.num_weights(False)


@register("capql", "CAPQL")
class CAPQLAdapter(_ConditionedAdapter):
    """morl-baselines' CAPQL (it runs no evaluation of its own here: eval_freq is never reached)."""

    def __init__(self, spec, env, seed: int):
        super().__init__(spec, env, seed)
        from morl_baselines.multi_policy.capql.capql import CAPQL

        self._build(CAPQL)

    def train(self, total: int, hook: Hook) -> None:
        """CAPQL.train until the hook stops it."""
        eval_env = self.make_eval_env()
        kw = dict(self.spec.train)
        self.run_until_budget(lambda: self.agent.train(total + 1, eval_env, np.array(self.env.ref_point),
                                                       num_eval_weights_for_front=self.env.num_conditioned_weights,
                                                       num_eval_weights_for_eval=self.env.num_eum_weights,
                                                       eval_freq=BIG_STEPS, **kw), hook)
        eval_env.close()


@register("gpi-ls", "GPI-LS")
class GPILSAdapter(_ConditionedAdapter):
    """morl-baselines' GPILSContinuousAction (GPI-LS weight selection, no model). Its weight selection
    evaluates the GPI policy on the eval env every iteration; those steps are counted."""

    def __init__(self, spec, env, seed: int):
        super().__init__(spec, env, seed)
        from morl_baselines.multi_policy.gpi_pd.gpi_pd_continuous_action import GPILSContinuousAction

        self._build(GPILSContinuousAction)

    def train(self, total: int, hook: Hook) -> None:
        """GPILSContinuousAction.train (gpi-ls weight selection, no checkpoints) until the hook stops it."""
        eval_env = self.make_eval_env()
        kw = dict(self.spec.train)
        kw.setdefault("timesteps_per_iter", 10000)
        per_iter = int(kw["timesteps_per_iter"])
        total = max(total, per_iter) + per_iter  # train() runs total // timesteps_per_iter iterations
        self.run_until_budget(lambda: self.agent.train(total, eval_env, np.array(self.env.ref_point),
                                                       num_eval_weights_for_eval=self.env.num_eum_weights,
                                                       num_eval_episodes_for_front=self.env.num_episodes,
                                                       num_eval_weights_for_front=self.env.num_conditioned_weights,
                                                       weight_selection_algo="gpi-ls", checkpoints=False,
                                                       eval_freq=BIG_STEPS, eval_mo_freq=BIG_STEPS, **kw), hook)
        eval_env.close()
