"""The headline of benchmarks/RESULTS.md in about a minute (`make bench-quick`): cold-solve
ms per iteration (parallel and staged line search) and the default closed loop's warm-step
time and real-time factor, on the paper's acrobot (N = 1000, float64).

    .venv/bin/python benchmarks/headline.py     # writes benchmarks/results/headline.json

Timings: a warm-up call, then the median of 7 cold solves and of 3 closed loops, with
`block_until_ready`; compilation is outside the timed calls.
"""

from __future__ import annotations

import json
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
from _harness import timeit, write_result  # noqa: E402

import jilqr  # noqa: E402
from jilqr.systems import acrobot  # noqa: E402


def main():
    p = acrobot.default_params()
    x0 = acrobot.x0()
    U0 = jnp.zeros((1000, 1))
    out = {}
    for ls in ("parallel", "staged"):
        opts = jilqr.Options.paper(line_search=ls)
        sol = jilqr.solve(acrobot.problem(), x0, U0, p, opts)
        s = timeit(lambda: jilqr.solve(acrobot.problem(), x0, U0, p, opts), repeat=7)
        out[f"ms_per_iteration_cold_{ls}"] = 1e3 * s / int(sol.iterations)
        out[f"cold_solve_ms_{ls}"] = 1e3 * s
    options = jilqr.mpc.MPCOptions(goal_error=acrobot.goal_error)
    run = lambda: jilqr.mpc.run(acrobot.problem(), x0, U0, p, options=options)  # noqa: E731
    r = run()
    r.steps.block_until_ready()
    walls = []
    for _ in range(3):
        t = time.perf_counter()
        r = run()
        r.steps.block_until_ready()
        walls.append(time.perf_counter() - t)
    wall = statistics.median(walls)
    steps = int(r.steps)
    cold = out["cold_solve_ms_staged"] / 1e3
    out.update({
        "mpc_steps": steps,
        "closed_loop_wall_s": wall,
        "realtime_factor": steps * 0.005 / wall,
        "ms_per_warm_mpc_step": 1e3 * (wall - cold) / (steps - 1),
    })
    print(json.dumps(out, indent=1))
    print("wrote", write_result("headline.json", out))


if __name__ == "__main__":
    main()
