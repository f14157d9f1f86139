"""The primal-dual interior point (`jilqr.InteriorPointOptions`, docs/constraints.md).

Every reference is independent of the code under test: the KKT conditions of the returned
point rebuilt here from scratch (the single-shooting Lagrangian written by hand and
differentiated by `jax.grad`, complementarity and feasibility), scipy SLSQP on the
single-shooting problem, and central finite differences of solves.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_constraints import LQ_PROBLEM, N_LQ, X0_LQ, dense_qp, lq_params, m_LQ

import jilqr
from jilqr.manifolds import UnitQuaternion, quaternion_conjugate, quaternion_exp, quaternion_log, quaternion_product

scipy_optimize = pytest.importorskip("scipy.optimize")

IP = jilqr.Options(constraints=jilqr.InteriorPointOptions())

# ----------------------------------------------------------------------------- problems

DT = 0.1


def pm_f(x, u, p):
    return jnp.concatenate([x[:2] + DT * x[2:], x[2:] + DT * u])


def pm_l(x, u, p):
    return 0.5 * DT * jnp.sum(u * u)


def pm_lf(x, p):
    return 0.0 * jnp.sum(x)


def pm_obstacle(x, u, p):
    d = x[:2] - p["centre"]
    return jnp.stack([p["radius"] ** 2 - d @ d])


def pm_ineq(x, u, p):  # the disc and |u_j| <= u_max
    return jnp.concatenate([pm_obstacle(x, u, p), u - p["u_max"], -u - p["u_max"]])


def pm_goal(x, p):
    return x - p["goal"]


PM = jilqr.Problem(pm_f, pm_l, pm_lf, inequality=pm_ineq, final_equality=pm_goal)
PM_DISC = jilqr.Problem(pm_f, pm_l, pm_lf, inequality=pm_obstacle, final_equality=pm_goal)
N_PM = 20
X0_PM = jnp.zeros(4)


def pm_params(dtype=jnp.float64, u_max=3.0):
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return {"centre": f([0.7, -0.05]), "radius": f(0.35), "u_max": f(u_max), "goal": f([1.5, 0.0, 0.0, 0.0])}


def pm_start(dtype=jnp.float64):
    """Inputs whose rollout passes above the disc (a start off the mirror line)."""
    U = np.zeros((N_PM, 2))
    U[:4, 1], U[4:8, 1] = 1.0, -1.0
    return jnp.asarray(U, dtype)


def rollout(problem, x0, U, params):
    return jilqr.rollout(problem, x0, U, params)[0]


def kkt_residuals(problem, x0, sol, params):
    """(stationarity, complementarity, primal violation, min dual) of sol, from scratch:
    the single-shooting Lagrangian J(U) + sum y g + sum lam h + y_f g_f + lam_f h_f."""
    mult = sol.constraints.multipliers
    N, m = sol.U.shape

    def lagrangian(u):
        U = u.reshape(N, m)
        X = rollout(problem, x0, U, params)
        v = jilqr.constraint_values(problem, X, U, params)
        J = jilqr.trajectory_cost(problem, X, U, params)
        return (J + jnp.sum(mult.inequality * v.inequality) + jnp.sum(mult.equality * v.equality)
                + jnp.sum(mult.final_inequality * v.final_inequality)
                + jnp.sum(mult.final_equality * v.final_equality))

    grad = jax.grad(lagrangian)(sol.U.ravel())
    v = jilqr.constraint_values(problem, sol.X, sol.U, params)
    comp = max(float(jnp.max(jnp.abs(mult.inequality * v.inequality), initial=0.0)),
               float(jnp.max(jnp.abs(mult.final_inequality * v.final_inequality), initial=0.0)))
    viol = max(float(jnp.max(v.inequality, initial=0.0)), float(jnp.max(jnp.abs(v.equality), initial=0.0)),
               float(jnp.max(v.final_inequality, initial=0.0)), float(jnp.max(jnp.abs(v.final_equality), initial=0.0)))
    ymin = min(float(jnp.min(mult.inequality, initial=1.0)), float(jnp.min(mult.final_inequality, initial=1.0)))
    return float(jnp.max(jnp.abs(grad))), comp, viol, ymin


def slsqp(problem, x0, U0, params, ftol=1e-14):
    """scipy SLSQP on the single-shooting problem in U (jitted values and Jacobians)."""
    N, m = U0.shape

    def split(u):
        U = jnp.asarray(u).reshape(N, m)
        X = rollout(problem, x0, U, params)
        return X, U

    cost = jax.jit(lambda u: jilqr.trajectory_cost(problem, *split(u), params))
    ineq = jax.jit(lambda u: -jnp.concatenate([a.ravel() for a in jilqr.constraint_values(problem, *split(u),
                                                                                           params)[::2]]))
    eq = jax.jit(lambda u: jnp.concatenate([a.ravel() for a in jilqr.constraint_values(problem, *split(u),
                                                                                        params)[1::2]]))
    cons = [{"type": "ineq", "fun": lambda u: np.asarray(ineq(u)), "jac": lambda u: np.asarray(jax.jacfwd(ineq)(u))},
            {"type": "eq", "fun": lambda u: np.asarray(eq(u)), "jac": lambda u: np.asarray(jax.jacfwd(eq)(u))}]
    r = scipy_optimize.minimize(lambda u: float(cost(u)), np.asarray(U0).ravel(),
                                jac=lambda u: np.asarray(jax.grad(cost)(u)), constraints=cons, method="SLSQP",
                                options={"maxiter": 500, "ftol": ftol})
    assert r.success, r.message
    return r.x.reshape(N, m), float(r.fun)


@pytest.fixture(scope="module")
def pm_solution():
    params = pm_params()
    sol = jilqr.solve(PM, X0_PM, pm_start(), params, IP)
    return params, sol


# ----------------------------------------------------------------------------- KKT and SLSQP


def test_point_mass_kkt_from_scratch(pm_solution):
    params, sol = pm_solution
    assert sol.status_name == "converged", sol.message
    info = sol.constraints
    assert int(info.inner_iterations) == int(sol.iterations) <= 60
    assert float(info.barrier) <= 1e-8 and float(info.kkt_error) <= 1e-6
    stat, comp, viol, ymin = kkt_residuals(PM, X0_PM, sol, params)
    assert stat <= 1e-6, stat
    assert comp <= 1e-7, comp
    assert viol <= 1e-8, viol
    assert ymin >= 0.0
    assert float(sol.constraints.violation) <= 1e-8
    # the disc is active somewhere: the solution goes around it, not through
    v = jilqr.constraint_values(PM, sol.X, sol.U, params).inequality[:, 0]
    assert float(jnp.max(v)) > -1e-6
    # slacks: g + s = 0 at convergence, s > 0
    s = info.slacks.inequality
    assert float(jnp.min(s)) > 0 and float(jnp.max(jnp.abs(v + s[:, 0]))) <= 1e-8


def test_point_mass_matches_slsqp(pm_solution):
    """SLSQP from the returned inputs perturbed by 0.05 (from pm_start it stops on "positive
    directional derivative"), so that it polishes within the same local minimum."""
    params, sol = pm_solution
    noise = 0.05 * np.random.default_rng(0).normal(size=sol.U.shape)
    U_ref, J_ref = slsqp(PM, X0_PM, sol.U + noise, params, ftol=1e-12)
    assert abs(float(sol.cost) - J_ref) <= 1e-6 * abs(J_ref), (float(sol.cost), J_ref)
    np.testing.assert_allclose(np.asarray(sol.U), U_ref, atol=1e-4)


@pytest.mark.parametrize("kind", ["equality", "inequality"])
def test_lq_kkt_and_dense_qp(kind):
    """test_constraints' random LQ problem (stage and final equalities with far
    inequalities, or active affine inequalities): the KKT residuals, and the dense
    equality-constrained QP with the active set that complementarity gives (y > s), whose
    certificate (feasible, inequality multipliers >= 0) makes it the optimum."""
    p = lq_params(kind)
    x0 = jnp.asarray(X0_LQ)
    sol = jilqr.solve(LQ_PROBLEM, x0, jnp.zeros((N_LQ, m_LQ)), p, IP)
    assert sol.status_name == "converged", sol.message
    assert int(sol.iterations) <= 15
    stat, comp, viol, ymin = kkt_residuals(LQ_PROBLEM, x0, sol, p)
    assert stat <= 1e-7 and comp <= 1e-7 and viol <= 1e-8 and ymin >= 0, (stat, comp, viol, ymin)
    info = sol.constraints
    active = np.asarray(info.multipliers.inequality > info.slacks.inequality).ravel()
    assert active.any() == (kind == "inequality")
    z, nu, (Ain, bin_), _, C = dense_qp(p, X0_LQ, active)
    assert np.all(Ain @ z + bin_ <= 1e-9)
    assert np.all(nu[C.shape[0] - active.sum():] >= -1e-9)
    np.testing.assert_allclose(np.asarray(sol.U).ravel(), z, atol=1e-6)


# ----------------------------------------------------------------------------- starts and statuses


def test_infeasible_start_inside_the_disc():
    """The first rollout runs through the disc (g > 0 at several stages): the slacks take
    the infeasibility and the iterates leave the disc."""
    params = pm_params()
    U0 = jnp.zeros((N_PM, 2)).at[:, 0].set(0.7).at[:, 1].set(0.05)
    X0 = rollout(PM, X0_PM, U0, params)
    assert float(jnp.max(jilqr.constraint_values(PM, X0, U0, params).inequality[:, 0])) > 0.05
    sol = jilqr.solve(PM, X0_PM, U0, params, IP)
    assert sol.status_name == "converged", sol.message
    assert float(sol.constraints.violation) <= 1e-8
    stat, comp, viol, _ = kkt_residuals(PM, X0_PM, sol, params)
    assert stat <= 1e-6 and comp <= 1e-7 and viol <= 1e-8


def test_infeasible_problem_status_finite_and_batch():
    """|u| <= 0.1 cannot reach the goal: CONSTRAINT_VIOLATION, finite outputs; in a vmapped
    batch the feasible member still converges."""
    tight = pm_params(u_max=0.1)
    sol = jilqr.solve(PM, X0_PM, pm_start() * 0.05, tight, IP.replace(max_iterations=60))
    assert sol.status == jilqr.Status.CONSTRAINT_VIOLATION, sol.message
    for a in jax.tree.leaves(sol):
        assert np.all(np.isfinite(np.asarray(a))), a
    assert float(sol.constraints.violation) > 1e-3
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), pm_params(), tight)
    batch = jax.vmap(lambda p: jilqr.solve(PM, X0_PM, pm_start() * 0.05, p, IP.replace(max_iterations=60)))(both)
    assert list(np.asarray(batch.status)) == [jilqr.Status.CONVERGED, jilqr.Status.CONSTRAINT_VIOLATION]
    assert np.all(np.isfinite(np.asarray(batch.U)))


