"""Constrained problems (docs/constraints.md).

    python benchmarks/bench_constraints.py [--quick] [--out bench_constraints.json]
    python benchmarks/bench_constraints.py --schedules   # the augmented Lagrangian's schedules
                                                         # (bench_constraints_schedules.json)
    python benchmarks/bench_constraints.py --hessians    # the interior point's stage Hessians
    python benchmarks/bench_constraints.py --single-shooting  # IPOPT on the single-shooting NLP

The default run: six problems, each solved from the same start by the interior point
(`Options(constraints=InteriorPointOptions())`), today's default augmented Lagrangian
(`ALOptions()`) and IPOPT (casadi's nlpsol, the NLP that casadi.Opti builds: the
multiple-shooting transcription, variables X (n, N+1) and U (m, N), the dynamics as
equalities, exact Hessians, ``tol=1e-10``), started from the rollout of the same U0. The
problems are written once over a small operator shim (`_JNP`, `_CAS`), so that jilqr and
IPOPT see the same functions. Iterations, cost, violation (of the returned inputs' own
rollout) and warm wall time (median of round-robin calls, `jax.block_until_ready`; IPOPT's
solver object is built once, outside the timing). A second table starts all three from the
states interpolated linearly from x0 to the goal, with U0 (jilqr's two in multiple shooting,
`solve_from`). Then warm MPC on the point mass: the interior point, `ALOptions()` and IPOPT
warm-started on the same receding horizon (`mpc_rows`). Every problem is float64. Public
API only. The ``--schedules`` run is the
earlier study of the augmented Lagrangian's schedules.
"""

from __future__ import annotations

import argparse
import time
from typing import Callable, NamedTuple

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _harness import round_robin, write_result  # noqa: E402

import jilqr  # noqa: E402
from jilqr.systems import acrobot, planar_quadrotor, unicycle  # noqa: E402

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


def mpc_warm(steps: int = 15, al: jilqr.ALOptions | jilqr.InteriorPointOptions | None = None):
    """Inner iLQR iterations per MPC step of the point mass (obstacle, input limits, exact
    goal), multipliers and penalties (the interior point: duals and slacks) carried and
    shifted between steps."""
    params = {"obstacle": jnp.array([1.0, 0.15]), "radius": jnp.asarray(0.4), "goal": jnp.array([2.0, 0.3, 0.0, 0.0])}
    solver = jilqr.Options(tol=1e-8, max_iterations=200, constraints=al or jilqr.ALOptions())
    opts = jilqr.mpc.MPCOptions(solver=solver, max_steps=steps)
    res = jilqr.mpc.run(POINT_MASS, jnp.zeros(4), jnp.zeros((25, 2)), params, options=opts)
    it = np.asarray(res.log.iterations)[:steps]
    status = [jilqr.Status.name_of(s) for s in np.asarray(res.log.status)[:steps]]
    out = {"steps": steps, "inner_iterations": it.tolist(), "total": int(it.sum()), "cold": int(it[0]),
           "warm_median": float(np.median(it[1:])), "warm_max": int(it[1:].max()), "status": status,
           "cost": np.asarray(res.log.cost)[:steps].tolist()}
    print(out, flush=True)
    return out


