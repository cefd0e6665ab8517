"""Weight vectors of the MOPPO scalarizations (warm-up spread and update candidates)."""

from __future__ import annotations

import numpy as np
from morl_baselines.common.weights import equally_spaced_weights
from morl_baselines.multi_policy.pgmorl.pgmorl import generate_weights


def warmup_weights(pop_size: int, reward_dim: int) -> np.ndarray:
    """``pop_size`` weights spread over the whole simplex, extremes included; shape (pop_size, m).

    2 objectives: the exact grid (0, 1), (1/(P-1), ...), ..., (1, 0). More objectives:
    morl-baselines' equally spaced (Riesz s-energy) weights. PGMORL instead takes the first
    ``pop_size`` rows of ``generate_weights(delta_weight)``, which for P = 4 in 2-D never
    goes past (0.6, 0.4) and in 3-D never weights the first objective.
    """
    if pop_size < 1:
        raise ValueError(f"pop_size must be >= 1; got {pop_size}")
    if reward_dim == 2:
        if pop_size == 1:
            return np.array([[0.5, 0.5]], dtype=np.float32)
        w1 = np.linspace(0.0, 1.0, pop_size)
        return np.stack([w1, 1.0 - w1], axis=1).astype(np.float32)
    w = np.array(equally_spaced_weights(reward_dim, pop_size), dtype=np.float64)
    w = np.clip(w, 0.0, None)
    return (w / w.sum(axis=1, keepdims=True)).astype(np.float32)


def candidate_weights(delta_weight: float, reward_dim: int) -> np.ndarray:
    """PGMORL's candidate weights ``generate_weights(delta_weight / 2)`` (the pool of "random" updates)."""
    return generate_weights(delta_weight / 2.0, reward_dim)
