"""jilqr.systems: the shared interface, each model against an independent derivation,
and a short open-loop solve per system that reaches the goal.

The references here do not reuse the modules' code: equations of motion come from a
Lagrangian written from the geometry (mass matrix = Hessian of the kinetic energy in dq,
accelerations from the Euler-Lagrange equations, generalized forces by virtual work), the
double integrator's discretization from a matrix exponential, its optimum from the
state-eliminated dense solve of tests/helpers.py, the unicycle's optimum from a scalar
Riccati recursion.
"""

import dataclasses
import functools

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jilqr
import jilqr.systems as systems
from jilqr import _problem
from jilqr.systems import acrobot, cartpole, double_integrator, pendulum, planar_quadrotor, unicycle

ALL = systems.names()
RNG = np.random.default_rng(12)


def random_states(n, count=16, scale=2.0):
    return jnp.asarray(RNG.uniform(-scale, scale, size=(count, n)))


# ----------------------------------------------------------------------------- interface


def test_registry_lists_every_system():
    assert set(ALL) == {"acrobot", "cartpole", "double_integrator", "pendulum", "planar_quadrotor", "quadrotor",
                        "unicycle"}
    rows = systems.describe()
    assert [r[0] for r in rows] == list(ALL)
    for name, n, m, description in rows:
        s = systems.get(name)
        assert (n, m) == (s.n, s.m) and isinstance(description, str) and description


def test_get_is_forgiving_about_spelling_and_names_the_known_systems():
    assert systems.get("Cart-Pole") is cartpole.SYSTEM
    assert systems.get("planar quadrotor") is planar_quadrotor.SYSTEM
    assert systems.get("double-integrator") is double_integrator.SYSTEM
    with pytest.raises(KeyError, match="known systems: acrobot, cartpole"):
        systems.get("segway")


def test_register_refuses_a_taken_name():
    with pytest.raises(ValueError, match="already registered"):
        systems.register(dataclasses.replace(pendulum.SYSTEM))
    custom = dataclasses.replace(pendulum.SYSTEM, name="my-pendulum")
    try:
        assert systems.register(custom) is custom
        assert systems.get("my_pendulum") is custom and "my-pendulum" in systems.names()
    finally:
        systems._REGISTRY.pop("mypendulum")
    with pytest.raises(TypeError):
        systems.register(pendulum.PROBLEM)


def test_system_validates_its_fields():
    s = pendulum.SYSTEM
    with pytest.raises(ValueError, match="x0 and x_goal must have 2 entries"):
        dataclasses.replace(s, x0=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="angle_indices"):
        dataclasses.replace(s, angle_indices=(2,))
    with pytest.raises(TypeError, match="not a jilqr.Problem"):
        dataclasses.replace(s, problems=(("x", object()),))
    with pytest.raises(ValueError, match="has no problem"):
        s.problem("nope")
    hash(s)  # frozen and hashable: fine as a static argument


@pytest.mark.parametrize("name", ALL)
def test_interface_shapes_and_dtypes(name):
    s = systems.get(name)
    n, m = s.n, s.m
    assert len(s.state_labels) == n and len(s.input_labels) == m
    assert len(s.x0) == n and len(s.x_goal) == n
    assert all(0 <= i < n for i in s.angle_indices)
    assert s.integrator in ("euler", "rk4", "exact", "semi_implicit_euler", "lie-euler")
    assert s.sources and s.description
    p = s.default_params(jnp.float64)
    assert float(p.model.dt) == s.dt
    np.testing.assert_array_equal(p.cost.x_des, s.x_goal)
    x0, xg = s.initial_state(jnp.float64), s.goal_state(jnp.float64)
    assert x0.shape == (n,) and xg.shape == (n,)
    U0 = s.initial_inputs(s.horizon, p)
    assert U0.shape == (s.horizon, m) and U0.dtype == jnp.float64 and bool(jnp.all(jnp.isfinite(U0)))
    # shapes and dtypes by `jax.eval_shape`: traced, not compiled (eagerly, each operation of
    # the functions compiled a program of its own)
    u0 = np.asarray(U0)[0]
    for problem_name in s.problem_names:
        problem = s.problem(problem_name)
        _problem.validate(problem, x0, U0, p)  # raises on a shape mismatch
        x1 = jax.eval_shape(problem.dynamics, x0, u0, p)
        assert x1.shape == (n,) and x1.dtype == jnp.float64
        assert jax.eval_shape(problem.running_cost, x0, u0, p).shape == ()
        assert jax.eval_shape(problem.final_cost, x0, p).shape == ()
    assert s.problem() is s.problems[0][1] and s.dynamics is s.problem().dynamics
    assert jax.eval_shape(s.continuous_dynamics, x0, u0, p).shape == (n,)
    X = random_states(n, count=3)
    assert jax.eval_shape(jax.vmap(s.dynamics, in_axes=(0, None, None)), X, u0, p).shape == (3, n)
    assert jax.jit(jax.vmap(s.goal_error, in_axes=(0, None)))(X, p).shape == (3,)
    if s.mpc is not None:
        assert s.mpc.horizon >= 1 and s.mpc.max_steps >= 1 and s.mpc.noise_std >= 0


