"""General constraints by augmented Lagrangian (docs/constraints.md): solve, vmap, float32, MPC, gradients.

References are independent of the code under test: a dense KKT solve of the single-shooting
QP built with numpy (equalities, and inequalities through an active-set certificate:
primal feasibility and nonnegative multipliers of the reference solution), scipy SLSQP on
the single-shooting problem, and central finite differences.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import PENDULUM, compiled_programs, pendulum_params

import jilqr
from jilqr.systems import acrobot

scipy_optimize = pytest.importorskip("scipy.optimize")

# ----------------------------------------------------------------------------- a random LQ problem
N_LQ, n_LQ, m_LQ = 12, 3, 2


class LQ(NamedTuple):
    A: jax.Array
    B: jax.Array
    Q: jax.Array
    R: jax.Array
    q: jax.Array
    P: jax.Array
    E: jax.Array  # equality E x + F u = e (1 row)
    F: jax.Array
    e: jax.Array
    G: jax.Array  # inequality G x + H u <= g (2 rows)
    H: jax.Array
    g: jax.Array
    Ef: jax.Array  # final equality Ef x_N = ef (1 row)
    ef: jax.Array


def lq_f(x, u, p):
    return p.A @ x + p.B @ u


def lq_l(x, u, p):
    return 0.5 * x @ p.Q @ x + 0.5 * u @ p.R @ u + p.q @ x


def lq_lf(x, p):
    return 0.5 * x @ p.P @ x


def lq_eq(x, u, p):
    return p.E @ x + p.F @ u - p.e


def lq_ineq(x, u, p):
    return p.G @ x + p.H @ u - p.g


def lq_feq(x, p):
    return p.Ef @ x - p.ef


LQ_PROBLEM = jilqr.Problem(lq_f, lq_l, lq_lf, equality=lq_eq, inequality=lq_ineq, final_equality=lq_feq)
X0_LQ = np.array([1.0, -0.5, 0.8])


def lq_params(kind: str, seed: int = 0) -> LQ:
    """'equality': equalities active, inequalities far away; 'inequality': no equality
    (zero rows), inequalities active at some stages; 'infeasible': u bounded by the
    inequalities, an equality out of their reach."""
    r = np.random.default_rng(seed)
    n, m = n_LQ, m_LQ
    A = np.eye(n) + 0.1 * r.normal(size=(n, n))
    A = 0.95 * A / max(1.0, np.max(np.abs(np.linalg.eigvals(A))))
    B = r.normal(size=(n, m))
    M = r.normal(size=(n, n))
    Q = M @ M.T / n + 0.1 * np.eye(n)
    R = np.eye(m) * 0.5
    q = 0.1 * r.normal(size=n)
    P = 5.0 * np.eye(n)
    z1 = np.zeros((1, n))
    E, F, e = r.normal(size=(1, n)), r.normal(size=(1, m)), np.array([0.3])
    Ef, ef = r.normal(size=(1, n)), np.array([0.2])
    G = np.zeros((2, n))
    H = np.array([[1.0, 0.0], [0.0, -1.0]])
    g = np.array([1e3, 1e3])
    if kind == "inequality":
        E, F, e = z1, np.zeros((1, m)), np.zeros(1)
        Ef, ef = z1, np.zeros(1)
        G = np.vstack([0.3 * r.normal(size=(1, n)), np.zeros((1, n))])
        H = np.array([[1.0, 0.3], [0.0, -1.0]])
        g = np.array([0.05, 0.1])
    elif kind == "infeasible":
        G = np.zeros((2, n))
        H = np.array([[1.0, 0.0], [-1.0, 0.0]])
        g = np.array([0.1, 0.1])  # |u_0| <= 0.1 ...
        F = np.array([[1.0, 0.0]])
        E, e = np.zeros((1, n)), np.array([5.0])  # ... and u_0 = 5
    return LQ(*(jnp.asarray(a, jnp.float64) for a in (A, B, Q, R, q, P, E, F, e, G, H, g, Ef, ef)))


def dense_qp(p: LQ, x0, active_ineq=None):
    """The single-shooting QP in z = vec(U): X = Phi x0 + Gam z; returns (z, the
    constraint matrices) of the equality-constrained QP with the given inequalities
    (a flat (N*2,) bool) held as equalities. numpy only."""
    p = LQ(*(np.asarray(a) for a in p))
    n, m, N = n_LQ, m_LQ, N_LQ
    Phi = np.zeros(((N + 1) * n, n))
    Gam = np.zeros(((N + 1) * n, N * m))
    Phi[:n] = np.eye(n)
    for i in range(N):
        Phi[(i + 1) * n:(i + 2) * n] = p.A @ Phi[i * n:(i + 1) * n]
        Gam[(i + 1) * n:(i + 2) * n] = p.A @ Gam[i * n:(i + 1) * n]
        Gam[(i + 1) * n:(i + 2) * n, i * m:(i + 1) * m] += p.B
    Qbig = np.kron(np.eye(N + 1), p.Q)
    Qbig[N * n:, N * n:] = p.P
    qbig = np.concatenate([np.tile(p.q, N), np.zeros(n)])
    Rbig = np.kron(np.eye(N), p.R)
    Hz = Gam.T @ Qbig @ Gam + Rbig
    hz = Gam.T @ (Qbig @ Phi @ x0 + qbig)

    def stage_rows(Cx, Cu, c):  # Cx x_i + Cu u_i - c for all i < N, as (rows, N*m) + offset
        k = Cx.shape[0]
        Arow = np.zeros((N * k, N * m))
        brow = np.zeros(N * k)
        for i in range(N):
            Arow[i * k:(i + 1) * k] = Cx @ Gam[i * n:(i + 1) * n]
            Arow[i * k:(i + 1) * k, i * m:(i + 1) * m] += Cu
            brow[i * k:(i + 1) * k] = Cx @ Phi[i * n:(i + 1) * n] @ x0 - c
        return Arow, brow

    Aeq, beq = stage_rows(p.E, p.F, p.e)
    Afe = p.Ef @ Gam[N * n:]
    bfe = p.Ef @ Phi[N * n:] @ x0 - p.ef
    Ain, bin_ = stage_rows(p.G, p.H, p.g)
    rows = [Aeq, Afe]
    offs = [beq, bfe]
    if active_ineq is not None:
        rows.append(Ain[active_ineq])
        offs.append(bin_[active_ineq])
    C = np.vstack(rows)
    c = np.concatenate(offs)
    keep = np.any(C != 0, axis=1)  # drop the all-zero rows (absent equalities)
    C, c = C[keep], c[keep]
    K = np.block([[Hz, C.T], [C, np.zeros((len(c), len(c)))]])
    w = np.linalg.solve(K, -np.concatenate([hz, c]))
    z, nu = w[: N * m], w[N * m:]
    return z, nu, (Ain, bin_), keep, C


@pytest.fixture(scope="module")
def tight():
    return jilqr.Options(tol=1e-12, max_iterations=50, constraints=jilqr.ALOptions(tol=1e-10, max_outer_iterations=40))


def test_lq_equality_matches_dense_kkt(tight):
    p = lq_params("equality")
    sol = jilqr.solve(LQ_PROBLEM, X0_LQ, jnp.zeros((N_LQ, m_LQ)), p, tight)
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    z, nu, (Ain, bin_), _, _ = dense_qp(p, X0_LQ)
    assert np.all(Ain @ z + bin_ < 0)  # the inequalities are inactive at the reference
    np.testing.assert_allclose(np.asarray(sol.U).ravel(), z, atol=1e-6)
    assert float(sol.constraints.violation) <= 1e-9
    # multipliers: those of the dense KKT system (stage equalities, then the final one)
    lam = np.concatenate([np.asarray(sol.constraints.multipliers.equality).ravel(),
                          np.asarray(sol.constraints.multipliers.final_equality)])
    np.testing.assert_allclose(lam, nu, atol=1e-5)
    # a non-finite x0 gives the status and finite outputs (same compilation)
    bad = jilqr.solve(LQ_PROBLEM, X0_LQ * np.nan, jnp.zeros((N_LQ, m_LQ)), p, tight)
    assert bad.status == jilqr.Status.NONFINITE
    assert np.all(np.isfinite(np.asarray(bad.U))) and np.all(np.isfinite(np.asarray(bad.X)))


def test_lq_inequality_matches_active_set_certificate(tight):
    p = lq_params("inequality")
    sol = jilqr.solve(LQ_PROBLEM, X0_LQ, jnp.zeros((N_LQ, m_LQ)), p, tight)
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    z_free, _, (Ain, bin_), _, _ = dense_qp(p, X0_LQ)
    assert np.any(Ain @ z_free + bin_ > 1e-3), "the unconstrained optimum must violate some inequality"
    g = np.asarray(jilqr.constraint_values(LQ_PROBLEM, sol.X, sol.U, p).inequality).ravel()
    active = g > -1e-7
    z, nu, (Ain, bin_), keep, C = dense_qp(p, X0_LQ, active)
    # certificate: the reference is feasible and its inequality multipliers are >= 0, so it
    # is the optimum of the strictly convex QP
    assert np.all(Ain @ z + bin_ <= 1e-9)
    n_eq = C.shape[0] - active.sum()
    assert np.all(nu[n_eq:] >= -1e-9)
    np.testing.assert_allclose(np.asarray(sol.U).ravel(), z, atol=1e-6)
    lam = np.asarray(sol.constraints.multipliers.inequality).ravel()
    np.testing.assert_allclose(lam[active], nu[n_eq:], atol=1e-5)
    assert np.all(lam[~active] == 0)


def test_infeasible_status_not_nan_and_vmapped_batch():
    opts = jilqr.Options(max_iterations=30, constraints=jilqr.ALOptions(max_outer_iterations=25))
    ps = [lq_params("equality"), lq_params("infeasible"), lq_params("inequality")]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *ps)
    sols = jax.vmap(lambda p: jilqr.solve(LQ_PROBLEM, X0_LQ, jnp.zeros((N_LQ, m_LQ)), p, opts))(batch)
    status = np.asarray(sols.status)
    assert status[1] == jilqr.Status.CONSTRAINT_VIOLATION
    assert status[0] == jilqr.Status.CONVERGED and status[2] == jilqr.Status.CONVERGED
    assert np.all(np.isfinite(np.asarray(sols.U))) and np.all(np.isfinite(np.asarray(sols.cost)))
    assert float(sols.constraints.violation[1]) > 1.0
    assert "constraint_violation" in jilqr.Status.message(status[1])
    assert np.asarray(sols.constraints.outer_iterations)[1] == 25


def test_validate_and_unsupported():
    bad = jilqr.Problem(lq_f, lq_l, lq_lf, equality=lambda x, u, p: jnp.sum(x))
    with pytest.raises(ValueError, match="equality"):
        jilqr.solve(bad, X0_LQ, jnp.zeros((N_LQ, m_LQ)), lq_params("equality"))
    with pytest.raises(NotImplementedError, match="UnrolledAdjoint"):
        jilqr.solve(LQ_PROBLEM, X0_LQ, jnp.zeros((N_LQ, m_LQ)), lq_params("equality"), adjoint=jilqr.UnrolledAdjoint())
    with pytest.raises(ValueError):
        jilqr.ALOptions(schedule="nope")


# ----------------------------------------------------------------------------- a point mass around an obstacle
DT = 0.1
N_PM = 25
GOAL = np.array([2.0, 0.3, 0.0, 0.0])
OBST = np.array([1.0, 0.15])
RADIUS = 0.4
U_MAX = 3.0


def pm_f(x, u, p):
    return jnp.concatenate([x[:2] + DT * x[2:], x[2:] + DT * u])


def pm_l(x, u, p):
    return 0.5 * DT * jnp.sum(u * u) + 0.05 * DT * jnp.sum(x[2:] ** 2)


def pm_lf(x, p):
    return 0.0 * jnp.sum(x)


def pm_ineq(x, u, p):
    d = x[:2] - p["obstacle"]
    return jnp.concatenate([(p["radius"] ** 2 - d @ d)[None], u - U_MAX, -u - U_MAX])


def pm_feq(x, p):
    return x - p["goal"]


PM = jilqr.Problem(pm_f, pm_l, pm_lf, inequality=pm_ineq, final_equality=pm_feq)
PM_PARAMS = {"obstacle": jnp.asarray(OBST), "radius": jnp.asarray(RADIUS), "goal": jnp.asarray(GOAL)}
X0_PM = np.zeros(4)
U0_PM = np.zeros((N_PM, 2))


def _single_shooting(problem, x0, N, m, params):
    """Cost and constraint functions of U (flat) for scipy, with jitted JAX gradients."""

    def X_of(u):
        return jilqr.rollout(problem, x0, u.reshape(N, m), params)[0]

    cost = jax.jit(lambda u: jilqr.rollout(problem, x0, u.reshape(N, m), params)[1])
    ineq = jax.jit(lambda u: -jilqr.constraint_values(problem, X_of(u), u.reshape(N, m), params).inequality.ravel())
    eq = jax.jit(lambda u: jnp.concatenate([
        jilqr.constraint_values(problem, X_of(u), u.reshape(N, m), params).equality.ravel(),
        jilqr.constraint_values(problem, X_of(u), u.reshape(N, m), params).final_equality]))
    g_cost, j_in, j_eq = jax.jit(jax.grad(cost)), jax.jit(jax.jacfwd(ineq)), jax.jit(jax.jacfwd(eq))
    to = lambda f: (lambda u: np.asarray(f(jnp.asarray(u))))  # noqa: E731
    cons = [{"type": "ineq", "fun": to(ineq), "jac": to(j_in)}, {"type": "eq", "fun": to(eq), "jac": to(j_eq)}]
    return to(cost), to(g_cost), cons


@pytest.fixture(scope="module")
def pm_solution():
    # the augmented Lagrangian's default schedule (the reference of its other schedules below)
    opts = jilqr.Options(tol=1e-10, max_iterations=100, constraints=jilqr.ALOptions())
    return jilqr.solve(PM, X0_PM, U0_PM, PM_PARAMS, opts)


def test_obstacle_matches_slsqp_and_is_feasible(pm_solution):
    sol = pm_solution
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    # the returned inputs' own rollout
    X, cost = jilqr.rollout(PM, jnp.asarray(X0_PM), sol.U, PM_PARAMS)
    vals = jilqr.constraint_values(PM, X, sol.U, PM_PARAMS)
    viol = max(float(jnp.max(vals.inequality)), float(jnp.max(jnp.abs(vals.final_equality))))
    assert viol <= 1e-6
    assert float(jnp.max(vals.inequality[:, 0])) > -1e-6  # the obstacle is touched
    assert int(sol.constraints.outer_iterations) >= 2
    fun, jac, cons = _single_shooting(PM, jnp.asarray(X0_PM), N_PM, 2, PM_PARAMS)
    # SLSQP from zero inputs stalls on this problem; it starts from a large perturbation of ours
    start = np.asarray(sol.U).ravel() + 0.5 * np.random.default_rng(1).normal(size=2 * N_PM)
    ref = scipy_optimize.minimize(fun, start, jac=jac, constraints=cons,
                                  method="SLSQP", options={"maxiter": 1000, "ftol": 1e-12})
    assert ref.success, ref.message
    np.testing.assert_allclose(float(cost), ref.fun, rtol=1e-6)
    # a local minimum: SLSQP started at the returned inputs finds nothing better
    polish = scipy_optimize.minimize(fun, np.asarray(sol.U).ravel(), jac=jac, constraints=cons, method="SLSQP",
                                     options={"maxiter": 200, "ftol": 1e-14})
    assert polish.fun >= float(cost) - 1e-7 * abs(float(cost))


def test_trajax_schedule_option(pm_solution):
    opts = jilqr.Options(tol=1e-10, max_iterations=100, constraints=jilqr.ALOptions.trajax())
    sol = jilqr.solve(PM, X0_PM, U0_PM, PM_PARAMS, opts)
    pen = np.asarray(sol.constraints.penalties.inequality)
    assert np.all(pen == pen.ravel()[0])  # one penalty for all
    assert int(sol.constraints.outer_iterations) <= 5
    # against the default schedule's solution (itself checked against SLSQP above). Measured:
    # the trajax schedule stops after 5 outer iterations at violation 2.8e-6, with a cost
    # 3.1e-6 (relative) below the feasible optimum and inputs within 0.14 of it.
    ref = pm_solution
    assert float(sol.constraints.violation) < 1e-2  # trajax's constraints_threshold
    np.testing.assert_allclose(float(sol.cost), float(ref.cost), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(sol.U), np.asarray(ref.U), atol=1.0)
    # and the default schedule beats it on feasibility (measured 3.7e-7 against 2.8e-6)
    assert float(ref.constraints.violation) < float(sol.constraints.violation)


# The obstacle's centre lies on the line from the start to the goal, so the point mass has
# two minima of equal cost, mirror images in that line: positions, velocities and inputs
# reflect by MIRROR (the input box is inactive at both, |u| <= 2.2 < U_MAX).
_LINE = GOAL[:2] / np.linalg.norm(GOAL[:2])
MIRROR = 2.0 * np.outer(_LINE, _LINE) - np.eye(2)


def _same_optimum_in_fewer_inner_iterations(opts, ref):
    """Solve the point mass with `opts`: converged, feasible, the reference's optimum (the
    default schedule's, checked against SLSQP above) or its mirror image, in under 3/4 of
    its inner iterations."""
    sol = jilqr.solve(PM, X0_PM, U0_PM, PM_PARAMS, opts)
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    assert float(sol.constraints.violation) <= 1e-6
    np.testing.assert_allclose(float(sol.cost), float(ref.cost), rtol=1e-5)
    assert float(sol.cost) >= float(ref.cost) - 1e-9  # not below the feasible optimum
    U, U_ref = np.asarray(sol.U), np.asarray(ref.U)
    assert np.abs(U_ref).max() < U_MAX
    assert min(np.abs(U - U_ref).max(), np.abs(U - U_ref @ MIRROR.T).max()) <= 0.25
    assert int(sol.constraints.inner_iterations) < 0.75 * int(ref.constraints.inner_iterations)
    return sol


def test_loose_inner_tolerances(pm_solution):
    """`ALOptions(inner_tol=...)`: loose early inner solves, the same feasible optimum (the
    default schedule's, checked against SLSQP above) in fewer inner iterations."""
    opts = jilqr.Options(tol=1e-10, max_iterations=100, constraints=jilqr.ALOptions(inner_tol=1e-2))
    # measured: cost 9e-7 (relative) above the reference, inputs within 0.16 of it (the
    # optimum is flat in U: the trajax schedule's inputs differ by 0.14 too), 105 inner
    # iterations against 211
    sol = _same_optimum_in_fewer_inner_iterations(opts, pm_solution)
    # under vmap the loose tolerances are batched (they follow each member's violation);
    # each member is its own solve (measured: U equal to 0.0 with XLA's default CPU emitters,
    # 6.9e-12 apart with the elemental ones of `make test`; tolerance 1e-10, 15x that)
    starts = jnp.stack([jnp.asarray(X0_PM), jnp.asarray(X0_PM) + jnp.asarray([0.05, -0.05, 0.0, 0.0])])
    batch = jax.vmap(lambda x0: jilqr.solve(PM, x0, U0_PM, PM_PARAMS, opts))(starts)
    assert np.all(np.asarray(batch.status) == jilqr.Status.CONVERGED)
    np.testing.assert_allclose(np.asarray(batch.U[0]), np.asarray(sol.U), rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="inner_tol"):
        jilqr.ALOptions(inner_tol=0.0)


def test_loose_inner_tolerances_stopped_early_are_not_converged():
    """With `inner_tol`, a loop stopped by `max_outer_iterations` before any inner solve at
    `Options.tol` reports MAX_ITERATIONS, even with every constraint satisfied: on the
    pendulum with an inequality slack everywhere (u <= 100 where |u| < 11), the first,
    loose solve is feasible, and the one at 1e-10 that would finish the loop never runs.
    The history says why: its accepted steps stop at a decrease far above 1e-10 (measured
    5.1e-3; with a second outer iteration the loop converges, down to 7.5e-11)."""
    prob = jilqr.Problem(PENDULUM.dynamics, PENDULUM.running_cost, PENDULUM.final_cost,
                         inequality=lambda x, u, p: u - 100.0)
    opts = jilqr.Options(tol=1e-10, max_iterations=100,
                         constraints=jilqr.ALOptions(inner_tol=1e-2, max_outer_iterations=1))
    sol = jilqr.solve(prob, jnp.zeros(2), jnp.zeros((25, 1)), pendulum_params(), opts)
    assert float(sol.constraints.violation) == 0.0 and int(sol.constraints.outer_iterations) == 1
    accepted = np.asarray(sol.history.accepted)
    last = np.asarray(sol.history.actual_reduction)[accepted][-1]
    assert 1e-6 < last < 1e-2, last  # converged to the loose tolerance only
    assert sol.status_name == "max_iterations", sol.status_name


def test_lean_preset(pm_solution):
    """`ALOptions.lean()` (the "penalty" inner-tolerance rule, steeper penalties capped at
    1e6, Gauss-Newton penalty curvature): the same feasible optimum as the default schedule
    (checked against SLSQP above), or its mirror image, in fewer inner iterations."""
    opts = jilqr.Options(tol=1e-10, max_iterations=100, constraints=jilqr.ALOptions.lean())
    # measured: cost 2.2e-6 (relative) above the reference, on the mirror side (inputs
    # within 0.125 of the mirrored reference's), 38 inner iterations against 211 (6 outer)
    _same_optimum_in_fewer_inner_iterations(opts, pm_solution)
    with pytest.raises(ValueError, match="inner_tol_rule"):
        jilqr.ALOptions(inner_tol=1e-2, inner_tol_rule="dual")


def test_gauss_newton_penalty_curvature():
    """`ALOptions(hessian="gauss-newton")`: the inner problem's running and final costs have
    the full ones' values and gradients, and the Hessian written out by hand: the cost's own
    plus rho grad(g) grad(g)^T over the active PHR rows (lam + rho g > 0) and the equalities,
    without the constraints' second derivatives (non-zero here: the obstacle is concave)."""
    from jilqr._augmented_lagrangian import ALParams, augmented, initial_multipliers
    LAM, RHO = 0.5, 2.0  # every multiplier estimate and every penalty
    full, gn = augmented(PM), augmented(PM, "gauss-newton")
    # inside the obstacle, and the second input beyond its lower bound: 2 of 5 rows active
    x, u, t = np.array([1.1, 0.2, 0.4, -0.2]), np.array([0.5, -3.2]), 3
    xf = np.array([1.9, 0.35, 0.1, 0.0])

    @jax.jit  # one program (eagerly, each operation of the derivatives compiles on its own)
    def terms(z, xf):
        lam, _ = initial_multipliers(PM, jnp.zeros((N_PM + 1, 4)), jnp.zeros((N_PM, 2)), PM_PARAMS)
        lam = jax.tree.map(lambda a: jnp.full_like(a, LAM), lam)
        rho = jax.tree.map(lambda a: jnp.full_like(a, RHO), lam)
        P = ALParams(PM_PARAMS, jnp.asarray(0, jnp.int32), lam, rho)
        running = [lambda z, a=a: a.l(z[:4], z[4:], t, P) for a in (full, gn)]
        return dict(
            value=jnp.stack([r(z) for r in running]),
            grad=jnp.stack([jax.grad(r)(z) for r in running]),
            hessian=jnp.stack([jax.hessian(r)(z) for r in running]),
            g=pm_ineq(z[:4], z[4:], PM_PARAMS),
            J=jax.jacfwd(lambda z: pm_ineq(z[:4], z[4:], PM_PARAMS))(z),
            own=jax.hessian(lambda z: pm_l(z[:4], z[4:], None))(z),
            final=jnp.stack([jax.hessian(lambda x, a=a: a.lf(x, N_PM, P))(xf) for a in (full, gn)]),
        )

    r = jax.tree.map(np.asarray, terms(np.concatenate([x, u]), xf))
    assert r["value"][0] == r["value"][1]
    np.testing.assert_allclose(r["grad"][1], r["grad"][0], rtol=1e-14, atol=1e-14)
    g = r["g"]
    on = LAM + RHO * g > 0
    assert on.tolist() == [True, False, False, False, True]
    J = r["J"]
    expected = r["own"] + RHO * J[on].T @ J[on]
    np.testing.assert_allclose(r["hessian"][1], expected, rtol=1e-13, atol=1e-13)
    # the full Hessian adds (lam + rho g) times the obstacle's curvature -2 I on the position
    dropped = np.zeros((6, 6))
    dropped[:2, :2] = -2.0 * float(LAM + RHO * g[0]) * np.eye(2)
    np.testing.assert_allclose(r["hessian"][0], expected + dropped, rtol=1e-13, atol=1e-13)
    # final equality x_N = goal: affine, so both Hessians are rho I
    for final in r["final"]:
        np.testing.assert_allclose(final, RHO * np.eye(4), rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError, match="hessian"):
        jilqr.ALOptions(hessian="newton")


def test_float32(pm_solution):
    p32 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), PM_PARAMS)
    opts = jilqr.Options(tol=1e-5, max_iterations=100, constraints=jilqr.ALOptions(tol=1e-4))
    sol = jilqr.solve(PM, jnp.zeros(4, jnp.float32), jnp.zeros((N_PM, 2), jnp.float32), p32, opts)
    assert sol.U.dtype == jnp.float32 and sol.constraints.violation.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(sol.U)))
    # Measured: violation 9.3e-5 (ALOptions tol 1e-4), cost relative difference 1.1e-4 from
    # the float64 optimum (the float32 inputs differ by up to 3.0 on the obstacle arc: the
    # cost is flat along it). Tolerances 11x and 90x those.
    assert float(sol.constraints.violation) <= 1e-3
    np.testing.assert_allclose(float(sol.cost), float(pm_solution.cost), rtol=1e-2)


