"""Multiple against single shooting from infeasible starts (and Crocoddyl's FDDP, if installed).

Problems and starts (every X[0] is the problem's own initial state):

- the paper's acrobot (smooth-abs costs, Euler, dt 0.005) at N = 1000 and 2000, from the
  straight-line swing: theta1 from 0 to pi, theta2 = 0, rates from the slope;
- the cart-pole (jilqr.systems.cartpole, N = 60): a straight line from x0 to the upright;
- the 3D quadrotor (jilqr.systems.quadrotor, N = 80): from upside down to hover, the
  attitude along the geodesic, the rates from its slope.

For each: ``Options.paper(tol=1e-7)`` with ``shooting="multiple"`` through `jilqr.solve_from`
from the line, ``shooting="single"`` through `jilqr.solve_from` from the same line (the
line is then only the first linearisation), and the cold single-shooting `jilqr.solve` from
zero inputs. Reported: iterations, status, ms per iteration (round-robin medians after a
warm-up, `_harness.round_robin`), final cost, the largest gap of the returned iterate
(measured), the rollout error of X, and the gradient of the single-shooting cost at U, also
relative to its value at the start.

Crocoddyl (``bench`` extra): ``SolverFDDP`` on bench_crocoddyl's ``cpp_quadratic`` acrobot
(pinocchio model, Crocoddyl's semi-implicit Euler, the quadratic costs of eq. 15, 16) from
the same line with ``is_feasible=False``, beside jilqr on ``acrobot.problem("quadratic")``
with multiple shooting (their integrators differ, so iterations are comparable only
roughly; time per iteration is).

Usage: ``python benchmarks/bench_shooting.py [--quick] [--out results.json]``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(pathlib.Path(__file__).parent))

import _harness  # noqa: E402

import jilqr  # noqa: E402
from jilqr.manifolds import quaternion_exp, quaternion_log  # noqa: E402
from jilqr.systems import acrobot, cartpole, quadrotor  # noqa: E402

rollout = jilqr.rollout


def gaps(problem, X, U, params):
    """The gaps ``difference(X[i+1], f(X[i], U[i]))`` of an iterate, from the public Problem."""
    pred = jax.vmap(lambda x, u, t: problem.f(x, u, t, params))(X[:-1], U, jnp.arange(U.shape[0]))
    return jax.vmap(problem.difference)(X[1:], pred)


def acrobot_line(N):
    T = N * acrobot.DT
    s = jnp.linspace(0.0, 1.0, N + 1)
    X = jnp.stack([jnp.pi * s, 0 * s, jnp.full_like(s, jnp.pi / T), 0 * s], axis=1)
    return X.at[0].set(acrobot.x0(jnp.float64)), jnp.zeros((N, 1))


def cartpole_line(N):
    x0 = jnp.zeros(4)
    goal = jnp.asarray(cartpole.X_GOAL)
    s = jnp.linspace(0.0, 1.0, N + 1)[:, None]
    X = x0 + s * (goal - x0)
    X = X.at[:, 3].set(jnp.pi / (N * cartpole.DT)).at[0].set(x0).at[-1, 3].set(0.0)
    return X, jnp.zeros((N, 1))


def quadrotor_line(N, params):
    start, hover = np.asarray(quadrotor.UPSIDE_DOWN), np.asarray(quadrotor.HOVER)
    aa = np.asarray(quaternion_log(jnp.asarray(start[3:7])))  # from identity... the start's own axis-angle
    s = np.linspace(0.0, 1.0, N + 1)
    # from the start attitude to identity (hover): q(s) = q_start exp(-s aa), body rates -aa / T
    q = np.stack([np.asarray(jilqr.manifolds.quaternion_product(jnp.asarray(start[3:7]),
                                                                quaternion_exp(jnp.asarray(-t * aa))))
                  for t in s])
    X = np.zeros((N + 1, 13))
    X[:, 3:7] = q
    X[:, 10:13] = -aa / (N * quadrotor.DT)
    X[0] = start
    X[-1] = hover
    U = jnp.broadcast_to(quadrotor.hover_thrust(params), (N, 4))
    return jnp.asarray(X), jnp.asarray(U)


def _gradients(problem, x0, U_start, U, params):
    """|grad J(U)| of the single-shooting cost, and its ratio to |grad J(U_start)| (None where
    the start is itself stationary: the cart-pole hanging at rest with zero force)."""
    g = jax.jit(jax.grad(lambda U: rollout(problem, x0, U, params)[1]))
    now, start = float(jnp.linalg.norm(g(U))), float(jnp.linalg.norm(g(U_start)))
    return now, (now / start if start > 1e-6 else None)


def compare(name, problem, params, X, U, rounds):
    x0 = X[0]
    opts = jilqr.Options.paper(tol=1e-7)
    ms_opts, ss_opts = opts.replace(shooting="multiple"), opts.replace(shooting="single")
    U_cold = jnp.zeros_like(U) if name != "quadrotor" else U
    cands = {
        "multiple, from the line": jax.jit(lambda: jilqr.solve_from(problem, X, U, params, ms_opts)),
        "single, from the line": jax.jit(lambda: jilqr.solve_from(problem, X, U, params, ss_opts)),
        "single, cold (rollout of U0)": jax.jit(lambda: jilqr.solve(problem, x0, U_cold, params, ss_opts)),
    }
    compile_s = {}
    for k, f in cands.items():
        t = time.perf_counter()
        jax.block_until_ready(f())
        compile_s[k] = time.perf_counter() - t
    rr = _harness.round_robin(cands, rounds=rounds, warmup=1)
    rows = []
    for k in cands:
        sol = rr.outputs[k]
        it = int(sol.iterations)
        Xr, cost_r = rollout(problem, x0, sol.U, params)
        grad, grad_ratio = _gradients(problem, x0, U, sol.U, params)
        rows.append({
            "problem": name, "N": int(U.shape[0]), "method": k, "status": sol.status_name, "iterations": it,
            "ms_per_iteration": 1e3 * rr.median[k] / max(it, 1), "solve_ms": 1e3 * rr.median[k],
            "first_call_s": compile_s[k], "final_cost": float(sol.cost),
            # measured on the returned iterate (single shooting's Solution.gap is not measured)
            "largest_gap": float(jnp.max(jnp.abs(gaps(problem, sol.X, sol.U, params)))),
            "rollout_error": float(jnp.max(jnp.abs(Xr - sol.X))), "grad": grad, "grad_ratio": grad_ratio,
        })
    return rows


def crocoddyl_rows(N, rounds):
    try:
        import bench_crocoddyl as bc
        crocoddyl, pinocchio = bc._require_crocoddyl()
    except Exception as e:  # noqa: BLE001 (any import problem: report it)
        return [{"problem": "acrobot quadratic", "N": N, "method": "Crocoddyl SolverFDDP", "available": False,
                 "reason": repr(e)}]
    X, U = acrobot_line(N)
    xs = [np.asarray(x) for x in X]
    us = [np.zeros(1) for _ in range(N)]

    def fddp():
        """The solve's wall time (the problem is built before the clock starts) and the solver."""
        problem = bc._cpp_problem(crocoddyl, pinocchio, N, "quadratic")[0]
        s = crocoddyl.SolverFDDP(problem)
        t = time.perf_counter()
        s.solve(list(xs), list(us), bc.MAX_ITERATIONS, False, 1e-9)
        return time.perf_counter() - t, s

    first, s = fddp()
    times = [fddp()[0] for _ in range(rounds)]
    it = int(s.iter) + 1
    problem = acrobot.problem("quadratic")
    params = acrobot.default_params(jnp.float64)
    rows = compare("acrobot quadratic", problem, params, X, U, rounds)
    rows.append({"problem": "acrobot quadratic", "N": N, "method": "Crocoddyl SolverFDDP, from the line",
                 "status": "converged" if s.isFeasible and s.stop < 1e-9 else f"stop {s.stop:.3g}",
                 "iterations": it, "ms_per_iteration": 1e3 * float(np.median(times)) / it,
                 "solve_ms": 1e3 * float(np.median(times)), "first_call_s": first, "final_cost": float(s.cost),
                 "largest_gap": float(np.max([np.max(np.abs(f)) for f in s.fs])),
                 "rollout_error": None, "grad": None, "grad_ratio": None})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="acrobot at N = 1000 only, 3 rounds")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    rounds = 3 if a.quick else 5
    rows = []
    for N in ((1000,) if a.quick else (1000, 2000)):
        rows += compare("acrobot", acrobot.problem(), acrobot.default_params(jnp.float64), *acrobot_line(N), rounds)
    if not a.quick:
        rows += compare("cartpole", cartpole.PROBLEM, cartpole.default_params(jnp.float64),
                        *cartpole_line(cartpole.HORIZON), rounds)
        qp = quadrotor.default_params(jnp.float64)
        rows += compare("quadrotor", quadrotor.PROBLEM, qp, *quadrotor_line(quadrotor.HORIZON, qp), rounds)
    rows += crocoddyl_rows(1000, rounds)
    out = {"machine": _harness.machine_info(), "stamp": _harness.stamp(),
           "command": "python benchmarks/bench_shooting.py"
           + (" --quick" if a.quick else ""), "load_average": list(_load()), "rows": rows}
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps(out, indent=1))
    print(report_section(out))