def test_unsupported_and_validation():
    params = pm_params()
    with pytest.raises(NotImplementedError, match="UnrolledAdjoint"):
        jilqr.solve(PM, X0_PM, pm_start(), params, IP, adjoint=jilqr.UnrolledAdjoint())
    # the default's refusal names the method that runs it (ALOptions converges there: 4.6e-7)
    with pytest.raises(NotImplementedError, match="ALOptions"):
        jilqr.solve(PM, X0_PM, pm_start(), params, jilqr.Options(backward_pass="parallel"))
    with pytest.raises(ValueError, match="hessian"):
        jilqr.InteriorPointOptions(hessian="full")
    with pytest.raises(ValueError):
        jilqr.InteriorPointOptions(kappa_mu=1.5)
    with pytest.raises(TypeError, match="InteriorPointOptions"):
        jilqr.Options(constraints="interior point")


# ----------------------------------------------------------------------------- combinations


def test_bounds_equal_input_inequalities(pm_solution):
    """Input limits as `bounds=` (the backward pass's box QP) and the disc as the only
    inequality give the optimum of the limits written as inequalities."""
    params, sol = pm_solution
    u = params["u_max"]
    sb = jilqr.solve(PM_DISC, X0_PM, pm_start(), params, IP, bounds=(-u, u))
    assert sb.status_name == "converged", sb.message
    assert abs(float(sb.cost) - float(sol.cost)) <= 1e-6 * float(sol.cost)
    np.testing.assert_allclose(np.asarray(sb.U), np.asarray(sol.U), atol=1e-4)
    # with tighter bounds the limits bind, and both constraint kinds hold
    sb2 = jilqr.solve(PM_DISC, X0_PM, pm_start(), params, IP, bounds=(-2.2, 2.2))
    assert sb2.status_name == "converged", sb2.message
    assert float(jnp.max(jnp.abs(sb2.U))) <= 2.2 + 1e-12 and float(sb2.constraints.violation) <= 1e-8
    assert float(jnp.max(jnp.abs(sb2.U))) >= 2.2 - 1e-6
    # d cost / d goal with the bounds active (held by the tangent) against central differences
    tight = IP.replace(constraints=jilqr.InteriorPointOptions(tol=1e-10))

    def cost(gx):
        p = {**params, "goal": params["goal"].at[0].set(gx)}
        return jilqr.solve(PM_DISC, X0_PM, pm_start(), p, tight, bounds=(-2.2, 2.2)).cost

    g, h = float(jax.grad(cost)(1.5)), 1e-5
    fd = (float(cost(1.5 + h)) - float(cost(1.5 - h))) / (2 * h)
    assert abs(g - fd) <= 1e-4 * max(1.0, abs(fd)), (g, fd)


