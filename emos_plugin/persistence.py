"""Checkpoints of an EMOS run: save, load, resume.

A checkpoint is one ``torch.save`` file holding only tensors and plain Python values
(dict, list, tuple, str, int, float, bool, None). It is read back with
``torch.load(weights_only=True)``, so loading it never runs code; a file that would
unpickle Python objects is refused with :class:`UnsafeCheckpointError`.

Contents: the constructor arguments (PGMORL's and :class:`~emos_plugin.config.EMOSConfig`), the
members' networks, optimizer states, weight vectors and step counters, the evaluations,
per-episode returns and fitness, the Pareto archive (networks, observation statistics,
evaluations), the running moments of every training sub-environment's NormalizeObservation
and MONormalizeReward wrappers, the training progress (warm-up iterations done, generation,
global step), the history, the random states (the operators' and each learner's numpy generator, torch,
Python) and the
package versions. Restoring all of it makes a resumed run continue exactly as the
uninterrupted one.

Files are written atomically (temporary file in the same folder, fsync, ``os.replace``),
so a kill at any moment leaves either the previous or the new checkpoint, never a torn one;
temporary files of killed writes are removed by the next write or resume.

Every file is sealed: a ``seal`` entry holds a seal schema version and the sha256 of
the payload and of its parts (:func:`seal`). Reading verifies it (:func:`verify_seal`) and
restoring compares the payload's keys, tensor shapes and list lengths with ``state_dict`` of the
freshly built EMOS it is restored into (:func:`check_structure`), so a damaged or hand-edited
file is refused with one line naming the key, before anything is loaded or re-saved.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import hashlib
import logging
import os
import pickle
import pickletools
import platform
import random
import re
import zipfile
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional, Union

import gymnasium as gym
import numpy as np
import torch as th
from morl_baselines.single_policy.ser.mo_ppo import MOPPONet

from emos_plugin.learner import LearnerConfig, LearnerNet, split_legacy
from emos_plugin.normalization import NormalizerState, ObservationStats

if TYPE_CHECKING:  # pragma: no cover
    from emos_plugin.emos import EMOS

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "emos-plugin/checkpoint"
FORMAT_VERSION = 3  # 2: per-member normalizers, origins, evaluation seeds, children, preset, step counters;
# 3: each member's learner generator (random.learners) apart from the operators' (random.numpy), and
#    init_args holds the learner configuration (``learner``) instead of PGMORL's MOPPO arguments
LATEST = "latest.pt"
PathLike = Union[str, os.PathLike]
_VERSIONED = ("emos-plugin", "morl-baselines", "mo-gymnasium", "gymnasium", "torch", "numpy", "mujoco")
# Constructor arguments (learner fields as learner.NAME) whose change makes a checkpoint unusable for a run.
_STRUCTURAL = ("env_id", "pop_size", "learner.num_envs", "learner.actor_hidden", "learner.critic_hidden",
               "learner.steps_per_iteration")
SEAL_KEY = "seal"
SEAL_VERSION = 1  # schema of the seal (digest) around the payload; the payload's own is FORMAT_VERSION
# Entries not compared with the reference structure: informational, or filled with defaults by torch.
# init_args is checked by _check_fits (sizes) and the constructor (values); older files hold PGMORL's arguments.
_UNCHECKED = ("versions", "timings", "members[*].optimizer.param_groups", "init_args.*")


class CheckpointError(ValueError):
    """A checkpoint file is missing, not an emos-plugin checkpoint, or does not fit the run."""


class UnsafeCheckpointError(CheckpointError):
    """The file would unpickle Python objects (code) and is refused."""


# --------------------------------------------------------------------------- plain conversion
def _plain(obj: Any, arrays: str = "tensor") -> Any:
    """Recursively convert to types ``torch.load(weights_only=True)`` accepts (numpy -> tensor or list)."""
    if isinstance(obj, th.Tensor):
        return obj.detach().cpu().clone()
    if isinstance(obj, np.ndarray):
        if arrays == "list":
            return obj.tolist()
        arr = obj.astype(np.int64) if obj.dtype.kind == "u" else obj
        return th.from_numpy(np.array(arr, copy=True, order="C"))  # keeps 0-d arrays 0-d
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {str(k) if not isinstance(k, (int, str)) else k: _plain(v, arrays) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        out = [_plain(v, arrays) for v in obj]
        return out if isinstance(obj, list) else tuple(out)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot store a {type(obj).__name__} in a checkpoint")


def _np(t: Any) -> np.ndarray:
    if isinstance(t, th.Tensor):
        return t.numpy()[()] if t.dim() == 0 else t.numpy().copy()  # 0-d -> numpy scalar, as RunningMeanStd has it
    return np.asarray(t)


# --------------------------------------------------------------------------- training env statistics
def env_statistics(vector_env: gym.vector.VectorEnv) -> list[dict]:
    """Running moments of every sub-environment's observation and reward normalizers (plain values)."""
    return _plain(NormalizerState.capture(vector_env).to_list())


