"""The hypervolume reference point's rule, checked before anything is built or trained.

A reference point is usable when some return the env can give dominates it; otherwise every
hypervolume of the run is 0. The rule: the point has one value per objective, every value is
finite, and every value lies below the largest return the env can reach in that objective:
``max_episode_steps * max(0, reward_space.high)`` where the env's reward space and time limit bound
it (no discounted or undiscounted return of an episode exceeds it), else :data:`MAX_REFERENCE`.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

MAX_REFERENCE = 1e6  # |return| bound where the env does not bound its returns (MuJoCo returns stay below ~1e4)


def return_bound(reward_high: Optional[Sequence[float]], max_episode_steps: Optional[int], reward_dim: int) -> np.ndarray:
    """Per-objective upper bound of an episode's return: ``max_episode_steps * max(0, high)`` where both are
    finite, else :data:`MAX_REFERENCE`; shape (reward_dim,)."""
    bound = np.full(reward_dim, MAX_REFERENCE)
    if reward_high is None or not max_episode_steps:
        return bound
    high = np.broadcast_to(np.asarray(reward_high, dtype=np.float64), (reward_dim,))
    finite = np.isfinite(high)
    bound[finite] = np.minimum(MAX_REFERENCE, float(max_episode_steps) * np.maximum(high[finite], 0.0))
    return bound


def env_return_bound(env) -> np.ndarray:
    """:func:`return_bound` of an MO-Gymnasium env (its ``reward_space`` and time limit)."""
    space = getattr(env.unwrapped, "reward_space", None)
    spec = getattr(env, "spec", None)
    dim = int(space.shape[0])
    return return_bound(getattr(space, "high", None), getattr(spec, "max_episode_steps", None), dim)


def check_ref_point(ref_point, bound: np.ndarray, option: str = "ref_point") -> np.ndarray:
    """``ref_point`` as a float array if it follows the module's rule, else ``ValueError`` (one line naming ``option``).

    Args:
        ref_point: the reference point, one value per objective.
        bound: per-objective upper bound of the reachable returns (:func:`return_bound`); its length is the
            reward dimension.
        option: the name the message gives (``ref_point`` or ``--ref-point``).
    """
    bound = np.asarray(bound, dtype=np.float64)
    try:
        ref = np.asarray(ref_point, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{option} must be {len(bound)} numbers (one per objective); got {ref_point!r}") from None
    rule = (f"{option} must be {len(bound)} finite numbers (one per objective), each below the largest return the "
            f"env can reach ({_show(bound)}), so that some return can dominate it")
    if ref.shape != bound.shape:
        raise ValueError(f"{rule}; got {len(ref.reshape(-1))} value(s) {_show(ref.reshape(-1))}")
    if not np.all(np.isfinite(ref)):
        raise ValueError(f"{rule}; got the non-finite {_show(ref)}")
    if np.any(ref >= bound):
        raise ValueError(f"{rule}; got {_show(ref)}")
    return ref


def _show(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:g}" for v in np.asarray(values, dtype=np.float64).reshape(-1)) + "]"
