"""A trained EMOS population as one adaptive agent: per-step policy selection (thesis 1.2, 4.1).

:class:`PopulationPolicy` picks, at every time step, the member of a population that best
fits the current goal and acts with it. Strategies:

- ``"preference"``: the member maximising w . e (e: its evaluated discounted vector return), for a
  weight vector w that is fixed or a function of the time step (:func:`piecewise_schedule`);
- ``"regret"``: the member with the lowest regret R(e, r) = ||e - r|| towards a target point r
  (thesis 4.2's regret; the target defaults to the population's ideal point);
- ``"uncertainty"``: the member with the highest thesis score S = -(1 - alpha) R(e, r) - alpha U(e),
  U(e) = Var(e) the variance across objectives (thesis 4.2), i.e. low regret and balanced returns;
- ``"critic"``: the member maximising w . V_i(s), V_i its multi-objective critic at the current
  observation, rescaled to raw reward units (state-dependent, GPI-style; beyond the thesis);
- any callable ``(obs, t, population) -> member index``.

Each member sees the observation normalized with its own frozen training statistics and acts
with its mean action (clipped to the action space, as in training). ``min_dwell`` keeps a member
in charge for at least that many steps. ``PopulationPolicy.acting`` records the acting member of
every step of the current episode.

It implements morl-baselines' ``MOPolicy.eval(obs, w)``, so ``eval_mo`` and ``policy_evaluation_mo``
accept it; wrap the environment with :meth:`PopulationPolicy.wrap_env` so that the time step (for
schedules and the trace) restarts with every ``reset``.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Optional, Sequence, Union

import gymnasium as gym
import numpy as np
import torch as th
from morl_baselines.common.morl_algorithm import MOPolicy

from emos_plugin import selection as sel
from emos_plugin.evaluation import act
from emos_plugin.normalization import NormalizerState, ObservationStats
from emos_plugin.rollout import Rollout, plot_rollout, rollout  # noqa: F401 (re-exported)

if TYPE_CHECKING:  # pragma: no cover
    from emos_plugin.emos import EMOS

logger = logging.getLogger(__name__)

STRATEGIES = ("preference", "regret", "uncertainty", "critic")
MEMBER_SETS = ("archive", "population")
WeightSpec = Union[Sequence[float], np.ndarray, Callable[[int], Sequence[float]]]
Chooser = Callable[[np.ndarray, int, "Population"], int]


# --------------------------------------------------------------------------- pure strategy functions
def preference_choice(evaluations: np.ndarray, weights: np.ndarray) -> int:
    """Index of the member maximising w . e (ties: lowest index); evaluations (P, m), weights (m,)."""
    return int(np.argmax(np.asarray(evaluations, dtype=np.float64) @ np.asarray(weights, dtype=np.float64)))


def regret_choice(evaluations: np.ndarray, target: np.ndarray) -> int:
    """Index of the member with the lowest regret ||e - target|| (thesis 4.2, regret towards a target)."""
    return int(np.argmin(sel.regret(evaluations, target)))


def uncertainty_choice(evaluations: np.ndarray, target: np.ndarray, alpha: float = 0.5) -> int:
    """Index of the member with the highest thesis score S = -(1 - alpha) R(e, target) - alpha Var(e) (4.2).

    ``alpha`` in [0, 1] weights uncertainty (variance across objectives) against regret; alpha = 1
    picks the most balanced member, alpha = 0 the lowest regret.
    """
    return int(np.argmax(sel.weighted_scores(evaluations, target, alpha)))


def critic_choice(values: np.ndarray, weights: np.ndarray) -> int:
    """Index of the member maximising w . V_i(s); values (P, m) are the members' critic values at s."""
    return preference_choice(values, weights)


