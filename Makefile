# The two entry points of a fresh machine: `make demo` (the main job, offline) and `make test`.
# Both install what is missing first (scripts/bootstrap.sh).
SHELL := /bin/bash
VENV := .venv
DEMO_OUT ?= demo-output

.PHONY: setup demo test test-fast

setup:
	@bash scripts/bootstrap.sh

demo: setup
	@$(VENV)/bin/python scripts/demo.py --out $(DEMO_OUT)

test: setup
	@$(VENV)/bin/python -m pytest -q

test-fast: setup
	@$(VENV)/bin/python -m pytest -q -m "not slow"
