"""Where an MJX solve's compile time goes: gymnasium's reacher (N = 50, ctrlrange as bounds,
the MJX backend), trace and XLA compile of one jitted `jilqr.solve`, per line search and
derivative choice.

    python benchmarks/studies/mjx_compile.py [--backend mjx] [--derivatives autodiff fd]
        [--line-search parallel sequential]

Each combination runs in a fresh subprocess (nothing cached between them) and prints trace
and compile seconds, iterations and the final cost. ``--pieces`` instead compiles the parts
on their own: MJX's accelerations over the 50 stages (vmap), their `jax.jacfwd`, and the
uses of the dynamics inside one solve's program. Cited by docs/guide/mujoco.md.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time


def _reacher(backend: str):
    """(jax, jnp, jilqr, gymnasium's reacher on `backend`), float64; imported here, in the
    subprocess that measures."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import gymnasium
    import jax.numpy as jnp

    import jilqr
    import jilqr.mujoco as jm

    path = os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", "reacher.xml")
    return jax, jnp, jilqr, jm.load(path, backend=backend)


def one(backend: str, derivatives: str, line_search: str) -> dict:
    jax, jnp, jilqr, model = _reacher(backend)
    target = jnp.array([0.1, -0.1, 0.01])

    def running(x, u, p):
        return jnp.sum((model.body_position(x, "fingertip") - target) ** 2) + 1e-3 * jnp.sum(u * u)

    def final(x, p):
        return 100 * jnp.sum((model.body_position(x, "fingertip") - target) ** 2)

    problem = model.problem(running, final, derivatives=derivatives)
    options = jilqr.Options(line_search=line_search)
    bounds = model.ctrl_bounds()
    solve = jax.jit(lambda x0: jilqr.solve(problem, x0, jnp.zeros((50, model.nu)), None, options, bounds=bounds))
    x0 = model.state()
    t = time.perf_counter()
    lowered = solve.lower(x0)
    trace = time.perf_counter() - t
    t = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t
    sol = jax.block_until_ready(compiled(x0))
    return {"backend": backend, "derivatives": derivatives, "line_search": line_search, "trace_s": trace,
            "compile_s": compile_s, "iterations": int(sol.iterations), "status": sol.status_name,
            "cost": float(sol.cost)}


def pieces() -> list[dict]:
    """Trace and compile seconds of the dynamics alone, and how often a solve's program holds them."""
    jax, jnp, jilqr, model = _reacher("mjx")
    X = jnp.tile(model.state(), (50, 1))
    U = jnp.zeros((50, model.nu))
    out = []
    for name, f in [("step, vmap over 50 stages", jax.vmap(model.step)),
                    ("jacfwd of step, vmap over 50 stages", jax.vmap(jax.jacfwd(model.step, (0, 1)))),
                    ("rollout (scan of step)", lambda X, U: jax.lax.scan(lambda x, u: (model.step(x, u),) * 2,
                                                                         X[0], U)[1])]:
        t = time.perf_counter()
        lowered = jax.jit(f).lower(X, U)
        trace = time.perf_counter() - t
        t = time.perf_counter()
        lowered.compile()
        out.append({"piece": name, "trace_s": trace, "compile_s": time.perf_counter() - t})
        print(json.dumps(out[-1]), flush=True)
    problem = model.problem(lambda x, u, p: jnp.sum(u * u), lambda x, p: jnp.sum(x * x))
    text = jax.jit(lambda x0: jilqr.solve(problem, x0, U, None, jilqr.Options())).lower(X[0]).as_text()
    out.append({"piece": "uses of MJX's forward in one default solve", "count": text.count("call @_qacc")})
    print(json.dumps(out[-1]), flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="mjx", choices=("mjx", "rigid"))
    ap.add_argument("--derivatives", nargs="+", default=["autodiff", "fd"])
    ap.add_argument("--line-search", nargs="+", default=["parallel", "sequential"])
    ap.add_argument("--pieces", action="store_true", help="the dynamics' own compile times instead")
    ap.add_argument("--one", nargs=3, metavar=("BACKEND", "DERIVATIVES", "LINE_SEARCH"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one:
        print(json.dumps(one(*a.one)))
        return
    if a.pieces:
        pieces()
        return
    for d, ls in itertools.product(a.derivatives, a.line_search):
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--one", a.backend, d, ls],
                             capture_output=True, text=True)
        lines = [x for x in out.stdout.splitlines() if x.startswith("{")]
        print(lines[-1] if lines else out.stderr[-1000:], flush=True)


if __name__ == "__main__":
    main()
