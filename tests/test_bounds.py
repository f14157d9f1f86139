"""Input bounds: the box QP, the bounded backward pass, solve / vmap / grad / float32.

References are independent of the solver: scipy's bounded-variable least squares (an exact
active-set method) on the single-shooting QP of an LQ problem, jax.grad of the single-shooting
cost of a nonlinear problem, scipy's L-BFGS-B from the returned point, finite differences.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from helpers import LQ, PENDULUM, pendulum_params, random_lq
from helpers import backward_pass as jit_backward_pass
from helpers import derivatives as jit_derivatives
from hypothesis import given, settings
from hypothesis import strategies as st

import jilqr
from jilqr.parts import backward_pass, box_qp

TIGHT = jilqr.Options(tol=1e-13, max_iterations=100)
jit_box_qp = jax.jit(box_qp)  # eagerly, each operation outside its while loop compiles on its own


def lq_single_shooting(p, x0, N):
    """The LQ cost as a function of u = vec(U): 1/2 u^T Hess u + grad^T u + const, built by
    eliminating the states (no solver code involved)."""
    A, B, c = p["A"], p["B"], p["c"]
    n, m = B.shape
    F = [np.eye(n)]
    G = [np.zeros((n, N * m))]
    h = [np.zeros(n)]
    for i in range(N):
        Gi = A @ G[i]
        Gi[:, i * m:(i + 1) * m] += B
        F.append(A @ F[i])
        G.append(Gi)
        h.append(A @ h[i] + c)
    Hess = np.zeros((N * m, N * m))
    grad = np.zeros(N * m)
    for i in range(N + 1):
        xc = F[i] @ x0 + h[i]
        if i < N:
            E = np.zeros((m, N * m))
            E[:, i * m:(i + 1) * m] = np.eye(m)
            Hess += G[i].T @ p["Q"] @ G[i] + E.T @ p["R"] @ E + G[i].T @ p["S"] @ E + E.T @ p["S"].T @ G[i]
            grad += G[i].T @ (p["Q"] @ xc + p["q"]) + E.T @ (p["r"] + p["S"].T @ xc)
        else:
            Hess += G[i].T @ p["Qf"] @ G[i]
            grad += G[i].T @ (p["Qf"] @ xc + p["qf"])
    return Hess, grad, np.stack(F), np.stack(G), np.stack(h)


def dense_box_qp(Hess, grad, lo, hi):
    """min 1/2 u^T H u + g^T u on a box, as the bounded least-squares problem
    min |R u + R^-T g|^2 with H = R^T R, solved by scipy's BVLS (exact active set)."""
    R = np.linalg.cholesky(Hess).T
    b = -np.linalg.solve(R.T, grad)
    res = scipy.optimize.lsq_linear(R, b, bounds=(lo, hi), method="bvls", tol=1e-15, lsmr_tol=None)
    return res.x


# ----------------------------------------------------------------------------- the QP itself


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 4))
def test_box_qp_matches_bvls(seed, m):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, m))
    H = A @ A.T + 0.1 * np.eye(m)
    g = 3 * rng.normal(size=m)
    lo = -rng.uniform(0.0, 1.0, m)
    hi = rng.uniform(0.0, 1.0, m)
    lo[0] = -np.inf  # one free side
    x = jit_box_qp(H, g, lo, hi, np.zeros(m))
    ref = dense_box_qp(H, g, np.where(np.isinf(lo), -1e300, lo), hi)
    assert bool(x.ok)
    np.testing.assert_allclose(np.asarray(x.x), ref, atol=1e-9)
    assert np.all(np.asarray(x.x) >= lo - 1e-15) and np.all(np.asarray(x.x) <= hi + 1e-15)


def test_box_qp_reports_indefinite_hessian():
    H = jnp.asarray([[1.0, 0.0], [0.0, -1.0]])
    r = jit_box_qp(H, np.ones(2), -np.ones(2) * 10, np.ones(2) * 10, np.zeros(2))
    assert not bool(r.ok)


