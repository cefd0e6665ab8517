"""A training process killed with SIGKILL resumes from its last checkpoint and finishes."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from emos_plugin import EMOS
from emos_plugin import persistence as P

KW = dict(seed=3, pop_size=3, num_envs=2, steps_per_iteration=64, warmup_iterations=3, evolutionary_iterations=1,
          num_minibatches=2, update_epochs=1, gamma=0.99, log=False, progress_bar=False, num_eval_episodes=1,
          child_finetune_iterations=0)
GENERATIONS = 4

CHILD = """
import json, sys, time
import numpy as np, torch
torch.set_num_threads(1)
from emos_plugin import EMOS
kw, ckpt_dir, progress, total = json.loads(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4])
agent = EMOS("mo-hopper-2d-v4", **kw)

def record(a):
    with open(progress, "a") as f:
        f.write(json.dumps([a.global_step, a.generation, a.warmup_done]) + "\\n")
    time.sleep(0.3)  # slow enough that the parent can kill mid-run

agent.train(total, ref_point=np.array([-100.0, -100.0]), checkpoint_dir=ckpt_dir, callback=record)
"""


def _kill_after(child: subprocess.Popen, progress, lines: int, seconds: float) -> None:
    """SIGKILL ``child`` once ``progress`` has ``lines`` lines (it must still be running then)."""
    try:
        deadline = time.time() + seconds
        while time.time() < deadline and child.poll() is None:
            if progress.exists() and len(progress.read_text().splitlines()) >= lines:
                break
            time.sleep(0.05)
        assert child.poll() is None, f"child ended before the kill: {child.stderr.read().decode()[-2000:]}"
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()


@pytest.mark.slow
def test_sigkill_then_resume_finishes_with_valid_archive(tmp_path):
    probe = EMOS("mo-hopper-2d-v4", **KW)
    batch = probe.num_envs * probe.steps_per_iteration
    total = probe.warmup_steps_needed() + GENERATIONS * batch
    probe.env.close()
    ckpt_dir, progress = tmp_path / "ckpt", tmp_path / "progress.jsonl"
    env = {**os.environ, "WANDB_MODE": "disabled"}
    child = subprocess.Popen([sys.executable, "-c", CHILD, json.dumps(KW), str(ckpt_dir), str(progress), str(total)],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _kill_after(child, progress, 4, 240)  # warm-up done, 1 generation
    assert child.returncode == -signal.SIGKILL
    text = progress.read_text()
    complete = text.splitlines() if text.endswith("\n") else text.splitlines()[:-1]  # a kill may cut the last line
    last_seen = json.loads(complete[-1])

    # the checkpoint left behind is complete and at least as recent as the last progress the child reported
    ckpt = P.read_checkpoint(ckpt_dir)
    assert ckpt["progress"]["global_step"] >= last_seen[0]
    assert ckpt["progress"]["global_step"] < total  # killed before the end
    assert not [p for p in os.listdir(ckpt_dir) if p != P.LATEST and not p.endswith(".tmp")]
    lost = last_seen[0] - ckpt["progress"]["global_step"]
    assert lost <= batch * probe.evolutionary_iterations  # at most one generation of work lost

    resumed = EMOS("mo-hopper-2d-v4", **KW)
    resumed.train(total, ref_point=np.array([-100.0, -100.0]), checkpoint_dir=ckpt_dir, resume=True)
    assert resumed.global_step <= total and resumed.generation == GENERATIONS
    front = np.array(resumed.archive.evaluations)
    assert len(front) >= 1 and np.all(np.isfinite(front))
    final = P.read_checkpoint(ckpt_dir)
    assert final["progress"]["global_step"] == resumed.global_step and len(final["archive"]) == len(front)
    reloaded = EMOS.load(ckpt_dir)
    assert np.array_equal(np.array(reloaded.archive.evaluations), front)


CHILD_PARALLEL = """
import json, os, sys, time
import numpy as np, torch
torch.set_num_threads(1)
from emos_plugin import EMOS

def record(a):
    pids = sorted(a._pool._executor._processes) if a._pool is not None else []
    with open(sys.argv[3], "a") as f:
        f.write(json.dumps([a.global_step, a.generation, a.warmup_done, pids]) + "\\n")
    time.sleep(0.3)

