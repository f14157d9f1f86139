"""Input limits and the exact-Hessian option, measured (issue 10).

Sections of the output JSON (``python benchmarks/bench_bounds.py [--quick] [--out F]``):

- ``kernel``: the refactored backward pass (one `_riccati` stage kernel) against the
  backward pass and the cold solve of a baseline commit (default: the last commit before
  the refactor), loaded from git into a package of its own (``jilqr_base``) and timed
  round-robin in this process, on the paper's acrobot.
- ``limits``: ms per iteration of the paper's cold acrobot solve without limits and with
  |u| <= 3, 2, 1 (N = 1000, `Options.paper()`), side by side; and Crocoddyl's
  ``SolverBoxDDP`` on its C++ acrobot with the quadratic cost and the same limits next to
  jilqr on ``acrobot.problem("quadratic")``, when Crocoddyl is installed (``make bench``).
- ``hessian``: Gauss-Newton against ``Options(hessian="exact")``: iterations, ms per
  iteration and total time on (a) the paper's acrobot, (b) the same with |u| <= 2, (c) the
  paper's acrobot at N = 2000, where Gauss-Newton is still far from converged at 200
  iterations.

Times are wall-clock medians after a warm-up call, with `block_until_ready`.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jilqr  # noqa: E402
from jilqr.systems import acrobot  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BASELINE = "a5effad"  # the last commit before the Riccati kernel and the bounds


def _load_baseline(commit: str):
    """The `jilqr` package of `commit`, importable as `jilqr_base` (relative imports inside)."""
    tmp = tempfile.mkdtemp(prefix="jilqr_base_")
    data = subprocess.run(["git", "-C", ROOT, "archive", commit, "jilqr"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", tmp], input=data, check=True)
    os.rename(os.path.join(tmp, "jilqr"), os.path.join(tmp, "jilqr_base"))
    sys.path.insert(0, tmp)
    return importlib.import_module("jilqr_base")


def _round_robin(fns: dict, repeats: int) -> dict:
    """Median wall seconds per call of each fn, timed round-robin after one warm-up each."""
    for f in fns.values():
        jax.block_until_ready(f())
    samples = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(f())
            samples[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in samples.items()}


def kernel(repeats: int, baseline: str) -> dict:
    base = _load_baseline(baseline)
    new_bp = jilqr.backward_pass

    base_lqr = importlib.import_module("jilqr_base._lqr")
    base_acro = importlib.import_module("jilqr_base.systems.acrobot")
    p = acrobot.default_params(jnp.float64)
    prob = acrobot.problem()
    U = 0.3 * jnp.sin(jnp.arange(1000) / 100.0)[:, None]
    X, _ = jilqr.rollout(prob, acrobot.x0(jnp.float64), U, p)
    d = jilqr.derivatives(prob, X, U, p)
    d_base = base.derivatives(base_acro.problem(), X, U, base_acro.default_params(jnp.float64))
    bp_new = jax.jit(lambda d: new_bp(d, 0.0))
    bp_old = jax.jit(lambda d: base_lqr.backward_pass(d, 0.0))
    diff = float(jnp.max(jnp.abs(bp_new(d).K - bp_old(d_base).K)))
    U0 = jnp.zeros((1000, 1))
    new_solve = lambda: jilqr.solve(prob, acrobot.x0(jnp.float64), U0, p, jilqr.Options.paper())  # noqa: E731
    old_solve = lambda: base.solve(base_acro.problem(), base_acro.x0(jnp.float64), U0,  # noqa: E731
                                   base_acro.default_params(jnp.float64), base.Options.paper())
    it_new, it_old = int(new_solve().iterations), int(old_solve().iterations)
    t = _round_robin({"bp_new": lambda: bp_new(d), "bp_old": lambda: bp_old(d_base),
                      "solve_new": new_solve, "solve_old": old_solve}, repeats)
    return {
        "baseline_commit": baseline,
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
    sols = {k: f() for k, f in fns.items()}
    t = _round_robin(fns, repeats)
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
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        import bench_crocoddyl as bc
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
    sol = jax.block_until_ready(bounded(U0, jnp.asarray(-u_max), jnp.asarray(u_max)))
    croc_solve()
    cw, jw = [], []
    for _ in range(repeats):
        w, c_it, c_cost, c_u = croc_solve()
        cw.append(w)
        t = time.perf_counter()
        jax.block_until_ready(bounded(U0, jnp.asarray(-u_max), jnp.asarray(u_max)))
        jw.append(time.perf_counter() - t)
    j_it = int(sol.iterations)
    c_ms = 1e3 * statistics.median(cw) / c_it
    j_ms = 1e3 * statistics.median(jw) / j_it
    return {
        "available": True, "u_max": u_max,
        "problem": "acrobot, quadratic cost (eq. 15, 16); Crocoddyl: its C++ model with its semi-implicit Euler, "
                   "SolverBoxDDP; jilqr: acrobot.problem('quadratic'), Options.paper(), bounds",
        "crocoddyl": {"iterations": c_it, "cost": c_cost, "max_abs_u": c_u, "ms_per_iteration": c_ms,
                      "total_ms": 1e3 * statistics.median(cw)},
        "jilqr": {"iterations": j_it, "cost": float(sol.cost), "status": jilqr.Status.name_of(sol.status),
                  "max_abs_u": float(jnp.max(jnp.abs(sol.U))), "ms_per_iteration": j_ms,
                  "total_ms": 1e3 * statistics.median(jw)},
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
        fns, sols = {}, {}
        for h in ("gauss-newton", "exact"):
            bounded, free = _acrobot_solver(N, jilqr.Options.paper(hessian=h))
            if u_max is None:
                fns[h] = (lambda free: lambda: free(U0))(free)
            else:
                fns[h] = (lambda b: lambda: b(U0, jnp.asarray(-u_max), jnp.asarray(u_max)))(bounded)
            sols[h] = fns[h]()
        t = _round_robin(fns, repeats)
        out[name] = {
            h: {"iterations": int(s.iterations), "status": jilqr.Status.name_of(s.status), "cost": float(s.cost),
                "goal_error": float(acrobot.position_error(s.X[-1])), "total_ms": 1e3 * t[h],
                "ms_per_iteration": 1e3 * t[h] / int(s.iterations)}
            for h, s in sols.items()
        }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--only", default="kernel,limits,hessian")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "bench_bounds.json"))
    args = ap.parse_args(argv)
    repeats = 3 if args.quick else 7
    res = {}
    for part in args.only.split(","):
        print(f"== {part}", file=sys.stderr)
        res[part] = {"kernel": lambda: kernel(repeats, args.baseline), "limits": lambda: limits(repeats),
                     "hessian": lambda: hessian(max(2, repeats // 2))}[part]()
        print(json.dumps(res[part], indent=1), file=sys.stderr)
    from _common import machine_info

    res["machine"] = machine_info()
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
