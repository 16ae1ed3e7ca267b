# Everything lives in .venv at the repo root; both targets create it when missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
export OPENBLAS_NUM_THREADS := 1

.PHONY: demo test test-quick bench clean install install-dev

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-dev: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed
install-dev: $(VENV)/.installed-dev

demo: $(VENV)/.installed
	$(BIN)/eyetohand paper --out paper-results

# the registry tests start (and stop) their own throwaway PostgreSQL server when the binaries are there
test: $(VENV)/.installed-dev
	bash scripts/ensure-chromium.sh
	bash scripts/ensure-postgres.sh
	$(BIN)/python -m pytest

# the edit-test loop: the suite without the documents' runs, the browser, PostgreSQL and the slow tests
# (the markers in pyproject.toml); CI runs make test
test-quick: $(VENV)/.installed-dev
	$(BIN)/python -m pytest -q -m "not (docs or slow or browser or postgres)"

bench: $(VENV)/.installed-dev
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) paper-results
