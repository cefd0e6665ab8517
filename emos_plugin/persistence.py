"""Checkpoints of an EMOS run: the payload (what is saved and restored), save, load, resume.

The payload holds the constructor arguments (PGMORL's and :class:`~emos_plugin.config.EMOSConfig`),
the class whose ``make_learner`` built the members (:func:`learner_source`; a checkpoint is loaded only
by a class of the same hook, :func:`check_learner`), every member's entry
(:meth:`emos_plugin.population.Member.to_state`: network, optimizer state, weight, step counter, normalizer moments, lineage root, evaluation seed), the evaluations,
per-episode returns and fitness, the Pareto archive (networks, observation statistics,
evaluations), the running moments of the training env's NormalizeObservation and MONormalizeReward
wrappers, the training progress (warm-up iterations done, generation, global step), the history,
the random states (the operators' and each learner's numpy generator, torch, Python) and the
package versions. Restoring all of it makes a resumed run continue exactly as the uninterrupted one.

The file itself (plain values only, seal, atomic write, refusal of pickles, structure check) is
:mod:`emos_plugin.checkpoint_files`'s; its names are re-exported here. Restoring compares the payload
with ``state_dict`` of the freshly built EMOS it is restored into (:func:`check_structure`), so a
damaged or hand-edited file is refused with one line naming the key, before anything is loaded or
re-saved. This module never imports EMOS: the run and its class come from the caller.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import random
from pathlib import Path
from typing import Any, Callable, Optional, Union

import gymnasium as gym
import numpy as np
import torch as th
from morl_baselines.single_policy.ser.mo_ppo import MOPPONet

from emos_plugin.checkpoint_files import (  # noqa: F401 (the file layer, re-exported)
    CHECKPOINT_FORMAT, FORMAT_VERSION, LATEST, SEAL_KEY, SEAL_VERSION, CheckpointError, PathLike,
    UnsafeCheckpointError, _kind, _np, _plain, atomic_torch_save, check_structure, describe_checkpoint,
    package_versions, read_checkpoint, remove_stale_temporaries, resolve_checkpoint, seal, verify_seal)
from emos_plugin.config import recorded_config
from emos_plugin.learner import LearnerConfig, LearnerNet, split_legacy
from emos_plugin.normalization import NormalizerState, ObservationStats

logger = logging.getLogger(__name__)

Run = Any  # an emos_plugin.emos.EMOS (or a subclass): only load_checkpoint builds one, from the caller's class
# Constructor arguments (learner fields as learner.NAME) whose change makes a checkpoint unusable for a run.
STRUCTURAL = ("env_id", "pop_size", "learner.num_envs", "learner.actor_hidden", "learner.critic_hidden",
               "learner.steps_per_iteration")
# The payload key naming the class whose make_learner built the members, and the value of EMOS's own (MOPPO members).
LEARNER_KEY = "make_learner"
DEFAULT_LEARNER = "emos_plugin.emos:EMOS"
# --------------------------------------------------------------------------- which learner built the members
def learner_source(cls: type) -> str:
    """``"module:qualname"`` of the class in ``cls``'s MRO that defines ``make_learner`` (the hook that built the
    members); :data:`DEFAULT_LEARNER` for EMOS and every subclass that keeps EMOS's hook."""
    for klass in cls.__mro__:
        if "make_learner" in vars(klass):
            return f"{klass.__module__}:{klass.__qualname__}"
    raise TypeError(f"{cls.__qualname__} has no make_learner: not an EMOS class")


def recorded_learner(ckpt: dict) -> str:
    """The learner a checkpoint's members were built by (``ckpt["make_learner"]``, a plain string; nothing is imported).

    Checkpoints written before the entry existed are read as :data:`DEFAULT_LEARNER`. The known limit: the
    ``make_learner`` hook is as old as format 3, so a format-3 file of a subclass with its own learner written
    before the entry is read as MOPPO's too (its networks then fail the structure check, or load as MOPPO's).
    """
    value = ckpt.get(LEARNER_KEY, DEFAULT_LEARNER)
    if not isinstance(value, str):
        raise CheckpointError(f"checkpoint key {LEARNER_KEY}: expected a string, found {_kind(value)}")
    return value


