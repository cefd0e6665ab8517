"""Measure population evaluation: batched (emos_plugin.evaluation) vs one observation at a time.

Usage: python scripts/bench_evaluation.py [--env mo-hopper-2d-v4] [--pop 4] [--episodes 5]
Prints seconds, environment steps per second and the speed-up of the batched evaluation, both
measured in the same process on the same policies and the same episode seeds.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np
import torch
from morl_baselines.common.evaluation import eval_mo

from emos_plugin import EMOS, ArchivedPolicy
from emos_plugin.evaluation import evaluate_networks


class SeededReset(gym.Wrapper):
    """Resets with a fixed seed, so eval_mo starts from the same state as the batched evaluation."""

    def __init__(self, env: gym.Env, seed: int):
        super().__init__(env)
        self._seed = seed

    def reset(self, **kwargs):
        return self.env.reset(seed=self._seed)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="mo-hopper-2d-v4")
    p.add_argument("--pop", type=int, default=4)
    p.add_argument("--episodes", type=int, default=5)
    args = p.parse_args()
    torch.set_num_threads(1)
    agent = EMOS(args.env, pop_size=args.pop, seed=0, log=False, progress_bar=False)
    stats = agent.obs_stats()
    nets = [a.networks for a in agent.agents]

    t0 = time.perf_counter()
    batched = evaluate_networks(nets, args.env, stats, args.episodes, 0.99, seed=0)
    t_batched = time.perf_counter() - t0

    t0 = time.perf_counter()
    single = np.zeros_like(batched)
    steps = 0
    for i, net in enumerate(nets):
        policy = ArchivedPolicy(net, stats, agent.agents[i].np_weights, 0, i, 0.99)
        for e in range(args.episodes):
            env = SeededReset(mo_gym.make(args.env), seed=e)
            *_, disc = eval_mo(policy, env, w=agent.agents[i].np_weights)
            single[i, e] = disc
            env.close()
    t_single = time.perf_counter() - t0

    print(f"env {args.env}: {args.pop} policies x {args.episodes} episodes")
    print(f"batched (emos_plugin.evaluate_networks): {t_batched:.2f} s")
    print(f"one observation at a time (morl-baselines eval_mo): {t_single:.2f} s")
    print(f"speed-up: {t_single / t_batched:.2f}x; same returns: {np.allclose(batched, single, atol=1e-3)}")


if __name__ == "__main__":
    main()
