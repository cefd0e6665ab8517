"""Execution backends over a grid of runs: one process per run on this machine, or a Ray cluster.

Local backend: every run is its own spawned process (at most ``workers`` at a time), so a worker that
crashes, even by a signal, fails only its own run; a run past its timeout is killed and recorded as
"timeout". Every worker dies with the runner (``PR_SET_PDEATHSIG`` on Linux, and a watchdog thread
polling the parent pid everywhere), armed before the worker imports anything heavy
(:mod:`emos_plugin.lifecycle`). Ctrl-C or SIGTERM stops the grid: the in-flight runs are killed and recorded
as "interrupted" (re-running the grid runs them again; finished runs are kept).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Callable, Sequence

from tqdm.auto import tqdm

from benchmarks.runner import RunTask, remove_wandb_leftovers, run_one
from benchmarks.store import ResultsStore
from emos_plugin import lifecycle
from emos_plugin.workers import init_ray

logger = logging.getLogger(__name__)
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
POLL_SECONDS = 0.5


class GridInterrupted(Exception):
    """The runner got SIGINT or SIGTERM; ``signum`` says which."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _stopped(task: RunTask, status: str, error: str, started: float | None = None) -> dict:
    """Record of a run that could not record itself (crashed, timed out, interrupted)."""
    now = time.time()
    return {"run_id": task.run_id, "task": task.to_dict(), "code": task.code, "command": task.command,
            "status": status, "evaluations": [], "error": error, "started": started, "finished": now,
            "total_seconds": None if started is None else now - started}


def _worker(conn: Connection, task: RunTask, level: int, target: Callable[[RunTask], dict]) -> None:
    """Body of a run's process (under :func:`emos_plugin.lifecycle.entry`): leave Ctrl-C to the runner, run, send
    the record back."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runner stops the grid and records this run
    import torch

    torch.set_num_threads(1)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s[%(process)d]: %(message)s")
    conn.send(target(task))
    conn.close()


@dataclass
class _Slot:
    task: RunTask
    proc: mp.Process
    conn: Connection
    started: float


def _kill(slot: _Slot) -> None:
    if slot.proc.is_alive():
        slot.proc.kill()
    slot.proc.join(10)
    slot.conn.close()
    remove_wandb_leftovers(slot.task)  # a killed run's wandb folder is incomplete; a rerun makes a new one


def _crashed(slot: _Slot) -> dict:
    slot.proc.join(30)
    code = slot.proc.exitcode
    how = f"killed by signal {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
    _kill(slot)
    return _stopped(slot.task, "failed", f"worker crashed: {how}", slot.started)


def _collect(slot: _Slot, timeout_s: float | None) -> dict | None:
    """The slot's record when its run ended (finished, crashed or past its timeout), else None."""
    if slot.conn.poll():  # a record, or end-of-file when the worker died
        try:
            rec = slot.conn.recv()
        except (EOFError, OSError):
            return _crashed(slot)
        slot.proc.join(30)
        _kill(slot)
        return rec
    if not slot.proc.is_alive():
        if slot.conn.poll():  # it sent its record and exited between the two checks
            return _collect(slot, timeout_s)
        return _crashed(slot)
    if timeout_s is not None and time.time() - slot.started > timeout_s:
        _kill(slot)
        return _stopped(slot.task, "timeout", f"killed after the run timeout of {timeout_s / 60:g} minutes",
                        slot.started)
    return None


def _drained(pending: list, store: ResultsStore) -> bool:
    """True (and ``pending`` emptied) once a drain of the grid was requested and runs are still queued."""
    if pending and store.drain_requested():
        logger.warning("drain requested: %d queued runs not started (re-run the same command to resume them)",
                       len(pending))
        pending.clear()
        return True
    return False


