# The two commands: `make run` (the demo: sensors, twin, REST API and a recording, 600 s of
# sensor time at 20x; `make run DEMO=` runs until Ctrl-C) and `make test` (ruff, mypy, pytest).
# Both create or reuse .venv from the system's python3.11 (or python3).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
DEMO ?= --duration 600 --speed 20

.PHONY: run test lint typecheck pytest bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/boiler-twin demo $(DEMO) $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/pytest

test: lint typecheck pytest

bench: $(STAMP)
	$(BIN)/python bench/simulate.py

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
