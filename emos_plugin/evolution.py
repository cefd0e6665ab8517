"""Evolutionary operators of EMOS (thesis section 4.3, Algorithm 3).

Pure functions over numpy arrays (objective space) and flat 1-D torch parameter vectors.
"""

from __future__ import annotations

import numpy as np
import torch
from morl_baselines.common.performance_indicators import hypervolume


def novelty(evaluations: np.ndarray, k: int, neighbours: np.ndarray | None = None) -> np.ndarray:
    """Novelty = mean Euclidean distance to the k nearest neighbours in objective space (4.3); shape (P,).

    Without ``neighbours`` each policy's neighbours are the other rows of ``evaluations``. With
    ``neighbours`` (an (N, m) array, e.g. the archive) points equal to the policy's own
    evaluation are not counted as neighbours. ``k`` is clipped to the number of neighbours;
    a policy without neighbours has novelty 0.
    """
    e = np.asarray(evaluations, dtype=np.float64)
    if e.ndim != 2:
        raise ValueError(f"evaluations must be a (P, m) array; got shape {e.shape}")
    if isinstance(k, bool) or int(k) != k or k < 1:
        raise ValueError(f"k must be an integer >= 1; got {k!r}")
    pool = e if neighbours is None else np.asarray(neighbours, dtype=np.float64).reshape(-1, e.shape[1])
    dist = np.linalg.norm(e[:, None, :] - pool[None, :, :], axis=2)
    if neighbours is None:
        np.fill_diagonal(dist, np.inf)
    else:
        dist[dist == 0.0] = np.inf
    out = np.zeros(len(e))
    for i, row in enumerate(dist):
        finite = np.sort(row[np.isfinite(row)])
        if finite.size:
            out[i] = finite[: int(k)].mean()
    return out


def novelty_weight(global_step: int, total_timesteps: int, scale: float = 0.8) -> float:
    """Adaptive novelty weight omega = scale * exp(-global_step / total_timesteps) (4.3)."""
    if total_timesteps <= 0:
        raise ValueError(f"total_timesteps must be > 0; got {total_timesteps}")
    return float(scale * np.exp(-global_step / total_timesteps))


def fitness(evaluations: np.ndarray, novelty: np.ndarray, weight: float) -> np.ndarray:
    """fitness = (1 - omega) * sum(e) + omega * novelty (4.3, fitness equation); shape (P,)."""
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"weight must lie in [0, 1]; got {weight!r}")
    e = np.asarray(evaluations, dtype=np.float64)
    return (1.0 - weight) * e.sum(axis=1) + weight * np.asarray(novelty, dtype=np.float64)


def front_hypervolume(points: np.ndarray, ref_point: np.ndarray) -> float:
    """Hypervolume of ``points`` (P, m) w.r.t. ``ref_point`` (morl-baselines'); points not above it everywhere add 0."""
    p = np.asarray(points, dtype=np.float64)
    r = np.asarray(ref_point, dtype=np.float64)
    if p.ndim != 2 or r.shape != (p.shape[1],):
        raise ValueError(f"points must be (P, m) and ref_point of length m; got {p.shape}, {r.shape}")
    q = p[np.all(p > r, axis=1)]
    return float(hypervolume(r, list(q))) if len(q) else 0.0


def hypervolume_contributions(points: np.ndarray, ref_point: np.ndarray) -> np.ndarray:
    """Exclusive hypervolume contribution HV(P) - HV(P without i) of each point w.r.t. ``ref_point``; shape (P,).

    SMS-EMOA's replacement criterion (Beume et al. 2007), an alternative to 4.3's fitness for the
    elites and the replaced member. A dominated point, a duplicate, or a point not better than
    ``ref_point`` in every objective contributes 0 (values below 1e-9 of HV(P) are 0).
    """
    p = np.asarray(points, dtype=np.float64)
    total = front_hypervolume(p, ref_point)
    out = np.array([total - front_hypervolume(np.delete(p, i, axis=0), ref_point) for i in range(len(p))])
    return np.where(out > 1e-9 * max(total, 1.0), out, 0.0)


def keeps_hypervolume(before: np.ndarray, after: np.ndarray, ref_point: np.ndarray) -> bool:
    """Whether the population ``after`` a child's insertion (Algorithm 3, line "replace the weakest") has a front
    hypervolume >= the population ``before`` it (within 1e-9 relative): the acceptance test of a child."""
    old = front_hypervolume(before, ref_point)
    return front_hypervolume(after, ref_point) >= old - 1e-9 * max(old, 1.0)


def contribution_ranks(contributions: np.ndarray, tiebreak: np.ndarray) -> np.ndarray:
    """Rank of each member (0 = weakest) by hypervolume contribution, ties broken by ``tiebreak`` (4.3's fitness)."""
    c, t = np.asarray(contributions, dtype=np.float64), np.asarray(tiebreak, dtype=np.float64)
    if c.shape != t.shape or c.ndim != 1:
        raise ValueError(f"contributions and tiebreak must be 1-D of equal length; got {c.shape}, {t.shape}")
    ranks = np.empty(len(c))
    ranks[np.lexsort((t, c))] = np.arange(len(c), dtype=np.float64)
    return ranks


def mutation_rate(fitness: float | np.ndarray, base_rate: float) -> float | np.ndarray:
    """Adaptive rate m = base / (1 + max(fitness, 0)) (4.3, with negative fitness clamped to 0).

    Equal to the thesis's base / (1 + fitness) for fitness >= 0; for negative fitness (where the
    thesis formula exceeds the base rate, is undefined at -1 and negative below) it is the base
    rate. Always finite and in (0, base_rate].
    """
    if not base_rate > 0:
        raise ValueError(f"base_rate must be > 0; got {base_rate!r}")
    f = np.asarray(fitness, dtype=np.float64)
    if not np.all(np.isfinite(f)):
        raise ValueError(f"fitness must be finite; got {fitness!r}")
    m = base_rate / (1.0 + np.maximum(f, 0.0))
    return float(m) if m.ndim == 0 else m


