"""The 3D quadrotor (`jilqr.systems.quadrotor`): its dynamics against an independent
Newton-Euler derivation with rotation matrices (numpy, no quaternions), momentum and
energy without thrust and gravity, the tangent-space Jacobians against finite differences,
and the command line's recovery from upside down, judged on states replayed with the
rotation-matrix model."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import derivatives as jit_derivatives

import jilqr
from jilqr import cli
from jilqr.systems import quadrotor as Q

S = Q.SYSTEM
P = S.default_params(jnp.float64)


def R_of(q):
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def expm_so3(w):
    t = np.linalg.norm(w)
    if t == 0:
        return np.eye(3)
    K = hat(w / t)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


ROTORS = np.array([[0.0397 / np.sqrt(2) * sx, 0.0397 / np.sqrt(2) * sy, 0.0] for sx, sy in
                   ((1, -1), (-1, -1), (-1, 1), (1, 1))])
SPIN = np.array([-1.0, 1.0, -1.0, 1.0])
Jm = np.diag([1.4e-5, 1.4e-5, 2.17e-5])


def newton_euler(p, R, v, w, u, g=9.8, m=0.027, c=7.94e-12 / 3.16e-10):
    """Forces and torques summed rotor by rotor: (v', w')."""
    F_body = np.array([0.0, 0.0, u.sum()])
    tau = sum(np.cross(ROTORS[i], [0.0, 0.0, u[i]]) for i in range(4)) + np.array([0, 0, c * SPIN @ u])
    dv = R @ F_body / m - np.array([0, 0, g])
    dw = np.linalg.solve(Jm, tau - np.cross(w, Jm @ w))
    return dv, dw


def step_matrices(p, R, v, w, u, dt=0.01, **kw):
    dv, dw = newton_euler(p, R, v, w, u, **kw)
    w2 = w + dt * dw
    v2 = v + dt * dv
    return p + dt * v2, R @ expm_so3(dt * w2), v2, w2


def random_state(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return np.concatenate([rng.normal(size=3), q, rng.normal(size=3), 3 * rng.normal(size=3)])


def test_dynamics_against_rotation_matrix_newton_euler():
    rng = np.random.default_rng(0)
    for _ in range(10):
        x = random_state(rng)
        u = rng.uniform(0, Q.F_MAX, size=4)
        dv, dw = (np.asarray(a) for a in Q.accelerations(jnp.asarray(x), jnp.asarray(u), P.model))
        dv_ref, dw_ref = newton_euler(x[:3], R_of(x[3:7]), x[7:10], x[10:], u)
        np.testing.assert_allclose(dv, dv_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dw, dw_ref, rtol=1e-12, atol=1e-9)
        y = np.asarray(Q.dynamics(jnp.asarray(x), jnp.asarray(u), P))
        p2, R2, v2, w2 = step_matrices(x[:3], R_of(x[3:7]), x[7:10], x[10:], u)
        np.testing.assert_allclose(y[:3], p2, atol=1e-12)
        np.testing.assert_allclose(R_of(y[3:7]), R2, atol=1e-12)
        np.testing.assert_allclose(y[7:10], v2, atol=1e-12)
        np.testing.assert_allclose(y[10:], w2, rtol=1e-12, atol=1e-9)
        assert abs(np.linalg.norm(y[3:7]) - 1) < 1e-15
    # hover thrust holds the level quadrotor still
    x = np.asarray(S.goal_state(jnp.float64))
    y = np.asarray(Q.dynamics(jnp.asarray(x), jnp.full(4, Q.hover_thrust(P)), P))
    np.testing.assert_allclose(y, x, atol=1e-15)


def test_momentum_and_energy_without_thrust_or_gravity():
    """A torque-free tumble (g = 0, u = 0): linear momentum exactly, and the angular
    momentum R J w and the rotational energy w.J w / 2 to the first-order error of the
    Euler step (measured below)."""
    p = P._replace(model=P.model._replace(g=jnp.asarray(0.0), dt=jnp.asarray(1e-4)))
    x = jnp.asarray(np.concatenate([[0, 0, 0], [1, 0, 0, 0], [0.3, -0.2, 0.1], [4.0, 1.0, -3.0]]))
    step = jax.jit(lambda x: Q.dynamics(x, jnp.zeros(4), p))
    X = [np.asarray(x)]
    for _ in range(2000):
        x = step(x)
        X.append(np.asarray(x))
    X = np.stack(X)
    np.testing.assert_array_equal(X[:, 7:10], np.broadcast_to(X[0, 7:10], X[:, 7:10].shape))
    L = np.stack([R_of(s[3:7]) @ Jm @ s[10:] for s in X])
    E = np.array([0.5 * s[10:] @ Jm @ s[10:] for s in X])
    # measured relative drifts after 2000 steps of 1e-4 s: |L| 1.6e-3, E 3.1e-3 (first order
    # in dt: both halve when dt halves); tolerances 1e-2
    assert np.max(np.abs(L - L[0])) / np.linalg.norm(L[0]) < 1e-2
    assert np.max(np.abs(E - E[0])) / E[0] < 1e-2
    assert np.max(np.abs(np.linalg.norm(X[:, 3:7], axis=1) - 1)) < 1e-14


def test_tangent_jacobians_against_finite_differences():
    rng = np.random.default_rng(1)
    x = random_state(rng)
    u = rng.uniform(0, Q.F_MAX, size=4)
    X = jnp.stack([jnp.asarray(x), Q.dynamics(jnp.asarray(x), jnp.asarray(u), P)])
    d = jit_derivatives(S.problem(), X, jnp.asarray(u)[None], P)
    M = Q.STATE

    def local(dz):
        y = Q.dynamics(M.retract(X[0], jnp.asarray(dz[:12])), jnp.asarray(u + dz[12:]), P)
        return np.asarray(M.difference(X[1], y))

    h = 1e-6
    fd = np.stack([(local(h * e) - local(-h * e)) / (2 * h) for e in np.eye(16)], axis=1)
    assert d.f_z.shape == (1, 12, 16)
    np.testing.assert_allclose(np.asarray(d.f_z[0]), fd, rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def recovery(tmp_path_factory):
    js = tmp_path_factory.mktemp("quad") / "run.json"
    captured = []
    original = jilqr.mpc.run_chunked

    def keep(*args, **kwargs):
        result = original(*args, **kwargs)
        captured.append(result)
        return result

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(jilqr.mpc, "run_chunked", keep)
        rc = cli.main(["swingup", "--system", "quadrotor", "--json", str(js), "--quiet"])
    return rc, json.loads(js.read_text()), captured[0]


def test_cli_recovers_from_upside_down(recovery):
    """`jilqr swingup --system quadrotor`: noiseless, from rolled by pi to hover. The logged
    states are replayed open loop with the rotation-matrix model above; the replay ends
    upright at the goal too."""
    rc, summary, result = recovery
    assert rc == 0 and summary["reached"] is True
    steps = int(result.steps)
    X = np.asarray(result.log.x[: steps + 1])
    U = np.asarray(result.log.u[:steps])
    assert np.all(U >= -1e-15) and np.all(U <= Q.F_MAX + 1e-15)  # the thrust limits
    assert np.max(np.abs(np.linalg.norm(X[:, 3:7], axis=1) - 1)) < 1e-14
    np.testing.assert_allclose(R_of(X[0, 3:7]), np.diag([1.0, -1.0, -1.0]), atol=1e-15)  # upside down
    p, R, v, w = X[0, :3], R_of(X[0, 3:7]), X[0, 7:10], X[0, 10:]
    for i in range(steps):
        p, R, v, w = step_matrices(p, R, v, w, U[i])
    # measured: replay and log agree to 3e-12 in position; the body z axis points up
    np.testing.assert_allclose(p, X[-1, :3], atol=1e-9)
    np.testing.assert_allclose(R, R_of(X[-1, 3:7]), atol=1e-9)
    assert R[2, 2] > 0.99 and np.linalg.norm(p) < 0.05
    assert float(S.goal_error(jnp.asarray(X[-1]), P)) < S.goal_tol <= float(S.goal_error(jnp.asarray(X[-2]), P))
