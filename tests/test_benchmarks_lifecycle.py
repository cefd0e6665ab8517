"""The runner's lifecycle: crashed and hung workers fail only their run; workers die with the runner;
SIGTERM records in-flight runs as interrupted; a killed grid resumes and loses only the runs in flight."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from benchmarks.backends import run_local
from benchmarks.store import ResultsStore

import lifecycle_targets
from benchmark_helpers import task

pytestmark = pytest.mark.slow  # real training runs and process kills: tens of seconds each

ROOT = Path(__file__).resolve().parents[1]
GRID = ["--algos", "capql", "--envs", "mo-hopper-2d-v4", "--preset", "tiny", "--protocol", "num_episodes=1",
        "--protocol", "num_conditioned_weights=3", "--protocol", "num_eum_weights=5", "--wandb-mode", "disabled",
        "--no-progress", "--workers", "1"]


def _runner(out: Path, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, WANDB_MODE="disabled", OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "benchmarks", "run", "--out", str(out), *GRID, *extra],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _workers_of(proc: subprocess.Popen, timeout: float = 120.0) -> list:
    """The runner's worker processes, once one has started its run."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        kids = []
        for p in psutil.Process(proc.pid).children(recursive=True):
            try:
                if "spawn_main" in " ".join(p.cmdline()):
                    kids.append(p)
            except psutil.NoSuchProcess:  # e.g. a short-lived helper that already ended
                pass
        if kids:
            return _remember(proc, kids)
        time.sleep(0.2)
    raise AssertionError("no worker started")


def _remember(proc: subprocess.Popen, kids: list) -> list:
    proc._workers = kids
    return kids


def _gone(procs: list, timeout: float = 15.0) -> bool:
    _, alive = psutil.wait_procs(procs, timeout=timeout)
    return not [p for p in alive if p.status() != psutil.STATUS_ZOMBIE]


def _cleanup(proc: subprocess.Popen) -> None:
    """Kill whatever the test's runner left (only when the test already failed)."""
    try:
        kids = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        kids = []
    for p in kids + getattr(proc, "_workers", []):
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _tiny(seed: int, **kw):
    return dataclasses.replace(task("capql", steps=200, every=100, seed=seed), **kw)


def test_a_worker_killed_by_a_signal_fails_only_its_run(tmp_path):
    store = ResultsStore(tmp_path)
    records = run_local([_tiny(0), _tiny(1), _tiny(2)], store, workers=2, progress=False,
                        target=lifecycle_targets.crash_on_seed_1)
    status = {r["task"]["seed"]: r["status"] for r in records}
    assert status == {0: "finished", 1: "failed", 2: "finished"}
    crashed = next(r for r in records if r["task"]["seed"] == 1)
    assert "killed by signal SIGSEGV" in crashed["error"]
    assert len(store.records()) == 3


def test_a_killed_run_leaves_no_wandb_folder_and_a_finished_one_keeps_its_own(tmp_path):
    store = ResultsStore(tmp_path / "grid")
    wandb_dir = tmp_path / "wb"
    wandb_dir.mkdir()
    tasks = [_tiny(s, wandb_mode="offline", wandb_dir=str(wandb_dir)) for s in (0, 1)]
    records = run_local(tasks, store, workers=1, progress=False, target=lifecycle_targets.open_wandb_then_die_on_seed_1)
    assert {r["task"]["seed"]: r["status"] for r in records} == {0: "finished", 1: "failed"}
    runs = sorted((wandb_dir / "wandb").glob("offline-run-*"))
    assert len(runs) == 1  # seed 0's; seed 1's half-written folder was removed with its run
    assert list(runs[0].glob("*.wandb")) and not list(wandb_dir.glob(".*.wandb-run*"))


def test_a_run_past_its_timeout_is_killed_and_recorded(tmp_path):
    store = ResultsStore(tmp_path)
    # the hanging run (seed 1) gets 0.25 min; the finishing one (seed 0) a limit no load reaches
    records = run_local([_tiny(1, timeout_minutes=0.25), _tiny(0, timeout_minutes=10)], store, workers=2,
                        progress=False, target=lifecycle_targets.hang_on_seed_1)
    status = {r["task"]["seed"]: r["status"] for r in records}
    assert status == {0: "finished", 1: "timeout"}
    hung = next(r for r in records if r["status"] == "timeout")
    assert "run timeout of 0.25 minutes" in hung["error"]
    assert 15 <= hung["total_seconds"] < 15 + 20  # killed at its limit, not when the other run ends
    assert [r["run_id"] for r in store.records() if r["status"] == "timeout"] == [hung["run_id"]]


