"""Shared test problems: LQ with a dense KKT answer, a pendulum, an independent Lagrangian
acrobot model, a two-input unicycle, and reference rollouts / Riccati gains."""

from __future__ import annotations

import importlib.util
import logging
import os

import jax
import jax.numpy as jnp
import numpy as np

import jilqr
from jilqr.manifolds import Euclidean, Product, UnitQuaternion, quaternion_exp, quaternion_product

# `jilqr.parts` functions are unjitted. Called eagerly, each primitive inside them
# compiles a program of its own: 15 s for the rigid body's derivatives and 16 s for its
# parallel backward pass, against 2 s and 7 s jitted (measured on the 2-core machine).
derivatives = jax.jit(jilqr.parts.derivatives, static_argnums=0)
backward_pass = jax.jit(jilqr.parts.backward_pass, static_argnames=("general", "qp", "unroll", "method"))


def compiled_programs(fn, *args):
    """``(fn(*args), names)``: the names of the XLA programs compiled during the call, from
    `jax.log_compiles` ("Finished XLA compilation of jit(name) ...")."""
    messages = []
    handler = logging.Handler()
    handler.emit = lambda record: messages.append(record.getMessage())
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles():
            out = jax.block_until_ready(fn(*args))
    finally:
        logger.removeHandler(handler)
    prefix = "Finished XLA compilation of "
    return out, [s[len(prefix):].split(" in ")[0] for s in messages if s.startswith(prefix)]


# ----------------------------------------------------------------------------- LQ problem


def lq_dynamics(x, u, p):
    return p["A"] @ x + p["B"] @ u + p["c"]


def lq_running_cost(x, u, p):
    return 0.5 * x @ p["Q"] @ x + 0.5 * u @ p["R"] @ u + p["q"] @ x + p["r"] @ u + x @ p["S"] @ u


def lq_final_cost(x, p):
    return 0.5 * x @ p["Qf"] @ x + p["qf"] @ x


LQ = jilqr.Problem(lq_dynamics, lq_running_cost, lq_final_cost)


def random_lq(rng: np.random.Generator, n: int, m: int):
    """Random LQ parameters with a strictly convex cost in (X, U)."""
    A = rng.normal(size=(n, n))
    A = 0.9 * A / max(1.0, np.max(np.abs(np.linalg.eigvals(A))))
    B = rng.normal(size=(n, m))
    G = rng.normal(size=(n + m, n + m))
    H = G @ G.T + 0.5 * np.eye(n + m)  # joint (x, u) Hessian, positive definite
    Gf = rng.normal(size=(n, n))
    return {
        "A": A,
        "B": B,
        "c": 0.1 * rng.normal(size=n),
        "Q": H[:n, :n],
        "R": H[n:, n:],
        "S": H[:n, n:],
        "q": rng.normal(size=n),
        "r": rng.normal(size=m),
        "Qf": Gf @ Gf.T + 0.5 * np.eye(n),
        "qf": rng.normal(size=n),
    }


def lq_kkt_solution(p, x0, N):
    """Exact optimum by eliminating the states: X = Phi x0 + Gamma U + offsets, then
    one dense linear solve in U. Returns X (N+1, n), U (N, m), cost."""
    A, B, c = p["A"], p["B"], p["c"]
    n, m = B.shape
    # X_i = F_i x0 + sum_j G_ij u_j + h_i
    F = np.zeros((N + 1, n, n))
    G = np.zeros((N + 1, n, N * m))
    h = np.zeros((N + 1, n))
    F[0] = np.eye(n)
    for i in range(N):
        F[i + 1] = A @ F[i]
        G[i + 1] = A @ G[i]
        G[i + 1][:, i * m:(i + 1) * m] += B
        h[i + 1] = A @ h[i] + c
    Hess = np.zeros((N * m, N * m))
    grad = np.zeros(N * m)
    for i in range(N):
        Ei = np.zeros((m, N * m))
        Ei[:, i * m:(i + 1) * m] = np.eye(m)
        xc = F[i] @ x0 + h[i]
        Gi = G[i]
        Hess += Gi.T @ p["Q"] @ Gi + Ei.T @ p["R"] @ Ei + Gi.T @ p["S"] @ Ei + Ei.T @ p["S"].T @ Gi
        grad += Gi.T @ (p["Q"] @ xc + p["q"]) + Ei.T @ (p["r"] + p["S"].T @ xc)
    xc = F[N] @ x0 + h[N]
    Hess += G[N].T @ p["Qf"] @ G[N]
    grad += G[N].T @ (p["Qf"] @ xc + p["qf"])
    u = np.linalg.solve(Hess, -grad)
    X = np.stack([F[i] @ x0 + G[i] @ u + h[i] for i in range(N + 1)])
    U = u.reshape(N, m)
    cost = sum(float(lq_running_cost(X[i], U[i], p)) for i in range(N)) + float(lq_final_cost(X[N], p))
    return X, U, cost


