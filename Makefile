# The README's two set-up commands are `make install` and `make test`; .ci/run runs exactly these.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# extras of pyproject.toml to install: `make install EXTRAS=test,tools` adds TensorBoard, Jupyter
EXTRAS ?= test

.PHONY: install test lint format smoke bench

install:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install -e '.[$(EXTRAS)]'

lint:
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format:
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

# two pytest workers, each taking whole test files (--dist loadgroup, the groups set in
# tests/conftest.py) so that a file's shared compiled evaluators stay in one process; a second
# core is kept busy while one compiles (clean clones on the 2-core development box: 421 s
# against 602 s, BENCHMARKS.md)
TEST_WORKERS ?= 2

test: lint
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

smoke:
	$(BIN)/python -m mjxgp.train exp=smoke

bench:
	$(BIN)/python -m mjxgp.bench
