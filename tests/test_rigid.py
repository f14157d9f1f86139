"""The pure-JAX rigid-body backend (`jilqr.mujoco._rigid`) against MuJoCo C.

Judges: `mujoco.mj_forward` (qacc, with the judge's constraints disabled, so its qacc is the
smooth one), `mj_kinematics` (body and site poses), `mj_fullM` (the mass matrix), `mj_jacSite`
(site Jacobians), `mj_step` with the Euler integrator (the implicit-damping diagonal),
`mj_integratePos` (the tangent-space position derivatives); central finite differences and
`jax.jacfwd` of the same function without its custom rule (the analytical derivatives); a
MuJoCo model with the payload compiled in (`with_payload`). Models: a hand-written MJCF with
every joint kind, gymnasium's reacher, inverted double pendulum and ant, dm_control's acrobot,
cartpole and humanoid.
"""

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import package_asset

from jilqr.mujoco._rigid import Kinematics, RigidBackend, RigidParams, UnsupportedModel

jax.config.update("jax_enable_x64", True)

# hinge, slide, ball and free joints; two joints in one body; armature, damping, stiffness and
# springref (with ref, so qpos0 != 0), sites, a motor and two position servos, tilted gravity.
HAND_XML = """
<mujoco>
  <option gravity="0.3 -0.2 -9.81"/>
  <worldbody>
    <body name="free" pos="0 0 1" quat="0.9 0.1 0.2 0.3">
      <freejoint/>
      <geom type="box" size=".1 .2 .3" mass="2" pos="0.05 0 0" euler="10 20 30"/>
      <site name="s_free" pos=".1 .2 .3" quat="1 .3 0 .2"/>
      <body name="ball" pos="0.2 0.1 -0.3">
        <joint name="ball" type="ball" pos="0.01 0.02 0.03" damping="0.3" armature="0.05"/>
        <geom type="capsule" fromto="0 0 0 0.3 0.1 0" size="0.05" mass="0.7"/>
      </body>
    </body>
    <body name="arm" pos="1 0 0.5" euler="30 0 45">
      <joint name="h1" type="hinge" axis="0 1 1" pos="0.1 0 0" damping="0.2" armature="0.1"
             stiffness="3" springref="0.4" ref="0.2"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.04" mass="1"/>
      <body name="two" pos="0 0 -0.5" euler="5 10 0">
        <joint name="s1" type="slide" axis="1 0 0.3" damping="0.5" stiffness="2" springref="-0.1" ref="0.05"/>
        <joint name="h2" type="hinge" axis="1 0 0" pos="0 0.05 0" armature="0.02" actuatorfrcrange="-2 2"/>
        <geom type="ellipsoid" size=".1 .05 .08" pos="0.02 0.03 -0.1" mass="0.5"/>
        <site name="tip" pos="0 0 -0.2"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="h1" gear="2" ctrlrange="-1 1"/>
    <position joint="s1" kp="30" kv="3" ctrlrange="-0.5 0.5" forcerange="-8 8"/>
    <position joint="h2" kp="5" gear="1.5"/>
  </actuator>
</mujoco>
"""


def _load(name):
    if name == "hand":
        return mujoco.MjModel.from_xml_string(HAND_XML)
    if name in ("reacher", "inverted_double_pendulum", "ant"):
        return mujoco.MjModel.from_xml_path(package_asset("gymnasium", "envs", "mujoco", "assets", f"{name}.xml"))
    spec = mujoco.MjSpec.from_file(package_asset("dm_control", "suite", f"{name}.xml"))
    spec.option.enableflags = 0  # dm_control's <flag energy>: no effect on the dynamics
    return spec.compile()


# gymnasium's ant: a free base with 8 hinges; dm_control's humanoid: 27 dofs, 17 bodies
MODELS = ["hand", "reacher", "inverted_double_pendulum", "ant", "acrobot", "cartpole", "humanoid"]