def table(rows) -> str:
    lines = ["| problem | schedule | status | outer | inner | violation | cost | solve (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['schedule']} | {r['status']} | {r['outer']} | {r['inner']} | "
                     f"{r['violation']:.1e} | {r['cost']:.6g} | {r['solve_s']:.3f} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- one set, three solvers


class _JNP:
    sin, cos, sqrt, cosh = jnp.sin, jnp.cos, jnp.sqrt, jnp.cosh

    @staticmethod
    def stack(xs):
        return jnp.stack([jnp.asarray(x) for x in xs])


class _CAS:
    @staticmethod
    def _ca():
        import casadi  # noqa: PLC0415  (optional: the bench extra)

        return casadi

    sin = staticmethod(lambda x: _CAS._ca().sin(x))
    cos = staticmethod(lambda x: _CAS._ca().cos(x))
    sqrt = staticmethod(lambda x: _CAS._ca().sqrt(x))
    cosh = staticmethod(lambda x: _CAS._ca().cosh(x))

    @staticmethod
    def stack(xs):
        return _CAS._ca().vertcat(*xs)


class Case(NamedTuple):
    name: str
    f: Callable  # (x, u, M) -> x_next
    l: Callable  # noqa: E741  (x, u, M) -> stage cost
    lf: Callable  # (x, M) -> final cost
    g: Callable  # (x, u, M) -> stage inequalities <= 0
    hf: Callable  # (x, M) -> final equalities
    x0: np.ndarray
    U0: np.ndarray
    goal: np.ndarray  # x_N of the final equality: IPOPT's fallback start interpolates to it
    problem: jilqr.Problem | None = None  # jilqr's own Problem (the arm: the rigid backend), else from f, l, ...
    bounds: tuple | None = None  # (lower, upper) (m,) input bounds: jilqr's `bounds=`, IPOPT's lbx/ubx


def _vec(M, xs):
    return M.stack(list(xs))


def _point_mass(obstacle, radius, u_max, goal, w_v):
    def f(x, u, M):
        return _vec(M, [x[0] + DT * x[2], x[1] + DT * x[3], x[2] + DT * u[0], x[3] + DT * u[1]])

    def l(x, u, M):  # noqa: E741, E743
        return 0.5 * DT * (u[0] * u[0] + u[1] * u[1]) + w_v * DT * (x[2] * x[2] + x[3] * x[3])

    def lf(x, M):
        return 0.0 * x[0]

    def g(x, u, M):
        d0, d1 = x[0] - obstacle[0], x[1] - obstacle[1]
        return _vec(M, [radius**2 - d0 * d0 - d1 * d1, u[0] - u_max, u[1] - u_max, -u[0] - u_max, -u[1] - u_max])

    def hf(x, M):
        return _vec(M, [x[i] - goal[i] for i in range(4)])

    return f, l, lf, g, hf


def _unicycle(centers, radii, u_max, goal, w_x=0.0, w_u=0.5 * DT):
    def f(x, u, M):
        return _vec(M, [x[0] + DT * u[0] * M.cos(x[2]), x[1] + DT * u[0] * M.sin(x[2]), x[2] + DT * u[1]])

    def l(x, u, M):  # noqa: E741, E743
        e = [x[i] - goal[i] for i in range(3)]
        return w_u * (u[0] * u[0] + u[1] * u[1]) + w_x * sum(v * v for v in e)

    def lf(x, M):
        return 0.0 * x[0]

    def g(x, u, M):
        obs = [r**2 - (x[0] - c[0]) ** 2 - (x[1] - c[1]) ** 2 for c, r in zip(centers, radii, strict=True)]
        return _vec(M, obs + [u[0] - u_max[0], u[1] - u_max[1], -u[0] - u_max[0], -u[1] - u_max[1]])

    def hf(x, M):
        return _vec(M, [x[i] - goal[i] for i in range(3)])

    return f, l, lf, g, hf


def _acrobot(x_des, q2_max=2.5):
    p = acrobot.default_params(jnp.float64)
    m, c = p.model, p.cost
    I1, I2, m1, m2, l1, lc1, lc2, grav, dt = (float(v) for v in (m.I1, m.I2, m.m1, m.m2, m.l1, m.lc1, m.lc2, m.g,
                                                                  m.dt))
    a1 = I1 + m1 * lc1**2 + I2 + m2 * (l1**2 + lc2**2)
    a2, a3 = m2 * l1 * lc2, I2 + m2 * lc2**2
    a4, a5 = grav * (m1 * lc1 + m2 * l1), grav * m2 * lc2
    W = [float(v) for v in c.W]
    alpha, ws, wu, wf = float(c.alpha), float(c.state_weight), float(c.input_weight), float(c.final_weight)
    xd = [float(v) for v in x_des]

    def f(x, u, M):  # the acrobot's explicit Euler step (jilqr.systems.acrobot.dynamics)
        q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
        s2, c2 = M.sin(q2), M.cos(q2)
        m11, m12, m22 = a1 + 2 * a2 * c2, a3 + a2 * c2, a3
        r1 = a2 * s2 * dq2 * (2 * dq1 + dq2) - a4 * M.sin(q1) - a5 * M.sin(q1 + q2)
        r2 = u[0] - a2 * s2 * dq1 * dq1 - a5 * M.sin(q1 + q2)
        det = m11 * m22 - m12 * m12
        return _vec(M, [q1 + dt * dq1, q2 + dt * dq2, dq1 + dt * (m22 * r1 - m12 * r2) / det,
                        dq2 + dt * (-m12 * r1 + m11 * r2) / det])

    def smooth_abs(x, M):  # on the unwrapped error (the wrap is the identity near the goal)
        e = [x[i] - xd[i] for i in range(4)]
        return M.sqrt(sum(W[i] * e[i] * e[i] for i in range(4)) + alpha**2) - alpha

    def l(x, u, M):  # noqa: E741, E743
        return ws * smooth_abs(x, M) + wu * alpha**2 * (M.cosh(u[0] / alpha) - 1.0)

    def lf(x, M):
        return wf * smooth_abs(x, M)

    def g(x, u, M):
        return _vec(M, [x[1] - q2_max, -x[1] - q2_max])

    def hf(x, M):
        return _vec(M, [x[i] - xd[i] for i in range(4)])

    return f, l, lf, g, hf


def _planar_quadrotor(goal, obstacle, radius, tilt, N):
    q = planar_quadrotor.default_params(jnp.float64).model
    mass, J, L, grav, dt = (float(v) for v in (q.M, q.J, q.L, q.g, q.dt))
    hover = 0.5 * mass * grav
    u_max = 2.0 * hover

    def ode(x, u, M):
        total = u[0] + u[1]
        return [x[3], x[4], x[5], -total * M.sin(x[2]) / mass, total * M.cos(x[2]) / mass - grav,
                L * (u[1] - u[0]) / J]

    def f(x, u, M):  # RK4, as jilqr.systems.planar_quadrotor.dynamics
        def add(a, b, h):
            return [a[i] + h * b[i] for i in range(6)]

        xs = [x[i] for i in range(6)]
        k1 = ode(xs, u, M)
        k2 = ode(add(xs, k1, 0.5 * dt), u, M)
        k3 = ode(add(xs, k2, 0.5 * dt), u, M)
        k4 = ode(add(xs, k3, dt), u, M)
        return _vec(M, [xs[i] + dt / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(6)])

    def l(x, u, M):  # noqa: E741, E743
        du0, du1 = u[0] - hover, u[1] - hover
        return dt * (0.5 * (du0 * du0 + du1 * du1) + 0.5 * x[2] * x[2] + 0.05 * (x[5] * x[5]))

    def lf(x, M):
        return 0.0 * x[0]

    def g(x, u, M):
        d0, d1 = x[0] - obstacle[0], x[1] - obstacle[1]
        return _vec(M, [radius**2 - d0 * d0 - d1 * d1, x[2] - tilt, -x[2] - tilt, u[0] - u_max, u[1] - u_max,
                        -u[0], -u[1]])

    def hf(x, M):
        return _vec(M, [x[i] - goal[i] for i in range(6)])

    return f, l, lf, g, hf, hover


def method_cases(arm: bool = True) -> list[Case]:
    """The benchmark set; `arm`: with the 7-DoF arm (pinocchio and example-robot-data)."""
    out = []
    f, l, lf, g, hf = _point_mass((1.0, 0.15), 0.4, 3.0, (2.0, 0.3, 0.0, 0.0), 0.05)
    out.append(Case("point mass, obstacle + input limits + x_N = goal (N=25, docs)", f, l, lf, g, hf, np.zeros(4),
                    np.zeros((25, 2)), np.array([2.0, 0.3, 0.0, 0.0])))
    f, l, lf, g, hf = _unicycle(((1.0, 0.1), (2.0, -0.2)), (0.35, 0.3), (1.5, 3.0), (3.0, 0.0, 0.0))
    out.append(Case("unicycle, 2 obstacles + input limits + x_N = goal (N=40, docs)", f, l, lf, g, hf,
                    np.zeros(3), np.zeros((40, 2)), np.array([3.0, 0.0, 0.0])))
    N = 150
    params = acrobot.default_params(jnp.float64)
    U_ref = 3.0 * jnp.sin(jnp.linspace(0.0, 6.0, N))[:, None]
    X_ref, _ = jilqr.rollout(acrobot.SMOOTH_ABS, acrobot.x0(jnp.float64), U_ref, params)
    f, l, lf, g, hf = _acrobot(np.asarray(X_ref[-1]))
    out.append(Case(f"acrobot, abs(q2) <= 2.5 + x_N = x_goal (N={N}, docs)", f, l, lf, g, hf, np.zeros(4),
                    np.zeros((N, 1)), np.asarray(X_ref[-1])))
    # A peer-style unicycle (trajax-like: tracking cost, one obstacle near the straight line,
    # input limits as stage inequalities, the goal as a final equality).
    f, l, lf, g, hf = _unicycle(((1.0, 1.1),), (0.5,), (2.0, 2.0), (2.0, 2.0, np.pi / 2), w_x=0.5, w_u=0.05)
    out.append(Case("peer-style unicycle, obstacle + input limits + x_N = goal (N=25)", f, l, lf, g, hf,
                    np.zeros(3), np.zeros((25, 2)), np.array([2.0, 2.0, np.pi / 2])))
    f, l, lf, g, hf = _point_mass((1.0, 0.0), 0.5, 2.0, (2.0, 0.0, 0.0, 0.0), 0.0)
    U0 = np.zeros((25, 2))
    U0[:12, 1], U0[12:24, 1] = 1.0, -1.0  # started above the disc
    out.append(Case("2D point mass around a disc, input limits + x_N = goal (N=25, from above)", f, l, lf, g, hf,
                    np.zeros(4), U0, np.array([2.0, 0.0, 0.0, 0.0])))
    Nq = 60
    f, l, lf, g, hf, hover = _planar_quadrotor((2.0, 0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 0.1), 0.3, 0.5, Nq)
    out.append(Case(f"planar quadrotor, tilt <= 0.5 + obstacle + thrust limits + x_N = goal (N={Nq})", f, l, lf, g,
                    hf, np.zeros(6), np.full((Nq, 2), hover), np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.0])))
    if arm:
        out.append(_panda_case())
    return out