def _load():
    try:
        return tuple(float(v) for v in pathlib.Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return ()


def report_section(result) -> str:
    """The section of RESULTS.md (`run_all.py` includes it from results/shooting.json)."""
    fmt = lambda v: "" if v is None else f"{v:.3g}"  # noqa: E731
    lines = ["## Multiple shooting", "",
             f"`{result['command']}` (writes `benchmarks/results/shooting.json`), float64, 2-core VM shared with other "
             f"work (load average {', '.join(f'{v:.1f}' for v in result.get('load_average', ()))} at the end: "
             "absolute times are inflated, compare within a problem, whose rows were timed round-robin). "
             "`Options.paper(tol=1e-7)`; every start has X[0] = the problem's x0. The largest gap is measured on the "
             "returned iterate; 'gradient' is the norm of the gradient of the single-shooting cost at the returned U, "
             "'/ start' its ratio to the value at the start's inputs (blank where the start is itself stationary: "
             "the cart-pole hanging at rest). 'single, from the line' is `solve_from` in single shooting from the "
             "same states: the line is then only the first linearisation, no step is accepted and the given X "
             "comes back.", "",
             "| problem | N | method | status | iterations | ms/iteration | final cost | largest gap | rollout error "
             "| gradient | / start |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        if r.get("available") is False:
            lines.append(f"| {r['problem']} | {r['N']} | {r['method']} | not available: {r['reason']} ||||||||")
            continue
        lines.append(f"| {r['problem']} | {r['N']} | {r['method']} | {r['status']} | {r['iterations']} | "
                     f"{r['ms_per_iteration']:.2f} | {r['final_cost']:.6g} | {fmt(r['largest_gap'])} | "
                     f"{fmt(r['rollout_error'])} | {fmt(r.get('grad'))} | {fmt(r.get('grad_ratio'))} |")
    lines += ["", "Crocoddyl's row: `SolverFDDP` on bench_crocoddyl.py's `cpp_quadratic` acrobot (pinocchio model, "
              "Crocoddyl's semi-implicit Euler, the quadratic costs of eq. 15, 16), from the same line with "
              "`is_feasible=False`, its own stopping rule (`stop < 1e-9`) and 200 iterations at most; the jilqr rows "
              "above it solve `acrobot.problem(\"quadratic\")` (explicit Euler): iterations compare only roughly, "
              "time per iteration does.", ""]
    return "\n".join(lines)

if __name__ == "__main__":
    main()
