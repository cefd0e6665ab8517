"""What every adapter shares: the adapter interface, budget stop, and env-step counting wrappers."""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np

from benchmarks.counting import StepCount, StepCounter, counted_makes  # noqa: F401  (re-exported)
from benchmarks.protocol import BatchPolicy

BIG_STEPS = 10**12  # "train forever" / "never evaluate": the budget hook stops the algorithm


class BudgetReached(Exception):
    """Raised inside an algorithm's training loop to stop it at the budget."""


# hook(global_step) -> True when the budget is reached (it may evaluate first).
Hook = Callable[[int], bool]


class HookedEnv(StepCounter):
    """Training env: counts steps, calls the budget hook after every step, seeds the first reset."""

    def __init__(self, env: gym.Env, seed: int, count: StepCount | None = None):
        super().__init__(env, count if count is not None else StepCount(), seed)
        self.hook: Callable[[], None] | None = None
        env.action_space.seed(seed)

    def step(self, action):
        """Step, count, then let the hook evaluate or stop training."""
        out = super().step(action)
        if self.hook is not None:
            self.hook()
        return out


class Adapter:
    """Builds one algorithm, trains it until the hook says stop, and lists its candidate policies.

    Subclasses register with ``@benchmarks.registry.register(name, label)``; ``spec.params`` are the
    algorithm's constructor arguments, ``spec.train`` its ``train()`` arguments, ``spec.bench`` the
    adapter's own settings (configs/algorithms.toml).
    """

    name: str = ""
    label: str = ""
    #: protocol name -> how its front is obtained; "frozen-obs"/"conditioned"/"policies" are the benchmark's
    protocols: tuple[str, ...] = ()

    def __init__(self, spec, env, seed: int):
        self.spec, self.env, self.seed = spec, env, seed
        self.train_count = StepCount()
        self.eval_count = StepCount()

    def total_steps(self, steps: int | None, minutes: float | None) -> int:
        """Step total handed to the algorithm (budget in steps, or an estimate for a wall-clock budget)."""
        if steps is not None:
            return int(steps)
        return int(minutes * 60 * float(self.spec.bench.get("nominal_steps_per_second", 1000)))

    def global_step(self) -> int:
        """The algorithm's own step counter (what its budget is checked against)."""
        raise NotImplementedError

    def train_steps(self) -> int:
        """Real steps of the training envs so far (vector envs' autoreset calls are no steps)."""
        return int(self.train_count.steps)

    def eval_steps(self) -> int:
        """Environment steps of the algorithm's own evaluations so far (not the benchmark's)."""
        return int(self.eval_count.steps)

    def make_eval_env(self) -> gym.Env:
        """A raw ``mo_gym.make`` env for the algorithm's own evaluations: steps counted, first reset seeded
        with the run's seed + 1 (morl-baselines' launcher leaves it unseeded)."""
        return StepCounter(mo_gym.make(self.env.env_id), self.eval_count, seed=self.seed + 1)

    def train(self, total: int, hook: Hook) -> None:
        """Train until ``hook`` returns True or the algorithm ends."""
        raise NotImplementedError

    def candidates(self, final: bool = True) -> dict[str, tuple[BatchPolicy, int] | np.ndarray]:
        """Per protocol: (batch policy, number of policies) to evaluate, or already-evaluated points;
        ``final=False`` at intermediate evaluation points."""
        raise NotImplementedError

    def current_policies(self, protocol: str) -> int | None:
        """How many of the trailing candidates of ``protocol`` are the algorithm's current policies (its
        population; their front is archive rule (a), :mod:`benchmarks.archive`); None when they cannot be told
        apart from the rest (or every candidate is the current policy, as for a conditioned policy)."""
        return None

    def eval_horizon(self) -> int | None:
        """Steps after which the algorithm's own evaluation episodes stop (None: they run to their end)."""
        return None

    def summary(self) -> dict:
        """Algorithm-specific facts about the finished run, stored in its record (plain values)."""
        return {}

    def final_candidates_differ(self) -> bool:
        """True when the final point evaluates other candidates than an intermediate one at the same step."""
        return False


@contextlib.contextmanager
def counted_moppo_envs(count: StepCount) -> Iterator[None]:
    """While active, the envs of morl-baselines' MOPPO ``make_env`` (PGMORL's and EMOS's training
    envs) count their steps into ``count``."""
    from morl_baselines.single_policy.ser import mo_ppo

    with counted_makes(mo_ppo, count):
        yield
