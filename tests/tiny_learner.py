"""A second base learner behind EMOS's learner seam: a linear-Gaussian policy trained by REINFORCE.

Small on purpose: it implements :class:`emos_plugin.learner_protocol.Learner` with nothing of MOPPO, so
an EMOS that trains with it end to end shows what EMOS needs of a learner and nothing more.
"""

import numpy as np
import torch as th
from torch import nn
from torch.distributions import Normal

from emos_plugin import EMOS


class LinearGaussian(nn.Module):
    """Linear mean action, state-independent log-std, linear multi-objective critic."""

    def __init__(self, obs_dim: int, action_dim: int, reward_dim: int):
        super().__init__()
        self.actor_mean = nn.Linear(obs_dim, action_dim)
        self.actor_logstd = nn.Parameter(th.full((1, action_dim), -0.5))
        self.critic = nn.Linear(obs_dim, reward_dim)

    def get_value(self, x):
        return self.critic(x)

    def get_action_and_value(self, x, action=None):
        mean = self.actor_mean(x)
        dist = Normal(mean, th.exp(self.actor_logstd.expand_as(mean)))
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x)


class TinyLearner:
    """REINFORCE on the weighted sum of the (normalized) vector rewards, one rollout of ``steps`` vector steps per
    iteration; the critic regresses the per-objective returns."""

    def __init__(self, network: LinearGaussian, weight, envs, steps: int, learning_rate: float = 1e-3,
                 rng: np.random.Generator = None):
        self.networks, self.envs, self.steps = network, envs, int(steps)
        self.learning_rate = learning_rate
        self.optimizer = th.optim.Adam(network.parameters(), lr=learning_rate, eps=1e-5)
        self.np_weights = np.asarray(weight, dtype=np.float32)
        self.global_step, self.seed = 0, None
        self.np_random = rng if rng is not None else np.random.default_rng()
        self.iterations = 0

    def change_weights(self, new_weights) -> None:
        self.np_weights = np.asarray(new_weights, dtype=np.float32)

    def train(self, start_time: float, current_iteration: int, max_iterations: int) -> None:
        obs, _ = self.envs.reset(seed=self.seed)
        logps, values, rewards = [], [], []
        for _ in range(self.steps):
            action, logp, _, value = self.networks.get_action_and_value(th.as_tensor(obs, dtype=th.float32))
            obs, r, terminated, truncated, _ = self.envs.step(action.detach().numpy())
            logps.append(logp)
            values.append(value)
            rewards.append(np.asarray(r, dtype=np.float32))
        vec_returns = th.as_tensor(np.cumsum(np.stack(rewards)[::-1], axis=0)[::-1].copy())  # (T, num_envs, m)
        values = th.stack(values)
        advantage = ((vec_returns - values.detach()) @ th.as_tensor(self.np_weights))
        loss = -(th.stack(logps) * advantage).mean() + 0.5 * ((values - vec_returns) ** 2).mean()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        self.iterations += 1


class TinyEMOS(EMOS):
    """EMOS whose members learn with :class:`TinyLearner` (the seam's hook, :meth:`EMOS.make_learner`)."""

    def make_learner(self, i, network, weight, rng):
        net = LinearGaussian(int(np.prod(self.observation_shape)), int(np.prod(self.action_space.shape)),
                             self.reward_dim)
        return TinyLearner(net, weight, self.env, self.steps_per_iteration, rng=rng)