def test_vmap_matches_single_solves():
    params = pm_params()
    x0s = jnp.stack([X0_PM, X0_PM.at[1].set(-0.05)])
    batch = jax.vmap(lambda x0: jilqr.solve(PM, x0, pm_start(), params, IP))(x0s)
    for i in range(2):
        one = jilqr.solve(PM, x0s[i], pm_start(), params, IP)
        assert int(batch.status[i]) == int(one.status) == jilqr.Status.CONVERGED
        np.testing.assert_allclose(np.asarray(batch.U[i]), np.asarray(one.U), atol=1e-9)


def test_sequential_line_search_takes_the_same_steps(pm_solution):
    """`Options(line_search="sequential")`: the step sizes one after the other (the trial
    traced once) accept the staged search's alpha, so the solve is the same; under vmap too.
    The reference: the KKT conditions from scratch."""
    params, staged = pm_solution
    seq = IP.replace(line_search="sequential")
    sol = jilqr.solve(PM, X0_PM, pm_start(), params, seq)
    assert sol.status_name == "converged", sol.message
    assert int(sol.iterations) == int(staged.iterations)
    np.testing.assert_allclose(np.asarray(sol.U), np.asarray(staged.U), atol=1e-10)
    stat, comp, viol, ymin = kkt_residuals(PM, X0_PM, sol, params)
    assert stat <= 1e-6 and comp <= 1e-7 and viol <= 1e-8 and ymin >= 0.0, (stat, comp, viol)
    x0s = jnp.stack([X0_PM, X0_PM + jnp.array([0.0, 0.05, 0.0, 0.0])])
    batch = jax.vmap(lambda x0: jilqr.solve(PM, x0, pm_start(), params, seq))(x0s)
    assert np.all(np.asarray(batch.status) == jilqr.Status.CONVERGED), batch.status
    np.testing.assert_allclose(np.asarray(batch.U[0]), np.asarray(sol.U), atol=1e-9)


