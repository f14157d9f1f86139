"""Test-session set-up: float64, a persistent compilation cache shared by every process of
the run, XLA's faster-compiling CPU emitters, hypothesis profiles, and an optional per-test
compile counter.

- **Compilation cache: on for `make test`.** The suite is bound by XLA compilation, and a
  persistent compilation cache (``JAX_COMPILATION_CACHE_DIR``) shared by the xdist
  workers, the notebook kernels and the subprocess tests saves the programs that another
  process already compiled. ``JILQR_TEST_CACHE=run`` (the Makefile's default) uses a fresh
  temporary cache for one run (set here, in the controlling process, before the workers
  start, so that workers and subprocesses inherit it; removed at exit);
  ``JILQR_TEST_CACHE=keep`` keeps one in ``~/.cache/jilqr/jax-tests`` across runs (faster
  locally); ``0`` (the default of a plain ``pytest``) uses none. A cached executable is the
  same program, so no number depends on the choice.
- **XLA's CPU emitters: the older ones for `make test`.** ``JILQR_TEST_XLA=fast`` (the
  Makefile's default) compiles with ``--xla_cpu_use_fusion_emitters=false``: XLA's
  elemental LLVM emitters instead of its MLIR fusion emitters. The same programs compile in
  60 % of the time (the suite's compile seconds 1231 to 736, back to back) and agree with
  the default build to round-off (docs/design.md, "The test suite"). ``JILQR_TEST_XLA=default`` (the default
  of a plain ``pytest``) compiles as users do. An XLA that does not know the flag (it
  aborts on unknown flags) is asked first, in a child process, and then keeps its default.
- **The backward scan unrolled by 1: `make test`.** ``JILQR_TEST_UNROLL=1`` (the
  Makefile's default) runs the m = 1 backward scan unrolled by 1 in the test processes
  instead of the library's 8 (`jilqr._riccati.scan_unroll`), in float64, in the solver's
  and the adjoint's sweeps: XLA compiles every unrolled copy, and the suite compiles in
  0.79 of the time (docs/design.md, "The test suite"). The float64 results are the default program's bit for bit:
  tests/test_solver.py::test_the_default_unroll_gives_the_suites_results compares the two,
  and float32 keeps the library's factor. The other processes of the run that compile
  solves ask for it too (`scan_unroll.PRELUDE`): the notebook kernel with the notebooks and
  the README's example, test_sweep's sharded run and test_faults' killed sweep; the small
  subprocess tests (test_api, test_float32, test_sweep_multiprocess) run the library's.
  ``JILQR_TEST_UNROLL=default`` (the default of a plain ``pytest``) runs the library as
  users do.
- **Compiled programs are freed after a module once a worker holds 16384 memory
  mappings** (`_release_compiled_programs`); below that, the next module reuses them. The
  worker crashes of earlier runs (``Segmentation fault`` or ``Aborted`` inside XLA's
  compiler, or inside the cache's (de)serialization, at different tests each run) were the
  per-process limit on memory mappings: see the fixture. A crash now fails the run.
- **Hypothesis.** The ``ci`` profile (the default) is derandomized, so a failure in CI
  reproduces locally with the same examples, and prints the reproduction blob.
  ``HYPOTHESIS_PROFILE=dev`` draws fresh examples each run.
- **Compile counts.** ``JILQR_COUNT_COMPILES=path.json`` writes, per test, the number of XLA
  compilations and their seconds (one file per xdist worker, ``path.<worker>.json``);
  ``python tests/compile_table.py path`` prints the table.
"""

import atexit
import gc
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

_CACHE_MODE = os.environ.get("JILQR_TEST_CACHE", "0")
if _CACHE_MODE in ("run", "keep"):
    if _CACHE_MODE == "keep":
        os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                              str(pathlib.Path.home() / ".cache" / "jilqr" / "jax-tests"))
    elif "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the controller (or a plain run)
        _run_cache = tempfile.mkdtemp(prefix="jilqr-jax-tests-")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = _run_cache
        atexit.register(shutil.rmtree, _run_cache, ignore_errors=True)
    # cache every program, however small or quick to compile: the suite compiles hundreds
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
os.environ.setdefault("MPLBACKEND", "Agg")

