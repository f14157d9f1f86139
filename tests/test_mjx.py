"""MuJoCo models through MJX (`jilqr.mjx`): a free body and a hinge against MuJoCo C's
`mj_step` (the Euler integrator), the quaternion block of the Jacobian at rest (nonzero,
unlike MJX's own integration), and the bad-input errors. Tiny models: MJX compiles slowly
on the CPU."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import derivatives as jit_derivatives

mujoco = pytest.importorskip("mujoco")

import jilqr  # noqa: E402
from jilqr import mjx  # noqa: E402

# a free body (no gravity contact: contype 0) with a thruster-like actuator on a hinge child
FREE_BODY = """
<mujoco model="free_body">
  <option timestep="0.01" integrator="Euler"/>
  <worldbody>
    <body name="box" pos="0 0 1">
      <freejoint/>
      <geom type="box" size="0.1 0.2 0.3" mass="1" contype="0" conaffinity="0"/>
      <body name="arm" pos="0.1 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.1" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="hinge" gear="1" ctrlrange="-2 2" ctrllimited="true"/></actuator>
</mujoco>
"""


@pytest.fixture(scope="module")
def model():
    return mjx.load(FREE_BODY)


@pytest.fixture(scope="module")
def step(model):
    return jax.jit(model.step)


def test_layout_bounds_and_params(model):
    assert (model.nq, model.nv, model.nu) == (8, 7, 1)
    M = model.manifold
    assert M.dim == 15 and M.tangent_dim == 14
    lo, hi = model.ctrl_bounds()
    np.testing.assert_array_equal(lo, [-2.0]) and np.testing.assert_array_equal(hi, [2.0])
    p = model.default_params()
    np.testing.assert_allclose(np.asarray(p.body_mass), np.asarray(model.mj_model.body_mass))
    with pytest.raises(ValueError, match="nq = 8 and qvel nv = 7"):
        model.state(np.zeros(7), np.zeros(7))
    with pytest.raises(ValueError, match="nq \\+ nv = 8 \\+ 7"):
        model.split(np.zeros(14))


def test_bad_models_raise():
    with pytest.raises(ValueError, match="does not load"):
        mjx.load("<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody></mujoco>")
    with pytest.raises(ValueError, match="no actuator"):
        mjx.load("<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1' mass='1'/></body>"
                 "</worldbody></mujoco>")
    m = mjx.load(FREE_BODY)
    with pytest.raises(ValueError, match="'autodiff' or 'fd'"):
        m.problem(lambda x, u, p: 0.0, lambda x, p: 0.0, derivatives="central")


def test_step_equals_mujoco_c(model, step):
    """From a tumbling state, 20 stages against mj_step of MuJoCo C (Euler, no damping)."""
    mj = model.mj_model
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    data.qpos[:] = np.concatenate([[0.1, -0.2, 1.0], q / np.linalg.norm(q), [0.3]])
    data.qvel[:] = rng.normal(size=7)
    x = jnp.asarray(np.concatenate([data.qpos, data.qvel]))
    for i in range(20):
        u = np.array([np.sin(0.3 * i)])
        data.ctrl[:] = u
        mujoco.mj_step(mj, data)
        x = step(x, jnp.asarray(u))
        # measured: 3e-15 (positions) and 2e-14 (velocities) after 20 steps
        np.testing.assert_allclose(np.asarray(x[:8]), data.qpos, atol=1e-11)
        np.testing.assert_allclose(np.asarray(x[8:]), data.qvel, atol=1e-10)
    assert abs(np.linalg.norm(np.asarray(x[3:7])) - 1) < 1e-14


def test_jacobian_at_rest_turns_the_body(model):
    """At rest, the quaternion's tangent block depends on the angular velocity: (dt) I in
    local coordinates (MJX's own integration gives zero here)."""
    prob = model.problem(lambda x, u, p: jnp.sum(u * u), lambda x, p: 0.0)
    x0 = model.state(jnp.asarray([0.0, 0, 1, 1, 0, 0, 0, 0]), jnp.zeros(7))
    X = jnp.stack([x0, model.step(x0, jnp.zeros(1))])
    d = jit_derivatives(prob, X, jnp.zeros((1, 1)), None)
    # tangent: [position 3, rotation 3, hinge 1, velocities 7]; rotation rows vs angular-rate columns
    block = np.asarray(d.f_z[0][3:6, 7 + 3:7 + 6])
    np.testing.assert_allclose(block, 0.01 * np.eye(3), atol=1e-12)


@pytest.mark.slow  # two derivative programs of mjx.step: 20 s to compile on an idle CPU, minutes under load
def test_fd_and_autodiff_derivatives_agree(model):
    """derivatives="fd" (central differences of mjx.step in the tangent space) against
    `jax.jacfwd` through mjx.step, on a tumbling free body with a swinging arm."""
    rng = np.random.default_rng(1)
    q = rng.normal(size=4)
    x0 = model.state(jnp.asarray(np.concatenate([[0.1, -0.2, 1.0], q / np.linalg.norm(q), [0.3]])),
                     jnp.asarray(rng.normal(size=7)))
    u = jnp.asarray([[0.7]])
    X = jnp.stack([x0, model.step(x0, u[0])])
    cost = (lambda x, u, p: jnp.sum(u * u), lambda x, p: 0.0)
    jac = jax.jit(lambda prob: jilqr.parts.derivatives(prob, X, u, None).f_z, static_argnums=0)
    ad = np.asarray(jac(model.problem(*cost)))
    fd = np.asarray(jac(model.problem(*cost, derivatives="fd")))
    assert fd.shape == (1, 14, 15)
    # measured: 4e-10 against entries of order 1
    np.testing.assert_allclose(fd, ad, atol=1e-7 * max(1.0, np.max(np.abs(ad))))


CARTPOLE = mjx.CARTPOLE_XML


@pytest.mark.slow  # an MJX closed loop: half a minute to compile on an idle CPU, minutes under load
def test_mjcf_cartpole_swings_up_under_mpc():
    """The MJCF cart-pole, two MuJoCo steps per stage (dt 0.05, as jilqr's cart-pole), with
    jilqr's cart-pole costs on the stored state (closed over: the problem's params are the
    MJX model's, None here), swings up under jilqr.mpc.run. Measured on the 2-core CPU: the
    cold solve converges in 108 iterations, the loop reaches the goal in 74 steps."""
    from jilqr.systems import cartpole as C

    m = mjx.load(CARTPOLE, substeps=2)
    P = C.default_params(jnp.float64)
    s = C.SYSTEM
    prob = m.problem(lambda x, u, p: C.running_cost(x, u, P), lambda x, p: C.final_cost(x, P))
    opts = jilqr.mpc.MPCOptions(goal_error=lambda x, p: s.goal_error(x, P), goal_tol=s.goal_tol,
                                max_steps=s.mpc.max_steps)
    r = jilqr.mpc.run(prob, jnp.zeros(4), s.initial_inputs(s.mpc.horizon, P), None, options=opts)
    assert bool(r.reached)
    # the logged states are MuJoCo C's own trajectory under the logged inputs
    mj = m.mj_model
    data = mujoco.MjData(mj)
    for i in range(int(r.steps)):
        data.ctrl[:] = np.asarray(r.log.u[i])
        mujoco.mj_step(mj, data)
        mujoco.mj_step(mj, data)
        np.testing.assert_allclose(np.concatenate([data.qpos, data.qvel]), np.asarray(r.log.x[i + 1]), atol=1e-8)


def _mujoco_accelerations(xml, x, u):
    """qacc of MuJoCo C (`mj_forward`) at x = (qpos, qvel) with ctrl u."""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = x[: m.nq], x[m.nq:], u
    mujoco.mj_forward(m, d)
    return m, np.array(d.qacc)


def test_mjcf_acrobot_accelerations_equal_the_papers_equations():
    """`mjx.ACROBOT_XML` through MuJoCo C against eq. 12 (`jilqr.systems.acrobot`) with
    Table 1's numbers, at random states and torques: MuJoCo's composite-rigid-body
    dynamics is the independent judge of the hand-written closed form."""
    from jilqr.systems import acrobot

    P = acrobot.model_params(jnp.float64)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, u = rng.normal(size=4) * [3, 3, 2, 2], rng.normal(size=1)
        _, qacc = _mujoco_accelerations(mjx.ACROBOT_XML, x, u)
        # measured: 1.2e-14 at most
        np.testing.assert_allclose(np.asarray(acrobot.accelerations(jnp.asarray(x), jnp.asarray(u), P)), qacc,
                                   rtol=1e-12, atol=1e-12)


def test_mjcf_cartpole_accelerations_equal_the_hand_written_equations():
    """`mjx.CARTPOLE_XML` through MuJoCo C against `jilqr.systems.cartpole`'s ODE with the
    MJCF's own numbers (masses, the pole's centre of mass and inertia, g = 9.81), with the
    hinge angle's sign flipped (the MJCF's hinge turns about +y)."""
    from jilqr.systems import cartpole

    P = cartpole.default_params(jnp.float64)
    flip = np.array([1.0, -1.0, 1.0, -1.0])
    rng = np.random.default_rng(4)
    for _ in range(5):
        x, u = rng.normal(size=4) * [1, 3, 2, 2], rng.normal(size=1)
        m, qacc = _mujoco_accelerations(mjx.CARTPOLE_XML, x, u)
        mp = P.model._replace(m_c=m.body_mass[1], m_p=m.body_mass[2], l=-m.body_ipos[2][2],
                              I=m.body_inertia[2][1], g=-m.opt.gravity[2])
        hw = cartpole.continuous_dynamics(jnp.asarray(flip * x), jnp.asarray(u), P._replace(model=mp))
        np.testing.assert_allclose(flip[2:] * np.asarray(hw)[2:], qacc, rtol=1e-12, atol=1e-12)
