"""Derivatives of a solve taken eagerly (no `jax.jit` around them) against the same
derivatives jitted: a constrained problem and a quaternion-state problem.

    .venv/bin/python benchmarks/bench_eager_derivatives.py [--repeat 7] [--json F]

(writes ``benchmarks/results/bench_eager_derivatives.json`` unless ``--json`` says otherwise).

The cases:
- `constrained_jvp`: `jax.jvp` of the inputs of the unicycle with a round obstacle and a
  final equality (the augmented Lagrangian; its tangent is a dense KKT solve), N = 30, in a
  direction of x0;
- `quadrotor_grad`: `jax.grad` of the cost of the 3D quadrotor's recovery from upside down
  (a unit-quaternion state; the tangent works in local coordinates), N = 20, in x0.

For each: the first eager call after the primal solve has compiled (compiling the
derivative's programs), then eager and jitted calls timed round-robin (medians,
`block_until_ready`). The implicit rule's tangent runs as one jitted program
(jilqr/_adjoint.py), so an eager derivative costs about what a jitted one does.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
from _harness import machine_info, round_robin, write_result  # noqa: E402
from fingerprint import obstacle_unicycle  # noqa: E402

import jilqr  # noqa: E402
from jilqr.systems import quadrotor  # noqa: E402


def cases():
    """{name: (the derivative, its argument, the primal solve at that argument)}."""
    cons, xu, Pu = obstacle_unicycle(jilqr)
    opts_c = jilqr.Options(max_iterations=100)
    Uu = jnp.zeros((30, 2))

    def inputs(x0):
        return jilqr.solve(cons, x0, Uu, Pu, opts_c).U

    def constrained_jvp(x0):
        return jax.jvp(inputs, (x0,), (jnp.asarray([1.0, 0.0, 0.0]),))[1]

    Pq = quadrotor.default_params(jnp.float64)
    xq = jnp.asarray(quadrotor.UPSIDE_DOWN, jnp.float64)
    Uq = quadrotor.initial_inputs(20, Pq)
    opts_q = jilqr.Options(max_iterations=50)

    def cost(x0):
        return jilqr.solve(quadrotor.PROBLEM, x0, Uq, Pq, opts_q).cost

    return {"constrained_jvp": (constrained_jvp, xu, inputs), "quadrotor_grad": (jax.grad(cost), xq, cost)}


# The same script's JSON from commit 2db0af9, before the tangent rule was one jitted program.
BEFORE_JSON = "bench_eager_derivatives_before_2db0af9.json"


def report_section(result: dict, before: dict | None = None) -> str:
    """The RESULTS.md section for `result` (this script's JSON), beside `before` (the same
    script run on an earlier commit) when given."""
    lines = ["## Eager derivatives", "",
             "`python benchmarks/bench_eager_derivatives.py` (writes "
             "`benchmarks/results/bench_eager_derivatives.json`), float64: a derivative of a solve taken "
             "without `jax.jit` around it, against the same derivative jitted (timed round-robin). The first "
             "call comes after the primal solve has compiled.", ""]
    head = "| derivative | first eager call | eager, each | jitted, each | eager / jit |"
    rule = "|---|---:|---:|---:|---:|"
    if before:
        head += " before: first eager call | before: eager, each |"
        rule += "---:|---:|"
    lines += [head, rule]
    for name in ("constrained_jvp", "quadrotor_grad"):
        r = result[name]
        row = (f"| {name} | {r['first_eager_call_s']:.2f} s | {r['eager_ms']:.1f} ms | {r['jit_ms']:.1f} ms "
               f"| {r['eager_over_jit']:.2f} |")
        if before:
            b = before[name]
            row += f" {b['first_eager_call_s']:.2f} s | {b['eager_ms']:.1f} ms |"
        lines.append(row)
    if before:
        lines += ["", "'before': the same script on commit 2db0af9 "
                  f"(`benchmarks/results/{BEFORE_JSON}`), when the implicit "
                  "rule's operations ran one by one in an eager derivative; the rule is now one jitted program "
                  "(`_tangent_program`, jilqr/_adjoint.py)."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--json", default="bench_eager_derivatives.json",
                    help="a file name (written into benchmarks/results/) or a path (default: %(default)s)")
    args = ap.parse_args(argv)
    result = {"machine": machine_info()}
    for name, (derivative, x, primal) in cases().items():
        jax.block_until_ready(primal(x))
        t = time.perf_counter()
        jax.block_until_ready(derivative(x))
        first = time.perf_counter() - t
        rr = round_robin({"eager": derivative, "jit": jax.jit(derivative)}, x, rounds=args.repeat)
        ms = rr.ms()
        result[name] = {"first_eager_call_s": first, "eager_ms": ms["eager"], "jit_ms": ms["jit"],
                        "eager_over_jit": rr.ratio["jit"] ** -1}
        print(f"{name}: first eager call {first:.2f} s; then eager {ms['eager']:.2f} ms, "
              f"jitted {ms['jit']:.2f} ms (eager / jit {result[name]['eager_over_jit']:.2f})")
    print("wrote", write_result(args.json, result))


if __name__ == "__main__":
    main()
