"""The paper's acrobot: model checks and the cold swing-up solve."""

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jilqr
from jilqr.systems import acrobot

P = acrobot.default_params(jnp.float64)

states = st.lists(st.floats(-10.0, 10.0), min_size=4, max_size=4).map(lambda v: jnp.asarray(v))


# --------------------------------------------------------------------------- eq. 12 vs a Lagrangian
# The reference model (tests/helpers.py) is built from link geometry and autodiff of
# L = T - V, not from acrobot._coefficients or acrobot.mass_matrix.


_lagrangian_terms = jax.jit(helpers.acrobot_lagrangian_terms)
_lagrangian_accelerations = jax.jit(helpers.acrobot_lagrangian_accelerations)
_lagrangian_energy = jax.jit(helpers.acrobot_lagrangian_energy)
_accelerations = jax.jit(acrobot.accelerations)
_continuous = jax.jit(acrobot.continuous_dynamics)
_energy = jax.jit(acrobot.energy)
_mass_matrix = jax.jit(acrobot.mass_matrix)
_dynamics = jax.jit(acrobot.dynamics)


@settings(max_examples=25, deadline=None)
@given(x=states, u=st.floats(-5.0, 5.0))
def test_equations_of_motion_match_lagrangian(x, u):
    """M(q), the accelerations of eq. 12 and the continuous dynamics against Euler-Lagrange
    applied to L = T - V. Differences are round-off: measured at most 4e-16 on M and
    6e-16 (relative) on the accelerations."""
    mp = P.model
    u = jnp.array([u])
    M_ref, c_ref, e_ref = _lagrangian_terms(x[:2], x[2:], mp)
    np.testing.assert_allclose(_mass_matrix(x[:2], mp), M_ref, rtol=1e-13, atol=1e-13)
    qdd_ref = _lagrangian_accelerations(x, u, mp)
    scale = 1.0 + float(jnp.max(jnp.abs(qdd_ref)))
    np.testing.assert_allclose(_accelerations(x, u, mp), qdd_ref, rtol=0, atol=1e-12 * scale)
    xdot = _continuous(x, u, mp)
    np.testing.assert_array_equal(xdot[:2], x[2:])
    np.testing.assert_allclose(xdot[2:], qdd_ref, rtol=0, atol=1e-12 * scale)
    # the residual of eq. 12 with the reference c and e: M qdd + c + e = (0, tau)
    lhs = M_ref @ _accelerations(x, u, mp) + c_ref + e_ref
    np.testing.assert_allclose(lhs, [0.0, float(u[0])], rtol=0, atol=1e-11 * scale * float(jnp.max(M_ref)))
    # the explicit Euler step of the paper
    np.testing.assert_allclose(_dynamics(x, u, P), x + mp.dt * jnp.concatenate([x[2:], qdd_ref]),
                               rtol=1e-13, atol=1e-12 * scale * float(mp.dt))
    np.testing.assert_allclose(_energy(x, mp), _lagrangian_energy(x, mp),
                               rtol=1e-13, atol=1e-12)


def test_energy_is_conserved_under_fine_rk4():
    """u = 0: RK4 with dt = 1e-3 over 2 s of the library's continuous dynamics keeps the
    reference energy T + V to 1e-10 relative (measured 1e-12 from a fast, chaotic start;
    a Coriolis or gravity term inconsistent with M would not conserve it)."""
    mp = P.model
    f = lambda x: acrobot.continuous_dynamics(x, jnp.zeros(1), mp)  # noqa: E731
    x0 = jnp.array([1.0, -0.5, 2.0, -3.0])

    @jax.jit
    def simulate(x0):
        def body(x, _):
            x = helpers.rk4_step(f, x, 1e-3)
            return x, x

        return jax.lax.scan(body, x0, None, length=2000)[1]

    X = np.asarray(simulate(x0))
    # jitted: eagerly, each operation of the energy would compile on its own
    E = np.asarray(jax.jit(jax.vmap(lambda x: helpers.acrobot_lagrangian_energy(x, mp)))(X))
    E0 = float(jax.jit(helpers.acrobot_lagrangian_energy)(x0, mp))
    drift = float(np.max(np.abs(E - E0)) / abs(E0))
    print(f"RK4 energy drift over 2 s: {drift:.2e}")
    assert drift < 1e-10
    assert float(np.max(np.abs(X[:, 2:]))) > 2.0  # it did move


