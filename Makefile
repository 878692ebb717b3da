# The two commands: `make run` (the demo: sensors, twin, REST API and a recording, 600 s of
# sensor time at 20x; `make run DEMO=` runs until Ctrl-C) and `make test` (ruff, mypy, pytest).
# Both create or reuse .venv from the system's python3.11 (or python3).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
DEMO ?= --duration 600 --speed 20
# pytest's workers (pytest-xdist), each given whole test files (their module fixtures start
# a fleet of processes once). 0 (one process) until test_demo holds under 2: with 2 it failed
# 2 runs of 2 (no STEAM_LEAK journaled) at a load of 3-5; the suite took 22.8 min against 27.3.
# `make pytest WORKERS=2` to try it.
WORKERS ?= 0

.PHONY: run test lint typecheck pytest bench bench-quick clean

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
	$(BIN)/pytest -n $(WORKERS) --dist loadfile

test: lint typecheck pytest

# every benchmark at full size, about an hour on 2 cores (bench/README.md has the figures;
# bench/fault_table.py alone about 35 minutes);
# bench-quick: each one small, for a smoke run of a few minutes
bench: $(STAMP)
	$(BIN)/python bench/simulate.py
	$(BIN)/python bench/bus.py
	$(BIN)/python bench/estimation.py
	$(BIN)/python bench/diagnostics.py
	$(BIN)/python bench/fault_table.py
	$(BIN)/python bench/twin.py
	$(BIN)/python bench/zenoh_declarations.py
	$(BIN)/python bench/zenoh_put.py
	$(BIN)/python bench/api.py
	$(BIN)/python bench/chaos.py
	$(BIN)/python bench/store.py
	$(BIN)/python bench/replay.py

bench-quick: $(STAMP)
	$(BIN)/python bench/simulate.py --quick
	$(BIN)/python bench/bus.py --boilers 100 --steps 30 --paced-s 5 --repeat 1
	$(BIN)/python bench/estimation.py --quick
	$(BIN)/python bench/diagnostics.py --duration 300 --nominal-hours 0.05 --boilers 2
	$(BIN)/python bench/fault_table.py --quick
	$(BIN)/python bench/twin.py --quick
	$(BIN)/python bench/api.py --rounds 1 --seconds 2
	$(BIN)/python bench/chaos.py --quick
	$(BIN)/python bench/store.py --quick
	$(BIN)/python bench/replay.py --quick

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