def check_learner(ckpt: dict, mine: str, loader: Optional[str] = None) -> None:
    """Refuse a checkpoint whose members another ``make_learner`` built than ``mine`` (:func:`learner_source` of the
    loading class ``loader``, default: ``mine``), before any network is built: its networks and learner state do
    not fit the loading class's. Raises :class:`CheckpointError` naming both and the class to load it with.

    A class defined in a script is recorded as ``"__main__:Name"``; it matches the same class name imported from a
    module (and a script's class matches a recorded module's), since the module name depends only on how it ran."""
    stored = recorded_learner(ckpt)
    if stored == mine:
        return
    (s_mod, _, s_name), (m_mod, _, m_name) = stored.partition(":"), mine.partition(":")
    if "__main__" in (s_mod, m_mod) and s_name == m_name:
        logger.info("checkpoint's learner %s taken as %s (same class name, one run as a script)", stored, mine)
        return
    name = s_name or stored
    raise CheckpointError(
        f"the checkpoint's members were built by {stored}.make_learner, but {loader or mine} builds them with "
        f"{mine}.make_learner (other networks and learner state); not loaded: load it with the class that wrote it "
        f"({name}.load(path), or train(resume=...) on a {name})")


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


def restore_learner_states(learners: list, states: Optional[list]) -> None:
    """Restore the learners' generator states (``random.learners``) in place; a file without them (format < 3, one generator shared by the
    operators and every learner) keeps the learners' generators derived from the seed, with a warning."""
    if states is None:
        logger.warning("checkpoint of format < 3 has no learner generators: the members' minibatch order continues "
                       "from generators derived from the seed, so the rest of the run differs from the original's")
        return
    for a, state in zip(learners, states):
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
def checkpoint_learner(ckpt: dict) -> LearnerConfig:
    """The learner a checkpoint was trained with; checkpoints without one (written before LearnerConfig)
    get their PGMORL-style arguments mapped onto it, the rest at today's defaults."""
    return split_legacy(ckpt["init_args"])[1]


def comparable_args(args: dict) -> dict:
    """Stored constructor arguments flat: the learner's fields as ``learner.FIELD`` (PGMORL-style ones mapped onto it)."""
    rest, learner = split_legacy(args)
    return {**rest, **{f"learner.{k}": v for k, v in learner.to_dict().items()}}


def _network(ckpt: dict, state: dict, template: Optional[th.nn.Module] = None) -> th.nn.Module:
    if template is None:
        sp = ckpt["spaces"]
        net = LearnerNet(tuple(sp["obs_shape"]), tuple(sp["action_shape"]), sp["reward_dim"], checkpoint_learner(ckpt))
    else:
        net = copy.deepcopy(template)
    net.load_state_dict(state)
    return net


def archive_entries(ckpt: dict, template: Optional[th.nn.Module] = None) -> list[dict]:
    """The archive of a checkpoint as dicts with ``network``, ``obs_stats``, ``evaluation`` and the rest.

    ``network`` is a MOPPONet (a :class:`~emos_plugin.learner.LearnerNet` of the checkpoint's learner), or a copy of
    ``template`` (a member's network of the run restoring it: another learner's networks) holding the stored state.
    """
    out = []
    for entry in ckpt["archive"]:
        e = dict(entry)
        e["network"] = _network(ckpt, entry["network"], template)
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


def saved_config(ckpt: dict) -> dict:
    """A checkpoint's EMOS configuration (``emos_config``), the fields younger than the file filled with the value
    its run had (:func:`emos_plugin.config.recorded_config`: e.g. ``env_stack`` "per-env"), so an older file fits."""
    saved = ckpt.get("emos_config") if isinstance(ckpt.get("emos_config"), dict) else {}
    return recorded_config(saved)