if __name__ == "__main__":
    kw, ckpt_dir, total = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[4])
    agent = EMOS("mo-hopper-2d-v4", **kw)
    agent.train(total, ref_point=np.array([-100.0, -100.0]), checkpoint_dir=ckpt_dir, callback=record)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_sigkill_of_a_two_worker_run_leaves_no_worker_and_resumes_to_the_uninterrupted_result(tmp_path):
    kw = {**KW, "workers": 2, "num_updates": 2, "member_normalizers": True}  # parallel members need their own
    whole = EMOS("mo-hopper-2d-v4", **kw)
    batch = whole.num_envs * whole.steps_per_iteration
    total = whole.warmup_steps_needed() + GENERATIONS * 2 * batch
    whole.train(total, ref_point=np.array([-100.0, -100.0]))
    script, progress, ckpt_dir = tmp_path / "child.py", tmp_path / "progress.jsonl", tmp_path / "ckpt"
    script.write_text(CHILD_PARALLEL)
    env = {**os.environ, "WANDB_MODE": "disabled"}
    child = subprocess.Popen([sys.executable, str(script), json.dumps(kw), str(ckpt_dir), str(progress), str(total)],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _kill_after(child, progress, 5, 300)  # warm-up done, 2 generations
    workers = json.loads(progress.read_text().splitlines()[0])[3]
    assert len(workers) == 2
    deadline = time.time() + 20
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.2)
    assert not [p for p in workers if _alive(p)], "worker processes outlived the killed run"
    ckpt = P.read_checkpoint(ckpt_dir)
    assert 0 < ckpt["progress"]["generation"] < GENERATIONS
    resumed = EMOS("mo-hopper-2d-v4", **kw)
    resumed.train(total, ref_point=np.array([-100.0, -100.0]), checkpoint_dir=ckpt_dir, resume=True)
    assert resumed.generation == whole.generation == GENERATIONS
    assert resumed.global_step == whole.global_step
    assert np.array_equal(resumed.evaluations, whole.evaluations)
    assert np.array_equal(np.array(resumed.archive.evaluations), np.array(whole.archive.evaluations))


# --------------------------------------------------------------------------- kill points: every kind of step
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from kill_points import KillPoint, arm, every_point  # noqa: E402

TINY_RUN = dict(seed=5, pop_size=3, num_envs=2, steps_per_iteration=32, warmup_iterations=1, evolutionary_iterations=1,
                num_minibatches=2, update_epochs=1, log=False, progress_bar=False, num_eval_episodes=1,
                child_finetune_iterations=1)
MODES = {"shared": {"member_normalizers": False}, "member": {"member_normalizers": True},
         "workers": {"member_normalizers": True, "workers": 2, "backend": "process"}}
KILL_GENERATION, RUN_GENERATIONS = 2, 3  # resumed from generation 1's checkpoint, after its child


def comparable_state(agent: EMOS) -> dict:
    """``state_dict`` of a run without what differs between processes by nature (versions, timings, Python's random)."""
    state = agent.state_dict()
    for key in ("versions", "timings"):
        state.pop(key)
    state["random"] = {k: v for k, v in state["random"].items() if k != "python"}
    state["history"] = [{k: v for k, v in rec.items() if not k.startswith("seconds_")} for rec in state["history"]]
    return state


