"""Benchmark configuration: algorithm hyperparameters, presets, variants and env protocol from configs/*.toml."""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
SECTION_KEYS = ("train", "bench")


def load_toml(name: str, config_dir: Path | None = None) -> dict:
    """Parsed ``configs/NAME.toml``."""
    with open((config_dir or CONFIG_DIR) / f"{name}.toml", "rb") as f:
        return tomllib.load(f)


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def parse_value(text: str) -> Any:
    """Value of a ``--set`` override: JSON if it parses (numbers, booleans, lists), else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        low = text.lower()
        if low in ("true", "false"):
            return low == "true"
        return text


def parse_overrides(items: list[str] | None) -> dict[str, dict]:
    """``["emos.novelty_k=5", "capql.train.x=1"]`` -> ``{"emos": {"novelty_k": 5}, "capql": {"train": {"x": 1}}}``."""
    out: dict[str, dict] = {}
    for item in items or []:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ValueError(f"--set expects ALGO.KEY=VALUE (e.g. emos.novelty_k=5); got {item!r}")
        path, value = item.split("=", 1)
        algo, *keys = path.split(".")
        node = out.setdefault(algo, {})
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = parse_value(value)
    return out


@dataclass(frozen=True)
class AlgoSpec:
    """One algorithm (or named variant) with fully resolved hyperparameters."""

    algo: str
    variant: str
    params: dict = field(default_factory=dict)
    train: dict = field(default_factory=dict)
    bench: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        """Display name, e.g. ``EMOS`` or ``EMOS[intermediate]``."""
        from benchmarks.registry import label

        base = label(self.algo)
        return base if not self.variant else f"{base}[{self.variant}]"

    @property
    def key(self) -> str:
        """File-name form, e.g. ``emos`` or ``emos@intermediate``."""
        return self.algo if not self.variant else f"{self.algo}@{self.variant}"


def _section(cfg: dict, algo: str, preset: str | None, seen: tuple = ()) -> dict:
    """``[algo]`` merged with its preset; a section with ``inherits = "OTHER"`` starts from OTHER's."""
    own = copy.deepcopy(cfg.get(algo, {}))
    parent = own.pop("inherits", None)
    merged: dict = {}
    if parent is not None:
        if parent in seen or parent == algo:
            raise ValueError(f"configs/algorithms.toml: [{algo}] inherits in a cycle ({' -> '.join(seen + (algo, parent))})")
        merged = _section(cfg, parent, preset, seen + (algo,))
    merged = _merge(merged, own)
    if preset is not None:
        merged = _merge(merged, cfg["presets"][preset].get(algo, {}))
    return merged


def tuned_variants(config_dir: Path | None = None, defined: dict | None = None) -> dict:
    """``[variants]`` of configs/tuned.toml (written by ``python -m benchmarks tune``); {} if absent.

    A name that configs/algorithms.toml also defines is refused (``ValueError``)."""
    path = (config_dir or CONFIG_DIR) / "tuned.toml"
    if not path.exists():
        return {}
    variants = load_toml("tuned", config_dir).get("variants", {})
    clash = sorted(set(variants) & set(defined or {}))
    if clash:
        raise ValueError(f"{path}: variant(s) {clash} are also defined in configs/algorithms.toml; rename one")
    return variants


#: the value a TOML file writes for Python's None (TOML has no null), e.g. ``eval_horizon = "none"``
NONE_VALUE = "none"


def with_none(params: dict) -> dict:
    """``params`` with every :data:`NONE_VALUE` string (at any depth) replaced by None."""
    return {k: with_none(v) if isinstance(v, dict) else (None if v == NONE_VALUE else v) for k, v in params.items()}


def variant_bases(base: str | list[str]) -> list[str]:
    """The base algorithms of a variant: its ``base`` (one name, or a list for a variant shared by several)."""
    return [base] if isinstance(base, str) else list(base)


def variant_params(body: dict, bases: list[str], base: str) -> dict:
    """A variant's values for ``base``: its body, where a table named after one of its bases (e.g.
    ``[variants.NAME.pgmorl-frozen]``) holds that base's own values, merged over the rest for it only."""
    shared = {k: v for k, v in body.items() if k not in bases}
    own = body.get(base, {})
    if not isinstance(own, dict):
        raise ValueError(f"variant values under {base!r} must be a table of {base}'s values; got {own!r}")
    return _merge(shared, own)


