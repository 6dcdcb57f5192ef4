# Set-up is two commands: `make demo` and `make test`. Both build .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT ?= docs/demo
# The suite runs in this many processes: most tests are one sequential scan or one
# compilation, which keep a core busy each. TEST_WORKERS=0 runs it in this process.
TEST_WORKERS ?= 2

.PHONY: venv demo test bench clean

# The package's own bytecode, which an editable install does not write: where the
# environment sets PYTHONDONTWRITEBYTECODE (as many container images do, and this project's
# machines), every command would otherwise compile the source again (0.3 s of each).
# Incremental: only what changed is compiled again.
venv: $(STAMP)
	@$(BIN)/python -m compileall -q src

# Rebuilt only when the dependencies change; `make venv` is otherwise a no-op.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,ray]'
	touch $(STAMP)

demo: venv
	$(BIN)/mirrorfdi reproduce --out $(DEMO_OUT)
	$(BIN)/mirrorfdi reproduce threetank --out $(DEMO_OUT)/threetank

test: venv
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist worksteal

bench: venv
	$(BIN)/python -m pip install --quiet -e '.[dev,ray,bench]'
	$(BIN)/mirrorfdi bench --out benchmarks/latest.json

clean:
	rm -rf $(VENV) out .pytest_cache
