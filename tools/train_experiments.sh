#!/usr/bin/env bash
# Trains the models behind docs/results.md (after the starter: `python -m model_core train
# --config cmu_starter`). CPU-sized; each run prints progress lines.
#   bash tools/train_experiments.sh            the paper's ablations and 3DPW (Experiments 1-2)
#   bash tools/train_experiments.sh starter    issue 13's starter experiments, in dependency order
#                                              (~4.5 h on one CPU thread; the prior continuation
#                                              starts from the frozen-prior run's prior, the v5
#                                              fine-tune from the v5 run; the v3.1 control
#                                              from the shipped v3 file)
#   bash tools/train_experiments.sh v12        the shipped starter v12's body, from the v3.2 file
#                                              (~100 min on 2 CPU threads; then `set-defaults`,
#                                              see model_core/checkpoints/MODEL_CARD.md)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
case "${1:-ablations}" in
  ablations) configs=(experiments/cmu_remos_body experiments/cmu_no_diffusion experiments/cmu_no_cost_xa
                      experiments/cmu_no_reaction_loss somof_body) ;;
  starter) configs=(experiments/cmu_starter_v3_window_layout experiments/cmu_starter_v3_foot_loss
                    experiments/cmu_starter_v4_frozen_prior experiments/cmu_prior_longer
                    experiments/cmu_starter_v5_factorized experiments/cmu_starter_v5_factorized_smooth
                    experiments/cmu_starter_v3_continued) ;;
  v12) configs=(experiments/cmu_starter_v9_window_feet experiments/cmu_starter_v9_window_feet_bone400
                experiments/cmu_starter_v10_foot_steps experiments/cmu_starter_v12_known_frames) ;;
  *) echo "usage: bash tools/train_experiments.sh [ablations|starter|v12]" >&2; exit 2 ;;
esac
for cfg in "${configs[@]}"; do
  echo "== training $cfg" >&2
  "$PY" -m model_core train --config "$cfg"
done
