"""Chaos test of `emos train --checkpoint-dir ... --resume`: kill -9, resume, compare bit for bit.

A small run is first trained without interruption (the reference), once per mode: shared
normalizers, per-member normalizers, and two worker processes (``--workers 2``, per-member
normalizers). Then, ``--kills`` times (the modes in turn), the same run is started fresh in its own
folder and killed with SIGKILL, its checkpoint folder inspected, and the run continued with
``--resume`` to the end. Two of every three kills are at a kill point (``scripts/kill_points.py``):
inside or right after an update, an evolutionary step with a child, a children's fine-tune or an
evaluation, of a random generation, the eight points in turn; the third is after a random delay
(uniform over the reference's wall-clock time, start-up included). Every run, the references
included, is ``emos train`` started through ``kill_points.py`` with short MOPPO updates
(:data:`LEARNER`), so that the kills fit in minutes.

A resumed run is *identical* when its front.csv and its final checkpoint (every network parameter
and optimizer moment, the archive, evaluations, env statistics, numpy and torch random states,
progress and history without timings) equal the reference's bit for bit; Python's ``random`` state
is not compared: no run seeds or uses it, so every process starts it from the OS. A checkpoint is
*lost* when, after a kill, ``latest.pt`` is unreadable or fails its seal, or is older than the last
checkpoint the killed process reported as written; a temporary file of an interrupted write still
there after the resume counts as a leftover.

Usage (10-30 minutes on 2 cores, depending on their load, for 30 kills)::

    nice -n 10 python scripts/chaos_resume.py --kills 30 --seed 0

Prints ``N kills (P at kill points, D after random delays), M resumed runs identical, L checkpoints
lost`` and exits 0 when M == N and L == 0.
"""

from __future__ import annotations

import argparse
import logging
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

logger = logging.getLogger("chaos_resume")

# A run of ~10 s on a busy core: 3 members, 2 envs x 32 steps, 1 warm-up iteration, then generations of one
# update iteration, one child and its one fine-tune iteration.
RUN = ["--env", "mo-hopper-2d-v4", "--pop-size", "3", "--num-envs", "2", "--steps-per-iteration", "32",
       "--warmup-iterations", "1", "--evolutionary-iterations", "1", "--wandb-mode", "disabled", "--no-progress"]
WARMUP_STEPS = 1 * 3 * 2 * 32
GENERATION_STEPS = 2 * 2 * 32  # one update iteration + one fine-tune iteration
MODES = {"shared": ["--no-member-normalizers"], "member": ["--member-normalizers"],
         "workers": ["--member-normalizers", "--workers", "2", "--backend", "process"]}
KILL_POINTS = Path(__file__).resolve().parent / "kill_points.py"
LEARNER = "update_epochs=2,num_minibatches=4"  # short MOPPO updates (EMOS defaults the command line does not set)
CHECKPOINT_LOG = re.compile(r"checkpoint \S+ \(step (\d+), generation (\d+)\)")
# Entries of the final checkpoint that must be equal (versions and timings differ between runs by nature).
COMPARED = ("init_args", "emos_config", "spaces", "members", "evaluations", "episode_returns", "fitness_values",
            "novelty_values", "omega", "archive", "env_statistics", "progress", "random")


