#!/usr/bin/env bash
# Trains the shipped `lite` model on a folder of labelled recordings and evaluates it on the
# recordings held out by the training split (the same split: by recording name and seed).
# Usage: models/scripts/train_lite.sh DATA_DIR [MINUTES] [CONFIG]
# Writes models/<config>.onnx (+ .frame/.fusion), <config>.curve.png, <config>.eval.md.
set -euo pipefail
data=$(realpath "${1:?usage: train_lite.sh DATA_DIR [MINUTES] [CONFIG]}")
minutes=${2:-30}
config=${3:-lite}
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
py="${WAYFASTER_VENV:-$HOME/.cache/wayfaster/venv}/bin/python"
cd "$root/models"
nice "$py" -m wayfaster_train train --config "$config" --data "$data" --out . --max-minutes "$minutes" --val-fraction 0.2 --seed 0
nice "$py" -m wayfaster_train eval --model "$config.onnx" --data "$data" --split val --val-fraction 0.2 --seed 0 --max-samples "${EVAL_SAMPLES:-300}" --table "$config.eval.md"
