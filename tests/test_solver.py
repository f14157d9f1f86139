"""The core solver: LQ optimality, monotone cost, options, transformations, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    LQ,
    PENDULUM,
    UNICYCLE,
    lq_kkt_solution,
    pendulum_params,
    random_lq,
    single_shooting_cost,
    unicycle_params,
)
from helpers import backward_pass as jit_backward_pass
from helpers import derivatives as jit_derivatives
from hypothesis import given, settings
from hypothesis import strategies as st

import jilqr
import jilqr._riccati
from jilqr._solve import _solve

ONE_STEP = jilqr.Options(max_iterations=1)


# Shapes from a small fixed set, so that hypothesis draws data, not compilations: the
# degenerate N = 1 with scalar state and input, and a general one.
LQ_SHAPES = ((1, 1, 1), (3, 2, 5))  # (n, m, N)


@settings(max_examples=12)
@given(shape=st.sampled_from(LQ_SHAPES), seed=st.integers(0, 2**31 - 1), log_cond_R=st.sampled_from([0.0, 3.0, 6.0]))
def test_lq_one_iteration_reaches_kkt_optimum(shape, seed, log_cond_R):
    """One iteration from any start reaches the dense KKT optimum, also with an ill-conditioned
    R (one eigenvalue raised by 10**log_cond_R: adding a PSD term keeps the cost convex)."""
    n, m, N = shape
    rng = np.random.default_rng(seed)
    p = random_lq(rng, n, m)
    v = rng.normal(size=m)
    v /= np.linalg.norm(v)
    p["R"] = p["R"] + (10.0**log_cond_R - 1.0) * np.linalg.norm(p["R"], 2) * np.outer(v, v)
    x0 = rng.normal(size=n)
    U0 = 3.0 * rng.normal(size=(N, m))
    X_star, U_star, cost_star = lq_kkt_solution(p, x0, N)
    sol = jilqr.solve(LQ, x0, U0, jax.tree.map(jnp.asarray, p), ONE_STEP)
    assert bool(sol.history.accepted[0])
    assert float(sol.history.alpha[0]) == 1.0
    np.testing.assert_allclose(sol.U, U_star, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(sol.X, X_star, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(float(sol.cost), cost_star, rtol=1e-8, atol=1e-8)
    # The quadratic model is exact: actual reduction == expected reduction.
    np.testing.assert_allclose(
        float(sol.history.actual_reduction[0]), float(sol.history.expected_reduction[0]), rtol=1e-6, atol=1e-9
    )


def test_lq_converges_after_exact_step():
    rng = np.random.default_rng(0)
    p = jax.tree.map(jnp.asarray, random_lq(rng, 3, 2))
    sol = jilqr.solve(LQ, jnp.ones(3), jnp.zeros((5, 2)), p)
    assert sol.status_name == "converged"
    assert int(sol.iterations) <= 3


def test_general_and_scalar_input_paths_agree():
    """The m == 1 closed form is selected automatically; it must match the Cholesky path."""
    rng = np.random.default_rng(1)
    p = jax.tree.map(jnp.asarray, random_lq(rng, 4, 1))
    X = jnp.asarray(rng.normal(size=(7, 4)))
    U = jnp.asarray(rng.normal(size=(6, 1)))
    d = jit_derivatives(LQ, X, U, p)
    for mu in (0.0, 0.3):
        a = jit_backward_pass(d, mu)
        b = jit_backward_pass(d, mu, general=True)
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


def test_regularization_is_state_space():
    """Eq. 6: with f_u = B, mu adds mu * B^T B to Q_uu (not mu * I)."""
    rng = np.random.default_rng(2)
    p = jax.tree.map(jnp.asarray, random_lq(rng, 3, 2))
    X = jnp.asarray(rng.normal(size=(2, 3)))
    U = jnp.asarray(rng.normal(size=(1, 2)))
    d = jit_derivatives(LQ, X, U, p)
    mu = 0.7
    bp = jit_backward_pass(d, mu)
    B = np.asarray(p["B"])
    Vxx = np.asarray(p["Qf"])
    Vx = np.asarray(p["Qf"]) @ np.asarray(X[1]) + np.asarray(p["qf"])
    l_u = np.asarray(d.l_u[0])
    Quu_reg = np.asarray(p["R"]) + B.T @ (Vxx + mu * np.eye(3)) @ B
    k = -np.linalg.solve(Quu_reg, l_u + B.T @ Vx)
    np.testing.assert_allclose(bp.k[0], k, rtol=1e-10)


@pytest.fixture(scope="module")
def pendulum():
    return PENDULUM, pendulum_params()


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(0.0, 3.0))
def test_cost_is_monotone_without_relaxed_acceptance(pendulum, seed, scale):
    problem, p = pendulum
    U0 = scale * jax.random.normal(jax.random.PRNGKey(seed), (40, 1))
    sol = jilqr.solve(problem, jnp.zeros(2), U0, p, jilqr.Options(max_iterations=60))
    it = int(sol.iterations)
    costs = np.asarray(sol.history.cost[:it])
    _, cost0 = jilqr.rollout(problem, jnp.zeros(2), U0, p)
    assert np.all(np.diff(np.concatenate([[float(cost0)], costs])) <= 1e-12)
    acc = np.asarray(sol.history.accepted[:it])
    assert np.all(np.asarray(sol.history.actual_reduction[:it])[acc] >= 0)


def test_solve_under_vmap_equals_per_element(pendulum):
    problem, p = pendulum
    x0s = jnp.stack([jnp.zeros(2), jnp.array([0.3, 0.0]), jnp.array([-0.5, 1.0])])
    U0 = jnp.zeros((40, 1))
    opts = jilqr.Options(max_iterations=80)
    batched = jax.vmap(lambda x0: jilqr.solve(problem, x0, U0, p, opts))(x0s)
    for b in range(3):
        single = jilqr.solve(problem, x0s[b], U0, p, opts)
        assert int(batched.iterations[b]) == int(single.iterations)
        np.testing.assert_allclose(batched.U[b], single.U, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(batched.cost[b], single.cost, rtol=1e-12)


def test_vmap_over_params_and_U0(pendulum):
    problem, p = pendulum
    ps = jax.tree.map(lambda v: jnp.stack([v, v]), p)
    ps["mass"] = jnp.array([1.0, 1.5])
    U0s = jnp.stack([jnp.zeros((40, 1)), 0.5 * jnp.ones((40, 1))])
    opts = jilqr.Options(max_iterations=80)
    batched = jax.vmap(lambda U0, pp: jilqr.solve(problem, jnp.zeros(2), U0, pp, opts))(U0s, ps)
    for b in range(2):
        pb = jax.tree.map(lambda v: v[b], ps)
        single = jilqr.solve(problem, jnp.zeros(2), U0s[b], pb, opts)
        np.testing.assert_allclose(batched.U[b], single.U, rtol=1e-10, atol=1e-12)


def test_jit_of_solve_and_no_recompile(pendulum):
    problem, p = pendulum
    opts = jilqr.Options(max_iterations=30)
    f = jax.jit(lambda x0: jilqr.solve(problem, x0, jnp.zeros((20, 1)), p, opts).cost)
    f(jnp.zeros(2)).block_until_ready()
    f(jnp.ones(2)).block_until_ready()
    assert f._cache_size() == 1
    jilqr.solve(problem, jnp.zeros(2), jnp.zeros((20, 1)), p, opts)
    before = _solve._cache_size()
    jilqr.solve(problem, jnp.ones(2), jnp.ones((20, 1)), p, opts)
    jilqr.solve(problem, jnp.ones(2), jnp.ones((20, 1)), p, jilqr.Options(max_iterations=30))
    assert _solve._cache_size() == before


def test_options_are_keywords_and_paper_preset():
    o = jilqr.Options.paper()
    assert (o.mu_init, o.tol, o.accept_tol, o.max_iterations) == (0.0, 1e-4, 1e-3, 200)
    assert len(o.alphas) == 11 and o.alphas[0] == 1.0 and abs(o.alphas[-1] - 1e-3) < 1e-15
    assert jilqr.Options().accept_tol is None
    assert (jilqr.Options().delta_0, jilqr.Options().mu_min, jilqr.Options().mu_max) == (1.6, 1e-6, 1e10)
    assert jilqr.Options(max_iterations=7).max_iterations == 7
    with pytest.raises(ValueError, match="sorted"):
        jilqr.Options(alphas=(0.1, 1.0))
    with pytest.raises(ValueError, match="line_search"):
        jilqr.Options(line_search="nope")


def test_max_iterations_status(pendulum):
    problem, p = pendulum
    sol = jilqr.solve(problem, jnp.zeros(2), jnp.zeros((40, 1)), p, jilqr.Options(max_iterations=2))
    assert int(sol.iterations) == 2
    assert sol.status_name == "max_iterations"
    assert not bool(sol.converged)


def test_regularization_limit_status():
    """Every trial step makes the cost NaN: each is rejected and mu climbs past mu_max."""

    def dyn(x, u, p):
        return x + u

    def run(x, u, p):
        return jnp.sum((u - 1.0) ** 2) + jnp.where(u[0] == 0.0, 0.0, jnp.nan)

    def fin(x, p):
        return jnp.sum(x**2)

    problem = jilqr.Problem(dyn, run, fin)
    sol = jilqr.solve(problem, 3.0 * jnp.ones(1), jnp.zeros((3, 1)), None)
    assert sol.status_name == "regularization_limit"
    assert float(sol.mu) > 1e10
    assert not np.any(np.asarray(sol.history.accepted))
    assert 5 < int(sol.iterations) < 40
    np.testing.assert_array_equal(sol.U, np.zeros((3, 1)))
    assert np.isfinite(float(sol.cost))


@pytest.mark.parametrize("line_search", ["staged", "sequential"])
def test_staged_and_sequential_line_searches_match_parallel(pendulum, line_search):
    problem, p = pendulum
    U0 = jnp.zeros((40, 1))
    a = jilqr.solve(problem, jnp.zeros(2), U0, p, jilqr.Options(max_iterations=80))
    b = jilqr.solve(problem, jnp.zeros(2), U0, p, jilqr.Options(max_iterations=80, line_search=line_search))
    assert int(a.iterations) == int(b.iterations)
    np.testing.assert_allclose(a.history.alpha, b.history.alpha, rtol=1e-12)
    np.testing.assert_allclose(a.U, b.U, rtol=1e-10, atol=1e-12)


def test_sequential_line_search_in_float32():
    """Float32 inputs stay float32 through the sequential search's while_loop (its index and
    flags beside the rollout), with bounds and gaps; the solve converges as the parallel
    search's does, to the same cost within float32 round-off."""
    p = pendulum_params(jnp.float32)
    X = jnp.zeros((41, 2), jnp.float32).at[:, 0].set(jnp.linspace(0.0, 3.0, 41, dtype=jnp.float32))
    U = jnp.zeros((40, 1), jnp.float32)
    opts = jilqr.Options(max_iterations=100, shooting="multiple")
    out = {ls: jilqr.solve_from(PENDULUM, X, U, p, opts.replace(line_search=ls), bounds=(-2.0, 2.0))
           for ls in ("parallel", "sequential")}
    seq, par = out["sequential"], out["parallel"]
    assert seq.U.dtype == seq.X.dtype == seq.cost.dtype == jnp.float32
    assert seq.status_name == par.status_name == "converged"
    np.testing.assert_allclose(float(seq.cost), float(par.cost), rtol=1e-5)


