"""Independent references for the exact-Hessian (DDP) term, the augmented Lagrangian with
terminal and stage constraints, input bounds combined with constraints, and the command
line's swing-up.

Every reference below is computed another way than the code under test:

- `dynamics_curvature`: second differences of function values of z -> V_x^T f(z) (no
  autodiff at all);
- ``hessian="exact"``: `jax.hessian` / `jax.grad` of a single-shooting cost U -> J(rollout
  of U) written in `helpers.single_shooting_cost` (its own `lax.scan`, not `jilqr.rollout`):
  Newton's stationary point, the implicit-function sensitivity dU*/dx0, and the local
  convergence rate (quadratic for exact DDP, linear for Gauss-Newton);
- constraints and bounds: `scipy.optimize.minimize(method="SLSQP")` on the single-shooting
  problem (U flat, the rollout inside, constraint Jacobians by `jax.jacfwd` of functions
  written here), with the multipliers recovered from its KKT conditions by least squares;
- the CLI: the goal error recomputed from the returned states, and the states themselves
  re-simulated from the applied inputs with a cart-pole model written here (the
  Euler-Lagrange mass matrix solved by `numpy.linalg.solve`, RK4).

Every tolerance states the error measured (float64 unless said, on the 2-core test machine)
and keeps a margin of 10-100x.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    pendulum_dynamics,
    pendulum_final_cost,
    pendulum_params,
    pendulum_running_cost,
    rk4_step,
    single_shooting_cost,
    unicycle_dynamics,
    unicycle_final_cost,
    unicycle_params,
    unicycle_running_cost,
)

import jilqr
import jilqr.mpc
import jilqr.systems
from jilqr import cli
from jilqr.parts import dynamics_curvature
from jilqr.systems import acrobot

scipy_optimize = pytest.importorskip("scipy.optimize")


# ----------------------------------------------------------------------------- problems of this file
# Wrappers with their own code objects, so that the Problems below are not look-alikes of
# the helpers' PENDULUM / UNICYCLE (jilqr warns from the third look-alike with equal shapes).


def _pend_dynamics(x, u, p):
    return pendulum_dynamics(x, u, p)


def _pend_running(x, u, p):
    return pendulum_running_cost(x, u, p)


def _pend_final(x, p):
    return pendulum_final_cost(x, p)


def _pend_final_angle_floor(x, p):
    """theta_N >= theta_min, as g_f = theta_min - theta_N <= 0."""
    return jnp.stack([p["theta_min"] - x[0]])


PEND = jilqr.Problem(_pend_dynamics, _pend_running, _pend_final)
PEND_FINAL = jilqr.Problem(_pend_dynamics, _pend_running, _pend_final, final_inequality=_pend_final_angle_floor)


def _uni_dynamics(x, u, p):
    return unicycle_dynamics(x, u, p)


def _uni_running(x, u, p):
    return unicycle_running_cost(x, u, p)


def _uni_final(x, p):
    return unicycle_final_cost(x, p)


def _uni_ceiling(x, u, p):
    """py <= y_max at stages 0..N-1."""
    return jnp.stack([x[1] - p["y_max"]])


def _uni_coupling(x, u, p):
    """v + c w = v0 at stages 0..N-1."""
    return jnp.stack([u[0] + p["c"] * u[1] - p["v0"]])


UNI_CON = jilqr.Problem(_uni_dynamics, _uni_running, _uni_final, inequality=_uni_ceiling, equality=_uni_coupling)

# One Options object per use (Options is a static jit argument: each distinct one compiles).
# One iteration, full step alpha = 1, mu = 0 (solve_from(..., mu=0)): the bare DDP / GN step.
ONE_EXACT = jilqr.Options(hessian="exact", max_iterations=1, alphas=(1.0,), tol=0.0)
ONE_GN = jilqr.Options(hessian="gauss-newton", max_iterations=1, alphas=(1.0,), tol=0.0)
# The augmented Lagrangian, with tight inner and outer tolerances so that the solutions can
# be compared with SLSQP's to ~1e-6.
OPT_AL = jilqr.Options(tol=1e-13, constraints=jilqr.ALOptions(tol=1e-10))


# ----------------------------------------------------------------------------- 1. dynamics_curvature


def _second_differences(phi, z, h):
    """Central second differences of a scalar function of z (d,), from function values only:
    H_ij = [phi(z+he_i+he_j) - phi(z+he_i-he_j) - phi(z-he_i+he_j) + phi(z-he_i-he_j)] / 4h^2."""
    d = z.shape[0]
    E = h * np.eye(d)
    signs = ((1, 1), (1, -1), (-1, 1), (-1, -1))
    pts = np.array([z + si * E[i] + sj * E[j] for i in range(d) for j in range(d) for si, sj in signs])
    v = np.asarray(jax.jit(jax.vmap(phi))(jnp.asarray(pts))).reshape(d, d, 4)
    return (v[..., 0] - v[..., 1] - v[..., 2] + v[..., 3]) / (4.0 * h * h)


def test_dynamics_curvature_matches_second_differences():
    """The exact-DDP term d^2/dz^2 [V_x^T f(x, u)] of the acrobot (Euler, dt raised to 0.05
    so that the curvature is not tiny) at a random (x, u) and a random V_x, against central
    second differences of the function values of z -> V_x^T f(z)."""
    problem = acrobot.problem("quadratic")
    p = acrobot.default_params(jnp.float64)
    p = p._replace(model=p.model._replace(dt=jnp.asarray(0.05)))
    n, m = 4, 1
    rng = np.random.default_rng(3)
    z = rng.uniform(-1.5, 1.5, size=n + m)
    V_x = rng.normal(size=n)
    term = dynamics_curvature(problem, p, n)
    H = np.asarray(jax.jit(term)(jnp.asarray(V_x), (jnp.asarray(z), jnp.asarray(0, jnp.int32))))
    H_fd = _second_differences(lambda z: jnp.dot(jnp.asarray(V_x), problem.dynamics(z[:n], z[n:], p)), z, 1e-3)
    assert H.shape == (n + m, n + m)
    scale = np.abs(H).max()
    assert scale > 0.1, scale  # measured 0.18: a real curvature, not a near-zero matrix
    # Not a block of zeros: the x-x, x-u blocks both carry curvature.
    assert np.abs(H[:n, :n]).max() > 0.05 and np.abs(H[:n, n:]).max() > 0.01
    # h = 1e-3: truncation O(h^2) dominates; measured max |H - H_fd| = 1.1e-7 (1.0e-8 at
    # h = 3e-4, round-off 1.3e-8 at h = 1e-4). Tolerance 2e-6 (18x); a missing block or a
    # wrong V_x gives errors >= 0.008.
    np.testing.assert_allclose(H, H_fd, rtol=0, atol=2e-6)
    np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-15)  # measured 2e-17


# ----------------------------------------------------------------------------- 2. hessian="exact" (DDP)
# The pendulum of tests/helpers.py (Euler, dt = 0.05), N = 20, from x0 = (0.3, 0). Its
# optimum has a large costate, so the dynamics curvature that Gauss-Newton drops matters:
# GN converges linearly at a rate of about 0.11 there, DDP quadratically.

N_DDP = 20
X0_DDP = jnp.array([0.3, 0.0])
P_DDP = pendulum_params()


def _ss_cost(u_flat, x0=X0_DDP):
    """The single-shooting cost of the flat inputs (helpers.single_shooting_cost: its own scan)."""
    return single_shooting_cost(PEND, x0, u_flat.reshape(N_DDP, 1), P_DDP)


_ss_grad = jax.jit(jax.grad(_ss_cost))
# The Hessian in w = (U flat, x0): the U-U block and the U-x0 block.
_ss_hess_w = jax.jit(jax.hessian(lambda w: _ss_cost(w[:N_DDP], w[N_DDP:])))


def _ss_hess(u_flat):
    return _ss_hess_w(jnp.concatenate([u_flat, X0_DDP]))[:N_DDP, :N_DDP]


def _ss_hess_u_x0(u_flat):
    return _ss_hess_w(jnp.concatenate([u_flat, X0_DDP]))[:N_DDP, N_DDP:]


def _one_step(options, X, U):
    """One bare iteration (alpha = 1, mu = 0) from (X, U)."""
    return jilqr.solve_from(PEND, X, U, P_DDP, options, mu=0.0)


@pytest.fixture(scope="module")
def ddp_optimum():
    """Seven bare exact-DDP iterations from U = 0, then Newton on jax.hessian of the
    single-shooting cost from there (the reference stationary point)."""
    U = jnp.zeros((N_DDP, 1))
    X, _ = jilqr.rollout(PEND, X0_DDP, U, P_DDP)
    grads, alphas = [], []
    for _ in range(7):
        sol = _one_step(ONE_EXACT, X, U)
        X, U = sol.X, sol.U
        grads.append(float(jnp.max(jnp.abs(_ss_grad(U.ravel())))))
        alphas.append(float(sol.history.alpha[0]))
    u = U.ravel()
    for _ in range(3):
        u = u - jnp.linalg.solve(_ss_hess(u), _ss_grad(u))
    return dict(X=X, U=U, grads=np.array(grads), alphas=np.array(alphas), U_newton=u.reshape(N_DDP, 1))


def test_exact_hessian_reaches_newtons_stationary_point(ddp_optimum):
    """Seven full exact-DDP steps from U = 0 reach a stationary point of the single-shooting
    cost to round-off (Gauss-Newton's seven steps leave a gradient of ~1e-5), and it is
    Newton's: the test's own Newton iterations from there do not move it; the Hessian there is
    positive definite (a minimum)."""
    d = ddp_optimum
    # measured max |dJ/dU| after each step: 2.9, 0.097, 3.5e-3, 7.9e-6, 4.5e-11, 3.2e-16, 3.6e-16
    # (the quadratic collapse of Newton's method). Tolerance 1e-14 (28x the round-off floor).
    assert d["grads"][-1] < 1e-14, d["grads"]
    assert np.all(d["alphas"][:5] == 1.0), d["alphas"]  # full steps while far from round-off
    # measured max |U_ddp - U_newton| = 7.1e-15; tolerance 1e-12 (140x of round-off; a
    # non-stationary U moves by ~grad / min eig = 1e-13 / 0.019 or more)
    np.testing.assert_allclose(d["U"], d["U_newton"], rtol=0, atol=1e-12)
    eig = np.linalg.eigvalsh(np.asarray(_ss_hess(d["U"].ravel())))
    assert eig[0] > 1e-3, eig[:3]  # measured smallest eigenvalue 0.019


_linearize = jax.jit(jax.vmap(jax.jacfwd(_pend_dynamics, argnums=(0, 1)), (0, 0, None)))


def _closed_loop_sensitivity(K, X, U):
    """dU/dx0 (N, n) of the closed loop du_i = K_i dx_i, dx_{i+1} = A_i dx_i + B_i du_i, with
    A, B = jax.jacfwd of the problem's dynamics along (X, U)."""
    A, B = _linearize(X[:-1], U, P_DDP)
    A, B, K = np.asarray(A), np.asarray(B), np.asarray(K)
    dx = np.eye(X.shape[1])
    rows = []
    for i in range(U.shape[0]):
        du = K[i] @ dx
        rows.append(du)
        dx = A[i] @ dx + B[i] @ du
    return np.concatenate(rows, axis=0)


def test_exact_hessian_gains_are_newtons_sensitivity(ddp_optimum):
    """At the optimum k = 0 and DDP's V_x is the costate, so the exact backward pass is the
    Riccati factorization of the Hessian of the single-shooting Lagrangian: its gains,
    propagated along the linearized closed loop, give exactly the implicit-function
    sensitivity dU*/dx0 = -(d2J/dU2)^-1 d2J/dU dx0 of the test's jax.hessian. Gauss-Newton's
    gains do not (they miss V_x . f_zz)."""
    X, U = ddp_optimum["X"], ddp_optimum["U"]
    u = U.ravel()
    S_ref = -np.linalg.solve(np.asarray(_ss_hess(u)), np.asarray(_ss_hess_u_x0(u)))  # (N, n)
    S_exact = _closed_loop_sensitivity(_one_step(ONE_EXACT, X, U).K, X, U)
    S_gn = _closed_loop_sensitivity(_one_step(ONE_GN, X, U).K, X, U)
    assert np.abs(S_ref).max() > 1.0  # measured 5.1
    # measured max |S_exact - S_ref| = 1.3e-13; tolerance 1e-11 (75x)
    np.testing.assert_allclose(S_exact, S_ref, rtol=0, atol=1e-11)
    # The reference tells the two apart: Gauss-Newton's gains are off by 1.42 (measured).
    assert np.abs(S_gn - S_ref).max() > 0.1


def test_exact_hessian_converges_quadratically(ddp_optimum):
    """From U* + 0.3 d (|d| = 1, random), bare exact-DDP steps shrink the error |U - U*|
    quadratically (e_{k+1} / e_k^2 bounded), bare Gauss-Newton steps only linearly
    (e_{k+1} / e_k about constant, e_{k+1} / e_k^2 growing)."""
    U_star = np.asarray(ddp_optimum["U_newton"])
    d = np.random.default_rng(0).normal(size=U_star.shape)
    U_start = jnp.asarray(U_star + 0.3 * d / np.linalg.norm(d))

    def errors(options, steps):
        U = U_start
        X, _ = jilqr.rollout(PEND, X0_DDP, U, P_DDP)
        e = [float(np.linalg.norm(np.asarray(U) - U_star))]
        for _ in range(steps):
            sol = _one_step(options, X, U)
            X, U = sol.X, sol.U
            e.append(float(np.linalg.norm(np.asarray(U) - U_star)))
        return np.array(e)

    e = errors(ONE_EXACT, 2)
    # measured e = 0.3, 3.5e-4, 4.1e-9: e_{k+1} / e_k^2 = 3.8e-3, 3.4e-2. Bound 1 (30x the
    # larger); Gauss-Newton's second ratio is 13 (below).
    assert np.all(e[1:] / e[:-1] ** 2 < 1.0), e
    assert e[2] < 1e-7, e  # measured 4.1e-9 (25x)
    g = errors(ONE_GN, 4)
    # measured g = 0.3, 9.4e-3, 1.2e-3, 1.2e-4, 1.4e-5: ratios g_{k+1} / g_k = 0.031, 0.125,
    # 0.106, 0.115: linear (exact DDP's second ratio is 1.2e-5). Bounds 0.01 < rate < 0.9
    # for k >= 1 (10x below the smallest), and g_2 / g_1^2 > 1, the bound exact DDP meets:
    # measured 13 (13x).
    rates = g[2:] / g[1:-1]
    assert np.all((rates > 0.01) & (rates < 0.9)), g
    assert g[2] / g[1] ** 2 > 1.0, g


# ----------------------------------------------------------------------------- 3. final_inequality vs SLSQP
# The same pendulum, N = 15, from x0 = (0.3, 0): unconstrained it swings back to
# theta_N = -2.04. The terminal constraint theta_N >= theta_min is active for
# theta_min = -1.5 and inactive for theta_min = -3.

N_FIN = 15
X0_FIN = jnp.array([0.3, 0.0])


def _pend_final_state(u_flat, p):
    """x_N of the rollout of the flat inputs, by a scan written here."""
    def step(x, u):
        return _pend_dynamics(x, u, p), None

    x_final, _ = jax.lax.scan(step, X0_FIN, u_flat.reshape(N_FIN, 1))
    return x_final


def _slsqp_final(p):
    """SLSQP on min_U J(U) s.t. theta_N(U) >= theta_min; returns the result and the
    gradients of J and of g_f = theta_min - theta_N at its solution."""
    J = jax.jit(lambda u: single_shooting_cost(PEND_FINAL, X0_FIN, u.reshape(N_FIN, 1), p))
    dJ = jax.jit(jax.grad(J))
    c = jax.jit(lambda u: _pend_final_state(u, p)[0:1] - p["theta_min"])  # SLSQP's c(u) >= 0
    dc = jax.jit(jax.jacfwd(c))
    r = scipy_optimize.minimize(
        lambda u: float(J(u)), np.zeros(N_FIN), jac=lambda u: np.asarray(dJ(u)), method="SLSQP",
        constraints=[dict(type="ineq", fun=lambda u: np.asarray(c(u)), jac=lambda u: np.asarray(dc(u)))],
        options=dict(ftol=1e-14, maxiter=500))
    assert r.success, r.message
    return r, np.asarray(dJ(r.x)), -np.asarray(dc(r.x))[0], float(c(r.x)[0])


@pytest.mark.parametrize("theta_min, active", [(-1.5, True), (-3.0, False)], ids=["active", "inactive"])
def test_final_inequality_matches_slsqp(theta_min, active):
    p = dict(pendulum_params(), theta_min=jnp.asarray(theta_min))
    sol = jilqr.solve(PEND_FINAL, X0_FIN, jnp.zeros((N_FIN, 1)), p, OPT_AL)
    assert sol.status_name == "converged"
    r, grad_J, grad_g, slack = _slsqp_final(p)
    lam = float(sol.constraints.multipliers.final_inequality[0])
    if active:
        assert abs(slack) < 1e-10  # SLSQP's theta_N sits on the limit (measured 0)
        # The reference multiplier from SLSQP's KKT: grad J + lam grad g = 0 (least squares).
        lam_ref = -float(grad_J @ grad_g) / float(grad_g @ grad_g)
        # measured residual of that fit 7.4e-9 (1.9e-8 of |grad J| = 0.39; bound 1e-6 of it,
        # 53x): SLSQP's point is a KKT point
        assert np.abs(grad_J + lam_ref * grad_g).max() < 1e-6 * np.abs(grad_J).max()
        assert lam_ref > 1.0  # measured 19.43
        # measured |lam - lam_ref| = 5.1e-8 (relative 2.6e-9); tolerance relative 1e-7 (38x)
        np.testing.assert_allclose(lam, lam_ref, rtol=1e-7)
        assert float(sol.X[-1, 0]) > theta_min - 1e-9  # measured theta_N + 1.5 = 3.6e-10
    else:
        assert slack > 0.5  # measured 0.96: the constraint is slack at SLSQP's optimum
        assert lam == 0.0
        np.testing.assert_allclose(np.abs(grad_J).max(), 0.0, atol=1e-7)  # measured 3.6e-9
    # measured max |U - U_slsqp| = 3.0e-7 (active), 1.3e-7 (inactive), limited by SLSQP's
    # stationarity (1e-9 / smallest eigenvalue 0.02); tolerance 1e-5 (33x / 77x).
    np.testing.assert_allclose(np.asarray(sol.U).ravel(), r.x, rtol=0, atol=1e-5)
    # measured |cost - J_slsqp| = 6.9e-9 (active), 3.6e-15 (inactive)
    np.testing.assert_allclose(float(sol.cost), r.fun, rtol=0, atol=2e-7 if active else 2e-13)


# ----------------------------------------------------------------------------- 4. bounds + AL constraints vs SLSQP
# The two-input unicycle of tests/helpers.py, N = 15, from the origin to (1, 0.5, pi/2),
# under |v|, |w| <= 1 (bounds=), py <= 0.35 at stages 0..N-1 (inequality=) and
# v + 0.5 w = 1 at every stage (equality=). At the optimum w sits on its upper bound at
# stages 8..14 and py reaches the ceiling at stage 14.

N_UNI = 15
X0_UNI = jnp.zeros(3)
U_MAX = np.array([1.0, 1.0])
P_UNI = dict(unicycle_params(), y_max=jnp.asarray(0.35), c=jnp.asarray(0.5), v0=jnp.asarray(1.0))


def _uni_states(u_flat):
    """x_0 .. x_{N-1} of the rollout of the flat inputs, by a scan written here."""
    def step(x, u):
        return _uni_dynamics(x, u, P_UNI), x

    _, X = jax.lax.scan(step, X0_UNI, u_flat.reshape(N_UNI, 2))
    return X


@pytest.fixture(scope="module")
def unicycle_reference():
    J = jax.jit(lambda u: single_shooting_cost(UNI_CON, X0_UNI, u.reshape(N_UNI, 2), P_UNI))
    dJ = jax.jit(jax.grad(J))
    ineq = jax.jit(lambda u: -jax.vmap(_uni_ceiling, (0, 0, None))(_uni_states(u), u.reshape(N_UNI, 2), P_UNI)
                   .ravel())  # SLSQP's c(u) >= 0
    eq = jax.jit(lambda u: jax.vmap(_uni_coupling, (0, 0, None))(_uni_states(u), u.reshape(N_UNI, 2), P_UNI)
                 .ravel())
    d_ineq, d_eq = jax.jit(jax.jacfwd(ineq)), jax.jit(jax.jacfwd(eq))
    r = scipy_optimize.minimize(
        lambda u: float(J(u)), np.zeros(2 * N_UNI), jac=lambda u: np.asarray(dJ(u)), method="SLSQP",
        bounds=list(zip(np.tile(-U_MAX, N_UNI), np.tile(U_MAX, N_UNI))),
        constraints=[dict(type="ineq", fun=lambda u: np.asarray(ineq(u)), jac=lambda u: np.asarray(d_ineq(u))),
                     dict(type="eq", fun=lambda u: np.asarray(eq(u)), jac=lambda u: np.asarray(d_eq(u)))],
        options=dict(ftol=1e-15, maxiter=1000))
    assert r.success, r.message
    # Multipliers of SLSQP's solution from its KKT conditions, by least squares over the
    # active constraints: grad J + sum lam_j grad g_j + sum nu_k grad h_k + bound terms = 0
    # with g = -ineq <= 0 and h = eq = 0.
    x = r.x
    act_i = np.asarray(ineq(x)) < 1e-9
    act_lo, act_hi = x <= -np.tile(U_MAX, N_UNI) + 1e-12, x >= np.tile(U_MAX, N_UNI) - 1e-12
    cols = [-np.asarray(d_ineq(x))[act_i].T, np.asarray(d_eq(x)).T,
            -np.eye(2 * N_UNI)[:, act_lo], np.eye(2 * N_UNI)[:, act_hi]]
    M = np.concatenate(cols, axis=1)
    grad = np.asarray(dJ(x))
    w, *_ = np.linalg.lstsq(M, -grad, rcond=None)
    n_i = int(act_i.sum())
    lam_i = np.zeros(N_UNI)
    lam_i[act_i] = w[:n_i]
    return dict(r=r, lam_i=lam_i, nu=w[n_i:n_i + N_UNI], kkt=np.abs(M @ w + grad).max(), act_i=act_i,
                act_hi=act_hi.reshape(N_UNI, 2), act_lo=act_lo.reshape(N_UNI, 2))


def test_bounds_with_inequality_and_equality_match_slsqp(unicycle_reference):
    ref = unicycle_reference
    r = ref["r"]
    sol = jilqr.solve(UNI_CON, X0_UNI, jnp.zeros((N_UNI, 2)), P_UNI, OPT_AL, bounds=(-U_MAX, U_MAX))
    assert sol.status_name == "converged"
    U = np.asarray(sol.U)
    # The reference is a KKT point with every kind of constraint active: measured KKT residual
    # 9.4e-9 (bound 1e-6), w on its upper bound at 7 stages, the ceiling active at stage 14.
    assert ref["kkt"] < 1e-6
    assert ref["act_hi"][:, 1].sum() >= 3 and ref["act_i"].sum() >= 1
    assert np.all(ref["lam_i"] >= 0)
    # jilqr has the same active sets: w on its upper bound exactly where SLSQP's is, within
    # the bounds everywhere, the ceiling touched at the same stages.
    assert np.all(U >= -U_MAX) and np.all(U <= U_MAX)
    np.testing.assert_array_equal(U >= U_MAX - 1e-9, ref["act_hi"])
    np.testing.assert_array_equal(U <= -U_MAX + 1e-9, ref["act_lo"])
    g = np.asarray(sol.X[:-1, 1]) - 0.35
    assert np.all(g <= 1e-9)  # measured max -5.0e-7 (reported violation 2.8e-11)
    # active: within 1e-5 of the ceiling (measured -5.0e-7 at stage 14, 20x; the next
    # closest stage is 0.045 below)
    np.testing.assert_array_equal(g > -1e-5, ref["act_i"])
    # measured max |U - U_slsqp| = 4.7e-6, along the equality's null direction (dv = -0.5 dw)
    # of the stages off the bound: the augmented Lagrangian stops with the ceiling 5e-7 inside
    # (feasible, so done) and its multiplier 3e-5 off; tolerance 1e-4 (21x)
    np.testing.assert_allclose(U.ravel(), r.x, rtol=0, atol=1e-4)
    # measured cost - J_slsqp = 1.8e-7; tolerance 5e-6 (28x)
    np.testing.assert_allclose(float(sol.cost), r.fun, rtol=0, atol=5e-6)
    # measured multiplier differences 2.1e-6 (equalities, about 0.5) and 3.2e-5 (the
    # inequality, 0.36); tolerance 1e-3 (31x)
    mult = sol.constraints.multipliers
    np.testing.assert_allclose(np.asarray(mult.equality).ravel(), ref["nu"], rtol=0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(mult.inequality).ravel(), ref["lam_i"], rtol=0, atol=1e-3)


# ----------------------------------------------------------------------------- 5, 6. the CLI reaches its goal
# `jilqr swingup --system cartpole --horizon 20`: the cheapest closed-loop task found that
# reaches its goal with N <= 30 (the pendulum needs ~1040 MPC steps at N = 30; the cart-pole
# reaches in 44 steps, 2.2 s simulated). Run in-process; `jilqr.mpc.run_chunked` is wrapped
# to keep the MPCResult (the JSON summary holds no states).

CART = jilqr.systems.get("cartpole")
CART_TOL = 0.05  # the cart-pole's goal tolerance (docs/systems.md)


def _cart_derivative(x, u, mp):
    """The cart-pole of docs/systems.md from its Euler-Lagrange equations, the 2x2 mass
    matrix solved numerically: [m_t, m_p l c; m_p l c, J] (p_dd, th_dd) = (u + m_p l s th_d^2,
    -m_p g l s), J = m_p l^2 + I."""
    th, dp, dth = x[1], x[2], x[3]
    s, c = np.sin(th), np.cos(th)
    a = mp["m_p"] * mp["l"]
    M = np.array([[mp["m_c"] + mp["m_p"], a * c], [a * c, mp["m_p"] * mp["l"] ** 2 + mp["I"]]])
    acc = np.linalg.solve(M, np.array([u[0] + a * s * dth**2, -a * mp["g"] * s]))
    return np.array([dp, dth, acc[0], acc[1]])


def _cart_step(x, u, mp):
    """One RK4 step of `_cart_derivative` at the model's dt, float64 numpy."""
    x = np.asarray(x, np.float64)
    return rk4_step(lambda y: _cart_derivative(y, np.asarray(u, np.float64), mp), x, mp["dt"])


def _cart_replay(x0, U, mp):
    """Re-simulate the applied inputs open loop from x0."""
    X = [np.asarray(x0, np.float64)]
    for u in U:
        X.append(_cart_step(X[-1], u, mp))
    return np.stack(X)


def _cart_goal_error(x):
    """|(p, wrap(theta - pi), dp, dtheta)|, written here."""
    e = np.array([x[0], (x[1] - np.pi + np.pi) % (2 * np.pi) - np.pi, x[2], x[3]], np.float64)
    return float(np.linalg.norm(e))


def _run_cli(tmp_path, *extra):
    js = tmp_path / "run.json"
    captured = []
    original = jilqr.mpc.run_chunked

    def keep(*args, **kwargs):
        result = original(*args, **kwargs)
        captured.append(result)
        return result

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(jilqr.mpc, "run_chunked", keep)
        try:
            rc = cli.main(["swingup", "--system", "cartpole", "--horizon", "20", "--json", str(js), "--quiet",
                           *extra])
        finally:
            jax.config.update("jax_enable_x64", True)  # --float32 switches x64 off process-wide
    assert len(captured) == 1
    return rc, json.loads(js.read_text()), captured[0]


@pytest.fixture(scope="module")
def cli_float64(tmp_path_factory):
    return _run_cli(tmp_path_factory.mktemp("cli64"))


@pytest.fixture(scope="module")
def cli_float32(tmp_path_factory):
    return _run_cli(tmp_path_factory.mktemp("cli32"), "--float32")


def _check_reaches(rc, summary, result):
    """The run reached the goal by the error recomputed from its states; returns the
    measured numbers: (goal error of the logged final state, of the open-loop replay's final
    state, max one-step model mismatch, max open-loop replay mismatch)."""
    steps = int(result.steps)
    X = np.asarray(result.log.x).astype(np.float64)
    U = np.asarray(result.log.u).astype(np.float64)
    assert summary["mpc_steps"] == steps and 1 <= steps < summary["scenario"]["max_steps"]
    assert np.all(np.isfinite(X[: steps + 1])) and np.all(np.isfinite(U[:steps]))
    mp = {k: float(v) for k, v in CART.default_params(jnp.float64).model._asdict().items()}
    np.testing.assert_array_equal(X[0], CART.x0)
    # The logged states are a trajectory of the cart-pole under the logged inputs (no noise,
    # plant = model): each step re-simulated from the logged state with the model written here.
    step_err = max(np.abs(X[i + 1] - _cart_step(X[i], U[i], mp)).max() for i in range(steps))
    X_ref = _cart_replay(CART.x0, U[:steps], mp)
    replay_err = np.abs(X[: steps + 1] - X_ref).max()
    err_log, err_ref = _cart_goal_error(X[steps]), _cart_goal_error(X_ref[-1])
    assert err_log < CART_TOL and err_ref < CART_TOL, (err_log, err_ref)
    # and it had not reached the goal one step before (the loop stops at the first hit)
    assert _cart_goal_error(X[steps - 1]) >= CART_TOL
    assert rc == 0 and summary["reached"] is True
    return err_log, err_ref, step_err, replay_err


def test_cli_swingup_reaches_the_goal(cli_float64):
    rc, summary, result = cli_float64
    err, err_replay, step_err, replay_err = _check_reaches(rc, summary, result)
    # measured goal error 0.04053 (goal < 0.05) after 44 steps, the same for the replay
    assert summary["mpc_steps"] == 44
    # measured one-step mismatch 8.9e-16 (tolerance 5e-14, 56x), open-loop replay 4.6e-12
    # (tolerance 1e-10, 22x): the logged states are the cart-pole's, to round-off
    assert step_err < 5e-14 and replay_err < 1e-10, (step_err, replay_err)
    assert result.log.x.dtype == jnp.float64 and summary["scenario"]["dtype"] == "float64"
    # the summary's error is the one recomputed here (measured difference 0)
    np.testing.assert_allclose(summary["final_error"], err, rtol=1e-12)


def test_cli_swingup_float32_reaches_the_goal(cli_float64, cli_float32):
    rc, summary, result = cli_float32
    err, err_replay, step_err, replay_err = _check_reaches(rc, summary, result)
    assert summary["scenario"]["dtype"] == "float32"
    floats = [leaf for leaf in jax.tree_util.tree_leaves(result)
              if jnp.issubdtype(jnp.result_type(leaf), jnp.floating)]
    assert floats and all(jnp.result_type(leaf) == jnp.float32 for leaf in floats), \
        sorted({str(jnp.result_type(leaf)) for leaf in floats})
    assert jnp.asarray(1.0).dtype == jnp.float64  # x64 is back on for the tests that follow
    # float32 plant steps against float64 steps of the model written here: measured max
    # one-step mismatch 3.5e-7 (eps32 = 1.2e-7 on |x| up to 8); tolerance 1e-5 (29x). The
    # open-loop replay drifts further (measured 2.2e-4 at the end; tolerance 5e-3, 23x) and
    # still ends at the goal (its error measured 0.04045).
    assert step_err < 1e-5 and replay_err < 5e-3, (step_err, replay_err)
    # The same closed loop as in float64: measured equal step counts (44), goal errors
    # 2.9e-8 apart when first measured and 1.36e-6 apart on a later host (AMD EPYC with
    # AVX-512: XLA compiles for the host's CPU features, so float32 rounding differs by
    # host); tolerance 1e-4 (74x the larger)
    assert summary["mpc_steps"] == cli_float64[1]["mpc_steps"]
    np.testing.assert_allclose(err, cli_float64[1]["final_error"], rtol=0, atol=1e-4)
    # the summary's own (float32) error agrees with the one recomputed here: measured 1.3e-8
    np.testing.assert_allclose(summary["final_error"], err, rtol=0, atol=1e-6)
