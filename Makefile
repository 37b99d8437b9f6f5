# Two entry points: `make run` and `make test`. Each bootstraps .venv on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export OPENBLAS_NUM_THREADS := 1

.PHONY: run simulate test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The default scenario as separate processes over CAN (python-can udp_multicast on an
# interface-local IPv6 group, hop limit 0: nothing leaves this host). About a minute.
run: $(STAMP)
	$(BIN)/nvsc run paper-dos --transport can --can-interface udp_multicast

simulate: $(STAMP)
	$(BIN)/nvsc simulate paper-dos

# Tests that run nodes against the wall clock (marker bus) run alone, after the rest, which
# runs on every core (pytest-xdist).
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -m "not bus" -n auto
	$(BIN)/python -m pytest -m bus

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulate.py
	$(BIN)/python benchmarks/bench_bus.py

clean:
	rm -rf $(VENV) build *.egg-info
