"""Checkpoints of an EMOS run: save, load, resume (issue 4, section 2).

A checkpoint is one ``torch.save`` file holding only tensors and plain Python values
(dict, list, tuple, str, int, float, bool, None). It is read back with
``torch.load(weights_only=True)``, so loading it never runs code; a file that would
unpickle Python objects is refused with :class:`UnsafeCheckpointError`.

Contents: the constructor arguments (PGMORL's and :class:`~emos_plugin.config.EMOSConfig`), the
members' networks, optimizer states, weight vectors and step counters, the evaluations,
per-episode returns and fitness, the Pareto archive (networks, observation statistics,
evaluations), the running moments of every training sub-environment's NormalizeObservation
and MONormalizeReward wrappers, the training progress (warm-up iterations done, generation,
global step), the history, the random states (numpy generator, torch, Python) and the
package versions. Restoring all of it makes a resumed run continue exactly as the
uninterrupted one.

Files are written atomically (temporary file in the same folder, fsync, ``os.replace``),
so a kill at any moment leaves either the previous or the new checkpoint, never a torn one.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import pickle
import platform
import random
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional, Union

import gymnasium as gym
import numpy as np
import torch as th
from morl_baselines.single_policy.ser.mo_ppo import MOPPONet

from emos_plugin.normalization import NormalizerState, ObservationStats

if TYPE_CHECKING:  # pragma: no cover
    from emos_plugin.emos import EMOS

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "emos-plugin/checkpoint"
FORMAT_VERSION = 1
LATEST = "latest.pt"
PathLike = Union[str, os.PathLike]
_VERSIONED = ("emos-plugin", "morl-baselines", "mo-gymnasium", "gymnasium", "torch", "numpy", "mujoco")
# Constructor arguments whose change makes a checkpoint unusable for a given EMOS instance.
_STRUCTURAL = ("env_id", "pop_size", "num_envs", "net_arch", "steps_per_iteration")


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
    """States of the run's numpy generator, torch's CPU (and CUDA, when available) generators and Python's ``random``."""
    version, internal, gauss = random.getstate()
    cuda = [t.clone() for t in th.cuda.get_rng_state_all()] if th.cuda.is_available() else []
    return {"numpy": _plain(generator.bit_generator.state), "torch": th.get_rng_state().clone(), "torch_cuda": cuda,
            "python": [version, list(internal), gauss]}


def restore_random_states(generator: np.random.Generator, states: dict) -> None:
    """Restore :func:`random_states` in place (the generator object shared with the MOPPO members is kept)."""
    generator.bit_generator.state = states["numpy"]
    th.set_rng_state(states["torch"])
    cuda = states.get("torch_cuda") or []
    if cuda and th.cuda.is_available() and len(cuda) == th.cuda.device_count():
        th.cuda.set_rng_state_all(cuda)
    version, internal, gauss = states["python"]
    random.setstate((version, tuple(internal), gauss))


# --------------------------------------------------------------------------- EMOS <-> plain dict
def init_args(agent: "EMOS") -> dict:
    """PGMORL constructor arguments of ``agent`` as plain values (everything but logging/display)."""
    a0 = agent.agents[0]
    return {
        "env_id": agent.env_id, "origin": np.asarray(agent.origin, dtype=float).tolist(), "num_envs": agent.num_envs,
        "pop_size": agent.pop_size, "warmup_iterations": agent.warmup_iterations,
        "steps_per_iteration": agent.steps_per_iteration, "evolutionary_iterations": agent.evolutionary_iterations,
        "num_weight_candidates": agent.num_weight_candidates, "num_performance_buffer": agent.num_performance_buffer,
        "performance_buffer_size": agent.performance_buffer_size, "min_weight": agent.min_weight,
        "max_weight": agent.max_weight, "delta_weight": agent.delta_weight, "sparsity_coef": agent.sparsity_coef,
        "gamma": agent.gamma, "seed": agent.seed, "net_arch": list(agent.net_arch),
        "num_minibatches": a0.num_minibatches, "update_epochs": agent.update_epochs,
        "learning_rate": agent.learning_rate, "anneal_lr": agent.anneal_lr, "clip_coef": agent.clip_coef,
        "ent_coef": agent.ent_coef, "vf_coef": agent.vf_coef, "clip_vloss": agent.clip_vloss,
        "max_grad_norm": agent.max_grad_norm, "norm_adv": agent.norm_adv, "target_kl": agent.target_kl,
        "gae": agent.gae, "gae_lambda": agent.gae_lambda, "device": str(agent.device),
    }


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
        "random": random_states(agent.np_random),
    }


def _network(ckpt: dict, state: dict) -> MOPPONet:
    sp = ckpt["spaces"]
    net = MOPPONet(tuple(sp["obs_shape"]), tuple(sp["action_shape"]), sp["reward_dim"], list(ckpt["init_args"]["net_arch"]))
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
    return NormalizerState.from_list(ckpt["env_statistics"]).obs_stats()


def member_obs_stats(ckpt: dict) -> list[ObservationStats]:
    """Each member's own frozen observation statistics (the shared ones for a run without member normalizers)."""
    own = bool(ckpt["emos_config"].get("member_normalizers", False))
    return [NormalizerState.from_list(m["normalization"]).obs_stats() if own and "normalization" in m
            else pooled_obs_stats(ckpt) for m in ckpt["members"]]