ARM_OBSTACLE, ARM_RADIUS, ARM_LINK = np.array([-0.08, 0.03, 0.72]), 0.08, "panda_link4"


def _panda_case() -> Case:
    """The 7-DoF arm: bench_robots.py's Panda reach (N = 100, dt = 0.01, its costs, damping
    zeroed) with the URDF's joint ranges (14 stage inequalities), a sphere of radius 0.08 that
    the elbow (the origin of ``panda_link4``) must stay out of, placed on the elbow's path of
    the unconstrained reach, and the torque limits as input bounds; from the
    gravity-compensating torques. jilqr solves it on its rigid backend (built from MuJoCo's
    compiled model); IPOPT on the articulated-body algorithm of `_casadi_rigid`, built from
    pinocchio's parse of the same URDF and checked against ``pinocchio.aba`` (and, here,
    against jilqr's step) before use."""
    import bench_robots as arm  # noqa: PLC0415
    import pinocchio as pin  # noqa: PLC0415  (optional: the bench extra)
    from _casadi_rigid import Tree  # noqa: PLC0415

    model, _ = arm.jilqr_panda()
    x0 = np.concatenate([arm.Q0, np.zeros(7)])
    target = np.asarray(model.body_position(jnp.asarray(x0), arm.HAND)) + arm.TARGET_OFFSET
    limits = model.joint_limits()

    def g_jnp(x, u, p):
        d = model.body_position(x, ARM_LINK) - jnp.asarray(ARM_OBSTACLE)
        return jnp.concatenate([limits(x), (ARM_RADIUS**2 - d @ d)[None]])

    costs = arm.jilqr_problems(model, x0, target)["gn"]
    problem = model.problem(costs.running_cost, costs.final_cost, inequality=g_jnp)

    full = pin.buildModelFromUrdf(arm.panda_urdf())
    pm = pin.buildReducedModel(full, [full.getJointId(n) for n in arm.LOCK], pin.neutral(full))
    tree = Tree(pm)
    tree.check(frames=(arm.HAND, ARM_LINK))
    step, pos = tree.functions(arm.DT, (arm.HAND, ARM_LINK))
    rng = np.random.default_rng(0)
    for _ in range(3):  # the two sides' dynamics agree before anything is solved
        x, u = x0 + rng.normal(0.0, 0.3, 14), rng.normal(0.0, 5.0, 7)
        gap = np.max(np.abs(np.asarray(step(x, u)).ravel() - np.asarray(model.step(jnp.asarray(x), jnp.asarray(u)))))
        assert gap < 1e-9, f"the arm's CasADi step is {gap:.1e} from jilqr's"
    lo, hi = pm.lowerPositionLimit, pm.upperPositionLimit  # pinocchio's parse of the ranges

    def hand_square(x):
        e = pos[arm.HAND](x) - target
        return 0.5 * (e.T @ e)

    def l(x, u, M):  # noqa: E741, E743
        dx = x - x0
        return arm.DT * (arm.W_GOAL * hand_square(x) + 0.5 * arm.W_STATE * (dx.T @ dx) + 0.5 * arm.W_CTRL * (u.T @ u))

    def lf(x, M):
        dx = x - x0
        return arm.W_FINAL * hand_square(x) + 0.5 * arm.W_STATE * (dx.T @ dx)

    def g(x, u, M):
        d = pos[ARM_LINK](x) - ARM_OBSTACLE
        return M.stack([lo[i] - x[i] for i in range(7)] + [x[i] - hi[i] for i in range(7)]
                       + [ARM_RADIUS**2 - d.T @ d])

    bounds = tuple(np.asarray(b, float) for b in model.ctrl_bounds())
    U0 = np.tile(np.asarray(model.gravity_compensation(jnp.asarray(x0))), (arm.N, 1))
    return Case(f"7-DoF arm, joint ranges + elbow obstacle + torque limits (N={arm.N})", lambda x, u, M: step(x, u), l,
                lf, g, None, x0, U0, x0, problem=problem, bounds=bounds)


