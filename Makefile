# Set-up and everyday targets. Each target installs what is missing first (Debian's OSMesa,
# a virtual environment at .venv with the project and its dependencies), so on a fresh machine
# `make demo` and `make test` are the only commands a user needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow lint bench clean-venv sysdeps venv

sysdeps:
	@bash scripts/install_sysdeps.sh

$(STAMP): pyproject.toml
	@bash scripts/install_sysdeps.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/simloc render --scene room --frames 2000

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check simloc fusionloc scenes tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/render.py

clean-venv:
	rm -rf $(VENV)
