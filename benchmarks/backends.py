"""Execution backends over a grid of runs: a local process pool, or a Ray cluster."""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Sequence

from tqdm.auto import tqdm

from benchmarks.runner import RunTask, run_one
from benchmarks.store import ResultsStore

logger = logging.getLogger(__name__)
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def _failed(task: RunTask, err: BaseException) -> dict:
    """Record of a run whose worker died (the run itself could not record its failure)."""
    return {"run_id": task.run_id, "task": task.to_dict(), "status": "failed", "evaluations": [],
            "error": f"worker crashed: {type(err).__name__}: {err}"}


def _init_worker(level: int = logging.INFO) -> None:
    """Pool worker start: one torch thread, the driver's log level."""
    import torch

    torch.set_num_threads(1)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s[%(process)d]: %(message)s")


def run_local(tasks: Sequence[RunTask], store: ResultsStore, workers: int | None = None,
              progress: bool = True) -> list[dict]:
    """Run ``tasks`` in a spawn process pool of ``workers`` (default: the CPU count) processes."""
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks))) if tasks else 1
    for var in THREAD_VARS:  # inherited by the spawned workers before they import torch
        os.environ[var] = "1"
    records = []
    bar = tqdm(total=len(tasks), desc="benchmark grid", unit="run", disable=not progress)
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_init_worker,
                             initargs=(logging.getLogger().getEffectiveLevel(),)) as pool:
        futures = {pool.submit(run_one, t): t for t in tasks}
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                rec = fut.result()
            except Exception as err:  # the worker process died (e.g. out of memory)
                rec = _failed(task, err)
            store.save(rec)
            records.append(rec)
            bar.set_postfix_str(f"{task.algo.label} {task.env.env_id} s{task.seed}: {rec['status']}")
            bar.update()
    bar.close()
    return records


def run_ray(tasks: Sequence[RunTask], store: ResultsStore, address: str | None = None,
            workers: int | None = None, progress: bool = True) -> list[dict]:
    """Run ``tasks`` as Ray tasks (1 CPU each) on the cluster at ``address``, or on a local Ray instance."""
    try:
        import ray
    except ImportError as err:  # pragma: no cover - ray is in the bench/dev extras
        raise ValueError("--backend ray needs ray: pip install 'emos-plugin[bench]'") from err
    started = not ray.is_initialized()
    if started:
        kwargs = {"address": address} if address else {"num_cpus": workers or os.cpu_count() or 1,
                                                         "include_dashboard": False}
        ray.init(log_to_driver=False, runtime_env={"env_vars": {v: "1" for v in THREAD_VARS}}, **kwargs)
    remote = ray.remote(num_cpus=1, max_retries=0)(run_one)
    refs = {remote.remote(t): t for t in tasks}
    records, pending = [], list(refs)
    bar = tqdm(total=len(tasks), desc="benchmark grid (ray)", unit="run", disable=not progress)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            task = refs[done[0]]
            try:
                rec = ray.get(done[0])
            except Exception as err:  # the Ray worker died
                rec = _failed(task, err)
            store.save(rec)
            records.append(rec)
            bar.update()
    finally:
        bar.close()
        if started:
            ray.shutdown()
    return records