def jilqr_problem(case: Case) -> jilqr.Problem:
    if case.problem is not None:
        return case.problem
    M = _JNP
    return jilqr.Problem(lambda x, u, p: case.f(x, u, M), lambda x, u, p: case.l(x, u, M),
                         lambda x, p: case.lf(x, M), inequality=lambda x, u, p: case.g(x, u, M),
                         final_equality=lambda x, p: case.hf(x, M))


def _multiple_shooting_nlp(case: Case, x_init):
    """(X, U, J, geq, gin): IPOPT's NLP of `case` over X (n, N+1) and U (m, N), the
    dynamics and x_N's equalities in geq (X_0 = `x_init`: case.x0, or a casadi parameter),
    the stage inequalities in gin."""
    import casadi as ca  # noqa: PLC0415  (optional: the bench extra)

    M = _CAS
    N, m = case.U0.shape
    n = case.x0.shape[0]
    X = ca.SX.sym("X", n, N + 1)
    U = ca.SX.sym("U", m, N)
    J = 0
    eq, ineq = [X[:, 0] - x_init], []
    for i in range(N):
        J = J + case.l(X[:, i], U[:, i], M)
        eq.append(X[:, i + 1] - case.f(X[:, i], U[:, i], M))
        ineq.append(case.g(X[:, i], U[:, i], M))
    J = J + case.lf(X[:, N], M)
    if case.hf is not None:
        eq.append(case.hf(X[:, N], M))
    return X, U, J, ca.vertcat(*eq), ca.vertcat(*ineq)