def test_float32(pm_solution):
    params64, sol64 = pm_solution
    sol = jilqr.solve(PM, X0_PM.astype(jnp.float32), pm_start(jnp.float32), pm_params(jnp.float32), IP)
    assert sol.U.dtype == jnp.float32
    assert sol.status_name == "converged", sol.message
    assert float(sol.constraints.violation) <= 1e-4
    assert abs(float(sol.cost) - float(sol64.cost)) <= 1e-4 * float(sol64.cost)


def test_float32_with_loose_limits_converges():
    """Slacks of about 1000 (|u| <= 1000 beside the disc): float32's round-off of g + s is then
    about 1e-4, above its tol of 100 eps, and was counted as infeasibility (200 iterations,
    constraint_violation). The reference: the float64 solve of the same problem."""
    ref = jilqr.solve(PM, X0_PM, pm_start(), pm_params(u_max=1000.0), IP)
    sol = jilqr.solve(PM, X0_PM.astype(jnp.float32), pm_start(jnp.float32), pm_params(jnp.float32, 1000.0), IP)
    assert ref.status_name == "converged", ref.message
    assert sol.U.dtype == jnp.float32
    assert sol.status_name == "converged", sol.message
    assert int(sol.iterations) <= 2 * int(ref.iterations)
    assert float(sol.constraints.violation) <= 1e-4
    assert abs(float(sol.cost) - float(ref.cost)) <= 1e-4 * float(ref.cost)


def pm_l_weighted(x, u, p):
    return p["w"] * pm_l(x, u, p)


PM_WEIGHTED = jilqr.Problem(pm_f, pm_l_weighted, pm_lf, inequality=pm_ineq, final_equality=pm_goal)