def test_float32_converges_at_a_tol_below_its_resolution():
    """tol = 1e-10 asks float32 for a cost decrease below its resolution (eps |J| = 1e-7 |J|):
    the solve converges at the first rejected step whose model predicts less than 10 eps |J|
    (before: round-off steps were rejected until mu_max, REGULARIZATION_LIMIT after 30
    iterations), at the float64 solve's optimum to float32 accuracy."""
    opts = jilqr.Options(tol=1e-10, max_iterations=300)
    U0 = jnp.zeros((50, 1))
    s64 = jilqr.solve(PENDULUM, jnp.zeros(2), U0, pendulum_params(), opts)
    s32 = jilqr.solve(PENDULUM, jnp.zeros(2, jnp.float32), U0.astype(jnp.float32), pendulum_params(jnp.float32),
                      opts)
    assert s64.status_name == s32.status_name == "converged", (s64.message, s32.message)
    assert s32.cost.dtype == jnp.float32
    np.testing.assert_allclose(float(s32.cost), float(s64.cost), rtol=1e-5)


# --------------------------------------------------------------------------- bad input


def test_wrong_shapes_raise_value_error(pendulum):
    problem, p = pendulum
    with pytest.raises(ValueError, match=r"x0 must have shape \(n,\), got shape \(2, 1\)"):
        jilqr.solve(problem, jnp.zeros((2, 1)), jnp.zeros((10, 1)), p)
    with pytest.raises(ValueError, match=r"U0 must have shape \(N, m\)"):
        jilqr.solve(problem, jnp.zeros(2), jnp.zeros(10), p)
    with pytest.raises(ValueError, match=r"dynamics.*shape \(3,\).*got \(2,\)"):
        jilqr.solve(problem, jnp.zeros(3), jnp.zeros((10, 1)), p)

    bad_cost = jilqr.Problem(problem.dynamics, lambda x, u, p: x * u[0], problem.final_cost)
    with pytest.raises(ValueError, match=r"running_cost.*scalar.*got \(2,\)"):
        jilqr.solve(bad_cost, jnp.zeros(2), jnp.zeros((10, 1)), p)
    bad_final = jilqr.Problem(problem.dynamics, problem.running_cost, lambda x, p: x)
    with pytest.raises(ValueError, match=r"final_cost.*scalar"):
        jilqr.solve(bad_final, jnp.zeros(2), jnp.zeros((10, 1)), p)
    with pytest.raises(TypeError):
        jilqr.solve(problem, jnp.zeros(2), jnp.zeros((10, 1)), p, options={"tol": 1})