def restore_env_statistics(vector_env: gym.vector.VectorEnv, stats: list[dict]) -> None:
    """Write saved running moments back into the training sub-environments' normalizers."""
    try:
        NormalizerState.from_list(stats).apply(vector_env)
    except ValueError as err:
        raise CheckpointError(f"checkpoint's training statistics do not fit the run: {err}") from None


def reward_scale(stats: list[dict]) -> np.ndarray:
    """Per-objective factor from MOPPO's normalized rewards back to raw rewards (see NormalizerState.reward_scale)."""
    return NormalizerState.from_list(stats).reward_scale()


# --------------------------------------------------------------------------- random states
def random_states(generator: np.random.Generator) -> dict:
    """States of the run's numpy generator (EMOS's operators), torch's CPU (and CUDA, when available) generators and Python's ``random``."""
    version, internal, gauss = random.getstate()
    cuda = [t.clone() for t in th.cuda.get_rng_state_all()] if th.cuda.is_available() else []
    return {"numpy": _plain(generator.bit_generator.state), "torch": th.get_rng_state().clone(), "torch_cuda": cuda,
            "python": [version, list(internal), gauss]}


def learner_states(agent: "EMOS") -> list[dict]:
    """States of the members' learner generators (MOPPO's ``np_random``, one per member)."""
    return [_plain(a.np_random.bit_generator.state) for a in agent.agents]


def restore_learner_states(agent: "EMOS", states: Optional[list]) -> None:
    """Restore :func:`learner_states` in place; a file without them (format < 3, one generator shared by the
    operators and every learner) keeps the learners' generators derived from the seed, with a warning."""
    if states is None:
        logger.warning("checkpoint of format < 3 has no learner generators: the members' minibatch order continues "
                       "from generators derived from the seed, so the rest of the run differs from the original's")
        return
    for a, state in zip(agent.agents, states):
        a.np_random.bit_generator.state = state


def restore_random_states(generator: np.random.Generator, states: dict) -> None:
    """Restore :func:`random_states` in place (the operators' generator object is kept)."""
    generator.bit_generator.state = states["numpy"]
    th.set_rng_state(states["torch"])
    cuda = states.get("torch_cuda") or []
    if cuda and th.cuda.is_available() and len(cuda) == th.cuda.device_count():
        th.cuda.set_rng_state_all(cuda)
    version, internal, gauss = states["python"]
    random.setstate((version, tuple(internal), gauss))


# --------------------------------------------------------------------------- EMOS <-> plain dict
def init_args(agent: "EMOS") -> dict:
    """Constructor arguments of ``agent`` as plain values (everything but logging/display); the learner's
    settings are its ``learner`` (:meth:`LearnerConfig.to_dict`), warm-up / generation lengths as given
    (None: derived from the budget)."""
    warmup, evolutionary = getattr(agent, "_schedule_given", (agent.warmup_iterations, agent.evolutionary_iterations))
    return {
        "env_id": agent.env_id, "origin": np.asarray(agent.origin, dtype=float).tolist(),
        "pop_size": agent.pop_size, "warmup_iterations": warmup, "evolutionary_iterations": evolutionary,
        "num_weight_candidates": agent.num_weight_candidates, "num_performance_buffer": agent.num_performance_buffer,
        "performance_buffer_size": agent.performance_buffer_size, "min_weight": agent.min_weight,
        "max_weight": agent.max_weight, "delta_weight": agent.delta_weight, "sparsity_coef": agent.sparsity_coef,
        "gamma": agent.gamma, "seed": agent.seed, "device": str(agent.device), "learner": agent.learner.to_dict(),
    }


def checkpoint_learner(ckpt: dict) -> LearnerConfig:
    """The learner a checkpoint was trained with; checkpoints without one (written before LearnerConfig)
    get their PGMORL-style arguments mapped onto it, the rest at today's defaults."""
    return split_legacy(ckpt["init_args"])[1]


def comparable_args(args: dict) -> dict:
    """Stored constructor arguments flat: the learner's fields as ``learner.FIELD`` (PGMORL-style ones mapped onto it)."""
    rest, learner = split_legacy(args)
    return {**rest, **{f"learner.{k}": v for k, v in learner.to_dict().items()}}


