"""Command line: ``emos train``, ``emos evaluate``, ``emos run`` (subcommands register in :func:`build_parser`)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

from emos_plugin.cliargs import join_negative_values, number_list
from emos_plugin.config import DEFAULT_GAMMA, ENV_STACKS, PRESETS

logger = logging.getLogger("emos_plugin")


def add_train_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train EMOS on an MO-Gymnasium env; writes front.png, front.csv, summary.json")
    p.add_argument("--env", required=True, help="MO-Gymnasium env id, e.g. mo-hopper-2d-v4")
    p.add_argument("--steps", type=int, required=True, help="total environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/emos", help="output folder (default: runs/emos)")
    p.add_argument("--ref-point", type=number_list, default=None,
                   help="hypervolume reference point, e.g. '-100,-100' (default: -100 per objective)")
    p.add_argument("--pop-size", type=int, default=4)
    p.add_argument("--preset", choices=list(PRESETS), default="default",
                   help="named EMOS configuration: default, thesis, or independent (the control)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="training sub-envs per member, >= 1 (default: the preset's learner, as EMOS(): "
                        "morl-baselines' 4 under --preset thesis, else the env's "
                        "emos_plugin.learner.LEARNER_PRESETS entry, else 4)")
    p.add_argument("--steps-per-iteration", type=int, default=None,
                   help="rollout length per sub-env and iteration, >= 1 (default: the preset's learner, as "
                        "EMOS(): morl-baselines' 2048 under --preset thesis, else the env's LEARNER_PRESETS "
                        "entry, else 2048)")
    p.add_argument("--num-minibatches", type=int, default=None,
                   help="minibatches per epoch, in [1, num_envs x steps_per_iteration // 2] (default: the preset's "
                        "learner, as EMOS(): morl-baselines' 32 under --preset thesis, else the env's "
                        "LEARNER_PRESETS entry, else 32)")
    p.add_argument("--warmup-iterations", type=int, default=None,
                   help="MOPPO iterations per member in the warm-up, >= 1 (default: derived from --steps, "
                        "emos_plugin.config.budget_schedule, as EMOS())")
    p.add_argument("--evolutionary-iterations", type=int, default=None,
                   help="MOPPO iterations of the selected member per generation, >= 1 (default: derived from "
                        "the warm-up, as EMOS())")
    p.add_argument("--gamma", type=float, default=DEFAULT_GAMMA,
                   help=f"discount factor, in (0, 1] (default: {DEFAULT_GAMMA}, as EMOS())")
    p.add_argument("--wandb-mode", choices=["offline", "online", "disabled"], default=None,
                   help="default: $WANDB_MODE or offline")
    p.add_argument("--project", default="emos-plugin", help="wandb project")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--checkpoint-dir", default=None,
                   help="write DIR/latest.pt atomically after every --checkpoint-every warm-up iterations/generations")
    p.add_argument("--checkpoint-every", type=int, default=1, help="checkpoint interval (default: 1)")
    p.add_argument("--workers", type=int, default=1,
                   help="processes (or Ray actors) training members side by side (default: 1, this process)")
    p.add_argument("--torch-threads", type=int, default=1,
                   help="torch threads of this process, >= 0 (default: 1; 0: torch's default, one per core). With "
                        "MOPPO's small networks a second thread contending with any other busy process slows "
                        "training several-fold (scripts/demo.sh)")
    p.add_argument("--backend", choices=["inline", "process", "ray"], default=None,
                   help="where members train: inline (default for --workers 1), process (default otherwise), ray")
    p.add_argument("--address", default=None, help="Ray cluster address for --backend ray (default: local Ray)")
    p.add_argument("--member-normalizers", action=argparse.BooleanOptionalAction, default=None,
                   help="each member owns its normalizer statistics (needed for --workers > 1), or all share one "
                        "set (default: the preset's; the README's defaults table)")
    p.add_argument("--env-stack", choices=list(ENV_STACKS), default=None,
                   help="training env stack: vector (one vector-level normalization) or per-env (MOPPO's wrappers "
                        "on every sub-env, as PGMORL) (default: the preset's; the README's defaults table)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue from --checkpoint-dir/latest.pt if it exists (same arguments as the first run: "
                            "another --seed, --preset, configuration or normalizer mode is refused)")
    again.add_argument("--overwrite", action="store_true",
                       help="start a new run even if --checkpoint-dir already holds a checkpoint (it is replaced); "
                            "without --resume or --overwrite such a folder is refused")
    p.add_argument("--allow-config-change", action="store_true",
                   help="with --resume: continue even if --seed, --preset, the configuration or the normalizer mode "
                        "differ from the checkpoint's (each change is logged)")
    p.add_argument("--allow-unsealed", action="store_true",
                   help="with --resume: accept a checkpoint without a seal (its contents cannot be verified)")
    p.set_defaults(func=cmd_train)


def check_checkpoint_dir(folder: Path, env: str, resume: bool, overwrite: bool,
                         args: argparse.Namespace | None = None, config: dict | None = None) -> None:
    """Refuse a checkpoint folder that already holds a checkpoint unless ``resume`` or ``overwrite``.

    With ``resume`` the checkpoint is read (its seal verified; an unsealed one only with
    ``args.allow_unsealed``), must be of ``env`` and, given ``args`` and ``config``, of the same run
    (:func:`emos_plugin.cliargs.check_resume`). Raises ``ValueError`` (one line naming the option).
    """
    from emos_plugin.cliargs import check_resume
    from emos_plugin.persistence import LATEST, describe_checkpoint, read_checkpoint

    latest = folder / LATEST
    if not latest.exists():
        return
    if not resume and not overwrite:
        raise ValueError(f"--checkpoint-dir {folder} already holds a checkpoint ({describe_checkpoint(latest)}); "
                         f"pass --resume to continue it or --overwrite to replace it with a new run")
    if resume:
        ckpt = read_checkpoint(latest, allow_unsealed=bool(getattr(args, "allow_unsealed", False)))
        trained_on = _trained_on(ckpt)
        if trained_on != env:
            raise ValueError(f"--resume: {latest} was trained on {trained_on}, not --env {env}")
        if args is not None and config is not None:
            check_resume(ckpt, args, config, args.allow_config_change)


def _config_overrides(args: argparse.Namespace) -> dict:
    """EMOSConfig fields set on the command line (None: the preset's value)."""
    given = {"member_normalizers": args.member_normalizers, "env_stack": getattr(args, "env_stack", None)}
    return {k: v for k, v in given.items() if v is not None}


def cmd_train(args: argparse.Namespace) -> int:
    from emos_plugin import EMOS
    from emos_plugin.cliargs import resolve_learner_sizes, train_config
    from emos_plugin.plotting import objective_names, plot_fronts, write_front_csv
    from emos_plugin.config import warmup_steps
    from emos_plugin.preflight import check_output_dir, make_env
    from emos_plugin.reference import check_ref_point, env_return_bound
    from emos_plugin.workers import check_parallel

    if args.torch_threads < 0:
        raise ValueError(f"--torch-threads must be an integer >= 0 (0: torch's default); got {args.torch_threads}")
    resolve_learner_sizes(args)  # --num-envs / --steps-per-iteration / --num-minibatches left out: the learner's
    config = train_config(args.preset, args.pop_size, _config_overrides(args))
    try:
        check_parallel(args.workers, args.backend, args.address, config.member_normalizers)
    except ValueError as err:
        raise ValueError(f"--workers/--backend/--address: {err} (--member-normalizers)") from None
    # a derived warm-up needs at least one iteration per member (the same check as EMOS.check_train_args)
    need = warmup_steps(args.warmup_iterations or 1, args.pop_size, args.num_envs, args.steps_per_iteration)
    if args.steps < need:  # the same check as EMOS.check_train_args, before a wandb run is opened
        raise ValueError(f"total_timesteps must be >= {need} for the warm-up (warmup_iterations x pop_size x "
                         f"num_envs x steps_per_iteration); got {args.steps} (--steps)")
    if args.resume and args.checkpoint_dir is None:
        raise ValueError("--resume needs --checkpoint-dir (the folder of latest.pt)")
    if args.overwrite and args.checkpoint_dir is None:
        raise ValueError("--overwrite needs --checkpoint-dir (the folder of latest.pt)")
    if (args.allow_config_change or args.allow_unsealed) and not args.resume:
        raise ValueError("--allow-config-change and --allow-unsealed apply only with --resume")
    probe = make_env(args.env, "--env")  # a bad id fails before any folder is created
    bound = env_return_bound(probe)
    probe.close()
    ref = check_ref_point(args.ref_point if args.ref_point is not None else [-100.0] * len(bound), bound, "--ref-point")
    # every output location is created and test-written before anything trains
    out = check_output_dir(args.out, "--out")
    if (args.wandb_mode or os.environ.get("WANDB_MODE") or "offline") != "disabled":
        check_output_dir(out / "wandb", "--out (its wandb folder)")
    if args.checkpoint_dir is not None:
        check_checkpoint_dir(check_output_dir(args.checkpoint_dir, "--checkpoint-dir"), args.env, args.resume,
                             args.overwrite, args, config.to_dict())
    if args.torch_threads:
        import torch

        torch.set_num_threads(args.torch_threads)
    agent = EMOS(args.env, seed=args.seed, pop_size=args.pop_size, num_envs=args.num_envs,
                 steps_per_iteration=args.steps_per_iteration, num_minibatches=args.num_minibatches,
                 warmup_iterations=args.warmup_iterations,
                 evolutionary_iterations=args.evolutionary_iterations, gamma=args.gamma,
                 log=args.wandb_mode != "disabled", wandb_mode=args.wandb_mode, wandb_dir=str(out),
                 project_name=args.project, progress_bar=not args.no_progress, preset=args.preset,
                 workers=args.workers, backend=args.backend, address=args.address, **_config_overrides(args))
    agent.check_train_args(args.steps, ref)  # fail before training starts
    started = time.perf_counter()
    agent.train(args.steps, ref_point=ref, checkpoint_dir=args.checkpoint_dir, checkpoint_every=args.checkpoint_every,
                resume=args.resume, resume_changes=args.allow_config_change, allow_unsealed=args.allow_unsealed)
    train_seconds = time.perf_counter() - started
    front = np.array(agent.archive.evaluations)
    write_front_csv(front, out / "front.csv")
    plot_fronts({"EMOS": front}, out / "front.png",
                title=f"EMOS on {args.env}: {agent.global_step:,} steps, seed {args.seed}",
                objective_names=objective_names(args.env, agent.reward_dim))
    from morl_baselines.common.performance_indicators import cardinality, expected_utility, hypervolume, sparsity
    from morl_baselines.common.weights import equally_spaced_weights

    summary = {"env": args.env, "seed": args.seed, "preset": agent.preset, "workers": agent.workers,
               "backend": agent.backend, "global_step": agent.global_step,
               "eval_steps": agent.eval_steps, "generations": agent.generation,
               "warmup_iterations": agent.warmup_iterations, "evolutionary_iterations": agent.evolutionary_iterations,
               "children_dominated_share": agent.children_dominated_share(),
               "children_accepted_share": agent.children_accepted_share(),
               "hypervolume": hypervolume(ref, list(front)), "sparsity": sparsity(list(front)),
               "eum": expected_utility(list(front), equally_spaced_weights(agent.reward_dim, 50)),
               "cardinality": cardinality(list(front)), "front": front.tolist(),
               "seconds": {k: round(v, 1) for k, v in agent.timings.items()},
               "train_wall_seconds": round(train_seconds, 1),
               "steps_per_second": round(agent.global_step / max(train_seconds, 1e-9), 1), "config": agent.get_config()}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    logger.info("front written to %s (hypervolume %.1f, EUM %.2f)", out / "front.png", summary["hypervolume"], summary["eum"])
    return 0


def _trained_on(ckpt: dict) -> str:
    """The env id of a checkpoint read by ``read_checkpoint``; ``CheckpointError`` if the key is missing."""
    from emos_plugin.persistence import CheckpointError

    env = ckpt["init_args"].get("env_id") if isinstance(ckpt.get("init_args"), dict) else None
    if not isinstance(env, str):
        raise CheckpointError("checkpoint key init_args.env_id is missing")
    return env


def _population(ckpt: dict, members: str):
    """``Population.from_checkpoint``, with a missing key of a (sealed but incomplete) checkpoint as one line."""
    from emos_plugin.inference import Population
    from emos_plugin.persistence import CheckpointError

    try:
        return Population.from_checkpoint(ckpt, members=members)
    except (KeyError, IndexError) as err:
        raise CheckpointError(f"checkpoint key {err} is missing or incomplete") from None


def _checkpoint_env(path: str, env: str | None, allow_unsealed: bool = False) -> tuple[dict, Path]:
    """Read a checkpoint for ``evaluate``/``run`` and check that it was trained on ``env``."""
    from emos_plugin.persistence import read_checkpoint, resolve_checkpoint

    ckpt_path = resolve_checkpoint(path)
    ckpt = read_checkpoint(ckpt_path, allow_unsealed)
    trained_on = _trained_on(ckpt)
    if env is not None and env != trained_on:
        raise ValueError(f"{ckpt_path} was trained on {trained_on}, not {env}")
    return ckpt, ckpt_path


def front_metrics(points: np.ndarray, ref: np.ndarray, num_weights: int = 50) -> dict:
    """Hypervolume, EUM (``num_weights`` equally spaced weights), sparsity and cardinality of a front."""
    from morl_baselines.common.performance_indicators import cardinality, expected_utility, hypervolume, sparsity
    from morl_baselines.common.weights import equally_spaced_weights

    front = list(np.atleast_2d(points))
    return {"hypervolume": float(hypervolume(ref, front)), "sparsity": float(sparsity(front)),
            "eum": float(expected_utility(front, equally_spaced_weights(len(ref), num_weights))),
            "cardinality": int(cardinality(front))}


def add_evaluate_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="re-evaluate a checkpoint's policies: front, HV/EUM/sparsity/cardinality, front PNG")
    p.add_argument("checkpoint", help="checkpoint file or folder with latest.pt")
    p.add_argument("--env", default=None, help="MO-Gymnasium env id (must be the checkpoint's; default: the checkpoint's)")
    p.add_argument("--members", choices=["archive", "population"], default="archive",
                   help="the Pareto archive (default) or the current population")
    p.add_argument("--episodes", type=int, default=5, help="evaluation episodes per policy (default: 5)")
    p.add_argument("--seed", type=int, default=0, help="episode e starts from reset(seed=SEED+e)")
    p.add_argument("--ref-point", type=number_list, default=None, help="hypervolume reference point (default: -100 each)")
    p.add_argument("--out", default=None, help="output folder (default: CHECKPOINT_DIR/evaluate)")
    p.add_argument("--allow-unsealed", action="store_true", help="accept a checkpoint without a seal")
    p.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from morl_baselines.common.pareto import get_non_pareto_dominated_inds

    from emos_plugin.evaluation import evaluate_networks
    from emos_plugin.plotting import plot_fronts, write_front_csv
    from emos_plugin.preflight import check_output_dir

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1; got {args.episodes}")
    from emos_plugin.preflight import make_env
    from emos_plugin.reference import check_ref_point, env_return_bound

    ckpt, path = _checkpoint_env(args.checkpoint, args.env, args.allow_unsealed)
    pop = _population(ckpt, args.members)
    probe = make_env(pop.env_id, "the checkpoint's env")
    bound = env_return_bound(probe)
    probe.close()
    ref = check_ref_point(args.ref_point if args.ref_point is not None else [-100.0] * pop.reward_dim, bound,
                          "--ref-point")
    out = check_output_dir(Path(args.out) if args.out else path.parent / "evaluate", "--out")
    returns = np.stack([evaluate_networks([m.network], pop.env_id, m.obs_stats, args.episodes, pop.gamma, args.seed)[0]
                        for m in pop.members])  # (P, E, m)
    evals = returns.mean(axis=1)
    front = evals[get_non_pareto_dominated_inds(evals)]
    write_front_csv(front, out / "front.csv")
    stored = pop.evaluations[get_non_pareto_dominated_inds(pop.evaluations)]
    plot_fronts({"re-evaluated": front, "stored in checkpoint": stored}, out / "front.png",
                title=f"{pop.env_id}: {path.name}, step {ckpt['progress']['global_step']:,}")
    summary = {"checkpoint": str(path), "env": pop.env_id, "members": args.members, "episodes": args.episodes,
               "global_step": ckpt["progress"]["global_step"], "generation": ckpt["progress"]["generation"],
               "ref_point": ref.tolist(), **front_metrics(front, ref), "front": front.tolist(),
               "evaluations": evals.tolist(), "stored_evaluations": pop.evaluations.tolist(),
               "stored": front_metrics(stored, ref)}
    (out / "evaluation.json").write_text(json.dumps(summary, indent=2))
    logger.info("%d policies, front of %d: hypervolume %.1f, EUM %.2f, sparsity %.1f (stored: HV %.1f); written to %s",
                len(pop), summary["cardinality"], summary["hypervolume"], summary["eum"], summary["sparsity"],
                summary["stored"]["hypervolume"], out)
    return 0