# --------------------------------------------------------------------------- jilqr.parts.derivatives vs FD


def _central_jacobian(fun, z, h):
    """(k, d) central differences of a vector function (batched over the 2d points)."""
    E = h * np.eye(z.size)
    F = np.asarray(fun(jnp.asarray(np.concatenate([z + E, z - E]))))
    d = z.size
    return ((F[:d] - F[d:]) / (2 * h)).reshape(d, -1).T


def _central_hessian(fun, z, h):
    """(d, d) four-point central second differences of a scalar function's values."""
    d = z.size
    E = h * np.eye(d)
    pts = [z + s * E[i] + t * E[j] for i in range(d) for j in range(d) for s, t in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    F = np.asarray(fun(jnp.asarray(np.stack(pts)))).reshape(d, d, 4)
    return (F[..., 0] - F[..., 1] - F[..., 2] + F[..., 3]) / (4 * h * h)


def _away_from_wrap(x):
    # the acrobot's costs wrap q1 - pi and q2: stay clear of their jumps at q1 = 0, q2 = pi (mod 2 pi)
    return min(abs(np.angle(np.exp(1j * x[0]))), abs(np.angle(np.exp(1j * (x[1] - np.pi))))) > 0.05


_derivatives = jax.jit(jilqr.parts.derivatives, static_argnums=0)
# Errors relative to max(1, max |ref|), measured over the three cases: first derivatives
# (step 1e-6) at most 1.9e-10, running-cost Hessians (step 1e-4) 2.2e-9, final-cost
# Hessians 3.9e-8 (the final weight is 100: round-off ~ eps |lf| / h^2). Tolerances ~50x.
FIRST_TOL = 1e-8
SECOND_TOL = 1e-7
FINAL_SECOND_TOL = 2e-6
DERIV_CASES = {
    "acrobot smooth-abs": (acrobot.SMOOTH_ABS, P, 4, 1),
    "acrobot quadratic": (acrobot.QUADRATIC, P, 4, 1),
    "unicycle (m = 2)": (helpers.UNICYCLE, helpers.unicycle_params(), 3, 2),
}


@pytest.mark.parametrize("case", list(DERIV_CASES))
def test_derivatives_match_central_differences(case):
    """jilqr.parts.derivatives (f_z = [f_x f_u], l_z, l_zz and their blocks, lf_x, lf_xx) along a
    random trajectory, against central differences of the problem's functions' values."""
    problem, p, n, m = DERIV_CASES[case]
    rng = np.random.default_rng(3)
    N = 3
    X = rng.uniform(-2.5, 2.5, (N + 1, n))
    for i in range(N + 1):
        while not _away_from_wrap(X[i]):
            X[i] = rng.uniform(-2.5, 2.5, n)
    U = rng.uniform(-2.0, 2.0, (N, m))
    # numpy: indexing the jax arrays compiled a program per index and shape
    d = jax.tree.map(np.asarray, _derivatives(problem, jnp.asarray(X), jnp.asarray(U), p))
    assert d.f_z.shape == (N, n, n + m) and d.l_zz.shape == (N, n + m, n + m)
    f = jax.jit(jax.vmap(lambda z: problem.dynamics(z[:n], z[n:], p)))
    l = jax.jit(jax.vmap(lambda z: problem.running_cost(z[:n], z[n:], p)))
    lf = jax.jit(jax.vmap(lambda x: problem.final_cost(x, p)))
    worst = {}

    def check(name, got, ref, tol):
        """max |got - ref| <= tol * max(1, max |ref|): the round-off of a difference quotient
        scales with the size of the function, not with each entry."""
        got, ref = np.asarray(got), np.asarray(ref)
        err = float(np.max(np.abs(got - ref))) / max(1.0, float(np.max(np.abs(ref))))
        worst[name] = max(worst.get(name, 0.0), err)
        assert err <= tol, (name, err, got, ref)

    for i in range(N):
        z = np.concatenate([X[i], U[i]])
        J = _central_jacobian(f, z, 1e-6)
        check("f_z", d.f_z[i], J, FIRST_TOL)
        check("f_x, f_u", np.concatenate([d.f_x[i], d.f_u[i]], axis=1), J, FIRST_TOL)
        g = _central_jacobian(l, z, 1e-6)[0]
        check("l_z", d.l_z[i], g, FIRST_TOL)
        check("l_x, l_u", np.concatenate([d.l_x[i], d.l_u[i]]), g, FIRST_TOL)
        H = _central_hessian(l, z, 1e-4)
        check("l_zz", d.l_zz[i], H, SECOND_TOL)
        check("l_xx, l_uu, l_ux", np.concatenate([d.l_xx[i].ravel(), d.l_uu[i].ravel(), d.l_ux[i].ravel()]),
              np.concatenate([H[:n, :n].ravel(), H[n:, n:].ravel(), H[n:, :n].ravel()]), SECOND_TOL)
    check("lf_x", d.lf_x, _central_jacobian(lf, X[-1], 1e-6)[0], FIRST_TOL)
    check("lf_xx", d.lf_xx, _central_hessian(lf, X[-1], 1e-4), FINAL_SECOND_TOL)
    print(case, {k: f"{v:.1e}" for k, v in worst.items()})
    if m == 2:  # the cross term makes l_ux nonzero: the packing of x and u is exercised
        assert float(np.max(np.abs(d.l_ux))) > 1e-3


@settings(max_examples=50, deadline=None)
@given(x=states)
def test_mass_matrix_symmetric_positive_definite(x):
    M = np.asarray(acrobot.mass_matrix(x[:2], P.model))
    np.testing.assert_array_equal(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_energy_drift_is_first_order_in_dt():
    """Explicit Euler with u = 0: the energy drift over 1 s halves when dt halves."""
    x0 = jnp.array([1.0, -0.5, 0.0, 0.0])

    def drift(dt):
        p = P._replace(model=P.model._replace(dt=jnp.asarray(dt)))
        steps = int(round(1.0 / dt))
        X, _ = jilqr.rollout(acrobot.SMOOTH_ABS, x0, np.zeros((steps, 1)), p)
        E = np.asarray(jax.jit(jax.vmap(lambda x: acrobot.energy(x, P.model)))(X))
        return float(np.max(np.abs(E - E[0]) / np.abs(E[0])))

    d1, d2 = drift(0.005), drift(0.0025)
    assert d1 < 0.03  # relative drift O(dt): about 1.7% over 1 s at dt = 0.005
    assert 0.35 < d2 / d1 < 0.65


def test_wrap_range():
    a = jnp.linspace(-20, 20, 1001)
    w = jilqr.costs.wrap(a)
    assert float(w.min()) >= -np.pi and float(w.max()) < np.pi
    np.testing.assert_allclose(jnp.cos(w), jnp.cos(a), atol=1e-12)


def test_cosh_input_cost_is_tassas():
    """alpha^2 (cosh(u/alpha) - 1): zero and minimal at u = 0 (eq. 13's typo is not)."""
    u = jnp.linspace(-2, 2, 401)
    c = jax.vmap(lambda v: jilqr.costs.cosh_input(v[None], 1.0))(u)
    assert float(c[200]) == 0.0
    assert int(jnp.argmin(c)) == 200
    # away from 0, against the closed form evaluated by numpy, for two widths alpha
    for alpha in (1.0, 0.3):
        for v in (-2.0, -0.7, 0.05, 1.3):
            ref = alpha**2 * (np.cosh(v / alpha) - 1.0)
            np.testing.assert_allclose(float(jilqr.costs.cosh_input(jnp.asarray([v]), alpha)), ref, rtol=1e-13)
    # summed over the inputs of a vector u
    u2 = jnp.asarray([0.4, -1.1])
    np.testing.assert_allclose(float(jilqr.costs.cosh_input(u2, 0.5)),
                               sum(0.25 * (np.cosh(v / 0.5) - 1.0) for v in (0.4, -1.1)), rtol=1e-13)


def test_problem_selector():
    assert acrobot.problem("quadratic") is acrobot.QUADRATIC
    with pytest.raises(ValueError):
        acrobot.problem("l1")


@pytest.fixture(scope="module")
def cold_solve():
    return jilqr.solve(acrobot.problem(), acrobot.x0(jnp.float64), jnp.zeros((acrobot.HORIZON, 1)), P)


def test_cold_swing_up_reaches_goal(cold_solve):
    sol = cold_solve
    print(f"cold acrobot solve: {int(sol.iterations)} iterations (paper: 55), cost {float(sol.cost):.6f}")
    assert sol.status_name == "converged"
    assert float(acrobot.position_error(sol.X[-1])) < 0.05
    assert 45 <= int(sol.iterations) <= 65
    assert float(sol.history.mu[: int(sol.iterations)].max()) == 0.0  # as in the paper


def test_cold_swing_up_float32_matches_float64(cold_solve):
    """The float32 solve follows the float64 one: same iterations (55) and the same optimum.

    Measured: cost relative difference 4.5e-7 (about 4 eps32, eps32 = 1.19e-7: the
    float32 sum of 1000 running costs and the 1000-step rollout each carry a few eps32),
    max |X32 - X64| 4.3e-5 and max |U32 - U64| 8.9e-5 (the closed-loop forward passes keep
    the per-step round-off of eps32 * |x| ~ 1e-6 from growing more than ~100x over the
    1000 steps). The tolerances are 10-20x those: 1e-5 (~80 eps32) on the cost, 5e-4 on
    the states and 1e-3 on the inputs (|u| <= 3.5). A solve with a different stopping point
    is much further away: the float64 optimum at tol 1e-10 differs by 5.6e-2 in X.
    """
    s64 = cold_solve
    p32 = acrobot.default_params(jnp.float32)
    sol = jilqr.solve(acrobot.problem(), acrobot.x0(jnp.float32), jnp.zeros((acrobot.HORIZON, 1), jnp.float32), p32)
    assert sol.X.dtype == jnp.float32 and sol.U.dtype == jnp.float32 and sol.cost.dtype == jnp.float32
    assert bool(sol.converged)
    eps32 = float(jnp.finfo(jnp.float32).eps)
    rel_cost = abs(float(sol.cost) - float(s64.cost)) / float(s64.cost)
    dX = float(np.max(np.abs(np.asarray(sol.X, np.float64) - np.asarray(s64.X))))
    dU = float(np.max(np.abs(np.asarray(sol.U, np.float64) - np.asarray(s64.U))))
    print(f"float32 vs float64: iterations {int(sol.iterations)} / {int(s64.iterations)}, cost rel "
          f"{rel_cost:.2e} ({rel_cost / eps32:.1f} eps32), max dX {dX:.2e}, max dU {dU:.2e}")
    assert abs(int(sol.iterations) - int(s64.iterations)) <= 2
    assert rel_cost < 1e-5
    assert dX < 5e-4
    assert dU < 1e-3
    assert float(acrobot.position_error(sol.X[-1])) < 0.05


def test_quadratic_cost_solve(cold_solve):
    sol = jilqr.solve(acrobot.problem("quadratic"), acrobot.x0(jnp.float64), jnp.zeros((acrobot.HORIZON, 1)), P)
    assert bool(sol.converged)
    # The quadratic final cost is flat near the goal: the open-loop optimum ends ~0.1 away.
    assert float(acrobot.position_error(sol.X[-1])) < 0.2
    # Section 3.5: quadratic costs give more aggressive inputs than smooth-abs + cosh.
    assert float(jnp.max(jnp.abs(sol.U))) > float(jnp.max(jnp.abs(cold_solve.U)))