def select_parents(fitness: np.ndarray, num_parents: int) -> np.ndarray:
    """Indices of the ``num_parents`` fittest policies, fittest first (Algorithm 3, SELECT parents)."""
    f = np.asarray(fitness, dtype=np.float64)
    if not 1 <= num_parents <= len(f):
        raise ValueError(f"num_parents must lie in [1, {len(f)}]; got {num_parents}")
    return np.argsort(-f, kind="stable")[:num_parents]


def select_weakest(fitness: np.ndarray, exclude: np.ndarray, n: int = 1) -> np.ndarray:
    """Indices of the ``n`` least fit policies outside ``exclude`` (Algorithm 3, REPLACE weakest)."""
    f = np.asarray(fitness, dtype=np.float64).copy()
    f[np.asarray(exclude, dtype=int)] = np.inf
    candidates = int(np.isfinite(f).sum())
    if not 1 <= n <= candidates:
        raise ValueError(f"n must lie in [1, {candidates}]; got {n}")
    return np.argsort(f, kind="stable")[:n]


def crossover_points(length: int, rng: np.random.Generator) -> tuple[int, int]:
    """Two sorted, distinct cut indices in [1, length - 1] for :func:`two_point_crossover` (Algorithm 3)."""
    if length < 3:
        raise ValueError(f"length must be >= 3 for two cut points; got {length}")
    i1, i2 = sorted(rng.choice(np.arange(1, length), size=2, replace=False).tolist())
    return int(i1), int(i2)


def two_point_crossover(a: torch.Tensor, b: torch.Tensor, points: tuple[int, int]) -> torch.Tensor:
    """Child = a[:i1] + b[i1:i2] + a[i2:] of two flat parameter vectors (Algorithm 3, RECOMBINE)."""
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(f"a and b must be 1-D tensors of equal length; got {tuple(a.shape)}, {tuple(b.shape)}")
    i1, i2 = int(points[0]), int(points[1])
    if not 0 <= i1 <= i2 <= a.numel():
        raise ValueError(f"points must satisfy 0 <= i1 <= i2 <= {a.numel()}; got {points}")
    child = a.detach().clone()
    child[i1:i2] = b.detach()[i1:i2]
    return child


def recombine(
    a: torch.Tensor, b: torch.Tensor, rate: float, rng: np.random.Generator
) -> tuple[torch.Tensor, dict]:
    """Two-point crossover with probability ``rate``, else a 50/50 clone of a parent (Algorithm 3)."""
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"rate must lie in [0, 1]; got {rate!r}")
    if rng.random() < rate:
        points = crossover_points(a.numel(), rng)
        return two_point_crossover(a, b, points), {"crossover": True, "points": points, "clone_of": None}
    which = int(rng.integers(2))
    return (a if which == 0 else b).detach().clone(), {"crossover": False, "points": None, "clone_of": which}


def mutate(params: torch.Tensor, rate: float, rng: np.random.Generator) -> torch.Tensor:
    """theta + m * N(0, 1) for every parameter theta (Algorithm 3, MUTATE); returns a new tensor."""
    if not rate >= 0 or not np.isfinite(rate):
        raise ValueError(f"rate must be finite and >= 0; got {rate!r}")
    noise = torch.from_numpy(rng.standard_normal(params.numel())).to(params.dtype).reshape(params.shape)
    return params.detach() + rate * noise


def dominated_by(point: np.ndarray, others: np.ndarray) -> bool:
    """True when some row of ``others`` Pareto-dominates ``point`` (>= everywhere, > somewhere): a destroyed child."""
    p = np.asarray(point, dtype=np.float64)
    o = np.asarray(others, dtype=np.float64).reshape(-1, p.shape[0])
    return bool(np.any(np.all(o >= p, axis=1) & np.any(o > p, axis=1)))


def replaceable(evaluations: np.ndarray) -> np.ndarray:
    """Mask of the members whose point is dominated by another member's, or repeats an earlier member's
    (of identical points the first stays): the ones a child can replace without losing a front point."""
    e = np.asarray(evaluations, dtype=np.float64)
    out = np.zeros(len(e), dtype=bool)
    for i in range(len(e)):
        others = np.delete(e, i, axis=0)
        out[i] = dominated_by(e[i], others) or bool(np.any(np.all(e[:i] == e[i], axis=1)))
    return out


def related(roots: np.ndarray, a: int, b: int) -> bool:
    """Whether members a and b descend from the same warm-up member (``roots`` holds each member's origin)."""
    r = np.asarray(roots)
    return bool(r[a] == r[b])


def write_parameters(vector: torch.Tensor, parameters) -> None:
    """Copy a flat parameter vector into ``parameters`` in place (Algorithm 3's child written into its slot).

    Each parameter keeps its own storage, as after construction or a checkpoint restore; torch's
    ``vector_to_parameters`` would rebind them as views into one buffer, a memory layout under which
    later updates round differently in the last bits (a resumed run would then not be bit-identical).
    """
    params = list(parameters)
    total = sum(p.numel() for p in params)
    if vector.dim() != 1 or vector.numel() != total:
        raise ValueError(f"vector must be 1-D with {total} entries (the parameters'); got shape {tuple(vector.shape)}")
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            p.copy_(vector[offset:offset + n].view_as(p))
            offset += n