@pytest.mark.parametrize("w", [1e2, 1e4])
def test_the_units_of_the_cost_do_not_matter(pm_solution, w):
    """The cost times w has the same minimizer, multipliers times w. Unscaled, the barrier,
    the equalities' penalty and the tolerances are absolute: at w = 1e4 the solve ended at
    constraint_violation after 200 iterations (1e2: 48 instead of 22). The reference: the KKT
    conditions of the weighted problem from scratch, and the unweighted solution."""
    params, sol1 = pm_solution
    pw = dict(params, w=jnp.asarray(w))
    sol = jilqr.solve(PM_WEIGHTED, X0_PM, pm_start(), pw, IP)
    assert sol.status_name == "converged", sol.message
    assert int(sol.iterations) <= 2 * int(sol1.iterations), (int(sol.iterations), int(sol1.iterations))
    stat, comp, viol, ymin = kkt_residuals(PM_WEIGHTED, X0_PM, sol, pw)
    assert stat <= 1e-6 * w and comp <= 1e-7 * w and viol <= 1e-8 and ymin >= 0.0, (stat, comp, viol)
    np.testing.assert_allclose(np.asarray(sol.U), np.asarray(sol1.U), atol=1e-5)
    np.testing.assert_allclose(np.asarray(sol.constraints.multipliers.final_equality) / w,
                               np.asarray(sol1.constraints.multipliers.final_equality), rtol=1e-5, atol=1e-8)


def test_mpc_warm_starts_duals_and_slacks():
    params = pm_params()
    opts = jilqr.mpc.MPCOptions(solver=IP, max_steps=5)
    res = jilqr.mpc.run(PM, X0_PM, pm_start(), params, options=opts)
    it = np.asarray(res.log.iterations)[:5]
    assert np.all(np.asarray(res.log.status)[:5] == jilqr.Status.CONVERGED), res.log.status
    assert np.all(it[1:] < it[0]), it
    # the carried slacks are the solve's (positive on the inequality rows)
    assert float(jnp.min(res.state.penalties.inequality)) > 0
    # solve_from a converged plan (cold duals) comes back to the same optimum
    sol = jilqr.solve(PM, X0_PM, pm_start(), params, IP)
    again = jilqr.solve_from(PM, sol.X, sol.U, params, IP)
    assert again.status_name == "converged", again.message
    assert abs(float(again.cost) - float(sol.cost)) <= 1e-7 * float(sol.cost)


# ----------------------------------------------------------------------------- manifolds


def att_f(q, w, p):
    return quaternion_product(q, quaternion_exp(0.5 * DT * w))


def att_l(q, w, p):
    return 0.5 * DT * jnp.sum(w * w)


def att_lf(q, p):
    return 0.0 * jnp.sum(q)


def att_ineq(q, w, p):
    return jnp.concatenate([w - 1.2, -w - 1.2])


def att_goal(q, p):
    return quaternion_log(quaternion_product(quaternion_conjugate(p), q))


ATT = jilqr.Problem(att_f, att_l, att_lf, inequality=att_ineq, final_equality=att_goal, state=UnitQuaternion())


def test_quaternion_attitude_matches_slsqp():
    goal = quaternion_exp(jnp.array([0.6, -0.4, 0.3]))
    q0 = jnp.array([1.0, 0.0, 0.0, 0.0])
    U0 = jnp.zeros((12, 3)) + 0.01
    sol = jilqr.solve(ATT, q0, U0, goal, IP)
    assert sol.status_name == "converged", sol.message
    assert float(sol.constraints.violation) <= 1e-8
    _, J_ref = slsqp(ATT, q0, U0, goal)
    assert abs(float(sol.cost) - J_ref) <= 1e-6 * J_ref
    # the rate limits stay inactive (|w| = 1 at the optimum): their duals vanish with mu
    assert float(jnp.max(sol.constraints.multipliers.inequality)) <= 1e-6


def test_quaternion_attitude_in_multiple_shooting_from_a_gapped_start():
    """On a state manifold, multiple shooting from quaternions interpolated along the geodesic
    to the goal with zero rates (gaps at every stage): the node step retracts each node
    (`_shooting.node_step`), the gaps close, and the minimum is SLSQP's single-shooting one."""
    goal = quaternion_exp(jnp.array([0.6, -0.4, 0.3]))
    q0 = jnp.array([1.0, 0.0, 0.0, 0.0])
    N = 12
    t = jnp.linspace(0.0, 1.0, N + 1)[:, None]
    X = jax.vmap(quaternion_exp)(t * jnp.array([0.6, -0.4, 0.3])[None, :])
    U = jnp.zeros((N, 3)) + 0.01
    assert float(jnp.max(jnp.abs(jilqr.rollout(ATT, q0, U, goal)[0] - X))) > 0.1  # a gapped start
    sol = jilqr.solve_from(ATT, X, U, goal, IP_MS)
    assert sol.status_name == "converged", sol.message
    assert float(sol.gap) <= 1e-10 and float(sol.constraints.violation) <= 1e-8
    _, J_ref = slsqp(ATT, q0, U, goal)
    assert abs(float(sol.cost) - J_ref) <= 1e-6 * J_ref


