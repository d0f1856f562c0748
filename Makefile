# `make demo` and `make test` each build .venv on first use and reinstall when pyproject.toml changes.
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch 2.13 is preferred; override TORCH (e.g. TORCH='torch<2.14') for another build.
TORCH ?= torch==2.13.0
BIN := $(VENV)/bin
DEMO_DIR ?= runs/demo

.PHONY: demo test lint bench mutation clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Torch first and on its own, so that pip keeps the build chosen here instead of resolving one for a dependency.
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet "$(TORCH)"
	$(BIN)/python -m pip install --quiet -e .
	touch $@

# The tests cover the optional Ray back-end too.
$(VENV)/.installed-dev: $(VENV)/.installed
	$(BIN)/python -m pip install --quiet -e ".[dev,ray]"
	touch $@

demo: $(VENV)/.installed
	$(BIN)/sb3-wp demo --out $(DEMO_DIR)

test: $(VENV)/.installed-dev
	$(BIN)/ruff check sb3_wp tests benchmarks experiments
	$(BIN)/python -m pytest -q

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check sb3_wp tests benchmarks experiments
	$(BIN)/ruff format --check sb3_wp tests benchmarks experiments

bench: $(VENV)/.installed
	$(BIN)/sb3-wp bench

$(VENV)/.installed-mutation: $(VENV)/.installed-dev
	$(BIN)/python -m pip install --quiet -e ".[dev,mutation]"
	touch $@

# Mutation score of the core with mutmut: a benchmark of the tests (hours on 2 cores), not part of `make test`.
mutation: $(VENV)/.installed-mutation
	nice -n 10 $(BIN)/python -m benchmarks.mutation

clean:
	rm -rf $(VENV) runs .pytest_cache
