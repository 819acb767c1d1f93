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

test: lint
	$(BIN)/python -m pytest -q

smoke:
	$(BIN)/python -m mjxgp.train exp=smoke

bench:
	$(BIN)/python -m mjxgp.bench