def package_versions(names: tuple[str, ...] = _VERSIONED) -> dict:
    """Python's and the installed packages' versions (None for a package that is not installed)."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _archived_to_plain(policy: Any, evaluation: np.ndarray) -> dict:
    entry = {"network": policy.network.state_dict(), "obs_stats": _plain(policy.obs_stats.to_dict()),
             "evaluation": _plain(np.asarray(evaluation, dtype=np.float64))}
    for f in dataclasses.fields(policy):
        if f.name not in ("network", "obs_stats"):
            entry[f.name] = _plain(getattr(policy, f.name))
    return entry


def state_dict(agent: "EMOS") -> dict:
    """Everything needed to rebuild ``agent`` and resume its training, as plain values and tensors."""
    action_space = agent.action_space
    return {
        "format": CHECKPOINT_FORMAT, "format_version": FORMAT_VERSION, "versions": package_versions(),
        "init_args": init_args(agent), "emos_config": agent.config.to_dict(),
        "spaces": {"obs_shape": list(agent.observation_shape), "action_shape": list(action_space.shape),
                   "action_low": _plain(np.asarray(action_space.low)), "action_high": _plain(np.asarray(action_space.high)),
                   "reward_dim": int(agent.reward_dim)},
        "preset": agent.preset,
        "members": [{"network": a.networks.state_dict(), "optimizer": a.optimizer.state_dict(),
                     "weights": _plain(np.asarray(a.np_weights, dtype=np.float32)), "global_step": int(a.global_step),
                     "normalization": _plain(n.to_list()), "root": int(r), "eval_seed": int(s)}
                    for a, n, r, s in zip(agent.agents, agent.normalizers, agent.roots, agent.eval_seeds)],
        "evaluations": _plain(np.asarray(agent.evaluations, dtype=np.float64)),
        "episode_returns": _plain(np.asarray(agent.episode_returns, dtype=np.float64)),
        "fitness_values": _plain(np.asarray(agent.fitness_values, dtype=np.float64)),
        "novelty_values": _plain(getattr(agent, "novelty_values", None)),
        "omega": _plain(getattr(agent, "omega", None)),
        "archive": [_archived_to_plain(p, e) for p, e in zip(agent.archive.individuals, agent.archive.evaluations)],
        "env_statistics": env_statistics(agent.env),
        "children": _plain(agent.children, arrays="list"),
        "progress": {"global_step": int(agent.global_step), "generation": int(agent.generation),
                     "warmup_done": int(getattr(agent, "warmup_done", 0)), "eval_steps": int(agent.eval_steps),
                     "train_iterations": int(agent.train_iterations), "evaluations_done": int(agent.evaluations_done),
                     "total_timesteps": getattr(agent, "total_timesteps", None)},
        "history": _plain(agent.history, arrays="list"),
        "timings": _plain(getattr(agent, "timings", None)),
        "random": {**random_states(agent.np_random), "learners": learner_states(agent)},
    }


def _network(ckpt: dict, state: dict) -> MOPPONet:
    sp = ckpt["spaces"]
    net = LearnerNet(tuple(sp["obs_shape"]), tuple(sp["action_shape"]), sp["reward_dim"], checkpoint_learner(ckpt))
    net.load_state_dict(state)
    return net


def archive_entries(ckpt: dict) -> list[dict]:
    """The archive of a checkpoint as dicts with ``network`` (a MOPPONet), ``obs_stats``, ``evaluation`` and the rest."""
    out = []
    for entry in ckpt["archive"]:
        e = dict(entry)
        e["network"] = _network(ckpt, entry["network"])
        e["obs_stats"] = ObservationStats(**{k: (_np(v) if isinstance(v, th.Tensor) else v)
                                             for k, v in entry["obs_stats"].items()})
        e["evaluation"] = _np(entry["evaluation"])
        out.append(e)
    return out


def member_networks(ckpt: dict) -> list[MOPPONet]:
    """The population's networks of a checkpoint (in member order)."""
    return [_network(ckpt, m["network"]) for m in ckpt["members"]]


def pooled_obs_stats(ckpt: dict) -> ObservationStats:
    """Pooled training observation statistics of a checkpoint's training env (the same pooling as ``EMOS.obs_stats``)."""
    return checkpoint_learner(ckpt).obs_stats(NormalizerState.from_list(ckpt["env_statistics"]))


def member_normalizer_states(ckpt: dict) -> list[NormalizerState]:
    """Each member's normalizer moments in a checkpoint, as ``EMOS.member_normalizer`` gives them: its own with
    ``member_normalizers``, else the shared training statistics (``env_statistics``; also for files whose members
    hold stale copies)."""
    own = bool(ckpt["emos_config"].get("member_normalizers", False))
    shared = NormalizerState.from_list(ckpt["env_statistics"])
    return [NormalizerState.from_list(m["normalization"]) if own and "normalization" in m else shared.copy()
            for m in ckpt["members"]]


def member_obs_stats(ckpt: dict) -> list[ObservationStats]:
    """Each member's own frozen observation statistics (the shared ones for a run without member normalizers)."""
    learner = checkpoint_learner(ckpt)
    return [learner.obs_stats(n) for n in member_normalizer_states(ckpt)]


