"""morl-baselines' PGMORL as benchmark algorithms: as its launcher runs it, and with frozen-statistics evaluation.

- ``pgmorl``: ``origin`` = the protocol's reference point and a raw ``mo_gym.make`` eval env, as
  morl-baselines' ``experiments/benchmark/launch_experiment.py`` builds it. Its own evaluation
  (``MOPPO.policy_eval``) feeds raw observations to policies trained on normalized ones.
- ``pgmorl-frozen``: the same, except that its own evaluation (the one that fills its archive,
  performance buffer and prediction model) normalizes observations with the frozen training
  statistics (``emos_plugin.evaluation``), as EMOS does.
  With a ``learner`` table in its section (variants ``pgmorl-frozen@zoo-learner``, ``pgmorl-frozen@tuned``)
  its members are ``ConfiguredMOPPO`` of that learner (:class:`FrozenPGMORLAdapter` gives the rule).
- ``pgmorl@origin0`` (a variant, configs/algorithms.toml): origin 0, the configuration of the
  benchmark's first tables.
"""

from __future__ import annotations

import contextlib
import io
from typing import TYPE_CHECKING, Callable

import numpy as np

from benchmarks.adapters.base import Adapter, BudgetReached, Hook, counted_makes, counted_moppo_envs
from benchmarks.protocol import network_policies
from benchmarks.registry import register

if TYPE_CHECKING:
    from morl_baselines.single_policy.ser.mo_ppo import MOPPO, MOPPONet

    from emos_plugin.normalization import ObservationStats


def _hooked_class():
    from morl_baselines.multi_policy.pgmorl.pgmorl import PGMORL

    from emos_plugin.evaluation import training_obs_stats

    class HookedPGMORL(PGMORL):
        """PGMORL whose per-iteration training loop asks the budget hook after every agent."""

        budget_hook: Callable[[], None] | None = None

        def _PGMORL__train_all_agents(self, iteration: int, max_iterations: int) -> None:
            for agent in self.agents:
                agent.global_step = self.global_step
                agent.train(self.start_time, iteration, max_iterations)
                self.global_step += self.steps_per_iteration * self.num_envs
                if self.budget_hook is not None:
                    self.budget_hook()

        def _PGMORL__eval_all_agents(self, *args, **kwargs) -> None:
            PGMORL._PGMORL__eval_all_agents(self, *args, **kwargs)
            self.snapshot_archive_stats()

        def snapshot_archive_stats(self, stats: ObservationStats | None = None) -> None:
            """Archived copies share the live training env (MOPPO.__deepcopy__), so the observation
            statistics each copy was trained with are snapshotted when it enters the archive."""
            for ind in self.archive.individuals:
                if getattr(ind, "bench_obs_stats", None) is None:
                    stats = stats or self.member_obs_stats()
                    ind.bench_obs_stats = stats

        def member_obs_stats(self) -> ObservationStats:
            """The frozen observation normalization of the members' (shared) training env now."""
            return training_obs_stats(self.env)

    return HookedPGMORL


def _frozen_class():
    from emos_plugin.evaluation import evaluate_networks

    base = _hooked_class()

    class FrozenPGMORL(base):
        """PGMORL whose own evaluation uses the frozen training observation statistics.

        Everything PGMORL does with an evaluation is kept (performance buffer, archive, prediction
        model, ``evaluations_before_train``); only the returns come from
        ``emos_plugin.evaluation.evaluate_networks`` with the pooled training statistics instead of
        ``MOPPO.policy_eval`` on raw observations. Episodes: ``frozen_eval_episodes`` (PGMORL's
        ``policy_eval`` default, 5); call k starts its episodes from ``seed + 10,000 * k``.
        """

        frozen_eval_episodes: int = 5
        frozen_eval_deterministic: bool = True
        frozen_eval_calls: int = 0
        eval_gamma: float | None = None  # discount of the own evaluation; None: PGMORL's gamma

        def _PGMORL__eval_all_agents(self, eval_env, evaluations_before_train, ref_point,
                                     known_pareto_front=None, add_to_prediction: bool = True) -> None:
            stats = self.member_obs_stats()
            self.frozen_eval_calls += 1
            seed = (self.seed or 0) + 10_000 * self.frozen_eval_calls
            gamma = self.gamma if self.eval_gamma is None else self.eval_gamma
            returns = evaluate_networks([a.networks for a in self.agents], self.env_id, stats,
                                        self.frozen_eval_episodes, gamma, seed, self.frozen_eval_deterministic)
            for i, agent in enumerate(self.agents):
                value = returns[i].mean(axis=0)
                self.population.add(agent, value)
                self.archive.add(agent, value)
                if add_to_prediction:
                    self.predictor.add(self.predictor_weight(agent), evaluations_before_train[i], value)
                evaluations_before_train[i] = value
            self.snapshot_archive_stats(stats)

        def predictor_weight(self, agent: MOPPO) -> np.ndarray:
            """The weight the prediction model records for ``agent``'s last training: MOPPO's scalarization weight."""
            return agent.weights.detach().cpu().numpy()

    return FrozenPGMORL


