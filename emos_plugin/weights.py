"""Weight vectors of the MOPPO scalarizations (warm-up spread and update candidates)."""

from __future__ import annotations

import numpy as np
from morl_baselines.common.pareto import batched_pareto_dominates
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


def largest_gap(front: np.ndarray) -> tuple[int, int] | None:
    """Indices (i, j) of the two neighbouring points of a 2-objective front with the largest Euclidean gap.

    Points are first reduced to the non-dominated ones and sorted by the first objective;
    None when fewer than two non-dominated points exist.
    """
    p = np.asarray(front, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"front must be an (N, 2) array; got shape {p.shape}")
    keep = [i for i in range(len(p)) if not np.any(batched_pareto_dominates(p, p[i]))]
    keep = sorted(dict.fromkeys(keep), key=lambda i: (p[i, 0], -p[i, 1]))
    uniq = [i for k, i in enumerate(keep) if k == 0 or not np.array_equal(p[i], p[keep[k - 1]])]
    if len(uniq) < 2:
        return None
    gaps = [np.linalg.norm(p[b] - p[a]) for a, b in zip(uniq[:-1], uniq[1:])]
    k = int(np.argmax(gaps))
    return int(uniq[k]), int(uniq[k + 1])


def gap_weight(front: np.ndarray) -> tuple[np.ndarray, tuple[int, int]] | None:
    """Weight normal to the largest gap of a 2-objective front, and the gap's end points (i, j).

    For neighbours a, b (a[0] < b[0], a[1] > b[1]) the weight w = (a[1] - b[1], b[0] - a[0]) / sum
    scores a and b equally (w . a = w . b), so a policy that improves on w moves into the gap.
    ``front`` should be on a common scale (:func:`emos_plugin.selection.rescale`). None without a gap.
    """
    gap = largest_gap(front)
    if gap is None:
        return None
    a, b = np.asarray(front, dtype=np.float64)[list(gap)]
    w = np.array([a[1] - b[1], b[0] - a[0]])
    return (w / w.sum()).astype(np.float32), gap


def least_covered_weight(candidates: np.ndarray, member_weights: np.ndarray) -> np.ndarray:
    """The candidate weight farthest (Euclidean, in weight space) from every member's weight (m >= 3 gaps)."""
    c = np.asarray(candidates, dtype=np.float64)
    w = np.asarray(member_weights, dtype=np.float64)
    dist = np.linalg.norm(c[:, None, :] - w[None, :, :], axis=2).min(axis=1)
    return c[int(np.argmax(dist))].astype(np.float32)
