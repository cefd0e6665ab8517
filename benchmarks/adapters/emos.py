"""EMOS (this package) as a benchmark algorithm."""

from __future__ import annotations

import numpy as np

from benchmarks.adapters.base import Adapter, Hook, counted_makes, counted_moppo_envs
from benchmarks.protocol import network_policies
from benchmarks.registry import register


@register("emos", "EMOS")
class EMOSAdapter(Adapter):
    """EMOS from ``emos_plugin``; stops through its training callback.

    Its training envs (morl-baselines' MOPPO ``make_env``) and its own evaluations
    (``emos_plugin.evaluation.evaluate_networks``, frozen training statistics: they feed its archive
    and selection) count their env steps.
    """

    protocols = ("frozen-obs",)
    default_preset = "default"  # the EMOS preset of a section that names none

    def __init__(self, spec, env, seed: int):
        super().__init__(spec, env, seed)
        from emos_plugin import vecenv

        with counted_moppo_envs(self.train_count), counted_makes(vecenv, self.train_count):  # either env stack
            self.agent = self.make_agent()
        if self.agent.backend != "inline":  # the protocol counts env steps in the run's own process
            raise ValueError(f"{spec.label}: benchmark runs train EMOS in the run's process (workers = 1, backend "
                             f"'inline'); got workers={self.agent.workers}, backend={self.agent.backend!r}. Run "
                             "several runs side by side with the runner's --workers instead")

    def make_agent(self):
        """The EMOS instance (subclasses may build another EMOS-like class), with the spec's warm-up and
        generation counts for its learner's iteration size on this env (:func:`benchmarks.config.scheduled_params`)."""
        from benchmarks.config import scheduled_params
        from emos_plugin import EMOS

        params = {"preset": self.default_preset, **scheduled_params(self.spec, self.env.env_id)}
        return EMOS(self.env.env_id, seed=self.seed, gamma=self.env.gamma, log=False, progress_bar=False, **params)

    def total_steps(self, steps: int | None, minutes: float | None) -> int:
        """At least the warm-up (EMOS refuses less); a step budget below it is an error."""
        total = super().total_steps(steps, minutes)
        need = self.agent.warmup_steps_needed()
        if steps is not None and total < need:
            raise ValueError(f"--steps {steps} is below EMOS's warm-up of {need} steps; use a smaller preset "
                             f"(e.g. --preset laptop) or a larger budget")
        return max(total, need)

    def global_step(self) -> int:
        """EMOS's global step (real training env steps, counted on its sub-environments)."""
        return int(self.agent.global_step)

    def train(self, total: int, hook: Hook) -> None:
        """EMOS.train with the hook as callback; its evaluation envs count their steps."""
        from emos_plugin import evaluation

        with counted_makes(evaluation, self.eval_count), counted_moppo_envs(self.train_count):
            self.agent.train(total, ref_point=np.array(self.env.ref_point),
                             num_eval_weights_for_eval=self.env.num_eum_weights,
                             callback=lambda emos: bool(hook(int(emos.global_step))))

    def candidates(self, final: bool = True) -> dict:
        """Archive policies (with the statistics they were archived with) and the current population."""
        a = self.agent
        nets = [p.network for p in a.archive.individuals] + [m.networks for m in a.agents]
        stats = [p.obs_stats for p in a.archive.individuals] + self.member_stats()
        return {"frozen-obs": (network_policies(nets, stats), len(nets))}

    def current_policies(self, protocol: str) -> int | None:
        """The current population: the last ``len(agents)`` candidates."""
        return len(self.agent.agents)

    def eval_horizon(self) -> int | None:
        """EMOS's resolved ``eval_horizon`` (its own evaluations' episode cut, env steps; None: full length)."""
        return self.agent.config.eval_horizon

    def member_stats(self) -> list:
        """Frozen training statistics of every current member (its own, or the shared ones of preset "thesis")."""
        return [self.agent.member_obs_stats(i) for i in range(len(self.agent.agents))]

    def summary(self) -> dict:
        """EMOS's own counts (evaluation steps, generations, children dominated by a parent or kept, final
        population) and its resolved configuration with the schedule it trained on (warm-up iterations per
        member, MOPPO iterations per generation; the report refuses to merge different ones under one label)."""
        a = self.agent
        ev = np.asarray(a.evaluations, dtype=np.float64)
        return {"eval_steps": int(a.eval_steps), "generations": int(a.generation), "preset": a.preset,
                "children": len(a.children), "children_dominated_share": a.children_dominated_share(),
                "children_accepted_share": a.children_accepted_share(),
                "population": ev.tolist(), "population_range": np.ptp(ev, axis=0).tolist(),
                "archive_size": len(a.archive.evaluations), "timings": dict(a.timings),
                "generation_log": generation_log(a.history, a.children),
                "config": {**a.config.to_dict(), "learner": a.learner.to_dict(),
                           "schedule": {"warmup_iterations": int(a.warmup_iterations),
                                        "evolutionary_iterations": int(a.evolutionary_iterations)}}}


def generation_log(history: list, children: list) -> list:
    """One row per generation (Algorithm 2, 3): its env step, the selected slots and every member's score S (the
    lowest are selected), the policy-gradient iterations each selected member trained, and the slots whose child
    kept its place (none in the control); taken from EMOS's history and children, as logged."""
    kept: dict = {}
    for c in children:
        if c.get("accepted", True):
            kept.setdefault(int(c["generation"]), []).append(int(c["slot"]))
    return [{"generation": int(h["generation"]), "global_step": int(h["global_step"]),
             "selected": [int(i) for i in h["selected_all"]], "scores": [float(v) for v in h["scores"]],
             "iterations": int(h["iterations"]), "replaced": kept.get(int(h["generation"]), [])}
            for h in history if "selected_all" in h]


@register("moppo-indep", "MOPPO-indep")
class IndependentMOPPOAdapter(EMOSAdapter):
    """The independent-MOPPO control: EMOS's preset "independent" (same warm-up, no selection, no evolution)."""

    default_preset = "independent"
