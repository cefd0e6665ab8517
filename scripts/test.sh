#!/usr/bin/env bash
# The whole test suite (CPU only), after the same set-up as the demo.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
export WANDB_MODE=disabled
python -m pytest -q "$@"
