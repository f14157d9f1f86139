"""The one harness of the benchmark scripts: timing, side-by-side comparison, compile times,
and where results go.

Every script in benchmarks/ imports from here (``from _harness import ...``). The scripts
are run as ``python benchmarks/x.py``, so Python puts benchmarks/ on ``sys.path`` and this
module imports without any ``sys.path`` edit; `jilqr` is the installed package (``pip
install -e .``), imported by its public API only.

- `timeit`: median wall time of a call, after a warm-up call, with `jax.block_until_ready`.
- `round_robin`: several candidates timed interleaved (A B C A B C ...) after a warm-up of
  each, so that every candidate sees the same machine load; per-candidate medians and the
  ratios to the first candidate.
- `compile_time`, `compile_mpc_run`: compile-and-time.
- `write_result`, `RESULTS_DIR`: every script's JSON goes to ``benchmarks/results/``, with
  `machine_info` and `stamp` included (the commit, the date, the command and the load of
  the measurement), which `benchmarks/report.py` prints above each table of
  `benchmarks/RESULTS.md`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax

HERE = Path(__file__).resolve().parent
RESULTS_DIR = HERE / "results"
ROOT = HERE.parent
# The 1-minute load average when the script began: every script imports this module first.
_LOAD_AT_START = os.getloadavg()[0]


# ----------------------------------------------------------------------------- timing


def timeit(fn, *args, repeat: int = 7, number: int = 1):
    """Median wall time (s) of ``fn(*args)`` after one warm-up call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            out = fn(*args)
        jax.block_until_ready(out)
        times.append((time.perf_counter() - t) / number)
    return statistics.median(times)


@dataclasses.dataclass
class RoundRobin:
    """What `round_robin` measured, in seconds per call; every dict is keyed by candidate,
    in the order the candidates were given."""

    median: dict[str, float]
    ratio: dict[str, float]  # median / the first candidate's median
    min: dict[str, float]
    samples: dict[str, list[float]]  # one per round, in order
    outputs: dict[str, Any]  # what the last warm-up call returned (None without a warm-up)
    extras: dict[str, list[tuple]]  # self_timed only: the rest of each timed call's tuple

    def ms(self) -> dict[str, float]:
        """The medians in milliseconds."""
        return {k: 1e3 * v for k, v in self.median.items()}


def round_robin(candidates: dict[str, Callable], *args, rounds: int | dict[str, int] = 7, warmup: int = 1,
                self_timed: bool = False) -> RoundRobin:
    """Time ``candidates`` (``{name: fn}``, each called as ``fn(*args)``) side by side.

    First ``warmup`` untimed calls of every candidate (compilation, caches), then
    ``rounds`` rounds, each calling every candidate once in the order given (A B C A B C
    ...), each call timed with `time.perf_counter` around ``jax.block_until_ready(fn(*args))``.
    Interleaving makes every candidate see the same machine load, so the ratios are like
    for like even on a shared machine. Returns a `RoundRobin`: medians, minima, the ratios
    of the medians to the first candidate's, the samples, and the warm-up outputs.

    - ``rounds``: an int, or ``{name: rounds}``; a candidate with fewer rounds sits out the
      last ones.
    - ``warmup=0`` where the caller has already warmed the candidates up (e.g. a stateful
      candidate that must not advance before timing).
    - ``self_timed=True``: a candidate measures itself (when its setup must stay out of the
      timed region, e.g. building a Crocoddyl problem) and returns its seconds, or a tuple
      ``(seconds, *extra)``; the extras of each timed call go to ``RoundRobin.extras``.
    """
    names = list(candidates)
    if not names:
        raise ValueError("round_robin needs at least one candidate")
    per = rounds if isinstance(rounds, dict) else {k: rounds for k in names}
    outputs = {k: None for k in names}
    for _ in range(warmup):
        for k in names:
            outputs[k] = jax.block_until_ready(candidates[k](*args))
    samples = {k: [] for k in names}
    extras = {k: [] for k in names}
    for r in range(max(per[k] for k in names)):
        for k in names:
            if r >= per[k]:
                continue
            if self_timed:
                got = candidates[k](*args)
                seconds, *extra = got if isinstance(got, tuple) else (got,)
                samples[k].append(float(seconds))
                extras[k].append(tuple(extra))
            else:
                t = time.perf_counter()
                jax.block_until_ready(candidates[k](*args))
                samples[k].append(time.perf_counter() - t)
    median = {k: statistics.median(v) for k, v in samples.items()}
    first = median[names[0]]
    return RoundRobin(median=median, ratio={k: v / first for k, v in median.items()},
                      min={k: min(v) for k, v in samples.items()}, samples=samples, outputs=outputs,
                      extras=extras if self_timed else {})


