"""Tracing, lowering and compile seconds of vmapped programs and of a gradient after a solve,
against another copy of the library, in one process, round-robin.

Three vmapped programs (three members each: the acrobot solve, N = 30; the acrobot closed
loop, 15 steps; the 3D quadrotor's solve, whose attitude is a unit quaternion, N = 30) and
`jax.grad` of the acrobot's cost after the plain solve. Each measurement starts from
`jax.clear_caches()`, so nothing is reused between rounds; the order alternates between
rounds (old, new; new, old; ...), so that neither copy always runs second.

    git archive <commit> jilqr | tar -x -C /tmp/old && mv /tmp/old/jilqr /tmp/old/jilqr_old
    PYTHONPATH=/tmp/old python benchmarks/bench_tracing.py --old-package jilqr_old

Prints the medians per phase and the ratios new / old, and writes them to
benchmarks/results/bench_tracing.json. Without ``--old-package`` it times this copy only.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import time


def _cases(jl):
    import jax
    import jax.numpy as jnp

    acrobot = importlib.import_module(jl.__name__ + ".systems.acrobot")
    P = acrobot.default_params(jnp.float64)
    prob = acrobot.problem()
    N, B = 30, 3
    X0 = jnp.stack([acrobot.x0(jnp.float64) + 0.01 * i for i in range(B)])
    U0 = jnp.zeros((N, 1))
    opts = jl.Options(max_iterations=30)
    mpc_opts = jl.mpc.MPCOptions(solver=jl.Options(max_iterations=20), max_steps=15,
                                 goal_error=acrobot.goal_error, goal_tol=0.1)
    quad = jl.systems.get("quadrotor")
    qprob, qparams = quad.problem(), quad.default_params(jnp.float64)
    QX0 = jnp.stack([quad.initial_state(jnp.float64)] * B)
    qU0 = quad.initial_inputs(N, qparams)

    def vsolve():
        return jax.jit(jax.vmap(lambda x0: jl.solve(prob, x0, U0, P, opts))), (X0,)

    def vmpc():
        return jax.jit(jax.vmap(lambda x0: jl.mpc.run(prob, x0, U0, P, options=mpc_opts))), (X0,)

    def vquad():
        return jax.jit(jax.vmap(lambda x0: jl.solve(qprob, x0, qU0, qparams, opts))), (QX0,)

    return {"vmapped acrobot solve": vsolve, "vmapped acrobot closed loop": vmpc,
            "vmapped quadrotor solve": vquad}, (prob, X0[0], U0, P, opts)


def _time_program(make):
    import jax

    jax.clear_caches()
    f, args = make()
    t0 = time.perf_counter()
    traced = f.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    return {"trace": t1 - t0, "lower": t2 - t1, "compile": t3 - t2}


def _time_grad_after_solve(jl, solve_args):
    """Seconds of the first `jax.grad` of the cost after one plain solve (compile included)."""
    import jax

    prob, x0, U0, P, opts = solve_args
    jax.clear_caches()
    jax.block_until_ready(jl.solve(prob, x0, U0, P, opts).cost)
    t0 = time.perf_counter()
    jax.block_until_ready(jax.grad(lambda x0: jl.solve(prob, x0, U0, P, opts).cost)(x0))
    return {"first grad": time.perf_counter() - t0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-package", help="the importable name of the other copy (e.g. jilqr_old)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "bench_tracing.json"))
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    packages = {"new": importlib.import_module("jilqr")}
    if args.old_package:
        packages["old"] = importlib.import_module(args.old_package)
    cases = {name: _cases(jl) for name, jl in packages.items()}
    times: dict = {}
    for r in range(args.rounds):
        for name in sorted(packages, reverse=r % 2 == 0):  # old, new; then new, old; ...
            jl = packages[name]
            progs, solve_args = cases[name]
            for case, make in progs.items():
                for phase, s in _time_program(make).items():
                    times.setdefault(case, {}).setdefault(phase, {}).setdefault(name, []).append(s)
            for phase, s in _time_grad_after_solve(jl, solve_args).items():
                row = times.setdefault("acrobot solve, then jax.grad", {}).setdefault(phase, {})
                row.setdefault(name, []).append(s)
        print(f"round {r + 1}/{args.rounds} done", flush=True)
    report = {"rounds": args.rounds, "xla_flags": os.environ.get("XLA_FLAGS", ""), "cases": {}}
    for case, phases in times.items():
        report["cases"][case] = {}
        for phase, by in phases.items():
            med = {name: statistics.median(v) for name, v in by.items()}
            row = {"median_s": med}
            if "old" in med:
                row["new_over_old"] = med["new"] / med["old"]
            report["cases"][case][phase] = row
            ratio = f"  new/old {row['new_over_old']:.2f}" if "old" in med else ""
            print(f"{case:32s} {phase:10s} " + "  ".join(f"{n} {t:6.2f} s" for n, t in sorted(med.items())) + ratio)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
