"""Checks run before anything trains: env ids and output folders (shared by ``emos`` and ``python -m benchmarks``).

Each check raises ``ValueError`` with one line naming the command-line option, so that the
command lines print it and exit with code 2 instead of failing with a traceback after a
run's worth of training.
"""

from __future__ import annotations

import os
import re
from importlib import metadata
from pathlib import Path
from typing import Union

PathLike = Union[str, os.PathLike]
PROBE_BYTES = 4096  # written and fsynced: a full file system fails here, not after training
_BROAD_EXTRAS = ("all", "testing")


def _normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _extra_requirements(dist: str = "mo-gymnasium") -> dict[str, set[str]]:
    """``{extra: {normalized requirement names}}`` of an installed distribution (empty if not installed)."""
    try:
        requires = metadata.requires(dist) or []
    except metadata.PackageNotFoundError:  # pragma: no cover - mo-gymnasium is a dependency
        return {}
    out: dict[str, set[str]] = {}
    for req in requires:
        match = re.search(r"""extra\s*==\s*["']([^"']+)["']""", req)
        if match and match.group(1) not in _BROAD_EXTRAS:
            name = re.match(r"[A-Za-z0-9._-]+", req.strip())
            out.setdefault(match.group(1), set()).add(_normalize(name.group(0)) if name else "")
    return out


def missing_extra(env_id: str, err: BaseException) -> str | None:
    """The mo-gymnasium extra that provides what ``err`` (raised while making ``env_id``) misses, if one does.

    Looked up from the env's entry point (``mo_gymnasium.envs.<extra>...``), the missing module's
    name (a requirement of an extra) or the extra's name in the error message.
    """
    import gymnasium as gym

    extras = _extra_requirements()
    try:
        entry = str(gym.spec(env_id).entry_point)
    except Exception:  # an unregistered id has no entry point
        entry = ""
    parts = entry.split(":")[0].split(".")
    if len(parts) > 2 and parts[:2] == ["mo_gymnasium", "envs"] and parts[2] in extras:
        return parts[2]
    module = getattr(err, "name", None)
    if module:
        top = _normalize(module.split(".")[0])
        for extra, reqs in extras.items():
            if top in reqs:
                return extra
    text = str(err).lower()
    for extra in extras:
        if extra in text:
            return extra
    return None


def make_env(env_id: str, option: str = "--env"):
    """``mo_gym.make(env_id)``; ``ValueError`` (one line naming ``option``) if the id is unknown or a dependency is missing.

    An env whose dependencies are not installed names the pip command of the mo-gymnasium extra
    that installs them.
    """
    import gymnasium as gym
    import mo_gymnasium as mo_gym

    try:
        return mo_gym.make(env_id)
    except (gym.error.DependencyNotInstalled, ImportError) as err:
        extra = missing_extra(env_id, err)
        hint = f'pip install "mo-gymnasium[{extra}]"' if extra else "pip install the missing package"
        raise ValueError(f"env {env_id!r} in {option} needs a package that is not installed "
                         f"({_first_line(err)}); install it with: {hint}") from None
    except gym.error.Error as err:
        raise ValueError(f"unknown env {env_id!r} in {option}: {_first_line(err)}") from None
    except Exception as err:  # env constructors raise anything; one line is enough to act on
        raise ValueError(f"env {env_id!r} in {option} cannot be made: {type(err).__name__}: {_first_line(err)}") from None


def check_env_id(env_id: str, option: str = "--env") -> None:
    """Make and close ``env_id`` once (:func:`make_env`): a bad id fails before any folder is created."""
    make_env(env_id, option).close()


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def check_output_dir(path: PathLike, option: str) -> Path:
    """Create folder ``path`` (with parents) and test-write it; returns it.

    A probe file of :data:`PROBE_BYTES` bytes is written, fsynced and deleted, so a file in place
    of the folder (or of a parent), a read-only or a full location fails here with a
    ``ValueError`` naming ``option``, before anything is trained.
    """
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ValueError(f"{option} {folder}: cannot create the folder: a file of that name exists") from None
    except OSError as err:
        raise ValueError(f"{option} {folder}: cannot create the folder: {err.strerror or err}") from None
    probe = folder / f".emos-write-probe.{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, b"\0" * PROBE_BYTES)
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as err:
        raise ValueError(f"{option} {folder}: the folder is not writable: {err.strerror or err}") from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    return folder
