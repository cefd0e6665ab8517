"""Benchmark configuration: algorithm hyperparameters, presets, variants and env protocol from configs/*.toml."""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass, field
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


def resolve_algo(name: str, preset: str | None = None, overrides: dict | None = None,
                 config_dir: Path | None = None) -> AlgoSpec:
    """Resolve an algorithm name of :mod:`benchmarks.registry` or ``BASE@VARIANT`` into an :class:`AlgoSpec`."""
    from benchmarks.registry import algorithm_names

    cfg = load_toml("algorithms", config_dir)
    variants = cfg.get("variants", {})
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
        if vparams.pop("base", base) != base:
            raise ValueError(f"variant {variant!r} is defined for another base algorithm than {base!r}")
    if preset is not None and preset not in cfg.get("presets", {}):
        raise ValueError(f"unknown --preset {preset!r}; known: {sorted(cfg.get('presets', {}))}")
    merged = _section(cfg, base, preset)
    merged = _merge(merged, vparams)
    overrides = overrides or {}
    merged = _merge(merged, overrides.get(base, {}))
    if variant:
        merged = _merge(merged, overrides.get(name, {}))
    train, bench = merged.pop("train", {}), merged.pop("bench", {})
    return AlgoSpec(base, variant, merged, train, bench)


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
    import mo_gymnasium as mo_gym

    try:
        env = mo_gym.make(env_id)
    except Exception as err:  # gymnasium raises several error types for unknown ids
        raise ValueError(f"unknown env {env_id!r} in --envs: {err}") from None
    try:
        if not isinstance(env.action_space, gym.spaces.Box):
            raise ValueError(f"env {env_id!r} in --envs has a discrete action space; the benchmark needs continuous actions")
        return int(env.unwrapped.reward_space.shape[0])
    finally:
        env.close()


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