def check_weights(weights: Any, reward_dim: int) -> np.ndarray:
    """A weight vector as a float array of length ``reward_dim``, entries >= 0 summing to 1 (tolerance 1e-6)."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (reward_dim,):
        raise ValueError(f"weights must have length {reward_dim} (the reward dimension); got {np.asarray(weights).tolist()}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"weights must be finite and >= 0; got {w.tolist()}")
    if abs(w.sum() - 1.0) > 1e-6:
        raise ValueError(f"weights must sum to 1; got {w.tolist()} (sum {w.sum():.6g})")
    return w


def piecewise_schedule(breakpoints: Sequence[tuple[int, Sequence[float]]]) -> Callable[[int], np.ndarray]:
    """Schedule w(t): the weights of the last breakpoint (start step, weights) with start <= t.

    Steps t count from 0 at the episode start; the first breakpoint must start at 0, e.g.
    ``[(0, (1, 0)), (500, (0, 1))]`` moves from the first objective to the second at step 500.
    """
    points = sorted(((int(t), np.asarray(w, dtype=np.float64)) for t, w in breakpoints), key=lambda p: p[0])
    if not points or points[0][0] != 0:
        raise ValueError("a schedule needs a breakpoint at step 0")
    starts = np.array([t for t, _ in points])
    if len(set(starts.tolist())) != len(starts):
        raise ValueError(f"schedule breakpoints must have distinct steps; got {starts.tolist()}")

    def schedule(t: int) -> np.ndarray:
        return points[int(np.searchsorted(starts, t, side="right")) - 1][1]

    schedule.breakpoints = [(t, w.tolist()) for t, w in points]  # type: ignore[attr-defined]
    return schedule


def parse_schedule(text: str) -> Callable[[int], np.ndarray]:
    """Parse ``"0:0.9,0.1;500:0.1,0.9"`` (step:weights, separated by ';') into :func:`piecewise_schedule`."""
    breakpoints = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        step, sep, weights = part.partition(":")
        if not sep:
            raise ValueError(f"schedule entry {part!r} must look like STEP:W1,W2 (e.g. '0:1,0;500:0,1')")
        try:
            breakpoints.append((int(step), [float(x) for x in weights.split(",")]))
        except ValueError:
            raise ValueError(f"schedule entry {part!r} must look like STEP:W1,W2 (e.g. '0:1,0;500:0,1')") from None
        if len(breakpoints) > 1 and breakpoints[-1][0] <= breakpoints[-2][0]:
            raise ValueError(f"schedule steps must increase from entry to entry; entry {part!r} starts at step "
                             f"{breakpoints[-1][0]}, not after step {breakpoints[-2][0]} (e.g. '0:1,0;500:0,1')")
    return piecewise_schedule(breakpoints)


# --------------------------------------------------------------------------- population
@dataclass
class Member:
    """One policy of a population: its network, the statistics it was trained/evaluated with, its evaluation."""

    network: th.nn.Module
    obs_stats: ObservationStats
    evaluation: np.ndarray
    weights: np.ndarray
    label: str
    reward_scale: Optional[np.ndarray] = None  # (m,) this member's normalized-to-raw reward factors (else the population's)

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """The raw observation(s) normalized as in this member's training."""
        return self.obs_stats.transform(np.asarray(obs, dtype=np.float64))