def _check_fits(agent: "EMOS", ckpt: dict) -> None:
    mine, theirs = init_args(agent), ckpt["init_args"]
    bad = [k for k in _STRUCTURAL if mine.get(k) != theirs.get(k)]
    if bad:
        raise CheckpointError("checkpoint does not fit this EMOS instance: " +
                              ", ".join(f"{k}={theirs.get(k)!r} (run: {mine.get(k)!r})" for k in bad))
    other = [k for k in theirs if k not in _STRUCTURAL and k != "device" and mine.get(k) != theirs[k]]
    if agent.config.to_dict() != ckpt["emos_config"]:
        other.append("emos_config")
    if other:
        logger.warning("resuming with settings that differ from the checkpoint's: %s", other)


def restore_state(agent: "EMOS", ckpt: dict) -> None:
    """Load a checkpoint's state (read by :func:`read_checkpoint`) into a compatible ``agent`` in place."""
    ArchivedPolicy = type(agent).archived_policy_class
    _check_fits(agent, ckpt)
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


# --------------------------------------------------------------------------- files
def resolve_checkpoint(path: PathLike) -> Path:
    """A checkpoint file, or ``latest.pt`` inside a checkpoint folder; ``FileNotFoundError`` if none."""
    p = Path(path)
    if p.is_dir():
        p = p / LATEST
    if not p.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}" + (" (folder without latest.pt)" if Path(path).is_dir() else ""))
    return p


def atomic_torch_save(obj: Any, path: PathLike) -> Path:
    """``torch.save`` to a temporary file in the same folder, fsync, then ``os.replace`` onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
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
    """Write ``agent``'s full state to ``path`` atomically; returns the path."""
    return atomic_torch_save(state_dict(agent), path)


def read_checkpoint(path: PathLike) -> dict:
    """Read a checkpoint with ``torch.load(weights_only=True)``.

    Raises:
        FileNotFoundError: nothing at ``path``.
        UnsafeCheckpointError: the file would unpickle Python objects (it is not loaded).
        CheckpointError: the file is not an emos-plugin checkpoint or of a newer format.
    """
    p = resolve_checkpoint(path)
    try:
        ckpt = th.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise UnsafeCheckpointError(
            f"refusing to load {p}: it would unpickle Python objects, which can run arbitrary code. "
            f"emos-plugin checkpoints hold only tensors and plain values (torch.load weights_only=True). "
            f"Detail: {str(err).splitlines()[0]}") from None
    except (RuntimeError, EOFError, OSError) as err:
        raise CheckpointError(f"cannot read {p} as a torch checkpoint: {err}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{p} is not an emos-plugin checkpoint (no format tag {CHECKPOINT_FORMAT!r})")
    if ckpt.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(f"{p} has checkpoint format {ckpt['format_version']}; this emos-plugin reads up to "
                              f"{FORMAT_VERSION} (upgrade emos-plugin)")
    mine = package_versions()
    diff = {k: (v, mine.get(k)) for k, v in ckpt.get("versions", {}).items() if mine.get(k) != v}
    if diff:
        logger.info("checkpoint %s was written with other package versions (saved, installed): %s", p, diff)
    return ckpt


def load_checkpoint(path: PathLike, cls: type, **overrides: Any) -> "EMOS":
    """Rebuild an instance of ``cls`` (:class:`~emos_plugin.emos.EMOS` or a subclass) from a checkpoint.

    ``overrides`` replace constructor arguments (e.g. ``log=True``, ``device``); by default the
    loaded instance does not log to wandb (``log=False``). This module never imports EMOS: the
    class comes from the caller (``EMOS.load``).
    """
    from emos_plugin.config import EMOSConfig

    ckpt = read_checkpoint(path)
    known = {f.name for f in dataclasses.fields(EMOSConfig)}
    config = {k: v for k, v in ckpt["emos_config"].items() if k in known and k != "pop_size"}
    dropped = set(ckpt["emos_config"]) - known
    if dropped:
        logger.warning("ignoring EMOS parameters unknown to this version: %s", sorted(dropped))
    # Checkpoints written before presets existed ran what is now the "thesis" preset.
    kwargs = {**ckpt["init_args"], "log": False, "preset": ckpt.get("preset", "thesis"), **config, **overrides}
    kwargs["origin"] = np.asarray(kwargs["origin"], dtype=np.float64)
    agent = cls(**kwargs)
    restore_state(agent, ckpt)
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


def resume_into(agent: "EMOS", resume: Union[bool, PathLike, None], checkpoint_dir: Optional[PathLike]) -> bool:
    """Restore ``agent`` for ``train(resume=...)``; returns whether a checkpoint was loaded.

    ``resume=True`` continues from ``checkpoint_dir/latest.pt`` if it exists (else training starts
    fresh); a path continues from that file or folder and must exist; False/None does nothing.
    """
    if resume is None or resume is False:
        return False
    if resume is True:
        if checkpoint_dir is None:
            raise ValueError("resume=True needs checkpoint_dir (or pass the checkpoint path as resume)")
        path = Path(checkpoint_dir) / LATEST
        if not path.is_file():
            logger.info("no checkpoint in %s yet; starting a fresh run", checkpoint_dir)
            return False
    else:
        path = resolve_checkpoint(resume)
    restore_state(agent, read_checkpoint(path))
    logger.info("resumed from %s at step %d (generation %d, warm-up iterations %d)", path, agent.global_step,
                agent.generation, agent.warmup_done)
    return True
