"""Shared test problems: a linear-quadratic problem with a dense KKT answer, a pendulum."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import jilqr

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
