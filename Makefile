# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
# The torch build that installs from this machine's disk (CPU use; timm needs torchvision
# beside it). Users on other machines may override: make setup TORCH_PIN="torch torchvision".
TORCH_PIN ?= torch==2.14.1 torchvision==0.29.1
STAMP := $(VENV)/.installed

.PHONY: setup test test-fast demo bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH_PIN)
	$(BIN)/python -m pip install --quiet -e '.[dev,ros,export,tensorboard,viz]'
	touch $(STAMP)

# One pytest-xdist worker per core; a test file stays on one worker (its module fixtures are
# built once). pytest-randomly shuffles the files and the tests in each by TEST_SEED (the
# same order on every run; TEST_SEED=N tries another); PYTEST_ARGS adds options, e.g.
# PYTEST_ARGS="-p no:randomly" for the files' own order, PYTEST_ARGS="-n 0" for one process.
TEST_SEED ?= 1
PYTEST_PLAN := -n auto --dist loadfile -p randomly --randomly-seed=$(TEST_SEED)
# The tests run with byte-code caching on even where the environment turns it off
# (PYTHONDONTWRITEBYTECODE=1 on this project's machines): without it pytest rewrites every
# test module's asserts in each worker, and each command and worker process the tests start
# compiles the package from source again. The caches go to the git-ignored __pycache__/.
PYTEST := env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest

test: setup
	$(PYTEST) -q $(PYTEST_PLAN) $(PYTEST_ARGS)

# The fast lane while developing: every test but those marked slow (about a minute).
test-fast: setup
	$(PYTEST) -m "not slow" -q $(PYTEST_PLAN) $(PYTEST_ARGS)

demo: setup
	$(BIN)/fewshot demo --out runs/demo

bench: setup
	$(BIN)/python -m pip install --quiet -e '.[bench]' || echo "open3d not installable here: benchmarks that need it skip"
	@set -e; for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b; done

lint: setup
	$(BIN)/ruff check fewshot_seg label_tools tests benchmarks
	$(BIN)/ruff format --check fewshot_seg label_tools tests benchmarks
	$(BIN)/mypy

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