def _random_state(m, rng):
    """qpos inside the joint ranges (away from the limits), random quaternions, qvel, ctrl."""
    qpos = m.qpos0.copy()
    for j in range(m.njnt):
        a, t = m.jnt_qposadr[j], m.jnt_type[j]
        if t == mujoco.mjtJoint.mjJNT_FREE:
            qpos[a : a + 3] = rng.normal(size=3)
            qpos[a + 3 : a + 7] = rng.normal(size=4)  # not normalized: the kinematics normalize
        elif t == mujoco.mjtJoint.mjJNT_BALL:
            qpos[a : a + 4] = 0.8 * rng.normal(size=4)
        elif m.jnt_limited[j]:
            lo, hi = m.jnt_range[j]
            qpos[a] = lo + (hi - lo) * rng.uniform(0.2, 0.8)
        else:
            qpos[a] = m.qpos0[a] + rng.uniform(-2.0, 2.0)
    qvel = rng.normal(size=m.nv)
    ctrl = rng.normal(size=m.nu) * 2.0  # beyond the ranges too: the clamping is tested
    return qpos, qvel, ctrl


def _mujoco_forward(m, qpos, qvel, ctrl):
    judge = m
    saved = judge.opt.disableflags
    judge.opt.disableflags = saved | int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    d = mujoco.MjData(judge)
    d.qpos[:], d.qvel[:], d.ctrl[:] = qpos, qvel, ctrl
    mujoco.mj_forward(judge, d)
    judge.opt.disableflags = saved
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(judge, d, mass)
    return d, mass


@pytest.fixture(scope="module")
def hand():
    m = _load("hand")
    return m, RigidBackend.from_mjmodel(m)


@pytest.fixture(scope="module")
def programs(hand):
    """The hand model's jitted programs, compiled once for the module."""
    _, backend = hand
    argnums = (1, 2, 3)
    return {
        "qacc": jax.jit(backend.qacc),
        "jacfwd": jax.jit(jax.jacfwd(backend.qacc, argnums=argnums)),
        "jacrev": jax.jit(jax.jacrev(backend.qacc, argnums=argnums)),
        "jacfwd_autodiff": jax.jit(jax.jacfwd(backend.qacc_autodiff, argnums=argnums)),
        "jacfwd_vector_rule": jax.jit(jax.jacfwd(backend.qacc_vector_rule, argnums=argnums)),
        "derivatives": jax.jit(backend.qacc_derivatives),
    }


