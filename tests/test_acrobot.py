"""The paper's acrobot: model checks and the cold swing-up solve."""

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


@settings(max_examples=30, deadline=None)
@given(x=states, u=st.floats(-5.0, 5.0))
def test_dynamics_jacobians_match_central_differences(x, u):
    u = jnp.array([u])
    f_x, f_u = jax.jacfwd(acrobot.dynamics, argnums=(0, 1))(x, u, P)
    h = 1e-6
    fd_x = np.stack(
        [(acrobot.dynamics(x + h * e, u, P) - acrobot.dynamics(x - h * e, u, P)) / (2 * h) for e in jnp.eye(4)],
        axis=1,
    )
    fd_u = (acrobot.dynamics(x, u + h, P) - acrobot.dynamics(x, u - h, P)) / (2 * h)
    np.testing.assert_allclose(f_x, fd_x, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(f_u[:, 0], fd_u, rtol=1e-6, atol=1e-7)


@settings(max_examples=50, deadline=None)
@given(x=states)
def test_mass_matrix_symmetric_positive_definite(x):
    M = np.asarray(acrobot.mass_matrix(x[:2], P.model))
    np.testing.assert_array_equal(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_accelerations_solve_eq_12():
    x = jnp.array([0.3, -1.2, 0.7, 2.0])
    u = jnp.array([0.8])
    qdd = acrobot.accelerations(x, u, P.model)
    a1, a2, a3, a4, a5 = acrobot._coefficients(P.model)
    s2 = jnp.sin(x[1])
    c = jnp.array([-a2 * s2 * x[3] * (2 * x[2] + x[3]), a2 * s2 * x[2] ** 2])
    e = jnp.array([a4 * jnp.sin(x[0]) + a5 * jnp.sin(x[0] + x[1]), a5 * jnp.sin(x[0] + x[1])])
    lhs = acrobot.mass_matrix(x[:2], P.model) @ qdd + c + e
    np.testing.assert_allclose(lhs, [0.0, 0.8], atol=1e-12)


def test_energy_drift_is_first_order_in_dt():
    """Explicit Euler with u = 0: the energy drift over 1 s halves when dt halves."""
    x0 = jnp.array([1.0, -0.5, 0.0, 0.0])

    def drift(dt):
        p = P._replace(model=P.model._replace(dt=jnp.asarray(dt)))
        steps = int(round(1.0 / dt))
        X, _ = jilqr.rollout(acrobot.SMOOTH_ABS, x0, jnp.zeros((steps, 1)), p)
        E = jax.vmap(lambda x: acrobot.energy(x, P.model))(X)
        return float(jnp.max(jnp.abs(E - E[0]) / jnp.abs(E[0])))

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


def test_cold_swing_up_float32():
    p32 = acrobot.default_params(jnp.float32)
    sol = jilqr.solve(acrobot.problem(), acrobot.x0(jnp.float32), jnp.zeros((acrobot.HORIZON, 1), jnp.float32), p32)
    assert sol.X.dtype == jnp.float32 and sol.cost.dtype == jnp.float32
    assert bool(sol.converged)
    assert float(acrobot.position_error(sol.X[-1])) < 0.1


def test_quadratic_cost_solve(cold_solve):
    sol = jilqr.solve(acrobot.problem("quadratic"), acrobot.x0(jnp.float64), jnp.zeros((acrobot.HORIZON, 1)), P)
    assert bool(sol.converged)
    # The quadratic final cost is flat near the goal: the open-loop optimum ends ~0.1 away.
    assert float(acrobot.position_error(sol.X[-1])) < 0.2
    # Section 3.5: quadratic costs give more aggressive inputs than smooth-abs + cosh.
    assert float(jnp.max(jnp.abs(sol.U))) > float(jnp.max(jnp.abs(cold_solve.U)))