def run_differences(ckpt: dict, init: dict, config: Optional[dict], preset: Optional[str]) -> list[str]:
    """What differs between a checkpoint's run and a run of constructor arguments ``init`` (in the form of
    :func:`comparable_args`: the learner's fields as ``learner.FIELD``; only its keys are
    compared, beyond the sizes of ``_STRUCTURAL``), EMOS configuration ``config`` and ``preset``.

    Returns one ``"NAME CHECKPOINT -> RUN"`` entry per difference (e.g. ``"seed 3 -> 4"``,
    ``"emos_config.member_normalizers False -> True"``); None for ``config``/``preset`` skips them.
    """
    theirs = comparable_args(ckpt["init_args"]) if isinstance(ckpt.get("init_args"), dict) else {}
    out = [f"{k} {theirs.get(k)!r} -> {v!r}" for k, v in init.items()
           if k not in _STRUCTURAL and k != "device" and theirs.get(k) != v]
    if preset is not None and ckpt.get("preset", "thesis") != preset:
        out.append(f"preset {ckpt.get('preset', 'thesis')!r} -> {preset!r}")
    if config is not None:
        saved = ckpt.get("emos_config") if isinstance(ckpt.get("emos_config"), dict) else {}
        out += [f"emos_config.{k} {saved.get(k)!r} -> {config.get(k)!r}" for k in sorted(set(saved) | set(config))
                if saved.get(k) != config.get(k)]
    return out


def refuse_or_log_differences(differences: list[str], allow_changes: bool) -> None:
    """Refuse a resume into a different run (one line naming every difference) unless ``allow_changes``; then log them."""
    if not differences:
        return
    if not allow_changes:
        raise CheckpointError(
            "the checkpoint is of a different run (checkpoint -> this run: " + ", ".join(differences) + "); refused: "
            "resume with the checkpoint's settings, or allow the change explicitly (train(resume_changes=True); "
            "emos train --allow-config-change)")
    logger.warning("resuming with changed settings (checkpoint -> this run): %s", ", ".join(differences))


def _check_fits(agent: "EMOS", ckpt: dict, allow_changes: bool = False) -> None:
    """The checkpoint was written by a run of the same sizes as ``agent``, with every key and shape of its state,
    and (unless ``allow_changes``) of the same settings: :func:`run_differences` finds none.

    The reference structure is ``state_dict(agent)`` (nothing is hard-coded), compared by
    :func:`check_structure`; raises :class:`CheckpointError` naming the argument or key that differs.
    """
    for key in ("init_args", "emos_config"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"checkpoint key {key} is missing" if key not in ckpt else
                                  f"checkpoint key {key}: expected a dict, found {_kind(ckpt[key])}")
    mine, theirs = comparable_args(init_args(agent)), comparable_args(ckpt["init_args"])
    bad = [k for k in _STRUCTURAL if mine.get(k) != theirs.get(k)]
    if bad:
        raise CheckpointError("checkpoint does not fit this EMOS instance: " +
                              ", ".join(f"{k}={theirs.get(k)!r} (run: {mine.get(k)!r})" for k in bad))
    older = isinstance(ckpt.get("format_version"), int) and ckpt["format_version"] < FORMAT_VERSION
    reference = state_dict(agent)
    check_structure(reference, ckpt, allow_missing=older)
    # a fresh run has no archive to compare with; its networks have the members' architecture
    for i, entry in enumerate(ckpt["archive"]):
        check_structure({"network": reference["members"][0]["network"]}, entry, f"archive[{i}]")
    refuse_or_log_differences(run_differences(ckpt, mine, agent.config.to_dict(), agent.preset), allow_changes)


def restore_state(agent: "EMOS", ckpt: dict, allow_changes: bool = False) -> None:
    """Load a checkpoint's state (read by :func:`read_checkpoint`) into a compatible ``agent`` in place.

    A checkpoint of other settings (seed, preset, EMOS configuration, constructor arguments) is refused
    with :class:`CheckpointError` unless ``allow_changes`` (then the differences are logged).
    """
    ArchivedPolicy = type(agent).archived_policy_class
    _check_fits(agent, ckpt, allow_changes)
    for a, m in zip(agent.agents, ckpt["members"]):
        a.networks.load_state_dict(m["network"])
        a.optimizer = th.optim.Adam(a.networks.parameters(), lr=agent.learning_rate, eps=1e-5)
        a.optimizer.load_state_dict(m["optimizer"])
        agent._set_weight(a, _np(m["weights"]))
        a.global_step = m["global_step"]
    agent.evaluations = _np(ckpt["evaluations"])
    agent.episode_returns = _np(ckpt["episode_returns"])
    agent.fitness_values = _np(ckpt["fitness_values"])
    if ckpt.get("novelty_values") is not None:
        agent.novelty_values = _np(ckpt["novelty_values"])
    if ckpt.get("omega") is not None:
        agent.omega = ckpt["omega"]
    names = {f.name for f in dataclasses.fields(ArchivedPolicy)}
    agent.archive.individuals, agent.archive.evaluations = [], []
    for e in archive_entries(ckpt):
        kwargs = {k: (_np(v) if isinstance(v, th.Tensor) else v) for k, v in e.items() if k in names}
        agent.archive.individuals.append(ArchivedPolicy(**kwargs))
        agent.archive.evaluations.append(e["evaluation"])
    restore_env_statistics(agent.env, ckpt["env_statistics"])
    shared = NormalizerState.capture(agent.env)
    agent.normalizers = [NormalizerState.from_list(m["normalization"]) if "normalization" in m else shared.copy()
                         for m in ckpt["members"]]
    agent.roots = np.array([int(m.get("root", i)) for i, m in enumerate(ckpt["members"])])
    agent.eval_seeds = np.array([int(m.get("eval_seed", 0)) for m in ckpt["members"]], dtype=np.int64)
    agent.children = list(ckpt.get("children", []))
    prog = ckpt["progress"]
    agent.eval_steps = int(prog.get("eval_steps", 0))
    agent.train_iterations = int(prog.get("train_iterations", 0))
    agent.evaluations_done = int(prog.get("evaluations_done", 0))
    agent.global_step, agent.generation, agent.warmup_done = prog["global_step"], prog["generation"], prog["warmup_done"]
    if prog.get("total_timesteps") is not None:
        agent.total_timesteps = prog["total_timesteps"]
    agent.history = list(ckpt["history"])
    if ckpt.get("timings") is not None:
        agent.timings = dict(ckpt["timings"])
    restore_random_states(agent.np_random, ckpt["random"])
    restore_learner_states(agent, ckpt["random"].get("learners"))


