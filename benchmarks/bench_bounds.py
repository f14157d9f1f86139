"""Input limits and the exact-Hessian option, measured (docs/design.md, "Input bounds").

Sections of the output JSON (``python benchmarks/bench_bounds.py [--quick] [--out F]``,
default ``benchmarks/results/bench_bounds.json``):

- ``kernel``: the backward pass and the cold solve of this checkout against those of an
  older copy of the package, given with ``--old-package NAME``, timed round-robin in this
  process, on the paper's acrobot. The old copy is the user's to provide, under a package
  name of its own, on ``PYTHONPATH``; e.g. for commit a5effad, the last one before the
  one-kernel Riccati refactor and the bounds (the package uses relative imports inside, so
  it imports under another name):

      mkdir -p /tmp/old && git archive a5effad jilqr | tar -x -C /tmp/old && mv /tmp/old/jilqr /tmp/old/jilqr_old
      PYTHONPATH=/tmp/old python benchmarks/bench_bounds.py --old-package jilqr_old

  Without ``--old-package`` this section is skipped.
- ``limits``: ms per iteration of the paper's cold acrobot solve without limits and with
  |u| <= 3, 2, 1 (N = 1000, `Options.paper()`), side by side; and Crocoddyl's
  ``SolverBoxDDP`` on its C++ acrobot with the quadratic cost and the same limits next to
  jilqr on ``acrobot.problem("quadratic")``, when Crocoddyl is installed (``make bench``).
- ``hessian``: Gauss-Newton against ``Options(hessian="exact")``: iterations, ms per
  iteration and total time on (a) the paper's acrobot, (b) the same with |u| <= 2, (c) the
  paper's acrobot at N = 2000, where Gauss-Newton is still far from converged at 200
  iterations.

Times are wall-clock medians after a warm-up call, with `block_until_ready`
(`_harness.round_robin`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _harness import round_robin, write_result  # noqa: E402

import jilqr  # noqa: E402
from jilqr.systems import acrobot  # noqa: E402

# Where an older copy of the package kept what `kernel` compares: (module inside the
# package, name), first match wins: `jilqr.parts`, or the top level of the commits before it.
# Only public names: a copy older than both cannot be compared.
OLD_API = {
    "derivatives": (("parts", "derivatives"), ("", "derivatives")),
    "backward_pass": (("parts", "backward_pass"), ("", "backward_pass")),
}


def _old(package: str, what: str):
    """`what` (a key of OLD_API) from the old copy of the package named `package`."""
    for module, name in OLD_API[what]:
        try:
            m = importlib.import_module(f"{package}.{module}" if module else package)
        except ImportError:
            continue
        if hasattr(m, name):
            return getattr(m, name)
    raise AttributeError(f"{package} has no {what} (looked in {OLD_API[what]})")


def kernel(repeats: int, old_package: str) -> dict:
    base = importlib.import_module(old_package)
    base_derivatives = _old(old_package, "derivatives")
    base_backward_pass = _old(old_package, "backward_pass")
    base_acro = importlib.import_module(f"{old_package}.systems.acrobot")
    new_bp = jilqr.parts.backward_pass

    p = acrobot.default_params(jnp.float64)
    prob = acrobot.problem()
    U = 0.3 * jnp.sin(jnp.arange(1000) / 100.0)[:, None]
    X, _ = jilqr.rollout(prob, acrobot.x0(jnp.float64), U, p)
    d = jilqr.parts.derivatives(prob, X, U, p)
    d_base = base_derivatives(base_acro.problem(), X, U, base_acro.default_params(jnp.float64))
    bp_new = jax.jit(lambda d: new_bp(d, 0.0))
    bp_old = jax.jit(lambda d: base_backward_pass(d, 0.0))
    diff = float(jnp.max(jnp.abs(bp_new(d).K - bp_old(d_base).K)))
    U0 = jnp.zeros((1000, 1))
    new_solve = lambda: jilqr.solve(prob, acrobot.x0(jnp.float64), U0, p, jilqr.Options.paper())  # noqa: E731
    old_solve = lambda: base.solve(base_acro.problem(), base_acro.x0(jnp.float64), U0,  # noqa: E731
                                   base_acro.default_params(jnp.float64), base.Options.paper())
    rr = round_robin({"bp_new": lambda: bp_new(d), "bp_old": lambda: bp_old(d_base),
                      "solve_new": new_solve, "solve_old": old_solve}, rounds=repeats)
    t = rr.median
    it_new, it_old = int(rr.outputs["solve_new"].iterations), int(rr.outputs["solve_old"].iterations)
    return {
        "old_package": old_package,
        "old_package_path": getattr(base, "__file__", None),
        "max_abs_K_difference": diff,
        "backward_pass_ms": {"new": 1e3 * t["bp_new"], "baseline": 1e3 * t["bp_old"],
                             "ratio_new_over_baseline": t["bp_new"] / t["bp_old"]},
        "cold_solve": {"iterations_new": it_new, "iterations_baseline": it_old,
                       "ms_per_iteration_new": 1e3 * t["solve_new"] / it_new,
                       "ms_per_iteration_baseline": 1e3 * t["solve_old"] / it_old,
                       "ratio_new_over_baseline": (t["solve_new"] / it_new) / (t["solve_old"] / it_old)},
    }


def _acrobot_solver(N: int, options, cost="smooth-abs"):
    prob = acrobot.problem(cost)
    p = acrobot.default_params(jnp.float64)
    x0 = acrobot.x0(jnp.float64)
    f = jax.jit(lambda U0, lo, hi: jilqr.solve(prob, x0, U0, p, options, bounds=(lo, hi)))
    g = jax.jit(lambda U0: jilqr.solve(prob, x0, U0, p, options))
    return f, g


def limits(repeats: int, u_maxes=(3.0, 2.0, 1.0)) -> dict:
    N = 1000
    bounded, free = _acrobot_solver(N, jilqr.Options.paper())
    U0 = jnp.zeros((N, 1))
    fns = {"unlimited": lambda: free(U0)}
    for a in u_maxes:
        fns[f"u_max={a:g}"] = (lambda a: lambda: bounded(U0, jnp.asarray(-a), jnp.asarray(a)))(a)
    rr = round_robin(fns, rounds=repeats)
    t, sols = rr.median, rr.outputs
    rows = {}
    for k, s in sols.items():
        it = int(s.iterations)
        rows[k] = {"iterations": it, "status": jilqr.Status.name_of(s.status), "cost": float(s.cost),
                   "max_abs_u": float(jnp.max(jnp.abs(s.U))),
                   "goal_error": float(acrobot.position_error(s.X[-1])),
                   "total_ms": 1e3 * t[k], "ms_per_iteration": 1e3 * t[k] / it}
    return {"problem": "acrobot, smooth-abs cost, N = 1000, Options.paper(), float64", "rows": rows,
            "crocoddyl": _crocoddyl_box(repeats)}


def _crocoddyl_box(repeats: int, u_max: float = 2.0) -> dict:
    try:
        import bench_crocoddyl as bc  # benchmarks/, beside this script
        crocoddyl, pinocchio = bc._require_crocoddyl()
    except Exception as e:  # noqa: BLE001  (not installed: say so)
        return {"available": False, "reason": f"{type(e).__name__}: {e}"}
    N = 1000

    def make():
        problem, *_ = bc._cpp_problem(crocoddyl, pinocchio, N, "quadratic")
        for m in list(problem.runningModels):
            m.u_lb = np.array([-u_max])
            m.u_ub = np.array([u_max])
        return problem

    def croc_solve():
        problem = make()
        s = crocoddyl.SolverBoxDDP(problem)
        xs = [np.zeros(4) for _ in range(N + 1)]
        us = [np.zeros(1) for _ in range(N)]
        t = time.perf_counter()
        s.solve(xs, us, 200, True, 1e-9)
        return time.perf_counter() - t, int(s.iter) + 1, float(s.cost), float(np.max(np.abs(np.asarray(s.us))))

    bounded, _ = _acrobot_solver(N, jilqr.Options.paper(), cost="quadratic")
    U0 = jnp.zeros((N, 1))

    def jilqr_solve():
        t = time.perf_counter()
        sol = jax.block_until_ready(bounded(U0, jnp.asarray(-u_max), jnp.asarray(u_max)))
        return time.perf_counter() - t, sol

    # both time themselves: Crocoddyl's problem set-up stays out of its time
    rr = round_robin({"crocoddyl": croc_solve, "jilqr": jilqr_solve}, rounds=repeats, self_timed=True)
    sol = rr.outputs["jilqr"][1]
    c_it, c_cost, c_u = rr.extras["crocoddyl"][-1]
    j_it = int(sol.iterations)
    c_ms = 1e3 * rr.median["crocoddyl"] / c_it
    j_ms = 1e3 * rr.median["jilqr"] / j_it
    return {
        "available": True, "u_max": u_max,
        "problem": "acrobot, quadratic cost (eq. 15, 16); Crocoddyl: its C++ model with its semi-implicit Euler, "
                   "SolverBoxDDP; jilqr: acrobot.problem('quadratic'), Options.paper(), bounds",
        "crocoddyl": {"iterations": c_it, "cost": c_cost, "max_abs_u": c_u, "ms_per_iteration": c_ms,
                      "total_ms": 1e3 * rr.median["crocoddyl"]},
        "jilqr": {"iterations": j_it, "cost": float(sol.cost), "status": jilqr.Status.name_of(sol.status),
                  "max_abs_u": float(jnp.max(jnp.abs(sol.U))), "ms_per_iteration": j_ms,
                  "total_ms": 1e3 * rr.median["jilqr"]},
        "crocoddyl_over_jilqr_ms_per_iteration": c_ms / j_ms,
    }


def hessian(repeats: int) -> dict:
    cases = {
        "acrobot N=1000": (1000, None),
        "acrobot N=1000, |u|<=2": (1000, 2.0),
        "acrobot N=2000": (2000, None),
    }
    out = {}
    for name, (N, u_max) in cases.items():
        U0 = jnp.zeros((N, 1))
        fns = {}
        for h in ("gauss-newton", "exact"):
            bounded, free = _acrobot_solver(N, jilqr.Options.paper(hessian=h))
            if u_max is None:
                fns[h] = (lambda free: lambda: free(U0))(free)
            else:
                fns[h] = (lambda b: lambda: b(U0, jnp.asarray(-u_max), jnp.asarray(u_max)))(bounded)
        rr = round_robin(fns, rounds=repeats)
        t, sols = rr.median, rr.outputs
        out[name] = {
            h: {"iterations": int(s.iterations), "status": jilqr.Status.name_of(s.status), "cost": float(s.cost),
                "goal_error": float(acrobot.position_error(s.X[-1])), "total_ms": 1e3 * t[h],
                "ms_per_iteration": 1e3 * t[h] / int(s.iterations)}
            for h, s in sols.items()
        }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 epilog="--old-package: see the module docstring for how to provide the old copy")
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--old-package", default=None, metavar="NAME",
                    help="an older copy of jilqr, importable as NAME (on PYTHONPATH), for the kernel section")
    ap.add_argument("--only", default=None,
                    help="comma-separated sections (default: kernel,limits,hessian; kernel only with --old-package)")
    ap.add_argument("--out", default="bench_bounds.json",
                    help="a file name (written into benchmarks/results/) or a path (default: %(default)s)")
    args = ap.parse_args(argv)
    parts = (args.only or ("kernel,limits,hessian" if args.old_package else "limits,hessian")).split(",")
    if "kernel" in parts and not args.old_package:
        ap.error("the kernel section needs --old-package NAME (see the module docstring)")
    repeats = 3 if args.quick else 7
    res = {}
    for part in parts:
        print(f"== {part}", file=sys.stderr)
        res[part] = {"kernel": lambda: kernel(repeats, args.old_package), "limits": lambda: limits(repeats),
                     "hessian": lambda: hessian(max(2, repeats // 2))}[part]()
        print(json.dumps(res[part], indent=1), file=sys.stderr)
    path = write_result(args.out, res)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
