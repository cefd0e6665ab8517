"""Command line: ``emos train`` (more subcommands register in :func:`build_parser`)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

logger = logging.getLogger("emos_plugin")


def _float_list(text: str) -> list[float]:
    return [float(x) for x in text.replace(",", " ").split()]


def add_train_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train EMOS on an MO-Gymnasium env; writes front.png, front.csv, summary.json")
    p.add_argument("--env", required=True, help="MO-Gymnasium env id, e.g. mo-hopper-2d-v4")
    p.add_argument("--steps", type=int, required=True, help="total environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/emos", help="output folder (default: runs/emos)")
    p.add_argument("--ref-point", type=_float_list, default=None,
                   help="hypervolume reference point, e.g. '-100,-100' (default: -100 per objective)")
    p.add_argument("--pop-size", type=int, default=4)
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--steps-per-iteration", type=int, default=2048)
    p.add_argument("--warmup-iterations", type=int, default=80)
    p.add_argument("--evolutionary-iterations", type=int, default=20)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--wandb-mode", choices=["offline", "online", "disabled"], default=None,
                   help="default: $WANDB_MODE or offline")
    p.add_argument("--project", default="emos-plugin", help="wandb project")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    from emos_plugin import EMOS
    from emos_plugin.plotting import plot_fronts, write_front_csv

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    agent = EMOS(args.env, seed=args.seed, pop_size=args.pop_size, num_envs=args.num_envs,
                 steps_per_iteration=args.steps_per_iteration, warmup_iterations=args.warmup_iterations,
                 evolutionary_iterations=args.evolutionary_iterations, gamma=args.gamma,
                 log=args.wandb_mode != "disabled", wandb_mode=args.wandb_mode, wandb_dir=str(out),
                 project_name=args.project, progress_bar=not args.no_progress)
    ref = np.array(args.ref_point if args.ref_point is not None else [-100.0] * agent.reward_dim)
    agent.check_train_args(args.steps, ref)  # fail before training starts
    agent.train(args.steps, ref_point=ref)
    front = np.array(agent.archive.evaluations)
    write_front_csv(front, out / "front.csv")
    plot_fronts({"EMOS": front}, out / "front.png",
                title=f"EMOS on {args.env}: {agent.global_step:,} steps, seed {args.seed}")
    from morl_baselines.common.performance_indicators import cardinality, expected_utility, hypervolume, sparsity
    from morl_baselines.common.weights import equally_spaced_weights

    summary = {"env": args.env, "seed": args.seed, "global_step": agent.global_step, "generations": agent.generation,
               "hypervolume": hypervolume(ref, list(front)), "sparsity": sparsity(list(front)),
               "eum": expected_utility(list(front), equally_spaced_weights(agent.reward_dim, 50)),
               "cardinality": cardinality(list(front)), "front": front.tolist(),
               "seconds": {k: round(v, 1) for k, v in agent.timings.items()}, "config": agent.get_config()}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    logger.info("front written to %s (hypervolume %.1f, EUM %.2f)", out / "front.png", summary["hypervolume"], summary["eum"])
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="emos", description="EMOS for morl-baselines")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except ValueError as err:
        parser.exit(2, f"emos: error: {err}\n")


if __name__ == "__main__":
    sys.exit(main())