# --------------------------------------------------------------------------- seal: digest and schema version
def _feed(h: "hashlib._Hash", obj: Any) -> None:
    """Feed a canonical encoding of a checkpoint value (types, keys in order, tensor dtype/shape/bytes) to ``h``."""
    if isinstance(obj, th.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(th.uint8).numpy().tobytes())
    elif isinstance(obj, dict):
        h.update(f"d{len(obj)}".encode())
        for k, v in obj.items():
            _feed(h, k)
            _feed(h, v)
    elif isinstance(obj, (list, tuple)):
        h.update(f"{'l' if isinstance(obj, list) else 't'}{len(obj)}".encode())
        for v in obj:
            _feed(h, v)
    elif isinstance(obj, str):
        data = obj.encode()
        h.update(f"s{len(data)}:".encode() + data)
    elif isinstance(obj, bool) or obj is None:
        h.update(f"b{obj!r}".encode())
    elif isinstance(obj, int):
        h.update(f"i{obj};".encode())
    elif isinstance(obj, float):
        h.update(f"f{obj.hex()};".encode())
    else:
        h.update(f"o{type(obj).__name__}:{obj!r};".encode())


def _digest(obj: Any) -> str:
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def _parts(payload: dict) -> dict[str, str]:
    """sha256 of every top-level entry of ``payload``, and of every child of a top-level dict or list.

    The finer map lets a damaged file be reported by the entry that changed (e.g. ``members[1]``).
    """
    out = {}
    for key, value in payload.items():
        if key == SEAL_KEY:
            continue
        if isinstance(value, dict) and value:
            out.update({f"{key}.{k}": _digest(v) for k, v in value.items()})
        elif isinstance(value, (list, tuple)) and value:
            out.update({f"{key}[{i}]": _digest(v) for i, v in enumerate(value)})
        else:
            out[str(key)] = _digest(value)
    return out


def seal(payload: dict) -> dict:
    """``payload`` with a ``seal`` entry: seal schema version, sha256 of the whole payload and of its parts.

    :func:`verify_seal` recomputes them when the file is read, so any change of the payload after
    it was written (a flipped byte in a tensor, an edited value, a removed key) is detected.
    """
    parts = _parts(payload)
    return {**payload, SEAL_KEY: {"schema_version": SEAL_VERSION, "algorithm": "sha256",
                                  "digest": _digest(parts), "parts": parts}}


def verify_seal(ckpt: dict, where: PathLike = "checkpoint", allow_unsealed: bool = False) -> dict:
    """Check and remove the ``seal`` of a checkpoint read from ``where``; returns the payload.

    Raises :class:`CheckpointError` (one line naming the first entries that differ) if the payload
    does not match its digest. A checkpoint without a seal (written before checkpoints were sealed,
    or with its seal removed) is refused unless ``allow_unsealed``; then it is returned with a
    warning: its contents cannot be verified.
    """
    payload = {k: v for k, v in ckpt.items() if k != SEAL_KEY}
    info = ckpt.get(SEAL_KEY)
    if info is None:
        if not allow_unsealed:
            raise CheckpointError(f"{where} has no seal (digest), so its contents cannot be verified; not loaded "
                                  f"(to load it anyway: allow_unsealed=True; emos: --allow-unsealed)")
        logger.warning("%s has no digest (written by an emos-plugin without checkpoint seals): its contents "
                       "cannot be verified", where)
        return payload
    if not isinstance(info, dict) or not isinstance(info.get("parts"), dict) or "digest" not in info:
        raise CheckpointError(f"{where} is damaged: its seal (digest) is unreadable; not loaded")
    if info.get("schema_version", 0) > SEAL_VERSION or info.get("algorithm") != "sha256":
        raise CheckpointError(f"{where} has seal schema {info.get('schema_version')!r} ({info.get('algorithm')!r}); "
                              f"this emos-plugin reads sha256 seals up to schema {SEAL_VERSION} (upgrade emos-plugin)")
    stored, parts = info["parts"], _parts(payload)
    if stored == parts and info["digest"] == _digest(parts):
        return payload
    bad = [k for k in parts if stored.get(k) != parts[k]] + [f"{k} (missing)" for k in stored if k not in parts]
    shown = ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
    raise CheckpointError(f"{where} is damaged: the contents of {shown or 'its seal'} differ from the digest written "
                          f"with the file; not loaded (resume from another copy or start a new run)")


