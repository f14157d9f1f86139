"""`make test`: pytest with the given arguments, then, only if every failure was a crashed
xdist worker, the crashed tests once more (up to two more rounds, two workers again).

Why: a worker that dies takes its file's remaining tests with it, and a rerun tells a
fault of the machine from a fault of the code. The crashes seen before (a segmentation
fault inside XLA's compiler, at a different test each run) were workers running out of
memory mappings (``vm.max_map_count``); tests/conftest.py now frees compiled programs after
each module, and this rerun is the net behind it (docs/design.md, "The test suite").
pytest-rerunfailures cannot rerun crashed tests under ``--dist loadfile``, which the suite
needs (one file per worker, so that module-scoped jitted fixtures compile once). A test that
fails its assertions, errors, or crashes three times fails the run: nothing else is retried.
Reruns use no compilation cache.

A crash is never silent: each round that lost tests to a crashed worker prints a banner on
stderr naming them, and the last line of the run counts the crashed workers of all rounds
(``run_suite: N crashed workers``, 0 included), so that runs can be counted.

Usage: ``python tests/run_suite.py [pytest arguments]``; the exit status is pytest's.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET

CRASH = re.compile(r"worker '([^']+)' crashed while running '([^']+)'")
ROUNDS = 2


def outcome(junit: str) -> tuple[list[str], int, int]:
    """(the node ids of crashed tests, the number of crashed workers, the number of other
    failures and errors)."""
    crashed, workers, other = [], set(), 0
    for case in ET.parse(junit).getroot().iter("testcase"):
        for bad in list(case.findall("failure")) + list(case.findall("error")):
            m = CRASH.search((bad.get("message") or "") + (bad.text or ""))
            if m:
                workers.add(m.groups())
                crashed.append(m.group(2))
            else:
                other += 1
    return sorted(set(crashed)), len(workers), other


def banner(crashed: list[str], workers: int, round_: int) -> str:
    """What stderr shows when a round lost tests to crashed workers."""
    rule = "!" * 78
    return "\n".join([rule, f"CRASHED: {workers} xdist worker(s) died in round {round_}, taking with them:",
                      *(f"  {name}" for name in crashed), rule])


def summary(workers: int) -> str:
    """The run's last line."""
    return f"run_suite: {workers} crashed worker{'' if workers == 1 else 's'}"


def pytest(args: list[str], junit: str, env: dict | None = None) -> int:
    return subprocess.call([sys.executable, "-m", "pytest", *args, f"--junitxml={junit}"], env=env)


def run(argv: list[str]) -> tuple[int, int]:
    """(pytest's exit status, the crashed workers of every round)."""
    total = 0
    with tempfile.TemporaryDirectory(prefix="jilqr-suite-") as d:
        junit = os.path.join(d, "run0.xml")
        rc = pytest(argv, junit)
        for r in range(ROUNDS + 1):
            if rc == 0 or not os.path.exists(junit):
                return rc, total
            crashed, workers, other = outcome(junit)
            total += workers
            if crashed:
                print(banner(crashed, workers, r), file=sys.stderr, flush=True)
            if other or not crashed or r == ROUNDS:
                return rc, total
            print(f"\n{len(crashed)} test(s) lost to a crashed worker; running them again (round {r + 1} of "
                  f"{ROUNDS}):", *crashed, sep="\n  ", flush=True)
            junit = os.path.join(d, f"run{r + 1}.xml")
            rc = pytest(["-q", "-p", "no:cacheprovider", "-n", str(min(2, len(crashed))), *crashed], junit,
                        env={**os.environ, "JILQR_TEST_CACHE": "0"})
    return rc, total


def main(argv: list[str]) -> int:
    rc, workers = run(argv)
    print(summary(workers), flush=True)
    if workers:
        print(summary(workers), file=sys.stderr, flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