def _interpolated_start(case: Case, x0) -> np.ndarray:
    """The NLP's start with the states interpolated linearly from `x0` to the goal, U0."""
    t = np.linspace(0.0, 1.0, case.U0.shape[0] + 1)[:, None]
    return np.concatenate([((1 - t) * x0[None, :] + t * case.goal[None, :]).ravel(), case.U0.ravel()])


def ipopt_solver(case: Case):
    """(solve(w0) -> (w, iterations, status), w0, w0_interpolated, unpack): IPOPT on the
    multiple-shooting NLP; w0 from the rollout of U0, w0_interpolated with the states
    interpolated linearly from x0 to the goal (REFERENCES.md: IPOPT fails from poor starts)."""
    import casadi as ca  # noqa: PLC0415  (optional: the bench extra)

    N, m = case.U0.shape
    n = case.x0.shape[0]
    X, U, J, geq, gin = _multiple_shooting_nlp(case, case.x0)
    w = ca.vertcat(ca.vec(X), ca.vec(U))
    nlp = {"x": w, "f": J, "g": ca.vertcat(geq, gin)}
    solver = ca.nlpsol("ipopt", "ipopt", nlp, {"print_time": False, "ipopt": {
        "tol": 1e-10, "print_level": 0, "hessian_approximation": "exact", "max_iter": 3000}})
    lbg = np.concatenate([np.zeros(geq.shape[0]), np.full(gin.shape[0], -np.inf)])
    ubg = np.zeros(geq.shape[0] + gin.shape[0])
    lbx, ubx = np.full(w.shape[0], -np.inf), np.full(w.shape[0], np.inf)
    if case.bounds is not None:
        lbx[n * (N + 1):], ubx[n * (N + 1):] = np.tile(case.bounds[0], N), np.tile(case.bounds[1], N)
    X0 = np.asarray(jilqr.rollout(jilqr_problem(case), jnp.asarray(case.x0), jnp.asarray(case.U0), None)[0])
    w0 = np.concatenate([X0.ravel(), case.U0.ravel()])  # vec(X) of the (n, N+1) matrix = rows of X0
    w0_line = _interpolated_start(case, case.x0)

    def solve(w0):
        r = solver(x0=w0, lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx)
        st = solver.stats()
        return np.asarray(r["x"]).ravel(), int(st["iter_count"]), st["return_status"]

    def unpack(wv):
        Xs = wv[: n * (N + 1)].reshape(N + 1, n)
        Us = wv[n * (N + 1):].reshape(N, m)
        return Xs, Us

    return solve, w0, w0_line, unpack


def _violation_and_cost(problem, x0, U, bounds=None):
    X, cost = jilqr.rollout(problem, x0, U, None)
    v = jilqr.constraint_values(problem, X, U, None)
    parts = [np.maximum(np.asarray(v.inequality).ravel(), 0), np.abs(np.asarray(v.final_equality))]
    if bounds is not None:
        parts.append(np.maximum(np.maximum(bounds[0] - np.asarray(U), np.asarray(U) - bounds[1]), 0).ravel())
    return float(max([0.0] + [p.max() for p in parts if p.size])), float(cost)


METHODS = {"interior point": jilqr.Options(constraints=jilqr.InteriorPointOptions()),
           "ALOptions()": jilqr.Options(tol=1e-8, constraints=jilqr.ALOptions())}