def add_run_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="one episode with per-step policy selection; plot (and video) of the episode")
    p.add_argument("checkpoint", help="checkpoint file or folder with latest.pt")
    p.add_argument("--env", default=None, help="MO-Gymnasium env id (must be the checkpoint's; default: the checkpoint's)")
    p.add_argument("--strategy", default="preference", help="preference, regret, uncertainty or critic")
    p.add_argument("--weights", type=number_list, default=None, help="preference weights, e.g. 0.8,0.2 (sum 1)")
    p.add_argument("--schedule", default=None,
                   help="weights over time, STEP:W1,W2;STEP:W1,W2 (e.g. '0:1,0;300:0,1'); replaces --weights")
    p.add_argument("--target", type=number_list, default=None,
                   help="target point of regret/uncertainty (default: the ideal point of the members)")
    p.add_argument("--alpha", type=float, default=0.5, help="uncertainty weight of the 'uncertainty' strategy, [0, 1]")
    p.add_argument("--min-dwell", type=int, default=1, help="minimum steps a member acts before a switch (default: 1)")
    p.add_argument("--members", choices=["archive", "population"], default="archive")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode's reset")
    p.add_argument("--max-steps", type=int, default=None, help="end the episode after this many steps (default: env's limit)")
    p.add_argument("--out", default=None, help="output folder (default: CHECKPOINT_DIR/run)")
    p.add_argument("--video", default=None, help="also write an MP4 of the episode (needs off-screen MuJoCo rendering)")
    p.add_argument("--allow-unsealed", action="store_true", help="accept a checkpoint without a seal")
    p.set_defaults(func=cmd_run)


