"""mkdocs hook: run the Python code of the pages that ask for it, and show what it printed.

A page whose front matter says ``execute: true`` has its ```` ```python ```` blocks run in
order, in one namespace, from a temporary folder, when the site is built. The text each block
prints is inserted after it as a ```` ```text ```` block. A block that raises fails the build
(``make docs``), so the page's code cannot rot. Blocks fenced as ```` ```python no-exec ````
are shown and not run.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import tempfile
import time
import traceback

_BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)


class PageCodeError(RuntimeError):
    """A code block of an executed page raised."""


def on_page_markdown(markdown: str, page, config, files) -> str:
    if not page.meta.get("execute"):
        return markdown
    namespace: dict = {"__name__": "__docs__"}
    out_parts = []
    last = 0
    cwd = os.getcwd()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        try:
            for i, m in enumerate(_BLOCK.finditer(markdown)):
                code = m.group(1)
                buf = io.StringIO()
                try:
                    with contextlib.redirect_stdout(buf):
                        exec(compile(code, f"{page.file.src_uri}[block {i + 1}]", "exec"), namespace)
                except Exception as e:
                    raise PageCodeError(f"{page.file.src_uri}: code block {i + 1} raised:\n"
                                        f"{traceback.format_exc()}") from e
                out_parts.append(markdown[last:m.end()])
                printed = buf.getvalue().rstrip()
                if printed:
                    out_parts.append("\n\n```text\n" + printed + "\n```")
                last = m.end()
        finally:
            os.chdir(cwd)
    out_parts.append(markdown[last:])
    elapsed = time.perf_counter() - start
    return "".join(out_parts) + (f"\n\n<small>This page's code ran when the site was built "
                                 f"({elapsed:.0f} s).</small>\n")