@dataclass
class Population:
    """The members a :class:`PopulationPolicy` selects from, with what selection needs.

    Attributes:
        members: the policies.
        env_id: MO-Gymnasium environment id they were trained on.
        gamma: discount factor of the evaluations (in (0, 1]).
        reward_scale: (m,) factors from MOPPO's normalized rewards to raw rewards (for critic values).
        action_low, action_high: bounds the actions are clipped to.
    """

    members: list[Member]
    env_id: str
    gamma: float
    reward_scale: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    source: str = ""
    _evaluations: Optional[np.ndarray] = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not self.members:
            raise ValueError("the population has no members (was the EMOS trained / its archive filled?)")

    def __len__(self) -> int:
        return len(self.members)

    @property
    def reward_dim(self) -> int:
        """Number of objectives m."""
        return int(self.members[0].evaluation.shape[0])

    @property
    def evaluations(self) -> np.ndarray:
        """(P, m) evaluated discounted vector returns of the members."""
        if self._evaluations is None:
            self._evaluations = np.stack([np.asarray(m.evaluation, dtype=np.float64) for m in self.members])
        return self._evaluations

    def values(self, obs: np.ndarray) -> np.ndarray:
        """(P, m) critic values V_i(s) of every member at one raw observation, in raw reward units."""
        out = []
        with th.no_grad():
            for m in self.members:
                device = next(m.network.parameters(), th.empty(0)).device
                x = th.as_tensor(m.observe(obs)[None], dtype=th.float32, device=device)
                scale = self.reward_scale if m.reward_scale is None else m.reward_scale
                out.append(m.network.get_value(x)[0].cpu().numpy().astype(np.float64) * scale)
        return np.stack(out)

    def action(self, index: int, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action of member ``index`` for one raw observation (mean action if deterministic), clipped."""
        member = self.members[index]
        a = act(member.network, member.observe(obs)[None], deterministic)[0]
        return np.clip(a, self.action_low, self.action_high).astype(np.float32)

    def reevaluate(self, episodes: int = 5, seed: int = 0) -> "Population":
        """A copy whose member evaluations are measured anew: mean discounted raw return over ``episodes``
        episodes (episode e from ``reset(seed=seed + e)``), each member with its own observation statistics."""
        from emos_plugin.evaluation import evaluate_networks

        members = []
        for m in self.members:
            returns = evaluate_networks([m.network], self.env_id, m.obs_stats, episodes, self.gamma, seed)[0]
            members.append(Member(m.network, m.obs_stats, returns.mean(axis=0), m.weights, m.label, m.reward_scale))
        return Population(members, self.env_id, self.gamma, self.reward_scale, self.action_low, self.action_high,
                          source=f"{self.source} (re-evaluated, {episodes} episodes)")

    # ---------------------------------------------------------------- builders
    @classmethod
    def from_emos(cls, agent: "EMOS", members: str = "archive") -> "Population":
        """Members of a trained EMOS: its Pareto ``archive`` (default) or its current ``population``."""
        _check_member_set(members)
        scale = NormalizerState.capture(agent.env).reward_scale()
        if members == "population":
            ms = [Member(m.network, m.obs_stats(), np.asarray(m.evaluation, dtype=np.float64),
                         np.asarray(m.weight, dtype=np.float64), f"member {i}", m.normalizer.reward_scale())
                  for i, m in enumerate(agent.members)]
        else:
            ms = [Member(p.network, p.obs_stats, np.asarray(e, dtype=np.float64), np.asarray(p.weights, dtype=np.float64),
                         f"archive {k} (member {p.member}, step {p.global_step})", _optional_array(p.reward_scale))
                  for k, (p, e) in enumerate(zip(agent.archive.individuals, agent.archive.evaluations))]
        space = agent.action_space
        return cls(ms, agent.env_id, float(agent.gamma), scale, np.asarray(space.low), np.asarray(space.high),
                   source=f"EMOS on {agent.env_id}, step {agent.global_step}")

    @classmethod
    def from_checkpoint(cls, path: Union[str, os.PathLike, dict], members: str = "archive") -> "Population":
        """Members of a checkpoint (file, folder with latest.pt, or a dict from ``read_checkpoint``), without building EMOS.

        Evaluations are the ones stored: the last evaluation of the run (during the warm-up, the one at
        step 0); :meth:`reevaluate` measures them anew. The networks are rebuilt as MOPPO's
        (:class:`~emos_plugin.learner.LearnerNet`), so a checkpoint whose members a subclass's own
        ``make_learner`` built is refused (:class:`~emos_plugin.persistence.CheckpointError`, a ``ValueError``)
        before any network is built: load it with that class and take :meth:`from_emos`.
        """
        from emos_plugin import persistence as P

        _check_member_set(members)
        ckpt = path if isinstance(path, dict) else P.read_checkpoint(path)
        _check_default_learner(ckpt)
        if members == "population":
            norms = P.member_normalizer_states(ckpt)  # what EMOS.member_normalizer gave each member
            evals = P._np(ckpt["evaluations"])
            ms = [Member(net, norms[i].obs_stats(), evals[i], P._np(m["weights"]).astype(np.float64), f"member {i}",
                         norms[i].reward_scale())
                  for i, (net, m) in enumerate(zip(P.member_networks(ckpt), ckpt["members"]))]
        else:
            ms = [Member(e["network"], e["obs_stats"], e["evaluation"], P._np(e["weights"]).astype(np.float64),
                         f"archive {k} (member {e.get('member')}, step {e.get('global_step')})",
                         _optional_array(e.get("reward_scale")))
                  for k, e in enumerate(P.archive_entries(ckpt))]
        sp = ckpt["spaces"]
        return cls(ms, ckpt["init_args"]["env_id"], float(ckpt["init_args"]["gamma"]), P.reward_scale(ckpt["env_statistics"]),
                   P._np(sp["action_low"]), P._np(sp["action_high"]),
                   source=f"{'checkpoint' if isinstance(path, dict) else path}, step {ckpt['progress']['global_step']}")


def _check_default_learner(ckpt: dict) -> None:
    """Refuse a checkpoint whose members another ``make_learner`` than EMOS's built: only MOPPO's networks are rebuilt."""
    from emos_plugin import persistence as P

    stored = P.recorded_learner(ckpt)
    if stored != P.DEFAULT_LEARNER:
        name = stored.rpartition(":")[2] or stored
        raise P.CheckpointError(
            f"the checkpoint's members were built by {stored}.make_learner; Population.from_checkpoint rebuilds only "
            f"MOPPO's networks ({P.DEFAULT_LEARNER}.make_learner); not loaded: load it with the class that wrote it "
            f"and take Population.from_emos({name}.load(path))")


def _optional_array(x) -> Optional[np.ndarray]:
    return None if x is None else np.asarray(x.numpy() if hasattr(x, "numpy") else x, dtype=np.float64)


def _check_member_set(members: str) -> None:
    if members not in MEMBER_SETS:
        raise ValueError(f"members must be one of {list(MEMBER_SETS)}; got {members!r}")


# --------------------------------------------------------------------------- the policy
class PopulationPolicy(MOPolicy):
    """A population acting as one agent: at every step the member chosen by ``strategy`` acts.

    Args:
        source: a trained :class:`~emos_plugin.emos.EMOS`, a :class:`Population`, or the path of a checkpoint.
        strategy: "preference", "regret", "uncertainty", "critic", or a callable ``(obs, t, population) -> index``.
        weights: preference weights (length m, >= 0, sum 1) or a function ``t -> weights`` of the step t
            (0 at the episode start); None uses the ``w`` passed to :meth:`eval` (as ``eval_mo`` does).
            Needed by "preference" and "critic".
        target: target point r (length m) of "regret" and "uncertainty"; default: the ideal point
            (component-wise maximum) of the members' evaluations.
        alpha: weight of uncertainty against regret for "uncertainty", in [0, 1].
        min_dwell: minimum number of consecutive steps a member acts before another may take over (>= 1).
        members: "archive" (the Pareto archive, default) or "population" (the current members); for EMOS
            or checkpoint sources.
        deterministic: act with the mean action (True) or sample from the Gaussian policy.
        id: morl-baselines policy id (for its wandb keys).
    """

    def __init__(
        self,
        source: Union["EMOS", Population, str, os.PathLike],
        strategy: Union[str, Chooser] = "preference",
        *,
        weights: Optional[WeightSpec] = None,
        target: Optional[Sequence[float]] = None,
        alpha: float = 0.5,
        min_dwell: int = 1,
        members: str = "archive",
        deterministic: bool = True,
        id: Optional[int] = None,
    ):
        super().__init__(id=id, device="cpu")
        self.population = _as_population(source, members)
        m = self.population.reward_dim
        if not callable(strategy) and strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}; choose one of {list(STRATEGIES)} or pass a callable "
                             f"(obs, t, population) -> member index")
        if isinstance(min_dwell, bool) or int(min_dwell) != min_dwell or min_dwell < 1:
            raise ValueError(f"min_dwell must be an integer >= 1; got {min_dwell!r}")
        if not 0.0 <= float(alpha) <= 1.0:
            raise ValueError(f"alpha must lie in [0, 1]; got {alpha!r}")
        self.strategy = strategy
        self.schedule: Optional[Callable[[int], Any]] = weights if callable(weights) else None
        self.fixed_weights = None if weights is None or callable(weights) else check_weights(weights, m)
        if self.schedule is not None:  # a piecewise schedule is checked whole, before the first step
            for _, w in getattr(self.schedule, "breakpoints", [(0, self.schedule(0))]):
                check_weights(w, m)
        if target is None:
            self.target = sel.ideal_point(self.population.evaluations)
        else:
            self.target = np.asarray(target, dtype=np.float64)
            if self.target.shape != (m,):
                raise ValueError(f"target must have length {m} (the reward dimension); got {list(target)}")
        self.alpha = float(alpha)
        self.min_dwell = int(min_dwell)
        self.deterministic = bool(deterministic)
        self.gamma = self.population.gamma  # eval_mo discounts with agent.gamma
        self.episodes: list[list[int]] = []
        self.reset()

    # ---------------------------------------------------------------- episode bookkeeping
    def reset(self) -> None:
        """Start a new episode: t = 0, no acting member; the finished episode's trace moves to ``episodes``."""
        if getattr(self, "acting", None):
            self.episodes.append(self.acting)
        self.t = 0
        self.acting: list[int] = []
        self.weight_trace: list[np.ndarray] = []
        self.current: Optional[int] = None
        self._dwell = 0

    def wrap_env(self, env: gym.Env) -> gym.Env:
        """``env`` wrapped so that every ``reset`` also resets this policy (for ``eval_mo``)."""
        return _ResetsPolicy(env, self)

    @property
    def switches(self) -> int:
        """Number of member switches in the current episode."""
        return int(np.count_nonzero(np.diff(self.acting))) if len(self.acting) > 1 else 0

    # ---------------------------------------------------------------- selection
    def weights_at(self, t: int, w: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
        """Preference weights at step t: the schedule's, the fixed ones, or ``w`` (validated)."""
        m = self.population.reward_dim
        if self.schedule is not None:
            return check_weights(self.schedule(t), m)
        if self.fixed_weights is not None:
            return self.fixed_weights
        return None if w is None else check_weights(w, m)

    def choose(self, obs: np.ndarray, t: int, w: Optional[np.ndarray] = None) -> int:
        """The member the strategy prefers at observation ``obs`` and step ``t`` (ignoring the dwell time)."""
        pop, strategy = self.population, self.strategy
        if callable(strategy):
            index = strategy(obs, t, pop)
            if isinstance(index, bool) or int(index) != index or not 0 <= int(index) < len(pop):
                raise ValueError(f"the strategy callable returned {index!r}; expected a member index in [0, {len(pop)})")
            return int(index)
        if strategy == "regret":
            return regret_choice(pop.evaluations, self.target)
        if strategy == "uncertainty":
            return uncertainty_choice(pop.evaluations, self.target, self.alpha)
        weights = self.weights_at(t, w)
        if weights is None:
            raise ValueError(f"strategy {strategy!r} needs weights: pass weights=... or call eval(obs, w) with a weight vector")
        if strategy == "preference":
            return preference_choice(pop.evaluations, weights)
        return critic_choice(pop.values(obs), weights)

    def eval(self, obs: np.ndarray, w: Optional[np.ndarray] = None) -> np.ndarray:
        """Action for one raw observation: choose the member (respecting ``min_dwell``), act with it, record it."""
        choice = self.choose(obs, self.t, w)
        if self.current is None or (choice != self.current and self._dwell >= self.min_dwell):
            if self.current is not None:
                logger.debug("step %d: member %d -> %d", self.t, self.current, choice)
            self.current, self._dwell = choice, 0
        self._dwell += 1
        weights = self.weights_at(self.t, w)
        self.weight_trace.append(None if weights is None else np.array(weights))
        self.acting.append(self.current)
        self.t += 1
        return self.population.action(self.current, obs, self.deterministic)

    def update(self) -> None:
        """Nothing to learn: the population is fixed (MOPolicy interface)."""


def _as_population(source: Any, members: str) -> Population:
    if isinstance(source, Population):
        return source
    if isinstance(source, (str, os.PathLike)):
        return Population.from_checkpoint(source, members)
    from emos_plugin.emos import EMOS

    if isinstance(source, EMOS):
        return Population.from_emos(source, members)
    raise TypeError(f"source must be an EMOS, a Population or a checkpoint path; got {type(source).__name__}")


class _ResetsPolicy(gym.Wrapper):
    """Resets a :class:`PopulationPolicy` whenever the environment is reset."""

    def __init__(self, env: gym.Env, policy: PopulationPolicy):
        super().__init__(env)
        self._policy = policy

    def reset(self, **kwargs):
        self._policy.reset()
        return self.env.reset(**kwargs)