VIDEO_HELP = ("off-screen MuJoCo rendering is not available (MUJOCO_GL={gl}: {err}). Set MUJOCO_GL=egl (EGL of a GPU "
              "driver or Mesa, e.g. Debian's libegl1 + libgl1-mesa-dri) or install OSMesa (Debian: apt-get install "
              "libosmesa6) and set MUJOCO_GL=osmesa, then rerun with --video")


def _probe_rendering(env_id: str, timeout: float = 120.0) -> str | None:
    """Render one frame of ``env_id`` off-screen in a child process; None if it works, else how to fix it.

    A child process keeps a failing or crashing GL backend out of this one (MuJoCo picks its backend
    from ``MUJOCO_GL`` once, at import).
    """
    import os
    import subprocess

    code = ("import mo_gymnasium as g; e = g.make(%r, render_mode='rgb_array'); e.reset(seed=0); "
            "f = e.render(); assert f is not None and f.ndim == 3, 'render() returned no frame'" % env_id)
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return VIDEO_HELP.format(gl=os.environ.get("MUJOCO_GL"), err=f"rendering probe timed out after {timeout:.0f} s")
    if proc.returncode == 0:
        return None
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    return VIDEO_HELP.format(gl=os.environ.get("MUJOCO_GL"), err=lines[-1] if lines else f"exit code {proc.returncode}")