# ----------------------------------------------------------------------------- pendulum


def pendulum_dynamics(x, u, p):
    theta, omega = x[0], x[1]
    domega = -p["g"] / p["l"] * jnp.sin(theta) - p["b"] * omega + u[0] / (p["mass"] * p["l"] ** 2)
    return jnp.stack([theta + p["dt"] * omega, omega + p["dt"] * domega])


def pendulum_running_cost(x, u, p):
    e = jnp.stack([jilqr.costs.wrap(x[0] - jnp.pi), x[1]])
    return 0.01 * jnp.sum(e * e) + 0.01 * jnp.sum(u * u)


def pendulum_final_cost(x, p):
    e = jnp.stack([jilqr.costs.wrap(x[0] - jnp.pi), x[1]])
    return 10.0 * jnp.sum(e * e)


PENDULUM = jilqr.Problem(pendulum_dynamics, pendulum_running_cost, pendulum_final_cost)


def pendulum_params(dtype=jnp.float64):
    return {k: jnp.asarray(v, dtype) for k, v in dict(g=9.81, l=1.0, b=0.1, mass=1.0, dt=0.05).items()}


# ----------------------------------------------------------------------------- acrobot, Lagrangian
# An independent model of the paper's acrobot (Table 1 conventions), from link geometry only:
# q1 is the angle of link 1 from hanging straight down, q2 the angle of link 2 relative to
# link 1, I1 and I2 the inertias of the links about their centres of mass, which lie lc1 and
# lc2 along the links. Nothing here reads jilqr's coefficients a1..a5.


def acrobot_com_positions(q, mp):
    """Centres of mass of the two links, (x right, y up), pivot at the origin."""
    q1, q2 = q[0], q[1]
    down1 = jnp.stack([jnp.sin(q1), -jnp.cos(q1)])
    down12 = jnp.stack([jnp.sin(q1 + q2), -jnp.cos(q1 + q2)])
    return mp.lc1 * down1, mp.l1 * down1 + mp.lc2 * down12


def acrobot_kinetic(q, dq, mp):
    """T = sum 1/2 m |v_com|^2 + 1/2 I omega^2, the COM velocities by autodiff of positions."""
    J1, J2 = jax.jacfwd(lambda q: acrobot_com_positions(q, mp))(q)
    v1, v2 = J1 @ dq, J2 @ dq
    return (0.5 * mp.m1 * v1 @ v1 + 0.5 * mp.m2 * v2 @ v2
            + 0.5 * mp.I1 * dq[0] ** 2 + 0.5 * mp.I2 * (dq[0] + dq[1]) ** 2)


def acrobot_potential(q, mp):
    p1, p2 = acrobot_com_positions(q, mp)
    return mp.g * (mp.m1 * p1[1] + mp.m2 * p2[1])


def acrobot_lagrangian(q, dq, mp):
    return acrobot_kinetic(q, dq, mp) - acrobot_potential(q, mp)


def acrobot_lagrangian_terms(q, dq, mp):
    """M(q), c(q, dq), e(q) of M qdd + c + e = tau, from Euler-Lagrange:
    d/dt dL/d(dq) - dL/dq = tau, i.e. M = d2L/d(dq)2, c = d2L/d(dq)dq dq - dT/dq, e = dV/dq."""
    M = jax.hessian(acrobot_lagrangian, argnums=1)(q, dq, mp)
    L_dq_q = jax.jacfwd(jax.grad(acrobot_lagrangian, argnums=1), argnums=0)(q, dq, mp)
    c = L_dq_q @ dq - jax.grad(acrobot_kinetic, argnums=0)(q, dq, mp)
    e = jax.grad(acrobot_potential)(q, mp)
    return M, c, e


def acrobot_lagrangian_accelerations(x, u, mp):
    M, c, e = acrobot_lagrangian_terms(x[:2], x[2:], mp)
    tau = jnp.stack([jnp.zeros_like(u[0]), u[0]])  # only joint 2 is actuated
    return jnp.linalg.solve(M, tau - c - e)


def acrobot_lagrangian_energy(x, mp):
    return acrobot_kinetic(x[:2], x[2:], mp) + acrobot_potential(x[:2], mp)


def rk4_step(f, x, h):
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


# ----------------------------------------------------------------------------- two-input unicycle
# A nonlinear problem with m = 2: a unicycle (px, py, heading) driven by speed and turn rate,
# with a state-input cross term in the running cost so that l_ux is not zero.

UNI_GOAL = np.array([1.0, 0.5, 0.5 * np.pi])


