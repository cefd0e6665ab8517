"""The learner of a ``pgmorl-frozen`` run: which :class:`~emos_plugin.learner.LearnerConfig` its members train with.

A ``pgmorl-frozen`` section (configs/algorithms.toml) that has a ``learner`` table trains PGMORL's members
as :class:`~emos_plugin.learner.ConfiguredMOPPO` of one learner, resolved by one rule, the one EMOS and its
control resolve theirs by (:func:`emos_plugin.learner.learner_for`):

    LearnerConfig's defaults < the env's ``LEARNER_PRESETS`` entry < the ``learner`` table
    < PGMORL's own learner arguments of the section (``num_envs``, ``steps_per_iteration``, ``net_arch``,
    ``num_minibatches``, ``update_epochs``, ``learning_rate``, ``anneal_lr``, ``clip_coef``, ``ent_coef``,
    ``vf_coef``, ``clip_vloss``, ``max_grad_norm``, ``norm_adv``, ``target_kl``, ``gae``, ``gae_lambda``).

So PGMORL's arguments win where a section or preset gives them (the tiny and laptop presets' rollouts,
``pgmorl-frozen@zoo-learner``'s), as an EMOS section's win for EMOS, and a section's learner is the one an EMOS
section with the same keys trains with. ``[pgmorl]`` itself sets no rollout (PGMORL's defaults, 4 envs x 2,048
steps, are LearnerConfig's), so ``pgmorl-frozen@tuned`` trains with the env's rollout; the warm-up and generation
counts of a section without its own rollout are rescaled to the learner's (:mod:`benchmarks.schedule`). A field
set both in the table and as PGMORL's argument must have one value there (``net_arch`` is both widths); different values are refused (``ValueError`` naming both). Without a
``learner`` key nothing changes: PGMORL builds morl-baselines' MOPPO from its own arguments.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional

from emos_plugin.learner import LEGACY_ARGS, LearnerConfig, check_stack_learner, learner_for

# PGMORL builds MOPPO's per-env training stack (morl-baselines' make_env on every sub-env), whose
# normalization and clipping configure_env sets; the learner is checked against it.
PGMORL_STACK = "per-env"


def _fields_of(arg: str) -> tuple[str, ...]:
    """The LearnerConfig fields PGMORL's argument ``arg`` sets (``net_arch``: both widths)."""
    return ("actor_hidden", "critic_hidden") if arg == "net_arch" else (arg,)


def _same(a: Any, b: Any) -> bool:
    """Equal as configuration values (lists and tuples of widths alike)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return list(a) == list(b)
    return a == b


def check_agreement(table: Mapping[str, Any], args: Mapping[str, Any], name: str = "pgmorl-frozen") -> None:
    """Refuse a learner field that the ``learner`` table and PGMORL's argument ``args`` set to different values."""
    for arg, value in args.items():
        if value is None:
            continue
        for field in _fields_of(arg):
            if field in table and not _same(table[field], value):
                raise ValueError(f"{name}: learner.{field} = {table[field]!r} contradicts PGMORL's argument "
                                 f"{arg} = {value!r}; set it once (PGMORL's argument wins over the env's preset)")


def resolve_learner(env_id: str, params: Mapping[str, Any],
                    name: str = "pgmorl-frozen") -> tuple[dict[str, Any], Optional[LearnerConfig]]:
    """(PGMORL's other constructor arguments, the learner) of a section's ``params``; (params, None) without a
    ``learner`` key. ``env_id`` "" takes no env preset. ``ValueError`` on a bad table, field or value, before
    anything is built."""
    if "learner" not in params:
        return dict(params), None
    table = params["learner"]
    if not isinstance(table, Mapping):
        raise ValueError(f"{name}: learner must be a table of emos_plugin.learner.LearnerConfig fields; "
                         f"got {type(table).__name__}")
    args = {k: params[k] for k in LEGACY_ARGS if k in params}
    check_agreement(table, args, name)
    try:
        learner = learner_for(env_id, table, **args)
        check_stack_learner(PGMORL_STACK, learner)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from None
    rest = {k: v for k, v in params.items() if k not in LEGACY_ARGS and k != "learner"}
    return rest, learner
