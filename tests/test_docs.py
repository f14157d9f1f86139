"""The documentation: the README is a front page, no text points to an issue tracker that is
not in the repository, study outputs live under benchmarks/studies/results/, and the built site (``make docs``,
when site/ exists) has an API entry for every public name.

Fast: no solve runs; the API check reads the HTML that ``mkdocs build`` wrote.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import pathlib
import pkgutil
import re
import subprocess
import types

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SITE_API = ROOT / "site" / "api"
README_MAX_LINES = 110
# The folders whose text must not cite a tracker's numbers ("issue" followed by a number).
TEXT_ROOTS = ("README.md", "docs", "jilqr", "benchmarks", "tests", "notebooks")
TRACKER_REFERENCE = re.compile(r"\bissues?[\s\-]*#?\s*\d+", re.IGNORECASE)
# The public modules whose names the API reference must document (and every public
# submodule found in them, e.g. jilqr.systems.acrobot).
PUBLIC_MODULES = ("jilqr", "jilqr.mpc", "jilqr.sweep", "jilqr.parts", "jilqr.systems", "jilqr.costs",
                  "jilqr.integrators", "jilqr.plot")
# Public subpackages and modules of jilqr that are not API (the command line has a guide page).
NOT_API = ("jilqr.cli",)
RESULT_SUFFIXES = (".npz", ".jsonl", ".log", ".json")


def test_readme_is_a_front_page():
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES})"
    blocks = re.findall(r"^```python\n", README.read_text(), re.M)
    assert len(blocks) == 1, f"README.md has {len(blocks)} ```python blocks; tests/test_notebooks.py runs the first"


def _text_files():
    """The tracked (and untracked, not ignored) files under TEXT_ROOTS."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "--", *TEXT_ROOTS],
                             cwd=ROOT, capture_output=True, text=True, check=True).stdout
        paths = [ROOT / p for p in out.splitlines()]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: walk the folders
        paths = [p for r in TEXT_ROOTS for p in ([ROOT / r] if (ROOT / r).is_file() else (ROOT / r).rglob("*"))
                 if "__pycache__" not in p.parts]
    for path in paths:
        if path.is_file():
            try:
                yield path, path.read_text(encoding="utf-8")
            except UnicodeDecodeError:  # binary (npz, png)
                continue


def test_no_issue_tracker_references():
    hits = []
    for path, text in _text_files():
        for m in TRACKER_REFERENCE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            hits.append(f"{path.relative_to(ROOT)}:{line}: {m.group(0)!r}")
    assert not hits, "name the decision, feature or docs section instead:\n" + "\n".join(hits)


def test_study_outputs_are_under_results():
    stray = [str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*") if p.suffix in RESULT_SUFFIXES]
    assert not stray, f"study outputs belong in benchmarks/studies/results/, not docs/: {stray}"


def test_every_notebook_is_in_the_site_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    missing = [p.name for p in sorted((ROOT / "notebooks").glob("*.ipynb")) if f"notebooks/{p.name}" not in nav]
    assert not missing, f"mkdocs.yml's nav lacks {missing}"


def _own_names(module: types.ModuleType) -> set:
    """Names that `module`'s source defines at top level, or re-exports as ``import x as x``."""
    tree = ast.parse(inspect.getsource(module))
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update(a.asname for a in node.names if a.asname and a.asname == a.name.split(".")[-1])
    return names


def public_names() -> dict:
    """``{module name: [public names]}``: `dir()` of each public module without underscores,
    less what it merely imports; public submodules are followed."""
    jilqr = importlib.import_module("jilqr")
    found = [f"jilqr.{m.name}" for m in pkgutil.iter_modules(jilqr.__path__) if not m.name.startswith("_")]
    todo = list(PUBLIC_MODULES) + [m for m in found if m not in PUBLIC_MODULES and m not in NOT_API]
    seen, out = set(NOT_API), {}
    while todo:
        name = todo.pop(0)
        if name in seen:
            continue
        seen.add(name)
        module = importlib.import_module(name)
        own = _own_names(module)
        names = []
        for attr in dir(module):
            if attr.startswith("_") or attr not in own:
                continue
            obj = getattr(module, attr)
            if isinstance(obj, types.ModuleType):
                if not obj.__name__.startswith("jilqr."):
                    continue
                todo.append(obj.__name__)
            names.append(attr)
        out[name] = sorted(names)
    return out


def test_public_names_are_found():
    names = public_names()
    assert "solve" in names["jilqr"] and "run" in names["jilqr.mpc"] and "acrobot" in names["jilqr.systems"]
    assert "jnp" not in names["jilqr.costs"] and "annotations" not in names["jilqr.plot"]


@pytest.mark.skipif(not SITE_API.is_dir(), reason="site/ not built (make docs)")
def test_every_public_name_has_an_api_entry():
    html = "\n".join(p.read_text(encoding="utf-8") for p in SITE_API.rglob("*.html"))
    ids = set(re.findall(r'id="([^"]+)"', html))
    missing = []
    for module, names in public_names().items():
        for name in names:
            full = f"{module}.{name}"
            obj = getattr(importlib.import_module(module), name)
            documented = full in ids
            if isinstance(obj, types.ModuleType):  # a submodule: its own entry, or a page of its names
                documented = documented or obj.__name__ in ids or f'id="{obj.__name__}.' in html
            if not documented:
                missing.append(full)
    assert not missing, ("no API entry in site/api/ (add it to a page of docs/api/ and run make docs): "
                         + ", ".join(missing))
