# Two entry points: `make demo` runs the main job on the built-in demo, `make test` runs the tests.
# Both create or reuse .venv and install what they need (the CPU torch wheel first, where it is on disk).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench setup clean

$(STAMP): pyproject.toml scripts/setup-env.sh
	PY=$(PY) bash scripts/setup-env.sh $(VENV)
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	bash scripts/demo.sh

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) demo
