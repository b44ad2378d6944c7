#!/usr/bin/env bash
# Resumable: the YCB-Video pose network fine-tuned on the textured renders
# (configs/train-ycbv-textured.toml; the renders of scripts/train-seg-ycbv-textured.sh).
# Log: out/runs/ycbv-pose-textured/train.log
#   nohup bash scripts/train-ycbv-textured.sh &
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
RUN=out/runs/ycbv-pose-textured
mkdir -p "$RUN"
exec >>"$RUN/train.log" 2>&1
echo "== $(date -u +%FT%TZ) start"
if [ -f "$RUN/state.pt" ]; then
  "$BIN/csa6d" train --config configs/train-ycbv-textured.toml --resume
else
  "$BIN/csa6d" train --config configs/train-ycbv-textured.toml
fi
echo "== $(date -u +%FT%TZ) done"