# ----------------------------------------------------------------------------- compile and time


def compiled(fn, *args):
    """``jax.jit(fn)`` lowered and compiled for `args`: ``(executable, seconds)``, the
    seconds being those of tracing, lowering and compiling (no run)."""
    t = time.perf_counter()
    c = jax.jit(fn).lower(*args).compile()
    return c, time.perf_counter() - t


def compile_time(fn, *args):
    """Wall time of the first call (trace + compile + one run) and of a second call."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    second = time.perf_counter() - t
    return first - second, second


def compile_mpc_run(problem, options, x0, U0, params, key, noise):
    """`jilqr.mpc.run` jitted and compiled ahead of time for these arguments (the public
    API only). Returns ``(compiled, compile_s)``; call it as
    ``compiled(x0, U0, params, key, noise, None)`` (the last argument is the plant's
    params, ``jilqr.mpc.Plant(params=...)``; None: the model's own)."""
    import jilqr

    def run(x0, U0, params, key, noise, plant_params):
        return jilqr.mpc.run(problem, x0, U0, params, key=key, noise_std=noise, options=options,
                             plant=jilqr.mpc.Plant(params=plant_params))

    t = time.perf_counter()
    compiled = jax.jit(run).lower(x0, U0, params, key, noise, None).compile()
    return compiled, time.perf_counter() - t


# ----------------------------------------------------------------------------- results


def machine_info():
    from importlib import metadata

    import numpy

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "devices": [str(d) for d in jax.devices()],
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": numpy.__version__,
        "jilqr": metadata.version("jilqr"),
        "platform": platform.platform(),
    }


def git(*args: str) -> str | None:
    """``git args`` in the repository, its stripped output; None where git does not answer."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


# What a measurement depends on: the library and the benchmark scripts (git pathspecs; the
# JSONs and the report beside them are not code).
CODE_PATHS = ("jilqr", "benchmarks/*.py")


def stamp(command: str | None = None) -> dict:
    """Where a measurement comes from, for `write_result` and the report: the commit (and
    whether the library or the benchmark scripts had uncommitted changes), the UTC date, the
    command (``python benchmarks/x.py ...`` from ``sys.argv`` unless given) and the 1-minute
    load average at the script's start and now. The machine and versions are `machine_info`."""
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS)
    if command is None:
        script = Path(sys.argv[0]).resolve()
        shown = script.relative_to(ROOT) if script.is_relative_to(ROOT) else script
        command = " ".join(["python", str(shown), *sys.argv[1:]])
    return {
        "commit": git("rev-parse", "--short=12", "HEAD"),
        "dirty": bool(dirty),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "command": command,
        "load": {"start": _LOAD_AT_START, "end": os.getloadavg()[0]},
    }


def result_path(name: str | os.PathLike) -> Path:
    """Where `write_result` writes ``name``: a bare file name (``"bench_x"`` or
    ``"bench_x.json"``) goes into `RESULTS_DIR`, ``.json`` added when it has no suffix; a
    path with a directory part (``"/tmp/x.json"``, ``"benchmarks/results/x.json"``) is
    used as given (relative to the working directory)."""
    p = Path(name)
    if p.parent == Path("."):
        return RESULTS_DIR / (p.name if p.suffix else p.name + ".json")
    return p


def _plain(v):
    """JSON for numpy and JAX values (scalars, arrays); anything else by `str`."""
    if hasattr(v, "tolist"):
        return v.tolist()
    if hasattr(v, "item"):
        return v.item()
    return str(v)


def write_result(name: str | os.PathLike, obj, *, machine: bool = True) -> Path:
    """Write ``obj`` as JSON (indent 1, a final newline) to ``result_path(name)``, creating
    its folder; returns the path.

    With ``machine`` (the default), ``machine_info()`` and ``stamp()`` are included: as the
    keys ``"machine"`` and ``"stamp"`` of a dict that has none, or, for any other value, as
    ``{"machine": ..., "stamp": ..., "rows": obj}``. ``obj`` itself is not modified."""
    path = result_path(name)
    if machine:
        if not isinstance(obj, dict):
            obj = {"rows": obj}
        obj = {**obj, "machine": obj.get("machine") or machine_info(), "stamp": obj.get("stamp") or stamp()}
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(obj, f, indent=1, default=_plain)
        f.write("\n")
    return path