# ----------------------------------------------------------------------------- gradients


def test_gradient_lq_equals_dense_kkt_and_fd(tight):
    p = lq_params("inequality")
    U0 = jnp.zeros((N_LQ, m_LQ))

    def U_of(x0, e_shift):
        q = p._replace(g=p.g + e_shift)
        return jilqr.solve(LQ_PROBLEM, x0, U0, q, tight).U

    x0 = jnp.asarray(X0_LQ)
    dx = jnp.array([0.3, -0.2, 0.1])
    dg = jnp.array([0.05, -0.02])
    (_, U_dot), compiled = compiled_programs(jax.jvp, U_of, (x0, jnp.zeros(2)), (dx, dg))
    # the tangent rule (a dense KKT assembly and solve) runs as one jitted program, not op by
    # op. Measured: 18 programs (the rule, and one-operation programs: the shifted g, the
    # zero tangents of the solution's other fields), against 293 before jilqr/_adjoint.py's
    # `_tangent_program`, when every operation of the rule compiled on its own
    assert compiled.count("jit(_tangent_program)") == 1 and len(compiled) <= 30, compiled
    # reference: the dense QP with the same active set, differentiated by finite differences
    # (it is linear in x0 and g, so the difference quotient is exact up to round-off)
    sol = jilqr.solve(LQ_PROBLEM, x0, U0, p, tight)
    g = np.asarray(jilqr.constraint_values(LQ_PROBLEM, sol.X, sol.U, p).inequality).ravel()
    active = g > -1e-7
    eps = 1e-3
    zp = dense_qp(p._replace(g=p.g + eps * dg), X0_LQ + eps * np.asarray(dx), active)[0]
    zm = dense_qp(p._replace(g=p.g - eps * dg), X0_LQ - eps * np.asarray(dx), active)[0]
    np.testing.assert_allclose(np.asarray(U_dot).ravel(), (zp - zm) / (2 * eps), atol=1e-6)
    # and against finite differences of the solver itself (no active-set change for small eps)
    eps = 1e-4
    fd = (U_of(x0 + eps * dx, eps * dg) - U_of(x0 - eps * dx, -eps * dg)) / (2 * eps)
    np.testing.assert_allclose(np.asarray(U_dot), np.asarray(fd), atol=2e-5)


