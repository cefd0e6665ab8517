"""Argument types and checks of the ``emos`` command line that run before anything is built.

- :func:`number_list`: the type of ``--ref-point``, ``--weights`` and ``--target`` (comma- or
  space-separated numbers; a bad value is one line naming the option).
- :func:`join_negative_values`: ``--ref-point -100,-100`` is read as the option's value, not as an
  unknown option (argparse takes a token starting with '-' for an option unless it is one plain number).
- :func:`check_resume`: ``--resume`` into a checkpoint of another run is refused, naming what differs.
- :func:`train_config`: the EMOS configuration of ``emos train``'s options, an error blamed on the option.
- :func:`resolve_learner_sizes`: ``--num-envs`` / ``--steps-per-iteration`` left out take the preset's learner's.
"""

from __future__ import annotations

import argparse
import re
from typing import Sequence

NUMBER_LIST_OPTIONS = ("--ref-point", "--weights", "--target")
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def number_list(text: str) -> list[float]:
    """Comma- or space-separated numbers, e.g. ``"-100,-100"``; ``argparse.ArgumentTypeError`` otherwise."""
    parts = text.replace(",", " ").split()
    try:
        values = [float(x) for x in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers (e.g. -100,-100); got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers (e.g. -100,-100); got {text!r}")
    return values


def join_negative_values(argv: Sequence[str], options: Sequence[str] = NUMBER_LIST_OPTIONS) -> list[str]:
    """``[..., "--ref-point", "-100,-100", ...]`` -> ``[..., "--ref-point=-100,-100", ...]`` for ``options``.

    Only a value that starts with '-' followed by a digit, '.', ``inf`` or ``nan`` is joined, so a
    missing value before the next option (``--ref-point --seed 1``) still fails as a missing value.
    """
    out, args = [], list(argv)
    i = 0
    while i < len(args):
        tok = args[i]
        if tok in options and i + 1 < len(args) and _NEGATIVE_VALUE.match(args[i + 1]):
            out.append(f"{tok}={args[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def check_resume(ckpt: dict, args: argparse.Namespace, config: dict, allow_changes: bool) -> None:
    """Refuse ``--resume`` into ``ckpt`` when the command line describes another run (``ValueError``, one line).

    The sizes (--pop-size, --num-envs, --steps-per-iteration) must match; a change of --seed,
    --preset, the EMOS configuration ``config`` (e.g. --member-normalizers), --gamma,
    --warmup-iterations, --evolutionary-iterations or of any learner setting (a checkpoint of an API run with
    another learner) is refused unless ``allow_changes``
    (--allow-config-change); the library logs the changes when it restores the checkpoint. Another
    --env-stack than the checkpoint's (``"per-env"`` for one written without the entry) is always refused, and so
    are other network widths (``actor_hidden`` / ``critic_hidden``: the saved networks cannot load into them) and
    a checkpoint whose members a subclass's own ``make_learner`` built (the command line trains MOPPO members).
    """
    from emos_plugin.learner import learner_for
    from emos_plugin.persistence import (DEFAULT_LEARNER, STRUCTURAL, check_env_stack, check_learner,
                                         comparable_args, refuse_or_log_differences, run_differences)

    try:
        check_learner(ckpt, DEFAULT_LEARNER, "emos train")  # the command line trains EMOS's own (MOPPO) members
    except ValueError as err:
        raise ValueError(f"--resume: {err}") from None
    saved = comparable_args(ckpt["init_args"]) if isinstance(ckpt.get("init_args"), dict) else {}
    sizes = {"pop_size": ("--pop-size", args.pop_size), "learner.num_envs": ("--num-envs", args.num_envs),
             "learner.steps_per_iteration": ("--steps-per-iteration", args.steps_per_iteration)}
    bad = [f"{opt} {value} (checkpoint: {saved.get(k)!r})" for k, (opt, value) in sizes.items() if saved.get(k) != value]
    if bad:
        raise ValueError(f"--resume: the checkpoint cannot continue with {', '.join(bad)}: these sizes cannot change")
    # the learner the command line builds: the preset's (the env's entry unless --preset names one) with
    # --num-envs / --steps-per-iteration / --num-minibatches
    learner = learner_for(args.env, None, preset=args.preset, num_envs=args.num_envs,
                          steps_per_iteration=args.steps_per_iteration,
                          num_minibatches=getattr(args, "num_minibatches", None))
    # the learner's structural fields the sizes above do not cover: the network widths
    shapes = [k.removeprefix("learner.") for k in STRUCTURAL if k.startswith("learner.") and k not in sizes]
    widths = [f"{k} {list(getattr(learner, k))} (checkpoint: {list(saved[f'learner.{k}'])})"
              for k in shapes if f"learner.{k}" in saved and list(saved[f"learner.{k}"]) != list(getattr(learner, k))]
    if widths:  # the saved networks cannot load into other widths, so --allow-config-change cannot allow this
        raise ValueError(f"--resume: the checkpoint's networks cannot load into --preset {args.preset}'s learner on "
                         f"{args.env}: {', '.join(widths)}; network widths cannot change, not even with "
                         f"--allow-config-change (the checkpoint's preset: {ckpt.get('preset', 'unknown')!r})")
    init = {"seed": args.seed, "gamma": args.gamma, "warmup_iterations": args.warmup_iterations,
            "evolutionary_iterations": args.evolutionary_iterations}
    init.update({f"learner.{k}": v for k, v in learner.to_dict().items()})
    try:
        check_env_stack(ckpt, config["env_stack"])  # not allowed even with --allow-config-change
        refuse_or_log_differences(run_differences(ckpt, init, config, args.preset), allow_changes)
    except ValueError as err:
        raise ValueError(f"--resume: {err}") from None


def train_config(preset: str, pop_size: int, overrides: dict):
    """:func:`~emos_plugin.config.preset_config` of ``emos train``'s options; ``ValueError`` naming the option to blame."""
    from emos_plugin.config import preset_config

    try:
        return preset_config(preset, pop_size, **overrides)
    except ValueError as err:
        if str(err).startswith("pop_size"):
            raise ValueError(f"--pop-size {pop_size}: {err}") from None
        raise ValueError(f"--preset {preset} with --pop-size {pop_size}: {err}") from None


def resolve_learner_sizes(args: argparse.Namespace) -> None:
    """Set ``args.num_envs`` / ``args.steps_per_iteration`` / ``args.num_minibatches`` left out (None) to the
    run's learner's, in place: :func:`emos_plugin.learner.learner_for` of ``args.env`` under ``args.preset``
    (--preset thesis: morl-baselines' 4 x 2048 in 32 minibatches; the others: the env's ``LEARNER_PRESETS``
    entry, else the same), as ``EMOS(env_id, preset=...)`` resolves them; a given value is kept. ``ValueError``
    naming the option on a bad value (an integer >= 1; the minibatches at least 2 steps each)."""
    from emos_plugin.learner import learner_for

    options = (("--num-envs", "num_envs"), ("--steps-per-iteration", "steps_per_iteration"),
               ("--num-minibatches", "num_minibatches"))
    for option, name in options:
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise ValueError(f"{option} must be an integer >= 1; got {value}")
    try:
        learner = learner_for(args.env, None, preset=getattr(args, "preset", None), num_envs=args.num_envs,
                              steps_per_iteration=args.steps_per_iteration,
                              num_minibatches=getattr(args, "num_minibatches", None))
    except ValueError as err:
        if not str(err).startswith("num_minibatches"):
            raise
        raise ValueError(f"--num-envs/--steps-per-iteration/--num-minibatches: {err}") from None
    args.num_envs, args.steps_per_iteration = learner.num_envs, learner.steps_per_iteration
    args.num_minibatches = learner.num_minibatches