# ----------------------------------------------------------------------------- backward pass paths


def _pendulum_derivs(N=40):
    p = pendulum_params()
    U = 0.5 * np.sin(np.arange(N) / 5.0)[:, None]
    X, _ = jilqr.rollout(PENDULUM, np.zeros(2), U, p)
    return jit_derivatives(PENDULUM, X, U, p), U


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_scalar_and_general_bounded_paths_agree(mu):
    d, U = _pendulum_derivs()
    bounds = (-0.6 - U, 0.6 - U)  # limits of du for |u| <= 0.6
    a = jit_backward_pass(d, mu, bounds=bounds)
    b = jit_backward_pass(d, mu, bounds=bounds, general=True)
    assert bool(a.ok) and bool(b.ok)
    clamped = np.asarray((a.k <= bounds[0]) | (a.k >= bounds[1]))
    assert clamped.sum() > 3  # the test exercises active bounds
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-10, rtol=1e-10)
    # clamped rows have zero feedback
    assert np.all(np.asarray(a.K)[clamped[:, 0]] == 0.0)


def test_infinite_bounds_equal_unbounded():
    d, _ = _pendulum_derivs()
    inf = np.full((40, 1), np.inf)
    a = jit_backward_pass(d, 0.0, bounds=(-inf, inf), general=True)
    b = jit_backward_pass(d, 0.0)
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-11, rtol=1e-11)


# ----------------------------------------------------------------------------- LQ against a dense box QP


# Bound widths relative to the free optimum's median |u|: 0 (every input pinned at 0), half
# (about half the components cut), exactly 1 (the median component's free optimum lies
# exactly on its bound: a degenerate active set), and infinity (no bound active).
WIDTHS = (0.0, 0.5, 1.0, np.inf)


