# HaptiNet — the two commands are `make demo` and `make test`; both set everything up first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.haptinet-installed

.PHONY: setup demo test lint typecheck unit bench clean

# torch is pinned first and explicitly: a bare `torch` requirement on an empty venv
# would pull a multi-GB CUDA build; 2.13.0 is the CPU wheel on this machine's disk.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install -q --disable-pip-version-check "torch==2.13.0"
	$(BIN)/python -m pip install -q --disable-pip-version-check -e ".[dev,train,viz]"
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/haptinet demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: setup
	$(BIN)/mypy

unit: setup
	$(BIN)/pytest

test: lint typecheck unit

bench: setup
	$(BIN)/haptinet bench speed
	$(BIN)/haptinet bench consistency
	$(BIN)/haptinet bench latency

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