def unicycle_dynamics(x, u, p):
    px, py, th = x[0], x[1], x[2]
    v, w = u[0], u[1]
    return jnp.stack([px + p["dt"] * v * jnp.cos(th), py + p["dt"] * v * jnp.sin(th), th + p["dt"] * w])


def unicycle_running_cost(x, u, p):
    e = x - p["goal"]
    return (0.5 * p["r"] * jnp.sum(u * u) + 0.5 * p["q"] * jnp.sum(e * e)
            + p["cross"] * u[0] * jnp.sin(x[2]) * u[1])


def unicycle_final_cost(x, p):
    e = x - p["goal"]
    return 0.5 * p["qf"] * jnp.sum(e * e)


UNICYCLE = jilqr.Problem(unicycle_dynamics, unicycle_running_cost, unicycle_final_cost)


def unicycle_params(dtype=jnp.float64):
    p = dict(dt=0.1, r=0.1, q=0.01, qf=20.0, cross=0.02)
    out = {k: jnp.asarray(v, dtype) for k, v in p.items()}
    out["goal"] = jnp.asarray(UNI_GOAL, dtype)
    return out


def single_shooting_cost(problem, x0, U, params):
    """sum l(x_i, u_i) + l_f(x_N) along the rollout of U from x0: its own `lax.scan`,
    independent of jilqr.rollout."""

    def step(x, u):
        return problem.dynamics(x, u, params), problem.running_cost(x, u, params)

    x_final, running = jax.lax.scan(step, x0, U)
    return jnp.sum(running) + problem.final_cost(x_final, params)


def python_rollout(dynamics, x0, U, params):
    """The states of a Python loop over `dynamics` (not jilqr.rollout, not a `lax.scan`).

    Each step is one jitted call: eagerly, every operation of the dynamics compiled a
    program of its own, and `jnp.stack` of N + 1 states compiled one more (1.3 s for the
    acrobot's 1001)."""
    step = jax.jit(dynamics)
    X = [jnp.asarray(x0)]
    for u in np.asarray(U):
        X.append(step(X[-1], u, params))
    return jnp.asarray(np.stack([np.asarray(x) for x in X]))


def riccati_gains(problem, X, U, params):
    """Feedback gains K (N, m, n) of the Gauss-Newton LQR expansion of `problem` around
    (X, U), mu = 0: numpy Riccati recursion on jax.jacfwd / jax.hessian of the problem's own
    functions (not jilqr.parts.derivatives, not jilqr's backward pass)."""
    X, U = np.asarray(X), np.asarray(U)
    N, m = U.shape
    n = X.shape[1]
    fx = jax.jit(jax.jacfwd(problem.dynamics, argnums=0))
    fu = jax.jit(jax.jacfwd(problem.dynamics, argnums=1))
    lx = jax.jit(jax.grad(problem.running_cost, argnums=0))
    lu = jax.jit(jax.grad(problem.running_cost, argnums=1))
    H = jax.jit(jax.hessian(problem.running_cost, argnums=(0, 1)))
    Vx = np.asarray(jax.grad(problem.final_cost)(X[-1], params))
    Vxx = np.asarray(jax.hessian(problem.final_cost)(X[-1], params))
    K = np.zeros((N, m, n))
    for i in reversed(range(N)):
        x, u = X[i], U[i]
        A, B = np.asarray(fx(x, u, params)), np.asarray(fu(x, u, params))
        (hxx, hxu), (hux, huu) = [[np.asarray(b) for b in row] for row in H(x, u, params)]
        Qx = np.asarray(lx(x, u, params)) + A.T @ Vx
        Qu = np.asarray(lu(x, u, params)) + B.T @ Vx
        Qxx = hxx + A.T @ Vxx @ A
        Quu = huu + B.T @ Vxx @ B
        Qux = hux + B.T @ Vxx @ A
        K[i] = -np.linalg.solve(Quu, Qux)
        k = -np.linalg.solve(Quu, Qu)
        Vx = Qx + K[i].T @ Quu @ k + K[i].T @ Qu + Qux.T @ k
        Vxx = Qxx + K[i].T @ Quu @ K[i] + K[i].T @ Qux + Qux.T @ K[i]
        Vxx = 0.5 * (Vxx + Vxx.T)
    return K


# ----------------------------------------------------------------------------- pendulum closed loops
# Shared by several test files (and the subprocesses they start): one goal function and one
# MPCOptions per scenario, so that equal programs compile once.


def pendulum_goal(x, params):
    """Distance of the pendulum from the upright at rest."""
    return jnp.abs(jilqr.costs.wrap(x[0] - jnp.pi)) + 0.1 * jnp.abs(x[1])


