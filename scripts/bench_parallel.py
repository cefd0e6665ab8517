"""Env steps/s of EMOS's warm-up and of a whole run with members trained in this process (workers = 1) and in
worker processes (workers = 2, ...), side by side in one run, on the same seed and budget.

    python scripts/bench_parallel.py                      # pop 4, num_updates 1 and 2, workers 1 and 2
    python scripts/bench_parallel.py --workers 1 2 4 --out docs/parallel-bench.json

Prints one row per (num_updates, workers): warm-up steps/s, whole-run steps/s, the seconds of each phase
(pool start, warm-up training, generations' training, evaluations, evolution) and the speed-up over
workers = 1, then the speed-up a machine with more cores would get, estimated from the measured phases
(see ``estimate``). The workers = 1 baseline trains in this process with ``--torch-threads`` threads (default
1, as each worker). Keep the machine otherwise idle while it runs: the ratios are only as good as that.

The learner measured is named, never the env's default: ``--learner morl-baselines`` (the default; morl-baselines'
MOPPO values, LearnerConfig's defaults, the learner of docs/parallel.md) or ``--learner ENV_ID`` (that env's
emos_plugin.learner.LEARNER_PRESETS entry over them). Its iteration is ``--num-envs`` x ``--steps-per-iteration``
when given, else 4 x 1024 for morl-baselines (docs/parallel.md's) and the preset's own for an env's learner;
minibatches, networks and every other field are the learner's.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from emos_plugin import EMOS  # noqa: E402

REF = np.array([-100.0, -100.0])
MORL_SIZES = (4, 1024)  # sub-envs x steps of the morl-baselines learner's iterations in docs/parallel.md


def learner_of(args: argparse.Namespace):
    """The learner measured: the named ``args.learner`` (not the env's own) with ``--num-envs`` /
    ``--steps-per-iteration`` where given (else 4 x 1024 for morl-baselines, the preset's own for an env's learner)."""
    from emos_plugin.learner import MORL_BASELINES, learner_for

    learner = learner_for(args.env, args.learner)
    own = MORL_SIZES if args.learner == MORL_BASELINES else (learner.num_envs, learner.steps_per_iteration)
    num_envs = own[0] if args.num_envs is None else args.num_envs
    steps = own[1] if args.steps_per_iteration is None else args.steps_per_iteration
    return learner.replace(num_envs=num_envs, steps_per_iteration=steps)


def measure(args: argparse.Namespace, workers: int, num_updates: int) -> dict:
    """One EMOS run; wall-clock of the warm-up (until its last iteration) and of the whole ``train`` call."""
    kw = dict(seed=args.seed, pop_size=args.pop_size, learner=learner_of(args),
              warmup_iterations=args.warmup_iterations, evolutionary_iterations=args.evolutionary_iterations,
              num_updates=num_updates, gamma=0.99, log=False, progress_bar=False, workers=workers,
              member_normalizers=True)  # parallel members need their own statistics; 1 worker trains the same way
    agent = EMOS(args.env, **kw)
    batch = agent.num_envs * agent.steps_per_iteration
    per_gen = agent.evolutionary_iterations * num_updates + agent.config.child_finetune_iterations
    total = agent.warmup_steps_needed() + args.generations * batch * per_gen
    marks: dict = {}

    def callback(a: EMOS) -> None:
        if a.generation == 0 and a.warmup_done == 1:
            marks["first_iteration"] = (time.perf_counter(), a.global_step, dict(a.timings))
        if a.generation == 0 and a.warmup_done == a.warmup_iterations:
            marks["warmup"] = (time.perf_counter(), a.global_step, dict(a.timings))

    t0 = time.perf_counter()
    agent.train(total, ref_point=REF, callback=callback)
    t_end = time.perf_counter()
    t_first, s_first, _ = marks["first_iteration"]
    t_w, s_w, timings_w = marks["warmup"]
    # warm-up steps/s after its first iteration: the pool's start (spawned processes importing torch and
    # MuJoCo) is reported separately, as "start"
    rounds = agent.warmup_iterations - 1
    warm_sps = (s_w - s_first) / (t_w - t_first) if rounds else float("nan")
    start = (t_first - t0) - (t_w - t_first) / max(rounds, 1) if rounds else float("nan")
    return {"workers": workers, "backend": agent.backend, "num_updates": num_updates, "steps": agent.global_step,
            "generations": agent.generation, "warmup_steps": s_w, "warmup_sps": warm_sps,
            "run_sps": agent.global_step / (t_end - t0), "seconds": t_end - t0, "start_seconds": max(start, 0.0),
            "warmup_train_seconds": timings_w["train"], "generation_train_seconds": agent.timings["train"] - timings_w["train"],
            "eval_seconds": agent.timings["eval"], "evolve_seconds": agent.timings["evolve"],
            "archive_points": len(agent.archive.evaluations)}


def estimate(rows: list[dict], pop_size: int, cores: int) -> dict:
    """Speed-up of a whole run with ``cores`` workers, from the workers = 1 phases (Amdahl, per phase).

    Warm-up training splits over min(cores, pop_size) workers; a generation's training over
    min(cores, num_updates) (its iterations are sequential); evaluations over the members evaluated
    together; evolution stays serial. The per-task overhead measured at the largest measured worker
    count (its phase time x its workers / the serial phase time) is applied to every parallel phase.
    """
    out = {}
    for u in sorted({r["num_updates"] for r in rows}):
        serial = next(r for r in rows if r["num_updates"] == u and r["workers"] == 1)
        par = max((r for r in rows if r["num_updates"] == u and r["workers"] > 1), key=lambda r: r["workers"], default=None)
        if par is None:
            continue
        n = par["workers"]
        overhead = par["warmup_train_seconds"] * min(n, pop_size) / serial["warmup_train_seconds"]
        w = serial["warmup_train_seconds"] * overhead / min(cores, pop_size)
        g = serial["generation_train_seconds"] * overhead / min(cores, u)
        e = serial["eval_seconds"] / min(cores, max(u, 1))
        t = w + g + e + serial["evolve_seconds"] + par["start_seconds"]
        serial_t = (serial["warmup_train_seconds"] + serial["generation_train_seconds"] + serial["eval_seconds"]
                    + serial["evolve_seconds"])
        out[f"num_updates={u}"] = {"cores": cores, "task_overhead_factor": overhead,
                                   "warmup_speedup": pop_size / math.ceil(pop_size / min(cores, pop_size)) / overhead,
                                   "run_speedup": serial_t / t}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="mo-hopper-2d-v4")
    p.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    p.add_argument("--num-updates", nargs="+", type=int, default=[1, 2])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pop-size", type=int, default=4)
    p.add_argument("--learner", default="morl-baselines",
                   help="the learner measured: morl-baselines (default; morl-baselines' MOPPO values, the learner of "
                        "docs/parallel.md) or an env id of emos_plugin.learner.LEARNER_PRESETS (that env's preset)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="sub-envs per member, >= 1 (default: 4 for morl-baselines, the preset's own for an env's learner)")
    p.add_argument("--steps-per-iteration", type=int, default=None,
                   help="rollout steps per sub-env, >= 1 (default: 1024 for morl-baselines, as docs/parallel.md; the "
                        "preset's own for an env's learner)")
    p.add_argument("--warmup-iterations", type=int, default=4)
    p.add_argument("--evolutionary-iterations", type=int, default=2)
    p.add_argument("--generations", type=int, default=4)
    p.add_argument("--estimate-cores", type=int, default=16)
    p.add_argument("--torch-threads", type=int, default=1,
                   help="torch threads of this process, which trains the workers = 1 baseline (each worker uses 1)")
    p.add_argument("--out", default=None, help="also write the rows and the estimate as JSON")
    args = p.parse_args(argv)
    if any(w < 1 for w in args.workers) or 1 not in args.workers:
        p.error("--workers: integers >= 1, including 1 (the baseline)")
    from emos_plugin.learner import LEARNER_PRESETS, MORL_BASELINES

    if args.learner != MORL_BASELINES and args.learner not in LEARNER_PRESETS:
        p.error(f"--learner must be {MORL_BASELINES!r} or an env of LEARNER_PRESETS ({sorted(LEARNER_PRESETS)}); "
                f"got {args.learner!r}")
    try:
        learner_of(args)
    except ValueError as err:
        p.error(f"--num-envs / --steps-per-iteration: {err}")
    logging.basicConfig(level=logging.WARNING)
    import torch

    torch.set_num_threads(args.torch_threads)
    rows = []
    for u in args.num_updates:
        for w in args.workers:
            rows.append(measure(args, w, u))
            r = rows[-1]
            base = next(x for x in rows if x["num_updates"] == u and x["workers"] == 1)
            print(f"num_updates={u} workers={w} ({r['backend']}): {r['steps']:,} steps, {r['generations']} generations; "
                  f"warm-up {r['warmup_sps']:,.0f} steps/s (x{r['warmup_sps'] / base['warmup_sps']:.2f}), whole run "
                  f"{r['run_sps']:,.0f} steps/s (x{r['run_sps'] / base['run_sps']:.2f}); seconds: start "
                  f"{r['start_seconds']:.1f}, warm-up train {r['warmup_train_seconds']:.1f}, generations' train "
                  f"{r['generation_train_seconds']:.1f}, eval {r['eval_seconds']:.1f}, evolve {r['evolve_seconds']:.2f}",
                  flush=True)
    est = estimate(rows, args.pop_size, args.estimate_cores)
    for k, v in est.items():
        print(f"estimate for {v['cores']} cores, pop {args.pop_size}, {k}: warm-up x{v['warmup_speedup']:.2f}, "
              f"whole run x{v['run_speedup']:.2f} (per-task overhead factor {v['task_overhead_factor']:.2f})")
    if args.out:
        meta = {"command": " ".join(["python", "scripts/bench_parallel.py", *(argv if argv is not None else sys.argv[1:])]),
                "date": time.strftime("%Y-%m-%d %H:%M"), "cpus": os.cpu_count(), "load_avg": os.getloadavg(),
                "args": vars(args)}
        Path(args.out).write_text(json.dumps({"meta": meta, "rows": rows, "estimate": est}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
