# The README's commands. Every target sets up what it needs on a fresh machine.
SHELL := /bin/bash
.DEFAULT_GOAL := help

# uv drives everything; it is installed from PyPI when missing.
UV := $(shell command -v uv 2>/dev/null || echo $(HOME)/.local/bin/uv)
# LeRobot 0.6 needs Python 3.12: use the machine's (pyenv or PATH), never a download.
PYTHON312 := $(shell (python3.12 -c 'import sys; print(sys.executable)' 2>/dev/null) || ls -d $(HOME)/.pyenv/versions/3.12*/bin/python3.12 2>/dev/null | tail -1)
export UV_PYTHON := $(PYTHON312)
export UV_PYTHON_DOWNLOADS := never
export MPLBACKEND := Agg
export MUJOCO_GL ?= egl
export PREFECT_SERVER_ANALYTICS_ENABLED := false
# No client telemetry either (Prefect's SDK analytics, MLflow's usage telemetry): flows.NO_TELEMETRY.
export DO_NOT_TRACK := true
export MLFLOW_DISABLE_TELEMETRY := true
export HF_HUB_OFFLINE := 1
# Compile the venv's bytecode at set-up: uncached imports were 65 % of `csdw calibrate` (issue 16).
export UV_COMPILE_BYTECODE := 1

VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.synced
PROFILE ?= quick
TEAM_STATE ?= .state/team

.PHONY: help setup test test-fast lint format bench run serve down team-up team-down reproduce-table1 ablations schemas clean

help:  ## list the targets
	@grep -E '^[a-z0-9-]+:.*##' $(MAKEFILE_LIST) | sed 's/:.*## /\t/' | column -t -s $$'\t'

$(UV):
	python3 -m pip install --quiet --user uv || python3 -m pip install --quiet uv

$(STAMP): pyproject.toml uv.lock | $(UV)
	@test -n "$(PYTHON312)" || { echo "Python 3.12 not found (needed by lerobot 0.6)"; exit 1; }
	$(UV) sync --frozen --extra team --compile-bytecode
	@touch $(STAMP)

setup: $(STAMP)  ## create .venv/ from uv.lock (idempotent)

test: $(STAMP)  ## run the whole test suite
	$(BIN)/pytest

test-fast: $(STAMP)  ## run the tests not marked slow
	$(BIN)/pytest -m "not slow"

lint: $(STAMP)  ## ruff lint + format check + architecture contracts (import-linter)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports --no-cache

format: $(STAMP)  ## apply ruff's formatting and fixes
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)  ## run the benchmarks (figures go to BENCHMARKS.md by hand)
	$(BIN)/python -m benchmarks

run: $(STAMP)  ## the main job: the whole pipeline on a small simulated profile, embedded backends
	$(BIN)/python -m flows.run --profile small --report-dir reports/latest

serve: $(STAMP)  ## start Prefect + MLflow servers on 127.0.0.1 and serve csdw/full-pipeline
	$(BIN)/python -m flows.services up --state .state/serve

down:  ## stop what `make serve` started, and the local Prefect API of `flows.run --api local`
	$(BIN)/python -m flows.services down --state .state/serve
	$(BIN)/python -m flows.services api-down

team-up: $(STAMP)  ## the team stack without Docker: Postgres, SeaweedFS S3, MLflow, Prefect server + worker (TEAM_STATE=.state/team)
	$(BIN)/python -m flows.team up --state $(TEAM_STATE)

team-down:  ## stop what `make team-up` started and check that nothing still listens
	$(BIN)/python -m flows.team down --state $(TEAM_STATE)

reproduce-table1: $(STAMP)  ## Table 1 in simulation: PROFILE=quick (default: 3 seeds x 50 paired trials, target < 60 min on 2 cores) or full
	$(BIN)/python -m flows.run --profile $(PROFILE) --report-dir reports/table1-$(PROFILE)
	cp reports/table1-$(PROFILE)/table.md reports/table1.md
	cp reports/table1-$(PROFILE)/table.csv reports/table1.csv

ablations: $(STAMP)  ## the controlled sweeps (mechanism, weighting): PROFILE=tiny|quick|full, report in reports/ablations (timings: BENCHMARKS.md)
	$(BIN)/python -m flows.ablations --profile $(PROFILE)

schemas: $(STAMP)  ## regenerate schemas/*.json from the pydantic models
	$(BIN)/python -m csdw_core.schemas_export schemas

clean:  ## remove caches and local results (keeps .venv)
	rm -rf .pytest_cache .ruff_cache .hypothesis reports/latest