# ----------------------------------------------------------------------------- gradients


def test_gradient_matches_finite_differences(pm_solution):
    """ImplicitAdjoint with the active set from complementarity (y > s): d cost / d goal."""
    params, _ = pm_solution
    tight = IP.replace(constraints=jilqr.InteriorPointOptions(tol=1e-10))

    def cost(gx):
        p = {**params, "goal": params["goal"].at[0].set(gx)}
        return jilqr.solve(PM, X0_PM, pm_start(), p, tight).cost

    g = float(jax.grad(cost)(1.5))
    h = 1e-5
    fd = (float(cost(1.5 + h)) - float(cost(1.5 - h))) / (2 * h)
    assert abs(g - fd) <= 1e-5 * max(1.0, abs(fd)), (g, fd)


def test_gradient_of_a_weighted_cost_matches_finite_differences(pm_solution):
    """The same gradient with the cost times 1e4 (the iteration scales it down by 1e-3, and
    its multipliers come back in the cost's units for the implicit tangent)."""
    params, _ = pm_solution
    tight = IP.replace(constraints=jilqr.InteriorPointOptions(tol=1e-10))

    def cost(gx):
        p = {**params, "goal": params["goal"].at[0].set(gx), "w": jnp.asarray(1e4)}
        return jilqr.solve(PM_WEIGHTED, X0_PM, pm_start(), p, tight).cost

    g = float(jax.grad(cost)(1.5))
    h = 1e-5
    fd = (float(cost(1.5 + h)) - float(cost(1.5 - h))) / (2 * h)
    assert abs(g - fd) <= 1e-5 * max(1.0, abs(fd)), (g, fd)


IP_MS = IP.replace(shooting="multiple")


def _bump_start(dtype=jnp.float64):
    """States interpolated from x0 to the goal over a bump above the disc, zero inputs: an
    iterate with gaps at every stage (the start of a multiple-shooting NLP)."""
    t = jnp.linspace(0.0, 1.0, N_PM + 1, dtype=dtype)[:, None]
    X = jnp.concatenate([1.5 * t, 0.4 * jnp.sin(jnp.pi * t), jnp.zeros((N_PM + 1, 2), dtype)], axis=1)
    return X, jnp.zeros((N_PM, 2), dtype)


def test_multiple_shooting_from_a_gapped_start(pm_solution):
    """Multiple shooting from states with gaps: the gaps close, and the point meets the KKT
    conditions rebuilt from scratch; it is the single-shooting solve's minimum. With bounds
    too, and under vmap over two obstacle radii."""
    params, single = pm_solution
    X, U = _bump_start()
    assert float(jnp.max(jnp.abs(jilqr.rollout(PM, X[0], U, params)[0] - X))) > 0.1  # a gapped start
    sol = jilqr.solve_from(PM, X, U, params, IP_MS)
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    assert float(sol.gap) <= 1e-10
    np.testing.assert_allclose(np.asarray(sol.X), np.asarray(rollout(PM, X0_PM, sol.U, params)), atol=1e-10)
    stat, comp, viol, ymin = kkt_residuals(PM, X0_PM, sol, params)
    # measured: 6e-12, 1.1e-9, 4e-11
    assert stat < 1e-6 and comp < 1e-7 and viol < 1e-8 and ymin >= 0
    np.testing.assert_allclose(np.asarray(sol.U), np.asarray(single.U), atol=1e-6)

    bounds = (jnp.full((N_PM, 2), -2.2), jnp.full((N_PM, 2), 2.2))
    ms = jilqr.solve_from(PM_DISC, X, U, params, IP_MS, bounds=bounds)
    ss = jilqr.solve(PM_DISC, X0_PM, pm_start(), params, IP, bounds=bounds)
    assert ms.status == ss.status == jilqr.Status.CONVERGED
    assert float(jnp.max(jnp.abs(ms.U))) <= 2.2 and float(ms.gap) <= 1e-10
    np.testing.assert_allclose(np.asarray(ms.U), np.asarray(ss.U), atol=1e-6)  # measured 7e-12

    radii = jnp.array([0.3, 0.35])
    batch = jax.vmap(lambda r: jilqr.solve_from(PM, X, U, {**params, "radius": r}, IP_MS))(radii)
    assert list(np.asarray(batch.status)) == [jilqr.Status.CONVERGED] * 2
    np.testing.assert_allclose(np.asarray(batch.U[1]), np.asarray(sol.U), atol=1e-8)

    # ImplicitAdjoint: d cost / d radius against central differences of solves (measured
    # 7.2095397 against 7.2095393)
    def cost(r):
        return jilqr.solve_from(PM, X, U, {**params, "radius": r}, IP_MS).cost

    h = 1e-5
    fd = (cost(0.35 + h) - cost(0.35 - h)) / (2 * h)
    np.testing.assert_allclose(float(jax.grad(cost)(jnp.asarray(0.35))), float(fd), rtol=1e-5)


