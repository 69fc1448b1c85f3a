# fipyseg: set-up, run and test in two commands (GNU make).
#
#   make run     # sets up .venv if needed, installs, runs the default scene
#   make test    # the test suite
#
# Everything is installed into $(VENV) from PyPI; an existing venv is reused.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

# Every recipe sees the venv first: FiPy's Gmsh2D calls the `gmsh` executable.
export PATH := $(abspath $(BIN)):$(PATH)
export OMP_NUM_THREADS := 1
export MPLBACKEND := Agg

SCENE ?= short-funnel-r4.3-w0.20
RESOLUTION ?= default
# Computed once per make invocation, so an earlier run is never overwritten.
TIMESTAMP := $(shell date +%Y%m%d-%H%M%S)
OUT ?= results/$(patsubst %.toml,%,$(notdir $(SCENE)))-$(TIMESTAMP)
PYTEST_ARGS ?=

STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.installed-docs
PIP := $(BIN)/python -m pip --disable-pip-version-check
LINT_PATHS := $(wildcard fipyseg tests examples bench)

MPI_APT_PACKAGES := libopenmpi-dev libopenblas-dev openmpi-bin

APT_INSTALL := DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends

.PHONY: help run test test-fast lint bench docs stress-docs petsc clean distclean
.DEFAULT_GOAL := help

help:
	@echo "make run        set up $(VENV) if needed, install, run a scene"
	@echo "                (SCENE=$(SCENE) RESOLUTION=$(RESOLUTION) OUT=results/<scene>-<time>)"
	@echo "make test       run the test suite (PYTEST_ARGS=tests/physics runs a part)"
	@echo "make test-fast  the tests not marked slow"
	@echo "make lint       ruff check fipyseg tests examples bench"
	@echo "make bench      run bench/run_all.py"
	@echo "make docs       build the HTML documentation into docs/_build/html"
	@echo "make stress-docs run 'fipyseg stress' (coarse) and copy its table into docs/generated/"
	@echo "make petsc      optional parallel engine: MPI from apt, petsc4py from PyPI (~10 min)"
	@echo "make clean      remove build artefacts (keeps results/ and $(VENV))"
	@echo "make distclean  clean, and remove $(VENV) too"

# The venv and the editable install; redone only when the packaging changes.
$(STAMP): setup.cfg pyproject.toml
	@if [ ! -x $(BIN)/python ]; then \
	  $(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
	    { echo "fipyseg needs Python >= 3.11; $(PYTHON) is $$($(PYTHON) --version 2>&1)." \
	           "Run e.g. 'make PYTHON=python3.11 ...'." >&2; exit 1; }; \
	  echo "Creating $(VENV) with $$($(PYTHON) --version 2>&1)"; \
	  $(PYTHON) -m venv $(VENV); \
	fi
	@echo "Installing fipyseg and its dependencies into $(VENV) (a few minutes the first time)"
	@$(PIP) install -qq --upgrade pip
	@$(PIP) install -qq -e '.[dev]'
	@touch $@

run: $(STAMP)
	$(BIN)/fipyseg run $(SCENE) --out $(OUT) --resolution $(RESOLUTION)

test: $(STAMP)
	$(BIN)/python -m pytest -q --durations=25 $(PYTEST_ARGS)

# on every core (pytest-xdist): each worker is a process of its own
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q --durations=25 -m "not slow" -n auto $(PYTEST_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check $(LINT_PATHS)

bench: $(STAMP)
	@if [ -f bench/run_all.py ]; then \
	  $(BIN)/python bench/run_all.py; \
	else \
	  echo "bench/run_all.py does not exist yet: nothing to run." >&2; \
	fi

$(DOCS_STAMP): $(STAMP)
	@echo "Installing the documentation tools into $(VENV)"
	@$(PIP) install -qq -e '.[docs]'
	@touch $@

docs: $(DOCS_STAMP)
	$(BIN)/python -m fipyseg.cli_reference docs/generated/cli_reference.inc
	$(BIN)/python -m fipyseg.scene_reference docs/generated/scene_reference
	$(BIN)/sphinx-build -q -b html docs docs/_build/html
	@echo "Documentation is in docs/_build/html/index.html"

# The stress table of docs/verification.rst is written by `fipyseg stress`, never typed in: the table is
# copied whatever the outcome (it says which cases did not meet their expectation), then the
# command's exit status is passed on.
STRESS_OUT ?= build/stress
stress-docs: $(STAMP)
	@mkdir -p docs/generated
	@status=0; $(BIN)/fipyseg stress --out $(STRESS_OUT) --resolution coarse --no-progress --overwrite || status=$$?; \
	  cp $(STRESS_OUT)/stress_table.rst docs/generated/stress_table.inc && \
	  echo "docs/generated/stress_table.inc written from $(STRESS_OUT)/stress.md"; exit $$status

# Optional: PETSc/MPI engine. Neither `run` nor `test` depend on it.
petsc: $(STAMP)
	@if ! command -v mpicc >/dev/null 2>&1; then \
	  pkgs="$(MPI_APT_PACKAGES)"; \
	  command -v cc >/dev/null 2>&1 || pkgs="$$pkgs build-essential"; \
	  if ! command -v apt-get >/dev/null 2>&1; then \
	    echo "mpicc not found and there is no apt-get: install an MPI and a BLAS development" >&2; \
	    echo "package yourself (e.g. 'brew install open-mpi openblas' or" >&2; \
	    echo "'dnf install openmpi-devel openblas-devel'), then run 'make petsc' again." >&2; \
	    exit 1; \
	  fi; \
	  if [ "$$(id -u)" -ne 0 ]; then \
	    echo "mpicc not found. As root, run:" >&2; \
	    echo "  apt-get update && $(APT_INSTALL) $$pkgs" >&2; \
	    echo "then run 'make petsc' again." >&2; \
	    exit 1; \
	  fi; \
	  echo "Installing $$pkgs with apt-get"; \
	  apt-get update -qq && $(APT_INSTALL) -qq $$pkgs; \
	fi
	@echo "Building petsc, petsc4py and mpi4py from PyPI: this takes about 10 minutes on 2 cores."
	@# PETSc's configure takes the MPI's Fortran wrapper, which fails without gfortran: build without Fortran then
	@fc=""; command -v gfortran >/dev/null 2>&1 || fc="--with-fc=0"; \
	  PETSC_CONFIGURE_OPTIONS="$$PETSC_CONFIGURE_OPTIONS $$fc" $(PIP) install -q -e '.[petsc,dev]'
	@$(BIN)/python -c "from petsc4py import PETSc; import mpi4py; \
	  print('PETSc %d.%d.%d' % PETSc.Sys.getVersion(), 'and mpi4py', mpi4py.__version__, 'are installed')"

clean:
	rm -rf build dist *.egg-info docs/_build .pytest_cache .ruff_cache .coverage
	find . -path ./$(VENV) -prune -o -path ./.git -prune -o -type d -name __pycache__ -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
