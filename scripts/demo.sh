#!/usr/bin/env bash
# The built-in demo: synthesise a held-out recording, run the full pipeline (segmentation
# network, CSA6D, Kalman tracking) over Zenoh with the demo models, and print the report.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
mkdir -p demo
REC=demo/demo.mcap
if [ ! -f "$REC" ]; then
  $BIN/csa6d synth "$REC" --frames 120 --seed 1000 --width 320 --height 240 --camera handheld
fi
$BIN/csa6d info "$REC"
echo
ARGS=()
if [ -f models/demo/seg-small.pt ]; then ARGS+=(--segmenter network); fi
if [ ! -f models/demo/csa6d-small.pt ]; then
  echo "models/demo/csa6d-small.pt is missing: running the ORACLE estimator instead (ground truth + noise)" >&2
  ARGS+=(--estimator oracle)
fi
$BIN/csa6d run "$REC" -o demo/result.mcap "${ARGS[@]}"
echo
$BIN/csa6d eval "$REC" demo/result.mcap --json demo/report.json
echo
echo "output: demo/result.mcap (open it in Foxglove with demo/demo.mcap), report: demo/report.json"
