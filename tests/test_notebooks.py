"""Every notebook under notebooks/ runs (in quick mode), and the README's example runs as written.

The notebooks are executed through nbclient in a temporary copy, with ``JILQR_QUICK=1``
in the kernel's environment; the committed files are never rewritten. A cell that raises
fails the test (nbclient raises ``CellExecutionError``).
"""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
# Notebooks that issue 7 requires, committed with their outputs.
REQUIRED = ("paper_reproduction.ipynb", "custom_system.ipynb")
MAX_COMMITTED_BYTES = 3 * 1024 * 1024


def _kernel_env() -> dict:
    env = dict(os.environ)
    env["JILQR_QUICK"] = "1"
    env.pop("MPLBACKEND", None)  # let the notebook's `%matplotlib inline` decide
    return env


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs_in_quick_mode(path, tmp_path):
    work = tmp_path / path.name
    shutil.copy(path, work)
    nb = nbformat.read(work, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},  # the kernel's working directory
    )
    client.execute(env=_kernel_env())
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


def test_readme_example_runs_as_written(tmp_path):
    script = tmp_path / "readme_example.py"
    script.write_text(readme_example())
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("JILQR_QUICK", None)
    proc = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.split("\n")
    # What the README's comments say it prints.
    assert lines[0].startswith("converged 55 23.497"), proc.stdout
    assert lines[1].split()[0] == "True", proc.stdout