def resolve_algo(name: str, preset: str | None = None, overrides: dict | None = None,
                 config_dir: Path | None = None) -> AlgoSpec:
    """Resolve an algorithm name of :mod:`benchmarks.registry` or ``BASE@VARIANT`` into an :class:`AlgoSpec`."""
    from benchmarks.registry import algorithm_names

    cfg = load_toml("algorithms", config_dir)
    variants = {**tuned_variants(config_dir, cfg.get("variants", {})), **cfg.get("variants", {})}
    base, _, variant = name.partition("@")
    known = algorithm_names()
    if base not in known:
        raise ValueError(f"unknown algorithm {name!r} in --algos; known: {known} "
                         f"(variants as BASE@NAME, NAME one of {sorted(variants)})")
    vparams: dict = {}
    if variant:
        if variant not in variants:
            raise ValueError(f"unknown variant {variant!r} of {base!r} in --algos; known variants: {sorted(variants)}")
        vparams = dict(variants[variant])
        bases = variant_bases(vparams.pop("base", base))
        if base not in bases:
            raise ValueError(f"variant {variant!r} is defined for another base algorithm than {base!r}")
        vparams = variant_params(vparams, bases, base)
    if preset is not None and preset not in cfg.get("presets", {}):
        raise ValueError(f"unknown --preset {preset!r}; known: {sorted(cfg.get('presets', {}))}")
    merged = _section(cfg, base, preset)
    merged = _merge(merged, vparams)
    overrides = overrides or {}
    merged = _merge(merged, overrides.get(base, {}))
    if variant:
        merged = _merge(merged, overrides.get(name, {}))
    merged = complete_named_learner(with_none(merged), name, base)
    train, bench = merged.pop("train", {}), merged.pop("bench", {})
    return AlgoSpec(base, variant, merged, train, bench)


LEARNER_FROM = "from"  # the key of a `learner` table that names the learner its fields go on top of


def complete_named_learner(params: dict, name: str, algo: str) -> dict:
    """``params`` whose ``learner`` table names its base learner (``from = "morl-baselines"``, morl-baselines'
    MOPPO values, or an env id of ``LEARNER_PRESETS``, that env's entry) with that table replaced by the complete
    learner it makes: the named learner < the table's fields < the flat learner arguments (EMOS's and PGMORL's
    MOPPO arguments; PGMORL-frozen refuses one that contradicts the table). Every LearnerConfig field is then set,
    so no env's ``LEARNER_PRESETS`` entry reaches it: a fixed, named learner on every env. Other ``params`` are
    returned unchanged (a table without ``from`` takes the env's preset where it sets no field). ``ValueError``
    naming ``name`` on an unknown learner name, field or a bad value."""
    table = params.get("learner")
    if not isinstance(table, dict) or LEARNER_FROM not in table:
        return params
    from emos_plugin.learner import LEGACY_ARGS, learner_for

    fields_ = {k: v for k, v in table.items() if k != LEARNER_FROM}
    flat = {k: params[k] for k in LEGACY_ARGS if k in params}
    if algo == "pgmorl-frozen":
        from benchmarks.adapters.pgmorl_learner import check_agreement

        check_agreement(fields_, flat, name)
    try:
        values = {**learner_for("", table[LEARNER_FROM]).to_dict(), **fields_}
        complete = learner_for("", values, **flat).to_dict()
    except ValueError as err:
        raise ValueError(f"{name}: learner (from = {table[LEARNER_FROM]!r}): {err}") from None
    return {**params, "learner": complete}


# What the adapters of benchmarks/adapters/ pass themselves (a --set of these would clash) and
# the settings they read from [ALGO.bench]; everything else of the constructor/train() is settable.
_SET_BY_ADAPTER = {
    "emos": {"params": {"env_id", "env", "seed", "gamma", "log", "progress_bar"}, "train": None},
    "pgmorl": {"params": {"env_id", "env", "seed", "gamma", "log"}, "train": None},
    "capql": {"params": {"env", "gamma", "log", "seed", "device"},
              "train": {"total_timesteps", "eval_env", "ref_point", "num_eval_weights_for_front",
                        "num_eval_weights_for_eval", "eval_freq"}},
    "gpi-ls": {"params": {"env", "gamma", "log", "seed", "device", "dyna"},
               "train": {"total_timesteps", "eval_env", "ref_point", "num_eval_weights_for_eval",
                         "num_eval_episodes_for_front", "num_eval_weights_for_front", "weight_selection_algo",
                         "checkpoints", "eval_freq", "eval_mo_freq"}},
    "morld": {"params": {"env", "gamma", "log", "seed", "device"}, "train": None},
}
# Algorithms whose adapter builds the class of another (and takes the same keys).
_SAME_KEYS_AS = {"moppo-indep": "emos", "pgmorl-frozen": "pgmorl"}
# Adapter settings ([ALGO.bench]): the schedules' speed estimate; PGMORL's origin mode and PGMORL-frozen's
# own evaluation.
BENCH_KEYS = ("nominal_steps_per_second",)
_BENCH_KEYS_OF = {"pgmorl": BENCH_KEYS + ("origin", "eval_episodes", "deterministic_eval")}