# --------------------------------------------------------------------------- structure check
def _shape(t: th.Tensor) -> str:
    return str(tuple(t.shape))


def _kind(obj: Any) -> str:
    if isinstance(obj, th.Tensor):
        return f"a tensor of shape {_shape(obj)}"
    return {dict: "a dict", list: "a list", tuple: "a list", str: "a string", bool: "a bool", int: "a number",
            float: "a number", type(None): "None"}.get(type(obj), f"a {type(obj).__name__}")


def check_structure(expected: Any, actual: Any, path: str = "", *, allow_missing: bool = False) -> None:
    """Compare a checkpoint's nested structure with a reference (``state_dict`` of a fresh, same-sized EMOS).

    Dicts must hold every key of the reference (extra keys are allowed), tensors must have the
    reference's shape and dtype, lists the reference's length (an empty reference list, e.g. the
    archive of a fresh run, and a ``None`` reference accept anything), plain values the same kind.
    ``allow_missing`` accepts missing keys (a file of an older format, whose restore handles them).
    Paths matching :data:`_UNCHECKED` are skipped.

    Raises:
        CheckpointError: one line naming the first key that differs.
    """
    pattern = re.sub(r"\[\d+\]", "[*]", path)
    if expected is None or any(fnmatch.fnmatchcase(pattern, p) for p in _UNCHECKED):
        return
    where = path or "the checkpoint"
    if isinstance(expected, th.Tensor):
        if not isinstance(actual, th.Tensor) or actual.shape != expected.shape or actual.dtype != expected.dtype:
            found = f"{_kind(actual)}" + (f" ({actual.dtype})" if isinstance(actual, th.Tensor) else "")
            raise CheckpointError(f"checkpoint key {where}: expected a tensor of shape {_shape(expected)} "
                                  f"({expected.dtype}), found {found}")
    elif isinstance(expected, dict):
        if not isinstance(actual, dict):
            raise CheckpointError(f"checkpoint key {where}: expected a dict, found {_kind(actual)}")
        for key, value in expected.items():
            sub = f"{path}.{key}" if path else str(key)
            if key not in actual:
                if allow_missing:
                    logger.debug("checkpoint of an older format lacks %s", sub)
                    continue
                raise CheckpointError(f"checkpoint key {sub} is missing")
            check_structure(value, actual[key], sub, allow_missing=allow_missing)
    elif isinstance(expected, (list, tuple)):
        if not isinstance(actual, (list, tuple)):
            raise CheckpointError(f"checkpoint key {where}: expected a list, found {_kind(actual)}")
        if expected and len(actual) != len(expected):
            raise CheckpointError(f"checkpoint key {where}: expected {len(expected)} entries, found {len(actual)}")
        for i, (e, a) in enumerate(zip(expected, actual)):
            check_structure(e, a, f"{path}[{i}]", allow_missing=allow_missing)
    elif _kind(expected) != _kind(actual):
        raise CheckpointError(f"checkpoint key {where}: expected {_kind(expected)}, found {_kind(actual)}")


# --------------------------------------------------------------------------- files
def resolve_checkpoint(path: PathLike) -> Path:
    """A checkpoint file, or ``latest.pt`` inside a checkpoint folder; ``FileNotFoundError`` if none."""
    p = Path(path)
    if p.is_dir():
        p = p / LATEST
    if not p.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}" + (" (folder without latest.pt)" if Path(path).is_dir() else ""))
    return p


def _temporary(path: Path, pid: int) -> Path:
    return path.with_name(f".{path.name}.{pid}.tmp")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temporaries(path: PathLike) -> list[Path]:
    """Delete the temporary files (``.NAME.<pid>.tmp``) that killed writes of ``path`` left behind; returns them.

    A temporary file belongs to a dead write when its process no longer exists or is this one (a
    reused pid); one of another live process is kept.
    """
    path = Path(path)
    removed = []
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.(\d+)\.tmp$")
    try:
        names = os.listdir(path.parent)
    except OSError:  # no folder yet: nothing to clean
        return removed
    for name in names:
        match = pattern.match(name)
        if not match:
            continue
        pid = int(match.group(1))
        if pid != os.getpid() and _pid_alive(pid):
            continue
        try:
            (path.parent / name).unlink()
            removed.append(path.parent / name)
        except FileNotFoundError:
            pass
    if removed:
        logger.info("removed %d temporary file(s) of interrupted checkpoint writes in %s", len(removed), path.parent)
    return removed