@pytest.mark.slow  # constrained gradients stay covered by test_gradient_lq_equals_dense_kkt_and_fd
def test_gradient_nonlinear_fd(pm_solution):
    """d cost / d radius through the obstacle solution, against central differences.

    (At this solution the contact sits between two stages, one active and one 7e-5 short of
    it: derivatives in x0 cross that active-set change within 1e-5, and the one-sided
    differences disagree there, so x0 is checked on the LQ problem instead.)"""
    opts = jilqr.Options(tol=1e-12, max_iterations=100, constraints=jilqr.ALOptions(tol=1e-10))

    def cost(r):
        return jilqr.solve(PM, jnp.asarray(X0_PM), pm_solution.U, dict(PM_PARAMS, radius=r), opts).cost

    g_r = jax.grad(cost)(jnp.asarray(RADIUS))
    eps = 1e-5
    right = (cost(RADIUS + eps) - cost(RADIUS)) / eps
    left = (cost(RADIUS) - cost(RADIUS - eps)) / eps
    assert abs(float(right) - float(left)) <= 1e-3 * abs(float(right))  # no active-set change
    fd_r = 0.5 * (right + left)
    assert abs(float(g_r) - float(fd_r)) <= 1e-4 * max(1.0, abs(float(fd_r)))
    assert abs(float(g_r)) > 0.1  # the obstacle matters


