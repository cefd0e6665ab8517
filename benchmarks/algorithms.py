"""Adapters that train each algorithm under a budget and expose the policies the protocol evaluates."""

from __future__ import annotations

import contextlib
import io
import logging
from typing import Callable

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np

from benchmarks.config import AlgoSpec, EnvProtocol
from benchmarks.protocol import BatchPolicy, conditioned_policy, eval_weights, network_policies

logger = logging.getLogger(__name__)
BIG_STEPS = 10**12  # "train forever": the budget hook stops the algorithm


class BudgetReached(Exception):
    """Raised inside an algorithm's training loop to stop it at the budget."""


# hook(global_step) -> True when the budget is reached (it may evaluate first).
Hook = Callable[[int], bool]


class Adapter:
    """Builds one algorithm, trains it until the hook says stop, and lists its candidate policies."""

    #: protocol name -> how its front is obtained; "frozen-obs"/"conditioned" are the benchmark's protocol
    protocols: tuple[str, ...] = ()

    def __init__(self, spec: AlgoSpec, env: EnvProtocol, seed: int):
        self.spec, self.env, self.seed = spec, env, seed

    def total_steps(self, steps: int | None, minutes: float | None) -> int:
        """Step total handed to the algorithm (budget in steps, or an estimate for a wall-clock budget)."""
        if steps is not None:
            return int(steps)
        return int(minutes * 60 * float(self.spec.bench.get("nominal_steps_per_second", 1000)))

    def global_step(self) -> int:
        """Environment steps taken so far."""
        raise NotImplementedError

    def train(self, total: int, hook: Hook) -> None:
        """Train until ``hook`` returns True or the algorithm ends."""
        raise NotImplementedError

    def candidates(self) -> dict[str, tuple[BatchPolicy, int] | np.ndarray]:
        """Per protocol: (batch policy, number of policies) to evaluate, or already-evaluated points."""
        raise NotImplementedError

    def summary(self) -> dict:
        """Algorithm-specific facts about the finished run, stored in its record (plain values)."""
        return {}


class _HookedEnv(gym.Wrapper):
    """Calls the budget hook after every step of the training env; seeds the first reset."""

    def __init__(self, env: gym.Env, seed: int):
        super().__init__(env)
        self._seed: int | None = seed
        self.hook: Callable[[], None] | None = None
        env.action_space.seed(seed)

    def reset(self, **kwargs):
        """Reset; the first reset uses the run's seed."""
        if self._seed is not None and kwargs.get("seed") is None:
            kwargs["seed"], self._seed = self._seed, None
        return self.env.reset(**kwargs)

    def step(self, action):
        """Step, then let the hook evaluate or stop training."""
        out = self.env.step(action)
        if self.hook is not None:
            self.hook()
        return out


class EMOSAdapter(Adapter):
    """EMOS from this package; stops through its training callback."""

    protocols = ("frozen-obs",)

    def __init__(self, spec: AlgoSpec, env: EnvProtocol, seed: int):
        super().__init__(spec, env, seed)
        from emos_plugin import EMOS

        self.agent = EMOS(env.env_id, seed=seed, gamma=env.gamma, log=False, progress_bar=False, **spec.params)

    def total_steps(self, steps: int | None, minutes: float | None) -> int:
        """At least the warm-up (EMOS refuses less); a step budget below it is an error."""
        total = super().total_steps(steps, minutes)
        need = self.agent.warmup_steps_needed()
        if steps is not None and total < need:
            raise ValueError(f"--steps {steps} is below EMOS's warm-up of {need} steps; use a smaller preset "
                             f"(e.g. --preset laptop) or a larger budget")
        return max(total, need)

    def global_step(self) -> int:
        """EMOS's global step."""
        return int(self.agent.global_step)

    def train(self, total: int, hook: Hook) -> None:
        """EMOS.train with the hook as callback."""
        self.agent.train(total, ref_point=np.array(self.env.ref_point),
                         num_eval_weights_for_eval=self.env.num_eum_weights,
                         callback=lambda emos: bool(hook(int(emos.global_step))))

    def candidates(self) -> dict:
        """Archive policies (with the statistics they were archived with) and the current population (with its own)."""
        a = self.agent
        nets = [p.network for p in a.archive.individuals] + [m.networks for m in a.agents]
        stats = [p.obs_stats for p in a.archive.individuals] + [a.member_obs_stats(i) for i in range(len(a.agents))]
        return {"frozen-obs": (network_policies(nets, stats), len(nets))}

    def summary(self) -> dict:
        """EMOS's own counts: evaluation steps, generations, children dominated by a parent, final population."""
        a = self.agent
        ev = np.asarray(a.evaluations, dtype=np.float64)
        return {"eval_steps": int(a.eval_steps), "generations": int(a.generation), "preset": a.preset,
                "children": len(a.children), "children_dominated_share": a.children_dominated_share(),
                "population": ev.tolist(), "population_range": np.ptp(ev, axis=0).tolist(),
                "archive_size": len(a.archive.evaluations), "timings": dict(a.timings)}


