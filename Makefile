# HaptiNet — the two commands are `make demo` and `make test`; both set everything up first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.haptinet-installed

.PHONY: setup sysdeps demo test lint typecheck unit bench model screenshots clean

# torch is pinned first and explicitly: a bare `torch` requirement on an empty venv
# would pull a multi-GB CUDA build; 2.13.0 is the CPU wheel on this machine's disk.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install -q --disable-pip-version-check "torch==2.13.0"
	$(BIN)/python -m pip install -q --disable-pip-version-check -e ".[dev,train,viz,cluster,physio]"
	touch $(STAMP)

setup: $(STAMP)

# Chromium, redis-server and PostgreSQL for the browser and cluster tests: installed when
# missing (as root or with sudo), or a stop with the one command that installs them. The suite
# never skips what it cannot run.
sysdeps:
	scripts/system-packages

demo: setup
	$(BIN)/haptinet demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: setup
	$(BIN)/mypy

# Two passes (tests/conftest.py says why): two workers for all but the live tests, then the
# live ones alone. Both run, whatever the first gives; either failing fails the target.
unit: setup sysdeps
	$(BIN)/pytest -n 2 --dist loadgroup -m "not live"; first=$$?; \
	$(BIN)/pytest -m live; second=$$?; \
	test $$first -eq 0 && test $$second -eq 0

test: lint typecheck unit

# The README's pictures (docs/*.png), taken by the browser tests during live trials.
screenshots: setup sysdeps
	HAPTINET_DOC_SCREENSHOTS=1 $(BIN)/pytest tests/web -q

bench: setup
	$(BIN)/haptinet bench speed
	$(BIN)/haptinet bench relay
	$(BIN)/haptinet bench loop --baseline 4cf697e --scenarios b,e,f
	$(BIN)/haptinet bench consistency
	$(BIN)/haptinet bench latency
	$(BIN)/haptinet bench latency --predictors cvmp,ilmp --extra none \
	    --population-seed 4242 --trajectory-seed 4242 --out bench/results/unseen
	$(BIN)/haptinet bench conditions
	$(BIN)/haptinet bench intercity
	$(BIN)/haptinet bench clinical --groups 18
	$(BIN)/haptinet bench ablation
	$(BIN)/haptinet bench channel

# The shipped ILMP (predictors/models/ilmp_default.npz), reproduced from seeds: single-user
# and CVMP co-op trials, a first model, co-op trials recorded with that model in the loop (so
# the final model sees the partners it meets in a room), and the final model on both.
DATA := data
model: setup
	$(BIN)/haptinet dataset --out $(DATA)/ilmp-base --trials 150 --coop-trials 90 \
	    --coop-delays-ms 0,10,30,50,100 --seed 11
	$(BIN)/haptinet train --data $(DATA)/ilmp-base --out $(DATA)/ilmp-round1.npz \
	    --hidden 128,128 --epochs 40 --seed 0
	$(BIN)/haptinet dataset --out $(DATA)/ilmp-in-the-loop --trials 0 --coop-trials 60 \
	    --coop-delays-ms 10,30,50,100 --seed 12 --coop-predictor ilmp \
	    --model $(DATA)/ilmp-round1.npz
	$(BIN)/haptinet train --data $(DATA)/ilmp-base $(DATA)/ilmp-in-the-loop \
	    --out predictors/models/ilmp_default.npz --hidden 64,64 --epochs 40 --seed 0

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
