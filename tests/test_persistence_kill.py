"""A training process killed with SIGKILL resumes from its last checkpoint and finishes (issue 4, section 2)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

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
