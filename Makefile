# ett: every target creates its own virtual environment (.venv) on first use.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.ett-installed
RESULTS ?= results

.PHONY: install test test-all demo binary-asteroid comet drone trust-table bench bench-comet bench-scaling clean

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

## trust-table: the trust estimate against the exact RMS error, 7 cases at orders 3-6 (docs/trust.md; about 12 minutes)
trust-table: $(STAMP)
	$(BIN)/python scripts/trust_table.py

## comet: the comet-67P landing end to end (COMET_TRAIN=0: fly the committed weights)
comet: $(STAMP)
	PATH="$(abspath $(BIN)):$$PATH" bash scripts/comet.sh $(RESULTS)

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

## bench-comet: the comet landing's cold and warm expand against its DA peer (bench/results/comet_expand.md;
## ~30 minutes at order 4; BENCH_COMET_ARGS=--smoke: order 2 in the 262-mascon field, ~1 minute)
bench-comet: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/python bench/comet_expand.py $(BENCH_COMET_ARGS)

## bench-scaling: expand over m, k in {2, 4, 6, 8} against DA (README's scaling table; 30-60 minutes)
bench-scaling: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/python bench/expand_scaling.py --budget 150

clean:
	rm -rf $(VENV) $(RESULTS) .pytest_cache
