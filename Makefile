PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.installed-docs

.PHONY: venv demo test test-all lint bench docs docs-serve clean

# pip byte-compiles what it installs on one core (19 of its 36 s here); compileall does the
# same on every core. It skips files that do not compile, as pip does (some packages ship
# Python 2 examples; none does today), hence the `|| true`. Same .pyc files (8135 of them).
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install --no-compile -e '.[dev]'
	$(PY) -m compileall -q -j 0 $(VENV)/lib > /dev/null || true
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/jilqr swingup --out demo_out --json demo_out/summary.json

# Two workers (the test machines have 2 cores; the suite is bound by XLA compilation),
# one test file per worker so that module-scoped jitted fixtures compile once, and a fresh
# persistent compilation cache for the run, shared by the workers and the subprocesses
# (JILQR_TEST_CACHE=0 turns it off; tests/conftest.py). tests/conftest.py frees compiled
# programs after each module: a worker that kept them all ran out of memory mappings
# (vm.max_map_count) and XLA's compiler crashed it. If a worker still crashes,
# tests/run_suite.py runs its tests again (two rounds at most); a test that fails its
# assertions is never retried.
JILQR_TEST_CACHE ?= run
export JILQR_TEST_CACHE
# XLA's elemental CPU emitters instead of its MLIR fusion emitters: 60 % of the compile time,
# results equal to round-off (JILQR_TEST_XLA=default compiles as users do; tests/conftest.py).
JILQR_TEST_XLA ?= fast
export JILQR_TEST_XLA
# The m = 1 backward scan unrolled by 1 instead of 8 in the test processes: XLA compiles every
# unrolled copy; the same results (JILQR_TEST_UNROLL=default runs the library's 8; tests/conftest.py).
JILQR_TEST_UNROLL ?= 1
export JILQR_TEST_UNROLL
test: $(STAMP)
	$(PY) tests/run_suite.py -q -m "not slow" -n 2 --dist loadfile

# ruff (style, pyflakes, import order, bugbear, imports at top level outside cli/) and mypy,
# both configured in pyproject.toml; zero findings on jilqr/.
lint: $(STAMP)
	$(PY) -m ruff check jilqr tests benchmarks
	$(PY) -m mypy

test-all: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m pip install -e '.[dev,bench]'
	$(PY) benchmarks/run_all.py

# The documentation site (mkdocs.yml): `make docs` builds site/ with --strict (a warning, a
# broken link or anchor, fails it); `make docs-serve` serves it on http://127.0.0.1:8000.
$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install -e '.[dev,docs]'
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

docs-serve: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs serve --strict

clean:
	rm -rf $(VENV) demo_out site
