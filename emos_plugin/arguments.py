"""EMOS's constructor arguments, checked before anything is built or logged (one ``ValueError`` line each,
naming the parameter and its allowed range)."""

from __future__ import annotations

from dataclasses import fields
from typing import Any, Optional

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np

from emos_plugin.config import EMOSConfig

SUPPORTED_REWARD_DIMS = (2, 3)
WANDB_MODES = (None, "online", "offline", "disabled")


def check_emos_kwargs(emos_kwargs: dict) -> None:
    """Every keyword beyond PGMORL's names an :class:`EMOSConfig` field (``pop_size`` is PGMORL's argument)."""
    known = {f.name for f in fields(EMOSConfig)} - {"pop_size"}
    unknown = set(emos_kwargs) - known
    if unknown:
        raise ValueError(f"unknown EMOS parameter(s) {sorted(unknown)}; allowed: {sorted(known)}")


def check_schedule(warmup_iterations: Optional[int], evolutionary_iterations: Optional[int]) -> None:
    """Given warm-up / generation lengths are integers >= 1 (None: derived from the budget)."""
    for name, value in (("warmup_iterations", warmup_iterations), ("evolutionary_iterations", evolutionary_iterations)):
        if value is not None and (isinstance(value, bool) or int(value) != value or value < 1):
            raise ValueError(f"{name} must be an integer >= 1 (or None: derived from the budget); got {value!r}")


def check_run(env_id: str, origin: Any, gamma: float, delta_weight: float, env: Any, wandb_mode: Optional[str]) -> np.ndarray:
    """Check the run's arguments and its env (continuous actions, 2 or 3 objectives); returns ``origin`` as an
    array of the reward dimension (zeros when None)."""
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must lie in (0, 1]; got {gamma!r}")
    if not 0.0 < delta_weight <= 1.0:
        raise ValueError(f"delta_weight must lie in (0, 1]; got {delta_weight!r}")
    if env is not None:
        raise ValueError("env must be None: EMOS builds its vectorized MOPPO environments from env_id")
    if wandb_mode not in WANDB_MODES:
        raise ValueError(f"wandb_mode must be one of ['online', 'offline', 'disabled']; got {wandb_mode!r}")
    probe = mo_gym.make(env_id)
    try:
        if not isinstance(probe.action_space, gym.spaces.Box):
            raise ValueError(f"EMOS needs a continuous (Box) action space; {env_id} has {probe.action_space}")
        reward_dim = probe.unwrapped.reward_space.shape[0]
    finally:
        probe.close()
    if reward_dim not in SUPPORTED_REWARD_DIMS:
        raise ValueError(f"reward dimension must be one of {list(SUPPORTED_REWARD_DIMS)}; {env_id} has {reward_dim}")
    origin = np.zeros(reward_dim) if origin is None else np.asarray(origin, dtype=np.float64)
    if origin.shape != (reward_dim,):
        raise ValueError(f"origin must have length {reward_dim} (the reward dimension); got shape {origin.shape}")
    return origin
