"""Timing helpers shared by the benchmark scripts: warm-up call, block_until_ready, median."""

from __future__ import annotations

import platform
import statistics
import time

import jax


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


def compile_time(fn, *args):
    """Wall time of the first call (trace + compile + one run) and of a second call."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    second = time.perf_counter() - t
    return first - second, second


def machine_info():
    import numpy

    import jilqr

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import os

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "devices": [str(d) for d in jax.devices()],
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": numpy.__version__,
        "jilqr": jilqr.__version__,
        "platform": platform.platform(),
    }