def test_nonfinite_x0_and_params_give_status(pendulum):
    problem, p = pendulum
    U0 = 0.1 * jnp.ones((20, 1))
    sol = jilqr.solve(problem, jnp.array([jnp.nan, 0.0]), U0, p)
    assert sol.status_name == "nonfinite"
    assert not bool(sol.converged)
    assert np.all(np.isfinite(sol.X)) and np.all(np.isfinite(sol.U))
    np.testing.assert_array_equal(sol.U, U0)
    bad_p = dict(p, g=jnp.asarray(jnp.inf))
    sol = jilqr.solve(problem, jnp.zeros(2), U0, bad_p)
    assert sol.status_name == "nonfinite"
    assert np.all(np.isfinite(sol.X))
    np.testing.assert_array_equal(sol.U, U0)


def test_vmapped_batch_survives_one_bad_member(pendulum):
    problem, p = pendulum
    x0s = jnp.array([[0.0, 0.0], [jnp.nan, 0.0], [0.2, 0.0]])
    U0 = jnp.zeros((20, 1))
    opts = jilqr.Options(max_iterations=50)
    sol = jax.vmap(lambda x0: jilqr.solve(problem, x0, U0, p, opts))(x0s)
    assert [int(s) for s in sol.status] == [0, 3, 0]
    assert np.all(np.isfinite(sol.X)) and np.all(np.isfinite(sol.U))
    good = jilqr.solve(problem, x0s[2], U0, p, opts)
    np.testing.assert_allclose(sol.U[2], good.U, rtol=1e-10, atol=1e-12)


