PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.installed-docs

.PHONY: venv demo test test-all lint bench bench-quick docs docs-serve clean

# The venv is filled by uv (installed first, with the interpreter's own pip), pip included for
# the venv's users: `make venv` 5.3 s against pip's 36.1 s, the same versions. If that path
# fails (no uv wheel, no pip beside $(PYTHON)), the venv is made again with pip. Nothing is
# byte-compiled here: compiling all 8135 files took 17.7 s on 2 cores, and `make test` writes
# the .pyc files of the modules it imports (about 1050) on first import instead
# (PYTHONDONTWRITEBYTECODE is cleared there).
UV := $(VENV)/bin/uv
UV_INSTALL := $(UV) pip install --python $(PY)
# uv where the venv has it, else the venv's pip. Expanded when a recipe runs, after $(STAMP);
# $(STAMP)'s own recipe names uv directly, because uv does not exist yet when it expands.
INSTALL = $(if $(wildcard $(UV)),$(UV_INSTALL),$(PY) -m pip install)
$(STAMP): pyproject.toml
	if $(PYTHON) -m venv --without-pip $(VENV) && $(PYTHON) -m pip --python $(PY) install -q uv \
	    && $(UV_INSTALL) pip -e '.[dev]'; then :; else \
	  echo "make venv: uv failed; installing with pip instead"; rm -rf $(VENV); \
	  $(PYTHON) -m venv $(VENV) && $(PY) -m pip install -e '.[dev]'; fi
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/jilqr swingup --out demo_out --json demo_out/summary.json

# Two workers (the test machines have 2 cores; the suite is bound by XLA compilation),
# one test file per worker so that module-scoped jitted fixtures compile once, and a fresh
# persistent compilation cache for the run, shared by the workers and the subprocesses
# (JILQR_TEST_CACHE=0 turns it off; tests/conftest.py). tests/conftest.py frees compiled
# programs after each module: a worker that kept them all ran out of memory mappings
# (vm.max_map_count) and XLA's compiler crashed it. A crashed worker fails the run (pytest-xdist
# reports it): five full runs with a counting net crashed none, so nothing retries.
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
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -q -m "not slow" -n 2 --dist loadfile

# ruff (style, pyflakes, import order, bugbear, imports at top level outside cli/) and mypy,
# both configured in pyproject.toml; zero findings on jilqr/.
lint: $(STAMP)
	$(PY) -m ruff check jilqr tests benchmarks
	$(PY) -m mypy

test-all: $(STAMP)
	$(PY) -m pytest -q

# The benchmark report, benchmarks/RESULTS.md, is written from the JSONs in benchmarks/results/
# (benchmarks/report.py); each table names the commit, date, machine, versions and load of its
# measurement. `make bench` measures every section again (hours on 2 cores; the `bench` extra
# adds Crocoddyl for its comparisons), `make bench-quick` the headline only (about a minute),
# and both rewrite the report.
bench: $(STAMP)
	$(INSTALL) -e '.[dev,bench]'
	$(PY) benchmarks/run_all.py

bench-quick: $(STAMP)
	$(PY) benchmarks/headline.py
	$(PY) benchmarks/report.py

# The documentation site (mkdocs.yml): `make docs` builds site/ with --strict (a warning, a
# broken link or anchor, fails it); `make docs-serve` serves it on http://127.0.0.1:8000.
$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(INSTALL) -e '.[dev,docs]'
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

docs-serve: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs serve --strict

clean:
	rm -rf $(VENV) demo_out site
