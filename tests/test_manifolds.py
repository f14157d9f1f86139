"""State manifolds (`jilqr.manifolds`, `Problem(..., state=...)`): the maps against closed
forms, the solver's tangent-space derivatives against finite differences, and a rigid body
whose attitude is a unit quaternion through solve, bounds, constraints, gradients, MPC,
vmap and float32. The judges are independent of the tangent-space machinery: `jax.grad`
of a rollout written without jilqr (single-shooting stationarity), finite differences,
closed-form rotation matrices."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ATTITUDE as BODY
from helpers import ATTITUDE_GOAL as QG
from helpers import ATTITUDE_N as N
from helpers import ATTITUDE_OPTS as OPTS
from helpers import ATTITUDE_STATE as STATE
from helpers import ATTITUDE_W as W  # params: the weight of the running attitude cost
from helpers import ATTITUDE_X0 as X0
from helpers import attitude_final_cost as final_cost
from helpers import attitude_running_cost as running_cost
from helpers import backward_pass as jit_backward_pass
from helpers import derivatives as jit_derivatives
from helpers import rigid_body as body_dynamics  # inertia (1, 2, 3), dt 0.1
from helpers import single_shooting_cost as scan_rollout_cost

import jilqr
from jilqr.manifolds import (
    Euclidean,
    UnitQuaternion,
    mujoco_state,
    quaternion_exp,
    quaternion_log,
)


def rotation(q):
    """The rotation matrix of a unit quaternion (w, x, y, z), the textbook closed form."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def axis_angle_rotation(d):
    """Rodrigues' formula for the rotation by |d| about d."""
    t = np.linalg.norm(d)
    if t == 0:
        return np.eye(3)
    k = d / t
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * Kx + (1 - np.cos(t)) * Kx @ Kx


def G(q):
    """d(q ⊗ (1, d/2))/dd: the 4x3 matrix [-q_v^T; q_w I + [q_v]x]."""
    w, v = q[0], q[1:]
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.vstack([-v[None, :], w * np.eye(3) + vx])


@jax.jit
def single_shooting_cost(U, x0, p):
    """The cost of the rollout of U, written without jilqr (its own `lax.scan`, in
    tests/helpers.py). Jitted: eagerly, the operations of its gradient compiled 100
    programs of their own."""
    return scan_rollout_cost(BODY, x0, U, p)


single_shooting_gradient = jax.jit(jax.grad(single_shooting_cost))


@pytest.fixture(scope="module")
def solved():
    return jilqr.solve(BODY, X0, jnp.zeros((N, 3)), W, OPTS)


# ----------------------------------------------------------------------------- the maps


def test_quaternion_maps_against_closed_forms():
    rng = np.random.default_rng(0)
    for _ in range(20):
        d = rng.normal(size=3) * rng.choice([1e-9, 1e-3, 1.0, 3.0])
        q = np.asarray(quaternion_exp(jnp.asarray(d)))
        assert abs(np.linalg.norm(q) - 1) < 1e-15
        np.testing.assert_allclose(rotation(q), axis_angle_rotation(d), atol=1e-14)
        back = np.asarray(quaternion_log(jnp.asarray(q)))
        if np.linalg.norm(d) < np.pi:
            np.testing.assert_allclose(back, d, rtol=1e-12, atol=1e-20)
    M = UnitQuaternion()
    a = np.asarray(quaternion_exp(jnp.asarray(rng.normal(size=3))))
    b = np.asarray(quaternion_exp(jnp.asarray(rng.normal(size=3))))
    d = M.difference(a, b)
    np.testing.assert_allclose(np.asarray(M.retract(a, d)), b, atol=1e-14)
    # the antipodal quaternion is the same rotation: the same difference
    np.testing.assert_allclose(np.asarray(M.difference(a, -b)), np.asarray(d), atol=1e-14)
    assert float(jnp.linalg.norm(M.difference(a, a))) < 1e-16  # rounding of conj(a) ⊗ a


def test_retraction_derivative_is_exact_at_zero():
    """The trap of MJX's quaternion helpers: at d = 0 exactly, d retract(q, d)/dd must be
    G(q)/2, not zero."""
    M = UnitQuaternion()
    q = np.asarray(quaternion_exp(jnp.asarray([0.3, -0.2, 0.5])))

    @jax.jit  # one program (eagerly, each operation of the derivatives compiles on its own)
    def jacobians(q):
        return jax.jacfwd(lambda d: M.retract(q, d))(jnp.zeros(3)), jax.jacfwd(lambda y: M.difference(q, y))(q)

    Jr, Jd = (np.asarray(J) for J in jacobians(q))
    np.testing.assert_allclose(Jr, 0.5 * G(q), atol=1e-15)
    np.testing.assert_allclose(Jd @ (0.5 * G(q)), np.eye(3), atol=1e-14)
    # the rigid body from rest with zero torque can still turn: d q' / d u is not zero
    # (at rest with zero torque it stays there: the trajectory of the module's horizon, so
    # that the derivatives' program is the one the other tests compile)
    np.testing.assert_array_equal(np.asarray(jax.jit(body_dynamics)(X0, np.zeros(3), W)), X0)
    B = jit_derivatives(BODY, np.tile(X0, (N + 1, 1)), np.zeros((N, 3)), W).f_u
    assert np.linalg.matrix_rank(np.asarray(B)[0, :3]) == 3


