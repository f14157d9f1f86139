"""mkdocs hook: serve files that live outside docs/ as part of the site, and keep the
Markdown's repository-relative links working in both places.

The studies' index and outputs (``benchmarks/studies/README.md``, ``benchmarks/studies/results/``),
the notebooks (``notebooks/``), the benchmark report (``benchmarks/RESULTS.md`` and
``benchmarks/results/``) and ``CHANGELOG.md`` stay where the scripts and tests expect them. Each is added to the site under its repository path, and a
link written relative to the page's own file in the repository
(``../benchmarks/studies/results/sweep/x.png`` from ``docs/noise-sweeps.md``, which is what a repository browser follows) is rewritten to
the same file's place in the site. mkdocs then checks every link as usual (``--strict``).
"""

from __future__ import annotations

import os
import posixpath
import re

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DOCS = "docs"
# Repository paths (files or folders) added to the site at the same path.
MOUNTS = ("benchmarks/studies/results", "benchmarks/studies/README.md", "notebooks", "benchmarks/RESULTS.md", "benchmarks/results", "CHANGELOG.md")
SKIP = (".ipynb_checkpoints", "__pycache__")

_LINK = re.compile(r"(!?\[[^\]]*\]\()([^)\s]+)((?:\s+\"[^\"]*\")?\))")


def _mounted_files():
    for mount in MOUNTS:
        path = os.path.join(ROOT, mount)
        if os.path.isfile(path):
            yield mount
            continue
        for folder, dirs, names in os.walk(path):
            dirs[:] = sorted(d for d in dirs if d not in SKIP and not d.startswith("."))
            for name in sorted(names):
                if not name.startswith("."):
                    yield os.path.relpath(os.path.join(folder, name), ROOT).replace(os.sep, "/")


# Before mkdocs-jupyter's on_files, so that the mounted notebooks become notebook pages.
@event_priority(100)
def on_files(files: Files, config) -> Files:
    for rel in _mounted_files():
        # A File whose source folder is the repository root: its site path is its repository path.
        files.append(File(rel, ROOT, config.site_dir, config.use_directory_urls))
    return files


def _site_path(repo_path: str) -> str | None:
    """The site path of a repository path, or None when the site does not hold it."""
    if repo_path == DOCS or repo_path.startswith(DOCS + "/"):
        return repo_path[len(DOCS) + 1:]
    for mount in MOUNTS:
        if repo_path == mount or repo_path.startswith(mount + "/"):
            return repo_path
    return None


def on_page_markdown(markdown: str, page, config, files) -> str:
    src = os.path.relpath(page.file.abs_src_path, ROOT).replace(os.sep, "/")
    here = posixpath.dirname(src)
    site_here = posixpath.dirname(page.file.src_uri)

    def rewrite(m: re.Match) -> str:
        target = m.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("#", "/")):
            return m.group(0)
        path, sep, anchor = target.partition("#")
        repo_path = posixpath.normpath(posixpath.join(here, path))
        site = _site_path(repo_path)
        if site is None:
            return m.group(0)  # left as written: mkdocs reports it if it is broken
        new = posixpath.relpath(site, site_here or ".")
        return m.group(1) + new + sep + anchor + m.group(3)

    return _LINK.sub(rewrite, markdown)
