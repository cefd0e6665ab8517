"""The grid: results store, resume, failures recorded, local (one process per run) and Ray backends."""

import json
import logging
import os

import pandas as pd
import pytest

from benchmarks.cli import main
from benchmarks.store import ResultsStore, atomic_write_text

TINY = ["--preset", "tiny", "--envs", "mo-hopper-2d-v4", "--steps", "300", "--eval-every-steps", "150",
        "--protocol", "num_episodes=2", "--protocol", "num_conditioned_weights=6", "--protocol", "num_eum_weights=10",
        "--wandb-mode", "disabled", "--no-progress", "--workers", "2"]


def _records(out):
    return {r["run_id"]: r for r in ResultsStore(out).records()}


def test_failed_run_is_recorded_and_the_grid_goes_on(tmp_path):
    out = tmp_path / "res"
    # a valid setting that fails only when the run starts (bad keys and values are refused before the grid)
    rc = main(["run", "--algos", "emos", "capql", "--seeds", "0", "--out", str(out), "--set",
               "emos.warmup_iterations=1000", *TINY])
    assert rc == 1  # a failed run makes the command fail, after the whole grid ran
    recs = _records(out)
    status = {r["task"]["algo"]["algo"]: r["status"] for r in recs.values()}
    assert status == {"emos": "failed", "capql": "finished"}
    failed = next(r for r in recs.values() if r["status"] == "failed")
    assert "below EMOS's warm-up" in failed["error"]
    runs = pd.read_csv(out / "runs.csv")
    assert set(runs["status"]) == {"failed", "finished"} and runs["error"].notna().sum() == 1
    ev = pd.read_csv(out / "evaluations.csv")
    assert set(ev["algo"]) == {"capql"} and ev["final"].sum() == 1
    assert json.loads(ev["front"].iloc[-1])  # the front's points travel in the tidy table


def test_resume_skips_finished_runs_and_extends_the_grid(tmp_path, caplog):
    out = tmp_path / "res"
    assert main(["run", "--algos", "capql", "--seeds", "0", "--out", str(out), *TINY]) == 0
    first = _records(out)
    assert len(first) == 1
    (run_id, rec), = first.items()
    caplog.clear()
    caplog.set_level(logging.INFO, logger="benchmarks")
    assert main(["run", "--algos", "capql", "--seeds", "0", "1", "--out", str(out), *TINY]) == 0
    assert "2 runs in the grid, 1 already finished, 1 to run" in caplog.text
    second = _records(out)
    assert len(second) == 2
    assert second[run_id]["started"] == rec["started"]  # untouched, not re-run
    assert {r["task"]["seed"] for r in second.values()} == {0, 1}
    assert len(pd.read_csv(out / "runs.csv")) == 2


def test_ray_backend_on_a_local_instance(tmp_path):
    from benchmarks.backends import run_ray
    from benchmarks.cli import build_parser, build_tasks

    from benchmarks.runner import _wandb_marker, run_one

    args = build_parser().parse_args(["run", "--algos", "capql", "gpi-ls", "--out", str(tmp_path / "ray"), *TINY])
    tasks = build_tasks(args)
    store = ResultsStore(tmp_path / "ray")

    def leave_wandb_folder(task, name):  # what start_wandb leaves of a run that is killed
        folder = tmp_path / "ray" / name
        folder.mkdir(parents=True)
        _wandb_marker(task).write_text(str(folder))
        return folder

    earlier = leave_wandb_folder(tasks[0], "killed-earlier")

    def run_or_die(task):  # GPI-LS's worker dies after its wandb folder exists
        if task.algo.algo == "gpi-ls":
            leave_wandb_folder(task, "dies-now")
            os._exit(3)
        return run_one(task)

    records = run_ray(tasks, store, workers=2, progress=False, target=run_or_die)
    status = {r["task"]["algo"]["algo"]: r for r in records}
    assert status["capql"]["status"] == "finished"
    assert status["gpi-ls"]["status"] == "failed" and "worker crashed" in status["gpi-ls"]["error"]
    assert status["capql"]["pid"] != os.getpid()  # ran in a Ray worker process
    assert status["capql"]["niceness"] == os.nice(0)  # at the runner's priority, not Ray's +15
    assert set(_records(tmp_path / "ray")) == {t.run_id for t in tasks}
    assert not earlier.exists() and not (tmp_path / "ray" / "dies-now").exists()  # both incomplete folders removed
    assert not any(_wandb_marker(t).exists() for t in tasks)


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "a.json"
    atomic_write_text(target, "old")

    with pytest.raises(TypeError):
        atomic_write_text(target, 123)  # writing fails midway: the old content stays, no temp file left
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]