def run_methods(quick: bool = False, rounds: int = 9, interpolated: bool = False, only: str | None = None):
    """The three methods from the rollout of U0 (single shooting; IPOPT from the line of
    states where it fails from the rollout), or with `interpolated` all three from the
    states interpolated linearly from x0 to the goal with U0 (jilqr's methods in multiple
    shooting, `solve_from`: the very start of IPOPT's NLP)."""
    rows = []
    cases = method_cases(arm=not quick)
    if quick:
        cases = cases[:2]
    if only:
        cases = [c for c in cases if only in c.name]
    for case in cases:
        problem = jilqr_problem(case)
        x0, U0 = jnp.asarray(case.x0), jnp.asarray(case.U0)
        solve_ip, w0, w0_line, unpack = ipopt_solver(case)
        methods = {k: v.replace(shooting="multiple") if interpolated else v for k, v in METHODS.items()}
        X_line = jnp.asarray(unpack(w0_line)[0])

        bounds = None if case.bounds is None else tuple(jnp.asarray(b) for b in case.bounds)

        def solve_jilqr(opts):
            if interpolated:
                return jilqr.solve_from(problem, X_line, U0, None, opts, bounds=bounds)
            return jilqr.solve(problem, x0, U0, None, opts, bounds=bounds)

        candidates = {}
        for label, opts in methods.items():
            candidates[label] = (lambda opts: lambda: solve_jilqr(opts).U)(opts)
        first_status = solve_ip(w0_line if interpolated else w0)[2]
        start = "rollout" if first_status == "Solve_Succeeded" and not interpolated else "interpolated"
        w_start = w0 if start == "rollout" else w0_line
        candidates["IPOPT"] = lambda: solve_ip(w_start)[0]
        rr = round_robin(candidates, rounds=rounds)  # interleaved: the same machine load for all three
        ref = None
        for label in candidates:
            if label == "IPOPT":
                wv, iters, status = solve_ip(w_start)
                Xs, Us = unpack(wv)
                viol, cost = _violation_and_cost(problem, x0, jnp.asarray(Us), case.bounds)
                row = {"status": status, "iterations": iters, "start": start, "status_from_rollout": first_status}
                ref = cost
            else:
                sol = solve_jilqr(methods[label])
                viol, cost = _violation_and_cost(problem, x0, sol.U, case.bounds)
                row = {"status": jilqr.Status.name_of(sol.status), "iterations": int(sol.iterations)}
            rows.append({"problem": case.name, "method": label, **row, "violation": viol, "cost": cost,
                         "solve_s": rr.median[label]})
        for r in rows[-3:]:
            r["ipopt_cost"] = ref
            r["cost_rel_ipopt"] = abs(r["cost"] - ref) / max(abs(ref), 1e-12)
            print(r, flush=True)
    return rows


def ipopt_mpc_warm(steps: int = 15, mu_init: float = 1e-9, tol: float = 1e-8):
    """IPOPT on the receding horizon of `mpc_warm` (the point mass's multiple-shooting NLP
    with x_0 a parameter), the independent judge of its iterations per warm step. The cold
    step starts from the states interpolated to the goal (from the rollout IPOPT reports
    Infeasible_Problem_Detected here). Each next step starts from the solved plan shifted by
    one stage as `jilqr.mpc` shifts it (the last input repeated, the state after it
    appended) and from the multipliers shifted likewise (dynamics and inequalities; the last
    stage's repeated), with IPOPT's warm-start options: ``warm_start_init_point``,
    `mu_init`, and every bound and multiplier push at 1e-9 (each default moves a warm
    point away from the bounds it is on). `tol` as `mpc_warm`'s solver."""
    import casadi as ca  # noqa: PLC0415  (optional: the bench extra)

    case = method_cases(arm=False)[0]
    N, m = case.U0.shape
    n = case.x0.shape[0]
    x_init = ca.SX.sym("x_init", n)
    X, U, J, geq, gin = _multiple_shooting_nlp(case, x_init)
    nlp = {"x": ca.vertcat(ca.vec(X), ca.vec(U)), "f": J, "g": ca.vertcat(geq, gin), "p": x_init}
    base = {"tol": tol, "print_level": 0, "hessian_approximation": "exact", "max_iter": 3000}
    push = {k: 1e-9 for k in ("warm_start_bound_push", "warm_start_bound_frac", "warm_start_slack_bound_push",
                              "warm_start_slack_bound_frac", "warm_start_mult_bound_push")}
    cold = ca.nlpsol("cold", "ipopt", nlp, {"print_time": False, "ipopt": base})
    warm = ca.nlpsol("warm", "ipopt", nlp, {"print_time": False, "ipopt": {
        **base, "warm_start_init_point": "yes", "mu_init": mu_init, **push}})
    n_eq, n_in = geq.shape[0], gin.shape[0]
    lbg, ubg = np.concatenate([np.zeros(n_eq), np.full(n_in, -np.inf)]), np.zeros(n_eq + n_in)

    def f(x, u):
        return np.asarray(case.f(jnp.asarray(x), jnp.asarray(u), _JNP))

    x = case.x0
    r = cold(x0=_interpolated_start(case, x), p=x, lbg=lbg, ubg=ubg)
    its, status, costs = [int(cold.stats()["iter_count"])], [cold.stats()["return_status"]], [float(r["f"])]
    for _ in range(steps - 1):
        wv, lg = np.asarray(r["x"]).ravel(), np.asarray(r["lam_g"]).ravel()
        Xs, Us = wv[: n * (N + 1)].reshape(N + 1, n), wv[n * (N + 1):].reshape(N, m)
        x = Xs[1]  # the plant is the model, without noise (`mpc_warm`)
        X1 = np.concatenate([Xs[1:], f(Xs[-1], Us[-1])[None]])
        U1 = np.concatenate([Us[1:], Us[-1:]])
        dyn = lg[n: n + n * N].reshape(N, n)
        stage = lg[n_eq:].reshape(N, -1)
        lam = np.concatenate([lg[:n], np.concatenate([dyn[1:], dyn[-1:]]).ravel(), lg[n + n * N: n_eq],
                              np.concatenate([stage[1:], stage[-1:]]).ravel()])
        r = warm(x0=np.concatenate([X1.ravel(), U1.ravel()]), p=x, lbg=lbg, ubg=ubg, lam_g0=lam)
        its.append(int(warm.stats()["iter_count"]))
        status.append(warm.stats()["return_status"])
        costs.append(float(r["f"]))
    it = np.asarray(its)
    out = {"steps": steps, "inner_iterations": its, "total": int(it.sum()), "cold": int(it[0]),
           "warm_median": float(np.median(it[1:])), "warm_max": int(it[1:].max()), "status": status,
           "mu_init": mu_init, "cost": costs}
    print(out, flush=True)
    return out


