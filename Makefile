# torcs-lab: set-up, tests, demo. Every target is idempotent and safe to re-run.
#
#   make demo    set-up, then a short real training run on TORCS and its figure
#   make test    set-up, then the whole default test suite (real TORCS included)
#
# Nothing is written to system folders except through apt. The headers, the robot
# build and the overlay folders go to $(TORCS_LAB_CACHE).

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

PYTHON ?= python3
VENV ?= .venv
XDG_CACHE_HOME ?= $(HOME)/.cache
TORCS_LAB_CACHE ?= $(XDG_CACHE_HOME)/torcs-lab
export TORCS_LAB_CACHE

# postgresql: the server binaries the tests start a throw-away PostgreSQL from (on
# 127.0.0.1, in a temporary folder; tests/conftest.py). Nothing here starts a service.
# iproute2: `ss`, with which the cluster tests check that Ray listens on 127.0.0.1 only.
APT_PACKAGES := torcs libplib-dev g++ make xz-utils postgresql iproute2
HEADERS := $(TORCS_LAB_CACHE)/headers/include/.complete
VENV_STAMP := $(VENV)/.installed
BIN := $(VENV)/bin
PYTEST_ARGS ?=

.PHONY: help setup apt headers robot native venv test test-expensive test-cluster demo lint format bench docs clean

help:
	@echo "make demo            set-up, train 'quickstart' on real TORCS, draw its figure and a lap"
	@echo "make test            set-up, then the default test suite (TORCS included)"
	@echo "make test-expensive  the slow tests too (full Pendulum check, longer TORCS runs)"
	@echo "make test-cluster    the Ray executor on a real multi-node Ray cluster on this machine"
	@echo "make setup           apt packages, TORCS headers, robot build, Python venv, native update"
	@echo "make lint            ruff"
	@echo "make bench           the benchmark commands whose numbers are in docs/benchmarks.md"

setup: apt headers venv robot native
	@$(BIN)/torcs-lab doctor

# apt: only when something is missing (dpkg -s is fast; apt-get update is not).
apt:
	@missing=""; for p in $(APT_PACKAGES); do \
	    dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	    echo "apt: installing$$missing"; \
	    SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	    $$SUDO apt-get update -qq; \
	    DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	else echo "apt: $(APT_PACKAGES) present"; fi

headers: $(HEADERS)
$(HEADERS): tools/fetch-torcs-headers.sh
	tools/fetch-torcs-headers.sh $(TORCS_LAB_CACHE)/headers

venv: $(VENV_STAMP)
$(VENV_STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,postgres,ray]'
	@touch $@

robot: $(HEADERS) venv
	$(MAKE) -s -C torcs_lab/torcs/robot INCLUDE=$(TORCS_LAB_CACHE)/headers/include \
	    OUT=$(TORCS_LAB_CACHE)/robot PYTHON=$(abspath $(BIN)/python)
	$(BIN)/python -m torcs_lab.torcs.install overlay

# The native DDPG update (a torch C++ extension) for the venv's torch, into the cache. Not
# fatal: where it does not build, the agent runs its pure-Python fused update (doctor warns).
native: venv
	@$(MAKE) -s -C torcs_lab/agent/native OUT=$(TORCS_LAB_CACHE)/agent \
	    PYTHON=$(abspath $(BIN)/python) || \
	    echo "native: build failed; the agent will use its Python update (torcs-lab doctor)" >&2

test: setup
	$(BIN)/ruff check torcs_lab tests
	$(BIN)/lint-imports --no-cache
	$(BIN)/pytest $(PYTEST_ARGS)

test-expensive: setup
	$(BIN)/pytest -m expensive $(PYTEST_ARGS)

# The Ray executor and Ray Tune on a real multi-node Ray cluster started on this machine
# (loopback only) against a real PostgreSQL server, real TORCS included (tests/cluster).
test-cluster: setup
	$(BIN)/pytest -m cluster tests/cluster $(PYTEST_ARGS)

# The demo ends with a picture: an agent's lap of a held-out track (g-track-2) against
# berniw, as a track map + telemetry figure and an MP4. DEMO_AGENT is a committed, trained
# agent file (results/agents/README.md says which run it is); without it, the quickstart
# run's best checkpoint drives (a 3,000-step agent that does not get far).
DEMO_AGENT ?= results/agents/demo.pt
DEMO_LAP := results/figures/demo-lap

demo: setup
	$(BIN)/torcs-lab run quickstart
	$(BIN)/torcs-lab report --experiment quickstart
	@if [ -f "$(DEMO_AGENT)" ]; then who="--agent $(DEMO_AGENT)"; \
	else who="--experiment quickstart --checkpoint best"; fi; \
	$(BIN)/torcs-lab lap $$who --track g-track-2 --vs berniw \
	    -o $(DEMO_LAP).png --animate $(DEMO_LAP).mp4
	@echo "demo: the lap is drawn in $(DEMO_LAP).png, animated in $(DEMO_LAP).mp4"

lint: venv
	$(BIN)/ruff check torcs_lab tests
	$(BIN)/lint-imports --no-cache
	$(BIN)/ruff format --check torcs_lab tests

format: venv
	$(BIN)/ruff format torcs_lab tests
	$(BIN)/ruff check --fix torcs_lab tests

bench: setup
	$(BIN)/torcs-lab bench env
	$(BIN)/torcs-lab bench update
	$(BIN)/torcs-lab bench train
	$(BIN)/torcs-lab bench inputs

docs: venv
	$(BIN)/python -m torcs_lab.cli.docs > docs/cli.md

clean:
	rm -rf $(VENV) build *.egg-info
