#!/usr/bin/env bash
# Resumable: the YCB-Video pose network fine-tuned on the textured renders (configs/train-ycbv-textured.toml,
# renders of scripts/train-seg-ycbv-textured.sh), then a refiner trained on its last epoch
# (configs/train-ycbv-textured-refiner.toml). Log: out/runs/ycbv-pose-textured/train.log
#   nohup bash scripts/train-ycbv-textured.sh &
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
POSE=out/runs/ycbv-pose-textured
REF=out/runs/ycbv-textured-refiner
mkdir -p "$POSE"
exec >>"$POSE/train.log" 2>&1
echo "== $(date -u +%FT%TZ) start"
if [ ! -f "$POSE/pose-final.pt" ]; then
  if [ -f "$POSE/state.pt" ]; then
    "$BIN/csa6d" train --config configs/train-ycbv-textured.toml --resume
  else
    "$BIN/csa6d" train --config configs/train-ycbv-textured.toml
  fi
  cp "$POSE/last.pt" "$POSE/pose-final.pt"
fi
if [ -f "$REF/state.pt" ]; then
  "$BIN/csa6d" train --config configs/train-ycbv-textured-refiner.toml --resume
else
  "$BIN/csa6d" train --config configs/train-ycbv-textured-refiner.toml
fi
echo "== $(date -u +%FT%TZ) done"
