# ett: every target creates its own virtual environment (.venv) on first use.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.ett-installed
RESULTS ?= results

.PHONY: install test test-all demo binary-asteroid drone bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

## test: the fast suite (what CI runs)
test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

## test-all: everything, including the heavy end-to-end runs marked slow
test-all: $(STAMP)
	$(BIN)/python -m pytest

## demo: the main job on a shipped case
demo: $(STAMP)
	PATH="$(abspath $(BIN)):$$PATH" bash scripts/demo.sh $(RESULTS)

## binary-asteroid: the binary-asteroid case end to end (about 3 minutes)
binary-asteroid: $(STAMP)
	PATH="$(abspath $(BIN)):$$PATH" bash scripts/binary_asteroid.sh $(RESULTS)

## drone: the drone-racing case end to end from the committed G&CNET (DRONE_TRAIN=1 retrains it first)
drone: $(STAMP)
	PATH="$(abspath $(BIN)):$$PATH" bash scripts/drone.sh $(RESULTS)

## bench: speed benchmarks (ratios against a baseline in the same process)
bench: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/python bench/expand.py
	$(BIN)/python bench/polynomial.py
	$(BIN)/python bench/evaluate.py
	$(BIN)/python bench/train.py
	$(BIN)/python bench/collocation.py
	$(BIN)/python bench/drone_expand.py
	$(BIN)/python bench/train_hamiltonian.py

clean:
	rm -rf $(VENV) $(RESULTS) .pytest_cache
