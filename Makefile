# formationkit: the two commands (see README.md).
#   make reproduce   set up .venv, regenerate every built-in thesis experiment under results/
#   make test        set up .venv, run the whole test suite (slow tests included)
#   make quick       the fast loop: tests not marked slow, stop at the first failure
#   make bench       install the bench extra (numba), run benchmarks/engine_benchmark.py
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RESULTS ?= results

.PHONY: all reproduce test quick bench lint format clean

all: test

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[test,dev]"
	touch $(STAMP)

reproduce: $(STAMP)
	$(BIN)/formationkit reproduce --out $(RESULTS)

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q

quick: $(STAMP)
	$(BIN)/python -m pytest -q -x -m "not slow"

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[bench]"
	$(BIN)/python benchmarks/engine_benchmark.py

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

format: $(STAMP)
	$(BIN)/ruff format src tests benchmarks
	$(BIN)/ruff check --fix src tests benchmarks

clean:
	rm -rf $(VENV) $(RESULTS) .pytest_cache .hypothesis
