# Each target creates .venv and installs the project into it on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-fast bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/ctxreward study midpoint --out results/midpoint --overwrite

test: $(STAMP)
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest -n 2

# The unit-level tests only (no test marked slow: those run whole studies): about half a minute on 2 cores.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n 2 -m "not slow"

bench: $(STAMP)
	$(BIN)/python -m benchmarks.kinematics
	$(BIN)/python -m benchmarks.studies
	$(BIN)/python -m benchmarks.scale

clean:
	rm -rf $(VENV) results