# ----------------------------------------------------------------------------- MPC


def test_mpc_constrained_warm_multipliers():
    opts = jilqr.mpc.MPCOptions(solver=jilqr.Options(tol=1e-8, max_iterations=50,
                                                 constraints=jilqr.ALOptions(tol=1e-6)),
                            max_steps=6)
    res = jilqr.mpc.run(PM, X0_PM, U0_PM, PM_PARAMS, options=opts)
    assert res.state.multipliers is not None and res.state.penalties is not None
    it = np.asarray(res.log.iterations)
    status = np.asarray(res.log.status)
    assert np.all(status[:6] == jilqr.Status.CONVERGED), status
    assert np.all(it[1:6] < it[0]), it  # warm steps take fewer inner iterations than the cold one
    # the closed loop keeps out of the obstacle
    d = np.linalg.norm(np.asarray(res.log.x)[:7, :2] - OBST, axis=1)
    assert np.all(d >= RADIUS - 1e-4)


# ----------------------------------------------------------------------------- the acrobot


def _acrobot_goal_problem():
    def feq(x, p):
        return acrobot.state_error(x, p.cost.x_des)

    return jilqr.Problem(acrobot.dynamics, acrobot.running_cost, acrobot.final_cost, final_equality=feq)


ACRO_EXACT = _acrobot_goal_problem()