def atomic_torch_save(obj: Any, path: PathLike) -> Path:
    """``torch.save`` to a temporary file in the same folder, fsync, then ``os.replace`` onto ``path``.

    Temporary files of earlier writes that were killed are removed first (:func:`remove_stale_temporaries`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    tmp = _temporary(path, os.getpid())
    try:
        with open(tmp, "wb") as f:
            th.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:  # pragma: no cover - folders cannot be fsynced on some file systems
        pass
    return path


def save_checkpoint(agent: "EMOS", path: PathLike) -> Path:
    """Write ``agent``'s full state, sealed with its digest (:func:`seal`), to ``path`` atomically; returns the path."""
    return atomic_torch_save(seal(state_dict(agent)), path)


_CODE_OPS = {"GLOBAL", "STACK_GLOBAL", "INST", "OBJ", "REDUCE", "NEWOBJ", "NEWOBJ_EX", "BUILD"}


def _pickle_kind(data: bytes) -> str:
    """What a pickle holds: ``code`` (it imports or calls Python objects), ``plain`` or ``damaged`` (not a pickle)."""
    try:
        ops = {op.name for op, _, _ in pickletools.genops(data)}
    except Exception:  # genops raises ValueError and others on garbage
        return "damaged"
    return "code" if ops & _CODE_OPS else "plain"


def _pickle_bytes(p: Path) -> bytes:
    """The pickle of a torch file: ``*/data.pkl`` of its zip archive, or the whole file."""
    if zipfile.is_zipfile(p):
        with zipfile.ZipFile(p) as z:
            name = next((n for n in z.namelist() if n.endswith("/data.pkl") or n == "data.pkl"), None)
            if name is None:
                return b""
            return z.read(name)
    return p.read_bytes()


def _not_a_checkpoint(p: Path, detail: str) -> CheckpointError:
    return CheckpointError(f"{p} is not an emos-plugin checkpoint, or it is damaged ({detail}); not loaded")


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0]}" if text else type(err).__name__


def read_checkpoint(path: PathLike, allow_unsealed: bool = False) -> dict:
    """Read a checkpoint with ``torch.load(weights_only=True)`` and verify its seal; returns the payload.

    A checkpoint without a seal is refused unless ``allow_unsealed`` (:func:`verify_seal`).

    Raises:
        FileNotFoundError: nothing at ``path``.
        UnsafeCheckpointError: the file would unpickle Python objects (it is not loaded).
        CheckpointError: the file is not an emos-plugin checkpoint, is damaged (unreadable, or its
            contents differ from the digest written with it) or of a newer format; one line.
    """
    p = resolve_checkpoint(path)
    try:
        ckpt = th.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        try:
            kind = _pickle_kind(_pickle_bytes(p))
        except Exception as inner:  # a damaged zip archive (bad CRC, truncated)
            raise _not_a_checkpoint(p, _first_line(inner)) from None
        if kind != "code":
            raise _not_a_checkpoint(p, "not a readable torch file") from None
        raise UnsafeCheckpointError(
            f"refusing to load {p}: it would unpickle Python objects, which can run arbitrary code. "
            f"emos-plugin checkpoints hold only tensors and plain values (torch.load weights_only=True). "
            f"Detail: {str(err).splitlines()[0]}") from None
    except Exception as err:  # torch raises RuntimeError, EOFError, OSError, ValueError, ... on damaged files
        raise _not_a_checkpoint(p, _first_line(err)) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{p} is not an emos-plugin checkpoint (no format tag {CHECKPOINT_FORMAT!r})")
    version = ckpt.get("format_version", 0)
    if not isinstance(version, int):
        raise CheckpointError(f"{p} is damaged: format_version is {_kind(version)}")
    if version > FORMAT_VERSION:
        raise CheckpointError(f"{p} has checkpoint format {version}; this emos-plugin reads up to "
                              f"{FORMAT_VERSION} (upgrade emos-plugin)")
    ckpt = verify_seal(ckpt, p, allow_unsealed)
    mine = package_versions()
    versions = ckpt.get("versions") if isinstance(ckpt.get("versions"), dict) else {}
    diff = {k: (v, mine.get(k)) for k, v in versions.items() if mine.get(k) != v}
    if diff:
        logger.info("checkpoint %s was written with other package versions (saved, installed): %s", p, diff)
    return ckpt


