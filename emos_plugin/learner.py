"""The base learner in one place: MOPPO's hyperparameters (:class:`LearnerConfig`), its network and its learner.

:class:`LearnerConfig` holds every MOPPO hyperparameter EMOS, the control, the workers, checkpoints
and inference use, plus what morl-baselines' MOPPO hard-codes (network widths, activation, initial
log-std, orthogonal init, observation and reward normalization and clipping). Its defaults are
morl-baselines' MOPPO values as PGMORL builds it; an env's :data:`LEARNER_PRESETS` entry (tuned values)
replaces them field by field, so a default run is morl-baselines' learner only on an env without one.
:class:`LearnerNet` (a ``MOPPONet``) and :class:`ConfiguredMOPPO` (a ``MOPPO``) build from it and
override only what is configured; MOPPO's rollout and update are morl-baselines' own.

Scalarization (``scalarization``): morl-baselines' MOPPO scalarizes ``advantages @ weights`` on
advantages of rewards that ``MONormalizeReward`` divided, per objective, by the running std sigma_j
of that objective's discounted return, so a weight w acts in raw units as w / sigma. With
``scalarization="raw"`` the weight MOPPO uses for each iteration's update is w * sigma renormalized
(:func:`effective_weight`), sigma read from the member's reward normalizer when the advantages are
computed: w then weighs raw returns, the units of the front, the hypervolume and the selection.
The member's nominal weight (``np_weights``) is what the archive, selection and checkpoints see.

This module imports neither EMOS nor persistence.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping, Optional, Sequence, Union

import gymnasium as gym
import numpy as np
import torch as th
from morl_baselines.common.networks import mlp
from morl_baselines.single_policy.ser import mo_ppo
from morl_baselines.single_policy.ser.mo_ppo import MOPPO, MOPPONet
from torch import nn

from emos_plugin.config import DEFAULT_ENV_STACK, check_moppo_batch, preset_learner
from emos_plugin.normalization import NormalizerState, ObservationStats

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
SCALARIZATIONS = ("normalized", "raw")
# EMOS's (PGMORL-style) constructor arguments that are learner settings; net_arch sets both widths.
LEGACY_ARGS = ("num_envs", "steps_per_iteration", "net_arch", "num_minibatches", "update_epochs", "learning_rate",
               "anneal_lr", "clip_coef", "ent_coef", "vf_coef", "clip_vloss", "max_grad_norm", "norm_adv",
               "target_kl", "gae", "gae_lambda")

# Per-env learner defaults that ``EMOS(env_id)`` applies when the user passes no learner value for a
# field (``learner_for``), under every preset that names no learner of its own (``config.PRESET_LEARNERS``).
# Values come only from committed sweeps of the control (``python -m benchmarks tune`` with
# benchmarks/configs/tune_space_learner.toml, tuning seed 100; docs/tuning.md, "The learner sweep"): the best
# of the second stage's 4-member controls at 1M env steps, evaluations charged. An env without an entry
# trains with morl-baselines' MOPPO values (LearnerConfig's defaults).
LEARNER_PRESETS: dict[str, dict[str, Any]] = {
    # study moppo-indep-mo-halfcheetah-v4-steps1000000-m1 in benchmarks/tuning/learner-halfcheetah.db,
    # trial 3 (first-stage trial 56): hypervolume 47,494 against 16,514 with morl-baselines' MOPPO
    "mo-halfcheetah-v4": {
        "scalarization": "raw", "actor_hidden": [256, 256], "critic_hidden": [256, 256], "activation": "tanh",
        "log_std_init": -1.072612278777568, "ortho_init": True, "steps_per_iteration": 512, "num_minibatches": 32,
        "update_epochs": 5, "learning_rate": 0.0005906950499786371, "anneal_lr": False, "gamma": 0.99,
        "gae_lambda": 0.911610983340103, "clip_coef": 0.2, "ent_coef": 0.001699028160188682,
        "vf_coef": 0.9432890394095487, "max_grad_norm": 0.8115340255776136,
    },
    # study moppo-indep-mo-hopper-2d-v4-steps1000000-m1 in benchmarks/tuning/learner-hopper.db,
    # trial 0 (first-stage trial 52): hypervolume 106,922 against 99,488 with morl-baselines' MOPPO
    "mo-hopper-2d-v4": {
        "scalarization": "raw", "actor_hidden": [64, 64], "critic_hidden": [256, 256], "activation": "relu",
        "log_std_init": -0.16537563777064265, "ortho_init": True, "steps_per_iteration": 1024, "num_minibatches": 64,
        "update_epochs": 16, "learning_rate": 0.0002006458965288516, "anneal_lr": False, "gamma": 0.995,
        "gae_lambda": 0.953073679648104, "clip_coef": 0.1, "ent_coef": 4.150150285985558e-06,
        "vf_coef": 0.8662149703081555, "max_grad_norm": 0.7340071400907566,
    },
}


def _bad(name: str, allowed: str, value: Any) -> ValueError:
    return ValueError(f"{name} must be {allowed}; got {value!r}")


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _check_int(name: str, value: Any, low: int, high: Optional[int] = None) -> None:
    if not _is_number(value) or int(value) != value or value < low or (high is not None and value > high):
        raise _bad(name, f"an integer in [{low}, {high}]" if high is not None else f"an integer >= {low}", value)


def _check_real(name: str, value: Any, low: float, high: float, *, low_open: bool = False, high_open: bool = False,
                optional: bool = False) -> None:
    if optional and value is None:
        return
    ok = _is_number(value) and math.isfinite(value) and (value > low if low_open else value >= low) and \
        (value < high if high_open else value <= high)
    if not ok:
        text = f"a number in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
        raise _bad(name, text + (" or None" if optional else ""), value)


@dataclass(frozen=True)
class LearnerConfig:
    """MOPPO's hyperparameters (defaults: morl-baselines' MOPPO as PGMORL builds it).

    Attributes:
        actor_hidden: hidden layer widths of the actor's mean network (each >= 1; depth = length).
        critic_hidden: hidden layer widths of the multi-objective critic.
        activation: hidden activation, "tanh" (MOPPO's) or "relu".
        log_std_init: initial log standard deviation of the Gaussian policy, in [-20, 2] (0: std 1).
        ortho_init: MOPPO's orthogonal init (gain sqrt(2) hidden, 1 critic output, 0.01 actor output)
            if True, else torch's default Linear init.
        num_envs: training sub-environments of a member's vector env (>= 1).
        steps_per_iteration: rollout length per sub-env and iteration (>= 1); an iteration collects
            num_envs x steps_per_iteration vector steps.
        num_minibatches: minibatches per epoch, in [1, num_envs x steps_per_iteration].
        update_epochs: passes over an iteration's batch (>= 1).
        learning_rate: Adam's step size, in (0, 1).
        anneal_lr: anneal the learning rate linearly over the run's estimated iterations
            (total_timesteps // batch); it never drops below ``anneal_floor`` x learning_rate (the
            budget counts real env steps, so more iterations than estimated may run).
        anneal_floor: lowest annealed learning rate as a fraction of learning_rate, in (0, 1].
        gamma: training discount of MOPPO and of the reward normalizer, in (0, 1]; None trains with
            the run's (evaluation) gamma. Evaluation always uses the run's gamma.
        gae: generalized advantage estimation (else Monte-Carlo returns).
        gae_lambda: GAE's lambda, in [0, 1].
        clip_coef: PPO's ratio (and value) clip, in (0, 1].
        ent_coef: entropy bonus coefficient, >= 0 (at most 1).
        vf_coef: value loss coefficient, in [0, 10].
        clip_vloss: clip the value loss as PPO does.
        max_grad_norm: gradient norm clip, > 0 (at most 1000).
        norm_adv: standardize the (scalarized) advantages per minibatch.
        target_kl: stop an iteration's epochs once the approximate KL exceeds it, > 0 (at most 1), or None.
        normalize_obs: running observation normalization (MOPPO's NormalizeObservation); off keeps the
            wrapper frozen at mean 0, variance 1.
        obs_clip: clip of normalized observations, > 0 (at most 1e6), or None (no clip); MOPPO: 10.
        normalize_reward: per-objective reward normalization by the running discounted-return std
            (MONormalizeReward); off keeps the wrapper frozen at variance 1 (raw rewards).
        reward_clip: clip of the (normalized) rewards, > 0 (at most 1e6), or None; MOPPO: 10.
        scalarization: "normalized" (MOPPO: weights act on normalized advantages) or "raw" (the
            weight is converted each iteration so that it weighs raw returns; see the module docstring).
    """

    actor_hidden: Sequence[int] = (64, 64)
    critic_hidden: Sequence[int] = (64, 64)
    activation: str = "tanh"
    log_std_init: float = 0.0
    ortho_init: bool = True
    num_envs: int = 4
    steps_per_iteration: int = 2048
    num_minibatches: int = 32
    update_epochs: int = 10
    learning_rate: float = 3e-4
    anneal_lr: bool = False
    anneal_floor: float = 0.01
    gamma: Optional[float] = None
    gae: bool = True
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    clip_vloss: bool = True
    max_grad_norm: float = 0.5
    norm_adv: bool = True
    target_kl: Optional[float] = None
    normalize_obs: bool = True
    obs_clip: Optional[float] = 10.0
    normalize_reward: bool = True
    reward_clip: Optional[float] = 10.0
    scalarization: str = "normalized"

    def __post_init__(self) -> None:
        for name in ("actor_hidden", "critic_hidden"):
            widths = getattr(self, name)
            if isinstance(widths, (str, bytes)) or not isinstance(widths, Sequence) or len(widths) == 0 or \
                    any(not _is_number(w) or int(w) != w or w < 1 for w in widths):
                raise _bad(name, "a non-empty list of integer widths >= 1", widths)
            object.__setattr__(self, name, tuple(int(w) for w in widths))
        if self.activation not in ACTIVATIONS:
            raise _bad("activation", f"one of {list(ACTIVATIONS)}", self.activation)
        if self.scalarization not in SCALARIZATIONS:
            raise _bad("scalarization", f"one of {list(SCALARIZATIONS)}", self.scalarization)
        for name in ("ortho_init", "anneal_lr", "gae", "clip_vloss", "norm_adv", "normalize_obs", "normalize_reward"):
            if not isinstance(getattr(self, name), bool):
                raise _bad(name, "True or False", getattr(self, name))
        _check_int("num_envs", self.num_envs, 1)
        _check_int("steps_per_iteration", self.steps_per_iteration, 1)
        _check_int("update_epochs", self.update_epochs, 1)
        _check_int("num_minibatches", self.num_minibatches, 1)
        check_moppo_batch(self.num_envs, self.steps_per_iteration, self.num_minibatches, self.norm_adv)
        _check_real("log_std_init", self.log_std_init, -20.0, 2.0)
        _check_real("learning_rate", self.learning_rate, 0.0, 1.0, low_open=True, high_open=True)
        _check_real("anneal_floor", self.anneal_floor, 0.0, 1.0, low_open=True)
        _check_real("gamma", self.gamma, 0.0, 1.0, low_open=True, optional=True)
        _check_real("gae_lambda", self.gae_lambda, 0.0, 1.0)
        _check_real("clip_coef", self.clip_coef, 0.0, 1.0, low_open=True)
        _check_real("ent_coef", self.ent_coef, 0.0, 1.0)
        _check_real("vf_coef", self.vf_coef, 0.0, 10.0)
        _check_real("max_grad_norm", self.max_grad_norm, 0.0, 1000.0, low_open=True)
        _check_real("target_kl", self.target_kl, 0.0, 1.0, low_open=True, optional=True)
        _check_real("obs_clip", self.obs_clip, 0.0, 1e6, low_open=True, optional=True)
        _check_real("reward_clip", self.reward_clip, 0.0, 1e6, low_open=True, optional=True)
        for name in ("num_envs", "steps_per_iteration", "update_epochs", "num_minibatches"):
            object.__setattr__(self, name, int(getattr(self, name)))

    # ------------------------------------------------------------------ conversion
    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "LearnerConfig":
        """Build from plain values (unknown keys are refused, naming them and the known fields)."""
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown learner field(s) {sorted(unknown)}; allowed: {sorted(known)}")
        return cls(**dict(values))

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for the widths) for checkpoints, wandb and configuration files."""
        out = asdict(self)
        out["actor_hidden"], out["critic_hidden"] = list(self.actor_hidden), list(self.critic_hidden)
        return out

    def replace(self, **changes: Any) -> "LearnerConfig":
        """A copy with ``changes`` applied (validated)."""
        return type(self).from_dict({**self.to_dict(), **changes})

    @property
    def batch_size(self) -> int:
        """Vector steps of one iteration: num_envs x steps_per_iteration."""
        return self.num_envs * self.steps_per_iteration

    def training_gamma(self, run_gamma: float) -> float:
        """The discount MOPPO and its reward normalizer train with: ``gamma``, or the run's."""
        return float(run_gamma if self.gamma is None else self.gamma)

    def moppo_kwargs(self) -> dict[str, Any]:
        """morl-baselines' MOPPO constructor keywords of this configuration (annealing is ConfiguredMOPPO's)."""
        return dict(steps_per_iteration=self.steps_per_iteration, num_minibatches=self.num_minibatches,
                    update_epochs=self.update_epochs, learning_rate=self.learning_rate, anneal_lr=False,
                    clip_coef=self.clip_coef, ent_coef=self.ent_coef, vf_coef=self.vf_coef,
                    clip_vloss=self.clip_vloss, max_grad_norm=self.max_grad_norm, norm_adv=self.norm_adv,
                    target_kl=self.target_kl, gae=self.gae, gae_lambda=self.gae_lambda)

    def legacy_args(self) -> dict[str, Any]:
        """PGMORL's constructor arguments of this configuration (``net_arch`` is the actor's widths)."""
        kw = self.moppo_kwargs()
        kw.update(num_envs=self.num_envs, net_arch=list(self.actor_hidden), anneal_lr=self.anneal_lr)
        return kw

    def obs_stats(self, state: NormalizerState) -> ObservationStats:
        """The frozen observation normalization of ``state`` with this configuration's clip (evaluation)."""
        s = state.obs_stats()
        return ObservationStats(s.mean, s.var, s.epsilon, math.inf if self.obs_clip is None else float(self.obs_clip))

    def default_network(self) -> bool:
        """Whether the networks are MOPPONet's own (widths, activation and init unchanged)."""
        d = LearnerConfig()
        return (self.actor_hidden, self.critic_hidden, self.activation, self.ortho_init) == \
            (d.actor_hidden, d.critic_hidden, d.activation, d.ortho_init)


MORL_BASELINES = "morl-baselines"  # the learner name of LearnerConfig's defaults (morl-baselines' MOPPO values)


def _named_values(name: str) -> dict[str, Any]:
    """The entry of learner name ``name`` over LearnerConfig's defaults ("morl-baselines": none; an env id of
    :data:`LEARNER_PRESETS`: its entry). ``ValueError`` on another name."""
    if name != MORL_BASELINES and name not in LEARNER_PRESETS:
        raise _bad("learner", f"{MORL_BASELINES!r} or an env of LEARNER_PRESETS ({sorted(LEARNER_PRESETS)})", name)
    return dict(LEARNER_PRESETS.get(name, {}))


def learner_for(env_id: str, learner: Union[LearnerConfig, Mapping[str, Any], str, None] = None, *,
                preset: Optional[str] = None, **explicit: Any) -> LearnerConfig:
    """The learner of a run: LearnerConfig's defaults, the base entry, then ``learner``, then ``explicit``
    (EMOS's PGMORL-style arguments that were given; None values are ignored).

    The base entry is the learner ``preset`` names (:data:`emos_plugin.config.PRESET_LEARNERS`: "thesis" trains
    with morl-baselines' MOPPO values, whatever the env) or, for a preset that names none (and ``preset`` None),
    the env's :data:`LEARNER_PRESETS` entry. A :class:`LearnerConfig` instance is complete: no entry applies
    under it. A dict overrides the base entry field by field. A name picks a learner whatever the env and the
    preset: ``"morl-baselines"`` (LearnerConfig's defaults, no entry) or an env id of :data:`LEARNER_PRESETS`
    (that env's entry). ``net_arch`` sets both the actor's and the critic's widths.
    """
    if isinstance(learner, LearnerConfig):
        values = learner.to_dict()
    elif learner is None or isinstance(learner, Mapping):
        named = preset_learner(preset)
        base = _named_values(named) if named is not None else LEARNER_PRESETS.get(env_id, {})
        values = {**LearnerConfig().to_dict(), **base, **dict(learner or {})}
    elif isinstance(learner, str):
        values = {**LearnerConfig().to_dict(), **_named_values(learner)}
    else:
        raise ValueError("learner must be a LearnerConfig, a dict of its fields, a learner name or None; got "
                         f"{type(learner).__name__}")
    given = {k: v for k, v in explicit.items() if v is not None}
    unknown = set(given) - set(LEGACY_ARGS)
    if unknown:
        raise ValueError(f"not learner arguments: {sorted(unknown)}")
    if "net_arch" in given:
        arch = given.pop("net_arch")
        values["actor_hidden"] = values["critic_hidden"] = list(arch)
    values.update(given)
    return LearnerConfig.from_dict(values)


def split_legacy(args: Mapping[str, Any]) -> tuple[dict[str, Any], LearnerConfig]:
    """(the other arguments, the learner) of stored constructor arguments: a ``learner`` dict, or (checkpoints
    written before LearnerConfig existed) the PGMORL-style learner arguments, which map onto it."""
    rest = {k: v for k, v in args.items() if k not in LEGACY_ARGS and k != "learner"}
    legacy = {k: args[k] for k in LEGACY_ARGS if k in args}
    base = LearnerConfig.from_dict(args["learner"]) if isinstance(args.get("learner"), Mapping) else LearnerConfig()
    return rest, learner_for("", base, **legacy)


# ---------------------------------------------------------------------------------------- scalarization
def effective_weight(weight: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """w * sigma / sum(w * sigma) (float32): the weight on normalized advantages that weighs raw advantages by w.

    MOPPO's advantages of normalized rewards are A_raw,j / sigma_j, so A_norm . (w * sigma) =
    A_raw . w: the scalarized advantage in raw units, up to the positive factor 1 / sum(w * sigma).
    """
    w, s = np.asarray(weight, dtype=np.float64), np.asarray(sigma, dtype=np.float64)
    if w.shape != s.shape:
        raise ValueError(f"weight and sigma must have the same shape; got {w.shape} and {s.shape}")
    if np.any(s <= 0) or not np.all(np.isfinite(s)):
        raise ValueError(f"sigma must be finite and > 0; got {s}")
    prod = w * s
    total = prod.sum()
    if total <= 0:
        raise ValueError(f"weight must have a positive entry; got {w}")
    return (prod / total).astype(np.float32)


def raw_from_scaled(weight: np.ndarray, span: np.ndarray) -> np.ndarray:
    """A weight on range-scaled returns (x - low) / span as a weight on raw returns: (w / span) renormalized.

    w . (x - low) / span = (w / span) . x - const, so both rank returns alike; used under
    ``scalarization="raw"`` for the front's gap weight (emos_plugin.weights works on the selection scale).
    """
    raw = np.asarray(weight, dtype=np.float64) / np.asarray(span, dtype=np.float64)
    return raw / raw.sum()


def annealed_lr(learning_rate: float, iteration: int, max_iterations: int, floor: float) -> float:
    """MOPPO's linear annealing lr * (1 - (iteration - 1) / max_iterations), never below floor * lr."""
    frac = 1.0 - (iteration - 1.0) / max(1, max_iterations)
    return float(learning_rate * max(frac, floor))


# ---------------------------------------------------------------------------------------- env, network, learner
def check_stack_learner(stack: str, learner: LearnerConfig) -> None:
    """Refuse a learner whose normalization or clipping the training env ``stack`` cannot apply: the vector-level
    stack trains with the default ones (``ValueError`` naming the fields and the per-env stack that takes them)."""
    d = LearnerConfig()
    changed = [f for f in ("normalize_obs", "normalize_reward", "obs_clip", "reward_clip")
               if getattr(learner, f) != getattr(d, f)]
    if stack == "vector" and changed:
        raise ValueError(f"env_stack='vector' (the default) trains with the default normalization and clipping; "
                         f"learner fields {changed} must keep their defaults there, or use env_stack='per-env'")


def configure_env(vector_env: gym.vector.VectorEnv, learner: LearnerConfig) -> gym.vector.VectorEnv:
    """Set the normalization and clipping of MOPPO's training wrappers (``make_env``) to ``learner``'s, in place.

    Normalization off freezes the wrapper at its fresh moments (mean 0, variance 1), so
    :class:`~emos_plugin.normalization.NormalizerState` works unchanged; a clip of None removes the clip.
    With the defaults nothing is changed.
    """
    from mo_gymnasium.wrappers import MOClipReward, MONormalizeReward

    d = LearnerConfig()
    if not hasattr(vector_env, "envs"):  # the vector-level stack (emos_plugin.vecenv): its own normalizers
        check_stack_learner("vector", learner)
        return vector_env
    for env in vector_env.envs:
        while isinstance(env, gym.Wrapper):
            if isinstance(env, gym.wrappers.NormalizeObservation) and not learner.normalize_obs:
                env.update_running_mean = False
            elif isinstance(env, gym.wrappers.TransformObservation) and learner.obs_clip != d.obs_clip and \
                    isinstance(env.env, gym.wrappers.NormalizeObservation):
                c = math.inf if learner.obs_clip is None else float(learner.obs_clip)
                env.func = lambda obs, c=c: np.clip(obs, -c, c)
            elif isinstance(env, MONormalizeReward) and not learner.normalize_reward:
                env.update_running_mean = False
            elif isinstance(env, MOClipReward) and learner.reward_clip != d.reward_clip:
                c = math.inf if learner.reward_clip is None else float(learner.reward_clip)
                env.min_r, env.max_r = -c, c
            env = env.env
    return vector_env


def make_learner_env(env_id: str, seed: Optional[int], learner: LearnerConfig, gamma: float,
                     run_name: str = "EMOS", stack: str = DEFAULT_ENV_STACK) -> gym.vector.VectorEnv:
    """A member's training vector env at the training ``gamma``: ``stack`` "vector" (default) the vector-level stack
    of :mod:`emos_plugin.vecenv`, "per-env" PGMORL's (morl-baselines' ``make_env`` per sub-env, seeds seed + i, or i
    without a seed); real env steps counted, configured by :func:`configure_env`."""
    from emos_plugin.vecenv import make_training_env

    return configure_env(make_training_env(stack, env_id, learner.num_envs, seed, gamma, run_name), learner)


class LearnerNet(MOPPONet):
    """MOPPO's actor-critic with ``learner``'s widths, activation, init and initial log-std.

    With the default widths, activation and init the networks are MOPPONet's own (the same random
    draws); otherwise actor and critic are rebuilt with morl-baselines' ``mlp``.
    """

    def __init__(self, obs_shape: tuple, action_shape: tuple, reward_dim: int, learner: Optional[LearnerConfig] = None):
        learner = learner or LearnerConfig()
        super().__init__(obs_shape, action_shape, reward_dim, list(learner.actor_hidden))
        if not learner.default_network():
            act = ACTIVATIONS[learner.activation]
            obs_dim, act_dim = int(np.prod(obs_shape)), int(np.prod(action_shape))
            self.critic = mlp(obs_dim, reward_dim, list(learner.critic_hidden), act)
            self.actor_mean = mlp(obs_dim, act_dim, list(learner.actor_hidden), act)
            if learner.ortho_init:  # MOPPONet's scheme
                self.critic.apply(mo_ppo._hidden_layer_init)
                mo_ppo._critic_init(list(self.critic.modules())[-1])
                self.actor_mean.apply(mo_ppo._hidden_layer_init)
                mo_ppo._value_init(list(self.actor_mean.modules())[-1])
        if learner.log_std_init != 0.0:
            with th.no_grad():
                self.actor_logstd.fill_(float(learner.log_std_init))


class ConfiguredMOPPO(MOPPO):
    """morl-baselines' MOPPO built from a :class:`LearnerConfig`: its annealing is clamped
    (:func:`annealed_lr`) and, with ``scalarization="raw"``, each iteration's advantages are scalarized
    with :func:`effective_weight` of the nominal weight ``np_weights`` and the env's reward normalizer.

    ``reward_sigma()`` gives sigma (per objective, pooled over the sub-envs as
    :meth:`NormalizerState.reward_scale`); MOPPO's rollout and update are unchanged.
    """

    def __init__(self, id: int, networks: MOPPONet, weights: np.ndarray, envs: gym.vector.VectorEnv,
                 learner: LearnerConfig, gamma: float, log: bool = False, device: Union[th.device, str] = "cpu",
                 seed: Optional[int] = 42, rng: Optional[np.random.Generator] = None):
        super().__init__(id, networks, np.asarray(weights, dtype=np.float32), envs, log=log, gamma=gamma,
                         device=device, seed=seed, rng=rng, **learner.moppo_kwargs())
        self.learner = learner

    def change_weights(self, new_weights: np.ndarray) -> None:
        """Set the nominal weight (``np_weights``) and MOPPO's weight (converted per iteration under "raw")."""
        w = np.array(new_weights, dtype=np.float32)
        self.np_weights = w
        self.weights = th.from_numpy(w.copy()).to(self.device)

    def reward_sigma(self) -> np.ndarray:
        """(m,) running discounted-return std per objective of this learner's env (MONormalizeReward's)."""
        return NormalizerState.capture(self.envs).reward_scale()

    def scalarization_weight(self) -> np.ndarray:
        """The weight MOPPO scalarizes this iteration's advantages with (float32)."""
        if self.learner.scalarization == "raw":
            return effective_weight(self.np_weights, self.reward_sigma())
        return np.asarray(self.np_weights, dtype=np.float32)

    def _MOPPO__compute_advantages(self, next_obs: th.Tensor, next_done: th.Tensor):
        # MOPPO's private advantage step (``advantages @ self.weights``), entered after the rollout, when
        # the normalizer holds the statistics the batch's rewards were divided by.
        if self.learner.scalarization == "raw":
            self.weights = th.from_numpy(self.scalarization_weight()).to(self.device)
        return MOPPO._MOPPO__compute_advantages(self, next_obs, next_done)

    def train(self, start_time: float, current_iteration: int, max_iterations: int) -> None:
        """One MOPPO iteration; with ``anneal_lr`` at :func:`annealed_lr` of (current_iteration, max_iterations)."""
        if self.learner.anneal_lr:
            self.optimizer.param_groups[0]["lr"] = annealed_lr(self.learner.learning_rate, current_iteration,
                                                               max_iterations, self.learner.anneal_floor)
        super().train(start_time, current_iteration, max_iterations)

    def __deepcopy__(self, memo):
        """A copy with its own networks, fresh optimizer and copied batch (as MOPPO's), on the same env."""
        from copy import deepcopy

        copied = type(self)(self.id, deepcopy(self.networks, memo), self.np_weights.copy(), self.envs, self.learner,
                            self.gamma, self.log, self.device, self.seed)
        copied.weights = self.weights.clone()
        copied.global_step = self.global_step
        copied.batch = deepcopy(self.batch, memo)
        return copied


def build_learner(i: int, network: MOPPONet, weight: np.ndarray, envs: gym.vector.VectorEnv, learner: LearnerConfig,
                  gamma: float, log: bool, device: Union[th.device, str], seed: Optional[int],
                  rng: Optional[np.random.Generator]) -> ConfiguredMOPPO:
    """Member ``i``'s learner on ``network`` (a fresh Adam, MOPPO's eps) at the training ``gamma``."""
    return ConfiguredMOPPO(i, network, weight, envs, learner, gamma, log=log, device=device, seed=seed, rng=rng)