@pytest.mark.parametrize("name", ALL)
def test_goal_error_and_costs_read_the_goal_from_params(name):
    s = systems.get(name)
    p = s.default_params(jnp.float64)
    x0 = s.initial_state(jnp.float64)
    err = s.goal_error(x0, p)
    assert jnp.shape(err) == () and float(err) > 0.1
    assert float(s.goal_error(s.goal_state(jnp.float64), p)) < 1e-12
    moved = systems.with_goal(p, x0)
    assert float(s.goal_error(x0, moved)) < 1e-12
    assert abs(float(s.problem().final_cost(x0, moved))) < 1e-12 < float(s.problem().final_cost(x0, p))
    # angles count modulo 2 pi
    for i in s.angle_indices:
        assert float(s.goal_error(x0.at[i].add(2 * jnp.pi), moved)) < 1e-9
    with pytest.raises(ValueError, match="x_des must have shape"):
        systems.with_goal(p, jnp.zeros(s.n + 1))


@pytest.mark.parametrize("name", ALL)
def test_dynamics_read_dt_from_params_and_match_the_continuous_model(name):
    """(x_next - x) / dt -> f(x, u) as dt -> 0, for the discrete dynamics as built."""
    s = systems.get(name)
    p = s.default_params(jnp.float64)
    X = random_states(s.n, count=4, scale=1.0)
    u = jnp.asarray(RNG.uniform(-1, 1, s.m))
    for x in X:
        fast = s.dynamics(x, u, p._replace(model=p.model._replace(dt=jnp.asarray(2 * s.dt))))
        assert not np.allclose(fast, s.dynamics(x, u, p))
        # the first-order error is h |f'|: the quadrotor's rates change by ~1e3 rad/s^2 under
        # these (unphysical) thrusts, so h = 1e-6 leaves 1e-3; h = 1e-8 leaves 1e-5 (and
        # round-off of 1e-8 where |x| ~ 1)
        h = 1e-8
        small = p._replace(model=p.model._replace(dt=jnp.asarray(h)))
        np.testing.assert_allclose((s.dynamics(x, u, small) - x) / h, s.continuous_dynamics(x, u, p),
                                   rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("name", ALL)
def test_draw_on_an_agg_figure(name):
    from matplotlib.artist import Artist
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    s = systems.get(name)
    p = s.default_params(jnp.float64)
    fig = Figure(figsize=(3, 3))
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    artists = s.draw(ax, s.initial_state(jnp.float64), p)
    artists += s.draw(ax, np.asarray(s.x_goal), p, alpha=0.3, color="k")
    assert artists and all(isinstance(a, Artist) for a in artists)
    assert all(a.axes is ax for a in artists)
    canvas.draw()
    for a in artists:
        a.remove()


@pytest.mark.parametrize("name", ALL)
def test_float32_parameters_give_float32_dynamics_and_costs(name):
    s = systems.get(name)
    p = s.default_params(jnp.float32)
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(p))
    x0 = s.initial_state(jnp.float32)
    U0 = s.initial_inputs(3, p)
    assert U0.dtype == jnp.float32
    X, cost = jilqr.rollout(s.problem(), x0, U0, p)
    assert X.dtype == jnp.float32 and cost.dtype == jnp.float32 and bool(jnp.isfinite(cost))
    assert s.goal_error(x0, p).dtype == jnp.float32