@settings(max_examples=10)
@given(st.integers(0, 10_000), st.sampled_from([(2, 1), (3, 2)]), st.sampled_from(WIDTHS))
def test_lq_with_bounds_matches_dense_box_qp(seed, nm, relative_width):
    n, m = nm
    N = 8
    rng = np.random.default_rng(seed)
    p = random_lq(rng, n, m)
    x0 = 2 * rng.normal(size=n)
    Hess, grad, *_ = lq_single_shooting(p, x0, N)
    u_free = np.linalg.solve(Hess, -grad)
    width = relative_width * np.abs(u_free)[np.argsort(np.abs(u_free))[len(u_free) // 2]]
    lo = np.full(N * m, -width)
    hi = np.full(N * m, width)
    if width == 0:
        ref = np.zeros(N * m)  # every input pinned (BVLS needs lower < upper)
    elif np.isinf(width):
        ref = u_free
    else:
        ref = dense_box_qp(Hess, grad, lo, hi)
    pj = jax.tree.map(jnp.asarray, p)
    sol = jilqr.solve(LQ, jnp.asarray(x0), jnp.zeros((N, m)), pj, TIGHT, bounds=(-width, width))
    assert int(sol.status) == 0, jilqr.Status.name_of(sol.status)
    np.testing.assert_allclose(np.asarray(sol.U).ravel(), ref, atol=1e-8)
    assert np.all(np.abs(np.asarray(sol.U)) <= width)
    if 0 < relative_width < 1:
        assert np.sum(np.isclose(np.abs(ref), width)) >= 1  # some bound is active


def test_lq_bounded_gradient_matches_dense_kkt():
    """d U*/d x0 with the active set held fixed: from the dense QP, u_F = -H_FF^-1 (g_F + H_FA u_A)."""
    rng = np.random.default_rng(3)
    n, m, N = 3, 2, 6
    p = random_lq(rng, n, m)
    x0 = 2 * rng.normal(size=n)
    Hess, grad, F, G, h = lq_single_shooting(p, x0, N)
    u_free = np.linalg.solve(Hess, -grad)
    width = np.median(np.abs(u_free))
    u = dense_box_qp(Hess, grad, np.full(N * m, -width), np.full(N * m, width))
    active = np.isclose(np.abs(u), width, rtol=0, atol=1e-9)
    # d grad / d x0 of the single-shooting gradient: grad(x0) is affine in x0
    eps = 1e-6
    dgrad = np.stack([(lq_single_shooting(p, x0 + eps * e, N)[1] - lq_single_shooting(p, x0 - eps * e, N)[1]) / (2 * eps)
                      for e in np.eye(n)], axis=1)
    fr = ~active
    du = np.zeros((N * m, n))
    du[fr] = -np.linalg.solve(Hess[np.ix_(fr, fr)], dgrad[fr])
    pj = jax.tree.map(jnp.asarray, p)
    jac = jax.jacfwd(lambda x: jilqr.solve(LQ, x, jnp.zeros((N, m)), pj, TIGHT, bounds=(-width, width)).U)(jnp.asarray(x0))
    np.testing.assert_allclose(np.asarray(jac).reshape(N * m, n), du, atol=1e-7)
    # reverse mode agrees with forward mode
    w = jnp.asarray(rng.normal(size=(N, m)))
    g = jax.grad(lambda x: jnp.sum(w * jilqr.solve(LQ, x, jnp.zeros((N, m)), pj, TIGHT, bounds=(-width, width)).U))(jnp.asarray(x0))
    np.testing.assert_allclose(np.asarray(g), np.einsum("ij,ijk->k", np.asarray(w), np.asarray(jac)), atol=1e-9)


# ----------------------------------------------------------------------------- a nonlinear problem


N_PEND = 60
U_MAX = 1.0


@pytest.fixture(scope="module")
def pendulum_bounded():
    p = pendulum_params()
    x0 = jnp.zeros(2)
    opts = jilqr.Options(tol=1e-12, max_iterations=300)
    solve = jax.jit(lambda x0, p, hi: jilqr.solve(PENDULUM, x0, jnp.zeros((N_PEND, 1)), p, opts, bounds=(-hi, hi)))
    sol = solve(x0, p, jnp.asarray(U_MAX))
    return p, x0, solve, sol


def _single_shooting_cost(p, x0):
    def J(u):
        _, cost = jilqr.rollout(PENDULUM, x0, u.reshape(N_PEND, 1), p)
        return cost

    return J


def test_nonlinear_bounded_kkt_point(pendulum_bounded):
    p, x0, _, sol = pendulum_bounded
    U = np.asarray(sol.U).ravel()
    assert int(sol.status) == 0
    assert np.all(np.abs(U) <= U_MAX)
    on_bound = np.isclose(np.abs(U), U_MAX, rtol=0, atol=0)
    assert on_bound.sum() >= 10, "the limit should be active on many stages"
    J = jax.jit(_single_shooting_cost(p, x0))
    g = np.asarray(jax.grad(J)(jnp.asarray(U)))
    # projected gradient of the single-shooting cost (independent of the solver's costates)
    pg = np.where((U >= U_MAX) & (g < 0), 0.0, np.where((U <= -U_MAX) & (g > 0), 0.0, g))
    assert np.max(np.abs(pg)) < 1e-6 * max(1.0, np.max(np.abs(g)))
    # the solver's own check agrees
    opt = jilqr.optimality(PENDULUM, sol.X, sol.U, p, bounds=(-U_MAX, U_MAX))
    assert float(opt.stationarity) < 1e-6
    # a general-purpose bounded optimizer started here finds nothing better nearby
    res = scipy.optimize.minimize(lambda u: float(J(jnp.asarray(u))), U, jac=lambda u: np.asarray(jax.grad(J)(jnp.asarray(u))),
                                  method="L-BFGS-B", bounds=[(-U_MAX, U_MAX)] * N_PEND, options=dict(maxiter=200))
    assert res.fun >= float(sol.cost) - 1e-8 * abs(float(sol.cost))


def test_nonlinear_bounded_gradients_finite_differences(pendulum_bounded):
    """Derivatives in x0, params and the limit itself, at a solution with clamped inputs,
    against central differences (the perturbations keep the active set)."""
    p, x0, solve, sol = pendulum_bounded

    def cost(x0, g, hi):
        return solve(x0, {**p, "g": g}, hi).cost

    args = (x0 + jnp.asarray([0.05, 0.0]), p["g"], jnp.asarray(U_MAX))
    grads = jax.grad(cost, argnums=(0, 1, 2))(*args)
    eps = 1e-5
    fd_x = [(cost(args[0] + eps * e, args[1], args[2]) - cost(args[0] - eps * e, args[1], args[2])) / (2 * eps)
            for e in jnp.eye(2)]
    fd_g = (cost(args[0], args[1] + eps, args[2]) - cost(args[0], args[1] - eps, args[2])) / (2 * eps)
    fd_b = (cost(args[0], args[1], args[2] + eps) - cost(args[0], args[1], args[2] - eps)) / (2 * eps)
    np.testing.assert_allclose(np.asarray(grads[0]), np.asarray(fd_x), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(float(grads[1]), float(fd_g), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(float(grads[2]), float(fd_b), rtol=1e-5, atol=1e-7)
    assert float(grads[2]) < 0  # a looser limit can only lower the optimal cost


@pytest.mark.slow  # compile-bound (> 100 s on a loaded 2-core machine); make test-all runs it
def test_vmapped_bounds_equal_single_solves(pendulum_bounded):
    p, x0, solve, _ = pendulum_bounded
    his = jnp.asarray([0.8, 1.5, 3.0])
    batch = jax.vmap(lambda hi: solve(x0, p, hi))(his)
    for i, hi in enumerate(his):
        single = solve(x0, p, hi)
        np.testing.assert_allclose(np.asarray(batch.U[i]), np.asarray(single.U), atol=1e-10)
        assert np.all(np.abs(np.asarray(batch.U[i])) <= float(hi))


def test_float32_bounded_solve_matches_float64(pendulum_bounded):
    p64, x0, _, sol64 = pendulum_bounded
    p32 = pendulum_params(jnp.float32)
    sol32 = jilqr.solve(PENDULUM, x0.astype(jnp.float32), jnp.zeros((N_PEND, 1), jnp.float32), p32,
                        jilqr.Options(max_iterations=300), bounds=(-U_MAX, U_MAX))
    assert sol32.U.dtype == jnp.float32
    assert int(sol32.status) == 0
    assert np.all(np.abs(np.asarray(sol32.U)) <= U_MAX)
    # Measured: cost relative difference 1.2e-7 (about 1 eps32), max |U32 - U64| 3.6e-3 (the
    # float32 solve stops at its own tolerance on a flat cost near the saturated arcs).
    # Tolerances 80x and 14x those.
    np.testing.assert_allclose(float(sol32.cost), float(sol64.cost), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(sol32.U), np.asarray(sol64.U), atol=5e-2)


# ----------------------------------------------------------------------------- m = 2, nonlinear


def _two_link_dynamics(x, u, p):
    # a damped planar point mass pushed by two thrusters whose directions rotate with the
    # position (nonlinear in x and u)
    px, py, vx, vy = x
    th = 0.5 * px
    ax = jnp.cos(th) * u[0] - jnp.sin(th) * u[1] - 0.1 * vx
    ay = jnp.sin(th) * u[0] + jnp.cos(th) * u[1] - 0.1 * vy - 0.5 * jnp.sin(py)
    return x + 0.1 * jnp.stack([vx, vy, ax, ay])


def _two_link_cost(x, u, p):
    return 0.1 * jnp.sum(u * u) + 0.01 * jnp.sum(x * x)


def _two_link_final(x, p):
    e = x - jnp.asarray([2.0, -1.0, 0.0, 0.0])
    return 50.0 * jnp.sum(e * e)


TWO = jilqr.Problem(_two_link_dynamics, _two_link_cost, _two_link_final)


def test_two_input_nonlinear_bounded_kkt_point():
    N = 30
    lo, hi = jnp.asarray([-0.5, -0.3]), jnp.asarray([0.5, 0.3])
    sol = jilqr.solve(TWO, jnp.zeros(4), jnp.zeros((N, 2)), None, jilqr.Options(tol=1e-12, max_iterations=200),
                      bounds=(lo, hi))
    U = np.asarray(sol.U)
    assert int(sol.status) == 0
    assert np.all(U >= np.asarray(lo)) and np.all(U <= np.asarray(hi))
    on_bound = (U == np.asarray(lo)) | (U == np.asarray(hi))
    assert on_bound.sum() >= 10

    def J(u):
        return jilqr.rollout(TWO, jnp.zeros(4), u.reshape(N, 2), None)[1]

    g = np.asarray(jax.grad(J)(jnp.asarray(U.ravel()))).reshape(N, 2)
    pg = np.where((U >= np.asarray(hi)) & (g < 0), 0.0, np.where((U <= np.asarray(lo)) & (g > 0), 0.0, g))
    assert np.max(np.abs(pg)) < 1e-6
    res = scipy.optimize.minimize(lambda u: float(J(jnp.asarray(u))), U.ravel(),
                                  jac=lambda u: np.asarray(jax.grad(J)(jnp.asarray(u))), method="L-BFGS-B",
                                  bounds=[(float(lo[j]), float(hi[j])) for _ in range(N) for j in range(2)])
    assert res.fun >= float(sol.cost) - 1e-8 * abs(float(sol.cost))


# ----------------------------------------------------------------------------- bad input


def test_bad_bounds():
    p = pendulum_params()
    U0 = jnp.zeros((5, 1))
    with pytest.raises(ValueError, match=r"lower > upper at index \(3, 0\)"):
        jilqr.solve(PENDULUM, jnp.zeros(2), U0, p, bounds=(jnp.asarray([0, 0, 0, 2.0, 0])[:, None], 1.0))
    with pytest.raises(ValueError, match="does not broadcast"):
        jilqr.solve(PENDULUM, jnp.zeros(2), U0, p, bounds=(jnp.zeros(3), 1.0))
    sol = jilqr.solve(PENDULUM, jnp.zeros(2), U0, p, bounds=(jnp.nan, 1.0))
    assert int(sol.status) == jilqr.Status.INVALID_BOUNDS
    assert np.all(np.isfinite(np.asarray(sol.U))) and np.all(np.isfinite(np.asarray(sol.X)))
    # traced lower > upper cannot raise: it gives the status
    st_ = jax.jit(lambda lo: jilqr.solve(PENDULUM, jnp.zeros(2), U0, p, bounds=(lo, 1.0)).status)(2.0)
    assert int(st_) == jilqr.Status.INVALID_BOUNDS


def test_initial_guess_outside_bounds_is_projected():
    p = pendulum_params()
    U0 = jnp.full((20, 1), 5.0)
    sol = jilqr.solve(PENDULUM, jnp.zeros(2), U0, p, jilqr.Options(max_iterations=1), bounds=(-1.0, 1.0))
    assert np.all(np.abs(np.asarray(sol.U)) <= 1.0)
    X1, _ = jilqr.rollout(PENDULUM, jnp.zeros(2), jnp.clip(U0, -1, 1), p)
    projected = float(jilqr.trajectory_cost(PENDULUM, X1, jnp.clip(U0, -1, 1), p))
    unprojected = float(jilqr.rollout(PENDULUM, jnp.zeros(2), U0, p)[1])
    # The cost the iteration started from (J_old = J_new + actual reduction when accepted,
    # J_new = J_old when rejected) is the projected guess's, not the guess's own.
    h = sol.history
    start = float(h.cost[0]) + (float(h.actual_reduction[0]) if bool(h.accepted[0]) else 0.0)
    np.testing.assert_allclose(start, projected, rtol=1e-12)
    assert abs(unprojected - projected) > 1e-3 * projected  # the projection matters here


# ----------------------------------------------------------------------------- exact Hessian (DDP)


def test_exact_hessian_equals_gauss_newton_on_lq():
    rng = np.random.default_rng(0)
    p = jax.tree.map(jnp.asarray, random_lq(rng, 3, 2))
    a = jilqr.solve(LQ, jnp.ones(3), jnp.zeros((6, 2)), p, TIGHT)
    b = jilqr.solve(LQ, jnp.ones(3), jnp.zeros((6, 2)), p, TIGHT.replace(hessian="exact"))
    np.testing.assert_allclose(np.asarray(a.U), np.asarray(b.U), atol=1e-10)


def test_exact_hessian_backward_pass_at_a_stationary_point():
    """At a stationary point k = 0, so V'_x is the costate and DDP's exact-Hessian gains are
    those of the KKT matrix (the Hessian of the Lagrangian l + lam^T f, formed another way, by
    the adjoint). Gauss-Newton's gains differ there."""
    from jilqr._kkt import kkt_factor
    from jilqr.parts import dynamics_curvature

    p = pendulum_params()
    N = 30
    sol = jilqr.solve(PENDULUM, jnp.asarray([0.3, 0.0]), jnp.zeros((N, 1)), p, TIGHT)
    assert int(sol.status) == 0

    @functools.partial(jax.jit, static_argnames="general")
    def passes(X, U, general):
        d = jilqr.parts.derivatives(PENDULUM, X, U, p)
        second = (dynamics_curvature(PENDULUM, p, 2),
                  (jnp.concatenate([X[:-1], U], axis=1), jnp.arange(U.shape[0], dtype=jnp.int32)))
        return (backward_pass(d, 0.0, second_order=second, general=general, unroll=1),
                backward_pass(d, 0.0, unroll=1), kkt_factor(PENDULUM, X, U, p))

    exact, gn, fac = passes(sol.X, sol.U, False)
    exact_general = passes(sol.X, sol.U, True)[0]
    # Gauss-Newton converges linearly: k is small but not zero, and K differs by O(k)
    assert np.max(np.abs(np.asarray(exact.k))) < 1e-5
    np.testing.assert_allclose(np.asarray(exact.K), np.asarray(fac.K), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(exact_general.K), np.asarray(exact.K), rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(np.asarray(gn.K) - np.asarray(fac.K))) > 1e-4


# Exact-Hessian convergence on a nonlinear problem: against Newton's method on jax.hessian of
# the single-shooting cost, and its quadratic rate (tests/test_references.py).


def test_unrolled_adjoint_with_bounds_and_several_inputs_is_not_supported():
    with pytest.raises(NotImplementedError, match="UnrolledAdjoint with bounds"):
        jilqr.solve(TWO, jnp.zeros(4), jnp.zeros((5, 2)), None, bounds=(-1.0, 1.0), adjoint=jilqr.UnrolledAdjoint())


def test_unrolled_adjoint_with_bounds_m1_matches_implicit():
    p = pendulum_params()
    N = 20
    opts = jilqr.Options(tol=1e-12, max_iterations=40)

    def cost(x0, adjoint):
        return jilqr.solve(PENDULUM, x0, jnp.zeros((N, 1)), p, opts, adjoint=adjoint, bounds=(-1.0, 1.0)).cost

    x0 = jnp.asarray([0.2, 0.0])
    sol = jilqr.solve(PENDULUM, x0, jnp.zeros((N, 1)), p, opts, bounds=(-1.0, 1.0))
    assert int(sol.status) == 0 and int(sol.iterations) < 30
    assert np.sum(np.abs(np.asarray(sol.U)) == 1.0) >= 3
    g_imp = jax.grad(cost)(x0, jilqr.ImplicitAdjoint())
    g_unr = jax.grad(cost)(x0, jilqr.UnrolledAdjoint())
    np.testing.assert_allclose(np.asarray(g_unr), np.asarray(g_imp), rtol=1e-5, atol=1e-7)


# ----------------------------------------------------------------------------- MPC and sweeps


def _pendulum_error(x, params):
    return jnp.abs(jilqr.costs.wrap(x[0] - jnp.pi)) + 0.1 * jnp.abs(x[1])


MPC_OPTS = jilqr.mpc.MPCOptions(max_steps=40, goal_tol=1e-3, goal_error=_pendulum_error)


@pytest.fixture(scope="module")
def bounded_mpc():
    p = pendulum_params()
    run = jax.jit(lambda hi, key, noise: jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((N_PEND, 1)), p, key=key,
                                                       noise_std=noise, options=MPC_OPTS, bounds=(-hi, hi)))
    return p, run


def test_mpc_applies_inputs_within_bounds(bounded_mpc):
    p, run = bounded_mpc
    res = run(jnp.asarray(1.0), jax.random.PRNGKey(1), jnp.asarray(0.5))
    steps = int(res.steps)
    U = np.asarray(res.log.u[:steps])
    assert steps == 40
    assert np.all(np.abs(U) <= 1.0)
    assert np.sum(np.abs(U) == 1.0) >= 5  # noise and the plan push into the limit; it saturates
    unbounded = jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((N_PEND, 1)), p, key=jax.random.PRNGKey(1),
                              noise_std=0.5, options=MPC_OPTS)
    assert np.max(np.abs(np.asarray(unbounded.log.u[:steps]))) > 1.2


@pytest.mark.slow  # compile-bound (> 100 s on a loaded 2-core machine); make test-all runs it
def test_mpc_vmapped_bounds_equal_single_runs(bounded_mpc):
    _, run = bounded_mpc
    his = jnp.asarray([0.7, 1.0])
    key = jax.random.PRNGKey(2)
    batch = jax.vmap(lambda hi: run(hi, key, jnp.asarray(0.1)))(his)
    for i, hi in enumerate(his):
        single = run(hi, key, jnp.asarray(0.1))
        np.testing.assert_allclose(np.asarray(batch.log.u[i]), np.asarray(single.log.u), atol=1e-9)


@pytest.mark.slow  # compile-bound (> 100 s on a loaded 2-core machine); make test-all runs it
def test_sweep_and_fixed_closed_loop_take_bounds():
    p = pendulum_params()
    opts = MPC_OPTS.replace(max_steps=10)
    res = jilqr.sweep.run(PENDULUM, jnp.zeros(2), p, seeds=[0, 1], noise_stds=[0.3], horizon=20, m=1,
                          options=opts, batch=2, bounds=(-0.5, 0.5))
    assert np.all(np.asarray(res.stats.max_abs_u) <= 0.5 + 1e-12)
    fixed = jilqr.mpc.run_fixed(PENDULUM, jnp.zeros(2), jnp.zeros((20, 1)), p, steps=5, key=jax.random.PRNGKey(0),
                                    noise_std=0.3, options=opts, bounds=(-0.5, 0.5))
    assert np.all(np.abs(np.asarray(fixed.log.u)) <= 0.5)
    g = jax.grad(lambda hi: jnp.sum(jilqr.mpc.run_fixed(PENDULUM, jnp.zeros(2), jnp.zeros((20, 1)), p, steps=3,
                                                            options=opts, bounds=(-hi, hi)).log.x[-1] ** 2))(0.5)
    assert np.isfinite(float(g))
