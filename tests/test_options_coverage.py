"""Options that change decisions: the acceptance test's `z_min` and `accept_tol`
(jilqr/_options.py), and the MPC warm start's `feedback_gains`, `overwrite_first_input`
and the input noise of one step.

The acceptance tests use a one-step scalar problem whose iLQR step is Newton's step on
w * sqrt(1 + u^2): its expected and actual reductions are known in closed form, so each
decision is predicted independently of the solver. They run the solver eagerly
(`jax.disable_jit`): `Options` is a static argument, so jitted, every case would compile the
whole solver anew (3-5 s each); eagerly the primitives compile once for all cases and each
case takes a fraction of a second. The code path is the same Python code.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import PENDULUM, pendulum_params, python_rollout, riccati_gains

import jilqr

TASSA = jilqr.Options().alphas


def _dyn(x, u, p):
    return x + u


def _running(x, u, p):
    return p["w"] * jnp.sqrt(1.0 + u[0] ** 2)


def _final(x, p):
    return 0.0 * jnp.sum(x)


NEWTON = jilqr.Problem(_dyn, _running, _final)


def reference_line_search(u0, w, alphas, z_min, accept_tol):
    """The documented rule, in closed form: the step of size alpha is
    u0 + alpha k with k = -f'/f'' (the Newton step of f(u) = sqrt(1 + u^2), since the final
    cost is zero and V_xx = 0); expected reduction -(alpha k Q_u + alpha^2 k^2 Q_uu / 2) with
    Q_u = w f', Q_uu = w f''; accepted when actual/expected > z_min (eq. 9) or, with
    accept_tol, when |actual| < accept_tol. The largest acceptable alpha wins.
    Returns (accepted, alpha, u_new, actual, expected, z) of the chosen step (of alpha = 1
    when none is accepted)."""
    f = lambda u: np.sqrt(1.0 + u * u)  # noqa: E731
    fp, fpp = u0 / f(u0), 1.0 / f(u0) ** 3
    k = -fp / fpp
    for a in alphas:
        actual = w * (f(u0) - f(u0 + a * k))
        expected = -(a * k * w * fp + 0.5 * a * a * k * k * w * fpp)
        z = actual / expected
        if z > z_min or (accept_tol is not None and abs(actual) < accept_tol):
            return True, a, u0 + a * k, actual, expected, z
    a = alphas[0]
    return False, a, u0, w * (f(u0) - f(u0 + a * k)), -(a * k * w * fp + 0.5 * a * a * k * k * w * fpp), None


# (u0, w, alphas, z_min, accept_tol, accepted with alpha = 1 alone?). At u0 = 0.8 the full
# Newton step lowers the cost with z = 0.38; at u0 = 1.2 it overshoots to -1.73 and raises
# the cost by 0.434 w (z = -0.39), 4.3e-4 for w = 1e-3.
CASES = {
    "z_min 0.3 accepts z=0.38": (0.8, 1.0, (1.0,), 0.3, None, True),
    "z_min 0.5 rejects z=0.38": (0.8, 1.0, (1.0,), 0.5, None, False),
    "z_min 0.5, Tassa alphas: a smaller step": (0.8, 1.0, TASSA, 0.5, None, None),
    "cost increase rejected": (1.2, 1e-3, (1.0,), 0.0, None, False),
    "accept_tol 1e-3 accepts an increase of 4.3e-4": (1.2, 1e-3, (1.0,), 0.0, 1e-3, True),
    "accept_tol 4e-4 rejects an increase of 4.3e-4": (1.2, 1e-3, (1.0,), 0.0, 4e-4, False),
    "negative z_min -0.5 accepts z=-0.39": (1.2, 1e-3, (1.0,), -0.5, None, True),
    "negative z_min -0.3 rejects z=-0.39": (1.2, 1e-3, (1.0,), -0.3, None, False),
    "accept_tol 1e-3, Tassa alphas: the full step": (1.2, 1e-3, TASSA, 0.0, 1e-3, True),
    "Tassa alphas without accept_tol: a smaller step": (1.2, 1e-3, TASSA, 0.0, None, None),
}


# The staged and sequential line searches differ from the parallel one only with several alphas.
CASE_IDS = [(c, "parallel") for c in CASES] + [(c, ls) for ls in ("staged", "sequential") for c in CASES
                                                if len(CASES[c][2]) > 1]


@pytest.mark.parametrize("case, line_search", CASE_IDS, ids=[f"{c} ({ls})" for c, ls in CASE_IDS])
def test_acceptance_decisions_of_z_min_and_accept_tol(case, line_search):
    u0, w, alphas, z_min, accept_tol, full_step_accepted = CASES[case]
    ok, alpha, u_new, actual, expected, z = reference_line_search(u0, w, alphas, z_min, accept_tol)
    if full_step_accepted is not None:  # the documented expectation, beside the formula
        assert ok == full_step_accepted and (not ok or alpha == 1.0)
    else:
        assert ok and alpha < 1.0
    opts = jilqr.Options(max_iterations=1, alphas=alphas, z_min=z_min, accept_tol=accept_tol,
                         line_search=line_search)
    with jax.disable_jit():
        sol = jilqr.solve(NEWTON, jnp.zeros(1), jnp.array([[u0]]), {"w": jnp.asarray(w)}, opts)
    h = sol.history
    assert bool(h.accepted[0]) == ok
    np.testing.assert_allclose(float(sol.U[0, 0]), u_new, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(float(sol.cost), w * np.sqrt(1 + u_new**2), rtol=1e-13)
    if ok:
        np.testing.assert_allclose(float(h.alpha[0]), alpha, rtol=1e-14)
        np.testing.assert_allclose(float(h.actual_reduction[0]), actual, rtol=1e-9, atol=1e-16)
        np.testing.assert_allclose(float(h.expected_reduction[0]), expected, rtol=1e-12)
    else:
        assert np.isnan(float(h.alpha[0]))
        np.testing.assert_allclose(float(h.expected_reduction[0]), expected, rtol=1e-12)  # at alpha = 1
        assert float(h.mu[0]) == 0.0 and float(sol.mu) > 0.0  # a rejection raises mu (eq. 11)


def test_accept_tol_lets_the_solve_go_on_where_the_strict_rule_stalls():
    """The paper's motivation (section 3.2): near an optimum the cost change is round-off
    small and may be positive; with accept_tol such steps pass and mu stays 0."""
    p = {"w": jnp.asarray(1e-3)}
    with jax.disable_jit():
        strict = jilqr.solve(NEWTON, jnp.zeros(1), jnp.array([[1.2]]), p,
                             jilqr.Options(max_iterations=3, alphas=(1.0,)))
        relaxed = jilqr.solve(NEWTON, jnp.zeros(1), jnp.array([[1.2]]), p,
                              jilqr.Options(max_iterations=3, alphas=(1.0,), accept_tol=1e-3))
    assert not np.any(np.asarray(strict.history.accepted[:3]))
    assert float(strict.U[0, 0]) == 1.2 and float(strict.mu) > 0
    assert bool(relaxed.history.accepted[0]) and float(relaxed.history.mu[0]) == 0.0


# ----------------------------------------------------------------------------- MPC warm start

N_PLAN = 15
NOISE = 0.3
step = jax.jit(jilqr.mpc.step, static_argnames=("problem", "options", "plant"))


@pytest.fixture(scope="module")
def warm_case():
    p = pendulum_params()
    state = jilqr.mpc.init_state(PENDULUM, jnp.array([0.3, 0.0]), jnp.zeros((N_PLAN, 1)), p)
    return p, state, jax.random.PRNGKey(7)


def _one_step(warm_case, **options):
    p, state, key = warm_case
    new, info, sol = step(PENDULUM, state, p, key, NOISE, jilqr.mpc.MPCOptions(**options))
    # the shifted plan of the pseudo-code, by hand
    X_shift = np.concatenate([sol.X[1:], PENDULUM.dynamics(sol.X[-1], sol.U[-1], p)[None]])
    U_shift = np.concatenate([sol.U[1:], sol.U[-1:]])
    K_shift = np.concatenate([sol.K[1:], sol.K[-1:]])
    return p, state, key, new, info, sol, X_shift, U_shift, K_shift


def _feedback_rollout(p, x_start, X_shift, U_shift, K):
    """u_i = u_bar_i + K_i (x_i - x_bar_i) from the measured state, by hand."""
    x, X, U = np.asarray(x_start), [np.asarray(x_start)], []
    for i in range(U_shift.shape[0]):
        u = U_shift[i] + K[i] @ (x - X_shift[i])
        x = np.asarray(PENDULUM.dynamics(jnp.asarray(x), jnp.asarray(u), p))
        X.append(x)
        U.append(u)
    return np.stack(X), np.stack(U)


def test_step_applies_noisy_first_input_to_the_plant(warm_case):
    p, state, key, new, info, sol, X_shift, *_ = _one_step(warm_case)
    noise = NOISE * jax.random.normal(key, (1,), jnp.float64)
    np.testing.assert_allclose(info.u, sol.U[0] + noise, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(info.x, PENDULUM.dynamics(state.x, info.u, p), rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(new.x, info.x)
    # the measured state is off the plan: the warm starts below have something to correct
    assert float(np.max(np.abs(np.asarray(info.x) - X_shift[0]))) > 1e-3


def test_feedback_warm_start_with_shifted_gains(warm_case):
    p, _, _, new, info, _, X_shift, U_shift, K_shift = _one_step(warm_case, feedback_gains="shifted")
    X_ref, U_ref = _feedback_rollout(p, info.x, X_shift, U_shift, K_shift)
    assert float(np.max(np.abs(K_shift))) > 0.1
    np.testing.assert_allclose(new.K, K_shift, rtol=1e-14)
    np.testing.assert_allclose(new.X, X_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(new.U, U_ref, rtol=1e-12, atol=1e-13)


def test_feedback_warm_start_with_fresh_gains(warm_case):
    """"fresh": the gains of a backward pass (mu = 0) on the shifted plan, against a numpy
    Riccati recursion on the problem's own derivatives."""
    p, _, _, new, info, _, X_shift, U_shift, K_shift = _one_step(warm_case, feedback_gains="fresh")
    K_ref = riccati_gains(PENDULUM, X_shift, U_shift, p)
    assert float(np.max(np.abs(K_ref - K_shift))) > 1e-3  # fresh gains are not the shifted ones
    np.testing.assert_allclose(new.K, K_ref, rtol=1e-9, atol=1e-10)
    X_ref, U_ref = _feedback_rollout(p, info.x, X_shift, U_shift, K_ref)
    np.testing.assert_allclose(new.X, X_ref, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(new.U, U_ref, rtol=1e-9, atol=1e-10)


def test_open_loop_warm_start_with_overwrite_first_input(warm_case):
    """"none" re-simulates the shifted inputs open loop (K = 0); with overwrite_first_input
    the first of them is the input just planned, inputOptimized(1), as in the pseudo-code."""
    p, _, _, new, info, sol, X_shift, U_shift, _ = _one_step(warm_case, feedback_gains="none",
                                                             overwrite_first_input=True)
    U_over = U_shift.copy()
    U_over[0] = np.asarray(sol.U[0])
    assert float(np.max(np.abs(U_over[0] - U_shift[0]))) > 1e-3  # the overwrite changes something
    np.testing.assert_array_equal(new.K, 0.0)
    np.testing.assert_allclose(new.U, U_over, rtol=1e-15)
    X_ref = python_rollout(PENDULUM.dynamics, info.x, jnp.asarray(U_over), p)
    np.testing.assert_allclose(new.X, X_ref, rtol=1e-12, atol=1e-13)


def test_literal_shift_warm_start_with_overwrite_first_input(warm_case):
    """"shift": the shifted plan with its first state replaced by the measured one, not
    re-simulated; overwrite_first_input replaces the first input only."""
    p, _, _, new, info, sol, X_shift, U_shift, K_shift = _one_step(warm_case, warm_start="shift",
                                                                   overwrite_first_input=True)
    np.testing.assert_allclose(new.X, np.concatenate([np.asarray(info.x)[None], X_shift[1:]]), rtol=1e-15)
    np.testing.assert_allclose(new.U[0], sol.U[0], rtol=1e-15)
    np.testing.assert_allclose(new.U[1:], U_shift[1:], rtol=1e-15)
    np.testing.assert_allclose(new.K, K_shift, rtol=1e-15)
