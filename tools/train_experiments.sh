#!/usr/bin/env bash
# Trains the paper's ablations on the CMU pair (docs/results_cmu_ablations.md) and the 3DPW
# body model (docs/results_3dpw.md), from the research configs in experiments/configs/.
# CPU-sized; each run prints progress lines.
#   bash tools/train_experiments.sh
# The shipped starter has a recipe of its own (about 5 h on one CPU thread):
#   python -m model_core train --config cmu_starter_recipe
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
configs=(experiments/configs/cmu_remos_body.toml experiments/configs/cmu_no_diffusion.toml
         experiments/configs/cmu_no_cost_xa.toml experiments/configs/cmu_no_reaction_loss.toml somof_body)
for cfg in "${configs[@]}"; do
  echo "== training $cfg" >&2
  "$PY" -m model_core train --config "$cfg"
done
