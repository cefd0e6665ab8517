"""The learner seam: what EMOS needs of a member's base learner (thesis 4.1: "any policy-gradient learner").

EMOS, its member records (:mod:`emos_plugin.population`), evaluation and inference use a member's
learner only through :class:`Learner` and its network only through :class:`PolicyNetwork`.
morl-baselines' MOPPO (:class:`emos_plugin.learner.ConfiguredMOPPO`) is the first implementation;
:meth:`emos_plugin.emos.EMOS.make_learner` is the hook that builds one per member, so another learner
is a class with these members and an override of that hook. The worker pools rebuild MOPPO's
networks, so another learner trains in process (``workers=1``); its checkpoints name the class of the
hook and load only with a class of that hook (``inference.Population.from_checkpoint``, which rebuilds
MOPPO's networks, refuses them).
This module imports nothing of emos_plugin.
"""

from __future__ import annotations

from typing import Optional, Protocol, runtime_checkable

import numpy as np
import torch as th


@runtime_checkable
class PolicyNetwork(Protocol):
    """A Gaussian actor and a multi-objective critic (MOPPONet's interface).

    ``actor_mean(x)``: (B, action_dim) mean actions of (B, obs_dim) normalized observations;
    ``actor_logstd``: (1, action_dim) log standard deviations; ``get_value(x)``: (B, m) critic values
    (in normalized reward units); ``get_action_and_value(x, action=None)``: (action, log-prob, entropy, value).
    Its ``parameters()`` are what the evolutionary operators cross and mutate (Algorithm 3).
    """

    actor_logstd: th.Tensor

    def actor_mean(self, x: th.Tensor) -> th.Tensor: ...

    def get_value(self, x: th.Tensor) -> th.Tensor: ...

    def get_action_and_value(self, x: th.Tensor, action: Optional[th.Tensor] = None) -> tuple: ...

    def parameters(self): ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict): ...


@runtime_checkable
class Learner(Protocol):
    """A member's learner: one training iteration at a time on its weight, on the training vector env it was built on.

    Attributes:
        networks: its :class:`PolicyNetwork`.
        optimizer: a torch optimizer over ``networks.parameters()`` (its ``state_dict`` is checkpointed;
            a child gets a fresh Adam at ``learning_rate``).
        learning_rate: the optimizer's step size, > 0.
        np_weights: the member's (nominal) weight vector, float32 (m,), entries >= 0 summing to 1.
        global_step: env steps of the run when its last iteration started (for its own logging).
        seed: reset seed of the next iteration's environments (None: unseeded).
        np_random: its numpy generator (minibatch order); its state is checkpointed.
    """

    networks: PolicyNetwork
    optimizer: th.optim.Optimizer
    learning_rate: float
    np_weights: np.ndarray
    global_step: int
    seed: Optional[int]
    np_random: np.random.Generator

    def change_weights(self, new_weights: np.ndarray) -> None:
        """Train on ``new_weights`` from the next iteration on (and set ``np_weights``)."""

    def train(self, start_time: float, current_iteration: int, max_iterations: int) -> None:
        """One training iteration on the env the learner was built on (the member's normalizer moments are in it);
        ``current_iteration`` of ``max_iterations`` (1-based) for schedules such as learning-rate annealing."""