def mpc_rows(steps: int = 15) -> dict:
    """Warm constrained MPC on the point mass: the interior point and `ALOptions()`
    (`mpc_warm`), and IPOPT warm-started on the same receding horizon (`ipopt_mpc_warm`) at
    mu_init 1e-9 and at 1e-6 (the interior point's warm barrier floor, 100 tol)."""
    return {"interior point": mpc_warm(steps, al=jilqr.InteriorPointOptions()), "ALOptions()": mpc_warm(steps),
            "IPOPT, warm start, mu_init 1e-9": ipopt_mpc_warm(steps, 1e-9),
            "IPOPT, warm start, mu_init 1e-6": ipopt_mpc_warm(steps, 1e-6)}


def ipopt_single_shooting() -> list[dict]:
    """IPOPT on the single-shooting NLP of the six small problems (variables U only, the
    states rolled out symbolically, exact Hessians, ``tol=1e-10``), from U0: the
    transcription jilqr iterates on, to tell a basin of single shooting from one of the
    method."""
    import casadi as ca  # noqa: PLC0415  (optional: the bench extra)

    M = _CAS
    rows = []
    for case in method_cases(arm=False):
        N, m = case.U0.shape
        U = ca.SX.sym("U", m, N)
        x, J, ineq = ca.DM(case.x0), 0, []
        for i in range(N):
            J = J + case.l(x, U[:, i], M)
            ineq.append(case.g(x, U[:, i], M))
            x = case.f(x, U[:, i], M)
        J = J + case.lf(x, M)
        hf = case.hf(x, M)
        g = ca.vertcat(hf, *ineq)
        solver = ca.nlpsol("single", "ipopt", {"x": ca.vec(U), "f": J, "g": g}, {"print_time": False, "ipopt": {
            "tol": 1e-10, "print_level": 0, "hessian_approximation": "exact", "max_iter": 3000}})
        lbg = np.concatenate([np.zeros(hf.shape[0]), np.full(g.shape[0] - hf.shape[0], -np.inf)])
        r = solver(x0=case.U0.T.ravel(), lbg=lbg, ubg=np.zeros(g.shape[0]))
        Us = np.asarray(r["x"]).ravel().reshape(N, m)
        viol, cost = _violation_and_cost(jilqr_problem(case), jnp.asarray(case.x0), jnp.asarray(Us), case.bounds)
        rows.append({"problem": case.name, "status": solver.stats()["return_status"],
                     "iterations": int(solver.stats()["iter_count"]), "cost": cost, "violation": viol})
        print(rows[-1], flush=True)
    return rows


HESSIANS = ("gauss-newton", "constraints", "auto", "exact")