def test_acrobot_keeps_the_paper_model_and_position_error():
    s = acrobot.SYSTEM
    assert s.problem() is acrobot.SMOOTH_ABS and s.problem("quadratic") is acrobot.QUADRATIC
    assert s.dt == acrobot.DT == 0.005 and s.horizon == acrobot.HORIZON and s.integrator == "euler"
    p = acrobot.default_params(jnp.float64)
    for x in random_states(4, count=8, scale=6.0):
        assert float(acrobot.goal_error(x, p)) == pytest.approx(float(acrobot.position_error(x)), abs=1e-15)
        u = jnp.array([0.7])
        np.testing.assert_array_equal(s.dynamics(x, u, p), x + 0.005 * acrobot.continuous_dynamics(x, u, p.model))


# ----------------------------------------------------------------------------- models from a Lagrangian


def euler_lagrange(kinetic, potential, forces):
    """q_ddot(q, dq, u) from L = T(q, dq) - V(q) with generalized forces Q(q, dq, u):
    M(q) q_ddot + (d^2 L / d dq d q) dq - dL/dq = Q, with M = d^2 T / d dq^2."""

    def accelerations(q, dq, u):
        L = lambda q, dq: kinetic(q, dq) - potential(q)  # noqa: E731
        M = jax.hessian(kinetic, argnums=1)(q, dq)
        mixed = jax.jacfwd(jax.grad(L, argnums=1), argnums=0)(q, dq)
        return jnp.linalg.solve(M, jax.grad(L, argnums=0)(q, dq) + forces(q, dq, u) - mixed @ dq)

    return accelerations


def point_velocity(point, q, dq):
    return jax.jvp(point, (q,), (dq,))[1]


def point_force(point, q, force):
    """Generalized force of a force applied at point(q): J(q)^T F (virtual work)."""
    return jax.jacfwd(point)(q).T @ force


def _pendulum_model(p):
    m = p.model
    bob = lambda q: m.l * jnp.stack([jnp.sin(q[0]), -jnp.cos(q[0])])  # noqa: E731
    T = lambda q, dq: 0.5 * m.m * jnp.sum(point_velocity(bob, q, dq) ** 2)  # noqa: E731
    V = lambda q: m.m * m.g * bob(q)[1]  # noqa: E731
    Q = lambda q, dq, u: jnp.stack([u[0] - m.b * dq[0]])  # noqa: E731
    return T, V, Q


def _cartpole_model(p):
    m = p.model
    cart = lambda q: jnp.stack([q[0], 0.0 * q[0]])  # noqa: E731
    com = lambda q: jnp.stack([q[0] + m.l * jnp.sin(q[1]), -m.l * jnp.cos(q[1])])  # noqa: E731

    def T(q, dq):
        return (0.5 * m.m_c * jnp.sum(point_velocity(cart, q, dq) ** 2)
                + 0.5 * m.m_p * jnp.sum(point_velocity(com, q, dq) ** 2) + 0.5 * m.I * dq[1] ** 2)

    V = lambda q: m.m_p * m.g * com(q)[1]  # noqa: E731
    Q = lambda q, dq, u: point_force(cart, q, jnp.stack([u[0], 0.0 * u[0]]))  # noqa: E731
    return T, V, Q


def _acrobot_model(p):
    m = p.model
    down = lambda a: jnp.stack([jnp.sin(a), -jnp.cos(a)])  # noqa: E731
    com1 = lambda q: m.lc1 * down(q[0])  # noqa: E731
    com2 = lambda q: m.l1 * down(q[0]) + m.lc2 * down(q[0] + q[1])  # noqa: E731

    def T(q, dq):
        return (0.5 * m.m1 * jnp.sum(point_velocity(com1, q, dq) ** 2) + 0.5 * m.I1 * dq[0] ** 2
                + 0.5 * m.m2 * jnp.sum(point_velocity(com2, q, dq) ** 2) + 0.5 * m.I2 * (dq[0] + dq[1]) ** 2)

    V = lambda q: m.g * (m.m1 * com1(q)[1] + m.m2 * com2(q)[1])  # noqa: E731
    Q = lambda q, dq, u: jnp.stack([0.0 * u[0], u[0]])  # torque between the links does work on q2  # noqa: E731
    return T, V, Q


def _quadrotor_model(p):
    m = p.model
    com = lambda q: q[:2]  # noqa: E731
    rotors = [lambda q, s=s: q[:2] + s * m.L * jnp.stack([jnp.cos(q[2]), jnp.sin(q[2])]) for s in (-1.0, 1.0)]
    T = lambda q, dq: 0.5 * m.M * jnp.sum(point_velocity(com, q, dq) ** 2) + 0.5 * m.J * dq[2] ** 2  # noqa: E731
    V = lambda q: m.M * m.g * q[1]  # noqa: E731

    def Q(q, dq, u):
        normal = jnp.stack([-jnp.sin(q[2]), jnp.cos(q[2])])
        return sum(point_force(r, q, u[i] * normal) for i, r in enumerate(rotors))

    return T, V, Q