def _unicycle_f(x, u, p):
    return x + DT * jnp.stack([u[0] * jnp.cos(x[2]), u[0] * jnp.sin(x[2]), u[1]])


def _unicycle_ineq(x, u, p):  # two discs and |v| <= 1.5, |w| <= 3
    centres, radii = jnp.array([[1.0, 0.1], [2.0, -0.2]]), jnp.array([0.35, 0.3])
    d = x[None, :2] - centres
    return jnp.concatenate([radii**2 - jnp.sum(d * d, axis=1), u - jnp.array([1.5, 3.0]), -u - jnp.array([1.5, 3.0])])


UNICYCLE = jilqr.Problem(_unicycle_f, lambda x, u, p: 0.5 * DT * jnp.sum(u * u), lambda x, p: 0.0 * jnp.sum(x),
                         inequality=_unicycle_ineq, final_equality=lambda x, p: x - jnp.array([3.0, 0.0, 0.0]))


def test_multiple_shooting_moves_the_nodes_by_the_linear_step():
    """A nonlinear problem from a gapped start (benchmarks/bench_constraints.py's two-obstacle
    unicycle, N = 40, from the states interpolated from x0 to the goal): while gaps above tol
    remain, every node moves by the linear step (`_shooting.node_step`, the full-space
    Newton step of the NLP), not by the closing rollout, whose second-order deviations along
    the horizon kept the steps tiny. The point meets the KKT conditions rebuilt from scratch,
    and the gaps are closed. Regression pin on the count: 34 iterations measured (IPOPT 36
    on the same NLP from the same point); the closing rollout took 129."""
    N = 40
    t = jnp.linspace(0.0, 1.0, N + 1)[:, None]
    X = t * jnp.array([3.0, 0.0, 0.0])[None, :]
    sol = jilqr.solve_from(UNICYCLE, X, jnp.zeros((N, 2)), None, IP_MS)
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    assert int(sol.iterations) <= 60, int(sol.iterations)
    assert float(sol.gap) <= 1e-10
    stat, comp, viol, ymin = kkt_residuals(UNICYCLE, jnp.zeros(3), sol, None)
    assert stat < 1e-6 and comp < 1e-7 and viol < 1e-8 and ymin >= 0, (stat, comp, viol, ymin)


def test_single_shooting_unicycle_stays_near_its_linear_model():
    """The same unicycle in single shooting from the rollout of zero inputs. Unbounded growth
    of theta let the Gauss-Newton steps swing the rollout below both discs (theta 0.03, 1.2,
    12.9) into the other local minimum, J 2.021171; a trial may now have at most 5 max(1,
    theta) of the current point. The reference is IPOPT's, not ours: 1.8768578 on the
    single-shooting NLP from the same U0 and on the multiple-shooting NLP from the rollout
    (`benchmarks/bench_constraints.py --single-shooting`, casadi 3.8.2 with IPOPT 3.14),
    and the point meets the KKT conditions rebuilt from scratch."""
    sol = jilqr.solve(UNICYCLE, jnp.zeros(3), jnp.zeros((40, 2)), None, IP)
    assert sol.status == jilqr.Status.CONVERGED, sol.message
    assert abs(float(sol.cost) - 1.8768578) <= 1e-6 * 1.8768578, float(sol.cost)
    stat, comp, viol, ymin = kkt_residuals(UNICYCLE, jnp.zeros(3), sol, None)
    assert stat < 1e-6 and comp < 1e-7 and viol < 1e-8 and ymin >= 0, (stat, comp, viol, ymin)


def test_multiple_shooting_from_a_rollout_is_single_shooting(pm_solution):
    """A gap-free start: every iterate is a rollout, so multiple shooting takes the very
    steps of single shooting (bit for bit, iterations and inputs)."""
    params, single = pm_solution
    sol = jilqr.solve(PM, X0_PM, pm_start(), params, IP_MS)
    assert int(sol.iterations) == int(single.iterations)
    np.testing.assert_array_equal(np.asarray(sol.U), np.asarray(single.U))


