"""Seeds derived from (run seed, counter): fresh training start states, evaluation episodes, the
random streams of one MOPPO iteration run in a worker (README, deviation 17), each member's learner
generator and each member's evaluation actions."""

from __future__ import annotations

import numpy as np

SEED_SPACE = 2**30 - 2**20  # derived seeds (+ sub-env / episode offsets < 2**20) stay inside their half
TRAIN_SEEDS, EVAL_SEEDS = 0, 2**30  # training resets draw from [0, 2**30), evaluations from [2**30, 2**31)
_TAGS = {"train": 0, "eval": 1, "torch": 2, "numpy": 3, "learner": 4, "eval_actions": 5}


def derived_seed(seed: int, space: int, counter: int) -> int:
    """Seed for the ``counter``-th training iteration (space ``TRAIN_SEEDS``) or evaluation (``EVAL_SEEDS``)."""
    tag = _TAGS["train"] if space == TRAIN_SEEDS else _TAGS["eval"]
    return int(space + np.random.SeedSequence([int(seed), tag, int(counter)]).generate_state(1)[0] % SEED_SPACE)


def iteration_seeds(seed: int, iteration: int) -> tuple[int, int]:
    """(torch, numpy) seeds of the run-wide ``iteration``-th MOPPO iteration when it runs in a worker.

    Action sampling (torch's global generator) and minibatch shuffling (MOPPO's numpy generator) of
    that iteration then depend only on (seed, iteration), not on the worker or the order of tasks.
    """
    t = np.random.SeedSequence([int(seed), _TAGS["torch"], int(iteration)]).generate_state(1)[0]
    n = np.random.SeedSequence([int(seed), _TAGS["numpy"], int(iteration)]).generate_state(1)[0]
    return int(t), int(n)


def stream_seed(seed: int, stream: str, index: int) -> int:
    """Seed of the ``index``-th generator of a named random ``stream``: "learner" (member ``index``'s minibatch
    order) or "eval_actions" (the sampled actions of member ``index`` in an evaluation whose seed is ``seed``)."""
    if stream not in ("learner", "eval_actions"):
        raise ValueError(f"stream must be one of ['learner', 'eval_actions']; got {stream!r}")
    return int(np.random.SeedSequence([int(seed), _TAGS[stream], int(index)]).generate_state(1)[0])


def learner_generators(seed: int | None, members: int) -> list[np.random.Generator]:
    """One numpy generator per member's learner, derived from (seed, member); fresh entropy without a seed.

    Apart from the generator of EMOS's operators, so the operators' draws do not depend on how many
    minibatch shuffles training took (``update_epochs``, ``num_minibatches``).
    """
    return [np.random.default_rng(None if seed is None else stream_seed(seed, "learner", i)) for i in range(members)]