def test_acrobot_exact_final_state_short_horizon():
    N = 80
    params = acrobot.default_params(jnp.float64)
    x0 = acrobot.x0(jnp.float64)
    # a reachable goal: where a smooth torque takes the acrobot in N steps
    U_ref = 2.0 * jnp.sin(jnp.linspace(0.0, 3.0, N))[:, None]
    X_ref, _ = jilqr.rollout(acrobot.SMOOTH_ABS, x0, U_ref, params)
    params = params._replace(cost=params.cost._replace(x_des=X_ref[-1]))
    opts = jilqr.Options(tol=1e-10, max_iterations=100)
    sol = jilqr.solve(ACRO_EXACT, x0, jnp.zeros((N, 1)), params, opts)
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    X, cost = jilqr.rollout(ACRO_EXACT, x0, sol.U, params)
    assert float(jnp.max(jnp.abs(acrobot.state_error(X[-1], X_ref[-1])))) <= 1e-6
    free = jilqr.solve(acrobot.SMOOTH_ABS, x0, jnp.zeros((N, 1)), params, opts)
    assert float(cost) >= float(free.cost) - 1e-9


@pytest.mark.slow
def test_acrobot_swingup_exact_upright():
    N = acrobot.HORIZON
    params = acrobot.default_params(jnp.float64)
    x0 = acrobot.x0(jnp.float64)
    opts = jilqr.Options(tol=1e-8, max_iterations=300)
    free = jilqr.solve(acrobot.SMOOTH_ABS, x0, jnp.zeros((N, 1)), params, opts)
    sol = jilqr.solve(ACRO_EXACT, x0, free.U, params, opts)  # warm: the unconstrained swing-up
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    X, cost = jilqr.rollout(ACRO_EXACT, x0, sol.U, params)
    assert float(jnp.max(jnp.abs(acrobot.state_error(X[-1], params.cost.x_des)))) <= 1e-6
    assert float(cost) >= float(free.cost) - 1e-9


