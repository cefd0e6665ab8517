"""The members' training environments: MOPPO's per-sub-env wrapper stack, or one vector-level stack.

``"per-env"`` (morl-baselines' ``make_env``, what PGMORL builds): every sub-environment carries its
own ``ClipAction``, ``NormalizeObservation``, observation clip, one ``MONormalizeReward`` and
``MOClipReward`` per objective and ``MORecordEpisodeStatistics``; every env step updates the running
moments of that sub-env with a batch of one.

``"vector"`` (:func:`make_vector_env`): the bare sub-environments in one ``MOSyncVectorEnv``, then
vector wrappers that act once per vector step on the whole (num_envs, ...) batch: an action clip (gymnasium's vector
``TransformAction``; its vector ``ClipAction`` clips sub-env by sub-env), gymnasium's ``NormalizeObservation`` with an in-place clip
(:class:`ClippedNormalizeObservation`), a per-objective reward normalizer with an in-place clip
(:class:`MONormalizeRewardVector`, the piece gymnasium and MO-Gymnasium lack) and MO-Gymnasium's
vector ``MORecordEpisodeStatistics`` (the ``info["episode"]`` MOPPO logs from). Its moments are one
pooled set over the sub-environments (as SB3's ``VecNormalize``), not one set per sub-env: a change
of the learner's normalization, and EMOS's default (``EMOSConfig.env_stack``; preset "thesis" keeps
``"per-env"``).

Real env steps are counted in both stacks (:class:`EnvStepCounter`, :class:`VectorStepCounter`,
:func:`counted_steps`). This module imports nothing from emos_plugin.
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np
from gymnasium.vector.vector_env import VectorWrapper
from gymnasium.wrappers.utils import RunningMeanStd

ENV_STACKS = ("per-env", "vector")
OBS_CLIP = 10.0  # morl-baselines' MOPPO make_env clips normalized observations to [-10, 10]
REWARD_CLIP = 10.0  # ... and every normalized reward component to [-10, 10] (MOClipReward)


class EnvStepCounter(gym.Wrapper):
    """Counts the ``step`` calls of one training sub-environment (real transitions; vector-env autoreset
    steps, which MOPPO also counts, are not env steps)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        """Step the env and count it."""
        self.steps += 1
        return self.env.step(action)


class VectorStepCounter(VectorWrapper):
    """Counts the real env steps of a next-step-autoreset vector env: a sub-env whose episode ended at the
    previous vector step is only reset by the next one, which is not an env step."""

    def __init__(self, env: gym.vector.VectorEnv):
        super().__init__(env)
        self.steps = 0
        self._done = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        """Reset every sub-env (no env step)."""
        self._done[:] = False
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        """Step the vector env; counts the sub-envs that took a transition."""
        out = self.env.step(actions)
        self.steps += int(self.num_envs - np.count_nonzero(self._done))
        self._done = np.logical_or(out[2], out[3])
        return out


def counted_steps(vector_env: gym.vector.VectorEnv) -> int:
    """Real env steps taken by a training vector env of either stack since it was built."""
    env = vector_env
    while isinstance(env, VectorWrapper):
        if isinstance(env, VectorStepCounter):
            return env.steps
        env = env.env
    return sum(e.steps for e in env.envs)


class ClippedNormalizeObservation(gym.wrappers.vector.NormalizeObservation):
    """gymnasium's vector ``NormalizeObservation`` (moments updated once per vector step and reset on the
    whole batch), the result clipped in place to [-clip, clip] as MOPPO's observation clip does."""

    def __init__(self, env: gym.vector.VectorEnv, clip: float = OBS_CLIP, epsilon: float = 1e-8):
        super().__init__(env, epsilon=epsilon)
        self.clip = float(clip)

    def observations(self, observations: np.ndarray) -> np.ndarray:
        """Normalized (float32) and clipped batch of observations."""
        out = super().observations(observations)
        return np.clip(out, -self.clip, self.clip, out=out)