def _learner_class():
    from emos_plugin.learner import LearnerConfig, LearnerNet, build_learner, configure_env
    from emos_plugin.normalization import NormalizerState

    base = _frozen_class()

    class LearnerPGMORL(base):
        """PGMORL-frozen whose members are :class:`~emos_plugin.learner.ConfiguredMOPPO` of one ``learner``.

        PGMORL's ``__init__`` runs with the learner's MOPPO arguments (``legacy_args``) at the training
        discount and builds its env, performance buffer, predictor and stock members; the members are then
        replaced (as EMOS replaces them): on PGMORL's own MOPPONets when the learner's networks are
        MOPPONet's (the same random draws; initial log-std set), else on fresh
        :class:`~emos_plugin.learner.LearnerNet`. They share PGMORL's env, whose normalization and clipping
        :func:`~emos_plugin.learner.configure_env` sets. Schedule, selection, prediction model, archive and
        copies are PGMORL's; a copy (``ConfiguredMOPPO.__deepcopy__``) keeps the member's seed, where a stock
        MOPPO copy falls back to MOPPO's default seed 42 for its env resets and minibatch order. Its own
        evaluation discounts with the run's ``gamma``, clips observations at the learner's ``obs_clip``, and
        the prediction model records each member's nominal weight (under ``scalarization="raw"`` MOPPO's
        weight is its per-iteration conversion, :func:`~emos_plugin.learner.effective_weight`).
        """

        def __init__(self, env_id: str, origin: np.ndarray, learner: LearnerConfig, gamma: float, **kwargs):
            train_gamma = learner.training_gamma(gamma)
            super().__init__(env_id, origin, gamma=train_gamma, **learner.legacy_args(), **kwargs)
            self.learner, self.eval_gamma, self.train_gamma = learner, float(gamma), train_gamma
            configure_env(self.env, learner)
            nets = self.learner_networks()
            self.networks = nets
            self.agents = [build_learner(i, nets[i], a.np_weights, self.env, learner, train_gamma, self.log,
                                         self.device, self.seed, self.np_random) for i, a in enumerate(self.agents)]

        def learner_networks(self) -> list[MOPPONet]:
            """One actor-critic per member: PGMORL's MOPPONets (default networks) or LearnerNets."""
            lrn = self.learner
            if not lrn.default_network():
                shape = (self.observation_shape, self.action_space.shape, self.reward_dim)
                return [LearnerNet(*shape, lrn).to(self.device) for _ in range(self.pop_size)]
            import torch

            with torch.no_grad():
                for net in self.networks:
                    net.actor_logstd.fill_(float(lrn.log_std_init))
            return list(self.networks)

        def member_obs_stats(self) -> ObservationStats:
            """The training env's frozen observation normalization with the learner's observation clip."""
            return self.learner.obs_stats(NormalizerState.capture(self.env))

        def predictor_weight(self, agent: MOPPO) -> np.ndarray:
            """The member's nominal weight (``np_weights``; MOPPO's own weight under "normalized")."""
            return np.asarray(agent.np_weights, dtype=np.float32).copy()

    return LearnerPGMORL


