# Set-up is two commands: `make demo` and `make test`. Both build .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT ?= docs/demo

.PHONY: venv demo test bench clean

venv: $(STAMP)

# Rebuilt only when the dependencies change; `make venv` is otherwise a no-op.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: venv
	$(BIN)/mirrorfdi reproduce --out $(DEMO_OUT)

test: venv
	$(BIN)/python -m pytest

bench: venv
	$(BIN)/python -m pip install --quiet -e '.[dev,bench]'
	$(BIN)/mirrorfdi bench --out benchmarks/latest.json

clean:
	rm -rf $(VENV) out .pytest_cache