# the sweep scenario (tests/test_sweep.py, tests/test_sweep_multiprocess.py)
SWEEP_OPTS = jilqr.mpc.MPCOptions(goal_error=pendulum_goal, goal_tol=0.05, max_steps=80)
SWEEP_X0 = jnp.zeros(2)
SWEEP_GRID = dict(seeds=(0, 1, 2, 3), noise_stds=(0.0, 0.3), inits=("zero", "sine"), horizon=30)
SWEEP_BATCH = 3  # 16 tasks: 6 batches, the last holding one task
SWEEP_ARGS = {"system": "pendulum", "max_steps": 80}

# the model-correction scenario (tests/test_correction.py, tests/test_correction_loop.py)
CORRECTION_N = 30
CORRECTION_OPTS = jilqr.mpc.MPCOptions(goal_error=pendulum_goal, goal_tol=0.05, max_steps=120)
# The pendulum's model is not linear in the mass (u / (m l^2)): the first Gauss-Newton
# steps, linearized at the nominal mass, undershoot, and the rest of the error decays as
# fast as the excitation of the latest steps outweighs the (forgotten) older ones; a faster
# forgetting than the default 0.99 makes that quicker (0.15 % left after 40 steps here).
CORRECTION_PARAMS = jilqr.mpc.ParameterEstimator(names=("mass",), forgetting=0.95)
CORRECTION_IDENT = jilqr.mpc.ParameterEstimator(names=("mass",), forgetting=0.95, identify_steps=6,
                                            probe_amplitude=0.8, probe_period=8)


def correction_run_fixed(correction, *, steps=40, plant=None, plant_params=None, key=0, noise=0.0,
                         dtype=jnp.float64, bounds=None, params=None):
    """`jilqr.mpc.run_fixed` of the correction scenario with estimator `correction`."""
    p = pendulum_params(dtype) if params is None else params
    return jilqr.mpc.run_fixed(PENDULUM, jnp.zeros(2, dtype), jnp.zeros((CORRECTION_N, 1), dtype), p,
                               steps=steps, key=jax.random.PRNGKey(key), noise_std=noise,
                               options=CORRECTION_OPTS.replace(correction=correction),
                               plant=jilqr.mpc.Plant(plant, plant_params), bounds=bounds)


# ----------------------------------------------------------------------------- a rigid body on a quaternion


RIGID_BODY_DT = 0.1


def rigid_body(x, u, p, inertia=(1.0, 2.0, 3.0), dt=RIGID_BODY_DT):
    """A torque-driven rigid body, x = (q, w): Euler's equations for the body rates w, then
    q <- q exp(dt w) (`jilqr.manifolds`' quaternion maps); `p` is unused."""
    q, w = x[:4], x[4:]
    Jd = jnp.asarray(inertia, x.dtype)
    w_next = w + dt * (u - jnp.cross(w, Jd * w)) / Jd
    return jnp.concatenate([quaternion_product(q, quaternion_exp(dt * w_next)), w_next])


# ----------------------------------------------------------------------------- attitude problem
# The rigid body turned from rest to a goal attitude, shared by tests/test_manifolds.py and
# tests/test_shooting.py. params: the weight of the running attitude cost.

ATTITUDE_N = 30
ATTITUDE_GOAL = np.asarray(quaternion_exp(jnp.asarray(2.0 * np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0))))
ATTITUDE_STATE = Product(UnitQuaternion(), Euclidean(3))
ATTITUDE_X0 = np.array([1.0, 0, 0, 0, 0, 0, 0])
ATTITUDE_W = 0.1
ATTITUDE_OPTS = jilqr.Options(max_iterations=100, tol=1e-10)


def attitude_running_cost(x, u, p):
    qg = jnp.asarray(ATTITUDE_GOAL, x.dtype)
    return p * (1 - jnp.dot(qg, x[:4]) ** 2) + 0.01 * jnp.sum(x[4:] ** 2) + 0.01 * jnp.sum(u * u)


def attitude_final_cost(x, p):
    qg = jnp.asarray(ATTITUDE_GOAL, x.dtype)
    return 50.0 * (1 - jnp.dot(qg, x[:4]) ** 2) + jnp.sum(x[4:] ** 2)


ATTITUDE = jilqr.Problem(rigid_body, attitude_running_cost, attitude_final_cost, state=ATTITUDE_STATE)


# ----------------------------------------------------------------------------- model files


def package_asset(package, *parts):
    """The path of a file shipped inside an installed package (gymnasium's and dm_control's
    MJCF files); the test is skipped when the package is not installed."""
    import pytest

    spec = importlib.util.find_spec(package)
    if spec is None:
        pytest.skip(f"{package} is not installed")
    return os.path.join(spec.submodule_search_locations[0], *parts)