def cmd_run(args: argparse.Namespace) -> int:
    import os

    import mo_gymnasium as mo_gym

    from emos_plugin.inference import PopulationPolicy, check_weights, parse_schedule, plot_rollout, rollout
    from emos_plugin.preflight import check_output_dir

    if args.max_steps is not None and args.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1; got {args.max_steps}")
    try:
        weights = parse_schedule(args.schedule) if args.schedule else args.weights
    except ValueError as err:
        raise ValueError(f"--schedule {args.schedule!r}: {err}") from None
    ckpt, path = _checkpoint_env(args.checkpoint, args.env, args.allow_unsealed)
    pop = _population(ckpt, args.members)
    for step, w in getattr(weights, "breakpoints", []):  # every breakpoint, not only those an episode reaches
        try:
            check_weights(w, pop.reward_dim)
        except ValueError as err:
            raise ValueError(f"--schedule at step {step}: {err}") from None
    if weights is None and args.strategy in ("preference", "critic"):
        raise ValueError(f"--strategy {args.strategy} needs --weights or --schedule")
    policy = PopulationPolicy(pop, args.strategy, weights=weights, target=args.target, alpha=args.alpha,
                              min_dwell=args.min_dwell)
    out = check_output_dir(Path(args.out) if args.out else path.parent / "run", "--out")
    if args.video:
        check_output_dir(Path(args.video).parent, "--video (its folder)")
    render, video_error = False, None
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    if args.video:
        os.environ.setdefault("MUJOCO_GL", "egl")
        video_error = _probe_rendering(pop.env_id)
        render = video_error is None
        if not render and "mujoco" not in sys.modules:
            os.environ.pop("MUJOCO_GL")  # a broken GL backend would stop even `import mujoco`; run without video
    env = mo_gym.make(pop.env_id, render_mode="rgb_array" if render else None)
    result = rollout(policy, env, seed=args.seed, render=render, max_steps=args.max_steps)
    env.close()
    label = args.schedule or (",".join(f"{x:g}" for x in args.weights) if args.weights else "")
    plot_rollout(result, out / "run.png", title=f"{pop.env_id}: {args.strategy} {label}".strip())
    summary = {"checkpoint": str(path), "env": pop.env_id, "strategy": args.strategy, "weights": args.weights,
               "schedule": args.schedule, "seed": args.seed, "steps": int(len(result.rewards)),
               "vector_return": result.vector_return.tolist(),
               "discounted_return": result.discounted_return(pop.gamma).tolist(),
               "scalarized_return": None if result.weights is None else result.scalarized_return(),
               "switches": policy.switches, "acting": result.acting.tolist(), "members": result.labels}
    (out / "run.json").write_text(json.dumps(summary, indent=2))
    logger.info("%d steps, vector return %s, %d switches among %d members used; plot %s", summary["steps"],
                np.round(result.vector_return, 1).tolist(), policy.switches, len(set(summary["acting"])), out / "run.png")
    if args.video:
        if not render:
            logger.error("no video written: %s", video_error)
            return 1
        import imageio.v2 as imageio

        video = Path(args.video)
        tmp = video.with_name(video.stem + ".tmp" + video.suffix)
        imageio.mimsave(tmp, result.frames, fps=env.metadata.get("render_fps", 30) if hasattr(env, "metadata") else 30)
        tmp.replace(video)
        logger.info("video written to %s (%d frames)", video, len(result.frames))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="emos", description="EMOS for morl-baselines")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    add_evaluate_parser(sub)
    add_run_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as err:  # bad input, unreadable checkpoints, unwritable outputs: one line
        if args.verbose:
            logger.exception("emos %s failed", args.command)
        parser.exit(2, f"emos: error: {err}\n")


if __name__ == "__main__":
    sys.exit(main())
