"""Results directory: one JSON per run, tidy CSV tables, atomic writes, resume."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

EVAL_COLUMNS = ("run_id", "algo", "variant", "label", "env", "seed", "budget", "protocol", "global_step",
                "train_steps", "eval_steps", "train_seconds", "final", "num_candidates", "hypervolume", "eum", "sparsity", "cardinality", "front")
RUN_COLUMNS = ("run_id", "algo", "variant", "label", "env", "seed", "budget", "commit", "dirty", "status", "error",
               "global_step", "train_steps", "eval_steps", "train_seconds", "eval_seconds", "total_seconds", "steps_per_second",
               "peak_rss_mb", "load_1min_mean", "load_1min_max", "host", "command")


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and an atomic rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _csv_text(columns: Iterable[str], rows: Iterable[dict]) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: json.dumps(v) if isinstance(v, (list, dict)) else v for k, v in r.items()})
    return buf.getvalue()


def _lock_holder(f) -> str | None:
    """Take ``f``'s exclusive ``flock`` without waiting: None when taken, else the holder's pid as written in it."""
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        return f.read().strip() or "unknown"
    return None


@contextlib.contextmanager
def grid_lock(root: str | Path) -> Iterator[None]:
    """Hold ``ROOT/.grid.lock`` for one grid: an exclusive ``flock``, released when the holder ends, even by
    SIGKILL. ``ValueError`` naming ``--out`` and the holder's pid when another grid holds it (no lock where
    ``fcntl`` is missing)."""
    if fcntl is None:  # pragma: no cover - not POSIX
        yield
        return
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    f = open(root / ".grid.lock", "a+")
    holder = _lock_holder(f)
    if holder is not None:
        f.close()
        raise ValueError(f"--out {root} is in use by another grid (pid {holder}): wait for it to end, or give this "
                         "grid another folder (the reports read several folders)") from None
    try:
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        yield
    finally:
        f.close()


DRAIN_FILE = ".drain"


def request_drain(root: str | Path) -> Path:
    """Ask the grid running on ``root`` to start no new run (``ROOT/.drain``); its in-flight runs finish and
    are recorded, the queued ones stay for a resume. ``ValueError`` naming ``--out`` when no grid holds it."""
    root = Path(root)
    lock = root / ".grid.lock"
    if lock.exists():
        with open(lock, "a+") as f:
            holder = _lock_holder(f)
        if holder is not None:  # held: a grid is running
            atomic_write_text(root / DRAIN_FILE, holder)
            return root / DRAIN_FILE
    raise ValueError(f"--out {root}: no grid is running on this folder (nothing to drain)")


class ResultsStore:
    """``DIR/runs/RUN_ID.json`` per run; ``DIR/evaluations.csv`` (one row per run, evaluation point and
    protocol) and ``DIR/runs.csv`` (one row per run) rebuilt from them after every run."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self.runs_dir.mkdir(parents=True, exist_ok=True)

    @property
    def drain_file(self) -> Path:
        """``ROOT/.drain``: present while a drain of the running grid is requested (:func:`request_drain`)."""
        return self.root / DRAIN_FILE

    def drain_requested(self) -> bool:
        """True once :func:`request_drain` asked the grid on this folder to start no new run."""
        return self.drain_file.exists()

    def path(self, run_id: str) -> Path:
        """JSON file of a run."""
        return self.runs_dir / f"{run_id}.json"

    def load(self, run_id: str) -> dict | None:
        """Record of a run, or None."""
        p = self.path(run_id)
        return json.loads(p.read_text()) if p.exists() else None

    def records(self) -> list[dict]:
        """All run records, sorted by run id."""
        return [json.loads(p.read_text()) for p in sorted(self.runs_dir.glob("*.json"))]

    def is_finished(self, run_id: str) -> bool:
        """True when the run finished earlier (resume skips it; failed, timed-out and interrupted runs are retried)."""
        rec = self.load(run_id)
        return rec is not None and rec.get("status") == "finished"

    def save(self, record: dict) -> Path:
        """Write a run record and refresh the tables."""
        p = self.path(record["run_id"])
        atomic_write_text(p, json.dumps(record, indent=1, default=_json_default))
        self.write_tables()
        return p

    def write_tables(self) -> None:
        """Rebuild ``evaluations.csv`` and ``runs.csv`` from the run records."""
        evals, runs = [], []
        for rec in self.records():
            task = rec.get("task", {})
            algo = task.get("algo", {})
            runs.append({"run_id": rec["run_id"], "algo": algo.get("algo"), "variant": algo.get("variant"),
                         "label": task.get("label"), "env": task.get("env", {}).get("env_id"),
                         "seed": task.get("seed"), "budget": task.get("budget_tag"),
                         "commit": (rec.get("code") or {}).get("commit"), "dirty": (rec.get("code") or {}).get("dirty"),
                         **{k: rec.get(k) for k in RUN_COLUMNS[9:]}})
            if rec.get("status") == "finished":
                evals.extend(rec.get("evaluations", []))
        atomic_write_text(self.root / "evaluations.csv", _csv_text(EVAL_COLUMNS, evals))
        atomic_write_text(self.root / "runs.csv", _csv_text(RUN_COLUMNS, runs))


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)
