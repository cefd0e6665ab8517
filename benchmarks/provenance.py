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
