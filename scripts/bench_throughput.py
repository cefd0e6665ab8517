"""Env steps per second of EMOS, the independent-MOPPO control and PGMORL-frozen: per-env stack against the vector stack.

Usage: nice python scripts/bench_throughput.py [--envs mo-hopper-2d-v4 mo-halfcheetah-v4] [--learner morl-baselines]
       [--steps-per-iteration 512] [--seed 0] [--eval-horizon 530] [--json out.json]

The learner measured is named, never the env's default: ``--learner morl-baselines`` (the default; morl-baselines'
MOPPO values, LearnerConfig's defaults, the learner of docs/throughput.md's figures) or ``--learner ENV_ID`` (that
env's emos_plugin.learner.LEARNER_PRESETS entry over them, for every env measured). Its rollout is
``--steps-per-iteration`` steps per sub-env when given, else 512 for morl-baselines (docs/throughput.md's) and the
preset's own for an env's learner; sub-envs, minibatches, networks and every other field are the learner's.
PGMORL-frozen's members are morl-baselines' MOPPO built from PGMORL's own arguments under morl-baselines, and
ConfiguredMOPPO of the named learner under an env's preset.

Every (algorithm, env) pair runs twice at the same time, one process pinned to each of the first two
cores (torch on one thread): the per-env stack (``env_stack="per-env"``, full-length own evaluations) and
the vector one (``env_stack="vector"``, the default; EMOS and the control also with ``eval_horizon``), the cores
swapped from one pair to the next. Same seed and settings otherwise: pop 4, the learner's sub-envs, one warm-up
iteration, one evolutionary iteration, 5 evaluation episodes, gamma 0.99 (the benchmark protocol's).

Printed (markdown): training env steps/s (real steps over MOPPO's training time), evaluation env
steps/s, end-to-end training env steps/s (over the wall time of ``train``), evaluation steps per
training step, and the seconds of each phase: env (the training vector env's step/reset), policy
forward (``get_action_and_value`` during collection), update (``MOPPO.update``), the rest of MOPPO's
iteration (buffer, GAE), evaluation, and the algorithm's own steps (selection, fitness, evolution,
archive; PGMORL: prediction model). Then the truncation error of the evaluation horizon on the
trained EMOS populations: full-length against truncated discounted returns, same policies and seeds.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
REF = [-100.0, -100.0]
ALGOS = ("emos", "control", "pgmorl-frozen")
MORL_ROLLOUT = 512  # steps per sub-env of the morl-baselines learner's iterations in docs/throughput.md's figures


def _learner(args, env_id: str):
    """The learner a job measures: the named ``args.learner`` (not the env's own), with the rollout of
    ``--steps-per-iteration`` (else 512 for morl-baselines, the preset's own for an env's learner)."""
    from emos_plugin.learner import MORL_BASELINES, learner_for

    learner = learner_for(env_id, args.learner)
    steps = args.steps_per_iteration
    if steps is None:
        steps = MORL_ROLLOUT if args.learner == MORL_BASELINES else learner.steps_per_iteration
    return learner.replace(steps_per_iteration=steps)


def _instrument(times: dict) -> None:
    """Class-level timers on MOPPO's forward pass, update and iteration, and on evaluate_networks (this process)."""
    import emos_plugin.emos as emos_mod
    import emos_plugin.evaluation as ev_mod
    from morl_baselines.single_policy.ser.mo_ppo import MOPPO, MOPPONet

    state = {"in_update": False}
    forward, update, train = MOPPONet.get_action_and_value, MOPPO.update, MOPPO.train
    evaluate = ev_mod.evaluate_networks

    def timed_forward(self, *a, **k):
        if state["in_update"]:
            return forward(self, *a, **k)
        t0 = time.perf_counter()
        try:
            return forward(self, *a, **k)
        finally:
            times["forward"] += time.perf_counter() - t0

    def timed_update(self, *a, **k):
        state["in_update"] = True
        t0 = time.perf_counter()
        try:
            return update(self, *a, **k)
        finally:
            state["in_update"] = False
            times["update"] += time.perf_counter() - t0

    def timed_train(self, *a, **k):
        t0 = time.perf_counter()
        try:
            return train(self, *a, **k)
        finally:
            times["train"] += time.perf_counter() - t0

    def timed_evaluate(*a, return_lengths=False, **k):
        t0 = time.perf_counter()
        ret, lengths = evaluate(*a, return_lengths=True, **k)
        times["eval"] += time.perf_counter() - t0
        times["eval_steps"] += int(lengths.sum())
        return (ret, lengths) if return_lengths else ret

    MOPPONet.get_action_and_value, MOPPO.update, MOPPO.train = timed_forward, timed_update, timed_train
    ev_mod.evaluate_networks = emos_mod.evaluate_networks = timed_evaluate


def _time_env(env, times: dict) -> None:
    step, reset = env.step, env.reset

    def timed_step(actions):
        t0 = time.perf_counter()
        try:
            return step(actions)
        finally:
            times["env_s"] += time.perf_counter() - t0

    def timed_reset(**k):
        t0 = time.perf_counter()
        try:
            return reset(**k)
        finally:
            times["env_s"] += time.perf_counter() - t0
    env.step, env.reset = timed_step, timed_reset


def _build(algo: str, env_id: str, stack: str, args) -> tuple:
    """(agent, total training steps, real-step counter) of one job."""
    from emos_plugin import EMOS
    from emos_plugin.learner import MORL_BASELINES, check_stack_learner
    from emos_plugin.vecenv import EnvStepCounter, counted_steps, make_vector_env

    learner = _learner(args, env_id)
    common = dict(pop_size=4, warmup_iterations=1, evolutionary_iterations=1, gamma=0.99, seed=args.seed, log=False)
    batch = learner.batch_size
    if algo in ("emos", "control"):
        horizon = args.eval_horizon if stack == "vector" else None
        agent = EMOS(env_id, preset="default" if algo == "emos" else "independent", progress_bar=False,
                     env_stack=stack, eval_horizon=horizon, learner=learner, **common)
        total = agent.warmup_steps_needed() + (2 if algo == "emos" else 4) * batch
        return agent, total, lambda: int(agent.global_step)
    from benchmarks.adapters.pgmorl import _frozen_class, _learner_class

    if stack == "vector":
        check_stack_learner(stack, learner)
    with contextlib.redirect_stdout(io.StringIO()):
        if args.learner == MORL_BASELINES:  # PGMORL's own members: morl-baselines' MOPPO of these arguments
            agent = _frozen_class()(env_id, np.array(REF), num_envs=learner.num_envs,
                                    steps_per_iteration=learner.steps_per_iteration, **common)
        else:
            agent = _learner_class()(env_id, np.array(REF), learner=learner, **common)
    if stack == "vector":
        agent.env.close()
        agent.env = make_vector_env(env_id, learner.num_envs, args.seed, 0.99)
        for a in agent.agents:
            a.envs = agent.env
    else:
        agent.env.envs = [EnvStepCounter(e) for e in agent.env.envs]
    total = 4 * batch * 2  # warm-up iteration + 1 population iteration (PGMORL trains every member), 1 task selection
    return agent, total, lambda: counted_steps(agent.env)


def _job(spec: tuple) -> dict:
    algo, env_id, stack, core, args = spec
    import torch

    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {core})
    torch.set_num_threads(1)
    times = dict(env_s=0.0, forward=0.0, update=0.0, train=0.0, eval=0.0, eval_steps=0)
    _instrument(times)
    import mo_gymnasium as mo_gym

    agent, total, steps = _build(algo, env_id, stack, args)
    _time_env(agent.env, times)
    for a in agent.agents:
        a.envs = agent.env
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        if algo == "pgmorl-frozen":
            agent.train(total, mo_gym.make(env_id), ref_point=np.array(REF))
        else:
            agent.train(total, ref_point=np.array(REF))
    wall = time.perf_counter() - t0
    out = {"algo": algo, "env": env_id, "stack": stack, "core": core, "train_steps": steps(), "wall": wall, **times,
           "horizon": args.eval_horizon if (stack == "vector" and algo != "pgmorl-frozen") else None}
    if algo == "emos":
        out["truncation"] = _truncation(agent, env_id, args)
    return out


