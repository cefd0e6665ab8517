"""Evidence for per-step policy selection at inference (issue 4, section 4; docs/inference.md).

Two steps, both resumable and deterministic:

    python scripts/inference_evidence.py train --seeds 0 1 2 --steps 800000 --out runs/inference
    python scripts/inference_evidence.py evaluate --seeds 0 1 2 --out runs/inference --docs docs

``train`` trains one EMOS population per seed on mo-hopper-2d-v4 (scaled-down warm-up), with a
checkpoint folder per seed (re-running it resumes). ``evaluate`` loads the checkpoints and
measures, over evaluation episodes with a preference that switches mid-episode:
(a) the best single archive member for the average preference, (b) ``preference`` selection,
(c) ``critic`` selection; writes ``results.json``, a Markdown table and the figures.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

logger = logging.getLogger("inference_evidence")

ENV_ID = "mo-hopper-2d-v4"
TRAIN = dict(pop_size=4, num_envs=4, steps_per_iteration=2048, warmup_iterations=16, evolutionary_iterations=8,
             gamma=0.99)
REF_POINT = [-100.0, -100.0]


def cmd_train(args: argparse.Namespace) -> int:
    from emos_plugin import EMOS

    for seed in args.seeds:
        ckpt_dir = Path(args.out) / f"seed{seed}"
        agent = EMOS(args.env, seed=seed, log=False, progress_bar=False, **TRAIN)
        t0 = time.time()
        agent.train(args.steps, ref_point=np.array(REF_POINT), checkpoint_dir=ckpt_dir, resume=True)
        logger.info("seed %d: %d steps, %d generations, %.0f s; front %s", seed, agent.global_step, agent.generation,
                    time.time() - t0, np.round(np.array(agent.archive.evaluations), 1).tolist())
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("train", help="train one population per seed (resumes from its checkpoint)")
    p.add_argument("--env", default=ENV_ID)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=800_000)
    p.add_argument("--out", default="runs/inference")
    p.set_defaults(func=cmd_train)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