def test_the_default_is_the_interior_point_and_says_what_converged(pm_solution):
    """`Options()` solves a constrained problem by the interior point (the same steps as
    `InteriorPointOptions()` given explicitly), and its message names the KKT error, scalar
    and batched; the augmented Lagrangian's names the cost decrease."""
    params, sol = pm_solution
    default = jilqr.solve(PM, X0_PM, pm_start(), params, jilqr.Options())
    assert default.constraints.barrier is not None
    np.testing.assert_array_equal(np.asarray(default.U), np.asarray(sol.U))
    assert "KKT error" in sol.message
    both = jax.tree.map(lambda a: jnp.stack([a, a]), sol)
    assert list(both.message) == [sol.message] * 2
    al = jilqr.solve(PM, X0_PM, pm_start(), params, jilqr.Options(constraints=jilqr.ALOptions()))
    assert al.constraints.barrier is None and "cost decrease" in al.message, al.message


def _disc(x, u, p):
    return jnp.stack([0.25 - jnp.sum((x[:2] - jnp.asarray([-1.0, -0.5])) ** 2)])


def _at_origin(x, p):
    return x[:2]


def test_the_dynamics_curvature_once_the_rate_is_linear():
    """The unicycle system (its costs: state weight 10, so large costates) around a disc
    on its straight path, its final position held at the origin, speeds within +-2: with
    the constraints' curvature alone its full steps converge at a linear rate (about 7 %
    per iteration; 150 iterations end unconverged), and `hessian="auto"` (the default)
    then adds the dynamics' curvature and converges. The KKT conditions of the returned
    point from scratch: the Lagrangian's gradient, projected where an input is on its
    bound."""
    from jilqr.systems import unicycle

    base = unicycle.PROBLEM
    problem = jilqr.Problem(base.dynamics, base.running_cost, base.final_cost, inequality=_disc,
                            final_equality=_at_origin)
    params = unicycle.default_params(jnp.float64)
    x0, U0, lim = jnp.asarray([-2.0, -1.0, 0.3]), jnp.zeros((60, 2)), 2.0
    opts = jilqr.Options(max_iterations=150)
    sol = jilqr.solve(problem, x0, U0, params, opts, bounds=(-lim, lim))
    assert sol.status_name == "converged", sol.message
    mult = sol.constraints.multipliers

    def lagrangian(U):
        X = rollout(problem, x0, U, params)
        v = jilqr.constraint_values(problem, X, U, params)
        return (jilqr.trajectory_cost(problem, X, U, params) + jnp.sum(mult.inequality * v.inequality)
                + jnp.sum(mult.final_equality * v.final_equality))

    grad = np.array(jax.grad(lagrangian)(sol.U))
    U = np.asarray(sol.U)
    grad[(U >= lim - 1e-5) & (grad < 0)] = 0.0  # on the upper bound, a descent that goes up
    grad[(U <= -lim + 1e-5) & (grad > 0)] = 0.0
    v = jilqr.constraint_values(problem, sol.X, sol.U, params)
    assert np.max(np.abs(grad)) < 1e-5, np.max(np.abs(grad))  # the costs are of order 1e3
    assert float(jnp.max(jnp.abs(mult.inequality * v.inequality))) < 1e-6
    assert float(sol.constraints.violation) < 1e-8 and float(jnp.min(mult.inequality)) >= 0
    # vmapped (the dynamics' pass through `update_if`: only the members that want it)
    x0s = jnp.stack([x0, x0.at[1].add(0.05)])
    batch = jax.vmap(lambda x: jilqr.solve(problem, x, U0, params, opts, bounds=(-lim, lim)))(x0s)
    other = jilqr.solve(problem, x0s[1], U0, params, opts, bounds=(-lim, lim))
    for i, one in enumerate((sol, other)):
        assert int(batch.status[i]) == int(one.status) == jilqr.Status.CONVERGED, one.message
        assert int(batch.iterations[i]) == int(one.iterations)
        np.testing.assert_allclose(np.asarray(batch.U[i]), np.asarray(one.U), atol=1e-9)
    slow = jilqr.solve(problem, x0, U0, params,
                       opts.replace(constraints=jilqr.InteriorPointOptions(hessian="constraints")),
                       bounds=(-lim, lim))
    assert slow.status_name == "max_iterations", slow.message
    assert abs(float(slow.cost) - float(sol.cost)) <= 1e-6 * float(sol.cost)  # the same minimum, unconverged
