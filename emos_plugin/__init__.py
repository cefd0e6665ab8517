"""emos-plugin: EMOS (Evolutionary Multi-Objective Selector) for the morl-baselines ecosystem."""

from emos_plugin.config import EMOSConfig
from emos_plugin.emos import EMOS, ArchivedPolicy, EvolutionStep

__all__ = ["EMOS", "EMOSConfig", "ArchivedPolicy", "EvolutionStep"]
__version__ = "0.1.0"
