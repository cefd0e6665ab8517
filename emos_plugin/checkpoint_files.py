"""The checkpoint file layer: plain values, seals, atomic writes, refusal of pickles, structure checks.

A checkpoint is one ``torch.save`` file holding only tensors and plain Python values
(dict, list, tuple, str, int, float, bool, None; :func:`_plain` converts numpy). It is read back with
``torch.load(weights_only=True)``, so loading it never runs code; a file that would unpickle
Python objects is refused with :class:`UnsafeCheckpointError` (:func:`read_checkpoint`).

Files are written atomically (temporary file in the same folder, fsync, ``os.replace``:
:func:`atomic_torch_save`), so a kill at any moment leaves either the previous or the new file, never
a torn one; temporary files of killed writes are removed by the next write or resume
(:func:`remove_stale_temporaries`).

Every file is sealed: a ``seal`` entry holds a seal schema version and the sha256 of the payload and
of its parts (:func:`seal`); reading verifies it (:func:`verify_seal`). :func:`check_structure`
compares a payload's keys, tensor shapes and list lengths with a reference payload, so a damaged or
hand-edited file is refused with one line naming the key. This module knows nothing of EMOS: it is
given payloads and paths (:mod:`emos_plugin.persistence` builds and restores the payload).
"""

from __future__ import annotations

import fnmatch
import hashlib
import logging
import os
import pickle
import pickletools
import platform
import re
import zipfile
from importlib import metadata
from pathlib import Path
from typing import Any, Union

import numpy as np
import torch as th

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "emos-plugin/checkpoint"
FORMAT_VERSION = 3  # 2: per-member normalizers, origins, evaluation seeds, children, preset, step counters;
# 3: each member's learner generator (random.learners) apart from the operators' (random.numpy), and
#    init_args holds the learner configuration (``learner``) instead of PGMORL's MOPPO arguments
LATEST = "latest.pt"
PathLike = Union[str, os.PathLike]
_VERSIONED = ("emos-plugin", "morl-baselines", "mo-gymnasium", "gymnasium", "torch", "numpy", "mujoco")
SEAL_KEY = "seal"
SEAL_VERSION = 1  # schema of the seal (digest) around the payload; the payload's own is FORMAT_VERSION
# Entries not compared with the reference structure: informational, or filled with defaults by torch.
# init_args is checked by persistence.check_fits (sizes) and the constructor (values); older files hold PGMORL's arguments.
# Settings are compared by value (persistence.run_differences), not by kind here: eval_horizon is None or a number.
_UNCHECKED = ("versions", "timings", "members[*].optimizer.param_groups", "init_args.*", "emos_config.eval_horizon")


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


def package_versions(names: tuple[str, ...] = _VERSIONED) -> dict:
    """Python's and the installed packages' versions (None for a package that is not installed)."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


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