def test_product_and_mujoco_layouts():
    M = mujoco_state(["free", "hinge", "ball", "slide"], nv=6 + 1 + 3 + 1)
    assert M.dim == 7 + 1 + 4 + 1 + 11 and M.tangent_dim == 6 + 1 + 3 + 1 + 11
    assert mujoco_state(["hinge", "hinge"], nv=2) == Euclidean(4)
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(size=3), np.asarray(quaternion_exp(jnp.asarray(rng.normal(size=3)))),
                        rng.normal(size=1), np.asarray(quaternion_exp(jnp.asarray(rng.normal(size=3)))),
                        rng.normal(size=12)])
    d = rng.normal(size=M.tangent_dim) * 0.1
    y = M.retract(jnp.asarray(x), jnp.asarray(d))
    np.testing.assert_allclose(np.asarray(M.difference(jnp.asarray(x), y)), d, atol=1e-14)
    np.testing.assert_allclose(np.asarray(y[:3]), x[:3] + d[:3])  # the free joint's position: a vector
    with pytest.raises(ValueError, match="unknown joint type"):
        mujoco_state(["spherical"], nv=3)
    with pytest.raises(TypeError, match="manifold"):
        jilqr.Problem(body_dynamics, running_cost, final_cost, state=7)
    with pytest.raises(ValueError, match="x0 must have shape \\(7,\\)"):
        jilqr.solve(BODY, np.zeros(6), jnp.zeros((N, 3)), W)


# ----------------------------------------------------------------------------- the solver


def test_tangent_jacobians_against_finite_differences(solved):
    X, U = solved.X, solved.U
    d = jit_derivatives(BODY, X, U, W)
    i, h = 7, 1e-6
    x, u = np.asarray(X[i]), np.asarray(U[i])

    @jax.jit  # one program for the 18 evaluations (eagerly, each operation compiles on its own)
    def local(dz):
        x_new = body_dynamics(STATE.retract(jnp.asarray(x), dz[:6]), u + dz[6:], W)
        return STATE.difference(X[i + 1], x_new)

    fd = np.stack([(np.asarray(local(h * e)) - np.asarray(local(-h * e))) / (2 * h) for e in np.eye(9)], axis=1)
    np.testing.assert_allclose(np.asarray(d.f_z[i]), fd, atol=1e-8)
    assert d.f_z.shape == (N, 6, 9) and d.l_zz.shape == (N, 9, 9) and d.lf_xx.shape == (6, 6)


def test_solve_converges_and_is_stationary(solved):
    assert solved.status_name == "converged"
    norms = np.linalg.norm(np.asarray(solved.X[:, :4]), axis=1)
    assert np.max(np.abs(norms - 1)) < 1e-14
    assert solved.K.shape == (N, 3, 6)
    g = single_shooting_gradient(solved.U, X0, W)
    assert float(jnp.max(jnp.abs(g))) < 1e-5
    assert abs(float(solved.cost) - float(single_shooting_cost(solved.U, X0, W))) < 1e-12
    # it reached the target attitude
    assert 1 - float(jnp.dot(QG, solved.X[-1, :4])) ** 2 < 1e-2


def test_exact_hessian_and_parallel_backward_pass(solved):
    exact = jilqr.solve(BODY, X0, jnp.zeros((N, 3)), W, OPTS.replace(hessian="exact"))
    assert exact.status_name == "converged"
    np.testing.assert_allclose(np.asarray(exact.U), np.asarray(solved.U), atol=1e-5)
    d = jit_derivatives(BODY, solved.X, solved.U, W)
    seq = jit_backward_pass(d, 0.0)
    par = jit_backward_pass(d, 0.0, method="parallel")
    np.testing.assert_allclose(np.asarray(par.K), np.asarray(seq.K), rtol=1e-8, atol=1e-10)


def test_bounds_and_constraints_on_a_quaternion_problem():
    lim = 0.15
    b = jilqr.solve(BODY, X0, jnp.zeros((N, 3)), W, OPTS, bounds=(-lim, lim))
    assert b.status_name == "converged" and float(jnp.max(jnp.abs(b.U))) <= lim
    # projected single-shooting gradient: zero on free components, pointing out on active ones
    g = np.asarray(single_shooting_gradient(b.U, X0, W))
    U = np.asarray(b.U)
    free = np.abs(U) < lim
    assert np.max(np.abs(g[free])) < 1e-5 and np.all(g[~free] * np.sign(U[~free]) <= 1e-8)
    # a state constraint: the body rate about z stays below 0.1 (the default: the interior point)
    cons = jilqr.Problem(body_dynamics, running_cost, final_cost, state=STATE,
                         inequality=lambda x, u, p: jnp.stack([x[6] - 0.1, -x[6] - 0.1]))
    c = jilqr.solve(cons, X0, jnp.zeros((N, 3)), W, OPTS)
    assert c.status_name == "converged" and float(c.constraints.violation) <= 1e-6
    assert float(jnp.max(jnp.abs(c.X[:-1, 6]))) <= 0.1 + 1e-6
    assert np.max(np.abs(np.linalg.norm(np.asarray(c.X[:, :4]), axis=1) - 1)) < 1e-14


