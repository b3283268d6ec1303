# FZ Fit: `make demo` runs the main job on the embedded default data, `make test` runs the tests.
# Both create the virtual environment (.venv, pinned dependencies) and warm Anny's cache first.
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
FZ := $(VENV)/bin/fz
export FZ_CACHE_DIR ?= $(HOME)/.cache/fz_fit

.PHONY: setup demo test test-fast lint bench assets extension dist clean

setup: $(VENV)/.fz-ready

$(VENV)/.fz-ready: requirements.txt requirements-dev.txt requirements-detector.txt pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (set PYTHON=...)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt -r requirements-dev.txt
	$(PY) -m pip install -q --no-deps -r requirements-detector.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	$(FZ) warm
	touch $@

demo: setup
	$(FZ) demo --out out/demo

# The whole suite (what CI runs): lint and type check first, then every test, spread over
# TEST_WORKERS processes (pytest-xdist), one test file per process at a time so that a file's
# fixtures are built once. Two workers halve the wall time on a 2-core machine; TEST_WORKERS=0
# runs it in this process.
TEST_WORKERS ?= 2
test: setup lint
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# The edit-test loop: no slow tests, no Blender (about a minute on a quiet 2-core machine).
test-fast: setup
	$(PY) -m pytest -q -m "not slow and not blender"

# ruff (lint + import order) on the tree, mypy on the engine; settings in pyproject.toml.
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

bench: setup
	$(PY) benchmarks/bench_body_models.py
	$(FZ) bench --out out/bench

assets: setup
	$(PY) -m core.body.build_assets

extension: setup
	$(PY) tools/build_extension.py --output-dir dist

# Per-platform zips carrying the engine's wheels (requirements-extension.txt), cached in build/wheels.
dist: setup
	$(PY) tools/build_dist.py --output-dir dist

clean:
	rm -rf $(VENV) out build dist .pytest_cache
