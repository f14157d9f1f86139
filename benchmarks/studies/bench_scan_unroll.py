"""The backward scan's unroll factor: compile time against run time, Gauss-Newton and
``Options(hessian="exact")``.

1. **The backward pass alone** (`jilqr.parts.backward_pass(d, mu, unroll=u)`, with
   ``second_order=(jilqr.parts.dynamics_curvature(...), jilqr.parts.curvature_points(...))``
   for the exact one), jitted at each unroll factor, at the cold start's derivatives:
   compile seconds, milliseconds per call (round-robin in one process: warm-up,
   interleaved rounds, `block_until_ready`), and whether the gains are bit-identical to the
   first factor's.
2. **Whole solves against an older copy of the library** (``--old-package``, e.g. the commit
   before a change of the unroll factors), the same jitted cold solves side by side:
   compile seconds, milliseconds per solve, and how far U moved.

       git archive <commit> jilqr | tar -x -C /tmp/old && mv /tmp/old/jilqr /tmp/old/jilqr_old
       PYTHONPATH=/tmp/old python benchmarks/studies/bench_scan_unroll.py --old-package jilqr_old \\
           --out benchmarks/studies/results/scan_unroll.json

Problems, cold: the paper's acrobot (`Options.paper()`, N = 1000, flat, one input), the
unicycle (flat, two inputs) and the 3D quadrotor (a unit-quaternion state, four inputs),
the latter also within its thrust limits (`System.input_bounds`, the box-QP gains), each
at its system's horizon.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # benchmarks/: _harness
import _harness  # noqa: E402

import jilqr  # noqa: E402
import jilqr.systems  # noqa: E402

HESSIANS = ("gauss-newton", "exact")


def _cases(jl):
    """{name: (problem, x0, U0, params, options, bounds)}, cold starts."""
    systems = importlib.import_module(jl.__name__ + ".systems")
    out = {}
    for name, N, opts, bounded in (("acrobot", 1000, jl.Options.paper(), False),
                                   ("unicycle", None, jl.Options(), False),
                                   ("quadrotor", None, jl.Options(), False), ("quadrotor", None, jl.Options(), True)):
        s = systems.get(name)
        N = s.horizon if N is None else N
        p = s.default_params()
        U0 = s.initial_inputs(N, p)
        label = f"{name} N={N} m={U0.shape[-1]}" + (", bounded" if bounded else "")
        out[label] = (s.problem(), s.initial_state(), U0, p, opts, s.input_bounds if bounded else None)
    return out


def _backward(prob, p, hessian, bounds, u):
    """The backward pass at (d, X, U) through `jilqr.parts`, unrolled by u: Gauss-Newton or
    exact, with the step's limits at U where `bounds` are given."""
    parts = jilqr.parts

    def fn(d, X, U):
        so = None
        if hessian == "exact":
            so = (parts.dynamics_curvature(prob, p, X.shape[-1]), parts.curvature_points(prob, X, U))
        db = None if bounds is None else tuple(jnp.broadcast_to(jnp.asarray(b, U.dtype), U.shape) - U for b in bounds)
        return parts.backward_pass(d, 1e-6, bounds=db, second_order=so, unroll=u)

    return fn


def backward_rows(unrolls, rounds):
    compiled, args, compile_s = {}, {}, {}
    for name, (prob, x0, U0, p, _, bounds) in _cases(jilqr).items():
        X, _ = jilqr.rollout(prob, x0, U0, p)
        d = jax.jit(lambda X, U, prob=prob, p=p: jilqr.parts.derivatives(prob, X, U, p))(X, U0)
        for hessian in HESSIANS if bounds is None else HESSIANS[:1]:
            for u in unrolls:
                key = (name, hessian, u)
                args[key] = (d, X, U0)
                compiled[key], compile_s[key] = _harness.compiled(_backward(prob, p, hessian, bounds, u), *args[key])
                print(f"  compiled backward pass {key}: {compile_s[key]:.1f} s", flush=True)
    rr = _harness.round_robin({k: (lambda k=k: compiled[k](*args[k])) for k in compiled}, rounds=rounds, warmup=1)
    rows = []
    for (name, hessian, u) in compiled:
        k, k0 = (name, hessian, u), (name, hessian, unrolls[0])
        same = all(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True) for a, b in
                   zip(jax.tree.leaves(rr.outputs[k]), jax.tree.leaves(rr.outputs[k0]), strict=True))
        rows.append({"problem": name, "hessian": hessian, "unroll": u, "compile_s": compile_s[k],
                     "ms": 1e3 * rr.median[k], "compile_ratio": compile_s[k] / compile_s[k0],
                     "ms_ratio": rr.median[k] / rr.median[k0], "bit_identical": same})
    return rows


