"""Environment-step counting: a wrapper feeding a shared count, and counting of envs a module creates."""

from __future__ import annotations

import contextlib
import types
from dataclasses import dataclass
from typing import Iterator

import gymnasium as gym


@dataclass
class StepCount:
    """A mutable count of environment steps, shared by the wrappers that feed it."""

    steps: int = 0


class StepCounter(gym.Wrapper):
    """Counts every ``step`` of the wrapped env into ``count`` (shared between envs); with ``seed``, the
    first reset without a seed uses it (so an algorithm's own evaluation episodes are reproducible)."""

    def __init__(self, env: gym.Env, count: StepCount, seed: int | None = None):
        super().__init__(env)
        self.count = count
        self._seed = seed

    def reset(self, **kwargs):
        """Reset; the first reset without a seed uses ``seed``."""
        if self._seed is not None and kwargs.get("seed") is None:
            kwargs["seed"], self._seed = self._seed, None
        return self.env.reset(**kwargs)

    def step(self, action):
        """Step and count."""
        out = self.env.step(action)
        self.count.steps += 1
        return out


@contextlib.contextmanager
def counted_makes(module: types.ModuleType, count: StepCount) -> Iterator[None]:
    """While active, envs that ``module`` creates with ``mo_gym.make`` count their steps into ``count``.

    Used for evaluation code that builds its own envs (``emos_plugin.evaluation.evaluate_networks``):
    the module's ``mo_gym`` name is swapped for a proxy whose ``make`` wraps each env in a
    :class:`StepCounter`; nothing else is changed.
    """
    original = module.mo_gym

    class _CountingMoGym:
        def __getattr__(self, name):
            return getattr(original, name)

        @staticmethod
        def make(*args, **kwargs):
            return StepCounter(original.make(*args, **kwargs), count)

    module.mo_gym = _CountingMoGym()
    try:
        yield
    finally:
        module.mo_gym = original