def _algorithm_class(algo: str) -> type:
    algo = _SAME_KEYS_AS.get(algo, algo)
    if algo == "morld":
        from morl_baselines.multi_policy.morld.morld import MORLD
        return MORLD
    if algo == "emos":
        from emos_plugin import EMOS
        return EMOS
    if algo == "pgmorl":
        from morl_baselines.multi_policy.pgmorl.pgmorl import PGMORL
        return PGMORL
    if algo == "capql":
        from morl_baselines.multi_policy.capql.capql import CAPQL
        return CAPQL
    from morl_baselines.multi_policy.gpi_pd.gpi_pd_continuous_action import GPILSContinuousAction
    return GPILSContinuousAction


def _named_parameters(func_of: type, method: str) -> set[str]:
    """Named parameters of ``method`` along the MRO until a signature without ``**kwargs``."""
    import inspect

    names: set[str] = set()
    for klass in func_of.__mro__:
        if method not in vars(klass):
            continue
        params = inspect.signature(vars(klass)[method]).parameters.values()
        names |= {p.name for p in params if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and p.name != "self"}
        if not any(p.kind == p.VAR_KEYWORD for p in params):
            break
    return names


def allowed_keys(algo: str) -> dict[str, set[str]]:
    """Settable keys of ``algo``: constructor arguments, ``train`` arguments and ``bench`` settings."""
    base = _SAME_KEYS_AS.get(algo, algo)
    cls, fixed = _algorithm_class(base), _SET_BY_ADAPTER[base]
    params = _named_parameters(cls, "__init__") - fixed["params"]
    if base == "emos":
        from emos_plugin.config import EMOSConfig
        params |= {f.name for f in fields(EMOSConfig)}
    if algo == "pgmorl-frozen":  # its members' learner (benchmarks/adapters/pgmorl_learner.py)
        params |= {"learner"}
    train = set() if fixed["train"] is None else _named_parameters(cls, "train") - fixed["train"]
    return {"params": params, "train": train, "bench": set(_BENCH_KEYS_OF.get(base, BENCH_KEYS))}


def _flat_keys(tree: dict, prefix: str = "") -> list[str]:
    out = []
    for key, value in tree.items():
        if key in SECTION_KEYS and not prefix and isinstance(value, dict):
            out += [f"{key}.{k}" for k in value]
        else:
            out.append(prefix + key)
    return out


def validate_spec(spec: AlgoSpec, overrides: dict | None = None) -> None:
    """Check every key (and EMOS's/MOPPO's values) of a resolved algorithm before any run starts.

    Raises ``ValueError`` with one line: an unknown key names where it came from (``--set`` or
    configs/algorithms.toml) and the allowed keys; a bad value names the parameter and its rule.
    """
    allowed = allowed_keys(spec.algo)
    from_set = set()
    for name in (spec.algo, spec.key):
        from_set |= set(_flat_keys((overrides or {}).get(name, {})))
    sections = {"params": spec.params, "train": spec.train, "bench": spec.bench}
    for section, values in sections.items():
        for key in values:
            if key in allowed[section]:
                continue
            shown = key if section == "params" else f"{section}.{key}"
            where = f"--set {spec.key}.{shown}" if shown in from_set else "configs/algorithms.toml"
            label = "parameter" if section == "params" else f"{section} setting"
            keys = ", ".join(sorted(allowed[section])) or f"none (the {spec.algo} adapter takes no {section} settings)"
            raise ValueError(f"unknown {label} {shown!r} of {spec.key} ({where}); allowed: {keys}")
    if _SAME_KEYS_AS.get(spec.algo, spec.algo) in ("emos", "pgmorl"):
        _check_moppo_values(spec)


