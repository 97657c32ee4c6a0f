# The two entry points of a fresh machine: `make demo` (the main job, offline) and `make test`.
# Both install what is missing first (scripts/setup/bootstrap.sh).
SHELL := /bin/bash
VENV := .venv
DEMO_OUT ?= demo-output

.PHONY: setup demo test test-fast

setup:
	@bash scripts/setup/bootstrap.sh

demo: setup
	@$(VENV)/bin/python scripts/demo.py --out $(DEMO_OUT)

# The layer contracts (pyproject.toml, [tool.importlinter]) are checked before the tests.
test: setup
	@$(VENV)/bin/lint-imports --no-cache --no-logo
	@$(VENV)/bin/python -m pytest -q

test-fast: setup
	@$(VENV)/bin/lint-imports --no-cache --no-logo
	@$(VENV)/bin/python -m pytest -q -m "not slow"
