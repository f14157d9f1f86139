"""The acrobot swing-up under torque limits: MPC steps to the goal against |u| <= u_max.

For each limit, the paper's closed loop (`jilqr.mpc.run`, default `MPCOptions`, zero initial
guess, no noise) runs with ``bounds=(-u_max, u_max)`` at the paper's horizon N = 1000 and, if
that does not reach the goal within its budget (N + 500 steps), at longer horizons. Writes
``benchmarks/studies/results/limits/limits.json`` and ``.../swingup_limits.png`` (steps against the limit,
and the applied torque over time).

Usage: ``python benchmarks/studies/limits_study.py [--limits inf,3,2,1.5,1] [--horizons 1000,1500,2000]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # benchmarks/: _harness
from _harness import write_result  # noqa: E402

import jilqr  # noqa: E402
from jilqr.systems import acrobot  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def run_one(u_max: float, N: int):
    p = acrobot.default_params(jnp.float64)
    options = jilqr.mpc.MPCOptions(goal_error=acrobot.goal_error)
    bounds = None if math.isinf(u_max) else (-u_max, u_max)
    t = time.perf_counter()
    res = jilqr.mpc.run(acrobot.problem(), acrobot.x0(jnp.float64), jnp.zeros((N, 1)), p, options=options,
                        bounds=bounds)
    steps = int(res.steps)
    wall = time.perf_counter() - t
    U = np.asarray(res.log.u[:steps, 0])
    return {
        "u_max": u_max, "horizon": N, "budget": N + 500, "reached": bool(res.reached), "mpc_steps": steps,
        "first_iterations": int(res.first_iterations), "final_error": float(res.final_error),
        "max_abs_u": float(np.max(np.abs(U))), "wall_s_with_compile": wall,
        "mean_warm_iterations": float(np.mean(np.asarray(res.log.iterations[1:steps]))),
    }, U


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--limits", default="inf,3,2,1.5,1")
    ap.add_argument("--horizons", default="1000,1500,2000")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "limits"))
    args = ap.parse_args(argv)
    limits = [float(v) for v in args.limits.split(",")]
    horizons = [int(v) for v in args.horizons.split(",")]
    rows, traces = [], {}
    for a in limits:
        for N in horizons:
            row, U = run_one(a, N)
            rows.append(row)
            print(json.dumps(row), flush=True)
            if row["reached"]:
                traces[a] = (N, U)
                break
    os.makedirs(args.out, exist_ok=True)
    write_result(os.path.join(args.out, "limits.json"),
                 {"rows": rows, "note": "paper's MPC defaults, zero initial guess, no noise, float64"})

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for N in horizons:
        pts = [(r["u_max"], r["mpc_steps"]) for r in rows if r["horizon"] == N and r["reached"]]
        if pts:
            xs = [9.0 if math.isinf(a) else a for a, _ in pts]
            ax1.plot(xs, [s for _, s in pts], "o-", label=f"N = {N} (reached)")
        fail = [r["u_max"] for r in rows if r["horizon"] == N and not r["reached"]]
        if fail:
            ax1.plot([9.0 if math.isinf(a) else a for a in fail], [N + 500] * len(fail), "x", ms=9,
                     label=f"N = {N}: not reached in N + 500")
    ax1.set_xlabel("torque limit u_max (9 = unlimited)")
    ax1.set_ylabel("MPC steps to the goal")
    ax1.set_title("Swing-up under torque limits")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    dt = acrobot.DT
    for a, (N, U) in traces.items():
        ax2.plot(np.arange(len(U)) * dt, U, lw=1, label=f"u_max = {a:g} (N = {N})")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("applied torque tau2")
    ax2.set_title("Applied input")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "swingup_limits.png"), dpi=110)
    print(f"wrote {args.out}/limits.json and swingup_limits.png")


if __name__ == "__main__":
    main()