def test_gradients_against_finite_differences():
    """ImplicitAdjoint in local coordinates around the solution: d cost / d params and
    d X / d x0 (a body rate of the start) against central differences of the solve."""
    def cost(w):
        return jilqr.solve(BODY, X0, jnp.zeros((N, 3)), w, OPTS).cost

    def final_q(w0):
        return jilqr.solve(BODY, jnp.asarray(X0).at[5].set(w0), jnp.zeros((N, 3)), W, OPTS).X[-1, :4]

    h = 1e-5
    np.testing.assert_allclose(float(jax.grad(cost)(W)), (float(cost(W + h)) - float(cost(W - h))) / (2 * h),
                               rtol=1e-6)
    jac = np.asarray(jax.jacfwd(final_q)(0.0))
    fd = (np.asarray(final_q(h)) - np.asarray(final_q(-h))) / (2 * h)
    np.testing.assert_allclose(jac, fd, atol=1e-7)
    opt = jilqr.optimality(BODY, *jilqr.solve(BODY, X0, jnp.zeros((N, 3)), W, OPTS)[:2], W)
    assert float(opt.stationarity) < 1e-6 and bool(opt.local_minimum) and opt.costate.shape == (N + 1, 6)


def test_mpc_vmap_and_float32(solved):
    """The closed loop turns the body to the target; vmapped over start rates; float32."""
    def goal(x, p):
        return 1 - jnp.dot(jnp.asarray(QG, x.dtype), x[:4]) ** 2 + 0.1 * jnp.sum(jnp.abs(x[4:]))

    opts = jilqr.mpc.MPCOptions(solver=jilqr.Options(max_iterations=50), goal_error=goal, goal_tol=0.05,
                                max_steps=80)
    r = jilqr.mpc.run(BODY, X0, jnp.zeros((N, 3)), W, options=opts)
    assert bool(r.reached)
    x = np.asarray(r.X)
    assert np.max(np.abs(np.linalg.norm(x[:, :4], axis=1) - 1)) < 1e-13
    starts = jnp.stack([jnp.asarray(X0).at[4].set(w) for w in (-0.2, 0.0, 0.2)])
    sols = jax.vmap(lambda x0: jilqr.solve(BODY, x0, jnp.zeros((N, 3)), W, OPTS))(starts)
    one = jilqr.solve(BODY, starts[2], jnp.zeros((N, 3)), W, OPTS)
    np.testing.assert_allclose(np.asarray(sols.U[2]), np.asarray(one.U), atol=1e-10)
    s32 = jilqr.solve(BODY, jnp.asarray(X0, jnp.float32), jnp.zeros((N, 3), jnp.float32), jnp.float32(W), OPTS)
    assert s32.X.dtype == jnp.float32 and s32.status_name == "converged"
    assert np.max(np.abs(np.linalg.norm(np.asarray(s32.X[:, :4]), axis=1) - 1)) < 1e-6
    # float32 solves the same problem: its optimal inputs agree with float64's (the same
    # options, OPTS, the `solved` fixture) to float32 accuracy. Measured: max |U32 - U64|
    # 1.3e-6 (23 and 18 iterations); the tolerance is about 75x that. A different stopping
    # point is much further away: the float64 solve at the default tol 1e-4 differs by 1.0e-3.
    np.testing.assert_allclose(np.asarray(s32.U), np.asarray(solved.U), atol=1e-4)


def test_model_correction_in_the_tangent_space():
    """A disturbance estimator on a quaternion state: d lives in the tangent space (6), and a
    constant torque pushing the plant is learned."""
    push = jnp.asarray([0.0, 0.0, 0.0, 0.0, 0.0, 0.02])

    def plant(x, u, p):
        return STATE.retract(body_dynamics(x, u, p), push)

    est = jilqr.mpc.DisturbanceEstimator(gain=0.5)
    opts = jilqr.mpc.MPCOptions(solver=jilqr.Options(max_iterations=30), correction=est)
    r = jilqr.mpc.run_fixed(BODY, X0, jnp.zeros((N, 3)), W, steps=8, options=opts, plant=plant)
    d = np.asarray(r.state.correction.disturbance)
    assert d.shape == (6,)
    np.testing.assert_allclose(d, np.asarray(push) * (1 - 0.5 ** 8), atol=1e-6)
