"""Print the per-test compile table written by ``JILQR_COUNT_COMPILES=path`` (tests/conftest.py):
``python tests/compile_table.py path [rows]``. Columns: XLA compilations, their seconds,
persistent-cache hits among them, and tracing seconds."""

import glob
import json
import sys


def main(argv):
    prefix, rows = argv[0], int(argv[1]) if len(argv) > 1 else 30
    counts = {}
    for path in glob.glob(prefix + ".*.json"):
        with open(path) as f:
            counts.update(json.load(f))
    total = [sum(r[i] for r in counts.values()) for i in range(4)]
    print(f"total: {total[0]} compilations, {total[1]:.0f} s compiling, {total[2]} cache hits, "
          f"{total[3]:.0f} s tracing")
    print("| test | compiles | compile s | cache hits | trace s |\n|---|---:|---:|---:|---:|")
    for name, r in sorted(counts.items(), key=lambda kv: -kv[1][1])[:rows]:
        print(f"| {name} | {r[0]} | {r[1]:.1f} | {r[2]} | {r[3]:.1f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