# --------------------------------------------------------------------------- m > 1, nonlinear


@pytest.fixture(scope="module")
def unicycle_solution():
    p = unicycle_params()
    x0 = jnp.zeros(3)
    U0 = jnp.zeros((UNI_N, 2))
    return p, x0, jilqr.solve(UNICYCLE, x0, U0, p, jilqr.Options(tol=1e-12, max_iterations=100))


UNI_N = 30


def test_two_input_nonlinear_solve_matches_scipy(unicycle_solution):
    """A unicycle (n = 3, m = 2) with a state-input cross term: iLQR against BFGS on the
    single-shooting cost (its own lax.scan rollout, gradient by jax.grad), both from U = 0.

    Measured: gradient of the single-shooting cost at iLQR's U 1.2e-8 (max abs), iLQR vs
    BFGS U 7e-8, cost relative 3e-15. BFGS stops at 'precision loss' with gradient 3e-9:
    both are limited by round-off in the cost (~1e-16 relative), so U agrees to the
    sqrt-of-round-off level of a minimizer (~1e-8), not better."""
    scipy_optimize = pytest.importorskip("scipy.optimize")
    p, x0, sol = unicycle_solution
    assert sol.status_name == "converged"
    J = jax.jit(lambda u: single_shooting_cost(UNICYCLE, x0, u.reshape(UNI_N, 2), p))
    G = jax.jit(jax.grad(lambda u: single_shooting_cost(UNICYCLE, x0, u.reshape(UNI_N, 2), p)))
    g = np.asarray(G(sol.U.ravel()))
    print(f"unicycle: {int(sol.iterations)} iterations, |grad| at iLQR's U {np.max(np.abs(g)):.1e}")
    assert np.max(np.abs(g)) < 1e-6
    np.testing.assert_allclose(float(J(sol.U.ravel())), float(sol.cost), rtol=1e-13)
    ref = scipy_optimize.minimize(lambda u: float(J(u)), np.zeros(2 * UNI_N), jac=lambda u: np.asarray(G(u)),
                                  method="BFGS", options=dict(gtol=1e-10, maxiter=2000))
    assert np.max(np.abs(ref.jac)) < 1e-7
    print(f"BFGS: {ref.nit} iterations, |U - U_bfgs| {np.max(np.abs(ref.x.reshape(UNI_N, 2) - sol.U)):.1e}")
    np.testing.assert_allclose(sol.U, ref.x.reshape(UNI_N, 2), rtol=0, atol=2e-6)
    np.testing.assert_allclose(float(sol.cost), ref.fun, rtol=1e-11)
    # both inputs are used, and the goal is nearly reached
    assert float(jnp.min(jnp.max(jnp.abs(sol.U), axis=0))) > 0.1
    assert float(jnp.max(jnp.abs(sol.X[-1] - p["goal"]))) < 0.1