def emos(args: list[str], log: Path, point: str | None = None) -> subprocess.Popen:
    """Start ``emos -v ARGS`` (debug logging reports every checkpoint written) with one thread, stderr to ``log``,
    through ``kill_points.py`` with :data:`LEARNER`; with ``point`` (``PHASE:WHEN:GENERATION``) the process
    SIGKILLs itself there."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    head = [str(KILL_POINTS), point or "none", "--learner", LEARNER]
    with open(log, "ab") as err:
        return subprocess.Popen([sys.executable, *head, "-v", *args], env=env, stdout=subprocess.DEVNULL, stderr=err)


def train_args(folder: Path, steps: int, seed: int, mode: str = "shared") -> list[str]:
    return ["train", *RUN, *MODES[mode], "--steps", str(steps), "--seed", str(seed), "--out", str(folder / "out"),
            "--checkpoint-dir", str(folder / "ckpt")]


def last_reported_step(log: Path) -> int | None:
    """Global step of the last checkpoint the process logged as written (None if none)."""
    steps = [int(m.group(1)) for m in CHECKPOINT_LOG.finditer(log.read_text(errors="replace"))]
    return steps[-1] if steps else None


def comparable(ckpt_path: Path) -> dict:
    """The parts of a final checkpoint that an identical run reproduces, as plain Python for ``==``."""
    import torch

    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    out = {k: ckpt.get(k) for k in COMPARED}
    out["random"] = {k: v for k, v in out["random"].items() if k != "python"}  # unseeded, unused: per process
    out["history"] = [{k: v for k, v in rec.items() if not k.startswith("seconds_")} for rec in ckpt["history"]]
    return _plain(out)


def _plain(obj):
    import torch

    if isinstance(obj, torch.Tensor):
        return (str(obj.dtype), tuple(obj.shape), obj.numpy().tobytes())
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def inspect_after_kill(folder: Path, log: Path) -> tuple[bool, str]:
    """(lost, description) of the checkpoint folder of a killed run."""
    from emos_plugin.persistence import CheckpointError, read_checkpoint

    latest = folder / "ckpt" / "latest.pt"
    reported = last_reported_step(log)
    temporaries = sorted(p.name for p in (folder / "ckpt").glob(".latest.pt.*.tmp")) if (folder / "ckpt").is_dir() else []
    if not latest.exists():
        return reported is not None, f"no checkpoint yet (reported: {reported}), temporaries {temporaries}"
    try:
        step = int(read_checkpoint(latest)["progress"]["global_step"])
    except (CheckpointError, OSError) as err:
        return True, f"unreadable checkpoint: {err}"
    lost = reported is not None and step < reported
    return lost, f"checkpoint at step {step} (last reported {reported}), temporaries {temporaries}"


def kill_plan(kills: int, generations: int, rng: random.Random) -> list[tuple[str, str | None]]:
    """(mode, kill point or None for a random delay) of each kill: the modes in turn, two of three at kill points
    (the eight points in turn, a random generation; 3 modes and 8 points cycle through every pair), the third
    after a random delay."""
    from kill_points import WHEN, PHASES

    points = [(p, w) for p in PHASES for w in WHEN]
    plan, drawn = [], 0
    for k in range(kills):
        mode = list(MODES)[k % len(MODES)]
        if (k // len(MODES)) % 3 == 2:
            plan.append((mode, None))
            continue
        phase, when = points[drawn % len(points)]
        drawn += 1
        plan.append((mode, f"{phase}:{when}:{rng.randint(1, generations)}"))
    return plan


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=30, help="number of kill -9 + resume trials (default: 30)")
    parser.add_argument("--generations", type=int, default=3, help="generations after the warm-up (default: 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments (the runs use seed 0)")
    parser.add_argument("--workdir", default=None, help="folder of the runs (default: a temporary folder, removed)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if args.kills < 1 or args.generations < 1:
        parser.error("--kills and --generations must be >= 1")
    sys.path.insert(0, str(KILL_POINTS.parent))
    root = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="chaos_resume."))
    root.mkdir(parents=True, exist_ok=True)
    steps = WARMUP_STEPS + args.generations * GENERATION_STEPS
    rng = random.Random(args.seed)

    references, durations = {}, {}
    for mode in MODES:
        ref_dir = root / f"reference-{mode}"
        shutil.rmtree(ref_dir, ignore_errors=True)
        ref_dir.mkdir()
        t0 = time.monotonic()
        ref = emos(train_args(ref_dir, steps, 0, mode), ref_dir / "stderr.log")
        if ref.wait() != 0:
            raise SystemExit(f"the reference run failed; see {ref_dir / 'stderr.log'}")
        durations[mode] = time.monotonic() - t0
        references[mode] = (comparable(ref_dir / "ckpt" / "latest.pt"), (ref_dir / "out" / "front.csv").read_bytes())
        logger.info("reference run (%s): %d steps in %.1f s", mode, steps, durations[mode])

    kills = identical = lost = leftovers = at_points = 0
    trial = 0
    plan = kill_plan(args.kills, args.generations, rng)
    while kills < args.kills:
        mode, point = plan[kills]
        trial += 1
        folder = root / f"trial{trial:02d}"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        log = folder / "stderr.log"
        delay = rng.uniform(0.0, 0.95 * durations[mode])
        started = time.monotonic()
        proc = emos(train_args(folder, steps, 0, mode), log, point)
        try:
            proc.wait(timeout=300.0 if point else delay)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        if proc.returncode != -signal.SIGKILL:
            if point:
                raise SystemExit(f"the run of kill point {point} ({mode}) ended with exit {proc.returncode} "
                                 f"without reaching it; see {log}")
            logger.info("trial %d: the run ended (exit %s) before the kill at %.1f s; drawn again",
                        trial, proc.returncode, delay)
            durations[mode] = min(durations[mode], time.monotonic() - started)  # the machine got faster
            continue
        kills += 1
        at_points += point is not None
        was_lost, what = inspect_after_kill(folder, log)
        lost += was_lost
        resumed = emos([*train_args(folder, steps, 0, mode), "--resume"], log)
        rc = resumed.wait()
        reference, ref_front = references[mode]
        same = rc == 0 and (folder / "out" / "front.csv").read_bytes() == ref_front and \
            comparable(folder / "ckpt" / "latest.pt") == reference
        left = list((folder / "ckpt").glob(".latest.pt.*.tmp"))
        leftovers += len(left)
        identical += same
        logger.info("kill %d (%s) %s: %s%s; resumed run %s%s", kills, mode,
                    f"at {point}" if point else f"after {delay:.1f} s", what, " -> LOST" if was_lost else "",
                    "identical" if same else f"DIFFERENT (exit {rc}, see {log})",
                    f", {len(left)} temporary file(s) left" if left else "")
        if same and not was_lost and not left:
            shutil.rmtree(folder, ignore_errors=True)
    print(f"{kills} kills ({at_points} at kill points, {kills - at_points} after random delays; modes "
          f"{', '.join(MODES)}), {identical} resumed runs identical, {lost} checkpoints lost"
          + (f", {leftovers} temporary files left" if leftovers else ""))
    if not args.workdir:
        shutil.rmtree(root, ignore_errors=True)
    return 0 if identical == kills and lost == 0 and leftovers == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