MECHANICAL = {
    "pendulum": (_pendulum_model, 1),
    "cartpole": (_cartpole_model, 2),
    "acrobot": (_acrobot_model, 2),
    "planar_quadrotor": (_quadrotor_model, 3),
}


MODULE_ENERGY = {
    "pendulum": pendulum.energy,
    "cartpole": cartpole.energy,
    "acrobot": lambda x, p: acrobot.energy(x, p.model),
    "planar_quadrotor": planar_quadrotor.energy,
}


def _with_friction(name, p):
    return p._replace(model=p.model._replace(b=jnp.asarray(0.3))) if name == "pendulum" else p


@pytest.mark.parametrize("name", sorted(MECHANICAL))
def test_continuous_dynamics_match_euler_lagrange(name):
    s = systems.get(name)
    model, n_q = MECHANICAL[name]
    p = _with_friction(name, s.default_params(jnp.float64))
    T, V, Q = model(p)
    qdd = euler_lagrange(T, V, Q)
    X = random_states(s.n, count=20, scale=3.0)
    U = jnp.asarray(RNG.uniform(-2, 2, size=(20, s.m)))
    expected = jax.jit(jax.vmap(lambda x, u: jnp.concatenate([x[n_q:], qdd(x[:n_q], x[n_q:], u)])))(X, U)
    got = jax.jit(jax.vmap(s.continuous_dynamics, in_axes=(0, 0, None)))(X, U, p)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)


def _lagrangian_energy(name, p):
    model, n_q = MECHANICAL[name]
    T, V, _ = model(p)
    return lambda x: T(x[:n_q], x[n_q:]) + V(x[:n_q])


