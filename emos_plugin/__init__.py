"""emos-plugin: EMOS (Evolutionary Multi-Objective Selector) for the morl-baselines ecosystem.

The public names are imported on first use (PEP 562), so ``import emos_plugin.lifecycle`` in a freshly
spawned worker loads neither torch nor MuJoCo before the worker has armed its death signal.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from emos_plugin.config import EMOSConfig
    from emos_plugin.emos import EMOS, ArchivedPolicy
    from emos_plugin.generation import EvolutionStep
    from emos_plugin.learner import LearnerConfig

_HOME = {"EMOS": "emos_plugin.emos", "ArchivedPolicy": "emos_plugin.emos", "EvolutionStep": "emos_plugin.generation",
         "EMOSConfig": "emos_plugin.config", "LearnerConfig": "emos_plugin.learner"}
__all__ = ["EMOS", "EMOSConfig", "LearnerConfig", "ArchivedPolicy", "EvolutionStep"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module 'emos_plugin' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