def run_differences(ckpt: dict, init: dict, config: Optional[dict], preset: Optional[str]) -> list[str]:
    """What differs between a checkpoint's run and a run of constructor arguments ``init`` (in the form of
    :func:`comparable_args`: the learner's fields as ``learner.FIELD``; only its keys are
    compared, beyond the sizes of ``STRUCTURAL``), EMOS configuration ``config`` and ``preset``.

    Returns one ``"NAME CHECKPOINT -> RUN"`` entry per difference (e.g. ``"seed 3 -> 4"``,
    ``"emos_config.member_normalizers False -> True"``); None for ``config``/``preset`` skips them.
    """
    theirs = comparable_args(ckpt["init_args"]) if isinstance(ckpt.get("init_args"), dict) else {}
    out = [f"{k} {theirs.get(k)!r} -> {v!r}" for k, v in init.items()
           if k not in STRUCTURAL and k != "device" and theirs.get(k) != v]
    if preset is not None and ckpt.get("preset", "thesis") != preset:
        out.append(f"preset {ckpt.get('preset', 'thesis')!r} -> {preset!r}")
    if config is not None:
        saved = saved_config(ckpt)
        out += [f"emos_config.{k} {saved.get(k)!r} -> {config.get(k)!r}" for k in sorted(set(saved) | set(config))
                if saved.get(k) != config.get(k)]
    return out


def check_env_stack(ckpt: dict, stack: str) -> None:
    """Refuse to continue a checkpoint on another training env stack than its own, even with changes allowed:
    its normalizer moments (one set per sub-env, or one pooled set) do not carry over. A checkpoint written
    without an ``env_stack`` entry ran "per-env" (:func:`~emos_plugin.config.recorded_config`).

    Raises :class:`CheckpointError` naming both stacks and the setting that resumes the checkpoint.
    """
    saved = recorded_config(ckpt["emos_config"] if isinstance(ckpt.get("emos_config"), dict) else {})["env_stack"]
    if saved != stack:
        why = (" (checkpoints without an env_stack entry, and those of runs started with the default before 'vector' "
               "became it, are 'per-env')" if saved == "per-env" else "")
        raise CheckpointError(
            f"the checkpoint trained on env_stack {saved!r}, this run on {stack!r}{why}; its normalizer moments do "
            f"not carry over to another stack, so this change cannot be allowed: resume it with env_stack={saved!r} "
            f"(emos train --env-stack {saved})")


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


def check_fits(reference: dict, ckpt: dict, allow_changes: bool = False) -> None:
    """A checkpoint payload fits the run whose own payload is ``reference``: members built by the same ``make_learner``
    (:func:`check_learner`), the same sizes and training env stack
    (:func:`check_env_stack`, even with ``allow_changes``), every key and shape of it (:func:`check_structure`) and
    (unless ``allow_changes``) the same settings (:func:`run_differences` finds none).

    Raises :class:`CheckpointError` naming the argument or key that differs.
    """
    check_learner(ckpt, reference[LEARNER_KEY])
    for key in ("init_args", "emos_config"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"checkpoint key {key} is missing" if key not in ckpt else
                                  f"checkpoint key {key}: expected a dict, found {_kind(ckpt[key])}")
    ckpt = {**ckpt, "emos_config": recorded_config(ckpt["emos_config"]),  # fields it predates: what it ran
            LEARNER_KEY: recorded_learner(ckpt)}
    mine, theirs = comparable_args(reference["init_args"]), comparable_args(ckpt["init_args"])
    bad = [k for k in STRUCTURAL if mine.get(k) != theirs.get(k)]
    if bad:
        raise CheckpointError("checkpoint does not fit this EMOS instance: " +
                              ", ".join(f"{k}={theirs.get(k)!r} (run: {mine.get(k)!r})" for k in bad))
    check_env_stack(ckpt, reference["emos_config"]["env_stack"])  # the stacks' moments differ in structure
    older = isinstance(ckpt.get("format_version"), int) and ckpt["format_version"] < FORMAT_VERSION
    check_structure(reference, {**ckpt, "emos_config": saved_config(ckpt)}, allow_missing=older)
    # a fresh run has no archive to compare with; its networks have the members' architecture
    for i, entry in enumerate(ckpt["archive"]):
        check_structure({"network": reference["members"][0]["network"]}, entry, f"archive[{i}]")
    refuse_or_log_differences(run_differences(ckpt, mine, reference["emos_config"], reference["preset"]), allow_changes)


