# formationkit: the two commands (see README.md).
#   make reproduce   set up .venv, regenerate every built-in thesis experiment under results/
#   make test        set up .venv, run the whole test suite (slow tests included)
#   make quick       the fast loop: tests not marked slow, stop at the first failure
#   make docs        build the documentation site (docs/ and the API reference) into site/
#   make bench       install the bench extra (numba), run benchmarks/engine_benchmark.py
#   make browser     install Debian's chromium and chromium-driver (the browser tests use them)
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
RESULTS ?= results

.PHONY: all reproduce test quick docs bench browser lint format clean

all: test

# The venv keeps pip (tests/test_plugin_package.py installs a package with it); uv installs
# the project and its extras, the same versions as pip resolves, bytecode compiled (the
# environment may forbid writing it at import): the whole venv in ~52 s here, ~80 s with pip.
$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip uv

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/uv pip install --quiet --compile-bytecode --python $(BIN)/python -e ".[test,dev,docs,quad]"
	touch $(STAMP)

reproduce: $(STAMP)
	$(BIN)/formationkit reproduce --out $(RESULTS)

# Two test workers on two cores: one OpenBLAS thread each (its spinning threads otherwise
# contend with the other worker's: the 1000-agent rigidity test took 26 s beside it, 12 s now;
# its SVD alone takes 6 s on two threads, 8.5 s on one).
test: $(STAMP) browser
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -n 2 --dist worksteal -q --durations=40

# tests/test_browser.py opens results pages in headless chromium: Debian's browser and driver
# (a browser downloaded by a test tool cannot be used here).
browser:
	@if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then \
	  echo "installing Debian's chromium and chromium-driver for the browser tests"; \
	  export DEBIAN_FRONTEND=noninteractive; \
	  $(SUDO) apt-get install -y -q chromium chromium-driver \
	    || { $(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q chromium chromium-driver; }; \
	fi

quick: $(STAMP)
	$(BIN)/python -m pytest -q -x -m "not slow"

docs: $(STAMP)
	$(BIN)/mkdocs build --strict --site-dir site

bench: $(STAMP)
	$(BIN)/uv pip install --quiet --compile-bytecode --python $(BIN)/python -e ".[bench]"
	$(BIN)/python benchmarks/engine_benchmark.py

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks docs/_ext
	$(BIN)/ruff format --check src tests benchmarks docs/_ext

format: $(STAMP)
	$(BIN)/ruff format src tests benchmarks docs/_ext
	$(BIN)/ruff check --fix src tests benchmarks docs/_ext

clean:
	rm -rf $(VENV) $(RESULTS) site .pytest_cache .hypothesis