def describe_checkpoint(path: PathLike) -> str:
    """One line on the checkpoint at ``path``: env, global step, generation (or why it cannot be read)."""
    try:
        ckpt = read_checkpoint(path, allow_unsealed=True)  # described, not loaded
        env = ckpt["init_args"]["env_id"]
        prog = ckpt["progress"]
        return f"env {env}, step {int(prog['global_step']):,}, generation {int(prog['generation'])}"
    except (CheckpointError, FileNotFoundError) as err:
        return f"unreadable: {err}"
    except (KeyError, TypeError, ValueError) as err:
        return f"unreadable: missing or bad key {err}"


def load_checkpoint(path: PathLike, cls: type, allow_unsealed: bool = False, **overrides: Any) -> "EMOS":
    """Rebuild an instance of ``cls`` (:class:`~emos_plugin.emos.EMOS` or a subclass) from a checkpoint.

    ``overrides`` replace constructor arguments (e.g. ``log=True``, ``device``; a changed setting is
    logged); by default the loaded instance does not log to wandb (``log=False``). A checkpoint
    without a seal loads only with ``allow_unsealed``. This module never imports EMOS: the class
    comes from the caller (``EMOS.load``).
    """
    from emos_plugin.config import EMOSConfig

    ckpt = read_checkpoint(path, allow_unsealed)
    for key in ("init_args", "emos_config"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"checkpoint key {key} is missing or not a dict")
    known = {f.name for f in dataclasses.fields(EMOSConfig)}
    config = {k: v for k, v in ckpt["emos_config"].items() if k in known and k != "pop_size"}
    dropped = set(ckpt["emos_config"]) - known
    if dropped:
        logger.warning("ignoring EMOS parameters unknown to this version: %s", sorted(dropped))
    # Checkpoints written before presets existed ran what is now the "thesis" preset.
    rest, learner = split_legacy(ckpt["init_args"])  # a checkpoint without a learner: its arguments map onto one
    kwargs = {**rest, "learner": learner, "log": False, "preset": ckpt.get("preset", "thesis"), **config, **overrides}
    kwargs["origin"] = np.asarray(kwargs.get("origin"), dtype=np.float64) if kwargs.get("origin") is not None else None
    try:
        agent = cls(**kwargs)
    except TypeError as err:  # missing or unknown constructor arguments in init_args
        raise CheckpointError(f"checkpoint key init_args does not fit {cls.__name__}: {err}") from None
    restore_state(agent, ckpt, allow_changes=True)  # the overrides are the caller's explicit changes
    return agent


class Checkpointer:
    """Writes ``latest.pt`` into ``directory`` every ``every`` warm-up iterations / generations (no-op without a folder)."""

    def __init__(self, directory: Optional[PathLike], every: int = 1):
        if isinstance(every, bool) or int(every) != every or every < 1:
            raise ValueError(f"checkpoint_every must be an integer >= 1; got {every!r}")
        self.directory = None if directory is None else Path(directory)
        self.every = int(every)

    @property
    def path(self) -> Optional[Path]:
        """The checkpoint file (``directory/latest.pt``), or None."""
        return None if self.directory is None else self.directory / LATEST

    def step(self, agent: "EMOS", count: int, force: bool = False) -> Optional[Path]:
        """Save if ``count`` is a multiple of ``every`` (or ``force``); returns the path written."""
        if self.directory is None or not (force or count % self.every == 0):
            return None
        path = save_checkpoint(agent, self.path)
        logger.debug("checkpoint %s (step %d, generation %d)", path, agent.global_step, agent.generation)
        return path


def resume_into(agent: "EMOS", resume: Union[bool, PathLike, None], checkpoint_dir: Optional[PathLike],
                allow_changes: bool = False, allow_unsealed: bool = False) -> bool:
    """Restore ``agent`` for ``train(resume=...)``; returns whether a checkpoint was loaded.

    ``resume=True`` continues from ``checkpoint_dir/latest.pt`` if it exists (else training starts
    fresh); a path continues from that file or folder and must exist; False/None does nothing.
    A checkpoint of other settings is refused unless ``allow_changes``, one without a seal unless
    ``allow_unsealed`` (:class:`CheckpointError`, one line).
    """
    if resume is None or resume is False:
        if checkpoint_dir is not None and (Path(checkpoint_dir) / LATEST).is_file():
            logger.warning("%s will be replaced by this new run (it holds: %s); resume=True would continue it",
                           Path(checkpoint_dir) / LATEST, describe_checkpoint(checkpoint_dir))
        return False
    if resume is True:
        if checkpoint_dir is None:
            raise ValueError("resume=True needs checkpoint_dir (or pass the checkpoint path as resume)")
        path = Path(checkpoint_dir) / LATEST
        remove_stale_temporaries(path)
        if not path.is_file():
            logger.info("no checkpoint in %s yet; starting a fresh run", checkpoint_dir)
            return False
    else:
        path = resolve_checkpoint(resume)
    restore_state(agent, read_checkpoint(path, allow_unsealed), allow_changes)
    logger.info("resumed from %s at step %d (generation %d, warm-up iterations %d)", path, agent.global_step,
                agent.generation, agent.warmup_done)
    return True
