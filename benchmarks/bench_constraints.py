"""Constrained problems (docs/constraints.md): the adaptive augmented Lagrangian against the trajax-style
schedule (one penalty, x10 after every outer iteration unconditionally, 5 outer iterations),
in the same run: outer and inner iterations, final violation, cost and solve time.

    python benchmarks/bench_constraints.py [--quick] [--out benchmarks/results/bench_constraints.json]

Public API only. Every problem is float64; the violation is that of the returned inputs'
own rollout.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _harness import write_result  # noqa: E402

import jilqr  # noqa: E402
from jilqr.systems import acrobot, unicycle  # noqa: E402

# ----------------------------------------------------------------------------- problems

DT = 0.1


def pm_f(x, u, p):
    return jnp.concatenate([x[:2] + DT * x[2:], x[2:] + DT * u])


def pm_l(x, u, p):
    return 0.5 * DT * jnp.sum(u * u) + 0.05 * DT * jnp.sum(x[2:] ** 2)


def pm_lf(x, p):
    return 0.0 * jnp.sum(x)


def pm_ineq(x, u, p):
    d = x[:2] - p["obstacle"]
    return jnp.concatenate([(p["radius"] ** 2 - d @ d)[None], u - 3.0, -u - 3.0])


def pm_feq(x, p):
    return x - p["goal"]


POINT_MASS = jilqr.Problem(pm_f, pm_l, pm_lf, inequality=pm_ineq, final_equality=pm_feq)


def uni_l(x, u, p):
    return 0.5 * DT * jnp.sum(u * u)


def uni_lf(x, p):
    return 0.0 * jnp.sum(x)


def uni_ineq(x, u, p):
    d = x[None, :2] - p["centers"]
    obstacles = p["radii"] ** 2 - jnp.sum(d * d, axis=1)
    return jnp.concatenate([obstacles, u - p["u_max"], -u - p["u_max"]])


def uni_feq(x, p):
    return x - p["goal"]


def uni_params():
    d = {"centers": jnp.array([[1.0, 0.1], [2.0, -0.2]]), "radii": jnp.array([0.35, 0.3]),
         "u_max": jnp.array([1.5, 3.0]), "goal": jnp.array([3.0, 0.0, 0.0])}
    return {**d, "model": unicycle.default_params(jnp.float64).model}


def _uni_dyn(x, u, p):
    return unicycle.dynamics(x, u, unicycle.Params(p["model"], None))


UNICYCLE = jilqr.Problem(_uni_dyn, uni_l, uni_lf, inequality=uni_ineq, final_equality=uni_feq)


def acro_feq(x, p):
    return acrobot.state_error(x, p.cost.x_des)


def acro_ineq(x, u, p):  # joint limit |q2| <= 2.5
    return jnp.stack([x[1] - 2.5, -x[1] - 2.5])


ACROBOT = jilqr.Problem(acrobot.dynamics, acrobot.running_cost, acrobot.final_cost, inequality=acro_ineq,
                        final_equality=acro_feq)


def cases(quick: bool):
    out = []
    out.append(("point mass, obstacle + input limits + x_N = goal (N=25)", POINT_MASS, jnp.zeros(4),
                jnp.zeros((25, 2)), {"obstacle": jnp.array([1.0, 0.15]), "radius": jnp.asarray(0.4),
                                     "goal": jnp.array([2.0, 0.3, 0.0, 0.0])}))
    out.append(("unicycle, 2 obstacles + input limits + x_N = goal (N=40)", UNICYCLE, jnp.zeros(3),
                jnp.zeros((40, 2)), uni_params()))
    if not quick:
        N = 150
        params = acrobot.default_params(jnp.float64)
        x0 = acrobot.x0(jnp.float64)
        U_ref = 3.0 * jnp.sin(jnp.linspace(0.0, 6.0, N))[:, None]
        X_ref, _ = jilqr.rollout(acrobot.SMOOTH_ABS, x0, U_ref, params)
        params = params._replace(cost=params.cost._replace(x_des=X_ref[-1]))
        out.append((f"acrobot, abs(q2) <= 2.5 + x_N = x_goal (N={N})", ACROBOT, x0, jnp.zeros((N, 1)), params))
    return out


def violation(problem, x0, U, params):
    X, cost = jilqr.rollout(problem, x0, U, params)
    v = jilqr.constraint_values(problem, X, U, params)
    parts = [np.maximum(np.asarray(v.inequality).ravel(), 0), np.abs(np.asarray(v.equality).ravel()),
             np.maximum(np.asarray(v.final_inequality), 0), np.abs(np.asarray(v.final_equality))]
    return float(max([0.0] + [p.max() for p in parts if p.size])), float(cost)


def run(quick: bool = False, repeat: int = 3):
    rows = []
    schedules = {"adaptive": jilqr.ALOptions(), "adaptive, inner_tol 1e-2": jilqr.ALOptions(inner_tol=1e-2),
                 "adaptive, inner_tol 1e-3": jilqr.ALOptions(inner_tol=1e-3),
                 "adaptive, gauss-newton": jilqr.ALOptions(hessian="gauss-newton"), "lean": jilqr.ALOptions.lean(),
                 "trajax": jilqr.ALOptions.trajax()}
    for name, problem, x0, U0, params in cases(quick):
        for label, al in schedules.items():
            opts = jilqr.Options(tol=1e-8, max_iterations=200, constraints=al)
            t = time.perf_counter()
            sol = jilqr.solve(problem, x0, U0, params, opts)
            jax.block_until_ready(sol.U)
            first = time.perf_counter() - t
            times = []
            for _ in range(repeat):
                t = time.perf_counter()
                jax.block_until_ready(jilqr.solve(problem, x0, U0, params, opts).U)
                times.append(time.perf_counter() - t)
            viol, cost = violation(problem, x0, sol.U, params)
            rows.append({"problem": name, "schedule": label, "status": jilqr.Status.name_of(sol.status),
                         "outer": int(sol.constraints.outer_iterations),
                         "inner": int(sol.constraints.inner_iterations), "violation": viol, "cost": cost,
                         "solve_s": float(np.median(times)), "compile_s": first - float(np.median(times))})
            print(rows[-1], flush=True)
    return rows


def mpc_warm(steps: int = 15, al: jilqr.ALOptions | None = None):
    """Inner iLQR iterations per MPC step of the point mass (obstacle, input limits, exact
    goal), multipliers and penalties carried and shifted between steps."""
    params = {"obstacle": jnp.array([1.0, 0.15]), "radius": jnp.asarray(0.4), "goal": jnp.array([2.0, 0.3, 0.0, 0.0])}
    solver = jilqr.Options(tol=1e-8, max_iterations=200, constraints=al or jilqr.ALOptions())
    opts = jilqr.mpc.MPCOptions(solver=solver, max_steps=steps)
    res = jilqr.mpc.run(POINT_MASS, jnp.zeros(4), jnp.zeros((25, 2)), params, options=opts)
    it = np.asarray(res.log.iterations)[:steps]
    status = [jilqr.Status.name_of(s) for s in np.asarray(res.log.status)[:steps]]
    out = {"steps": steps, "inner_iterations": it.tolist(), "total": int(it.sum()), "cold": int(it[0]),
           "warm_median": float(np.median(it[1:])), "warm_max": int(it[1:].max()), "status": status}
    print(out, flush=True)
    return out


def table(rows) -> str:
    lines = ["| problem | schedule | status | outer | inner | violation | cost | solve (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['schedule']} | {r['status']} | {r['outer']} | {r['inner']} | "
                     f"{r['violation']:.1e} | {r['cost']:.6g} | {r['solve_s']:.3f} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="bench_constraints.json",
                    help="a file name (written into benchmarks/results/) or a path (default: %(default)s)")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rows = run(args.quick)
    mpc = {"adaptive": mpc_warm(), "lean": mpc_warm(al=jilqr.ALOptions.lean())}
    write_result(args.out, {"rows": rows, "mpc": mpc})
    print(table(rows))


if __name__ == "__main__":
    main()
