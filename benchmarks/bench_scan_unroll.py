"""The backward scan's unroll factor: compile time against time per solve, Gauss-Newton and
``Options(hessian="exact")``.

The backward pass is one reverse `lax.scan` over the stages, unrolled by a factor (module
constants `jilqr._backward_pass._UNROLL` for Gauss-Newton and `_UNROLL_SECOND_ORDER` with
the exact term). Each candidate sets the constant, clears JAX's caches (so the solve is
traced again) and compiles the same jitted solve; the compiled solves are then timed
round-robin in one process (warm-up, interleaved rounds, `block_until_ready`). The report
also says whether U is bit-identical to the first candidate's, and by how much it moved.

Problems: the paper's acrobot (`Options.paper()`, N = 1000, flat) and the 3D quadrotor
(`jilqr.systems` "quadrotor", a unit-quaternion state, its own horizon and options), cold.

Usage: ``python benchmarks/bench_scan_unroll.py [--rounds R] [--unrolls 8,1]
[--out benchmarks/results/scan_unroll.json]``
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import _harness  # noqa: E402

import jilqr  # noqa: E402
import jilqr._backward_pass as _bp  # noqa: E402
import jilqr.systems  # noqa: E402


def _cases():
    out = {}
    for name, N, opts in (("acrobot", 1000, jilqr.Options.paper()), ("quadrotor", None, jilqr.Options())):
        s = jilqr.systems.get(name)
        N = s.horizon if N is None else N
        p = s.default_params()
        out[f"{name} N={N}"] = (s.problem(), s.initial_state(), s.initial_inputs(N, p), p, opts)
    return out


def run(unrolls, rounds):
    cases = _cases()
    compiled, args, compile_s, sols = {}, {}, {}, {}
    for hessian, const in (("gauss-newton", "_UNROLL"), ("exact", "_UNROLL_SECOND_ORDER")):
        saved = getattr(_bp, const)
        try:
            for u in unrolls:
                setattr(_bp, const, u)
                jax.clear_caches()
                for name, (prob, x0, U0, p, opts) in cases.items():
                    o = opts.replace(hessian=hessian)
                    key = (name, hessian, u)
                    fn = jax.jit(lambda x0, U0, p, prob=prob, o=o: jilqr.solve(prob, x0, U0, p, o))
                    t = time.perf_counter()
                    compiled[key] = fn.lower(x0, U0, p).compile()
                    compile_s[key] = time.perf_counter() - t
                    args[key] = (x0, U0, p)
                    sols[key] = compiled[key](*args[key])
                    print(f"  compiled {key}: {compile_s[key]:.1f} s", flush=True)
        finally:
            setattr(_bp, const, saved)
    rr = _harness.round_robin({k: (lambda k=k: compiled[k](*args[k])) for k in compiled}, rounds=rounds, warmup=1)
    rows = []
    for (name, hessian, u) in compiled:
        first = (name, hessian, unrolls[0])
        sol, ref = sols[(name, hessian, u)], sols[first]
        rows.append({"problem": name, "hessian": hessian, "unroll": u, "iterations": int(sol.iterations),
                     "status": sol.status_name, "cost": float(sol.cost), "compile_s": compile_s[(name, hessian, u)],
                     "solve_ms": 1e3 * rr.median[(name, hessian, u)],
                     "solve_ratio": rr.median[(name, hessian, u)] / rr.median[first],
                     "compile_ratio": compile_s[(name, hessian, u)] / compile_s[first],
                     "bit_identical_U": bool(np.array_equal(np.asarray(sol.U), np.asarray(ref.U))),
                     "max_abs_dU": float(jnp.max(jnp.abs(sol.U - ref.U)))})
    return rows


def table(rows, unroll0) -> str:
    lines = [f"| problem | Hessian | unroll | iterations | cost | compile s | solve ms | compile / unroll {unroll0} "
             f"| solve / unroll {unroll0} | U bit-identical (max abs dU) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['hessian']} | {r['unroll']} | {r['iterations']} | {r['cost']:.10g} | "
                     f"{r['compile_s']:.1f} | {r['solve_ms']:.1f} | {r['compile_ratio']:.2f} | "
                     f"{r['solve_ratio']:.3f} | {r['bit_identical_U']} ({r['max_abs_dU']:.1e}) |")
    return "\n".join(lines)


def report_section(result) -> str:
    """The section of RESULTS.md (`run_all.py` includes it from results/scan_unroll.json)."""
    rows = result["rows"]
    u0 = rows[0]["unroll"]
    return "\n".join([
        "## The backward scan's unroll factor", "",
        f"`{result['command']}` (writes `benchmarks/results/scan_unroll.json`), float64, the 2-core CPU (load "
        f"average {', '.join(f'{v:.1f}' for v in result['load_average'])}). Each unroll factor compiles the same "
        "jitted cold solve; the solves are timed round-robin in one process. Ratios are to unroll "
        f"{u0}; \"bit-identical\" compares U with unroll {u0}'s.", "",
        table(rows, u0), "",
        "The library keeps the Gauss-Newton scan unrolled by 8, where it was: the quadrotor's U moves in "
        "the last bits at 4 and at 1, and unroll 1 is slower on the paper's acrobot. The exact-Hessian "
        "scan is unrolled by 1: its stage body holds a Hessian of the dynamics, and unrolled by 8 XLA "
        "compiled it 2 to 3 times as long.", ""])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--unrolls", default="8,1")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    unrolls = [int(v) for v in a.unrolls.split(",")]
    rows = run(unrolls, a.rounds)
    load = [float(v) for v in pathlib.Path("/proc/loadavg").read_text().split()[:3]]
    print(table(rows, unrolls[0]))
    print("load average", load)
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps({"machine": _harness.machine_info(), "load_average": load,
                                                   "command": "python benchmarks/bench_scan_unroll.py --unrolls "
                                                              + a.unrolls, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
