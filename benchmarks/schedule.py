"""Warm-up and generation lengths of a benchmark spec in env steps, whatever its learner's iteration size.

The rule (configs/algorithms.toml): an EMOS-family spec (``emos``, ``moppo-indep``), or a ``pgmorl-frozen`` spec
with a ``learner`` table, that does not set the iteration size itself (``num_envs`` / ``steps_per_iteration``,
EMOS's and PGMORL's flat arguments) trains with its resolved learner's (its preset's learner, the env's
``LEARNER_PRESETS`` entry unless the preset names one, over :class:`~emos_plugin.learner.LearnerConfig`'s defaults,
then its ``learner`` table); its ``warmup_iterations``
and ``evolutionary_iterations`` are stated for iterations of :data:`REFERENCE_BATCH` env steps
(morl-baselines' MOPPO as PGMORL builds it: 4 envs x 2,048 steps) and are rescaled, per env, to the same env
steps for the learner's real batch (rounded, at least 1). A spec that sets the iteration size keeps its counts
as written. A count left to the budget (absent or None) stays so.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional

REFERENCE_BATCH = 4 * 2048  # env steps of the iteration the counts of a spec without its own size are stated for
SCHEDULE_FIELDS = ("warmup_iterations", "evolutionary_iterations")
SIZE_FIELDS = ("num_envs", "steps_per_iteration")  # the flat arguments that set the iteration size


def sets_iteration_size(params: Mapping[str, Any]) -> bool:
    """Whether a spec's parameters set the iteration size themselves (a flat ``num_envs`` or
    ``steps_per_iteration``), so its counts are kept as written."""
    return any(name in params for name in SIZE_FIELDS)


def learner_batch(params: Mapping[str, Any], env_id: str = "") -> int:
    """Env steps of one MOPPO iteration of a member of an EMOS-family spec on ``env_id`` (num_envs x
    steps_per_iteration of the learner ``EMOS(env_id, **params)`` resolves: flat arguments over the ``learner``
    table over the preset's learner, ``params["preset"]``'s (``emos_plugin.config.PRESET_LEARNERS``; the env's
    ``LEARNER_PRESETS`` entry when it names none or is absent) over LearnerConfig's defaults; ``env_id`` ""
    takes no env entry).
    ``ValueError`` on a bad learner value."""
    from emos_plugin.learner import LEGACY_ARGS, learner_for

    return learner_for(env_id, params.get("learner"), preset=params.get("preset"),
                       **{k: params.get(k) for k in LEGACY_ARGS}).batch_size


def stated_batch(params: Mapping[str, Any], env_id: str = "") -> int:
    """The iteration size (env steps) a spec's counts are stated for: its learner's batch on ``env_id``
    (:func:`learner_batch`) when it sets the size itself, else :data:`REFERENCE_BATCH`."""
    return learner_batch(params, env_id) if sets_iteration_size(params) else REFERENCE_BATCH


def rescaled(count: Optional[int], old: int, new: int) -> Optional[int]:
    """``count`` iterations of ``old`` env steps as iterations of ``new`` env steps: round(count x old / new),
    at least 1; unchanged when the sizes agree; None (left to the budget) stays None."""
    if count is None or old == new:
        return count
    return max(1, round(int(count) * old / new))


def schedule_counts(params: Mapping[str, Any], env_id: str = "") -> dict[str, Optional[int]]:
    """The warm-up and generation counts (those ``params`` give) a spec trains with on ``env_id``: rescaled from
    :func:`stated_batch` to its learner's real batch (the module's rule). ``ValueError`` on a bad learner value."""
    old, new = stated_batch(params, env_id), learner_batch(params, env_id)
    return {name: rescaled(params[name], old, new) for name in SCHEDULE_FIELDS if name in params}


def keep_schedule_in_steps(params: dict, base: dict, drawn: dict, env_id: str = "") -> dict:
    """``params`` (a trial: ``drawn`` values over the ``base`` spec's) with the base's warm-up and generation
    lengths rescaled so that, under the module's rule, they span the same env steps on ``env_id`` as the base's:
    a trial that draws a 512-step rollout then warms up, and is evaluated, as often per env step as the base,
    instead of 4x as often. A length the trial draws itself, or one the base leaves to the budget (absent or
    None), is kept; each length stays >= 1."""
    old, new = stated_batch(base, env_id), stated_batch(params, env_id)
    if old == new:
        return params
    out = dict(params)
    for name in SCHEDULE_FIELDS:
        if name in drawn or base.get(name) is None:
            continue
        out[name] = rescaled(base[name], old, new)
    return out
