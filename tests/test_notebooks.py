"""Every notebook under notebooks/ runs (in quick mode), and the README's example runs as written.

The notebooks are read into memory and executed through nbclient on one shared kernel (each
from a fresh namespace and its own temporary working directory), with ``JILQR_QUICK=1`` in
the kernel's environment; the committed files are never rewritten. A cell that raises fails
the test (nbclient raises ``CellExecutionError``).
"""

from __future__ import annotations

import os
import pathlib
import re

import pytest
import scan_unroll

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
# Notebooks committed with their outputs (the paper's figures, the custom-system guide).
REQUIRED = ("paper_reproduction.ipynb", "custom_system.ipynb")
MAX_COMMITTED_BYTES = 3 * 1024 * 1024
# Notebooks whose programs compile for minutes on the CPU (MJX): in `slow` only.
SLOW = ("mujoco.ipynb",)


def _kernel_env() -> dict:
    env = dict(os.environ)
    env["JILQR_QUICK"] = "1"
    env.pop("MPLBACKEND", None)  # let the notebook's `%matplotlib inline` decide
    return env


@pytest.fixture(scope="module")
def kernel():
    """One kernel for every notebook of this file (and the README's example): JAX is imported
    once and each program compiles once, instead of once per notebook in a fresh process.
    Each notebook starts with ``%reset -f`` and its own working directory, so it sees none of
    the previous one's names or files (the imported modules stay loaded, as they would in a
    user's session)."""
    jupyter_client = pytest.importorskip("jupyter_client")
    km = jupyter_client.KernelManager(kernel_name="python3")
    km.start_kernel(env=_kernel_env())
    try:
        _run_in_kernel(km, UNROLL_SETUP)
        yield km
    finally:
        km.shutdown_kernel(now=True)


# The suite's backward-scan unroll factor in the kernel too (JILQR_TEST_UNROLL=1, the
# Makefile's default; tests/scan_unroll.py): the float64 programs compile faster (this file
# 72-77 s -> 59-62 s) and give the library's results bit for bit; float32 keeps the library's
# factor. A module-level patch, so each notebook's `%reset -f` keeps it.
UNROLL_SETUP = scan_unroll.PRELUDE + "del sys, scan_unroll"


def _run_in_kernel(km, code):
    kc = km.client()
    kc.start_channels()
    try:
        kc.wait_for_ready(timeout=120)
        reply = kc.execute_interactive(code, timeout=120, output_hook=lambda msg: None)
        assert reply["content"]["status"] == "ok", reply["content"]
    finally:
        kc.stop_channels()


def _fresh_start(workdir) -> "nbformat.NotebookNode":
    return nbformat.v4.new_code_cell(f"%reset -f\nimport os\nos.chdir({str(workdir)!r})\n"
                                     "import matplotlib.pyplot as _plt\n_plt.close('all')\ndel _plt, os")


def _execute(km, nb, workdir):
    """Run `nb` on the shared kernel `km` from a fresh namespace in `workdir`; returns nb."""
    nb.cells.insert(0, _fresh_start(workdir))
    client = nbclient.NotebookClient(nb, timeout=600, km=km)
    try:
        client.execute()
    finally:
        if client.kc is not None:  # the client's sockets (the kernel, shared, stays up)
            client.kc.stop_channels()
    return nb


@pytest.mark.parametrize("path", [pytest.param(p, marks=pytest.mark.slow) if p.name in SLOW else p
                                  for p in NOTEBOOKS], ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs_in_quick_mode(path, tmp_path, kernel):
    nb = _execute(kernel, nbformat.read(path, as_version=4), tmp_path)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, errors


@pytest.mark.parametrize("name", REQUIRED)
def test_required_notebooks_are_committed_with_outputs(name):
    path = NOTEBOOK_DIR / name
    assert path.exists(), f"{path} is missing"
    assert path.stat().st_size < MAX_COMMITTED_BYTES, f"{name} is {path.stat().st_size} bytes"
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.get("execution_count") for c in code), f"{name} has unexecuted cells"
    images = sum("image/png" in o.get("data", {}) for c in code for o in c.get("outputs", []))
    assert images >= 3, f"{name} has {images} figures in its outputs"
    errors = [o for c in code for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, f"{name} was committed with errors"
    quick = [o for c in code for o in c.get("outputs", []) if "quick" in str(o.get("text", "")).lower()]
    assert not quick, f"{name} was committed from a quick-mode run"


def readme_example() -> str:
    """The first ```python block of README.md."""
    text = (ROOT / "README.md").read_text()
    match = re.search(r"^```python\n(.*?)^```", text, re.S | re.M)
    assert match, "README.md has no ```python block"
    return match.group(1)


def test_readme_example_runs_as_written(tmp_path, kernel):
    """The README's example, as one cell on the shared kernel (its quick-mode variable is not
    read by the example: it is plain library code)."""
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(readme_example())])
    nb = _execute(kernel, nb, tmp_path)
    out = "".join(o.get("text", "") for o in nb.cells[1].get("outputs", []) if o.output_type == "stream")
    lines = out.split("\n")
    # What the README's comments say it prints: a regression pin of our own reproduction
    # (docs/reproduction.md: 55 iterations, cost 23.497), not independent evidence.
    assert lines[0].startswith("converged 55 23.497"), out
    assert lines[1].split()[0] == "True", out
