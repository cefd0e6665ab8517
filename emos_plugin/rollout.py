"""One episode of a :class:`~emos_plugin.inference.PopulationPolicy`, recorded (rewards, acting members, weights,
frames), and its figure (thesis 1.2's adaptive agent at work). Re-exported by :mod:`emos_plugin.inference`."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence, Union

import gymnasium as gym
import numpy as np

from emos_plugin.plotting import save_figure

PopulationPolicy = Any  # emos_plugin.inference.PopulationPolicy (this module does not import it)


@dataclass
class Rollout:
    """One recorded episode: per-step raw vector rewards (T, m), acting members (T,), weights (T, m) or None."""

    rewards: np.ndarray
    acting: np.ndarray
    weights: Optional[np.ndarray]
    labels: list[str]
    frames: list = field(default_factory=list, repr=False)

    @property
    def vector_return(self) -> np.ndarray:
        """Undiscounted vector return (m,)."""
        return self.rewards.sum(axis=0)

    def discounted_return(self, gamma: float) -> np.ndarray:
        """Discounted vector return (m,) with discount ``gamma``."""
        return ((gamma ** np.arange(len(self.rewards)))[:, None] * self.rewards).sum(axis=0)

    def scalarized_return(self, gamma: float = 1.0) -> float:
        """sum_t gamma^t w(t) . r_t with the weights in force at each step (needs recorded weights)."""
        if self.weights is None:
            raise ValueError("this rollout has no recorded weights")
        disc = gamma ** np.arange(len(self.rewards))
        return float((disc * (self.weights * self.rewards).sum(axis=1)).sum())


def rollout(policy: PopulationPolicy, env: gym.Env, seed: Optional[int] = None, w: Optional[np.ndarray] = None,
            render: bool = False, max_steps: Optional[int] = None) -> Rollout:
    """Run one episode of ``policy`` on ``env`` (an MO-Gymnasium env), recording rewards, members and frames.

    The episode ends when the environment terminates or truncates, or after ``max_steps`` steps if given.
    """
    policy.reset()
    obs, _ = env.reset(seed=seed)
    rewards, frames, done = [], [], False
    while not done:
        if render:
            frames.append(env.render())
        obs, r, terminated, truncated, _ = env.step(policy.eval(obs, w))
        rewards.append(np.asarray(r, dtype=np.float64))
        done = terminated or truncated or (max_steps is not None and len(rewards) >= max_steps)
    weights = None if any(x is None for x in policy.weight_trace) else np.stack(policy.weight_trace)
    return Rollout(np.stack(rewards), np.asarray(policy.acting), weights,
                   [m.label for m in policy.population.members], frames)


def plot_rollout(result: Rollout, path: Union[str, os.PathLike], title: str = "",
                 objective_names: Optional[Sequence[str]] = None) -> os.PathLike:
    """PNG: cumulative vector return over time, the acting member as a coloured band, the weights below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    path = Path(path)
    T, m = result.rewards.shape
    names = list(objective_names or [f"objective {j + 1}" for j in range(m)])
    rows = 3 if result.weights is not None else 2
    fig, axes = plt.subplots(rows, 1, figsize=(8, 2.2 * rows + 1.2), sharex=True,
                             gridspec_kw={"height_ratios": [4, 1] + ([1.5] if rows == 3 else [])})
    steps = np.arange(1, T + 1)
    cum = np.cumsum(result.rewards, axis=0)
    for j in range(m):
        axes[0].plot(steps, cum[:, j], label=names[j])
    axes[0].set_ylabel("cumulative return")
    axes[0].legend(loc="upper left")
    axes[0].grid(alpha=0.3)
    axes[0].set_title(title)
    used = sorted(set(result.acting.tolist()))
    cmap = plt.get_cmap("tab10")
    for k, member in enumerate(used):
        mask = result.acting == member
        axes[1].fill_between(steps, 0, 1, where=mask, color=cmap(k % 10), step="mid",
                             label=result.labels[member] if member < len(result.labels) else str(member))
    for x in steps[np.flatnonzero(np.diff(result.acting)) + 1]:
        axes[0].axvline(x, color="grey", lw=0.5, alpha=0.4)
    axes[1].set_yticks([])
    axes[1].set_ylabel("acting")
    axes[1].legend(loc="upper right", fontsize=7, ncol=2, framealpha=0.8)
    if rows == 3:
        for j in range(m):
            axes[2].plot(steps, result.weights[:, j], label=f"w[{names[j]}]")
        axes[2].set_ylim(-0.05, 1.05)
        axes[2].set_ylabel("weight")
        axes[2].legend(loc="upper left", fontsize=7)
    axes[-1].set_xlabel("time step")
    return save_figure(fig, path, dpi=110)
