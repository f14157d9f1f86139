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
    import os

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


def compile_mpc_run(problem, options, x0, U0, params, key, noise):
    """`jilqr.mpc.run` jitted and compiled ahead of time for these arguments (the public
    API only). Returns ``(compiled, compile_s)``; call it as
    ``compiled(x0, U0, params, key, noise, None)`` (the last argument is plant_params)."""
    import jilqr

    def run(x0, U0, params, key, noise, plant_params):
        return jilqr.mpc.run(problem, x0, U0, params, key=key, noise_std=noise, options=options,
                             plant_params=plant_params)

    t = time.perf_counter()
    compiled = jax.jit(run).lower(x0, U0, params, key, noise, None).compile()
    return compiled, time.perf_counter() - t


def describe_options(options) -> dict:
    """`MPCOptions` (with its solver `Options`) as plain JSON values; callables by name."""
    import dataclasses

    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if callable(v):
            return f"{getattr(v, '__module__', '?')}.{getattr(v, '__qualname__', repr(v))}"
        return list(v) if isinstance(v, tuple) else v

    return plain(options)