# XLA's CPU code generator (see the module docstring). Decided once, in the controlling
# process; the workers and subprocesses inherit XLA_FLAGS and the marker, and do not probe.
_FAST_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"
if os.environ.get("JILQR_TEST_XLA", "default") == "fast" and "JILQR_TEST_XLA_DECIDED" not in os.environ:
    _flags = os.environ.get("XLA_FLAGS", "")
    # an XLA that does not know the flag aborts the process on it: ask a child first
    _probe = subprocess.run([sys.executable, "-c", "import jax.numpy as jnp; jnp.zeros(1).block_until_ready()"],
                            env={**os.environ, "XLA_FLAGS": f"{_flags} {_FAST_XLA_FLAG}".strip()},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    if _probe.returncode == 0:
        _flags = f"{_flags} {_FAST_XLA_FLAG}".strip()
        os.environ["XLA_FLAGS"] = _flags
    os.environ["JILQR_TEST_XLA_DECIDED"] = "1"

import jax  # noqa: E402  (after the cache variables above)
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

jax.config.update("jax_enable_x64", True)

# The backward scan's unroll factor (see the module docstring and tests/scan_unroll.py):
# this process and the xdist workers that load this file.
import scan_unroll  # noqa: E402

if scan_unroll.requested():
    scan_unroll.use_suite_factor()

settings.register_profile("ci", derandomize=True, print_blob=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_report_header(config):
    return (f"XLA_FLAGS: {os.environ.get('XLA_FLAGS', '') or '(none)'} (JILQR_TEST_XLA={os.environ.get('JILQR_TEST_XLA', 'default')}); "
            f"backward scan unroll: JILQR_TEST_UNROLL={os.environ.get('JILQR_TEST_UNROLL', 'default')}")


@pytest.fixture
def unroll_switch(monkeypatch):
    """Within the test, the backward scan unrolls as the library does (8 for m = 1), whatever
    JILQR_TEST_UNROLL says; yields a function that switches to the suite's factor (1 in
    float64). jit caches do not see the factor (it is read while tracing), so the compiled
    programs are cleared at each switch and on exit."""
    def use(sweep):
        jax.clear_caches()
        scan_unroll.set_sweep(sweep, monkeypatch.setattr)

    use(scan_unroll.LIBRARY_BACKWARD_SWEEP)
    yield lambda: use(scan_unroll.float64_sweeps_unrolled_by_1)
    jax.clear_caches()


# ----------------------------------------------------------------------------- memory maps


# A process may hold at most vm.max_map_count (65530) memory mappings; the fullest module
# (tests/test_manifolds.py) adds about 25 300. Below this count the caches are kept.
_MAPPINGS_KEPT = 16384


def _mappings() -> int:
    """The number of this process's memory mappings, or a large number where /proc has none."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return sys.maxsize


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Free every compiled program after a test module (`jax.clear_caches`) once the process
    holds more than `_MAPPINGS_KEPT` memory mappings.

    Each XLA CPU executable holds about 18 memory mappings for as long as a jit cache keeps
    it, and a process may hold at most ``vm.max_map_count`` (65530) of them. A long-lived
    xdist worker that compiled a few thousand programs reached that limit, and XLA's
    compiler then crashed the worker (``Segmentation fault`` in ``backend_compile_and_load``,
    after ``LLVM compilation error: Cannot allocate memory``). tests/test_manifolds.py alone
    leaves 25 277 mappings, so a module starts with fewer than 16384 and ends with fewer than
    about 42 000. Below that, the next module reuses what this one compiled and traced (the
    small programs of eager operations, above all). Recompiling the same program gives the
    same executable, so no number depends on this.
    """
    yield
    if _mappings() > _MAPPINGS_KEPT:
        jax.clear_caches()
        gc.collect()


# ----------------------------------------------------------------------------- compile counts

_COUNT_PATH = os.environ.get("JILQR_COUNT_COMPILES")
_current = {"test": "<collection>"}
_counts: dict = {}

if _COUNT_PATH:
    # per test: [XLA compilations, their seconds, persistent-cache hits, tracing seconds]
    def _row():
        return _counts.setdefault(_current["test"], [0, 0.0, 0, 0.0])

    def _on_duration(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            _row()[0] += 1
            _row()[1] += duration
        elif event == "/jax/core/compile/jaxpr_trace_duration":
            _row()[3] += duration

    def _on_event(event, **kwargs):
        if event == "/jax/compilation_cache/cache_hits":
            _row()[2] += 1

    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    jax.monitoring.register_event_listener(_on_event)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _current["test"] = item.nodeid
        yield
        _current["test"] = "<between tests>"

    def pytest_sessionfinish(session):
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(f"{_COUNT_PATH}.{worker}.json", "w") as f:
            json.dump(_counts, f, indent=0)
