# Set-up and everyday targets. Each target installs what is missing first (Debian's OSMesa,
# a virtual environment at .venv with the project and its dependencies), so on a fresh machine
# `make demo` and `make test` are the only commands a user needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo render test test-slow lint docs bench clean-venv sysdeps venv

sysdeps:
	@bash scripts/install_sysdeps.sh

$(STAMP): pyproject.toml
	@bash scripts/install_sysdeps.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

# The main job on its defaults: a Kinect-like room dataset at 640x480 (data/room, 50 s on
# 2 cores), then the whole learning pipeline at a CPU-friendly size (runs/demo/report.md,
# 14 minutes on 2 cores, measured beside another job). Both steps resume where a killed run stopped.
demo: $(STAMP)
	$(BIN)/simloc render --scene room --frames 2000 --resume
	$(BIN)/fusionloc demo --out runs/demo

render: $(STAMP)
	$(BIN)/simloc render --scene room --frames 2000 --resume

# The default suite, in TEST_JOBS parallel pytest-xdist processes (auto: one per core; TEST_JOBS=0
# runs it in this process). pytest's own exit status passes through: failures, and a run that
# collected no test (exit 5), fail the target.
# PYTHONDONTWRITEBYTECODE is cleared for the run: with it set (as on some CI images) every worker and
# every command a test starts compiles the project from source and pytest rewrites every test
# module again (3 s of each worker's 13 s collection); the caches go to the ignored __pycache__/.
TEST_JOBS ?= auto
test: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist loadfile

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check simloc fusionloc scenes tests benchmarks examples

# The documentation site (MkDocs + Material, API reference by mkdocstrings) into site/;
# --strict turns a broken link or a missing page into an error.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict

bench: $(STAMP)
	$(BIN)/python benchmarks/render.py
	$(BIN)/python benchmarks/sensors.py
	$(BIN)/python benchmarks/pointnet.py
	$(BIN)/python benchmarks/train.py

clean-venv:
	rm -rf $(VENV)