@pytest.mark.parametrize("name", MODELS)
def test_dynamics_and_kinematics_equal_mujoco(name):
    m = _load(name)
    backend = RigidBackend.from_mjmodel(m)
    params = backend.default_params()
    qacc = jax.jit(backend.qacc)
    mass = jax.jit(backend.mass_matrix)
    kin = jax.jit(backend.kinematics)
    jacobians = jax.jit(backend.site_jacobians)
    forces = jax.jit(lambda p, q, v, u: (backend.qfrc_passive(p, q, v), backend.qfrc_actuator(p, q, v, u)))
    rng = np.random.default_rng(0)
    for _ in range(3):
        qpos, qvel, ctrl = _random_state(m, rng)
        d, mass_ref = _mujoco_forward(m, qpos, qvel, ctrl)
        k = kin(params, qpos)
        np.testing.assert_allclose(k.xpos, d.xpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(k.xmat, d.xmat.reshape(-1, 3, 3), rtol=0, atol=1e-12)
        np.testing.assert_allclose(k.site_xpos, d.site_xpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(k.site_xmat, d.site_xmat.reshape(-1, 3, 3), rtol=0, atol=1e-12)
        np.testing.assert_allclose(mass(params, qpos), mass_ref, rtol=0, atol=1e-12)
        jacp, jacr = jacobians(params, qpos)
        for i in range(m.nsite):
            ref_p, ref_r = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacSite(m, d, ref_p, ref_r, i)
            np.testing.assert_allclose(jacp[i], ref_p, rtol=0, atol=1e-12)
            np.testing.assert_allclose(jacr[i], ref_r, rtol=0, atol=1e-12)
        np.testing.assert_allclose(qacc(params, qpos, qvel, ctrl), d.qacc, rtol=1e-12, atol=1e-10)
        passive, actuator = forces(params, qpos, qvel, ctrl)
        np.testing.assert_allclose(passive, d.qfrc_passive, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(actuator, d.qfrc_actuator, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "flags",
    ["mjDSBL_GRAVITY", "mjDSBL_ACTUATION", "mjDSBL_CLAMPCTRL", "mjDSBL_DAMPER", "mjDSBL_SPRING", "actuator group"],
)
def test_disable_flags_equal_mujoco(flags):
    m = _load("hand")
    if flags == "actuator group":
        m.actuator_group[1] = 3
        m.opt.disableactuator = 1 << 3
    else:
        m.opt.disableflags |= int(getattr(mujoco.mjtDisableBit, flags))
    backend = RigidBackend.from_mjmodel(m)
    qpos, qvel, ctrl = _random_state(m, np.random.default_rng(6))
    d, _ = _mujoco_forward(m, qpos, qvel, ctrl)
    np.testing.assert_allclose(backend.qacc(backend.default_params(), qpos, qvel, ctrl), d.qacc, rtol=1e-12, atol=1e-10)


def test_implicit_damping_diag_equals_mujoco_euler_step(hand):
    m, backend = hand
    judge = _load("hand")
    judge.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    judge.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    h = judge.opt.timestep
    params = backend.default_params()
    rng = np.random.default_rng(1)
    qpos, qvel, ctrl = _random_state(m, rng)
    d = mujoco.MjData(judge)
    d.qpos[:], d.qvel[:], d.ctrl[:] = qpos, qvel, ctrl
    mujoco.mj_step(judge, d)
    expected = (d.qvel - qvel) / h
    got = backend.qacc(params, qpos, qvel, ctrl, diag=h * params.dof_damping)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-10)
    plain = backend.qacc(params, qpos, qvel, ctrl)
    assert np.abs(np.asarray(plain) - expected).max() > 1e-6  # the diagonal matters here


def _hand_state(m, zero_angular_velocity):
    rng = np.random.default_rng(2)
    qpos, qvel, ctrl = _random_state(m, rng)
    ctrl = 0.3 * np.tanh(ctrl)  # inside the ranges: clip is not smooth at its corners
    if zero_angular_velocity:
        qvel[3:6] = 0.0  # the free joint at exactly zero angular velocity
    return qpos, qvel, ctrl


def _central_difference(f, x, eps=1e-6):
    cols = []
    for i in range(x.shape[0]):
        e = np.zeros_like(x)
        e[i] = eps
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("zero_angular_velocity", [True, False])
def test_analytical_derivatives(hand, programs, zero_angular_velocity):
    m, backend = hand
    params = backend.default_params()
    qpos, qvel, ctrl = _hand_state(m, zero_angular_velocity)
    args = (params, jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(ctrl))
    custom = programs["jacfwd"](*args)
    reverse = programs["jacrev"](*args)
    plain = programs["jacfwd_autodiff"](*args)
    vector = programs["jacfwd_vector_rule"](*args)
    f = programs["qacc"]
    fd = (
        _central_difference(lambda x: f(params, x, qvel, ctrl), qpos),
        _central_difference(lambda x: f(params, qpos, x, ctrl), qvel),
        _central_difference(lambda x: f(params, qpos, qvel, x), ctrl),
    )
    for c, r, p, n, w in zip(custom, reverse, plain, fd, vector, strict=True):
        scale = np.abs(p).max()
        np.testing.assert_allclose(c, p, rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(w, p, rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(r, p, rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(c, n, rtol=0, atol=1e-7 * scale)


def test_second_derivatives_through_the_rule():
    """The rule is itself differentiable: its Hessian equals autodiff's of the plain function
    (on the small hinge-hinge-ball chain of the refusal tests, to keep the compile short)."""
    m = mujoco.MjModel.from_xml_string(_refusal_xml("", ""))
    backend = RigidBackend.from_mjmodel(m)
    params = backend.default_params()
    qpos, qvel, ctrl = _random_state(m, np.random.default_rng(7))
    custom = jax.jit(jax.hessian(lambda q: backend.qacc(params, q, qvel, ctrl)[2]))(qpos)
    plain = jax.jit(jax.hessian(lambda q: backend.qacc_autodiff(params, q, qvel, ctrl)[2]))(qpos)
    np.testing.assert_allclose(custom, plain, rtol=0, atol=1e-11 * np.abs(plain).max())


def test_quaternion_tangent_is_the_body_frame_rotation(hand):
    """The jvp along the ball's dq = q ⊗ (0, δ/2) equals the derivative along q ⊗ exp(t δ).

    (The free body's own rotation barely matters here: a free-floating subtree in uniform
    gravity is nearly invariant to its orientation; `test_tangent_space_derivatives` covers it.)
    """
    m, backend = hand
    params = backend.default_params()
    qpos, qvel, ctrl = _hand_state(m, True)
    a = 7  # the ball's quaternion
    qpos[a : a + 4] /= np.linalg.norm(qpos[a : a + 4])
    delta = np.array([0.3, -0.5, 0.7])
    w, v = qpos[a], qpos[a + 1 : a + 4]
    dq = np.zeros(m.nq)
    dq[a : a + 4] = 0.5 * np.concatenate([[-v @ delta], w * delta + np.cross(v, delta)])
    _, jvp = jax.jvp(lambda q: backend.qacc(params, q, qvel, ctrl), (jnp.asarray(qpos),), (jnp.asarray(dq),))

    def rotated(t):
        x = qpos.copy()
        angle = np.linalg.norm(delta) * t
        e = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * delta / np.linalg.norm(delta)])
        x[a : a + 4] = np.concatenate([[w * e[0] - v @ e[1:]], w * e[1:] + e[0] * v + np.cross(v, e[1:])])
        return np.asarray(backend.qacc(params, x, qvel, ctrl))

    fd = (rotated(1e-5) - rotated(-1e-5)) / 2e-5
    assert np.abs(fd).max() > 0.1
    np.testing.assert_allclose(jvp, fd, rtol=0, atol=1e-7 * np.abs(fd).max())


@pytest.mark.parametrize("zero_angular_velocity", [True, False])
def test_tangent_space_derivatives(hand, programs, zero_angular_velocity):
    """`qacc_derivatives` against jacfwd of qacc through ``retract`` (jilqr.manifolds, MuJoCo's
    convention) and against central differences through MuJoCo's own `mj_integratePos`."""
    from jilqr.manifolds import mujoco_state

    m, backend = hand
    params = backend.default_params()
    qpos, qvel, ctrl = _hand_state(m, zero_angular_velocity)
    manifold = mujoco_state([int(t) for t in m.jnt_type], m.nv)
    x = jnp.concatenate([jnp.asarray(qpos), jnp.asarray(qvel)])

    def along(delta):
        y = manifold.retract(x, jnp.concatenate([delta, jnp.zeros(m.nv)]))
        return backend.qacc(params, y[: m.nq], qvel, ctrl)

    qacc, dq, dv, du = programs["derivatives"](params, qpos, qvel, ctrl)
    np.testing.assert_allclose(qacc, programs["qacc"](params, qpos, qvel, ctrl), rtol=1e-14, atol=1e-12)
    reference = jax.jit(jax.jacfwd(along))(jnp.zeros(m.nv))
    jac = programs["jacfwd"](params, qpos, qvel, ctrl)
    scale = np.abs(reference).max()
    np.testing.assert_allclose(dq, reference, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(dv, jac[1], rtol=0, atol=1e-11 * np.abs(jac[1]).max())
    np.testing.assert_allclose(du, jac[2], rtol=0, atol=1e-11 * np.abs(jac[2]).max())

    def integrated(delta):
        q = qpos.copy()
        mujoco.mj_integratePos(m, q, delta, 1.0)
        return programs["qacc"](params, q, qvel, ctrl)

    np.testing.assert_allclose(dq, _central_difference(integrated, np.zeros(m.nv)), rtol=0, atol=1e-7 * scale)


def test_parameter_gradients(hand):
    m, backend = hand
    params = backend.default_params()
    qpos, qvel, ctrl = _hand_state(m, False)
    weights = np.linspace(-1.0, 1.0, m.nv)

    def loss(p):
        return jnp.dot(backend.qacc(p, qpos, qvel, ctrl), weights)

    grad = jax.jit(jax.grad(loss))(params)
    loss_jit = jax.jit(loss)
    checks = [("body_mass", (1,)), ("body_mass", (3,)), ("dof_damping", (6,)), ("dof_damping", (9,)),
              ("dof_armature", (7,)), ("dof_armature", (11,)), ("body_inertia", (2, 1)), ("body_ipos", (4, 2)),
              ("body_inertia_offdiag", (3, 0))]
    for field, index in checks:
        base = np.asarray(getattr(params, field))

        def at(value, field=field, index=index, base=base):
            x = base.copy()
            x[index] = value
            return float(loss_jit(params._replace(**{field: jnp.asarray(x)})))

        eps = 1e-6
        fd = (at(base[index] + eps) - at(base[index] - eps)) / (2 * eps)
        assert abs(float(grad._asdict()[field][index]) - fd) <= 1e-6 * max(1.0, abs(fd)), (field, index)


def test_payload_equals_a_compiled_point_mass(hand):
    m, backend = hand
    mass, pos = 0.4, np.array([0.1, 0.2, -0.1])
    spec = mujoco.MjSpec.from_string(HAND_XML)
    body = spec.body("two").add_body(name="payload")
    body.ipos = pos
    body.mass = mass
    body.inertia = [1e-14] * 3
    body.explicitinertial = True
    judge = spec.compile()
    body_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "two")
    params = backend.with_payload(backend.default_params(), body_id, mass, pos)
    rng = np.random.default_rng(3)
    qpos, qvel, ctrl = _random_state(m, rng)
    d, mass_ref = _mujoco_forward(judge, qpos, qvel, ctrl)
    np.testing.assert_allclose(backend.mass_matrix(params, qpos), mass_ref, rtol=0, atol=1e-12)

    @jax.jit
    def loaded(w):
        return backend.qacc(backend.with_payload(backend.default_params(), body_id, w, pos), qpos, qvel, ctrl)

    np.testing.assert_allclose(loaded(mass), d.qacc, rtol=1e-11, atol=1e-9)
    # differentiable in the payload's mass
    g = jax.jit(jax.grad(lambda w: loaded(w)[7]))(mass)
    fd = (loaded(mass + 1e-6)[7] - loaded(mass - 1e-6)[7]) / 2e-6
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


REFUSALS = {
    "tendon": (
        '<tendon><fixed name="tnd"><joint joint="a" coef="1"/></fixed></tendon>',
        "tendon 'tnd'",
    ),
    "equality": ('<equality><joint name="eq1" joint1="a"/></equality>', "equality constraint 'eq1'"),
    "frictionloss": ("", "frictionloss of hinge joint 'b'"),
    "site transmission": ('<actuator><motor name="st" site="s"/></actuator>', "actuator 'st'"),
    "filter dynamics": ('<actuator><general name="flt" joint="a" dyntype="filter"/></actuator>', "actuator 'flt'"),
    "affine gain": ('<actuator><general name="ag" joint="a" gaintype="affine"/></actuator>', "actuator 'ag'"),
    "muscle bias": (
        '<actuator><general name="mb" joint="a" biastype="muscle" lengthrange="0 1" '
        'biasprm="0.75 1.05 -1 200 0.5 1.6 1.5 1.3 1.2"/></actuator>',
        "actuator 'mb'",
    ),
    "ball transmission": ('<actuator><motor name="bt" joint="c"/></actuator>', "actuator 'bt'"),
    "gravcomp": ("", "gravcomp of body 'g'"),
    "wind": ('<option wind="1 0 0"/>', "opt.wind"),
    "density": ('<option density="1.2"/>', "opt.density"),
    "ball stiffness": ("", "stiffness of ball joint 'c'"),
}


def _refusal_xml(case, extra):
    friction = ' frictionloss="0.1"' if case == "frictionloss" else ""
    gravcomp = ' gravcomp="1"' if case == "gravcomp" else ""
    stiffness = ' stiffness="1"' if case == "ball stiffness" else ""
    return f"""
<mujoco>
  {extra if extra.startswith("<option") else ""}
  <worldbody>
    <body name="g" pos="0 0 1"{gravcomp}>
      <joint name="a" type="hinge"/>
      <geom size=".1" mass="1"/>
      <site name="s"/>
      <body pos="0 0 -.3">
        <joint name="b" type="hinge"{friction}/>
        <geom size=".1" mass="1"/>
        <body pos="0 0 -.3">
          <joint name="c" type="ball"{stiffness}/>
          <geom size=".1" mass="1"/>
        </body>
      </body>
    </body>
  </worldbody>
  {"" if extra.startswith("<option") else extra}
</mujoco>"""


@pytest.mark.parametrize("case", list(REFUSALS))
def test_refuses_what_it_does_not_model(case):
    extra, element = REFUSALS[case]
    m = mujoco.MjModel.from_xml_string(_refusal_xml(case, extra))
    with pytest.raises(UnsupportedModel, match="use backend='mjx'") as info:
        RigidBackend.from_mjmodel(m)
    assert element in str(info.value)


def test_the_refusal_base_is_accepted_and_right_without_actuators():
    m = mujoco.MjModel.from_xml_string(_refusal_xml("", ""))
    backend = RigidBackend.from_mjmodel(m)
    qpos, qvel, ctrl = _random_state(m, np.random.default_rng(5))
    assert ctrl.shape == (0,)
    d, _ = _mujoco_forward(m, qpos, qvel, ctrl)
    np.testing.assert_allclose(backend.qacc(backend.default_params(), qpos, qvel, ctrl), d.qacc, rtol=1e-12, atol=1e-10)


def test_float32_runs_and_is_close_to_float64(hand, programs):
    m, backend = hand
    p64 = backend.default_params()
    p32 = backend.default_params(jnp.float32)
    assert all(x.dtype == jnp.float32 for x in p32)
    qpos, qvel, ctrl = _hand_state(m, False)
    a64 = np.asarray(programs["qacc"](p64, qpos, qvel, ctrl))
    f32 = (jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), jnp.asarray(ctrl, jnp.float32))
    a32 = programs["qacc"](p32, *f32)
    assert a32.dtype == jnp.float32
    np.testing.assert_allclose(a32, a64, rtol=0, atol=1e-4 * np.abs(a64).max())
    j32 = programs["jacfwd"](p32, *f32)
    j64 = programs["jacfwd"](p64, qpos, qvel, ctrl)
    for a, b in zip(j32, j64, strict=True):
        assert a.dtype == jnp.float32
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-3 * np.abs(b).max())
    k = backend.kinematics(p32, f32[0])
    assert isinstance(k, Kinematics) and k.xpos.dtype == jnp.float32


def test_vmap_over_states(hand, programs):
    m, backend = hand
    params = backend.default_params()
    rng = np.random.default_rng(4)
    states = [_random_state(m, rng) for _ in range(3)]
    qpos, qvel, ctrl = (np.stack(s) for s in zip(*states, strict=True))
    def value_and_jacobian(*args):
        a = backend.qacc(*args)
        return a, a

    batched = jax.jit(jax.vmap(jax.jacfwd(value_and_jacobian, argnums=1, has_aux=True), in_axes=(None, 0, 0, 0)))
    jac, value = batched(params, qpos, qvel, ctrl)
    assert jac.shape == (3, m.nv, m.nq)
    for i in range(3):
        np.testing.assert_allclose(value[i], programs["qacc"](params, qpos[i], qvel[i], ctrl[i]), rtol=1e-13,
                                   atol=1e-12)
        np.testing.assert_allclose(jac[i], programs["jacfwd"](params, qpos[i], qvel[i], ctrl[i])[0], rtol=1e-10,
                                   atol=1e-9)


def test_interface(hand):
    m, backend = hand
    params = backend.default_params()
    assert isinstance(params, RigidParams)
    assert params.body_mass.shape == (m.nbody,) and params.body_inertia.shape == (m.nbody, 3)
    assert params.dof_damping.shape == (m.nv,)
    qpos, qvel, ctrl = _hand_state(m, False)
    np.testing.assert_array_equal(
        backend.qacc(params, qpos, qvel, ctrl), backend.qacc(params, qpos, qvel, ctrl, diag=np.zeros(m.nv))
    )
    with pytest.raises(ValueError, match=r"qvel: expected shape \(12,\)"):
        backend.qacc(params, qpos, qvel[:3], ctrl)
    assert hash(backend) != hash(RigidBackend.from_mjmodel(m))  # hashed by identity


def test_float32_without_x64_in_a_fresh_process():
    """With JAX's default float32 (x64 off), the parameters, qacc, its jacfwd and the explicit
    derivatives are all float32 and finite."""
    import subprocess
    import sys

    code = f"""
import jax, mujoco, numpy as np
from jilqr.mujoco._rigid import RigidBackend
m = mujoco.MjModel.from_xml_string({HAND_XML!r})
be = RigidBackend.from_mjmodel(m)
p = be.default_params()
q, v, u = m.qpos0, np.ones(m.nv), np.full(m.nu, 0.1)
out = [p.body_mass, jax.jit(be.qacc)(p, q, v, u), jax.jit(jax.jacfwd(be.qacc, argnums=1))(p, q, v, u),
       *jax.jit(be.qacc_derivatives)(p, q, v, u)]
assert all(x.dtype == np.float32 and np.isfinite(x).all() for x in out), [x.dtype for x in out]
print("ok")
"""
    env = {**os.environ, "JAX_ENABLE_X64": "0"}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr[-2000:]
