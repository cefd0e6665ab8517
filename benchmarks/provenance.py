"""Which code produced a result: the project's git commit, whether the work tree differed, the command."""

from __future__ import annotations

import hashlib
import shlex
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(PROJECT_ROOT), *args], capture_output=True, timeout=30, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.decode(errors="replace")


@lru_cache(maxsize=1)
def code_version() -> dict:
    """``{"commit", "dirty", "diff_sha1", "tag"}`` of the project's git work tree.

    ``dirty``: tracked files differ from the commit (untracked files are not looked at, so a results
    folder inside the tree does not make it dirty); ``diff_sha1`` hashes ``git diff HEAD``, so two
    different uncommitted states get different tags. ``tag`` (the run-id part): ``COMMIT12`` or
    ``COMMIT12-dirty-DIFF8``; ``nogit`` outside a git checkout.
    """
    commit = (_git("rev-parse", "HEAD") or "").strip()
    if not commit:
        return {"commit": None, "dirty": None, "diff_sha1": None, "tag": "nogit"}
    diff = _git("diff", "HEAD", "--no-ext-diff", "--binary") or ""
    dirty = bool(diff.strip())
    digest = hashlib.sha1(diff.encode()).hexdigest() if dirty else None
    tag = commit[:12] + (f"-dirty-{digest[:8]}" if dirty else "")
    return {"commit": commit, "dirty": dirty, "diff_sha1": digest, "tag": tag}


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed: ``python -m benchmarks ARGS`` (shell-quoted) with this interpreter."""
    args = sys.argv[1:] if argv is None else list(argv)
    return shlex.join([sys.executable, "-m", "benchmarks", *args])


# Packages whose version can change a run's numbers (the simulator, the envs, the learners, the arithmetic).
STACK = ("mujoco", "mo-gymnasium", "gymnasium", "morl-baselines", "torch", "numpy")


def stack_versions(versions: dict) -> str:
    """A record's ``versions`` restricted to :data:`STACK`: ``"mujoco 4.1.0, mo-gymnasium 1.3.3, ..."``."""
    return ", ".join(f"{p} {versions[p]}" for p in STACK if versions.get(p)) or "not recorded"


def version_differences(a: dict, b: dict) -> list[str]:
    """Packages of :data:`STACK` at different versions in two records' ``versions``, as ``"mujoco 4.0.1 / 4.1.0"``
    (a package that either record does not name is not compared)."""
    return [f"{p} {a[p]} / {b[p]}" for p in STACK if a.get(p) and b.get(p) and a[p] != b[p]]
