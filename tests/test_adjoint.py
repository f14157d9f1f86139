"""Gradients of a solve: dense KKT derivatives, finite differences, implicit vs unrolled,
vmap, memory, MPC, and the unsupported cases.

Compilation dominates the run time of this file, so every test reuses a few compiled
problems: one LQ shape, one pendulum horizon, one acrobot horizon.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import LQ, PENDULUM, compiled_programs, lq_kkt_solution, pendulum_params, random_lq
from hypothesis import given, settings
from hypothesis import strategies as st

import jilqr
from jilqr.systems import acrobot

LQ_SHAPE = (3, 2, 5)  # n, m, N
LQ_OPTS = jilqr.Options(tol=1e-12, max_iterations=20)
PEND_N = 25
PEND_OPTS = jilqr.Options(tol=1e-13, max_iterations=60)


def fd(f, h):
    """Fourth-order central difference of a scalar function of a scalar offset."""
    return (8.0 * (f(h) - f(-h)) - (f(2 * h) - f(-2 * h))) / (12.0 * h)


def tree_dot(a, b):
    return sum(jnp.sum(x * y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def tree_bytes(tree):
    return sum(np.asarray(x).nbytes for x in jax.tree.leaves(tree) if hasattr(x, "dtype"))


# ----------------------------------------------------------------------------- LQ, closed form


def lq_kkt_system(p, x0, N):
    """The KKT matrix M and right side b of the LQ problem in w = (X, U, lam), with the
    Lagrangian of jilqr._adjoint: sum l + lam_{i+1}^T (A x + B u + c - x_{i+1})
    + lam_0^T (x0 - x_0). M is linear in (A, B, Q, R, S, Qf) up to its -I blocks; b is
    linear in (q, r, qf, c, x0)."""
    n, m = p["B"].shape
    nx, nu = (N + 1) * n, N * m
    ix = lambda i: slice(i * n, (i + 1) * n)  # noqa: E731
    iu = lambda i: slice(nx + i * m, nx + (i + 1) * m)  # noqa: E731
    il = lambda i: slice(nx + nu + i * n, nx + nu + (i + 1) * n)  # noqa: E731
    size = 2 * nx + nu
    M = np.zeros((size, size))
    b = np.zeros(size)
    I = np.eye(n)
    for i in range(N):
        # stationarity in x_i and u_i
        M[ix(i), ix(i)] = p["Q"]
        M[ix(i), iu(i)] = p["S"]
        M[ix(i), il(i + 1)] = p["A"].T
        M[ix(i), il(i)] = -I
        b[ix(i)] = -p["q"]
        M[iu(i), ix(i)] = p["S"].T
        M[iu(i), iu(i)] = p["R"]
        M[iu(i), il(i + 1)] = p["B"].T
        b[iu(i)] = -p["r"]
        # dynamics, in the rows of lam_{i+1}
        M[il(i + 1), ix(i)] = p["A"]
        M[il(i + 1), iu(i)] = p["B"]
        M[il(i + 1), ix(i + 1)] = -I
        b[il(i + 1)] = -p["c"]
    M[ix(N), ix(N)] = p["Qf"]
    M[ix(N), il(N)] = -I
    b[ix(N)] = -p["qf"]
    M[il(0), ix(0)] = -I
    b[il(0)] = -x0
    return M, b


def lq_cost_derivative(p, X, U, dX, dU, dp):
    """Total derivative of the cost sum l(x_i, u_i) + l_f(x_N) along (dX, dU, dp)."""
    Q, R, S = p["Q"], p["R"], p["S"]
    xs = X[:-1]
    d = np.sum((xs @ Q + U @ S.T + p["q"]) * dX[:-1]) + np.sum((U @ R + xs @ S + p["r"]) * dU)
    d += (X[-1] @ p["Qf"] + p["qf"]) @ dX[-1]
    d += np.sum(0.5 * np.einsum("ij,jk,ik->i", xs, dp["Q"], xs)) + np.sum(0.5 * np.einsum("ij,jk,ik->i", U, dp["R"], U))
    d += np.sum(xs @ dp["q"]) + np.sum(U @ dp["r"]) + np.sum(np.einsum("ij,jk,ik->i", xs, dp["S"], U))
    d += 0.5 * X[-1] @ dp["Qf"] @ X[-1] + dp["qf"] @ X[-1]
    return d


def lq_kkt_derivative(p, x0, N, dp, dx0):
    """Exact directional derivative (dX, dU) of the LQ optimum: M dw = db - dM w."""
    n, m = p["B"].shape
    M, b = lq_kkt_system(p, x0, N)
    w = np.linalg.solve(M, b)
    zero = {k: np.zeros_like(v) for k, v in p.items()}
    M_d, b_d = lq_kkt_system(dp, dx0, N)
    M_0, _ = lq_kkt_system(zero, np.zeros(n), N)
    dw = np.linalg.solve(M, b_d - (M_d - M_0) @ w)
    nx = (N + 1) * n
    return w[:nx].reshape(N + 1, n), w[nx:nx + N * m].reshape(N, m), dw[:nx].reshape(N + 1, n), \
        dw[nx:nx + N * m].reshape(N, m)


def random_direction(rng, p):
    d = {k: rng.normal(size=np.shape(v)) for k, v in p.items()}
    for k in ("Q", "R", "Qf"):  # the dense KKT system reads the symmetric part only
        d[k] = 0.5 * (d[k] + d[k].T)
    return d


def lq_case(seed):
    n, m, N = LQ_SHAPE
    rng = np.random.default_rng(seed)
    p = random_lq(rng, n, m)
    x0 = rng.normal(size=n)
    WX, WU = rng.normal(size=(N + 1, n)), rng.normal(size=(N, m))
    return rng, p, x0, WX, WU


def lq_loss(x0, U0, p, WX, WU, adjoint=jilqr.ImplicitAdjoint(), options=LQ_OPTS):
    sol = jilqr.solve(LQ, x0, U0, p, options, adjoint=adjoint)
    return jnp.sum(WX * sol.X) + jnp.sum(WU * sol.U) + sol.cost


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_lq_gradient_and_tangent_match_dense_kkt_derivative(seed):
    n, m, N = LQ_SHAPE
    rng, p, x0, WX, WU = lq_case(seed)
    dp, dx0 = random_direction(rng, p), rng.normal(size=n)
    X, U, dX, dU = lq_kkt_derivative(p, x0, N, dp, dx0)
    d_cost = lq_cost_derivative(p, X, U, dX, dU, dp)
    exact = float(np.sum(WX * dX) + np.sum(WU * dU) + d_cost)
    pj = jax.tree.map(jnp.asarray, p)
    U0 = jnp.asarray(rng.normal(size=(N, m)))
    # reverse mode
    gx0, gU0, gp = jax.grad(lq_loss, argnums=(0, 1, 2))(jnp.asarray(x0), U0, pj, WX, WU)
    reverse = float(jnp.dot(gx0, dx0) + tree_dot(gp, dp))
    np.testing.assert_allclose(reverse, exact, rtol=1e-8, atol=1e-10)
    np.testing.assert_array_equal(gU0, 0.0)  # the optimum does not depend on U0
    # forward mode
    sol, tangent = jax.jvp(lambda x0, p: jilqr.solve(LQ, x0, U0, p, LQ_OPTS), (jnp.asarray(x0), pj),
                           (jnp.asarray(dx0), jax.tree.map(jnp.asarray, dp)))
    np.testing.assert_allclose(sol.X, X, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tangent.X, dX, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(tangent.U, dU, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(tangent.cost, d_cost, rtol=1e-8, atol=1e-9)
    np.testing.assert_array_equal(tangent.K, 0.0)
    # envelope theorem: d cost / d x0 = lam_0 at the optimum
    _, tangent_x0 = jax.jvp(lambda x0, p: jilqr.solve(LQ, x0, U0, p, LQ_OPTS), (jnp.asarray(x0), pj),
                            (jnp.asarray(dx0), jax.tree.map(jnp.zeros_like, pj)))
    lam_0 = jilqr.optimality(LQ, sol.X, sol.U, pj).costate[0]
    np.testing.assert_allclose(tangent_x0.cost, jnp.dot(lam_0, dx0), rtol=1e-8, atol=1e-10)


def test_vmap_of_grad_and_grad_of_vmap():
    n, m, N = LQ_SHAPE
    _, p, _, WX, WU = lq_case(2)
    pj = jax.tree.map(jnp.asarray, p)
    x0s = jnp.asarray(np.random.default_rng(3).normal(size=(3, n)))
    U0 = jnp.zeros((N, m))
    grad = jax.grad(lq_loss, argnums=(0, 2))
    singles = [grad(x0s[b], U0, pj, WX, WU) for b in range(3)]
    batched = jax.vmap(grad, in_axes=(0, None, None, None, None))(x0s, U0, pj, WX, WU)
    for b in range(3):
        for a, c in zip(jax.tree.leaves(singles[b]), jax.tree.leaves(jax.tree.map(lambda v: v[b], batched))):
            np.testing.assert_allclose(a, c, rtol=1e-10, atol=1e-12)
    total = lambda x0s, p: jnp.sum(  # noqa: E731
        jax.vmap(lq_loss, in_axes=(0, None, None, None, None))(x0s, U0, p, WX, WU))
    gx, gp = jax.grad(total, argnums=(0, 1))(x0s, pj)
    for b in range(3):
        np.testing.assert_allclose(gx[b], singles[b][0], rtol=1e-10, atol=1e-12)
    summed = jax.tree.map(lambda *v: sum(v), *[s[1] for s in singles])
    for a, c in zip(jax.tree.leaves(gp), jax.tree.leaves(summed)):
        np.testing.assert_allclose(a, c, rtol=1e-9, atol=1e-11)


def test_saddle_point_derivative_is_exact_and_flagged():
    """An indefinite LQ problem: its stationary point is a saddle, not a minimum. Every
    Q_uu is invertible, so the implicit derivative exists and matches the dense one."""
    n, m, N = LQ_SHAPE
    rng, p, x0, _, _ = lq_case(4)
    p = dict(p, R=p["R"] - 30.0 * np.eye(m))
    X, U, _ = lq_kkt_solution(p, x0, N)
    dp, dx0 = random_direction(rng, p), rng.normal(size=n)
    _, _, dX, dU = lq_kkt_derivative(p, x0, N, dp, dx0)
    pj = jax.tree.map(jnp.asarray, p)
    opt = jilqr.optimality(LQ, X, U, pj)
    assert float(opt.stationarity) < 1e-9
    assert not bool(opt.local_minimum) and bool(opt.invertible)
    X_dot, U_dot, _ = jilqr.solution_tangent(LQ, jnp.asarray(X), jnp.asarray(U), pj, jnp.asarray(dx0),
                                             jax.tree.map(jnp.asarray, dp))
    np.testing.assert_allclose(X_dot, dX, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(U_dot, dU, rtol=1e-8, atol=1e-9)


def test_singular_kkt_system_gives_nan_gradient_not_a_crash():
    n, m, N = LQ_SHAPE
    _, p, x0, WX, WU = lq_case(5)
    p = dict(p, B=np.zeros_like(p["B"]), R=np.zeros_like(p["R"]), S=np.zeros_like(p["S"]))
    pj = jax.tree.map(jnp.asarray, p)
    def loss_and_solution(x0):
        sol = jilqr.solve(LQ, x0, jnp.zeros((N, m)), pj, LQ_OPTS)
        return jnp.sum(WX * sol.X) + jnp.sum(WU * sol.U) + sol.cost, sol

    g, sol = jax.grad(loss_and_solution, has_aux=True)(jnp.asarray(x0))
    assert sol.status_name != "converged"
    assert not bool(jilqr.optimality(LQ, sol.X, sol.U, pj).invertible)
    assert np.all(np.isnan(g))


# ----------------------------------------------------------------------------- pendulum


@pytest.fixture(scope="module")
def pendulum():
    p = pendulum_params()
    x0 = jnp.array([0.4, -0.2])
    U0 = 0.5 * jnp.ones((PEND_N, 1))
    rng = np.random.default_rng(7)
    W = (jnp.asarray(rng.normal(size=(PEND_N + 1, 2))), jnp.asarray(rng.normal(size=(PEND_N, 1))))
    return p, x0, U0, W


def pend_loss(x0, U0, p, W, adjoint=jilqr.ImplicitAdjoint(), options=PEND_OPTS):
    sol = jilqr.solve(PENDULUM, x0, U0, p, options, adjoint=adjoint)
    return jnp.sum(W[0] * sol.X) + jnp.sum(W[1] * sol.U) + sol.cost, sol


def test_implicit_and_unrolled_agree_on_pendulum(pendulum):
    p, x0, U0, W = pendulum
    (_, sol), g_imp = jax.value_and_grad(pend_loss, argnums=(0, 2), has_aux=True)(x0, U0, p, W)
    assert sol.status_name == "converged"
    g_x0, g_U0, g_p = jax.grad(lambda x0, U0, p: pend_loss(x0, U0, p, W, jilqr.UnrolledAdjoint())[0],
                               argnums=(0, 1, 2))(x0, U0, p)
    rel = max(float(np.max(np.abs(a - b) / (np.abs(b) + 1e-9)))
              for a, b in zip(jax.tree.leaves(g_imp), jax.tree.leaves((g_x0, g_p))))
    print(f"implicit vs unrolled: max rel diff {rel:.1e}")
    for a, b in zip(jax.tree.leaves(g_imp), jax.tree.leaves((g_x0, g_p))):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-9)
    # unrolled: U0 enters only through the finite iteration, and only barely
    assert float(jnp.max(jnp.abs(g_U0))) < 1e-4 * float(jnp.max(jnp.abs(g_imp[0])))


def test_gradient_memory_does_not_grow_with_iterations(pendulum):
    """What reverse mode keeps for the backward pass (the residuals held by the VJP) is the
    same for 2 and 60 iterations. The 2-iteration solve has not converged: it still gets a
    finite gradient, its status says so, and `optimality` shows its KKT residual."""
    p, x0, U0, W = pendulum
    sizes = {}
    for iters in (2, PEND_OPTS.max_iterations):
        opts = PEND_OPTS.replace(max_iterations=iters)
        _, vjp, sol = jax.vjp(lambda x0, p: pend_loss(x0, U0, p, W, options=opts), x0, p, has_aux=True)
        sizes[iters] = tree_bytes(vjp)
        g = vjp(jnp.ones(()))
        assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(g))
        if iters == 2:
            assert sol.status_name == "max_iterations"
            assert float(jilqr.optimality(PENDULUM, sol.X, sol.U, p).stationarity) > 1e-6
    n, m = 2, 1
    assert sizes[2] == sizes[PEND_OPTS.max_iterations]
    assert sizes[2] < 64 * (PEND_N + 1) * (n + m) ** 2 * 8  # O(N), a few arrays of (N, n+m, n+m)


# ----------------------------------------------------------------------------- acrobot, FD


ACRO_N = 100
ACRO_OPTS = jilqr.Options(tol=1e-14, max_iterations=100)
# Reference solves for finite differences take a fixed number of full Gauss-Newton steps with
# no line search and no stopping rule. iLQR's cost-decrease test cannot certify a KKT
# residual below about 1e-10 (the cost is known only to round-off), too loose for the 1e-8
# check of dX/dtheta; these solves reach about 1e-15. They start near the optimum.
EXACT = jilqr.Options(tol=-np.inf, z_min=-np.inf, alphas=(1.0,), max_iterations=20)

@pytest.fixture(scope="module")
def acrobot_case():
    problem = acrobot.problem()
    p = acrobot.default_params(jnp.float64)
    x0 = jnp.array([np.pi - 0.4, 0.3, 0.2, -0.1])
    rng = np.random.default_rng(11)
    WX, WU = jnp.asarray(rng.normal(size=(ACRO_N + 1, 4))), jnp.asarray(rng.normal(size=(ACRO_N, 1)))

    def loss(x0, p, U0, options):
        sol = jilqr.solve(problem, x0, U0, p, options)
        return jnp.sum(WX * sol.X) + jnp.sum(WU * sol.U) + sol.cost, sol

    (_, sol), grads = jax.value_and_grad(loss, argnums=(0, 1), has_aux=True)(x0, p, jnp.zeros((ACRO_N, 1)), ACRO_OPTS)
    assert sol.status_name == "converged"

    def polished(x0, p):
        value, s = loss(x0, p, sol.U, EXACT)
        assert float(jilqr.optimality(problem, s.X, s.U, p).stationarity) < 1e-12
        return value

    return polished, x0, p, grads


def _fd_check(loss, x0, p, grad, perturb, h, tol):
    est = fd(lambda t: loss(*perturb(x0, p, t)), h)
    err = abs(float(est) - float(grad)) / abs(float(grad))
    print(f"fd {float(est):.12e} grad {float(grad):.12e} rel err {err:.2e} (tol {tol:.0e})")
    assert err <= tol
    return err


# Relative errors of the fourth-order differences against the implicit gradient, measured
# (float64, x86 CPU) with the steps below, and the tolerances: about 30-100x the measured
# error, since the round-off part of a finite difference changes from platform to platform.
# x0[i], step 1e-4: measured 5.3e-11, 9.9e-12, 1.3e-11, 1.4e-10.
X0_TOL = (5e-9, 1e-9, 1e-9, 5e-9)


@pytest.mark.parametrize("i", range(4))
def test_acrobot_gradient_x0_vs_finite_differences(acrobot_case, i):
    loss, x0, p, (g_x0, _) = acrobot_case
    _fd_check(loss, x0, p, g_x0[i], lambda x0, p, t: (x0.at[i].add(t), p), 1e-4, X0_TOL[i])


MODEL_AND_COST = {
    "m1": lambda p, t: p._replace(model=p.model._replace(m1=p.model.m1 + t)),
    "m2": lambda p, t: p._replace(model=p.model._replace(m2=p.model.m2 + t)),
    "state_weight": lambda p, t: p._replace(cost=p.cost._replace(state_weight=p.cost.state_weight + t)),
    "input_weight": lambda p, t: p._replace(cost=p.cost._replace(input_weight=p.cost.input_weight + t)),
    "final_weight": lambda p, t: p._replace(cost=p.cost._replace(final_weight=p.cost.final_weight + t)),
    "W[1]": lambda p, t: p._replace(cost=p.cost._replace(W=p.cost.W.at[1].add(t))),
}
GRAD_OF = {
    "m1": lambda g: g.model.m1,
    "m2": lambda g: g.model.m2,
    "state_weight": lambda g: g.cost.state_weight,
    "input_weight": lambda g: g.cost.input_weight,
    "final_weight": lambda g: g.cost.final_weight,
    "W[1]": lambda g: g.cost.W[1],
}
# Steps near the best of 1e-6 ... 1e-2 for each parameter; the measured errors with them were
# m1 2.1e-10, m2 7.3e-11, state_weight 4.1e-9 (its gradient, -3.8, is small beside the loss),
# input_weight 2.8e-10, final_weight 4.6e-10, W[1] 1.0e-10.
STEP = {"m1": 1e-4, "m2": 1e-4, "state_weight": 1e-4, "input_weight": 1e-6, "final_weight": 1e-2, "W[1]": 1e-4}
TOL = {"m1": 1e-8, "m2": 5e-9, "state_weight": 2e-7, "input_weight": 2e-8, "final_weight": 2e-8, "W[1]": 5e-9}


@pytest.mark.parametrize("name", list(MODEL_AND_COST))
def test_acrobot_gradient_masses_and_weights_vs_finite_differences(acrobot_case, name):
    loss, x0, p, (_, g_p) = acrobot_case
    _fd_check(loss, x0, p, GRAD_OF[name](g_p), lambda x0, p, t: (x0, MODEL_AND_COST[name](p, t)), STEP[name],
              TOL[name])


# ----------------------------------------------------------------------------- MPC


def test_mpc_closed_loop_gradient_vs_finite_differences():
    """d(final error of a 4-step closed loop)/d(model mass), the plant's mass being 1.2.
    Every solve takes EXACT's 20 full steps (the first one cold), so that finite differences
    see the exact closed loop."""
    p = pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(1.2))
    opts = jilqr.mpc.MPCOptions(solver=EXACT)

    def final_error(mass):
        r = jilqr.mpc.run_fixed(PENDULUM, jnp.array([0.3, 0.0]), jnp.zeros((15, 1)), dict(p, mass=mass),
                                    steps=4, options=opts, plant=jilqr.mpc.Plant(params=plant_p))
        x = r.log.x[-1]
        return jnp.sum((x - jnp.array([jnp.pi, 0.0])) ** 2), r

    f = jax.jit(jax.value_and_grad(final_error, has_aux=True))
    (_, r), g = f(jnp.asarray(1.0))
    assert np.all(np.diff(np.asarray(r.log.cost)) < 0)  # the plans improve as the pendulum rises
    est = fd(lambda t: f(1.0 + t)[0][0], 1e-3)
    err = abs(float(est) - float(g)) / abs(float(g))
    print(f"MPC fd {float(est):.10e} grad {float(g):.10e} rel err {err:.2e}")
    assert err <= 5e-11  # measured 4.5e-13


def test_a_gradient_reuses_the_compiled_solve():
    """`jax.grad` after a solve compiles the tangent's programs, not the solve once more: the
    primal runs through a `custom_jvp` call that `jax.linearize` evaluates as it is (a bare
    `jit` call would be partially evaluated, traced anew and compiled a second time). The
    tangent rule itself is one jitted program (`_tangent_program`, jilqr/_adjoint.py), not
    its operations one by one. A problem of its own (a new dynamics function: no other test
    can have compiled it, in this module or an earlier one of the process), so that the
    tangent does compile here."""
    n, m, N = 3, 2, 4
    rng = np.random.default_rng(7)
    p = jax.tree.map(jnp.asarray, random_lq(rng, n, m))
    x0, U0 = jnp.asarray(rng.normal(size=n)), jnp.zeros((N, m))
    problem = jilqr.Problem(lambda x, u, p: LQ.dynamics(x, u, p), LQ.running_cost, LQ.final_cost)
    jilqr.solve(problem, x0, U0, p, LQ_OPTS)
    _, compiled = compiled_programs(jax.grad(lambda x0: jilqr.solve(problem, x0, U0, p, LQ_OPTS).cost), x0)
    assert "jit(_tangent_program)" in compiled, compiled
    assert "jit(_solve)" not in compiled, compiled


# ----------------------------------------------------------------------------- unsupported


def test_second_order_derivatives_raise_not_implemented():
    n, m, N = LQ_SHAPE
    _, p, x0, _, _ = lq_case(0)
    pj = jax.tree.map(jnp.asarray, p)
    cost = lambda x0: jilqr.solve(LQ, x0, jnp.zeros((N, m)), pj, LQ_OPTS).cost  # noqa: E731
    with pytest.raises(NotImplementedError, match="second-order"):
        jax.hessian(cost)(jnp.asarray(x0))
    with pytest.raises(NotImplementedError, match="second-order"):
        jax.grad(lambda x0: jax.grad(cost)(x0)[0])(jnp.asarray(x0))


def test_adjoints_are_hashable_and_checked():
    assert jilqr.ImplicitAdjoint() == jilqr.ImplicitAdjoint()
    assert hash(jilqr.UnrolledAdjoint()) == hash(jilqr.UnrolledAdjoint())
    with pytest.raises(TypeError, match="adjoint"):
        jilqr.solve(LQ, jnp.zeros(3), jnp.zeros((5, 2)), None, adjoint="implicit")
