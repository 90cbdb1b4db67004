# One-command set-up: every target creates .venv and installs the project first.
# The interpreter .venv is made with: the distribution's /usr/bin/python3 when it is 3.11 or newer and can
# make a venv, else the first python3 on PATH. Debian's is one static executable built with profile-guided
# and link-time optimisation; pyenv's default build is neither (libpython shared, -O3 alone), and runs the
# lockstep loop measurably slower: python -m tools.bench.interpreter_ab --python /usr/bin/python3 (docs/benchmarks.md).
PY ?= $(shell /usr/bin/python3 -c 'import sys, ensurepip, venv; sys.exit(sys.version_info < (3, 11))' \
	2>/dev/null && echo /usr/bin/python3 || echo python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint typecheck bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/ground-station run config/experiments/paper_case1_severe.yaml --out runs/demo-paper_case1_severe --overwrite

test: $(STAMP)
	$(BIN)/ruff check ground_station drivers sim_backends tools tests
	$(BIN)/mypy
	$(BIN)/pytest -q

lint: $(STAMP)
	$(BIN)/ruff check ground_station drivers sim_backends tools tests

typecheck: $(STAMP)
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python -m tools.bench

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache
