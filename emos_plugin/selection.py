"""Policy selection by regret and uncertainty (thesis section 4.2, Algorithm 2).

All functions are pure: numpy arrays in, numpy arrays out. ``evaluations`` is a (P, m) array of
discounted vector returns, one row per policy.
"""

from __future__ import annotations

import numpy as np


def _as_evaluations(evaluations: np.ndarray) -> np.ndarray:
    e = np.asarray(evaluations, dtype=np.float64)
    if e.ndim != 2 or e.shape[0] == 0:
        raise ValueError(f"evaluations must be a non-empty (P, m) array; got shape {e.shape}")
    return e


def regret(evaluations: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Regret R(e, r) = ||e - r||_2 of each policy (thesis 4.2, regret equation); shape (P,)."""
    e = _as_evaluations(evaluations)
    r = np.asarray(reference, dtype=np.float64)
    if r.shape != (e.shape[1],):
        raise ValueError(f"reference must have length {e.shape[1]}; got shape {r.shape}")
    return np.linalg.norm(e - r, axis=1)


def uncertainty(evaluations: np.ndarray) -> np.ndarray:
    """Uncertainty U(e) = Var(e), the variance across objectives of each policy (thesis 4.2); shape (P,)."""
    return np.var(_as_evaluations(evaluations), axis=1)


def episode_uncertainty(episode_returns: np.ndarray) -> np.ndarray:
    """Variance across evaluation episodes, averaged over objectives (an alternative to 4.2's U); shape (P,).

    ``episode_returns`` is a (P, E, m) array of per-episode discounted returns.
    """
    r = np.asarray(episode_returns, dtype=np.float64)
    if r.ndim != 3 or r.shape[1] < 2:
        raise ValueError(f"episode_returns must be a (P, E>=2, m) array; got shape {r.shape}")
    return np.var(r, axis=1).mean(axis=1)


def annealed_weight(global_step: int, total_timesteps: int, scale: float = 0.8) -> float:
    """scale * exp(-global_step / total_timesteps): the exploration weight alpha (4.2; beta = 1 - alpha) and the
    adaptive novelty weight omega (4.3, ``evolution.novelty_weight``)."""
    if total_timesteps <= 0:
        raise ValueError(f"total_timesteps must be > 0; got {total_timesteps}")
    return float(scale * np.exp(-global_step / total_timesteps))


exploration_weight = annealed_weight  # alpha of 4.2


def objective_ranges(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-objective (low, span) of a set of return vectors; a zero span becomes 1 (scale-aware 4.2)."""
    p = _as_evaluations(points)
    low, span = p.min(axis=0), np.ptp(p, axis=0)
    return low, np.where(span > 0, span, 1.0)


def rescale(points: np.ndarray, ranges: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(points - low) / span: objectives on a common scale, [0, 1] over the set the ranges came from (4.2)."""
    low, span = ranges
    return (np.asarray(points, dtype=np.float64) - low) / span


def weighted_scores(
    evaluations: np.ndarray, reference: np.ndarray, alpha: float, uncertainties: np.ndarray | None = None
) -> np.ndarray:
    """Score S = -R(e, r) * (1 - alpha) - U * alpha of each policy for a given alpha in [0, 1] (thesis 4.2); shape (P,).

    ``uncertainties`` replaces U(e) = Var(e) when given (for example :func:`episode_uncertainty`).
    Evaluations and reference are taken as given (rescale both with :func:`rescale` for the common scale).
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1]; got {alpha!r}")
    e, r = np.asarray(evaluations, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    u = uncertainty(e) if uncertainties is None else np.asarray(uncertainties, dtype=np.float64)
    return -regret(e, r) * (1.0 - alpha) - u * alpha


def selection_scores(
    evaluations: np.ndarray,
    reference: np.ndarray,
    global_step: int,
    total_timesteps: int,
    scale: float = 0.8,
    uncertainties: np.ndarray | None = None,
) -> np.ndarray:
    """Score S = -R * beta - U * alpha of each policy with alpha = :func:`exploration_weight` (thesis 4.2,
    score equation); shape (P,). ``uncertainties`` replaces U(e) when given (:func:`episode_uncertainty`)."""
    return weighted_scores(evaluations, reference, exploration_weight(global_step, total_timesteps, scale), uncertainties)


def select_policies(scores: np.ndarray, strategy: str = "worst", n: int = 1) -> np.ndarray:
    """Indices of the ``n`` policies to update: lowest S for "worst" (Algorithm 2), highest for "best"."""
    s = np.asarray(scores, dtype=np.float64)
    if strategy not in ("worst", "best"):
        raise ValueError(f"strategy must be one of ['worst', 'best']; got {strategy!r}")
    if not 1 <= n <= len(s):
        raise ValueError(f"n must lie in [1, {len(s)}]; got {n}")
    order = np.argsort(s if strategy == "worst" else -s, kind="stable")
    return order[:n]


def ideal_point(points: np.ndarray) -> np.ndarray:
    """Component-wise maximum of a set of return vectors (the ideal point of a front)."""
    return _as_evaluations(points).max(axis=0)
