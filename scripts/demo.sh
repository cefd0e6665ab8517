#!/usr/bin/env bash
# The main job: a short EMOS training on mo-hopper-2d-v4 (400k environment steps) with the learner `emos train`
# and EMOS(env) train by default: the env's learner (its emos_plugin.learner.LEARNER_PRESETS entry over
# morl-baselines' MOPPO values), rollout size included; warm-up and generations are counted in its iterations.
# Writes runs/demo/front.png, runs/demo/front.csv, runs/demo/summary.json (with the run's wall time,
# training steps per second and the machine) and an offline wandb run.
# To update the README's quoted figures: cp runs/demo/summary.json docs/demo-summary.json and
# cp runs/demo/front.csv docs/demo-front.csv, then quote them (tests/test_demo_figures.py checks it).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
export WANDB_MODE="${WANDB_MODE:-offline}"
# One torch thread unless told otherwise: with torch's default (a thread per core) and another busy process on
# the 2-core machine of docs/demo-summary.json, the demo's first 80 s ran at about 190 training steps/s, with one
# thread at about 1,500.
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
start=$(date +%s)
emos train --env mo-hopper-2d-v4 --steps 400000 --seed 0 --warmup-iterations 5 --evolutionary-iterations 4 \
  --out runs/demo "$@"
DEMO_SECONDS=$(( $(date +%s) - start )) python - <<'PY'
import json, os, platform, subprocess
path = "runs/demo/summary.json"
s = json.load(open(path))
model = next((l.split(":", 1)[1].strip() for l in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
              if l.startswith("Model name:")), platform.processor() or "unknown")
s["demo_wall_seconds"] = int(os.environ["DEMO_SECONDS"])
s["machine"] = f"{model}, {os.cpu_count()} cores, load average {tuple(round(x, 2) for x in os.getloadavg())} at the end"
json.dump(s, open(path, "w"), indent=2)
print(f"demo: {s['global_step']:,} steps in {s['demo_wall_seconds']} s ({s['steps_per_second']:.0f} training steps/s); "
      f"hypervolume {s['hypervolume']:,.0f}, EUM {s['eum']:.1f}; machine: {s['machine']}")
PY