def hessians(batch: int = 32, rounds: int = 5):
    """`InteriorPointOptions(hessian=...)` compared: iterations and cost on the six problems
    from their rollouts and on benchmarks/fingerprint.py's unicycle around a disc (600
    iterations at most), and vmapped solves from `batch` perturbed starts (x0 + 0.02 N(0, 1))
    of three of them, round-robin ("constraints" against "auto")."""
    import fingerprint

    def options(h, **kw):
        return jilqr.Options(constraints=jilqr.InteriorPointOptions(hessian=h), **kw)

    rows = []
    cases = method_cases(arm=False)
    problems = {case.name: jilqr_problem(case) for case in cases}  # one Problem each: compiled once per options
    for case in cases:
        problem = problems[case.name]
        for h in HESSIANS:
            sol = jilqr.solve(problem, jnp.asarray(case.x0), jnp.asarray(case.U0), None, options(h))
            rows.append({"problem": case.name, "hessian": h, "status": jilqr.Status.name_of(sol.status),
                         "iterations": int(sol.iterations), "cost": float(sol.cost)})
            print(rows[-1], flush=True)
    disc, x0, params = fingerprint.obstacle_unicycle(jilqr)
    for h in HESSIANS:
        sol = jilqr.solve(disc, x0, jnp.zeros((60, 2)), params, options(h, max_iterations=600), bounds=(-2.0, 2.0))
        rows.append({"problem": "fingerprint's unicycle around a disc, |u| <= 2 (N=60)", "hessian": h,
                     "status": jilqr.Status.name_of(sol.status), "iterations": int(sol.iterations),
                     "cost": float(sol.cost)})
        print(rows[-1], flush=True)
    batched = []
    for case in (cases[0], cases[1], cases[3]):
        problem = problems[case.name]
        x0, U0 = jnp.asarray(case.x0), jnp.asarray(case.U0)
        starts = x0[None] + 0.02 * jax.random.normal(jax.random.PRNGKey(0), (batch, x0.shape[0]), x0.dtype)
        fns = {h: jax.jit(jax.vmap(lambda x, o=options(h): jilqr.solve(problem, x, U0, None, o)))
               for h in ("constraints", "auto")}
        rr = round_robin({h: (lambda f=f: f(starts).U) for h, f in fns.items()}, rounds=rounds)
        for h, f in fns.items():
            sol = f(starts)
            batched.append({"problem": case.name, "hessian": h, "batch": batch,
                            "converged": int(np.sum(np.asarray(sol.converged))),
                            "max_iterations": int(np.max(np.asarray(sol.iterations))),
                            "solve_s": rr.median[h], "ratio": rr.ratio[h]})
            print(batched[-1], flush=True)
    return {"rows": rows, "batched": batched}


def methods_table(rows) -> str:
    lines = ["| problem | method | status | iterations | cost | rel. to IPOPT | violation | solve (ms) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        method = r["method"] + (" (interpolated start)" if r.get("start") == "interpolated" else "")
        lines.append(f"| {r['problem']} | {method} | {r['status']} | {r['iterations']} | {r['cost']:.7g} | "
                     f"{r['cost_rel_ipopt']:.1e} | {r['violation']:.1e} | {1e3 * r['solve_s']:.1f} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None, help="a file name (written into benchmarks/results/) or a path "
                    "(default: bench_constraints.json, with --schedules bench_constraints_schedules.json)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--schedules", action="store_true", help="the augmented Lagrangian's schedule study instead")
    ap.add_argument("--only", default=None, help="only the problems whose name contains this text (a trial run: "
                    "nothing is written without --out)")
    ap.add_argument("--hessians", action="store_true", help="the interior point's stage Hessians compared instead")
    ap.add_argument("--single-shooting", action="store_true", help="only IPOPT on the single-shooting NLP "
                    "(bench_constraints_single_shooting.json)")
    args = ap.parse_args()
    if args.single_shooting:
        write_result(args.out or "bench_constraints_single_shooting.json", ipopt_single_shooting())
        return
    if args.hessians:
        write_result(args.out or "bench_constraints_hessians.json", hessians())
        return
    if args.schedules:
        rows = run(args.quick)
        mpc = {"adaptive": mpc_warm(), "lean": mpc_warm(al=jilqr.ALOptions.lean())}
        write_result(args.out or "bench_constraints_schedules.json", {"rows": rows, "mpc": mpc})
        print(table(rows))
        return
    rows = run_methods(args.quick, only=args.only)
    interpolated = run_methods(args.quick, interpolated=True, only=args.only)
    if args.only is None or args.out:
        write_result(args.out or "bench_constraints.json",
                     {"methods": rows, "interpolated": interpolated, "mpc": mpc_rows()})
    print(methods_table(rows))
    print("\nFrom the interpolated states (jilqr in multiple shooting):")
    print(methods_table(interpolated))


if __name__ == "__main__":
    main()