def save_checkpoint(state: dict, path: PathLike) -> Path:
    """Write a run's payload (``EMOS.state_dict()``), sealed with its digest (:func:`seal`), to ``path`` atomically;
    returns the path."""
    return atomic_torch_save(seal(state), path)


def load_checkpoint(path: PathLike, cls: type, allow_unsealed: bool = False, **overrides: Any) -> Run:
    """Rebuild an instance of ``cls`` (:class:`~emos_plugin.emos.EMOS` or a subclass) from a checkpoint.

    ``overrides`` replace constructor arguments (e.g. ``log=True``, ``device``; a changed setting is
    logged); by default the loaded instance does not log to wandb (``log=False``). A checkpoint
    without a seal loads only with ``allow_unsealed``. A checkpoint whose members another class's
    ``make_learner`` built (:func:`recorded_learner`) is refused before ``cls`` is built
    (:func:`check_learner`): load it with the class that wrote it. This module never imports EMOS: the
    class comes from the caller (``EMOS.load``).
    """
    from emos_plugin.config import EMOSConfig

    ckpt = read_checkpoint(path, allow_unsealed)
    check_learner(ckpt, learner_source(cls), f"{cls.__module__}:{cls.__qualname__}")
    for key in ("init_args", "emos_config"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"checkpoint key {key} is missing or not a dict")
    known = {f.name for f in dataclasses.fields(EMOSConfig)}
    config = {k: v for k, v in saved_config(ckpt).items() if k in known and k != "pop_size"}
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
    agent.load_state_dict(ckpt, allow_changes=True)  # the overrides are the caller's explicit changes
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

    def step(self, state: Callable[[], dict], count: int, force: bool = False) -> Optional[Path]:
        """Save the payload ``state()`` if ``count`` is a multiple of ``every`` (or ``force``); returns the path written."""
        if self.directory is None or not (force or count % self.every == 0):
            return None
        payload = state()
        path = save_checkpoint(payload, self.path)
        logger.debug("checkpoint %s (step %d, generation %d)", path, payload["progress"]["global_step"],
                     payload["progress"]["generation"])
        return path


def checkpoint_to_resume(resume: Union[bool, PathLike, None], checkpoint_dir: Optional[PathLike],
                         allow_unsealed: bool = False) -> Optional[tuple[Path, dict]]:
    """The checkpoint ``train(resume=...)`` continues from, as (path, payload); None for a fresh run.

    ``resume=True`` continues from ``checkpoint_dir/latest.pt`` if it exists (else training starts
    fresh); a path continues from that file or folder and must exist; False/None does nothing (and warns
    that an existing ``latest.pt`` will be replaced). One without a seal is refused unless ``allow_unsealed``
    (:class:`CheckpointError`, one line); the run checks that it fits (``EMOS.load_state_dict``).
    """
    if resume is None or resume is False:
        if checkpoint_dir is not None and (Path(checkpoint_dir) / LATEST).is_file():
            logger.warning("%s will be replaced by this new run (it holds: %s); resume=True would continue it",
                           Path(checkpoint_dir) / LATEST, describe_checkpoint(checkpoint_dir))
        return None
    if resume is True:
        if checkpoint_dir is None:
            raise ValueError("resume=True needs checkpoint_dir (or pass the checkpoint path as resume)")
        path = Path(checkpoint_dir) / LATEST
        remove_stale_temporaries(path)
        if not path.is_file():
            logger.info("no checkpoint in %s yet; starting a fresh run", checkpoint_dir)
            return None
    else:
        path = resolve_checkpoint(resume)
    return path, read_checkpoint(path, allow_unsealed)
