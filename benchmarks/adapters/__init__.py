"""Adapters that train each algorithm under a budget and expose the policies the protocol evaluates.

Importing this package registers every adapter in :mod:`benchmarks.registry`.
"""

from benchmarks.adapters import conditioned, emos, morld, pgmorl  # noqa: F401  (registration)
from benchmarks.adapters.base import Adapter, BudgetReached, StepCount, StepCounter
from benchmarks.registry import ADAPTERS


def make_adapter(spec, env, seed: int) -> Adapter:
    """The adapter of ``spec.algo``."""
    return ADAPTERS[spec.algo](spec, env, seed)


__all__ = ["Adapter", "BudgetReached", "StepCount", "StepCounter", "make_adapter"]
