"""One generation of EMOS (thesis Algorithm 1's loop body and Algorithm 3), written out once over the
configured steps of :mod:`emos_plugin.pipeline`.

:class:`Generation` is a mixin of :class:`~emos_plugin.emos.EMOS`: :meth:`Generation.run_generation` selects
(4.2, Algorithm 2), chooses weights, updates and evaluates, computes the fitness (4.3) and runs
:meth:`Generation._evolution_phase` (Algorithm 3: vary, fine-tune, evaluate, accept). Every decision is a
pipeline step fed the run's plain arrays (:meth:`Generation.view`); training and evaluation are
:class:`~emos_plugin.execution.MemberExecution`'s.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from emos_plugin import evolution as ev
from emos_plugin.pipeline import Fitness, Pipeline, View, gap_target, iterations_within, vary

logger = logging.getLogger(__name__)


@dataclass
class EvolutionStep:
    """What one call of :meth:`EMOS.evolve` did (thesis Algorithm 3)."""

    parents: np.ndarray
    replaced: np.ndarray
    crossover: list
    points: list
    clone_of: list
    mutation_rates: list
    parent_pairs: list
    weights: list


class Generation:
    """The generation of an EMOS run (a mixin; see the module docstring)."""

    ref_point: Optional[np.ndarray] = None  # the hypervolume reference point of the running train() call
    hv_contributions: Optional[np.ndarray] = None

    @property
    def pipeline(self) -> Pipeline:
        """The generation's steps chosen by :attr:`config` (:class:`emos_plugin.pipeline.Pipeline`, rebuilt when it changes)."""
        if getattr(self, "_pipeline_of", None) is not self.config:
            self._pipeline, self._pipeline_of = Pipeline.from_config(self.config), self.config
        return self._pipeline

    def view(self, ref_point: Optional[np.ndarray] = None, total_timesteps: Optional[int] = None) -> View:
        """The population as the plain arrays a generation's steps read (:class:`emos_plugin.pipeline.View`)."""
        return View(self.evaluations, self.episode_returns,
                    np.asarray(self.archive.evaluations, dtype=np.float64).reshape(-1, self.reward_dim),
                    np.stack([m.weight for m in self.members]), self.roots, self.budget_used,
                    getattr(self, "total_timesteps", 0) if total_timesteps is None else int(total_timesteps),
                    self.ref_point if ref_point is None else np.asarray(ref_point), self.delta_weight,
                    self.learner.scalarization)

    def selection(self, ref_point: np.ndarray) -> dict:
        """Selection scores S (4.2) of the members on their current evaluations and the members chosen to update."""
        s = self.pipeline.select(self.view(ref_point), self.config)
        return {"scores": s.scores, "selected": s.selected, "regret": s.regret, "uncertainty": s.uncertainty,
                "alpha": s.alpha}

    def gap_target(self, ranges: Optional[tuple] = None) -> Optional[tuple]:
        """(weight, gap end points) of the front's largest gap (:func:`emos_plugin.pipeline.gap_target`)."""
        return gap_target(self.view(), ranges)

    def compute_fitness(self, total_timesteps: int) -> np.ndarray:
        """Novelty, novelty weight and fitness of every member (4.3, the configured fitness step); updates
        ``fitness_values``, ``novelty_values``, ``omega``, ``mutation_fitness`` and ``hv_contributions``."""
        fit = self.pipeline.fitness(self.view(total_timesteps=total_timesteps), self.config)
        self.fitness_values, self.novelty_values, self.omega = fit.values, fit.novelty, fit.omega
        self.mutation_fitness, self.hv_contributions = fit.mutation, fit.hv_contributions
        return self.fitness_values

    def _mutation_fitness(self) -> np.ndarray:
        """Raw-return fitness of the members for the adaptive mutation rate (``fitness_values`` on raw returns)."""
        f = getattr(self, "mutation_fitness", None)
        return self.fitness_values if f is None or len(f) != len(self.fitness_values) else f

    def evolve(self, protected: Optional[List[int]] = None) -> EvolutionStep:
        """One evolutionary step on the members and ``fitness_values`` (Algorithm 3; :func:`emos_plugin.pipeline.vary`).

        Each child overwrites its slot in place (optimizer reset; normalizer moments and lineage root
        of the parent it mainly comes from; with ``child_weight="gap"`` the gap's weight). Members in
        ``protected`` are not replaced unless fewer than ``num_offspring`` others remain.
        """
        fit = Fitness(self.fitness_values, getattr(self, "novelty_values", None), getattr(self, "omega", 0.0),
                      self._mutation_fitness())
        parents, replaced, children = vary(self.view(), self.pipeline, fit, protected,
                                           lambda i: self.members[i].parameters(), self.config, self.np_random)
        step = EvolutionStep(parents, replaced, [], [], [], [], [], [])
        for child in children:
            member = self.members[child.slot]
            member.clone_from(self.members[child.source], child.params)
            if child.weight is not None:
                member.set_weight(child.weight)
            step.crossover.append(child.crossover)
            step.points.append(child.points)
            step.clone_of.append(child.clone_of)
            step.mutation_rates.append(child.rate)
            step.parent_pairs.append(child.pair)
            step.weights.append(member.weight.tolist())
        return step

    def run_generation(self, ref_point: np.ndarray, known_pareto_front=None) -> dict:
        """One generation (Algorithm 1's loop body): select (4.2), choose weights, update by MOPPO, evaluate,
        fitness (4.3), then the evolutionary step (:meth:`_evolution_phase`, Algorithm 3).

        The steps are :attr:`pipeline`'s (:mod:`emos_plugin.pipeline`). With ``base_iterations`` every member
        first trains that many iterations on its own weight; selection uses the evaluations the generation
        started from. Without ``evolution`` (the independent control) the generation ends after the fitness.
        Budget: at most ``total_timesteps`` (:attr:`budget_used`); iterations are cut to what is left.
        """
        cfg, T, steps = self.config, self.total_timesteps, self.pipeline
        batch = self.steps_per_iteration * self.num_envs
        self.generation += 1
        view = self.view(ref_point)
        choice = steps.select(view, cfg)  # Algorithm 2: the members of lowest S
        selected = choice.selected
        for i, w in zip(selected, steps.weights(view, selected, self.np_random)):
            if w is not None:
                self.members[i].set_weight(w)
        base = iterations_within(cfg.base_iterations, T - self.budget_used, batch, self.pop_size)
        self._train_round(list(range(self.pop_size)), base)  # base training of every member (0: Algorithm 1)
        iterations = iterations_within(self.evolutionary_iterations, T - self.budget_used, batch, len(selected))
        self._train_round(selected.tolist(), iterations)  # MOPPO updates of the selected members
        # shared statistics moved for every member: all are re-evaluated
        self.evaluate_members(None if not cfg.member_normalizers or base > 0 else selected.tolist())
        self.compute_fitness(T)
        first = int(selected[0])
        extra = {
            "selected": first, "selected_all": selected.tolist(), "scores": choice.scores.tolist(),
            "selected_weight": self.members[first].weight.tolist(),
            "regret": float(choice.regret[first]), "uncertainty": float(choice.uncertainty[first]),
            "base_iterations": base, "iterations": iterations,
            "alpha": choice.alpha, "beta": 1.0 - choice.alpha, "omega": self.omega,
            "novelty": float(self.novelty_values[first]), "fitness_max": float(self.fitness_values.max()),
            "fitness_min": float(self.fitness_values.min()), "generation": self.generation,
        }
        if self.hv_contributions is not None:
            extra["hv_contributions"] = self.hv_contributions.tolist()
        if cfg.evolution:
            extra.update(self._evolution_phase(selected, batch))
        extra.update({f"seconds_{k}": v for k, v in self.timings.items()})
        self._log_metrics(ref_point, known_pareto_front, extra)
        logger.info("generation %d step %d: updated %s, replaced %s", self.generation, self.global_step,
                    selected.tolist(), extra.get("replaced"))
        return extra

    def _evolution_phase(self, selected: np.ndarray, batch: int) -> dict:
        """Algorithm 3: evolve, fine-tune the children (``child_finetune_iterations``), evaluate them, accept or
        restore each (the acceptance step), record each against its parents.

        With shared normalizer statistics the fine-tune updates them (every member is then re-evaluated), unless
        ``finetune_updates_statistics`` is False: then they are frozen through it and only the children are
        evaluated (a restored member keeps its evaluation, taken under the same statistics)."""
        cfg, accept = self.config, self.pipeline.acceptance
        parent_evals = self.evaluations.copy()
        if accept is not None and self.ref_point is None:
            raise ValueError(f"child_acceptance={cfg.child_acceptance!r} needs the reference point of train()")
        saved = [m.snapshot() for m in self.members] if accept is not None else None
        t0 = time.perf_counter()
        step = self.evolve(selected.tolist() if cfg.protect_updated else None)
        self.timings["evolve"] += time.perf_counter() - t0
        children = step.replaced.tolist()
        if not children:  # replacement="dominated" and every member on the population's front: no child
            return {"replaced": -1, "parents": step.parents.tolist(),
                    "children_dominated_share": self.children_dominated_share()}
        finetune = iterations_within(cfg.child_finetune_iterations, self.total_timesteps - self.budget_used, batch,
                                     len(children))
        # finetune_updates_statistics=False: the shared moments stay frozen through the fine-tune
        updates = cfg.member_normalizers or cfg.finetune_updates_statistics
        self._train_round(children, finetune, update_statistics=updates)
        # shared normalizers updated by the fine-tune moved every member's statistics: every member is re-evaluated;
        # own or frozen statistics: the other members' evaluations stand, only the children are evaluated
        moved = finetune > 0 and not cfg.member_normalizers and cfg.finetune_updates_statistics
        self.evaluate_members(None if moved else children)
        dominated, accepted, restored = [], [], []
        for k, slot in enumerate(children):
            pair = step.parent_pairs[k]
            child_eval = self.evaluations[slot].copy()
            dom = ev.dominated_by(child_eval, parent_evals[pair])
            keep = True
            if accept is not None:
                before = self.evaluations.copy()
                before[slot] = saved[slot]["evaluation"]
                keep = accept(before, self.evaluations, self.ref_point)
                if not keep:
                    self.members[slot].restore(saved[slot])
                    restored.append(slot)
            dominated.append(dom)
            accepted.append(keep)
            self.children.append({"generation": self.generation, "slot": int(slot), "parents": pair,
                                  "parent_evaluations": parent_evals[pair].tolist(),
                                  "evaluation": child_eval.tolist(), "dominated": bool(dom),
                                  "crossover": bool(step.crossover[k]), "finetune_iterations": finetune,
                                  "weight": step.weights[k], "accepted": bool(keep)})
        if restored and moved:
            # the fine-tune moved the shared statistics the restored members' evaluations were taken under
            self.evaluate_members(restored)
        return {"mutation_rate": step.mutation_rates[0], "crossover": int(step.crossover[0]),
                "replaced": int(step.replaced[0]), "parents": step.parents.tolist(),
                "child_dominated": int(dominated[0]), "child_accepted": int(accepted[0]),
                "child_weight": step.weights[0], "children_dominated_share": self.children_dominated_share()}

    def children_accepted_share(self) -> float:
        """Share of all children so far that kept their slot (1 with ``child_acceptance="always"``; nan before any)."""
        if not self.children:
            return float("nan")
        return float(np.mean([c.get("accepted", True) for c in self.children]))

    def children_dominated_share(self) -> float:
        """Share of all children so far whose evaluation was dominated by one of their parents' (nan before any)."""
        if not self.children:
            return float("nan")
        return float(np.mean([c["dominated"] for c in self.children]))