@pytest.mark.slow
def test_sweep_accepts_constrained_problem():
    # a sweep needs a goal test (it refuses MPCOptions without one); 3 steps do not reach it
    opts = jilqr.mpc.MPCOptions(solver=jilqr.Options(tol=1e-6, max_iterations=30), max_steps=3,
                                goal_error=lambda x, p: jnp.linalg.norm(x - p["goal"]), goal_tol=1e-3)
    res = jilqr.sweep.run(PM, X0_PM, PM_PARAMS, seeds=(0, 1), noise_stds=(0.0, 0.01), inits=("zero",),
                          horizon=N_PM, m=2, options=opts, batch=4)
    assert np.all(np.asarray(res.stats.steps) == 3)
    assert np.all(np.asarray(res.stats.final_error) > 1e-3)  # not reached in 3 steps
    # each task equals its own closed loop, run alone (the sweep's batching changes nothing)
    for k, noise in enumerate((0.0, 0.01)):
        for j, seed in enumerate((0, 1)):
            one = jilqr.mpc.run(PM, X0_PM, U0_PM, PM_PARAMS, key=jax.random.PRNGKey(seed), noise_std=noise,
                                options=opts)
            peak = float(jnp.max(jnp.abs(one.log.u[:3])))
            np.testing.assert_allclose(float(res.stats.max_abs_u[k, 0, j]), peak, rtol=1e-12)
            assert int(res.stats.first_iterations[k, 0, j]) == int(one.first_iterations)
