"""`Problem(derivatives="fd")`: dynamics Jacobians by central differences (in the tangent
space on a manifold) instead of `jax.jacfwd`. The judges: the autodiff Jacobians (an
independent way to the same matrix), `jax.grad` of a plain Python rollout (single-shooting
stationarity of the returned inputs), and central differences of the solve's cost."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import rigid_body, single_shooting_cost  # noqa: E402

import jilqr
import jilqr.systems
from jilqr.manifolds import Euclidean, Product, UnitQuaternion, quaternion_exp

DT, N = 0.1, 20  # rigid_body's step
TARGET = np.asarray(quaternion_exp(jnp.asarray([0.8, -0.4, 0.3])))
body = rigid_body


def running(x, u, p):
    return p * (1 - jnp.dot(jnp.asarray(TARGET, x.dtype), x[:4]) ** 2) + 0.01 * jnp.sum(u * u)


def final(x, p):
    return 30.0 * (1 - jnp.dot(jnp.asarray(TARGET, x.dtype), x[:4]) ** 2) + jnp.sum(x[4:] ** 2)


STATE = Product(UnitQuaternion(), Euclidean(3))
AD = jilqr.Problem(body, running, final, state=STATE)
FD = dataclasses.replace(AD, derivatives="fd")
X0 = np.array([1.0, 0, 0, 0, 0, 0, 0])
W = 0.2
OPTS = jilqr.Options(max_iterations=100, tol=1e-10)


derivatives = jax.jit(jilqr.parts.derivatives, static_argnums=0)


def rollout_cost(U, x0, p):
    """The single-shooting cost, written without jilqr (its own `lax.scan`)."""
    return single_shooting_cost(AD, x0, U, p)


rollout_gradient = jax.jit(jax.grad(rollout_cost))


@pytest.fixture(scope="module")
def fd_solution():
    return jilqr.solve(FD, X0, jnp.zeros((N, 3)), W, OPTS)


def test_fd_jacobians_match_autodiff_flat_and_on_a_manifold():
    rng = np.random.default_rng(0)
    # flat: the paper's acrobot (RK4) along a random trajectory
    s = jilqr.systems.get("acrobot")
    p = s.default_params()
    ad = s.problem()
    fd = dataclasses.replace(ad, derivatives="fd")
    X = jnp.asarray(rng.normal(size=(6, 4)))
    U = jnp.asarray(rng.normal(size=(5, 1)))
    d_ad, d_fd = derivatives(ad, X, U, p), derivatives(fd, X, U, p)
    scale = float(jnp.max(jnp.abs(d_ad.f_z)))
    err = float(jnp.max(jnp.abs(d_fd.f_z - d_ad.f_z)))
    assert err < 1e-8 * scale, err  # measured 3e-10 relative
    np.testing.assert_array_equal(np.asarray(d_fd.l_zz), np.asarray(d_ad.l_zz))  # costs stay on autodiff
    # the tangent space of a unit quaternion: tumbling, and at rest (the rotation block of
    # the rate columns must be dt^2-sized, not zero)
    q = rng.normal(size=4)
    tumbling = np.concatenate([q / np.linalg.norm(q), rng.normal(size=3)])
    for x in (tumbling, X0):
        Xs = jnp.stack([jnp.asarray(x), body(jnp.asarray(x), jnp.zeros(3), W)])
        Us = jnp.zeros((1, 3))
        a, f = derivatives(AD, Xs, Us, W), derivatives(FD, Xs, Us, W)
        assert f.f_z.shape == (1, 6, 9)
        np.testing.assert_allclose(np.asarray(f.f_z), np.asarray(a.f_z), atol=1e-9)  # measured ~1e-11
    assert float(jnp.min(jnp.abs(jnp.diagonal(f.f_z[0, :3, 3:6])))) > 0.5 * DT
    # float32: steps of cbrt(eps32) = 5e-3, an error of about 1e-5 relative
    X32, U32 = Xs.astype(jnp.float32), Us.astype(jnp.float32)
    a32, f32 = derivatives(AD, X32, U32, jnp.float32(W)), derivatives(FD, X32, U32, jnp.float32(W))
    assert f32.f_z.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(f32.f_z), np.asarray(a32.f_z), atol=1e-4)


def test_fd_solve_converges_to_a_stationary_point(fd_solution):
    fd = fd_solution
    assert fd.status_name == "converged"
    g = rollout_gradient(fd.U, X0, W)
    assert float(jnp.max(jnp.abs(g))) < 1e-6
    assert np.max(np.abs(np.linalg.norm(np.asarray(fd.X[:, :4]), axis=1) - 1)) < 1e-14


@pytest.mark.slow  # three more solve programs (vmap, the adjoint, float32): minutes to compile
def test_fd_under_vmap_grad_and_float32(fd_solution):
    ad = jilqr.solve(AD, X0, jnp.zeros((N, 3)), W, OPTS)
    np.testing.assert_allclose(np.asarray(fd_solution.U), np.asarray(ad.U), atol=1e-7)
    starts = jnp.stack([jnp.asarray(X0).at[4].set(w) for w in (-0.3, 0.3)])
    sols = jax.vmap(lambda x0: jilqr.solve(FD, x0, jnp.zeros((N, 3)), W, OPTS))(starts)
    one = jilqr.solve(FD, starts[1], jnp.zeros((N, 3)), W, OPTS)
    np.testing.assert_allclose(np.asarray(sols.U[1]), np.asarray(one.U), atol=1e-10)

    def cost(w):
        return jilqr.solve(FD, X0, jnp.zeros((N, 3)), w, OPTS).cost

    h = 1e-5
    np.testing.assert_allclose(float(jax.grad(cost)(W)), (float(cost(W + h)) - float(cost(W - h))) / (2 * h),
                               rtol=1e-6)
    s32 = jilqr.solve(FD, jnp.asarray(X0, jnp.float32), jnp.zeros((N, 3), jnp.float32), jnp.float32(W),
                      jilqr.Options(max_iterations=100))
    assert s32.X.dtype == jnp.float32 and s32.status_name == "converged"
    np.testing.assert_allclose(np.asarray(s32.U), np.asarray(ad.U), atol=2e-3)


@pytest.mark.slow  # a closed loop compiles for minutes on the 2-core CPU
def test_fd_in_mpc():
    def goal(x, p):
        return 1 - jnp.dot(jnp.asarray(TARGET, x.dtype), x[:4]) ** 2 + 0.1 * jnp.sum(jnp.abs(x[4:]))

    opts = jilqr.mpc.MPCOptions(solver=jilqr.Options(max_iterations=50), goal_error=goal, goal_tol=0.05,
                                max_steps=60)
    r = jilqr.mpc.run(FD, X0, jnp.zeros((N, 3)), W, options=opts)
    assert bool(r.reached)
    assert np.max(np.abs(np.linalg.norm(np.asarray(r.X)[:, :4], axis=1) - 1)) < 1e-13


def test_fd_refusals():
    with pytest.raises(ValueError, match="derivatives must be 'autodiff' or 'fd'"):
        jilqr.Problem(body, running, final, derivatives="central")
    with pytest.raises(NotImplementedError, match="hessian='exact'"):
        jilqr.solve(FD, X0, jnp.zeros((N, 3)), W, OPTS.replace(hessian="exact"))
