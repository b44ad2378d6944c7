#!/usr/bin/env bash
# Create (or reuse) a virtual environment and install the project with its test extras.
# torch: take the CPU wheel 2.13.0 when pip can find it locally (no CUDA download);
# elsewhere any torch>=2.3 that pip resolves.
set -euo pipefail
VENV=${1:-.venv}
PY=${PY:-python3}
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
PIP="$VENV/bin/python -m pip"
$PIP install -q --upgrade pip >/dev/null 2>&1 || true
if ! "$VENV/bin/python" -c "import torch" >/dev/null 2>&1; then
  if $PIP download -q --no-deps --no-index -d "$(mktemp -d)" torch==2.13.0 >/dev/null 2>&1; then
    $PIP install -q --no-index torch==2.13.0 || $PIP install -q torch==2.13.0
  else
    $PIP install -q torch==2.13.0 || $PIP install -q "torch>=2.3"
  fi
fi
$PIP install -q -e ".[test,plots]"
