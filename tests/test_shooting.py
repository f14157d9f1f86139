"""Multiple shooting (``Options(shooting="multiple")``): iterates with gaps.

Judges independent of the solver: the dense KKT solution of LQ problems (tests/helpers.py),
a plain Python rollout of the returned inputs, `jax.grad` of a single-shooting cost written
with its own `lax.scan`, and, for the gap closing and the expected reduction, the exact
arithmetic of a linear-quadratic problem.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    ATTITUDE,
    ATTITUDE_GOAL,
    ATTITUDE_N,
    ATTITUDE_OPTS,
    ATTITUDE_W,
    ATTITUDE_X0,
    LQ,
    PENDULUM,
    RIGID_BODY_DT,
    UNICYCLE,
    lq_dynamics,
    lq_kkt_solution,
    pendulum_dynamics,
    pendulum_goal,
    pendulum_params,
    python_rollout,
    random_lq,
    rigid_body,
    single_shooting_cost,
    unicycle_dynamics,
    unicycle_params,
)

import jilqr
from jilqr._line_search import forward_pass
from jilqr._shooting import gaps
from jilqr.manifolds import quaternion_exp, quaternion_log

MS = jilqr.Options(max_iterations=100, tol=1e-10, shooting="multiple")
SS = MS.replace(shooting="single")
N_LQ = 12
N_P = 30


def _lq(seed=0, n=3, m=2):
    rng = np.random.default_rng(seed)
    p = {k: jnp.asarray(v) for k, v in random_lq(rng, n, m).items()}
    x0 = jnp.asarray(rng.normal(size=n))
    X = jnp.asarray(rng.normal(size=(N_LQ + 1, n))).at[0].set(x0)  # far from any rollout
    U = jnp.asarray(rng.normal(size=(N_LQ, m)))
    return p, x0, X, U


def _pendulum_start(dtype=jnp.float64):
    """A straight line from hanging to upright, rates from its slope: not a rollout."""
    p = pendulum_params(dtype)
    T = N_P * float(p["dt"])
    s = jnp.linspace(0.0, 1.0, N_P + 1, dtype=dtype)
    X = jnp.stack([jnp.pi * s, jnp.full_like(s, jnp.pi / T)], axis=1).at[0].set(0.0)
    return p, X, jnp.zeros((N_P, 1), dtype)


@pytest.fixture(scope="module")
def pendulum_solved():
    p, X, U = _pendulum_start()
    return p, X, U, jilqr.solve_from(PENDULUM, X, U, p, MS)


def test_options_validate_shooting():
    with pytest.raises(ValueError, match="shooting"):
        jilqr.Options(shooting="direct")


def test_lq_from_an_infeasible_start_reaches_the_dense_kkt_solution():
    p, x0, X, U = _lq()
    assert float(jnp.max(jnp.abs(gaps(LQ, X, U, p)))) > 0.5
    sol = jilqr.solve_from(LQ, X, U, p, MS)
    X_ref, U_ref, cost_ref = lq_kkt_solution({k: np.asarray(v) for k, v in p.items()}, np.asarray(x0), N_LQ)
    assert sol.status_name == "converged"
    assert float(sol.gap) == 0.0
    np.testing.assert_allclose(sol.U, U_ref, atol=1e-8)
    np.testing.assert_allclose(sol.X, X_ref, atol=1e-8)
    np.testing.assert_allclose(float(sol.cost), cost_ref, rtol=1e-10)
    # a full step of an LQ problem lands on the optimum: the first step already is alpha = 1
    assert float(sol.history.alpha[0]) == 1.0


def test_gap_closing_is_one_minus_alpha_and_the_expected_reduction_is_exact_on_lq():
    p, x0, X, U = _lq(seed=1)
    c = gaps(LQ, X, U, p)
    K = jnp.zeros((N_LQ, 2, 3))
    k = 0.1 * jnp.ones((N_LQ, 2))
    for alpha in (0.5, 0.25, 1.0):
        Xa, Ua, cost, ca = forward_pass(LQ, X, U, K, k, alpha, p, gaps=c)
        np.testing.assert_allclose(ca, (1 - alpha) * c, rtol=0, atol=1e-13)
        # the returned gaps are the iterate's own: the dynamics read off (Xa, Ua) directly
        np.testing.assert_allclose(gaps(LQ, Xa, Ua, p), (1 - alpha) * c, atol=1e-13)
        np.testing.assert_array_equal(Ua, U + alpha * k)
    # with only alpha = 1/2, every step halves the gaps and never closes them: the iterate
    # stays infeasible, and on an LQ problem the model's expected reduction is the actual one
    half = MS.replace(alphas=(0.5,), max_iterations=4)
    sol = jilqr.solve_from(LQ, X, U, p, half)
    assert sol.status_name == "max_iterations"
    np.testing.assert_allclose(float(sol.gap), 0.5**4 * float(jnp.max(jnp.abs(c))), rtol=1e-9)
    np.testing.assert_allclose(sol.history.expected_reduction, sol.history.actual_reduction, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(jnp.max(jnp.abs(gaps(LQ, sol.X, sol.U, p))), sol.gap, rtol=1e-9)


def test_nonlinear_solution_is_a_rollout_and_stationary_for_single_shooting(pendulum_solved):
    p, X, U, sol = pendulum_solved
    assert sol.status_name == "converged"
    assert float(sol.gap) == 0.0
    # X is the rollout of U: a Python loop over the dynamics
    np.testing.assert_allclose(sol.X, python_rollout(pendulum_dynamics, X[0], sol.U, p), rtol=0, atol=1e-9)
    # U is stationary for the single-shooting cost (its own scan, differentiated by jax.grad)
    J = lambda U: single_shooting_cost(PENDULUM, X[0], U, p)  # noqa: E731
    g0 = float(jnp.linalg.norm(jax.grad(J)(U)))
    assert float(jnp.linalg.norm(jax.grad(J)(sol.U))) <= 1e-3 * g0
    np.testing.assert_allclose(float(sol.cost), float(J(sol.U)), rtol=1e-12)
    # it swung up (the optimum trades the final error against 1.5 s of effort)
    assert float(jnp.cos(sol.X[-1, 0])) < -0.9


def test_a_rollout_start_is_single_shooting_bit_for_bit():
    p, X, U = _pendulum_start()
    X_roll = python_rollout(pendulum_dynamics, X[0], U, p)
    ms = jilqr.solve_from(PENDULUM, X_roll, U, p, MS)
    ss = jilqr.solve_from(PENDULUM, X_roll, U, p, SS)
    for a, b in zip(jax.tree.leaves(ms), jax.tree.leaves(ss)):
        np.testing.assert_array_equal(a, b)
    # solve() starts from a rollout: the same either way
    sm = jilqr.solve(PENDULUM, X[0], U, p, MS)
    np.testing.assert_array_equal(sm.U, ss.U)


def test_vmap_over_starts_equals_single_solves():
    p, X, U = _pendulum_start()
    Xs = jnp.stack([X, X.at[1:, 1].multiply(0.5), X.at[1:, 0].multiply(0.8)])
    batched = jax.jit(jax.vmap(lambda X: jilqr.solve_from(PENDULUM, X, U, p, MS)))(Xs)
    for b in range(3):
        single = jilqr.solve_from(PENDULUM, Xs[b], U, p, MS)
        np.testing.assert_array_equal(batched.U[b], single.U)
        assert int(batched.iterations[b]) == int(single.iterations)
        assert float(batched.gap[b]) == 0.0


def test_bounds_from_an_infeasible_start():
    p, X, U = _pendulum_start()
    bounds = (-2.0, 2.0)
    sol = jilqr.solve_from(PENDULUM, X, U, p, MS, bounds=bounds)
    assert sol.status_name == "converged"
    assert float(sol.gap) == 0.0
    assert float(jnp.max(jnp.abs(sol.U))) <= 2.0 + 1e-12
    assert float(jnp.max(jnp.abs(sol.U))) > 1.9  # the limit is active somewhere
    np.testing.assert_allclose(sol.X, python_rollout(pendulum_dynamics, X[0], sol.U, p), atol=1e-9)


def test_gains_are_unconstrained_while_gaps_remain():
    """With gaps the backward pass takes the unconstrained gains and only the forward pass
    clamps (as Crocoddyl's BoxFDDP): the first bounded iterate is the clamped rollout, in
    NumPy, of the gains of the unbounded first iteration, at the step size it accepted
    (gaps closed by 1 - alpha)."""
    p, X, U = _pendulum_start()
    bounds = (-1.0, 1.0)
    one = MS.replace(max_iterations=1)
    free = jilqr.solve_from(PENDULUM, X, U, p, one)
    bounded = jilqr.solve_from(PENDULUM, X, U, p, one, bounds=bounds)
    alpha = float(bounded.history.alpha[0])
    assert 0 < alpha <= 1
    K, k, Xn, Un = (np.asarray(a) for a in (free.K, free.k, X, U))
    f = lambda x, u: np.asarray(pendulum_dynamics(jnp.asarray(x), jnp.asarray(u), p))  # noqa: E731
    x = Xn[0]
    expected = []
    for i in range(Un.shape[0]):
        u = np.clip(Un[i] + alpha * k[i] + K[i] @ (x - Xn[i]), *bounds)
        expected.append(u)
        x = f(x, u) - (1 - alpha) * (f(Xn[i], Un[i]) - Xn[i + 1])
    expected = np.array(expected)
    assert np.sum(np.abs(expected) == 1.0) > 0  # the clamp is active somewhere
    np.testing.assert_allclose(np.asarray(bounded.U), expected, atol=1e-12)


@pytest.mark.parametrize("line_search", ["staged", "sequential"])
def test_line_searches_agree_with_gaps_and_bounds(line_search):
    """The three line searches accept the same alpha at every iteration, gaps and clamps
    included (steps shortened on the way), and return the same solve."""
    p, X, U = _pendulum_start()
    ref = jilqr.solve_from(PENDULUM, X, U, p, MS, bounds=(-2.0, 2.0))
    sol = jilqr.solve_from(PENDULUM, X, U, p, MS.replace(line_search=line_search), bounds=(-2.0, 2.0))
    n = int(ref.iterations)
    assert np.nanmin(np.asarray(ref.history.alpha[:n])) < 1
    assert int(sol.iterations) == n and sol.status_name == ref.status_name == "converged"
    np.testing.assert_array_equal(np.asarray(sol.history.accepted), np.asarray(ref.history.accepted))
    np.testing.assert_allclose(sol.history.alpha[:n], ref.history.alpha[:n], rtol=1e-14)
    np.testing.assert_allclose(sol.U, ref.U, rtol=1e-10, atol=1e-12)


def test_parallel_backward_pass_and_exact_hessian_with_gaps(pendulum_solved):
    p, X, U, ref = pendulum_solved
    for opts in (MS.replace(backward_pass="parallel"), MS.replace(hessian="exact")):
        sol = jilqr.solve_from(PENDULUM, X, U, p, opts)
        assert sol.status_name == "converged", opts
        assert float(sol.gap) == 0.0
        np.testing.assert_allclose(sol.X, python_rollout(pendulum_dynamics, X[0], sol.U, p), atol=1e-9)
        # the same local minimum as the Gauss-Newton, sequential solve
        np.testing.assert_allclose(float(sol.cost), float(ref.cost), rtol=1e-6)


def test_gradient_at_a_gap_free_solution_equals_single_shooting():
    """ImplicitAdjoint differentiates the optimality conditions at the returned solution:
    gap-free, they are those of single shooting, so both give the same derivative."""
    p, x0, X, U = _lq(seed=2)

    def cost(q, opts, X):
        return jilqr.solve_from(LQ, X, U, {**p, "q": q}, opts).cost

    X_roll = python_rollout(lq_dynamics, x0, U, p)
    g_ms = jax.grad(cost)(p["q"], MS, X)
    g_ss = jax.grad(cost)(p["q"], SS, X_roll)
    np.testing.assert_allclose(g_ms, g_ss, rtol=1e-8, atol=1e-10)
    # and against central differences of the dense KKT optimum
    eps = 1e-6
    pn = {k: np.asarray(v) for k, v in p.items()}
    fd = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        hi = lq_kkt_solution({**pn, "q": pn["q"] + e}, np.asarray(x0), N_LQ)[2]
        lo = lq_kkt_solution({**pn, "q": pn["q"] - e}, np.asarray(x0), N_LQ)[2]
        fd.append((hi - lo) / (2 * eps))
    np.testing.assert_allclose(g_ms, fd, rtol=1e-6, atol=1e-8)


def test_float32():
    p, X, U = _pendulum_start(jnp.float32)
    opts = MS.replace(tol=1e-5)
    sol = jilqr.solve_from(PENDULUM, X, U, p, opts)
    assert sol.X.dtype == jnp.float32
    assert sol.status_name == "converged"
    assert float(sol.gap) == 0.0
    ref = jilqr.solve_from(PENDULUM, *_pendulum_start()[1:], pendulum_params(), MS)
    # measured on this host: cost 2.5e-7 relative, inputs 0.010 (of up to 10.3) from float64
    np.testing.assert_allclose(float(sol.cost), float(ref.cost), rtol=1e-5)
    np.testing.assert_allclose(sol.U, ref.U, atol=0.05)


def test_mpc_warm_starts_from_the_shifted_plan_itself():
    """With multiple shooting the shift warm start (the plan shifted, its first state the
    measured one, no re-rollout) is solved as it is: under input noise single shooting
    rejects its steps and mu explodes (docs/reproduction.md), multiple shooting does not."""
    p = pendulum_params()
    runs = {}
    for shooting in ("multiple", "single"):
        opts = jilqr.mpc.MPCOptions(goal_error=pendulum_goal, goal_tol=0.05, max_steps=120, warm_start="shift",
                                    solver=jilqr.Options.paper(line_search="staged", shooting=shooting))
        runs[shooting] = jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((N_P, 1)), p, key=jax.random.PRNGKey(0),
                                       noise_std=0.3, options=opts)
    ms, ss = runs["multiple"], runs["single"]
    k = int(ms.steps)
    assert bool(ms.reached)
    assert np.all(np.asarray(ms.log.status[:k]) == jilqr.Status.CONVERGED)
    np.testing.assert_array_equal(ms.log.gap[:k], 0.0)  # every plan it applied was a rollout
    assert np.all(np.isnan(np.asarray(ms.log.gap[k:])))
    # measured: single shooting hit the regularization limit on 15 of 46 steps (mu 2e12)
    assert np.sum(np.asarray(ss.log.status[: int(ss.steps)]) == jilqr.Status.REGULARIZATION_LIMIT) >= 5
    assert float(np.nanmax(ms.log.mu[:k])) < float(np.nanmax(ss.log.mu[: int(ss.steps)]))


def test_constraints_from_an_infeasible_start():
    """The augmented Lagrangian around multiple-shooting inner solves: an obstacle on the
    straight line to the goal, and an exact final position."""
    p = unicycle_params()
    centre, radius = jnp.array([0.5, 0.25]), 0.15

    def obstacle(x, u, p):
        return jnp.atleast_1d(radius**2 - jnp.sum((x[:2] - centre) ** 2))

    def final(x, p):
        return x[:2] - p["goal"][:2]

    prob = jilqr.Problem(UNICYCLE.dynamics, UNICYCLE.running_cost, UNICYCLE.final_cost, inequality=obstacle,
                         final_equality=final)
    N = 20
    s = jnp.linspace(0.0, 1.0, N + 1)[:, None]
    X = s * jnp.asarray(p["goal"])[None, :]  # through the obstacle's centre
    sol = jilqr.solve_from(prob, X, jnp.zeros((N, 2)), p, MS.replace(tol=1e-8))
    assert sol.status_name == "converged"
    assert float(sol.gap) == 0.0
    assert float(sol.constraints.violation) <= 1e-6
    np.testing.assert_allclose(sol.X, python_rollout(unicycle_dynamics, X[0], sol.U, p), atol=1e-9)
    d = jnp.sqrt(jnp.sum((sol.X[:, :2] - centre) ** 2, axis=1))
    assert float(jnp.min(d)) >= radius - 1e-5  # checked on the states themselves


def test_quaternion_states_from_an_interpolated_attitude():
    """Gaps in the tangent space: a rigid body turned from rest along the geodesic to the
    goal attitude (tests/helpers.py's attitude problem), its rates from the slope."""
    N = ATTITUDE_N
    axis_angle = np.asarray(quaternion_log(jnp.asarray(ATTITUDE_GOAL)))
    s = np.linspace(0.0, 1.0, N + 1)
    q = np.stack([np.asarray(quaternion_exp(jnp.asarray(t * axis_angle))) for t in s])
    w = np.broadcast_to(axis_angle / (N * RIGID_BODY_DT), (N + 1, 3))
    X = jnp.asarray(np.concatenate([q, w], axis=1)).at[0].set(jnp.asarray(ATTITUDE_X0))
    U = jnp.zeros((N, 3))
    body = ATTITUDE
    assert float(jnp.max(jnp.abs(gaps(body, X, U, ATTITUDE_W)))) > 0.1
    opts = ATTITUDE_OPTS.replace(shooting="multiple")
    sol = jilqr.solve_from(body, X, U, ATTITUDE_W, opts)
    assert sol.status_name == "converged"
    assert float(sol.gap) == 0.0
    roll = python_rollout(rigid_body, X[0], sol.U, ATTITUDE_W)
    np.testing.assert_allclose(sol.X, roll, atol=1e-9)
    np.testing.assert_allclose(jnp.linalg.norm(sol.X[:, :4], axis=1), 1.0, atol=1e-12)
    J = lambda U: single_shooting_cost(body, X[0], U, ATTITUDE_W)  # noqa: E731
    assert float(jnp.linalg.norm(jax.grad(J)(sol.U))) <= 1e-3 * float(jnp.linalg.norm(jax.grad(J)(U)))


def test_paper_acrobot_from_the_straight_line_swing():
    """The paper's acrobot (N = 1000) from the straight line theta1: 0 -> pi, theta2 = 0,
    rates from the slope, zero inputs, at tol 1e-7: converges, X is the rollout of U, and U
    is stationary for the single-shooting cost."""
    from jilqr.systems import acrobot

    N = acrobot.HORIZON
    P = acrobot.default_params(jnp.float64)
    s = jnp.linspace(0.0, 1.0, N + 1)
    X = jnp.stack([jnp.pi * s, 0 * s, jnp.full_like(s, jnp.pi / (N * acrobot.DT)), 0 * s], axis=1)
    X = X.at[0].set(acrobot.x0(jnp.float64))
    U = jnp.zeros((N, 1))
    sol = jilqr.solve_from(acrobot.problem(), X, U, P, jilqr.Options.paper(shooting="multiple", tol=1e-7))
    assert sol.status_name == "converged"
    assert float(sol.gap) == 0.0
    np.testing.assert_allclose(sol.X, python_rollout(acrobot.dynamics, X[0], sol.U, P), rtol=0, atol=1e-9)
    J = jax.jit(lambda U: single_shooting_cost(acrobot.problem(), X[0], U, P))
    g = jax.jit(jax.grad(J))
    assert float(jnp.linalg.norm(g(sol.U))) <= 1e-3 * float(jnp.linalg.norm(g(U)))  # measured 5.6e-6
    assert float(sol.cost) < float(J(U))