@register("pgmorl", "PGMORL")
class PGMORLAdapter(Adapter):
    """morl-baselines' PGMORL; the benchmark evaluates it with frozen training statistics and also
    reports its own archive's evaluations (``raw-obs``: as morl-baselines logs them)."""

    protocols = ("frozen-obs", "raw-obs")

    def __init__(self, spec, env, seed: int):
        super().__init__(spec, env, seed)
        params = dict(spec.params)
        origin = self.origin(params.pop("origin", None))
        params = self.agent_params(params)  # bad values refused here, before any env exists
        cls = self.agent_class()
        with contextlib.redirect_stdout(io.StringIO()), counted_moppo_envs(self.train_count):
            self.agent = cls(env.env_id, origin, seed=seed, gamma=env.gamma, log=False, **params)

    def agent_params(self, params: dict) -> dict:
        """PGMORL's constructor arguments of the section (``origin`` taken); a ``learner`` is refused here."""
        if "learner" in params:
            raise ValueError(f"{self.spec.key}: PGMORL as morl-baselines launches it takes no learner; "
                             "pgmorl-frozen does (a `learner` table of emos_plugin.learner.LearnerConfig fields)")
        return params

    def agent_class(self) -> type:
        """The PGMORL class to build."""
        return _hooked_class()

    def origin(self, explicit) -> np.ndarray:
        """PGMORL's ``origin``: an explicit ``origin`` parameter, else ``bench.origin``: "ref_point"
        (morl-baselines' launcher) or "zeros" (PGMORL's example default of 0 for the benchmark's first tables)."""
        if explicit is not None:
            return np.array(explicit, dtype=np.float64)
        mode = self.spec.bench.get("origin", "ref_point")
        if mode == "ref_point":
            return np.array(self.env.ref_point, dtype=np.float64)
        if mode == "zeros":
            return np.zeros(self.env.reward_dim)
        raise ValueError(f"pgmorl bench.origin must be 'ref_point' or 'zeros'; got {mode!r}")

    def total_steps(self, steps: int | None, minutes: float | None) -> int:
        """One population iteration more than the budget: PGMORL rounds its iteration count down."""
        a = self.agent
        return super().total_steps(steps, minutes) + a.pop_size * a.num_envs * a.steps_per_iteration

    def global_step(self) -> int:
        """PGMORL's global step (vector-env steps, autoreset calls included)."""
        return int(self.agent.global_step)

    def train(self, total: int, hook: Hook) -> None:
        """PGMORL.train (prints suppressed) until the hook raises :class:`BudgetReached`."""
        from emos_plugin import evaluation

        def check() -> None:
            if hook(int(self.agent.global_step)):
                raise BudgetReached
        self.agent.budget_hook = check
        eval_env = self.make_eval_env()
        try:
            with contextlib.redirect_stdout(io.StringIO()), counted_makes(evaluation, self.eval_count):
                self.agent.train(total, eval_env, ref_point=np.array(self.env.ref_point),
                                 num_eval_weights_for_eval=self.env.num_eum_weights)
        except BudgetReached:
            pass
        finally:
            eval_env.close()

    def candidates(self, final: bool = True) -> dict:
        """Archive copies (each with its own snapshot of statistics) + current agents; PGMORL's own evaluations."""
        a = self.agent
        archived = list(a.archive.individuals)
        nets = [p.networks for p in archived] + [m.networks for m in a.agents]
        current = a.member_obs_stats()
        stats = [getattr(p, "bench_obs_stats", None) or current for p in archived] + [current] * len(a.agents)
        out = {"frozen-obs": (network_policies(nets, stats), len(nets))}
        if "raw-obs" in self.protocols:
            out["raw-obs"] = np.array(a.archive.evaluations, dtype=np.float64).reshape(-1, self.env.reward_dim)
        return out

    def current_policies(self, protocol: str) -> int | None:
        """The current agents (the last ``pop_size`` frozen-obs candidates); none among the raw-obs points."""
        return len(self.agent.agents) if protocol == "frozen-obs" else None


@register("pgmorl-frozen", "PGMORL-frozen")
class FrozenPGMORLAdapter(PGMORLAdapter):
    """PGMORL whose own evaluation uses frozen training statistics (see :func:`_frozen_class`).

    With a ``learner`` table in its section its members are :class:`~emos_plugin.learner.ConfiguredMOPPO` of
    the learner that :func:`benchmarks.adapters.pgmorl_learner.resolve_learner` resolves: the env's
    ``LEARNER_PRESETS`` entry, then the table, then PGMORL's own learner arguments of the section
    (``num_envs``, ``steps_per_iteration``, ``num_minibatches``, ...), which win, as EMOS's do for EMOS; a
    field the table and such an argument set to different values is refused (``ValueError``), as are unknown
    fields and bad values, before any env is built (:func:`_learner_class`). Its warm-up and generation counts
    follow :mod:`benchmarks.schedule`'s rule (stated for 8,192-step iterations when the section sets neither
    ``num_envs`` nor ``steps_per_iteration``, rescaled to the learner's). Without one, PGMORL's stock MOPPO
    members with its arguments, as before.
    """

    protocols = ("frozen-obs",)
    learner = None  # the resolved LearnerConfig, or None (stock MOPPO members)

    def agent_params(self, params: dict) -> dict:
        """PGMORL's other arguments; with a ``learner`` table, the resolved learner as ``learner`` and the warm-up
        and generation counts for its iteration size (:func:`benchmarks.schedule.schedule_counts`)."""
        from benchmarks.adapters.pgmorl_learner import resolve_learner
        from benchmarks.schedule import schedule_counts

        rest, self.learner = resolve_learner(self.env.env_id, params, self.spec.key)
        if self.learner is None:
            return rest
        return {**rest, **schedule_counts(params, self.env.env_id), "learner": self.learner}

    def agent_class(self) -> type:
        """:class:`FrozenPGMORL` (or, with a learner, :class:`LearnerPGMORL`) with the episodes / determinism of
        ``bench``."""
        cls = _frozen_class() if self.learner is None else _learner_class()
        cls.frozen_eval_episodes = int(self.spec.bench.get("eval_episodes", 5))
        cls.frozen_eval_deterministic = bool(self.spec.bench.get("deterministic_eval", True))
        return cls

    def summary(self) -> dict:
        """With a learner, the resolved learner (the report refuses to merge different ones under one label)."""
        return {} if self.learner is None else {"config": {"learner": self.learner.to_dict()}}