def _truncation(agent, env_id: str, args) -> dict:
    """Full-length vs truncated discounted returns of the trained population (same policies, same seeds)."""
    from emos_plugin.evaluation import evaluate_networks

    nets = [a.networks for a in agent.agents]
    stats = [agent.member_obs_stats(i) for i in range(len(nets))]
    full, lengths = evaluate_networks(nets, env_id, stats, 5, 0.99, 4242, return_lengths=True)
    res = {"full_steps": int(lengths.sum()), "full_returns": full.mean(axis=1).tolist(), "horizons": {}}
    for h in args.horizons:
        cut, cut_len = evaluate_networks(nets, env_id, stats, 5, 0.99, 4242, return_lengths=True, horizon=h)
        diff = np.abs(cut.mean(axis=1) - full.mean(axis=1))
        rel = diff / np.maximum(np.abs(full.mean(axis=1)), 1e-9)
        res["horizons"][h] = {"steps": int(cut_len.sum()), "max_abs_error": float(diff.max()),
                              "max_rel_error": float(rel.max()), "median_rel_error": float(np.median(rel))}
    return res


def _machine() -> str:
    model = platform.processor() or "unknown"
    with contextlib.suppress(Exception):
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    return f"{model}, {os.cpu_count()} logical cores visible, Python {platform.python_version()}"


