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
  probe=$(mktemp -d)
  if $PIP download -q --no-deps --no-index -d "$probe" torch==2.13.0 >/dev/null 2>&1; then
    # the CPU wheel on disk alone (its dependencies are not all on disk), then its dependencies
    # from the index: torch is satisfied by then, so no CUDA build is fetched
    $PIP install -q --no-index --no-deps torch==2.13.0 && $PIP install -q torch==2.13.0
  else
    $PIP install -q torch==2.13.0 || $PIP install -q "torch>=2.3"
  fi
  rm -rf "$probe"
fi
$PIP install -q -e ".[test,plots]"