def solve_rows(old_package, rounds):
    old = importlib.import_module(old_package)
    importlib.import_module(old_package + ".systems")
    compiled, args, compile_s = {}, {}, {}
    for label, jl in (("old", old), ("new", jilqr)):
        for name, (prob, x0, U0, p, opts, bounds) in _cases(jl).items():
            for hessian in HESSIANS if bounds is None else HESSIANS[:1]:
                key = (name, hessian, label)
                o = opts.replace(hessian=hessian)
                compiled[key], compile_s[key] = _harness.compiled(
                    lambda x0, U0, p, jl=jl, prob=prob, o=o, b=bounds: jl.solve(prob, x0, U0, p, o, bounds=b),
                    x0, U0, p)
                args[key] = (x0, U0, p)
                print(f"  compiled solve {key}: {compile_s[key]:.1f} s", flush=True)
    rr = _harness.round_robin({k: (lambda k=k: compiled[k](*args[k])) for k in compiled}, rounds=rounds, warmup=1)
    rows = []
    for (name, hessian, label) in compiled:
        if label == "old":
            continue
        new, ref = rr.outputs[(name, hessian, "new")], rr.outputs[(name, hessian, "old")]
        kn, ko = (name, hessian, "new"), (name, hessian, "old")
        rows.append({"problem": name, "hessian": hessian, "iterations_old": int(ref.iterations),
                     "iterations_new": int(new.iterations), "cost_old": float(ref.cost), "cost_new": float(new.cost),
                     "compile_s_old": compile_s[ko], "compile_s_new": compile_s[kn],
                     "ms_old": 1e3 * rr.median[ko], "ms_new": 1e3 * rr.median[kn],
                     "bit_identical_U": bool(np.array_equal(np.asarray(new.U), np.asarray(ref.U))),
                     "max_abs_dU": float(jnp.max(jnp.abs(new.U - ref.U)))})
    return rows


def report_section(result) -> str:
    """The study's tables in Markdown (printed by `main`)."""
    rows = result["backward"]
    u0 = rows[0]["unroll"]
    lines = ["## The backward scan's unroll factor", "",
             f"`{result['command']}` (writes `benchmarks/studies/results/scan_unroll.json`), float64, the 2-core CPU "
             f"(load average {', '.join(f'{v:.1f}' for v in result['load_average'])}), round-robin in one process.",
             "", f"**The backward pass alone**, jitted, at the cold start's derivatives (ratios to unroll {u0}; "
             f"\"bit-identical\": the gains and expected reductions equal unroll {u0}'s):", "",
             f"| problem | Hessian | unroll | compile s | ms per call | compile / unroll {u0} | "
             f"time / unroll {u0} | bit-identical |", "|---|---|---:|---:|---:|---:|---:|---|"]
    lines += [f"| {r['problem']} | {r['hessian']} | {r['unroll']} | {r['compile_s']:.1f} | {r['ms']:.3f} | "
              f"{r['compile_ratio']:.2f} | {r['ms_ratio']:.3f} | {r['bit_identical']} |" for r in rows]
    if result.get("solve"):
        lines += ["", f"**Whole cold solves, this library against `{result['old_package']}`** (an earlier "
                  "commit, which unrolled every backward scan by 8):", "",
                  "| problem | Hessian | iterations old / new | cost old / new | compile s old / new | "
                  "ms per solve old / new | U bit-identical (max abs dU) |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['problem']} | {r['hessian']} | {r['iterations_old']} / {r['iterations_new']} | "
                  f"{r['cost_old']:.10g} / {r['cost_new']:.10g} | "
                  f"{r['compile_s_old']:.1f} / {r['compile_s_new']:.1f} | "
                  f"{r['ms_old']:.1f} / {r['ms_new']:.1f} | {r['bit_identical_U']} ({r['max_abs_dU']:.1e}) |"
                  for r in result["solve"]]
    lines += ["", "The acrobot's Gauss-Newton solves are the same program on both sides (one input: unrolled by "
              "8 on both): their compile seconds show how much one compilation varies.", "",
              "The library unrolls the backward scan by 8 only for one input without the exact term "
              "(docs/design.md, \"Exact second order\"), where the small closed-form body gains from it; a Cholesky, a "
              "box QP or a Hessian of the dynamics per stage gains nothing, and XLA compiles every unrolled "
              "copy.", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--unrolls", default="8,4,1")
    ap.add_argument("--old-package", default=None, help="an older copy of jilqr on PYTHONPATH, for whole solves")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    unrolls = [int(v) for v in a.unrolls.split(",")]
    result = {"backward": backward_rows(unrolls, a.rounds)}
    if a.old_package:
        result["solve"] = solve_rows(a.old_package, a.rounds)
        result["old_package"] = a.old_package
    result["load_average"] = [float(v) for v in pathlib.Path("/proc/loadavg").read_text().split()[:3]]
    cmd = "python benchmarks/studies/bench_scan_unroll.py --unrolls " + a.unrolls
    if a.old_package:
        cmd = "PYTHONPATH=/tmp/old " + cmd + " --old-package " + a.old_package
    result.update({"stamp": _harness.stamp(cmd), "machine": _harness.machine_info(), "command": cmd})
    print(report_section(result))
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
