#!/usr/bin/env bash
# Trains the models behind docs/results.md (after the starter: `python -m model_core train
# --config cmu_starter`). CPU-sized; each run prints progress lines. Usage: bash tools/train_experiments.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
for cfg in experiments/cmu_remos_body experiments/cmu_no_diffusion experiments/cmu_no_cost_xa \
           experiments/cmu_no_reaction_loss somof_body; do
  echo "== training $cfg" >&2
  "$PY" -m model_core train --config "$cfg"
done