def test_the_default_unroll_gives_the_suites_results(unroll_switch):
    """`make test` runs the m = 1 backward scan unrolled by 1 in float64 (JILQR_TEST_UNROLL=1,
    tests/conftest.py); users run the library's 8. The two programs give the same solves,
    bounded solves and implicit gradients bit for bit (the adjoint's KKT sweeps switch
    too), at a horizon that 8 does not divide. Both sides run here, whatever the
    suite's setting."""
    p = pendulum_params()
    N = 37
    U0 = 0.1 * jnp.ones((N, 1))
    x0 = jnp.array([0.1, 0.0])

    def results():
        sol = jilqr.solve(PENDULUM, x0, U0, p)
        bounded = jilqr.solve(PENDULUM, x0, U0, p, bounds=(-1.0, 1.0))
        grad = jax.grad(lambda x: jilqr.solve(PENDULUM, x, U0, p).cost)(x0)
        return sol, bounded, grad

    assert jilqr._riccati.scan_unroll(1, False) == 8  # users' factor, in effect for `default`
    default = results()
    unroll_switch()  # the suite's factor
    one = results()
    assert default[0].status_name == "converged" and int(default[0].iterations) > 3
    assert float(jnp.max(jnp.abs(default[1].U))) == 1.0  # a bound is active
    for a, b in zip(jax.tree.leaves(default), jax.tree.leaves(one)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
