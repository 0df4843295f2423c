# cage_ros: the two commands are `make demo` and `make test`. Each sets everything up first
# (scripts/setup_env.sh: .venv/, pinned packages, msg_defs, cage_ros editable); when all is
# in place that takes about a second.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

ROOT := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
VENV := $(ROOT)/.venv
export CAGE_ROS_VENV := $(VENV)
# Every recipe that starts a ROS process sources this first.
ENV := source $(ROOT)/scripts/env.sh

PYTEST_ARGS ?= -q
FUZZ_ARGS ?= -q
DEMO_ARGS ?=
# A private DDS domain per `make test` (1..100, from the shell's PID), unless
# CAGE_TEST_DOMAIN_ID is given: parallel runs do not hear each other.
TEST_DOMAIN := $${CAGE_TEST_DOMAIN_ID:-$$(( $$$$ % 100 + 1 ))}

.PHONY: help setup test fuzz demo bench clean distclean lock

help:
	@echo "make demo       set up (if needed) and run the demo:   .venv/bin/cage-ros demo"
	@echo "make test       set up (if needed) and run the tests:  pytest test/"
	@echo "make fuzz       the long fuzz run: test/*/test_*fuzz*.py, HYPOTHESIS_PROFILE=long CAGE_ROS_FUZZ_FACTOR=20"
	@echo "make bench      set up (if needed) and print the benchmark tables (bench/run.py)"
	@echo "make setup      only the set-up (.venv/, requirements.lock, msg_defs, cage_ros)"
	@echo "make clean      remove build products, caches and set-up stamps (keeps .venv/)"
	@echo "make distclean  clean, and remove .venv/"
	@echo "make lock       regenerate requirements.lock from requirements.in"
	@echo "Shell environment: source scripts/env.sh"

setup:
	@$(ROOT)/scripts/setup_env.sh

test: setup
	@$(ENV) && export ROS_DOMAIN_ID="$(TEST_DOMAIN)" && cd $(ROOT) \
	  && echo "[test] ROS_DOMAIN_ID=$$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$$ROS_AUTOMATIC_DISCOVERY_RANGE" \
	  && $(VENV)/bin/python -m pytest test/ $(PYTEST_ARGS)

# The fuzz tests (test/*/test_*fuzz*.py) with many more examples than `make test` runs: the
# hypothesis profile "long" (random, failures kept in .hypothesis/) times CAGE_ROS_FUZZ_FACTOR
# (default here 20); both can be overridden from the environment.
fuzz: setup
	@$(ENV) && export ROS_DOMAIN_ID="$(TEST_DOMAIN)" && cd $(ROOT) \
	  && export HYPOTHESIS_PROFILE="$${HYPOTHESIS_PROFILE:-long}" CAGE_ROS_FUZZ_FACTOR="$${CAGE_ROS_FUZZ_FACTOR:-20}" \
	  && echo "[fuzz] HYPOTHESIS_PROFILE=$$HYPOTHESIS_PROFILE CAGE_ROS_FUZZ_FACTOR=$$CAGE_ROS_FUZZ_FACTOR ROS_DOMAIN_ID=$$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$$ROS_AUTOMATIC_DISCOVERY_RANGE" \
	  && $(VENV)/bin/python -m pytest test/*/test_*fuzz*.py $(FUZZ_ARGS)

demo: setup
	@$(ENV) && cd $(ROOT) && $(VENV)/bin/cage-ros demo $(DEMO_ARGS)

bench: setup
	@$(ENV) && cd $(ROOT) && $(VENV)/bin/python bench/run.py $(BENCH_ARGS)

clean:
	rm -rf $(ROOT)/build $(ROOT)/install $(ROOT)/log $(ROOT)/.pytest_cache $(ROOT)/.hypothesis \
	  $(ROOT)/*.egg-info $(VENV)/.cage/build $(VENV)/.cage/stamps $(VENV)/.cage/logs
	find $(ROOT) -path $(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)

lock:
	@$(ROOT)/scripts/lock.sh
