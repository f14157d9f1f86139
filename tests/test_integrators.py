"""jilqr.integrators: convergence orders against the exact matrix-exponential solution of
a linear ODE, symplecticity of the semi-implicit step, step sizes read from params."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jilqr import integrators

scipy_linalg = pytest.importorskip("scipy.linalg")

# A damped two-mass chain, x = (q1, q2, v1, v2), constant input: x' = A x + B u.
K = np.array([[2.0, -1.0], [-1.0, 1.5]])
D = np.array([[0.1, 0.0], [0.0, 0.2]])
A = np.block([[np.zeros((2, 2)), np.eye(2)], [-K, -D]])
B = np.array([[0.0], [0.0], [1.0], [0.5]])
X0 = np.array([1.0, -0.5, 0.2, 0.0])
U = np.array([0.3])
T_END = 1.0


def linear(x, u, p):
    return p["A"] @ x + p["B"] @ u


PARAMS = {"A": jnp.asarray(A), "B": jnp.asarray(B)}


def exact(t):
    """x(t) for a constant input, from expm of the augmented system [[A, B u], [0, 0]]."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = B @ U
    return (scipy_linalg.expm(M * t) @ np.append(X0, 1.0))[:n]


def final_states(method, dts):
    """x(T_END) for each step size; one compilation (dt and the step count are traced)."""
    step = integrators.discretize(linear, lambda p: p["dt"], method, n_q=2)

    @jax.jit
    def run(dt, steps):
        p = {**PARAMS, "dt": dt}
        return jax.lax.fori_loop(0, steps, lambda i, x: step(x, jnp.asarray(U), p), jnp.asarray(X0))

    return [np.asarray(run(jnp.asarray(dt), int(round(T_END / dt)))) for dt in dts]


@pytest.mark.parametrize("method, order", [("euler", 1), ("semi_implicit_euler", 1), ("rk4", 4)])
def test_global_order_against_matrix_exponential(method, order):
    dts = [0.1, 0.05, 0.025, 0.0125]
    errors = [float(np.linalg.norm(x - exact(T_END))) for x in final_states(method, dts)]
    observed = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    np.testing.assert_allclose(observed, order, atol=0.15 * order)
    assert errors[-1] < (0.05 if order == 1 else 1e-8)  # and small, not just of the right order


def test_semi_implicit_euler_updates_velocity_first():
    """One step of q'' = -q from (q, v) = (1, 0), by hand: v1 = -dt, q1 = 1 - dt^2."""
    f = lambda x, u, p: jnp.stack([x[1], -x[0]])  # noqa: E731
    dt = 0.1
    x1 = integrators.semi_implicit_euler(f, dt, n_q=1)(jnp.array([1.0, 0.0]), jnp.zeros(1), None)
    np.testing.assert_allclose(x1, [1.0 - dt**2, -dt], rtol=0, atol=1e-15)
    x1 = integrators.euler(f, dt)(jnp.array([1.0, 0.0]), jnp.zeros(1), None)
    np.testing.assert_allclose(x1, [1.0, -dt], rtol=0, atol=1e-15)


def test_semi_implicit_euler_keeps_oscillator_energy_bounded():
    """Harmonic oscillator, 2000 steps of dt = 0.1: symplectic Euler's energy error stays
    O(dt); explicit Euler's grows by (1 + dt^2) per step."""
    f = lambda x, u, p: jnp.stack([x[1], -x[0]])  # noqa: E731
    dt, steps = 0.1, 2000
    energy = lambda X: 0.5 * (X[:, 0] ** 2 + X[:, 1] ** 2)  # noqa: E731

    def trajectory(step):
        def body(x, _):
            x = step(x, jnp.zeros(1), None)
            return x, x

        _, X = jax.lax.scan(body, jnp.array([1.0, 0.0]), None, length=steps)
        return np.asarray(X)

    e_symplectic = energy(trajectory(integrators.semi_implicit_euler(f, dt, 1)))
    e_euler = energy(trajectory(integrators.euler(f, dt)))
    assert np.max(np.abs(e_symplectic / 0.5 - 1.0)) < 0.06
    np.testing.assert_allclose(e_euler[-1] / 0.5, (1.0 + dt**2) ** steps, rtol=1e-9)


def test_step_size_from_params_is_traced():
    """dt read from params: same numbers as a fixed dt, and a new dt does not retrace."""
    traces = []

    def f(x, u, p):
        traces.append(1)
        return linear(x, u, p)

    step = jax.jit(integrators.rk4(f, lambda p: p["dt"]))
    x, u = jnp.asarray(X0), jnp.asarray(U)
    for dt in (0.1, 0.05):
        fixed = integrators.rk4(linear, dt)(x, u, PARAMS)
        np.testing.assert_allclose(step(x, u, {**PARAMS, "dt": jnp.asarray(dt)}), fixed, rtol=1e-15)
    assert len(traces) == 4  # one trace of the four stages, reused for the second dt


def test_derivative_in_step_size():
    """d x_next / d dt of an Euler step is f(x, u); of RK4 at dt = 0 too."""
    x, u = jnp.asarray(X0), jnp.asarray(U)
    f0 = linear(x, u, PARAMS)
    for make in (integrators.euler, integrators.rk4):
        d = jax.jacfwd(lambda h: make(linear, lambda p: h)(x, u, PARAMS))(0.0)
        np.testing.assert_allclose(d, f0, rtol=1e-12)


def test_float32_is_kept():
    params = jax.tree.map(lambda a: a.astype(jnp.float32), PARAMS)
    x, u = jnp.asarray(X0, jnp.float32), jnp.asarray(U, jnp.float32)
    for method in integrators.METHODS:
        out = integrators.discretize(linear, 0.01, method, n_q=2)(x, u, params)
        assert out.dtype == jnp.float32 and out.shape == (4,)
        ref = integrators.discretize(linear, 0.01, method, n_q=2)(jnp.asarray(X0), jnp.asarray(U), PARAMS)
        np.testing.assert_allclose(out, ref, rtol=1e-5)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="method must be one of"):
        integrators.discretize(linear, 0.1, "midpoint")
    with pytest.raises(ValueError, match="needs n_q"):
        integrators.discretize(linear, 0.1, "semi_implicit_euler")
    with pytest.raises(ValueError, match="n_q must be a positive int"):
        integrators.semi_implicit_euler(linear, 0.1, 0)
    with pytest.raises(ValueError, match="no velocity part"):
        integrators.semi_implicit_euler(linear, 0.1, 4)(jnp.asarray(X0), jnp.asarray(U), PARAMS)