def run_local(tasks: Sequence[RunTask], store: ResultsStore, workers: int | None = None, progress: bool = True,
              target: Callable[[RunTask], dict] = run_one) -> list[dict]:
    """Run ``tasks``, each in its own spawned process, ``workers`` (default: the CPU count) at a time.

    ``target`` is the function a worker runs (``run_one``; tests pass others). Every record is saved
    as soon as its run ends. Once the store's drain is requested no new run starts (the in-flight ones
    finish). Raises :class:`GridInterrupted` on SIGINT/SIGTERM after recording the in-flight runs as
    "interrupted".
    """
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks))) if tasks else 1
    for var in THREAD_VARS:  # inherited by the spawned workers before they import torch
        os.environ[var] = "1"
    ctx = mp.get_context("spawn")
    level = logging.getLogger().getEffectiveLevel()
    pending, running, records = list(tasks), [], []
    bar = tqdm(total=len(tasks), desc="benchmark grid", unit="run", disable=not progress)

    def on_signal(signum, _frame):
        raise GridInterrupted(signum)
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def finish(slot: _Slot, rec: dict) -> None:
        store.save(rec)
        records.append(rec)
        bar.set_postfix_str(f"{slot.task.algo.label} {slot.task.env.env_id} s{slot.task.seed}: {rec['status']}")
        bar.update()
        if rec["status"] != "finished":
            logger.error("run %s %s: %s", rec["run_id"], rec["status"], rec.get("error"))
    try:
        while pending or running:
            _drained(pending, store)
            while pending and len(running) < workers:
                task = pending.pop(0)
                remove_wandb_leftovers(task)  # of an attempt killed with an earlier runner
                recv, send = ctx.Pipe(duplex=False)
                proc = lifecycle.process(ctx, _worker, (task, level, target), passed=(send,),
                                       name=f"bench-{task.run_id}")
                proc.start()
                send.close()
                running.append(_Slot(task, proc, recv, time.time()))
            if not running:
                break
            wait([s.conn for s in running] + [s.proc.sentinel for s in running], timeout=POLL_SECONDS)
            for slot in list(running):
                t = slot.task.timeout_minutes
                rec = _collect(slot, None if t is None else 60.0 * t)
                if rec is not None:
                    running.remove(slot)
                    finish(slot, rec)
    except GridInterrupted as err:
        for slot in running:
            _kill(slot)
            finish(slot, _stopped(slot.task, "interrupted", f"the runner got {err}", slot.started))
        running.clear()
        raise
    finally:
        for slot in running:  # an unexpected error in the runner: leave no worker behind
            _kill(slot)
        for s, handler in previous.items():
            signal.signal(s, handler)
        bar.close()
    return records


def run_ray(tasks: Sequence[RunTask], store: ResultsStore, address: str | None = None,
            workers: int | None = None, progress: bool = True, target: Callable = run_one) -> list[dict]:
    """Run ``tasks`` as Ray tasks (1 CPU each) on the cluster at ``address``, or on a local Ray instance,
    ``workers`` (default: the cluster's CPUs) submitted at a time; a drain stops submitting.

    ``target`` is the function a Ray task runs (``run_one``; tests pass others). The wandb folder of a run
    whose worker died, and of an earlier attempt killed before it, is removed as the process backend does (on
    this machine's file system: a remote node's folders stay there)."""
    try:
        import ray
    except ImportError as err:  # pragma: no cover - ray is in the bench/dev extras
        raise ValueError("--backend ray needs ray: pip install 'emos-plugin[bench]'") from err
    started = not ray.is_initialized()
    if started:
        kwargs = {} if address else {"num_cpus": workers or os.cpu_count() or 1}
        init_ray(address, runtime_env={"env_vars": {v: "1" for v in THREAD_VARS}}, **kwargs)
    remote = ray.remote(num_cpus=1, max_retries=0)(target)
    slots = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))  # submitted at a time, so a drain can stop
    queued, refs, records, pending = list(tasks), {}, [], []
    bar = tqdm(total=len(tasks), desc="benchmark grid (ray)", unit="run", disable=not progress)
    try:
        while queued or pending:
            _drained(queued, store)
            while queued and len(pending) < slots:
                task = queued.pop(0)
                remove_wandb_leftovers(task)  # of an attempt killed with an earlier runner
                ref = remote.remote(task)
                refs[ref] = task
                pending.append(ref)
            if not pending:
                break
            done, pending = ray.wait(pending, num_returns=1)
            task = refs[done[0]]
            try:
                rec = ray.get(done[0])
            except Exception as err:  # the Ray worker died
                remove_wandb_leftovers(task)  # its wandb folder is incomplete; a rerun makes a new one
                rec = _stopped(task, "failed", f"worker crashed: {type(err).__name__}: {err}")
            store.save(rec)
            records.append(rec)
            bar.update()
    finally:
        bar.close()
        if started:
            ray.shutdown()
    return records