class MONormalizeRewardVector(VectorWrapper):
    """Each reward component divided by the running standard deviation of its discounted return, once per
    vector step on the whole batch, then clipped in place to [-clip, clip].

    Per sub-env i and objective j the discounted return is G_ij <- gamma G_ij + r_ij, restarted at 0
    with every episode, as MO-Gymnasium's ``MONormalizeReward`` keeps it; the (num_envs, m) batch of
    the sub-envs that took a transition updates one ``RunningMeanStd`` of shape (m,) (the autoreset
    step of a sub-env whose episode ended is skipped, as the per-env wrapper never sees it). Without
    episode ends this is gymnasium's vector ``NormalizeReward`` applied to each objective; gymnasium's
    wrapper differs at episode ends (it restarts G on the terminating step and carries it over a
    truncation). ``return_rms.count`` counts transitions of all sub-envs.
    """

    def __init__(self, env: gym.vector.VectorEnv, gamma: float = 0.99, epsilon: float = 1e-8,
                 clip: Optional[float] = REWARD_CLIP):
        super().__init__(env)
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1]; got {gamma!r}")
        if epsilon <= 0:
            raise ValueError(f"epsilon must be > 0; got {epsilon!r}")
        m = env.unwrapped.reward_space.shape[0]
        self.reward_dim, self.gamma, self.epsilon = m, float(gamma), float(epsilon)
        self.clip = None if clip is None else float(clip)
        self.return_rms = RunningMeanStd(shape=(m,))
        self.accumulated_reward = np.zeros((self.num_envs, m))
        self.update_running_mean = True
        self._done = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        """Reset every sub-env and restart their discounted returns (the moments are kept)."""
        self.accumulated_reward[:] = 0.0
        self._done[:] = False
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: Any):
        """Step, update the moments with the batch of discounted returns, return normalized clipped rewards."""
        obs, reward, terminated, truncated, info = self.env.step(actions)
        active = ~self._done
        acc = self.accumulated_reward
        if active.all():
            acc *= self.gamma
            acc += reward
            batch = acc
        else:
            acc[active] = acc[active] * self.gamma + reward[active]
            batch = acc[active]
        if self.update_running_mean and len(batch):
            self.return_rms.update(batch)
        self._done = np.logical_or(terminated, truncated)
        acc[self._done] = 0.0
        out = reward / np.sqrt(self.return_rms.var + self.epsilon)
        if self.clip is not None:
            np.clip(out, -self.clip, self.clip, out=out)
        return obs, out.astype(np.float32), terminated, truncated, info


def make_vector_env(env_id: str, num_envs: int, seed: Optional[int], gamma: float,
                    env_kwargs: Optional[dict] = None) -> gym.vector.VectorEnv:
    """The vector-level training stack of ``num_envs`` sub-envs of ``env_id`` (module docstring).

    Sub-env i is seeded as morl-baselines' ``make_env`` seeds it (reset, action and observation
    space with ``seed + i``; 0 + i without a seed); the first reset passes the normalizers, as there.
    """
    base = 0 if seed is None else int(seed)

    def thunk(i: int):
        def make() -> gym.Env:
            env = mo_gym.make(env_id, **(env_kwargs or {}))
            env.action_space.seed(base + i)
            env.observation_space.seed(base + i)
            return env
        return make

    env = mo_gym.wrappers.vector.MOSyncVectorEnv([thunk(i) for i in range(num_envs)])
    env = VectorStepCounter(env)
    low, high = env.single_action_space.low, env.single_action_space.high
    env = gym.wrappers.vector.TransformAction(env, lambda a: np.clip(a, low, high))  # ClipAction on the whole batch
    env = ClippedNormalizeObservation(env, OBS_CLIP)
    env = MONormalizeRewardVector(env, gamma=gamma, clip=REWARD_CLIP)
    env = mo_gym.wrappers.vector.MORecordEpisodeStatistics(env, gamma=gamma)
    env.reset(seed=base)  # sub-env i from seed base + i
    return env


def make_per_env_stack(env_id: str, num_envs: int, seed: Optional[int], gamma: float,
                       experiment_name: str = "EMOS") -> gym.vector.VectorEnv:
    """MOPPO's own stack (``make_env`` per sub-env in an ``MOSyncVectorEnv``, as PGMORL builds it), each
    sub-env counted by an :class:`EnvStepCounter`."""
    from morl_baselines.single_policy.ser.mo_ppo import make_env

    base = 0 if seed is None else int(seed)
    env = mo_gym.wrappers.vector.MOSyncVectorEnv(
        [make_env(env_id, base + i, i, experiment_name, gamma) for i in range(num_envs)])
    env.envs = [EnvStepCounter(e) for e in env.envs]
    return env


def make_training_env(stack: str, env_id: str, num_envs: int, seed: Optional[int], gamma: float,
                      experiment_name: str = "EMOS") -> gym.vector.VectorEnv:
    """The training vector env of ``stack`` ("per-env" or "vector"), counting real env steps."""
    if stack not in ENV_STACKS:
        raise ValueError(f"env_stack must be one of {list(ENV_STACKS)}; got {stack!r}")
    if stack == "vector":
        return make_vector_env(env_id, num_envs, seed, gamma)
    return make_per_env_stack(env_id, num_envs, seed, gamma, experiment_name)


def vector_wrappers(vector_env: gym.vector.VectorEnv) -> Optional[tuple[ClippedNormalizeObservation,
                                                                       MONormalizeRewardVector]]:
    """The (observation, reward) normalizers of a vector-level stack; None for a per-env stack."""
    obs_n = rew_n = None
    env = vector_env
    while isinstance(env, VectorWrapper):
        if isinstance(env, gym.wrappers.vector.NormalizeObservation):
            obs_n = env
        elif isinstance(env, MONormalizeRewardVector):
            rew_n = env
        env = env.env
    if obs_n is None and rew_n is None:
        return None
    if obs_n is None or rew_n is None:
        raise ValueError("a vector-level training env needs one NormalizeObservation and one MONormalizeRewardVector")
    return obs_n, rew_n
