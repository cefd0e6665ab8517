#!/usr/bin/env bash
# The main job: a short EMOS training on mo-hopper-2d-v4 (about 3-4 minutes on 2 CPU cores).
# Writes runs/demo/front.png, runs/demo/front.csv, runs/demo/summary.json and an offline wandb run.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
export WANDB_MODE="${WANDB_MODE:-offline}"
emos train --env mo-hopper-2d-v4 --steps 400000 --seed 0 \
  --num-envs 4 --steps-per-iteration 2048 --warmup-iterations 5 --evolutionary-iterations 4 \
  --out runs/demo "$@"
