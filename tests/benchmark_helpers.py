"""Shared helpers of the benchmark tests: tiny tasks, a per-env-instance step ledger, an independent rollout."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np

from benchmarks.config import resolve_algo, resolve_env
from benchmarks.runner import RunTask

ENV = "mo-hopper-2d-v4"


def tiny_env(env_id: str = ENV, **kw):
    """The env's protocol with fewer episodes and weights, so a test evaluates in seconds."""
    return dataclasses.replace(resolve_env(env_id), num_episodes=2, num_conditioned_weights=6, num_eum_weights=10,
                               **kw)


def task(algo: str, steps: int = 600, **kw) -> RunTask:
    """A run of ``algo`` with the tiny preset."""
    return RunTask(algo=resolve_algo(algo, "tiny", kw.pop("overrides", None)), env=kw.pop("env", tiny_env()),
                   seed=kw.pop("seed", 0), steps=steps, eval_every_steps=kw.pop("every", 300), wandb_mode="disabled",
                   **kw)


class StepLedger:
    """Counts the real ``step`` calls of every instance of the env's MuJoCo class, and which instances
    were created as sub-envs of a (training) vector env. Instances are kept alive so ids stay unique."""

    def __init__(self, monkeypatch, env_id: str = ENV):
        self.steps: dict[int, int] = {}
        self.alive: dict[int, gym.Env] = {}
        self.vector_members: set[int] = set()
        cls = type(mo_gym.make(env_id).unwrapped)
        original_step = cls.step
        original_init = gym.vector.SyncVectorEnv.__init__
        ledger = self

        def step(env, action):
            ledger.steps[id(env)] = ledger.steps.get(id(env), 0) + 1
            ledger.alive[id(env)] = env
            return original_step(env, action)

        def init(vec, *args, **kwargs):
            original_init(vec, *args, **kwargs)
            for e in vec.envs:
                ledger.vector_members.add(id(e.unwrapped))
                ledger.alive[id(e.unwrapped)] = e.unwrapped

        monkeypatch.setattr(cls, "step", step)
        monkeypatch.setattr(gym.vector.SyncVectorEnv, "__init__", init)

    def total(self, ids=None) -> int:
        """Steps of the given instance ids (all by default)."""
        return sum(n for i, n in self.steps.items() if ids is None or i in ids)


def sequential_returns(policies, env_id: str, num_episodes: int, gamma: float, seed: int) -> np.ndarray:
    """Mean discounted raw returns of single-observation policies ``obs -> action``, one episode at a
    time (episode e from ``reset(seed=seed + e)``, actions clipped): shape (P, m). Independent of
    :func:`benchmarks.protocol.rollout`."""
    env = mo_gym.make(env_id)
    out = []
    for policy in policies:
        total = 0.0
        for e in range(num_episodes):
            obs, _ = env.reset(seed=seed + e)
            ret, disc, done = 0.0, 1.0, False
            while not done:
                a = np.clip(np.asarray(policy(np.asarray(obs, dtype=np.float64)), dtype=np.float32).reshape(-1),
                            env.action_space.low, env.action_space.high)
                obs, r, term, trunc, _ = env.step(a)
                ret = ret + disc * np.asarray(r, dtype=np.float64)
                disc *= gamma
                done = term or trunc
            total = total + ret
        out.append(total / num_episodes)
    env.close()
    return np.array(out)