def test_kill_9_of_the_runner_leaves_no_orphan_and_the_rerun_resumes(tmp_path):
    out = tmp_path / "grid"
    grid = ("--seeds", "0", "1", "--steps", "150")
    first = _runner(out, *grid)
    try:
        deadline = time.time() + 180
        while not ResultsStore(out).records() and time.time() < deadline:  # seed 0 finishes first
            time.sleep(0.1)
        workers = _workers_of(first)  # seed 1's worker, in flight
        first.kill()  # SIGKILL: the runner cannot clean up
        first.wait()
        assert _gone(workers), "a worker outlived the runner"
    finally:
        _cleanup(first)
    (done,) = ResultsStore(out).records()  # the in-flight run is lost, nothing else
    assert done["status"] == "finished" and done["task"]["seed"] == 0
    second = _runner(out, *grid)
    try:
        kids = _workers_of(second)
        assert second.wait(timeout=300) == 0, second.stderr.read().decode()[-3000:]
        assert _gone(kids, timeout=5)
    finally:
        _cleanup(second)
    assert "2 runs in the grid, 1 already finished, 1 to run" in second.stderr.read().decode()
    recs = {r["task"]["seed"]: r for r in ResultsStore(out).records()}
    assert sorted(recs) == [0, 1] and all(r["status"] == "finished" for r in recs.values())
    assert recs[0]["started"] == done["started"]  # kept, not re-run
    assert recs[1]["command"].endswith("--seeds 0 1 --steps 150")


SLOW_START = """
import sys
from benchmarks.backends import run_local
from benchmarks.store import ResultsStore
import lifecycle_targets
from benchmark_helpers import task
run_local([task("capql", steps=200, every=100)], ResultsStore(sys.argv[1]), workers=1, progress=False,
          target=lifecycle_targets.SlowToUnpickle())
"""


SLOW_POOL = """
import sys, time
from emos_plugin.workers import ProcessPool, WorkerSpec
import lifecycle_targets
spec = WorkerSpec("mo-hopper-2d-v4", 0, 0.99, "t", True, False, {"slow": lifecycle_targets.SlowToUnpickle()})
pool = ProcessPool(spec, 1)
pool._executor.submit(time.sleep, 60)
time.sleep(120)
"""


@pytest.mark.parametrize("script", [SLOW_START, SLOW_POOL], ids=["benchmark-runner", "emos-process-pool"])
def test_a_worker_still_loading_dies_with_its_parent(tmp_path, script):
    # the worker spends 30 s unpickling its target (the runner's) or its spec (EMOS's pool, workers > 1), as a
    # starved worker spends importing torch and MuJoCo; its death signal is armed before that, so a kill -9 of
    # the parent ends it at once
    env = dict(os.environ, WANDB_MODE="disabled", PYTHONPATH=os.pathsep.join([str(ROOT / "tests"), str(ROOT)]))
    parent = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], cwd=ROOT, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        workers = _workers_of(parent)
        time.sleep(2.0)
        assert all(w.is_running() for w in workers)  # still loading
        parent.kill()
        parent.wait()
        assert _gone(workers, timeout=5), "a worker still loading outlived its parent"
    finally:
        _cleanup(parent)
    assert not ResultsStore(tmp_path).records()


def test_the_spawn_entry_point_imports_only_the_standard_library():
    code = "import sys, emos_plugin.lifecycle; print(' '.join(sorted(sys.modules)))"
    loaded = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                            check=True).stdout.split()
    heavy = [m for m in loaded if m.split(".")[0] in {"torch", "numpy", "mujoco", "gymnasium", "benchmarks"}
             or (m.startswith("emos_plugin.") and m != "emos_plugin.lifecycle")]
    assert "emos_plugin.lifecycle" in loaded and not heavy


def test_sigterm_records_in_flight_runs_as_interrupted_and_resume_reruns_them(tmp_path):
    out = tmp_path / "grid"
    proc = _runner(out, "--seeds", "0", "--steps", "100000")
    try:
        workers = _workers_of(proc)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 128 + signal.SIGTERM
        assert _gone(workers, timeout=5)
    finally:
        _cleanup(proc)
    (rec,) = ResultsStore(out).records()
    assert rec["status"] == "interrupted" and "SIGTERM" in rec["error"]
    assert not ResultsStore(out).is_finished(rec["run_id"])  # a re-run runs it again
    assert json.loads((out / "runs" / f"{rec['run_id']}.json").read_text())["command"].endswith("--steps 100000")


def test_drain_lets_the_in_flight_run_finish_starts_no_new_one_and_the_rerun_resumes(tmp_path):
    from benchmarks.cli import main

    out = tmp_path / "grid"
    grid = ("--seeds", "0", "1", "--steps", "300")
    first = _runner(out, *grid)
    try:
        _workers_of(first)  # seed 0 in flight, seed 1 queued
        assert main(["drain", str(out)]) == 0
        assert first.wait(timeout=300) == 0
    finally:
        _cleanup(first)
    assert "1 queued runs not started" in first.stderr.read().decode()
    (done,) = ResultsStore(out).records()
    assert done["status"] == "finished" and done["task"]["seed"] == 0
    assert not (out / ".drain").exists()  # consumed: the next grid on the folder runs
    (out / ".drain").write_text("stale")  # as left by a grid that ended before it read the request
    second = _runner(out, *grid)
    try:
        assert second.wait(timeout=300) == 0
    finally:
        _cleanup(second)
    log = second.stderr.read().decode()
    assert "removing a stale drain request" in log and "2 runs in the grid, 1 already finished, 1 to run" in log
    assert sorted(r["task"]["seed"] for r in ResultsStore(out).records()) == [0, 1]
