"""`emos train --checkpoint-dir/--resume`, `emos evaluate`, `emos run` on tiny budgets, and their bad arguments."""

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from emos_plugin.cli import main

TINY = ["--env", "mo-hopper-2d-v4", "--num-envs", "2", "--steps-per-iteration", "128", "--warmup-iterations", "1",
        "--evolutionary-iterations", "1", "--no-progress", "--wandb-mode", "disabled"]
WARMUP = 4 * 2 * 128  # pop_size 4 x num_envs x steps_per_iteration


def within_budget(step: int, budget: int) -> bool:
    """Real env steps: within the budget, short of it by at most the autoreset steps of a vector env."""
    return 0.8 * budget < step <= budget


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A tiny run interrupted after one generation (budget reached), then resumed to two."""
    root = tmp_path_factory.mktemp("cli")
    ckpt_dir = root / "ckpt"
    assert main(["train", *TINY, "--steps", str(WARMUP + 256), "--out", str(root / "a"),
                 "--checkpoint-dir", str(ckpt_dir)]) == 0
    first = torch.load(ckpt_dir / "latest.pt", weights_only=True)["progress"]
    assert first["generation"] == 1 and WARMUP < first["global_step"] <= WARMUP + 256  # real env steps
    assert main(["train", *TINY, "--steps", str(WARMUP + 512), "--out", str(root / "b"),
                 "--checkpoint-dir", str(ckpt_dir), "--resume"]) == 0
    return root, ckpt_dir


def test_train_resume_continues_from_checkpoint(checkpoint):
    root, ckpt_dir = checkpoint
    summary = json.loads((root / "b" / "summary.json").read_text())
    assert within_budget(summary["global_step"], WARMUP + 512) and summary["generations"] == 2
    ckpt = torch.load(ckpt_dir / "latest.pt", weights_only=True)
    assert ckpt["progress"]["generation"] == 2 and len(ckpt["history"]) == 4  # phase 0, phase 1, generations 1-2


def test_evaluate_writes_front_metrics_and_png(checkpoint, tmp_path):
    _, ckpt_dir = checkpoint
    out = tmp_path / "eval"
    assert main(["evaluate", str(ckpt_dir), "--env", "mo-hopper-2d-v4", "--episodes", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "evaluation.json").read_text())
    rows = list(csv.reader(open(out / "front.csv")))
    assert summary["cardinality"] == len(rows) - 1 == len(summary["front"]) >= 1
    assert np.isfinite(summary["hypervolume"]) and summary["hypervolume"] > 0 and np.isfinite(summary["eum"])
    assert len(summary["evaluations"]) == len(summary["stored_evaluations"])
    assert (out / "front.png").stat().st_size > 1000


def test_run_with_schedule_writes_plot_and_trace(checkpoint, tmp_path):
    _, ckpt_dir = checkpoint
    out = tmp_path / "run"
    assert main(["run", str(ckpt_dir / "latest.pt"), "--env", "mo-hopper-2d-v4", "--strategy", "critic",
                 "--schedule", "0:1,0;10:0,1", "--min-dwell", "2", "--members", "population", "--out", str(out)]) == 0
    summary = json.loads((out / "run.json").read_text())
    assert summary["steps"] == len(summary["acting"]) >= 1 and summary["strategy"] == "critic"
    assert all(0 <= i < 4 for i in summary["acting"]) and np.isfinite(summary["scalarized_return"])
    assert (out / "run.png").stat().st_size > 1000


@pytest.mark.parametrize("argv,message", [
    (["--strategy", "greedy", "--weights", "0.5,0.5"], "unknown strategy 'greedy'"),
    (["--weights", "0.5,0.3,0.2"], "weights must have length 2"),
    (["--weights", "0.8,0.3"], "weights must sum to 1"),
    (["--strategy", "preference"], "needs --weights or --schedule"),
    (["--schedule", "5:1,0"], "breakpoint at step 0"),
    (["--weights", "1,0", "--max-steps", "0"], "--max-steps must be >= 1"),
    (["--env", "mo-halfcheetah-v4", "--weights", "1,0"], "trained on mo-hopper-2d-v4, not mo-halfcheetah-v4"),
])
def test_run_bad_arguments(checkpoint, tmp_path, capsys, argv, message):
    _, ckpt_dir = checkpoint
    with pytest.raises(SystemExit) as err:
        main(["run", str(ckpt_dir), "--out", str(tmp_path / "r"), *argv])
    assert err.value.code == 2 and message in capsys.readouterr().err


def test_run_checks_the_whole_schedule_before_the_first_step(checkpoint, tmp_path, capsys):
    _, ckpt_dir = checkpoint
    with pytest.raises(SystemExit) as err:
        main(["run", str(ckpt_dir), "--schedule", "0:1,0;100:0.5", "--out", str(tmp_path / "r")])
    msg = capsys.readouterr().err
    assert err.value.code == 2 and "--schedule at step 100: weights must have length 2" in msg
    assert not (tmp_path / "r").exists()  # nothing ran


@pytest.mark.parametrize("command", [["evaluate"], ["run", "--weights", "0.5,0.5"]])
def test_unwritable_out_is_one_line_before_the_work(checkpoint, tmp_path, capsys, command):
    _, ckpt_dir = checkpoint
    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit) as err:
        main([command[0], str(ckpt_dir), *command[1:], "--out", str(tmp_path / "file" / "out")])
    msg = capsys.readouterr().err
    assert err.value.code == 2 and "--out " in msg and "Not a directory" in msg and len(msg.strip().splitlines()) == 1


@pytest.mark.parametrize("command", [["evaluate"], ["run", "--weights", "0.5,0.5"]])
def test_missing_checkpoint(tmp_path, capsys, command):
    with pytest.raises(SystemExit) as err:
        main([command[0], str(tmp_path / "nothing.pt"), *command[1:]])
    assert err.value.code == 2 and "no checkpoint at" in capsys.readouterr().err


def test_resume_needs_checkpoint_dir(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        main(["train", *TINY, "--steps", str(WARMUP), "--out", str(tmp_path / "r"), "--resume"])
    assert err.value.code == 2 and "--resume needs --checkpoint-dir" in capsys.readouterr().err


def _cli(args, **env):
    return subprocess.run([sys.executable, "-m", "emos_plugin.cli", *args], capture_output=True, text=True,
                          env={**os.environ, "WANDB_MODE": "disabled", **env}, timeout=300)


def _renders(gl):
    code = ("import mo_gymnasium as g; e = g.make('mo-hopper-2d-v4', render_mode='rgb_array'); e.reset(seed=0); "
            "assert e.render() is not None")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, env={**os.environ, "MUJOCO_GL": gl},
                          timeout=120).returncode == 0


def test_run_video_without_rendering_says_how_to_get_it(checkpoint, tmp_path):
    if _renders("osmesa"):
        pytest.skip("OSMesa rendering works here")
    _, ckpt_dir = checkpoint
    proc = _cli(["run", str(ckpt_dir), "--weights", "1,0", "--out", str(tmp_path / "r"), "--max-steps", "15",
                 "--video", str(tmp_path / "ep.mp4")], MUJOCO_GL="osmesa")
    assert proc.returncode == 1, proc.stderr
    assert "off-screen MuJoCo rendering is not available" in proc.stderr and "libosmesa6" in proc.stderr
    assert (tmp_path / "r" / "run.png").exists() and not (tmp_path / "ep.mp4").exists()  # the episode still ran


def test_run_video_with_egl(checkpoint, tmp_path):
    if not _renders("egl"):
        pytest.skip("no EGL off-screen rendering here")
    _, ckpt_dir = checkpoint
    proc = _cli(["run", str(ckpt_dir), "--weights", "0.5,0.5", "--out", str(tmp_path / "r"), "--max-steps", "15",
                 "--video", str(tmp_path / "ep.mp4")], MUJOCO_GL="egl")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "ep.mp4").stat().st_size > 1000 and "(15 frames)" in proc.stderr
