"""The steps of one EMOS generation (thesis Algorithms 1-3), chosen once from the configuration.

A generation is: **select** the members to update (4.2, Algorithm 2), **choose their weights**,
**update** them by MOPPO, **evaluate**, compute the **fitness** (4.3), **vary** (select parents and
the members to replace, recombine, mutate: Algorithm 3), **fine-tune** and evaluate the children
and **accept** or reject each. Training and evaluation are :class:`~emos_plugin.emos.EMOS`'s; every
decision is a step here: a function of plain arrays (:class:`View`: evaluations, archive, weights,
lineage roots, budget) and, for the random ones, the operators' generator. No step sees EMOS.

Each configurable stage has a registry, keyed by the value of its :class:`~emos_plugin.config.EMOSConfig`
field; :class:`Pipeline` picks one entry per stage from a configuration, so a preset is a list of
steps (:meth:`Pipeline.steps`). A new variant is one function plus one :func:`register` call, after
which the configuration field accepts its name::

    from emos_plugin import EMOS, pipeline
    from emos_plugin.evolution import select_weakest

    def highest_root(view, fitness, parents, protected, cfg):
        \"\"\"Replace the member of the youngest lineage (an example replacement rule).\"\"\"
        exclude = pipeline.replacement_exclusions(view, parents, protected, cfg)
        return select_weakest(-view.roots.astype(float), exclude, cfg.num_offspring)

    pipeline.register("replacement", "highest-root", highest_root)
    agent = EMOS("mo-hopper-2d-v4", replacement="highest-root")

This module imports neither EMOS nor persistence.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Callable, Optional

import numpy as np
import torch as th

from emos_plugin import config as config_module
from emos_plugin import evolution as ev
from emos_plugin import selection as sel
from emos_plugin.config import EMOSConfig
from emos_plugin.learner import raw_from_scaled
from emos_plugin.weights import candidate_weights, gap_weight, least_covered_weight


@dataclass(frozen=True)
class View:
    """The plain arrays a step reads: the population's and the archive's points, weights, lineage and budget.

    Attributes:
        evaluations: (P, m) members' last evaluations (discounted vector returns).
        episode_returns: (P, E, m) their per-episode returns.
        archive: (N, m) the Pareto archive's points (N may be 0).
        weights: (P, m) the members' weights.
        roots: (P,) lineage roots (the warm-up member each descends from).
        budget_used: env steps charged so far; total_timesteps: the run's budget (both >= 0).
        ref_point: the hypervolume reference point of ``train`` (m,), or None.
        delta_weight: PGMORL's weight grid step (candidate weights); scalarization: the learner's.
    """

    evaluations: np.ndarray
    episode_returns: np.ndarray
    archive: np.ndarray
    weights: np.ndarray
    roots: np.ndarray
    budget_used: int
    total_timesteps: int
    ref_point: Optional[np.ndarray]
    delta_weight: float
    scalarization: str = "normalized"

    @cached_property
    def ranges(self) -> tuple:
        """Objective (low, span) over the population's and the archive's points (4.2's common scale)."""
        return sel.objective_ranges(np.vstack([self.evaluations, *self.archive]))

    @property
    def reward_dim(self) -> int:
        """Number of objectives m."""
        return int(self.evaluations.shape[1])

    def ideal(self) -> np.ndarray:
        """Ideal point of the population and archive."""
        return sel.ideal_point(np.vstack([self.evaluations, *self.archive]))


@dataclass
class Selection:
    """Outcome of a selector: scores S (P,), the selected members, regret and uncertainty (P,), alpha."""

    scores: np.ndarray
    selected: np.ndarray
    regret: np.ndarray
    uncertainty: np.ndarray
    alpha: float


@dataclass
class Fitness:
    """Outcome of a fitness step: the ranking fitness (P,), novelty (P,), omega, the raw-return fitness of the
    adaptive mutation rate (P,) and (``hv-contribution``) the hypervolume contributions."""

    values: np.ndarray
    novelty: np.ndarray
    omega: float
    mutation: np.ndarray
    hv_contributions: Optional[np.ndarray] = None


@dataclass
class Child:
    """One child of :func:`vary`: its slot, parents, flat parameters, the member it mainly comes from, its
    weight (None: the slot's), crossover points / clone, mutation rate."""

    slot: int
    pair: list
    params: th.Tensor
    source: int
    weight: Optional[np.ndarray]
    crossover: bool
    points: Optional[tuple]
    clone_of: Optional[int]
    rate: float


# --------------------------------------------------------------------------- select (4.2)
def selection_scores(view: View, cfg: EMOSConfig) -> Selection:
    """S = -(1 - alpha) R(e, r) - alpha U(e) of every member (4.2, score equation), on the configured scale."""
    ranges = view.ranges if cfg.selection_scale == "range" else None
    reference = view.ideal() if cfg.regret_reference == "ideal" else view.ref_point
    e, r = (view.evaluations, reference) if ranges is None else (sel.rescale(view.evaluations, ranges),
                                                                 sel.rescale(reference, ranges))
    if cfg.uncertainty_mode == "episodes":
        ret = view.episode_returns
        unc = sel.episode_uncertainty(ret if ranges is None else sel.rescale(ret, ranges))
    else:
        unc = sel.uncertainty(e)
    scores = sel.selection_scores(e, r, view.budget_used, view.total_timesteps, cfg.exploration_scale, unc)
    alpha = sel.exploration_weight(view.budget_used, view.total_timesteps, cfg.exploration_scale)
    return Selection(scores, np.array([], dtype=int), sel.regret(e, r), unc, alpha)


def lowest_score(view: View, cfg: EMOSConfig) -> Selection:
    """Update the ``num_updates`` members of lowest S (Algorithm 2)."""
    out = selection_scores(view, cfg)
    out.selected = sel.select_policies(out.scores, "worst", cfg.num_updates)
    return out


def highest_score(view: View, cfg: EMOSConfig) -> Selection:
    """Update the ``num_updates`` members of highest S (4.2's alternative ordering)."""
    out = selection_scores(view, cfg)
    out.selected = sel.select_policies(out.scores, "best", cfg.num_updates)
    return out


# --------------------------------------------------------------------------- choose weights
def gap_target(view: View, ranges: Optional[tuple] = None) -> Optional[tuple]:
    """(weight, gap end points) of the front's largest gap on the selection scale, None without one (beyond 4.3).

    Two objectives: the normal of the largest gap between neighbouring archive points on ``ranges``
    (default: the population's and archive's); more: the candidate weight farthest from every
    member's weight, end points None. Under ``scalarization="raw"`` the normal becomes a raw-return weight.
    """
    front = np.asarray(view.archive, dtype=np.float64)
    if view.reward_dim != 2:
        return least_covered_weight(candidate_weights(view.delta_weight, view.reward_dim), view.weights), None
    if len(front) < 2:
        return None
    ranges = ranges if ranges is not None else view.ranges
    found = gap_weight(sel.rescale(front, ranges))
    if found is None:
        return None
    w, (i, j) = found
    if view.scalarization == "raw":
        w = raw_from_scaled(w, ranges[1])
    return w, (front[i], front[j])


def keep_weights(view: View, selected: np.ndarray, rng: np.random.Generator) -> list:
    """Every updated member keeps its own weight (Algorithm 1's update on the member's weight)."""
    return [None] * len(selected)


def random_weights(view: View, selected: np.ndarray, rng: np.random.Generator) -> list:
    """A random candidate of ``generate_weights(delta_weight / 2)`` per updated member (4.2, the thesis's code)."""
    pool = candidate_weights(view.delta_weight, view.reward_dim)
    return [pool[rng.integers(len(pool))] for _ in selected]


def gap_weights(view: View, selected: np.ndarray, rng: np.random.Generator) -> list:
    """The weight of the front's largest gap for every updated member (:func:`gap_target`; beyond 4.2)."""
    target = gap_target(view)
    return [None if target is None else target[0] for _ in selected]


# --------------------------------------------------------------------------- fitness (4.3)
def _novelty(view: View, cfg: EMOSConfig, scale: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    e = scale(view.evaluations)
    if cfg.novelty_neighbours == "population":
        return ev.novelty(e, cfg.novelty_k)
    pool = list(view.archive)
    if cfg.novelty_neighbours == "both":
        pool += list(view.evaluations)
    return ev.novelty(e, cfg.novelty_k, scale(np.array(pool)))


def thesis_fitness(view: View, cfg: EMOSConfig) -> Fitness:
    """fitness = (1 - omega) sum(e) + omega novelty (4.3, fitness equation), on raw returns or the common scale."""
    raw = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    ranges = view.ranges if cfg.fitness_scale == "range" else None
    scale = raw if ranges is None else (lambda x: sel.rescale(x, ranges))
    nov = _novelty(view, cfg, scale)
    omega = ev.novelty_weight(view.budget_used, view.total_timesteps, cfg.novelty_scale) if cfg.adaptive_novelty \
        else cfg.novelty_weight
    values = ev.fitness(scale(view.evaluations), nov, omega)
    # the adaptive mutation rate base / (1 + fitness) keeps the thesis's raw-return fitness
    mutation = values if ranges is None else ev.fitness(view.evaluations, _novelty(view, cfg, raw), omega)
    return Fitness(values, nov, omega, mutation)


def hv_contribution_fitness(view: View, cfg: EMOSConfig) -> Fitness:
    """Rank by exclusive hypervolume contribution (0 = weakest), ties by 4.3's fitness (beyond the thesis)."""
    if view.ref_point is None:
        raise ValueError("fitness_mode='hv-contribution' needs the reference point of train()")
    out = thesis_fitness(view, cfg)
    out.hv_contributions = ev.hypervolume_contributions(view.evaluations, view.ref_point)
    out.values = ev.contribution_ranks(out.hv_contributions, out.values)
    return out


# --------------------------------------------------------------------------- vary (Algorithm 3)
def replacement_exclusions(view: View, parents: np.ndarray, protected: Optional[list], cfg: EMOSConfig) -> np.ndarray:
    """Members no child may replace (Algorithm 3): the parents (elites) and, while enough others remain, ``protected``."""
    exclude = np.union1d(parents, np.asarray(protected if protected is not None else [], dtype=int))
    return parents if len(view.evaluations) - len(exclude) < cfg.num_offspring else exclude


def weakest(view: View, fitness: np.ndarray, parents: np.ndarray, protected: Optional[list],
            cfg: EMOSConfig) -> np.ndarray:
    """The ``num_offspring`` least fit members outside the exclusions (Algorithm 3, REPLACE weakest)."""
    return ev.select_weakest(fitness, replacement_exclusions(view, parents, protected, cfg), cfg.num_offspring)


def dominated(view: View, fitness: np.ndarray, parents: np.ndarray, protected: Optional[list],
              cfg: EMOSConfig) -> np.ndarray:
    """Of those, only members whose point another member dominates or repeats; possibly none (beyond 4.3)."""
    exclude = np.union1d(replacement_exclusions(view, parents, protected, cfg),
                         np.flatnonzero(~ev.replaceable(view.evaluations)))
    n = min(cfg.num_offspring, len(view.evaluations) - len(exclude))
    return ev.select_weakest(fitness, exclude, n) if n > 0 else np.array([], dtype=int)


def any_parents(view: View, pair: np.ndarray, rate: float) -> float:
    """Crossover of any two parents at ``recombination_rate`` (Algorithm 3)."""
    return rate


def related_parents(view: View, pair: np.ndarray, rate: float) -> float:
    """Crossover only of parents of one lineage root, else a clone (rate 0; beyond 4.3)."""
    return rate if ev.related(view.roots, int(pair[0]), int(pair[1])) else 0.0


def slot_weight(view: View, ranges: Optional[tuple]) -> Optional[tuple]:
    """Children keep the weight of the member they replace (Algorithm 3, the thesis's code)."""
    return None


def parent_pair(view: View, parents: np.ndarray, target: Optional[tuple], ranges: Optional[tuple],
                num_parents: int, rng: np.random.Generator) -> np.ndarray:
    """A child's two parents (Algorithm 3), the one it mainly comes from first: nearest to the gap's middle."""
    pair = parents[:2] if num_parents == 2 else rng.choice(parents, size=2, replace=False)
    if target is not None and target[1] is not None:
        mid = (np.asarray(target[1][0]) + np.asarray(target[1][1])) / 2.0
        ranges = ranges or sel.objective_ranges(np.vstack([view.evaluations, *target[1]]))
        d = np.linalg.norm(sel.rescale(view.evaluations[pair], ranges) - sel.rescale(mid, ranges), axis=1)
        pair = pair[np.argsort(d, kind="stable")]
    return np.asarray(pair)


# --------------------------------------------------------------------------- accept
def keeps_hypervolume(before: np.ndarray, after: np.ndarray, ref_point: np.ndarray) -> bool:
    """Keep a child unless it lowers the population's front hypervolume (beyond Algorithm 3)."""
    return ev.keeps_hypervolume(before, after, ref_point)


# --------------------------------------------------------------------------- registries
# stage -> (EMOSConfig field, {value: step}); the config field accepts exactly the registered values
REGISTRIES: dict[str, tuple[str, dict[str, Any]]] = {
    "selector": ("update_strategy", {"worst": lowest_score, "best": highest_score}),
    "weights": ("weight_strategy", {"keep": keep_weights, "random": random_weights, "gap": gap_weights}),
    "fitness": ("fitness_mode", {"thesis": thesis_fitness, "hv-contribution": hv_contribution_fitness}),
    "replacement": ("replacement", {"weakest": weakest, "dominated": dominated}),
    "crossover": ("crossover_mode", {"any": any_parents, "related": related_parents}),
    "child_weight": ("child_weight", {"slot": slot_weight, "gap": gap_target}),
    "acceptance": ("child_acceptance", {"always": None, "hypervolume": keeps_hypervolume}),
}
_ALLOWED = {"update_strategy": "UPDATE_STRATEGIES", "weight_strategy": "WEIGHT_STRATEGIES",
            "fitness_mode": "FITNESS_MODES", "replacement": "REPLACEMENTS", "crossover_mode": "CROSSOVER_MODES",
            "child_weight": "CHILD_WEIGHTS", "child_acceptance": "CHILD_ACCEPTANCES"}


def register(stage: str, name: str, step: Callable) -> None:
    """Add ``step`` to ``stage``'s registry under ``name``; the stage's configuration field then accepts ``name``.

    Stages and their steps' signatures: "selector" ``(view, cfg) -> Selection``, "weights"
    ``(view, selected, rng) -> [weight or None]``, "fitness" ``(view, cfg) -> Fitness``, "replacement"
    ``(view, fitness, parents, protected, cfg) -> slots``, "crossover" ``(view, pair, rate) -> rate``,
    "child_weight" ``(view, ranges) -> (weight, gap ends) or None``, "acceptance" ``(before, after, ref_point) -> bool``.
    """
    if stage not in REGISTRIES:
        raise ValueError(f"stage must be one of {list(REGISTRIES)}; got {stage!r}")
    if not callable(step):
        raise ValueError(f"step must be callable; got {type(step).__name__}")
    field_name, table = REGISTRIES[stage]
    table[name] = step
    constant = _ALLOWED[field_name]
    allowed = getattr(config_module, constant)
    if name not in allowed:
        setattr(config_module, constant, (*allowed, name))


@dataclass(frozen=True)
class Pipeline:
    """The steps a configuration runs, one per stage (built once by :meth:`from_config`)."""

    select: Callable
    weights: Callable
    fitness: Callable
    replacement: Callable
    crossover: Callable
    child_weight: Callable
    acceptance: Optional[Callable]
    evolution: bool = True
    names: dict = field(default_factory=dict)

    @classmethod
    def from_config(cls, cfg: EMOSConfig) -> "Pipeline":
        """The registered step of every stage named by ``cfg``'s fields."""
        chosen = {stage: getattr(cfg, f) for stage, (f, _) in REGISTRIES.items()}
        steps = {stage: REGISTRIES[stage][1][name] for stage, name in chosen.items()}
        return cls(steps["selector"], steps["weights"], steps["fitness"], steps["replacement"], steps["crossover"],
                   steps["child_weight"], steps["acceptance"], cfg.evolution, chosen)

    def steps(self) -> list[str]:
        """The generation as a list of steps (e.g. ``"select:worst"``), in the order they run."""
        n = self.names
        out = [f"select:{n['selector']}", f"weights:{n['weights']}", "update", "evaluate", f"fitness:{n['fitness']}"]
        if self.evolution:
            out += [f"replace:{n['replacement']}", f"crossover:{n['crossover']}", f"child_weight:{n['child_weight']}",
                    "mutate", "finetune", "evaluate", f"accept:{n['acceptance']}"]
        return out


def vary(view: View, pipeline: Pipeline, fitness: Fitness, protected: Optional[list], params: Callable[[int], th.Tensor],
         cfg: EMOSConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list[Child]]:
    """One evolutionary step's plan (Algorithm 3): (parents, replaced slots, children).

    Parents (= elites) are the ``num_parents`` fittest and stay unchanged; each child is a
    two-point crossover of a parent pair (probability ``recombination_rate``, as the crossover step
    allows) or a clone, mutated at the adaptive rate of its parents' mean raw-return fitness.
    ``params(i)`` gives member i's flat parameters.
    """
    parents = ev.select_parents(fitness.values, cfg.num_parents)
    replaced = pipeline.replacement(view, fitness.values, parents, protected, cfg)
    ranges = view.ranges if cfg.selection_scale == "range" else None
    target = pipeline.child_weight(view, view.ranges)
    children = []
    for slot in replaced:
        pair = parent_pair(view, parents, target, ranges, cfg.num_parents, rng)
        a, b = params(int(pair[0])), params(int(pair[1]))
        rate_x = pipeline.crossover(view, pair, cfg.recombination_rate)
        if target is not None and rate_x == 0.0:
            child, info = a.detach().clone(), {"crossover": False, "points": None, "clone_of": 0}
        else:
            child, info = ev.recombine(a, b, rate_x, rng)
        # the child's fitness before it is evaluated: its parents' mean (the thesis's code uses the slot's)
        rate = ev.mutation_rate(float(np.mean(fitness.mutation[pair])), cfg.base_mutation_rate) \
            if cfg.adaptive_mutation else cfg.base_mutation_rate
        child = ev.mutate(child, rate, rng)
        clone_of = None if info["clone_of"] is None else int(pair[info["clone_of"]])
        source = int(pair[0]) if clone_of is None else clone_of
        children.append(Child(int(slot), [int(p) for p in pair], child, source, None if target is None else target[0],
                              info["crossover"], info["points"], clone_of, float(rate)))
    return parents, replaced, children


def iterations_within(wanted: int, budget_left: int, batch: int, members: int) -> int:
    """``wanted`` iterations for each of ``members``, cut to what ``budget_left`` env steps allow (>= 0; Algorithm 1's budget)."""
    return max(0, int(min(wanted, budget_left // (batch * members))))  # 0 once charged evaluations overspent it