def _pgmorl_class():
    from morl_baselines.multi_policy.pgmorl.pgmorl import PGMORL

    from emos_plugin.evaluation import training_obs_stats

    class HookedPGMORL(PGMORL):
        """PGMORL whose per-iteration training loop asks the budget hook after every agent."""

        budget_hook: Callable[[], None] | None = None

        def _PGMORL__train_all_agents(self, iteration: int, max_iterations: int) -> None:
            for agent in self.agents:
                agent.global_step = self.global_step
                agent.train(self.start_time, iteration, max_iterations)
                self.global_step += self.steps_per_iteration * self.num_envs
                if self.budget_hook is not None:
                    self.budget_hook()

        def _PGMORL__eval_all_agents(self, *args, **kwargs) -> None:
            # Archived copies share the live training env (MOPPO.__deepcopy__), so the observation
            # statistics each copy was trained with are snapshotted when it enters the archive.
            PGMORL._PGMORL__eval_all_agents(self, *args, **kwargs)
            stats = None
            for ind in self.archive.individuals:
                if getattr(ind, "bench_obs_stats", None) is None:
                    stats = stats or training_obs_stats(self.env)
                    ind.bench_obs_stats = stats

    return HookedPGMORL


class PGMORLAdapter(Adapter):
    """morl-baselines' PGMORL; evaluated with frozen training statistics and, as morl-baselines does, raw."""

    protocols = ("frozen-obs", "raw-obs")

    def __init__(self, spec: AlgoSpec, env: EnvProtocol, seed: int):
        super().__init__(spec, env, seed)
        params = dict(spec.params)
        origin = np.array(params.pop("origin", [0.0] * env.reward_dim), dtype=np.float64)
        with contextlib.redirect_stdout(io.StringIO()):
            self.agent = _pgmorl_class()(env.env_id, origin, seed=seed, gamma=env.gamma, log=False, **params)

    def total_steps(self, steps: int | None, minutes: float | None) -> int:
        """One population iteration more than the budget: PGMORL rounds its iteration count down."""
        a = self.agent
        return super().total_steps(steps, minutes) + a.pop_size * a.num_envs * a.steps_per_iteration

    def global_step(self) -> int:
        """PGMORL's global step."""
        return int(self.agent.global_step)

    def train(self, total: int, hook: Hook) -> None:
        """PGMORL.train (prints suppressed) until the hook raises :class:`BudgetReached`."""
        def check() -> None:
            if hook(int(self.agent.global_step)):
                raise BudgetReached
        self.agent.budget_hook = check
        eval_env = mo_gym.make(self.env.env_id)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                self.agent.train(total, eval_env, ref_point=np.array(self.env.ref_point),
                                 num_eval_weights_for_eval=self.env.num_eum_weights)
        except BudgetReached:
            pass
        finally:
            eval_env.close()

    def candidates(self) -> dict:
        """Archive copies (each with its own env's statistics) + current agents; and PGMORL's own raw evaluations."""
        from emos_plugin.evaluation import training_obs_stats

        a = self.agent
        archived = list(a.archive.individuals)
        nets = [p.networks for p in archived] + [m.networks for m in a.agents]
        current = training_obs_stats(a.env)
        stats = [getattr(p, "bench_obs_stats", None) or current for p in archived] + [current] * len(a.agents)
        own = np.array(a.archive.evaluations, dtype=np.float64).reshape(-1, self.env.reward_dim)
        return {"frozen-obs": (network_policies(nets, stats), len(nets)), "raw-obs": own}