@functools.partial(jax.jit, static_argnames=("f", "h", "steps"))
def _fine_rk4(f, x0, u, p, h, steps):
    """A test-local RK4 with a fine step (not jilqr.integrators), jitted: one program per
    model and step."""

    def body(x, _):
        k1 = f(x, u, p)
        k2 = f(x + h / 2 * k1, u, p)
        k3 = f(x + h / 2 * k2, u, p)
        k4 = f(x + h * k3, u, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, x

    return jax.lax.scan(body, x0, None, length=steps)[1]


@pytest.mark.parametrize("name", sorted(MECHANICAL))
def test_energy_is_conserved_without_input(name):
    """2 s of fine RK4 on the continuous model, no input (the quadrotor falls freely):
    the Lagrangian's T + V stays constant."""
    s = systems.get(name)
    p = s.default_params(jnp.float64)
    E = _lagrangian_energy(name, p)
    x0 = jnp.asarray(RNG.uniform(-1.5, 1.5, s.n))
    X = _fine_rk4(s.continuous_dynamics, x0, jnp.zeros(s.m), p, 1e-3, 2000)
    # jitted: eagerly, each operation of the energies would compile on its own
    energies = np.asarray(jax.jit(jax.vmap(E))(X))
    E0 = float(jax.jit(E)(x0))
    drift = np.max(np.abs(energies - E0)) / (1.0 + abs(E0))
    assert float(drift) < 1e-9
    own_energy = MODULE_ENERGY[name]  # the module's energy function agrees with the Lagrangian's
    own = np.asarray(jax.jit(jax.vmap(lambda x: own_energy(x, p)))(X[::400]))
    np.testing.assert_allclose(own, energies[::400], rtol=1e-12, atol=1e-12)


def test_pendulum_friction_dissipates_at_rate_b_dtheta_squared():
    """dE/dt = u dtheta - b dtheta^2 along the model, and E decreases without input."""
    p = _with_friction("pendulum", pendulum.default_params(jnp.float64))
    E = _lagrangian_energy("pendulum", p)
    # jitted: eagerly, each operation of the energy and the model would compile on its own
    power_of = jax.jit(lambda x, u: jax.grad(E)(x) @ pendulum.continuous_dynamics(x, u, p))
    for x in np.asarray(random_states(2, count=8, scale=3.0)):
        u = RNG.uniform(-1, 1, 1)
        assert float(power_of(x, u)) == pytest.approx(u[0] * x[1] - 0.3 * x[1] ** 2, rel=1e-12, abs=1e-12)
    X = _fine_rk4(pendulum.continuous_dynamics, np.array([1.0, 0.0]), np.zeros(1), p, 1e-2, 500)
    energies = np.asarray(jax.jit(jax.vmap(E))(X))
    assert np.all(np.diff(energies) <= 1e-12) and energies[-1] < energies[0] - 0.5


def test_quadrotor_hovers_at_half_its_weight_per_rotor():
    p = planar_quadrotor.default_params(jnp.float64)
    u = jnp.full(2, 0.486 * 9.81 / 2)
    np.testing.assert_allclose(planar_quadrotor.SYSTEM.initial_inputs(4, p), jnp.tile(u, (4, 1)))
    x = jnp.array([0.3, -0.2, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(planar_quadrotor.dynamics(x, u, p), x, atol=1e-15)


def test_unicycle_follows_the_exact_arc():
    """With constant (v, omega) the pose moves on a circle of radius v / omega: the model's
    velocity equals the time derivative of that closed form; the step is explicit Euler."""
    p = unicycle.default_params(jnp.float64)
    x0, v, w = jnp.array([0.3, -0.4, 0.7]), 1.3, -0.8

    def arc(t):
        th = x0[2] + w * t
        return jnp.stack([x0[0] + v / w * (jnp.sin(th) - jnp.sin(x0[2])),
                          x0[1] - v / w * (jnp.cos(th) - jnp.cos(x0[2])), th])

    u = jnp.array([v, w])
    for t in (0.0, 0.4, 2.5):
        np.testing.assert_allclose(unicycle.continuous_dynamics(arc(t), u, p), jax.jacfwd(arc)(t),
                                   rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        unicycle.dynamics(x0, u, p), x0 + 0.1 * jnp.array([v * np.cos(0.7), v * np.sin(0.7), w]), rtol=1e-14
    )


# ----------------------------------------------------------------------------- double integrator


def _zoh_matrices(dt):
    """A, B of x' = (v, a) held over dt, from the exponential of [[A_c, B_c], [0, 0]]."""
    from scipy.linalg import expm

    M = np.zeros((3, 3))
    M[0, 1] = 1.0  # p' = v
    M[1, 2] = 1.0  # v' = a
    E = expm(M * dt)
    return E[:2, :2], E[:2, 2:]


def _helpers_lq(p):
    """The double integrator as tests/helpers.py's LQ problem: 1/2 (x - xd)^T Q (x - xd)
    = 1/2 x^T Q x - (Q xd)^T x + const."""
    A, B = _zoh_matrices(float(p.model.dt))
    c = p.cost
    Q, Qf, xd = np.diag(c.Q), np.diag(c.Q_final), np.asarray(c.x_des)
    return {"A": A, "B": B, "c": np.zeros(2), "Q": Q, "R": np.array([[float(c.R)]]), "S": np.zeros((2, 1)),
            "q": -Q @ xd, "r": np.zeros(1), "Qf": Qf, "qf": -Qf @ xd}


def test_double_integrator_discretization_is_exact():
    p = double_integrator.default_params(jnp.float64)
    A, B = _zoh_matrices(0.1)
    for x in random_states(2, count=4):
        u = jnp.asarray(RNG.normal(size=1))
        np.testing.assert_allclose(double_integrator.dynamics(x, u, p), A @ x + B @ u, rtol=1e-14, atol=1e-15)


def test_double_integrator_exact_solution_matches_an_independent_dense_solve():
    p = systems.with_goal(double_integrator.default_params(jnp.float64), [0.5, -0.2])
    x0, N = jnp.array([1.0, 0.3]), 20
    X, U, cost = double_integrator.exact_solution(x0, N, p)
    X_ref, U_ref, _ = helpers.lq_kkt_solution(_helpers_lq(p), np.asarray(x0), N)
    np.testing.assert_allclose(X, X_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(U, U_ref, rtol=1e-10, atol=1e-10)
    cost_ref = jilqr.trajectory_cost(double_integrator.PROBLEM, X_ref, U_ref, p)
    assert float(cost) == pytest.approx(float(cost_ref), rel=1e-12)


def test_double_integrator_solve_equals_the_exact_lq_solution():
    s = double_integrator.SYSTEM
    p = s.default_params(jnp.float64)
    for x0 in (s.initial_state(), jnp.array([-0.4, 1.2])):
        X_ex, U_ex, cost_ex = double_integrator.exact_solution(x0, s.horizon, p)
        sol = jilqr.solve(s.problem(), x0, s.initial_inputs(s.horizon, p), p)
        assert bool(sol.converged)
        np.testing.assert_allclose(sol.U, U_ex, rtol=0, atol=1e-8)
        np.testing.assert_allclose(sol.X, X_ex, rtol=0, atol=1e-8)
        assert float(sol.cost) == pytest.approx(float(cost_ex), rel=1e-10)
        assert float(s.goal_error(sol.X[-1], p)) < s.goal_tol


@pytest.mark.slow  # one more compilation of the solver; the fast float32 smoke test is the rollout above
def test_double_integrator_float32_solve():
    """The smoke test of float32: the solve runs and lands near the float64 optimum."""
    s = double_integrator.SYSTEM
    p32 = s.default_params(jnp.float32)
    sol = jilqr.solve(s.problem(), s.initial_state(jnp.float32), s.initial_inputs(s.horizon, p32), p32)
    assert sol.X.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(sol.X)))
    _, U_ex, cost_ex = double_integrator.exact_solution(s.initial_state(jnp.float64), s.horizon,
                                                        s.default_params(jnp.float64))
    np.testing.assert_allclose(sol.U, U_ex, rtol=0, atol=1e-3 * float(jnp.max(jnp.abs(U_ex))))
    assert float(sol.cost) == pytest.approx(float(cost_ex), rel=1e-4)


# ----------------------------------------------------------------------------- solves that reach the goal


def _solve(s, x0=None, params=None):
    p = params or s.default_params(jnp.float64)
    x0 = s.initial_state(jnp.float64) if x0 is None else x0
    sol = jilqr.solve(s.problem(), x0, s.initial_inputs(s.horizon, p), p)
    return sol, p


# Every solve below costs one compilation of the solver (10-20 s on the shared 2-core
# machine): only the pendulum's runs in the fast suite, beside the double integrator's.


@pytest.mark.slow
def test_unicycle_optimum_matches_a_scalar_riccati_recursion():
    """From (1, 0, 0) the heading stays 0 and the problem is scalar LQ in x with
    x_next = x + dt v: cost 1/2 P_0 with P_N = 100, P = 100 + P - (dt P)^2 / (1 + dt^2 P)."""
    s = unicycle.SYSTEM
    sol, p = _solve(s)
    P = 100.0
    for _ in range(s.horizon):
        P = 100.0 + P - (0.1 * P) ** 2 / (1.0 + 0.01 * P)
    assert bool(sol.converged)
    assert float(sol.cost) == pytest.approx(0.5 * P, rel=1e-9)
    assert float(s.goal_error(sol.X[-1], p)) < s.goal_tol


@pytest.mark.slow
def test_unicycle_reaches_the_goal_from_a_turned_start():
    s = unicycle.SYSTEM
    sol, p = _solve(s, x0=jnp.array([-1.0, -1.0, 1.0]))
    assert float(s.goal_error(sol.X[-1], p)) < s.goal_tol


@pytest.mark.parametrize("name", [
    "pendulum",
    pytest.param("cartpole", marks=pytest.mark.slow),
    pytest.param("planar_quadrotor", marks=pytest.mark.slow),
])
def test_open_loop_solve_reaches_the_goal(name):
    s = systems.get(name)
    sol, p = _solve(s)
    assert sol.status_name in ("converged", "max_iterations")
    assert float(s.goal_error(sol.X[-1], p)) < s.goal_tol
    if name == "pendulum":  # trajax's own acceptance test
        assert abs(float(jilqr.costs.wrap(sol.X[-1, 0] - jnp.pi))) <= 0.1 and abs(float(sol.X[-1, 1])) <= 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in ALL if systems.get(n).mpc is not None and n != "acrobot"])
def test_recommended_mpc_setup_reaches_the_goal_under_noise(name):
    """The closed loop of `System.mpc` (the acrobot's is the paper's, tested elsewhere)."""
    s = systems.get(name)
    p = s.default_params(jnp.float64)
    options = jilqr.mpc.MPCOptions(max_steps=s.mpc.max_steps, goal_tol=s.goal_tol, goal_error=s.goal_error)
    result = jilqr.mpc.run(s.problem(), s.initial_state(jnp.float64), s.initial_inputs(s.mpc.horizon, p), p,
                           key=jax.random.PRNGKey(0), noise_std=s.mpc.noise_std, options=options)
    assert bool(result.reached) and int(result.steps) <= s.mpc.max_steps