def _report(rows: list[dict], args, load_start, load_end, seconds: float) -> str:
    out = ["# Throughput: per-env stack against the vector stack", "",
           f"Machine: {_machine()}. Load average (1, 5, 15 min) at start {tuple(round(x, 2) for x in load_start)}, "
           f"at end {tuple(round(x, 2) for x in load_end)}; whole run {seconds:.0f} s, "
           f"`scripts/bench_throughput.py --learner {args.learner} --steps-per-iteration "
           f"{args.steps_per_iteration if args.steps_per_iteration is not None else 'default'} --seed {args.seed} "
           f"--eval-horizon {args.eval_horizon}`.",
           "", "Steps per second are real env steps; one process per core, the two stacks of a row pair side by side.", "",
           "| algorithm | env | stack | train steps | train steps/s | eval steps/s | end-to-end steps/s | eval/train steps "
           "| env s | forward s | update s | MOPPO rest s | eval s | own s | wall s |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rest = r["train"] - r["env_s"] - r["forward"] - r["update"]
        own = r["wall"] - r["train"] - r["eval"]
        stack = r["stack"] + (f" (eval_horizon {r['horizon']})" if r["horizon"] else "")
        out.append(f"| {r['algo']} | {r['env']} | {stack} | {r['train_steps']:,} | {r['train_steps'] / r['train']:.0f} "
                   f"| {r['eval_steps'] / max(r['eval'], 1e-9):.0f} | {r['train_steps'] / r['wall']:.0f} "
                   f"| {r['eval_steps'] / r['train_steps']:.2f} | {r['env_s']:.1f} | {r['forward']:.1f} | {r['update']:.1f} "
                   f"| {rest:.1f} | {r['eval']:.1f} | {own:.1f} | {r['wall']:.1f} |")
    out += ["", "Speed-ups, vector over per-env (same algorithm, env, seed):", "",
            "| algorithm | env | training steps/s | end-to-end steps/s | env time per step | eval steps per train step |",
            "|---|---|---|---|---|---|"]
    for algo in ALGOS:
        for env_id in args.envs:
            pair = {r["stack"]: r for r in rows if r["algo"] == algo and r["env"] == env_id}
            if len(pair) < 2:
                continue
            a, b = pair["per-env"], pair["vector"]
            out.append(f"| {algo} | {env_id} | {(b['train_steps'] / b['train']) / (a['train_steps'] / a['train']):.2f}x "
                       f"| {(b['train_steps'] / b['wall']) / (a['train_steps'] / a['wall']):.2f}x "
                       f"| {(b['env_s'] / b['train_steps']) / (a['env_s'] / a['train_steps']):.2f} "
                       f"| {a['eval_steps'] / a['train_steps']:.2f} -> {b['eval_steps'] / b['train_steps']:.2f} |")
    out += ["", "Truncation error of the evaluation horizon (EMOS's trained populations, 4 members x 5 episodes, "
            "gamma 0.99, the same seeds; relative to the full-length mean discounted return, per member and objective):", "",
            "| env | stack trained | horizon | eval steps (full) | max abs error | max rel error | median rel error |",
            "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "truncation" not in r:
            continue
        t = r["truncation"]
        for h, v in t["horizons"].items():
            out.append(f"| {r['env']} | {r['stack']} | {h} | {v['steps']:,} ({t['full_steps']:,}) | {v['max_abs_error']:.3f} "
                       f"| {100 * v['max_rel_error']:.2f}% | {100 * v['median_rel_error']:.2f}% |")
    return "\n".join(out) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["mo-hopper-2d-v4", "mo-halfcheetah-v4"])
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    p.add_argument("--learner", default="morl-baselines",
                   help="the learner measured: morl-baselines (default; morl-baselines' MOPPO values, the learner of "
                        "docs/throughput.md) or an env id of emos_plugin.learner.LEARNER_PRESETS (that env's preset)")
    p.add_argument("--steps-per-iteration", type=int, default=None,
                   help="rollout steps per sub-env, >= 1 (default: 512 for morl-baselines, as docs/throughput.md; "
                        "the preset's own for an env's learner); every other learner field is the named learner's")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-horizon", type=int, default=530)
    p.add_argument("--horizons", type=int, nargs="+", default=[300, 530, 700])
    p.add_argument("--json", default=None, help="also write the raw figures here")
    args = p.parse_args()
    from emos_plugin.learner import MORL_BASELINES, LEARNER_PRESETS

    if args.learner != MORL_BASELINES and args.learner not in LEARNER_PRESETS:
        p.error(f"--learner must be {MORL_BASELINES!r} or an env of LEARNER_PRESETS ({sorted(LEARNER_PRESETS)}); "
                f"got {args.learner!r}")
    try:
        for env_id in args.envs:
            _learner(args, env_id)
    except ValueError as err:
        p.error(f"--steps-per-iteration: {err}")
    load_start, t0 = os.getloadavg(), time.perf_counter()
    pairs = [(algo, env_id) for algo in args.algos for env_id in args.envs]
    rows = []
    ctx = mp.get_context("spawn")
    with ctx.Pool(2, maxtasksperchild=1) as pool:
        for k, (algo, env_id) in enumerate(pairs):
            cores = (0, 1) if k % 2 == 0 else (1, 0)
            specs = [(algo, env_id, "per-env", cores[0], args), (algo, env_id, "vector", cores[1], args)]
            rows += pool.map(_job, specs, chunksize=1)
            text = _report(rows, args, load_start, os.getloadavg(), time.perf_counter() - t0)
            if args.json:  # the pairs done so far, rewritten after each pair
                with open(args.json, "w") as f:
                    json.dump({"rows": rows, "load_start": load_start, "args": vars(args), "report": text}, f,
                              indent=1, default=str)
    print(text)


if __name__ == "__main__":
    main()