class _ConditionedAdapter(Adapter):
    """Shared part of CAPQL and GPI-LS: hooked training env, conditioned-policy front."""

    protocols = ("conditioned",)

    def _build(self, cls: type) -> None:
        """The hooked training env and the agent, whose wandb run the benchmark owns (no close)."""
        quiet = type(f"Quiet{cls.__name__}", (cls,), {"close_wandb": lambda self: None})
        self.train_env = _HookedEnv(mo_gym.make(self.env.env_id), self.seed)
        self.agent = quiet(self.train_env, gamma=self.env.gamma, log=False, seed=self.seed, device="cpu",
                           **self.spec.params)

    def global_step(self) -> int:
        """The agent's global step."""
        return int(getattr(self.agent, "global_step", 0))

    def _run(self, call: Callable[[], None], hook: Hook) -> None:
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

    def candidates(self) -> dict:
        """The conditioned policy at ``num_conditioned_weights`` equally spaced weights."""
        w = eval_weights(self.env.reward_dim, self.env.num_conditioned_weights)
        return {"conditioned": (conditioned_policy(self.agent, w), len(w))}


class CAPQLAdapter(_ConditionedAdapter):
    """morl-baselines' CAPQL."""

    def __init__(self, spec: AlgoSpec, env: EnvProtocol, seed: int):
        super().__init__(spec, env, seed)
        from morl_baselines.multi_policy.capql.capql import CAPQL

        self._build(CAPQL)

    def train(self, total: int, hook: Hook) -> None:
        """CAPQL.train until the hook stops it."""
        eval_env = mo_gym.make(self.env.env_id)
        kw = dict(self.spec.train)
        self._run(lambda: self.agent.train(total + 1, eval_env, np.array(self.env.ref_point),
                                           num_eval_weights_for_front=self.env.num_conditioned_weights,
                                           num_eval_weights_for_eval=self.env.num_eum_weights,
                                           eval_freq=BIG_STEPS, **kw), hook)
        eval_env.close()


class GPILSAdapter(_ConditionedAdapter):
    """morl-baselines' GPILSContinuousAction (GPI-LS weight selection, no model)."""

    def __init__(self, spec: AlgoSpec, env: EnvProtocol, seed: int):
        super().__init__(spec, env, seed)
        from morl_baselines.multi_policy.gpi_pd.gpi_pd_continuous_action import GPILSContinuousAction

        self._build(GPILSContinuousAction)

    def train(self, total: int, hook: Hook) -> None:
        """GPILSContinuousAction.train (gpi-ls weight selection, no checkpoints) until the hook stops it."""
        eval_env = mo_gym.make(self.env.env_id)
        kw = dict(self.spec.train)
        kw.setdefault("timesteps_per_iter", 10000)
        per_iter = int(kw["timesteps_per_iter"])
        total = max(total, per_iter) + per_iter  # train() runs total // timesteps_per_iter iterations
        self._run(lambda: self.agent.train(total, eval_env, np.array(self.env.ref_point),
                                           num_eval_weights_for_eval=self.env.num_eum_weights,
                                           num_eval_episodes_for_front=self.env.num_episodes,
                                           num_eval_weights_for_front=self.env.num_conditioned_weights,
                                           weight_selection_algo="gpi-ls", checkpoints=False,
                                           eval_freq=BIG_STEPS, eval_mo_freq=BIG_STEPS, **kw), hook)
        eval_env.close()


ADAPTERS: dict[str, type[Adapter]] = {"emos": EMOSAdapter, "moppo-indep": EMOSAdapter, "pgmorl": PGMORLAdapter,
                                      "capql": CAPQLAdapter, "gpi-ls": GPILSAdapter}


def make_adapter(spec: AlgoSpec, env: EnvProtocol, seed: int) -> Adapter:
    """The adapter of ``spec.algo``."""
    return ADAPTERS[spec.algo](spec, env, seed)