def differences(a, b, path="") -> list[str]:
    """Paths where two states differ; tensors compared bit for bit (dtype, shape, bytes)."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        same = isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.dtype == b.dtype and \
            a.shape == b.shape and a.detach().contiguous().numpy().tobytes() == b.detach().contiguous().numpy().tobytes()
        return [] if same else [path]
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{path} (keys)"]
        return [d for k in a for d in differences(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{path} (length)"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    return [] if (a == b or (a != a and b != b)) else [path]


def _budget(agent: EMOS, generations: int) -> int:
    batch = agent.num_envs * agent.steps_per_iteration
    return agent.warmup_steps_needed() + generations * batch * 2  # one update + one child's fine-tune each


@pytest.fixture(scope="module")
def references():
    """The uninterrupted run of each mode, built on first use."""
    cache = {}

    def get(mode):
        if mode not in cache:
            agent = EMOS("mo-hopper-2d-v4", **TINY_RUN, **MODES[mode])
            total = _budget(agent, RUN_GENERATIONS)
            agent.train(total, ref_point=np.array([-100.0, -100.0]))
            assert agent.generation == RUN_GENERATIONS and len(agent.children) == RUN_GENERATIONS
            cache[mode] = (total, comparable_state(agent))
        return cache[mode]
    return get


class Killed(Exception):
    pass


def _raise() -> None:
    raise Killed


@pytest.mark.slow
@pytest.mark.parametrize("point", [str(p) for p in every_point(KILL_GENERATION)])
@pytest.mark.parametrize("mode", list(MODES))
def test_killed_inside_or_after_any_step_resumes_bit_identical(tmp_path, references, mode, point):
    """Killed inside / right after an update, an evolution with a child, a fine-tune or an evaluation: the resumed run
    ends with every parameter, optimizer moment, statistic, evaluation and random state equal bit for bit."""
    total, reference = references(mode)
    disarm = arm(KillPoint.parse(point), _raise)
    try:
        first = EMOS("mo-hopper-2d-v4", **TINY_RUN, **MODES[mode])
        with pytest.raises(Killed):
            first.train(total, ref_point=np.array([-100.0, -100.0]), checkpoint_dir=tmp_path)
    finally:
        disarm()
    assert first.generation == KILL_GENERATION
    assert P.read_checkpoint(tmp_path)["progress"]["generation"] == KILL_GENERATION - 1
    resumed = EMOS("mo-hopper-2d-v4", **TINY_RUN, **MODES[mode])
    resumed.train(total, ref_point=np.array([-100.0, -100.0]), checkpoint_dir=tmp_path, resume=True)
    assert differences(reference, comparable_state(resumed)) == []


def test_kill_points_parse_and_refuse_bad_text():
    assert str(KillPoint.parse("evolve:inside:2")) == "evolve:inside:2"
    assert len({str(p) for p in every_point(1)}) == 8
    for bad in ("evolve:inside", "grow:inside:1", "update:before:1", "update:after:0"):
        with pytest.raises(ValueError, match="PHASE:WHEN:GENERATION"):
            KillPoint.parse(bad)


KILL_CLI = ["--env", "mo-hopper-2d-v4", "--pop-size", "3", "--num-envs", "2", "--steps-per-iteration", "32", "--num-minibatches", "2",
            "--warmup-iterations", "1", "--evolutionary-iterations", "1", "--wandb-mode", "disabled", "--no-progress",
            "--seed", "2", "--workers", "2", "--member-normalizers"]


@pytest.mark.slow
def test_sigkill_inside_evolution_of_a_two_worker_cli_run_resumes_bit_identical(tmp_path):
    """A real SIGKILL (from inside the evolutionary step of generation 2) of ``emos train --workers 2``, then ``--resume``."""
    from emos_plugin.cli import main as emos_main

    steps = 1 * 3 * 2 * 32 + 3 * 2 * 64
    ref_args = ["train", *KILL_CLI, "--steps", str(steps), "--out", str(tmp_path / "ref"),
                "--checkpoint-dir", str(tmp_path / "ref-ckpt")]
    assert emos_main(ref_args) == 0
    args = ["train", *KILL_CLI, "--steps", str(steps), "--out", str(tmp_path / "out"),
            "--checkpoint-dir", str(tmp_path / "ckpt")]
    marker = tmp_path / "fired"
    script = Path(__file__).resolve().parents[1] / "scripts" / "kill_points.py"
    env = {**os.environ, "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    child = subprocess.run([sys.executable, str(script), "evolve:inside:2", "--marker", str(marker), *args], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=300)
    assert child.returncode == -signal.SIGKILL and marker.exists(), child.stderr.decode()[-2000:]
    assert P.read_checkpoint(tmp_path / "ckpt")["progress"]["generation"] == 1
    assert emos_main([*args, "--resume"]) == 0
    a, b = (P.read_checkpoint(tmp_path / d / P.LATEST) for d in ("ref-ckpt", "ckpt"))
    strip = lambda c: {k: v for k, v in c.items() if k not in ("versions", "timings", "random", "history")}  # noqa: E731
    assert differences(strip(a), strip(b)) == []
    assert differences(a["random"]["numpy"], b["random"]["numpy"]) == [] and torch.equal(a["random"]["torch"],
                                                                                           b["random"]["torch"])
    assert (tmp_path / "out" / "front.csv").read_bytes() == (tmp_path / "ref" / "front.csv").read_bytes()
