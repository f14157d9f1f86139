"""The test processes' backward-scan unroll factor (``JILQR_TEST_UNROLL``, tests/conftest.py).

The library unrolls the m = 1 backward scan by 8 for run time (`jilqr._riccati.scan_unroll`),
and XLA compiles every unrolled copy. ``JILQR_TEST_UNROLL=1`` (the Makefile's default) makes
the float64 sweeps unroll by 1 in the processes that ask for it: the pytest processes
(conftest), the notebook kernel (tests/test_notebooks.py) and the sweep subprocesses of
tests/test_sweep.py and tests/test_faults.py. The float64 results are the
library's bit for bit (tests/test_solver.py::test_the_default_unroll_gives_the_suites_results);
float32 keeps the library's factor, because there the two programs round differently.

Not a test module: a support module, imported by conftest, and by the notebook kernel and
the sweep subprocesses through `PRELUDE`.
"""

import os
import sys

import jax.numpy as jnp

import jilqr
import jilqr._riccati

LIBRARY_BACKWARD_SWEEP = jilqr._riccati.backward_sweep


def float64_sweeps_unrolled_by_1(F, *args, unroll=None, **kwargs):
    """`_riccati.backward_sweep`, unrolled by 1 where the library would choose (unroll None)
    and the arithmetic is float64. Float32 keeps the library's factor: there the two programs
    round differently (the paper's float32 acrobot: 56 iterations instead of 55, X 1.3e-2
    apart)."""
    if unroll is None and F.dtype == jnp.float64:
        unroll = 1
    return LIBRARY_BACKWARD_SWEEP(F, *args, unroll=unroll, **kwargs)


def sweep_users():
    """The library's modules that call `backward_sweep` under that name: the solver's backward
    pass and the adjoint's KKT sweeps (found, so that a new caller is covered too)."""
    return [m for name, m in sorted(sys.modules.items()) if name.startswith("jilqr.") and name != "jilqr._riccati"
            and getattr(m, "backward_sweep", None) in (LIBRARY_BACKWARD_SWEEP, float64_sweeps_unrolled_by_1)]


def requested() -> bool:
    """Whether this process should run the suite's factor (``JILQR_TEST_UNROLL=1``)."""
    return os.environ.get("JILQR_TEST_UNROLL", "default") == "1"


def set_sweep(sweep, setter=setattr):
    """Make every caller of `backward_sweep` call `sweep` (`setter`: e.g. a monkeypatch's,
    so that a test's switch is undone after it)."""
    users = sweep_users()
    assert users, "no jilqr module calls _riccati.backward_sweep: the unroll switch would do nothing"
    for m in users:
        setter(m, "backward_sweep", sweep)


def use_suite_factor():
    """Switch every caller of `backward_sweep` to the suite's factor (1 in float64)."""
    set_sweep(float64_sweeps_unrolled_by_1)


# The first lines of a script run in another process (the notebook kernel, the sweep
# subprocesses of tests/test_sweep.py and tests/test_faults.py), after which it runs the
# suite's factor when the environment asks for it, as the pytest processes do.
PRELUDE = (f"import sys\nsys.path.insert(0, {os.path.dirname(os.path.abspath(__file__))!r})\n"
           "import scan_unroll\nsys.path.pop(0)\n"
           "if scan_unroll.requested():\n    scan_unroll.use_suite_factor()\n")