def _check_moppo_values(spec: AlgoSpec) -> None:
    """EMOS's own parameters and MOPPO's batch rule, checked without building an env."""
    import inspect

    from emos_plugin.config import check_moppo_batch

    if spec.algo == "pgmorl-frozen" and "learner" in spec.params:  # its members' learner, batch rule included
        from benchmarks.adapters.pgmorl_learner import resolve_learner

        resolve_learner("", spec.params, spec.key)
        return
    defaults = {k: p.default for k, p in inspect.signature(_algorithm_class(spec.algo).__init__).parameters.items()}
    value = {k: spec.params.get(k, defaults.get(k)) for k in ("num_envs", "steps_per_iteration", "num_minibatches")}
    try:
        if _SAME_KEYS_AS.get(spec.algo, spec.algo) == "emos":
            from emos_plugin.learner import check_stack_learner

            config, learner = emos_configs(spec)
            check_stack_learner(config.env_stack, learner)
        else:
            check_moppo_batch(**value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{spec.key}: {err}") from None


def emos_configs(spec: AlgoSpec, env_id: str = "") -> tuple:
    """(:class:`~emos_plugin.EMOSConfig`, :class:`~emos_plugin.learner.LearnerConfig`) that ``EMOS(env_id,
    **spec.params)`` resolves for an EMOS-family spec: its parameters over the code's defaults (preset, EMOSConfig
    fields, the preset's learner: the env's ``LEARNER_PRESETS`` entry unless the preset names one,
    ``emos_plugin.config.PRESET_LEARNERS``; ``env_id`` "" takes no entry). ``ValueError`` on a bad value."""
    import inspect

    from benchmarks.registry import adapters
    from emos_plugin.config import EMOSConfig, preset_config
    from emos_plugin.learner import LEGACY_ARGS, learner_for

    params = spec.params
    default_pop = inspect.signature(_algorithm_class(spec.algo).__init__).parameters["pop_size"].default
    config_keys = {f.name for f in fields(EMOSConfig)}
    preset = params.get("preset") or adapters()[spec.algo].default_preset
    config = preset_config(preset, params.get("pop_size", default_pop),
                           **{k: v for k, v in params.items() if k in config_keys and k != "pop_size"})
    learner = learner_for(env_id, params.get("learner"), preset=preset, **{k: params.get(k) for k in LEGACY_ARGS})
    return config, learner


def scheduled_params(spec: AlgoSpec, env_id: str) -> dict:
    """The parameters an EMOS-family spec, or a ``pgmorl-frozen`` one with a ``learner`` table, builds its agent
    with on ``env_id``: ``spec.params`` with the warm-up and generation counts of
    :func:`benchmarks.schedule.schedule_counts` (stated for 8,192-step iterations when the spec does not set the
    iteration size, rescaled to its learner's); other specs' unchanged. ``ValueError`` on a bad learner value."""
    from benchmarks.schedule import schedule_counts

    if _SAME_KEYS_AS.get(spec.algo, spec.algo) != "emos" and not (spec.algo == "pgmorl-frozen"
                                                                  and "learner" in spec.params):
        return dict(spec.params)
    if spec.algo == "pgmorl-frozen":
        return {**spec.params, **schedule_counts(spec.params, env_id)}
    from benchmarks.registry import adapters

    # the preset the adapter builds EMOS with, so the counts follow the preset's learner (PRESET_LEARNERS)
    preset = {"preset": spec.params.get("preset") or adapters()[spec.algo].default_preset}
    return {**spec.params, **schedule_counts({**spec.params, **preset}, env_id)}


SCHEDULE = "schedule"  # the section of a resolved configuration with the counts the agent is built with


def resolved_config(spec: AlgoSpec, env_id: str) -> dict:
    """``{"emos": EMOSConfig fields, "learner": LearnerConfig fields, "schedule": warm-up and generation
    iterations}`` of :func:`emos_configs` and :func:`scheduled_params` as plain JSON values (lists for tuples; a count
    left to the budget is None): the full configuration an EMOS-family spec trains with on ``env_id``."""
    from benchmarks.schedule import SCHEDULE_FIELDS

    config, learner = emos_configs(spec, env_id)
    params = scheduled_params(spec, env_id)
    schedule = {name: params.get(name) for name in SCHEDULE_FIELDS}
    return json.loads(json.dumps({"emos": config.to_dict(), "learner": learner.to_dict(), SCHEDULE: schedule}))


def resolved_changes(stored: dict, now: dict) -> list[str]:
    """``"SECTION.FIELD stored -> now"`` of every field that differs between two resolved configurations; an
    EMOS field the stored one lacks counts as what code before that field ran
    (:func:`emos_plugin.config.recorded_config`), any other missing field as absent."""
    from emos_plugin.config import recorded_config

    stored = {**stored, "emos": recorded_config(stored.get("emos", {}))}
    out = []
    for section in sorted(set(stored) | set(now)):
        old, new = stored.get(section, {}), now.get(section, {})
        for key in sorted(set(old) | set(new)):
            if key not in new or key not in old or old[key] != new[key]:
                shown = [repr(d[key]) if key in d else "(absent)" for d in (old, new)]
                out.append(f"{section}.{key} {shown[0]} -> {shown[1]}")
    return out


@dataclass(frozen=True)
class EnvProtocol:
    """Evaluation protocol of one env (same for every algorithm)."""

    env_id: str
    reward_dim: int
    ref_point: tuple
    gamma: float = 0.99
    num_episodes: int = 5
    num_eum_weights: int = 50
    num_conditioned_weights: int = 100
    num_conditioned_weights_intermediate: int | None = None  # fewer weights at non-final points (None: the same)
    eval_seed: int = 1000
    thesis_curves: str | None = None

    def to_dict(self) -> dict:
        """Plain dict (JSON)."""
        return asdict(self)


def env_reward_dim(env_id: str) -> int:
    """Reward dimension of an MO-Gymnasium env; ``ValueError`` naming --envs if unknown or not continuous."""
    import gymnasium as gym

    from emos_plugin.preflight import make_env

    env = make_env(env_id, "--envs")
    try:
        if not isinstance(env.action_space, gym.spaces.Box):
            raise ValueError(f"env {env_id!r} in --envs has a discrete action space; the benchmark needs continuous actions")
        return int(env.unwrapped.reward_space.shape[0])
    finally:
        env.close()


# Horizons (environment steps) at which every final evaluation also records how far the discounted returns of each
# episode's first H rewards lie from the full-length ones, besides the run's own eval_horizon (benchmarks.truncation).
# Not part of a run's identity: they change no result, only what the record reports.
TRUNCATION_HORIZONS = (300, 530, 600, 700)


PROTOCOL_KEYS = ("gamma", "num_episodes", "num_eum_weights", "num_conditioned_weights",
                 "num_conditioned_weights_intermediate", "eval_seed")


def parse_protocol(items: list[str] | None) -> dict:
    """``["num_conditioned_weights=20"]`` -> ``{"num_conditioned_weights": 20}``; keys checked."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or key not in PROTOCOL_KEYS:
            raise ValueError(f"--protocol expects KEY=VALUE with KEY one of {list(PROTOCOL_KEYS)}; got {item!r}")
        out[key] = parse_value(value)
        if not isinstance(out[key], (int, float)) or out[key] <= 0:
            raise ValueError(f"--protocol {key} must be a positive number; got {value!r}")
    return out


def resolve_env(env_id: str, ref_point: list[float] | None = None, config_dir: Path | None = None,
                reward_dim: int | None = None, protocol: dict | None = None) -> EnvProtocol:
    """The protocol of ``env_id``: defaults of [protocol], its [envs] section, ``protocol``, then ``ref_point``."""
    cfg = load_toml("envs", config_dir)
    proto = dict(cfg.get("protocol", {}))
    default_ref = float(proto.pop("default_ref_coordinate", -100.0))
    section = dict(cfg.get("envs", {}).get(env_id, {}))
    m = reward_dim if reward_dim is not None else env_reward_dim(env_id)
    ref = ref_point if ref_point is not None else section.pop("ref_point", [default_ref] * m)
    section.pop("ref_point", None)
    if len(ref) != m:
        raise ValueError(f"--ref-point has {len(ref)} coordinates but {env_id} has {m} objectives")
    return EnvProtocol(env_id=env_id, reward_dim=m, ref_point=tuple(float(x) for x in ref),
                       **{**proto, **section, **(protocol or {})})


def config_hash(*parts: Any) -> str:
    """Short stable hash of JSON-serialisable parts (run identity)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:8]
