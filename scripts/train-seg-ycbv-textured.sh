#!/usr/bin/env bash
# Resumable: renders what is missing of the textured YCB-Video renders, then trains (or resumes)
# configs/train-seg-ycbv-textured.toml. Log: out/runs/ycbv-seg-textured/train.log
#   nohup bash scripts/train-seg-ycbv-textured.sh &
exec "$(dirname "$0")/render-and-train-seg.sh" configs/train-seg-ycbv-textured.toml out/runs/ycbv-seg-textured \
  "out/data/ycbv-val3 9001-9030" "out/data/ycbv-train3 ${SEEDS:-1-2400}"
