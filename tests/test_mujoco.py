"""MuJoCo and URDF models (`jilqr.mujoco`) against independent judges: MuJoCo C's `mj_step`,
`mj_kinematics`, `mj_jacSite` and sensors on models nobody here wrote (gymnasium's and
dm_control's MJCF files, example-robot-data's URDFs), pinocchio's ABA on the same URDFs,
and the hand-written cart-pole and acrobot equations. Plus the loader's rules (contacts,
locked joints, meshes, notes) and its errors. MJX compiles slowly on the CPU: its programs
here are few and small."""

import copy
import os
import sysconfig

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import derivatives as jit_derivatives
from helpers import package_asset

mujoco = pytest.importorskip("mujoco")

import jilqr  # noqa: E402
import jilqr.mujoco as jm  # noqa: E402

BACKENDS = ["rigid", "mjx"]

# a free body (no contacts: contype 0) with a hinged arm, sites, and sensors
FREE_BODY = """
<mujoco model="free_body">
  <option timestep="0.01" integrator="Euler"/>
  <worldbody>
    <body name="box" pos="0 0 1">
      <freejoint/>
      <geom type="box" size="0.1 0.2 0.3" mass="1" contype="0" conaffinity="0"/>
      <site name="corner" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 -0.2"/>
      <body name="arm" pos="0.1 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.1" contype="0" conaffinity="0"/>
        <body name="ball" pos="0.3 0 0">
          <joint name="ball" type="ball" damping="0.05"/>
          <geom type="sphere" size="0.05" pos="0.05 0.02 0" mass="0.2" contype="0" conaffinity="0"/>
          <site name="tip" pos="0.1 0.0 0.02"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="hinge" gear="1" ctrlrange="-2 2" ctrllimited="true"/></actuator>
  <sensor>
    <framepos name="tippos" objtype="site" objname="tip"/>
    <framequat name="tipquat" objtype="site" objname="tip"/>
    <framezaxis name="z" objtype="body" objname="arm"/>
    <jointpos name="hingepos" joint="hinge"/>
    <jointvel name="hingevel" joint="hinge"/>
    <framelinvel name="tipvel" objtype="site" objname="tip"/>
    <frameangvel name="tipang" objtype="site" objname="tip"/>
    <framexaxis name="xb" objtype="xbody" objname="ball"/>
    <framepos name="bpos" objtype="body" objname="ball"/>
  </sensor>
</mujoco>
"""


def gym_asset(name):
    return package_asset("gymnasium", "envs", "mujoco", "assets", name)


def dm_asset(name):
    return package_asset("dm_control", "suite", name)


ROBOTS = os.path.join(sysconfig.get_paths()["purelib"], "cmeel.prefix", "share", "example-robot-data", "robots")


def robot_urdf(rel):
    path = os.path.join(ROBOTS, rel)
    if not os.path.exists(path):
        pytest.skip("example-robot-data is not installed")
    return path


def random_state(m, rng, scale=1.0):
    """A state inside the joint ranges (MuJoCo's limit forces act only outside them)."""
    d = mujoco.MjData(m)
    qpos = np.array(m.qpos0)
    for j in range(m.njnt):
        a, t = int(m.jnt_qposadr[j]), int(m.jnt_type[j])
        if t in (2, 3):
            lo, hi = (m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi))
            qpos[a] = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
        elif t == 1:
            q = rng.normal(size=4)
            qpos[a: a + 4] = q / np.linalg.norm(q)
        else:
            q = rng.normal(size=4)
            qpos[a: a + 7] = np.concatenate([rng.normal(size=3), q / np.linalg.norm(q)])
    d.qpos[:] = qpos
    d.qvel[:] = scale * rng.normal(size=m.nv)
    return d


@pytest.fixture(scope="module", params=[*BACKENDS, "mjx, its own kinematics"])
def free_body(request):
    if request.param == "mjx, its own kinematics":  # the task space through mjx.kinematics
        import dataclasses

        return dataclasses.replace(jm.load(FREE_BODY, backend="mjx"), kinematics_backend=None)
    return jm.load(FREE_BODY, backend=request.param)


def test_layout_bounds_params_and_repr(free_body):
    model = free_body
    assert (model.nq, model.nv, model.nu) == (12, 10, 1)
    M = model.manifold
    assert M.dim == 22 and M.tangent_dim == 20
    lo, hi = model.ctrl_bounds()
    np.testing.assert_array_equal(lo, [-2.0]) and np.testing.assert_array_equal(hi, [2.0])
    p = model.default_params()
    np.testing.assert_allclose(np.asarray(p.body_mass), np.asarray(model.mj_model.body_mass))
    with pytest.raises(ValueError, match="nq = 12 and qvel nv = 10"):
        model.state(np.zeros(7), np.zeros(7))
    with pytest.raises(ValueError, match="nq \\+ nv = 12 \\+ 10"):
        model.split(np.zeros(14))
    np.testing.assert_array_equal(np.asarray(model.state()), np.r_[model.mj_model.qpos0, np.zeros(10)])
    assert "free_body" in repr(model) and "integrator='Euler'" in repr(model)


def _rollout(model):
    """A jitted rollout of model.step over a sequence of inputs (one program per model)."""
    return jax.jit(lambda x0, U: jax.lax.scan(lambda x, u: (model.step(x, u),) * 2, x0, U)[1])


def _mj_rollout(m, d, U):
    xs = []
    for u in U:
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        xs.append(np.concatenate([d.qpos, d.qvel]))
    return np.array(xs)


def test_free_body_steps_equal_mujoco_c(free_body):
    """From a tumbling state, 20 stages against MuJoCo C's mj_step (Euler, with the ball's
    implicit damping)."""
    model = free_body
    m = model.mj_model
    d = random_state(m, np.random.default_rng(0))
    x0 = np.concatenate([d.qpos, d.qvel])
    U = np.sin(0.3 * np.arange(20))[:, None]
    X = np.asarray(_rollout(model)(jnp.asarray(x0), jnp.asarray(U)))
    ref = _mj_rollout(m, d, U)
    # measured: 2e-14
    np.testing.assert_allclose(X, ref, atol=1e-10)
    assert abs(np.linalg.norm(X[-1, 3:7]) - 1) < 1e-13


# models nobody here wrote, as MuJoCo's users find them on PyPI
EXTERNAL = [("gymnasium", "reacher.xml"), ("gymnasium", "inverted_double_pendulum.xml"),
            ("dm_control", "acrobot.xml"), ("dm_control", "cartpole.xml")]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("source,file", EXTERNAL)
def test_external_models_step_like_mj_step(source, file, backend):
    """100 steps of the model's own integrator (RK4 in all four) against mj_step, from the
    model's initial state with random inputs: equal to 1e-10."""
    path = gym_asset(file) if source == "gymnasium" else dm_asset(file)
    model = jm.load(path, backend=backend)
    m = model.mj_model
    assert model.integrator == "RK4"
    if source == "dm_control":  # <flag energy="enable"/>: set aside with a note
        assert any("energy" in n for n in model.notes)
    d = mujoco.MjData(m)
    x0 = np.concatenate([d.qpos, d.qvel])
    U = np.random.default_rng(1).uniform(-1, 1, (100, m.nu))
    X = np.asarray(_rollout(model)(jnp.asarray(x0), jnp.asarray(U)))
    ref = _mj_rollout(m, d, U)
    # measured: 3e-15 to 2e-14
    np.testing.assert_allclose(X, ref, atol=1e-10, rtol=0)


# ------------------------------------------------------------------------ URDF robots


def _pinocchio_euler(red, h, q, v, u):
    """MuJoCo's Euler step with implicit damping, written with pinocchio: the ABA of
    (M + h D) qacc = u - D v (armature h D), then v += h qacc, q += h v."""
    pin = pytest.importorskip("pinocchio")
    r2 = red.copy()
    r2.armature = h * red.damping + red.armature
    qacc = pin.aba(r2, r2.createData(), q, v, u - red.damping * v)
    v1 = v + h * qacc
    return pin.integrate(red, q, h * v1), v1


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("robot,locked", [
    ("panda_description/urdf/panda.urdf", {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}),
    ("ur_description/urdf/ur5_robot.urdf", {}),
])
def test_urdf_robots_equal_pinocchio(robot, locked, backend):
    """example-robot-data's URDFs in one call (meshes dropped, fingers locked): the steps
    equal pinocchio's ABA on the same URDF reduced by the same locked joints (pinocchio's
    buildReducedModel), the damping implicit as MuJoCo's Euler has it."""
    pin = pytest.importorskip("pinocchio")
    path = robot_urdf(robot)
    model = jm.load(path, locked=locked, meshes=False, backend=backend)
    assert model.nu == model.nv == 7 - (robot.startswith("ur") and 1)
    pm = pin.buildModelFromUrdf(path)
    lock_ids = [pm.getJointId(j) for j in locked]
    qref = pin.neutral(pm)
    for j, val in locked.items():
        qref[pm.joints[pm.getJointId(j)].idx_q] = val
    red = pin.buildReducedModel(pm, lock_ids, qref) if lock_ids else pm
    assert red.nq == model.nq
    step = jax.jit(model.step)
    h = float(model.mj_model.opt.timestep)
    rng = np.random.default_rng(2)
    for _ in range(3):
        d = random_state(model.mj_model, rng)
        q, v = np.array(d.qpos), np.array(d.qvel)
        lo, hi = model.ctrl_bounds()
        u = rng.uniform(np.maximum(lo, -20), np.minimum(hi, 20))
        x1 = np.asarray(step(jnp.asarray(np.r_[q, v]), jnp.asarray(u)))
        q1, v1 = _pinocchio_euler(red, h, q, v, u)
        # measured: 1e-14 (Panda), 4e-15 (UR5)
        np.testing.assert_allclose(x1, np.r_[q1, v1], atol=1e-10)


def test_urdf_notes_motors_mimic_and_meshes():
    """A URDF gets motors from its effort limits; its <mimic> is reported (not constrained);
    package:// meshes resolve, and the formats MuJoCo cannot read are dropped with a note."""
    path = robot_urdf("panda_description/urdf/panda.urdf")
    model = jm.load(path, backend="mjx")
    m = model.mj_model
    assert m.nu == 9 and m.neq == 0
    np.testing.assert_array_equal(m.actuator_ctrlrange[:, 1], [87, 87, 87, 87, 12, 12, 12, 100, 100])
    assert model.mimic == (("panda_finger_joint2", "panda_finger_joint1"),)
    assert any("mimics" in n for n in model.notes)
    assert any("does not read" in n for n in model.notes)  # the .dae visuals
    assert m.nmesh > 0  # the .stl collision meshes were found through package://
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "panda_hand") > 0  # static bodies kept


# ------------------------------------------------------------------------ task space


@pytest.fixture(scope="module")
def task_space_fns(free_body):
    model = free_body

    @jax.jit
    def fns(x):
        out = {"frames": {}}
        for kind, name in (("site", "corner"), ("site", "tip"), ("body", "arm"), ("body", "ball")):
            pos = getattr(model, f"{kind}_position")(x, name)
            rot = getattr(model, f"{kind}_rotation")(x, name)
            quat = getattr(model, f"{kind}_quaternion")(x, name)
            jac = getattr(model, f"{kind}_jacobian")(x, name)
            out["frames"][kind + ":" + name] = (pos, rot, quat, jac)
        out["sensors"] = [model.sensor(x, n) for n in ("tipquat", "z", "hingepos", "hingevel", "tipvel", "tipang", "xb", "bpos")]
        out["sensor0"] = model.sensor(x, "tippos")
        return out

    return fns


def test_task_space_equals_mujoco_c(free_body, task_space_fns):
    """Site and body positions, rotations, quaternions and Jacobians against MuJoCo C's
    mj_kinematics, mj_jacSite and mj_jacBody; the sensors against MuJoCo's sensordata."""
    model = free_body
    m = model.mj_model
    for seed in range(2):
        d = random_state(m, np.random.default_rng(10 + seed))
        mujoco.mj_forward(m, d)
        x = jnp.asarray(np.concatenate([d.qpos, d.qvel]))
        out = task_space_fns(x)
        for key, (pos, rot, quat, (jp, jr)) in out["frames"].items():
            kind, name = key.split(":")
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE if kind == "site" else mujoco.mjtObj.mjOBJ_BODY, name)
            ref_pos = d.site_xpos[i] if kind == "site" else d.xpos[i]
            ref_rot = (d.site_xmat[i] if kind == "site" else d.xmat[i]).reshape(3, 3)
            jp_ref, jr_ref = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            (mujoco.mj_jacSite if kind == "site" else mujoco.mj_jacBody)(m, d, jp_ref, jr_ref, i)
            np.testing.assert_allclose(np.asarray(pos), ref_pos, atol=1e-12)
            np.testing.assert_allclose(np.asarray(rot), ref_rot, atol=1e-12)
            ref_quat = np.zeros(4)
            mujoco.mju_mat2Quat(ref_quat, ref_rot.ravel())
            ref_quat *= np.sign(ref_quat[0])
            np.testing.assert_allclose(np.asarray(quat), ref_quat, atol=1e-12)
            np.testing.assert_allclose(np.asarray(jp), jp_ref, atol=1e-12)
            np.testing.assert_allclose(np.asarray(jr), jr_ref, atol=1e-12)
        # sensors: framepos, framequat (sign-fixed), framezaxis, jointpos, jointvel, framelinvel, frameangvel
        sd = d.sensordata
        q_ref = sd[3:7] * np.sign(sd[3])
        got = out["sensors"]
        np.testing.assert_allclose(np.asarray(out["sensor0"]), sd[0:3], atol=1e-12)
        np.testing.assert_allclose(np.asarray(got[0]), q_ref, atol=1e-12)
        np.testing.assert_allclose(np.concatenate([np.ravel(g) for g in got[1:]]), sd[7:], atol=1e-12)


def test_unknown_names_list_the_names(free_body):
    x = free_body.state()
    with pytest.raises(ValueError, match=r"no site named 'nose'; its sites are \['corner', 'tip'\]"):
        free_body.site_position(x, "nose")
    with pytest.raises(ValueError, match=r"no body named 'hand'; its bodies are \['world', 'box', 'arm', 'ball'\]"):
        free_body.body_jacobian(x, "hand")
    with pytest.raises(ValueError, match="no sensor named"):
        free_body.sensor(x, "nothing")


def test_joint_limits_and_gravity_compensation():
    model = jm.load(robot_urdf("panda_description/urdf/panda.urdf"),
                    locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}, meshes=False, backend="mjx")
    g = model.joint_limits()
    m = model.mj_model
    x = model.state(np.mean(m.jnt_range, axis=1))
    gx = np.asarray(g(x, None, None))
    half = np.diff(m.jnt_range, axis=1)[:, 0] / 2
    np.testing.assert_allclose(gx, -np.r_[half, half], atol=1e-12)
    x_out = x.at[3].set(m.jnt_range[3, 1] + 0.1)
    assert np.asarray(g(x_out, None, None))[7 + 3] == pytest.approx(0.1)
    # gravity compensation: the arm at rest stays at rest (MuJoCo C's qacc with those torques)
    u = np.asarray(jax.jit(model.gravity_compensation)(x))
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(x[:7])
    d.ctrl[:] = u
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qacc, 0, atol=1e-8)
    with pytest.raises(ValueError, match="no limited hinge or slide joint"):
        jm.load(FREE_BODY, backend="mjx").joint_limits()


# ------------------------------------------------------------------------ the loader's rules


TWO_BOXES = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" {floor}/>
    <body name="a" pos="0 0 1">
      <joint name="a" type="slide" axis="0 0 1"/>
      <geom name="ga" type="box" size="0.1 0.1 0.1" mass="1" {geom}/>
      <body name="b" pos="0 0 0.3">
        <joint name="b" type="hinge" axis="0 1 0"/>
        <geom name="gb" type="box" size="0.1 0.1 0.1" mass="1" {geom}/>
      </body>
    </body>
  </worldbody>
  {extra}
  <actuator><motor joint="a"/></actuator>
</mujoco>
"""


@pytest.mark.parametrize("floor,geom,extra,expected", [
    ("", "", "", [("floor", "ga"), ("floor", "gb")]),  # defaults: everything collides, b's parent is filtered
    ('contype="0" conaffinity="0"', 'contype="0" conaffinity="0"', "", []),  # the reacher's case
    ('contype="1" conaffinity="0"', 'contype="0" conaffinity="1"', "", [("floor", "ga"), ("floor", "gb")]),  # AND
    ('contype="2" conaffinity="0"', 'contype="0" conaffinity="1"', "", []),  # no common bit
    ("", "", '<contact><exclude body1="world" body2="a"/></contact>', [("floor", "gb")]),
    ('contype="0" conaffinity="0"', 'contype="0" conaffinity="0"', '<contact><pair geom1="ga" geom2="gb"/></contact>',
     [("ga", "gb")]),  # an explicit pair always counts
    ("", "", '<option><flag contact="disable"/></option>', []),
])
def test_contact_pair_rule(floor, geom, extra, expected):
    m = mujoco.MjModel.from_xml_string(TWO_BOXES.format(floor=floor, geom=geom, extra=extra))
    assert sorted(jm.contact_pairs(m)) == sorted(expected)


def test_reacher_has_no_contact_note():
    model = jm.load(gym_asset("reacher.xml"), backend="mjx")
    assert not any("can touch" in n for n in model.notes)


def test_locked_joint_equals_the_fixed_model():
    """Locking the hinge of FREE_BODY at 0.4 rad gives the model whose arm is welded at
    that angle (written by hand as MJCF: same mass matrix and accelerations in MuJoCo C)."""
    xml = FREE_BODY.replace('<motor joint="hinge" gear="1" ctrlrange="-2 2" ctrllimited="true"/>',
                            '<motor joint="ball" gear="1 0 0 0 0 0"/>')
    xml = xml.replace('<jointpos name="hingepos" joint="hinge"/>', "").replace(
        '<jointvel name="hingevel" joint="hinge"/>', "")
    locked = jm.load(xml, locked={"hinge": 0.4}, backend="mjx")
    c, s = np.cos(0.2), np.sin(0.2)
    fixed = xml.replace('<body name="arm" pos="0.1 0 0">', f'<body name="arm" pos="0.1 0 0" quat="{c} 0 {s} 0">')
    fixed = fixed.replace('<joint name="hinge" type="hinge" axis="0 1 0"/>', "")
    ref = mujoco.MjModel.from_xml_string(fixed)
    m = locked.mj_model
    assert (m.nq, m.nv) == (ref.nq, ref.nv) == (11, 9)
    rng = np.random.default_rng(5)
    d1, d2 = random_state(m, rng), mujoco.MjData(ref)
    d2.qpos[:], d2.qvel[:] = d1.qpos, d1.qvel
    for mm, dd in ((m, d1), (ref, d2)):
        dd.ctrl[:] = 0.3
        mujoco.mj_forward(mm, dd)
    np.testing.assert_allclose(d1.qacc, d2.qacc, atol=1e-12)
    np.testing.assert_allclose(d1.site_xpos, d2.site_xpos, atol=1e-12)
    assert any("locked" in n for n in locked.notes)


def test_sources_spec_and_mjmodel():
    spec = mujoco.MjSpec.from_string(FREE_BODY)
    a = jm.load(spec, backend="mjx")
    b = jm.load(mujoco.MjModel.from_xml_string(FREE_BODY), backend="mjx")
    assert a.nq == b.nq == 12 and b.name == "<MjModel>"
    # a compiled model is copied: its energy flag is set aside in jilqr's copy, not in the caller's
    src = mujoco.MjModel.from_xml_path(dm_asset("acrobot.xml"))
    flags = int(src.opt.enableflags)
    c = jm.load(src, timestep=0.02)
    assert flags & int(mujoco.mjtEnableBit.mjENBL_ENERGY) and int(src.opt.enableflags) == flags
    assert src.opt.timestep == 0.01 and c.dt == 0.02 and any("energy" in n for n in c.notes)


def test_clear_errors(tmp_path):
    with pytest.raises(jm.ModelError, match="does not load"):
        jm.load("<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody></mujoco>")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body>")
    with pytest.raises(jm.ModelError, match="bad.xml does not load"):
        jm.load(str(bad))
    with pytest.raises(FileNotFoundError, match="no model file"):
        jm.load(str(tmp_path / "missing.xml"))
    with pytest.raises(jm.ModelError, match="no actuator"):
        jm.load("<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1' mass='1'/></body></worldbody></mujoco>")
    with pytest.raises(jm.ModelError, match="locked= names the joint 'elbow'.*its joints are"):
        jm.load(FREE_BODY, locked={"elbow": 0.0})
    with pytest.raises(jm.ModelError, match="integrator=\"implicit\""):
        jm.load(FREE_BODY.replace('integrator="Euler"', 'integrator="implicit"'))
    with pytest.raises(jm.ModelError, match="internal states"):
        jm.load(FREE_BODY.replace('<motor joint="hinge" gear="1" ctrlrange="-2 2" ctrllimited="true"/>',
                                  '<position joint="hinge" kp="1" timeconst="0.1"/>'))
    with pytest.raises(ValueError, match="backend must be"):
        jm.load(FREE_BODY, backend="pinocchio")
    with pytest.raises(ValueError, match="'autodiff' or 'fd'"):
        jm.load(FREE_BODY, backend="mjx").problem(lambda x, u, p: 0.0, lambda x, p: 0.0, derivatives="central")
    with pytest.raises(jm.ModelError, match="meshes=False"):
        jm.load('<mujoco><asset><mesh name="m" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset><worldbody><body>'
                '<joint type="hinge"/><geom type="mesh" mesh="m"/></body></worldbody><actuator><motor joint="" '
                '/></actuator></mujoco>'.replace('<joint type="hinge"/>', '<joint name="j" type="hinge"/>')
                .replace('joint=""', 'joint="j"'), meshes=False)
    assert not hasattr(jilqr, "mjx")  # one import path per name (0.3.0)


# ------------------------------------------------------------------------ derivatives, MPC


def test_jacobian_at_rest_turns_the_body(free_body):
    """At rest, the quaternion's tangent block depends on the angular velocity: (dt) I in
    local coordinates (MJX's own integration gives zero here)."""
    model = free_body
    prob = model.problem(lambda x, u, p: jnp.sum(u * u), lambda x, p: 0.0)
    x0 = model.state()
    X = jnp.stack([x0, model.step(x0, jnp.zeros(1))])
    d = jit_derivatives(prob, X, jnp.zeros((1, 1)), None)
    # tangent: [position 3, rotation 3, hinge 1, ball 3, velocities 10]
    block = np.asarray(d.f_z[0][3:6, 10 + 3:10 + 6])
    np.testing.assert_allclose(block, 0.01 * np.eye(3), atol=1e-12)


@pytest.mark.slow  # an MJX closed loop: half a minute to compile on an idle CPU, minutes under load
def test_mjcf_cartpole_swings_up_under_mpc_with_mujoco_c_as_the_plant():
    """The MJCF cart-pole (two MuJoCo steps per stage), jilqr's cart-pole costs, swings up
    under jilqr.mpc.run with MuJoCo C as the plant (model.plant()): the logged states are
    MuJoCo C's own trajectory under the logged inputs."""
    from jilqr.systems import cartpole as C

    m = jm.load(jm.CARTPOLE_XML, substeps=2, backend="mjx")
    P = C.default_params(jnp.float64)
    s = C.SYSTEM
    prob = m.problem(lambda x, u, p: C.running_cost(x, u, P), lambda x, p: C.final_cost(x, P))
    opts = jilqr.mpc.MPCOptions(goal_error=lambda x, p: s.goal_error(x, P), goal_tol=s.goal_tol,
                                max_steps=s.mpc.max_steps)
    plant = m.plant()
    r = jilqr.mpc.run(prob, jnp.zeros(4), s.initial_inputs(s.mpc.horizon, P), None, options=opts, plant=plant)
    assert bool(r.reached)
    assert plant.simulation.steps >= int(r.steps) and plant.realtime_factor > 0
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
    """`jilqr.mujoco.ACROBOT_XML` through MuJoCo C against eq. 12 (`jilqr.systems.acrobot`)
    with Table 1's numbers, at random states and torques: MuJoCo's composite-rigid-body
    dynamics is the independent judge of the hand-written closed form."""
    from jilqr.systems import acrobot

    P = acrobot.model_params(jnp.float64)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, u = rng.normal(size=4) * [3, 3, 2, 2], rng.normal(size=1)
        _, qacc = _mujoco_accelerations(jm.ACROBOT_XML, x, u)
        # measured: 1.2e-14 at most
        np.testing.assert_allclose(np.asarray(acrobot.accelerations(jnp.asarray(x), jnp.asarray(u), P)), qacc,
                                   rtol=1e-12, atol=1e-12)


def test_mjcf_cartpole_accelerations_equal_the_hand_written_equations():
    """`jilqr.mujoco.CARTPOLE_XML` through MuJoCo C against `jilqr.systems.cartpole`'s ODE
    with the MJCF's own numbers (masses, the pole's centre of mass and inertia, g = 9.81),
    with the hinge angle's sign flipped (the MJCF's hinge turns about +y)."""
    from jilqr.systems import cartpole

    P = cartpole.default_params(jnp.float64)
    flip = np.array([1.0, -1.0, 1.0, -1.0])
    rng = np.random.default_rng(4)
    for _ in range(5):
        x, u = rng.normal(size=4) * [1, 3, 2, 2], rng.normal(size=1)
        m, qacc = _mujoco_accelerations(jm.CARTPOLE_XML, x, u)
        mp = P.model._replace(m_c=m.body_mass[1], m_p=m.body_mass[2], l=-m.body_ipos[2][2],
                              I=m.body_inertia[2][1], g=-m.opt.gravity[2])
        hw = cartpole.continuous_dynamics(jnp.asarray(flip * x), jnp.asarray(u), P._replace(model=mp))
        np.testing.assert_allclose(flip[2:] * np.asarray(hw)[2:], qacc, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------ the reacher, solved


def test_a_control_on_its_bound_keeps_its_derivative():
    """MuJoCo clamps ctrl to ctrlrange; the model's derivative at a control exactly on its
    bound is the one inside (a tie-splitting clip would halve it), zero outside. Judge:
    one-sided finite differences from inside."""
    model = jm.load(gym_asset("reacher.xml"))
    x = model.state()
    jac = jax.jit(jax.jacfwd(model.step, argnums=1))
    step = jax.jit(model.step)
    h = 1e-6
    fd = (np.asarray(step(x, jnp.array([1.0, 0.0]))) - np.asarray(step(x, jnp.array([1.0 - h, 0.0])))) / h
    np.testing.assert_allclose(np.asarray(jac(x, jnp.array([1.0, 0.0])))[:, 0], fd, atol=1e-5)
    assert np.all(np.asarray(jac(x, jnp.array([1.1, 0.0])))[:, 0] == 0)


@pytest.mark.parametrize("backend", ["rigid", pytest.param("mjx", marks=pytest.mark.slow)])
def test_reacher_plan_replayed_in_mujoco_c_reaches_its_target(backend):
    """gymnasium's reacher with a cost on its fingertip written with the task-space helpers,
    solved with its ctrlrange as bounds: the status is converged, and the plan replayed in
    MuJoCo C (mj_step, RK4) brings the fingertip to the target to 1e-4."""
    model = jm.load(gym_asset("reacher.xml"), backend=backend)
    target = jnp.array([0.15, 0.1])

    def tip(x):
        return model.body_position(x, "fingertip")[:2]

    def running(x, u, p):
        return jnp.sum((tip(x) - target) ** 2) + 1e-4 * jnp.sum(u * u)

    def final(x, p):
        return 1000 * jnp.sum((tip(x) - target) ** 2) + 0.1 * jnp.sum(x[4:6] ** 2)

    x0 = model.state(np.r_[0, 0, target])
    sol = jax.jit(lambda x0: jilqr.solve(model.problem(running, final), x0, jnp.zeros((50, 2)), None,
                                         bounds=model.ctrl_bounds()))(x0)
    assert sol.status_name == "converged"
    m = model.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(x0[: m.nq])
    for u in np.asarray(sol.U):
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
    mujoco.mj_kinematics(m, d)
    tip_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "fingertip")
    # measured: 2e-8 (rigid)
    assert np.linalg.norm(d.xpos[tip_id][:2] - np.asarray(target)) < 1e-4


def test_a_time_varying_problem_tracks_a_path_indexed_by_t():
    """`Model.problem(..., time_varying=True)`: the fingertip follows a reference indexed by
    the absolute stage t, solved from t0 = 3. Judge: the solution's cost recomputed from
    MuJoCo C (mj_step of its U, the fingertip from mj_kinematics) with the reference at
    t0 + i, and the states equal to that replay."""
    model = jm.load(gym_asset("reacher.xml"))
    N, t0 = 20, 3
    s = np.arange(N + t0 + 1) / 20.0
    ref = jnp.asarray(np.stack([0.1 + 0.05 * np.cos(s), 0.05 * np.sin(s)], axis=1))

    def running(x, u, t, p):
        return jnp.sum((model.body_position(x, "fingertip")[:2] - ref[t]) ** 2) + 1e-3 * jnp.sum(u * u)

    def final(x, t, p):
        return 10 * jnp.sum((model.body_position(x, "fingertip")[:2] - ref[t]) ** 2)

    problem = model.problem(running, final, time_varying=True)
    x0 = model.state()
    sol = jax.jit(lambda x0: jilqr.solve(problem, x0, jnp.zeros((N, 2)), None, bounds=model.ctrl_bounds(),
                                         t0=t0))(x0)
    assert sol.status_name == "converged"
    m = model.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(x0[: m.nq])
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "fingertip")
    U = np.asarray(sol.U)
    cost, states = 0.0, [np.asarray(x0)]
    for i in range(N):
        mujoco.mj_kinematics(m, d)
        cost += np.sum((d.xpos[tip][:2] - np.asarray(ref[t0 + i])) ** 2) + 1e-3 * np.sum(U[i] ** 2)
        d.ctrl[:] = U[i]
        mujoco.mj_step(m, d)
        states.append(np.concatenate([d.qpos, d.qvel]))
    mujoco.mj_kinematics(m, d)
    cost += 10 * np.sum((d.xpos[tip][:2] - np.asarray(ref[t0 + N])) ** 2)
    np.testing.assert_allclose(np.asarray(sol.X), np.array(states)[:, : m.nq + m.nv], atol=1e-9)
    np.testing.assert_allclose(float(sol.cost), cost, rtol=1e-10)

    # under MPC with MuJoCo C as the plant (each step solves from t0 = s): the measured states
    # are MuJoCo C's replay of the applied inputs
    run = jilqr.mpc.run(problem, x0, sol.U[:10], None, options=jilqr.mpc.MPCOptions(max_steps=5),
                        plant=model.plant(), bounds=model.ctrl_bounds())
    assert int(run.steps) == 5
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(x0[: m.nq])
    for i, u in enumerate(np.asarray(run.log.u[:5])):
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        np.testing.assert_allclose(np.asarray(run.log.x[i + 1]), np.concatenate([d.qpos, d.qvel]), atol=1e-12)


def test_a_solve_with_every_input_on_its_bound_converges():
    """The reacher pulled toward a target it can reach only with all inputs saturated,
    without a control cost: the box QP clamps every input, the step is zero, and more
    regularization cannot help. That is convergence, not `regularization_limit` (which it
    reported before the flat-model retry). Judge: the single-shooting gradient of the cost by
    autodiff pushes every input outward, against its bound."""
    model = jm.load(gym_asset("reacher.xml"))
    target = jnp.array([-0.0402, 0.1342])

    def running(x, u, p):
        return 10 * jnp.sum((model.body_position(x, "fingertip")[:2] - target) ** 2)

    def final(x, p):
        return 1000 * jnp.sum((model.body_position(x, "fingertip")[:2] - target) ** 2)

    problem = model.problem(running, final)
    x0 = model.state(np.r_[0, 0, target])
    sol = jax.jit(lambda x0: jilqr.solve(problem, x0, jnp.zeros((50, 2)), None, bounds=model.ctrl_bounds()))(x0)
    assert sol.status_name == "converged"

    def cost(U):
        def stage(x, u):
            return model.step(x, u), running(x, u, None)
        xN, c = jax.lax.scan(stage, x0, U)
        return jnp.sum(c) + final(xN, None)

    g = np.asarray(jax.jit(jax.grad(cost))(sol.U))
    U = np.asarray(sol.U)
    lo, hi = model.ctrl_bounds()
    on_bound = (U == lo) | (U == hi)
    assert on_bound.mean() > 0.9
    # at a bound, the gradient points out of the box (or vanishes)
    assert np.all(np.where(U == hi, g <= 1e-9, True)) and np.all(np.where(U == lo, g >= -1e-9, True))


def test_mujoco_c_plant_in_a_short_closed_loop_and_not_under_vmap():
    """model.plant() in jilqr.mpc.run: each step applies its input once to MuJoCo C, and the
    logged states are MuJoCo C's own trajectory under the logged inputs (replayed here on a
    fresh MjData); under vmap it says it is not batched."""
    from jilqr.systems import cartpole as C

    m = jm.load(jm.CARTPOLE_XML, substeps=2)
    P = C.default_params(jnp.float64)
    prob = m.problem(lambda x, u, p: C.running_cost(x, u, P), lambda x, p: C.final_cost(x, P))
    plant = m.plant()
    opts = jilqr.mpc.MPCOptions(max_steps=5)
    r = jilqr.mpc.run(prob, jnp.zeros(4), jnp.zeros((20, 1)), None, options=opts, plant=plant)
    assert int(r.steps) == 5 and plant.simulation.steps == 5 and plant.realtime_factor > 0
    data = mujoco.MjData(m.mj_model)
    for i in range(5):
        data.ctrl[:] = np.asarray(r.log.u[i])
        mujoco.mj_step(m.mj_model, data)
        mujoco.mj_step(m.mj_model, data)
        np.testing.assert_allclose(np.concatenate([data.qpos, data.qvel]), np.asarray(r.log.x[i + 1]), atol=1e-12)
    with pytest.raises(NotImplementedError, match="MuJoCoPlant is not batched"):
        jax.vmap(lambda x: plant.dynamics(x, jnp.zeros(1)))(jnp.zeros((2, 4)))


IMPLICITFAST = """
<mujoco model="servo_arm">
  <option timestep="0.01" integrator="implicitfast"/>
  <worldbody>
    <body name="upper">
      <joint name="shoulder" type="hinge" axis="0 1 0" damping="0.3" armature="0.02"/>
      <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.03" mass="1" contype="0" conaffinity="0"/>
      <body name="lower" pos="0.4 0 0">
        <joint name="elbow" type="hinge" axis="0 1 0" damping="0.1" stiffness="2" springref="0.3"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.5" contype="0" conaffinity="0"/>
        <body name="slider" pos="0.3 0 0">
          <joint name="slide" type="slide" axis="1 0 0" damping="1"/>
          <geom type="sphere" size="0.04" mass="0.2" contype="0" conaffinity="0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="shoulder" gear="2" ctrlrange="-5 5"/>
    <position joint="elbow" kp="20" kv="3"/>
    <velocity joint="slide" kv="4"/>
  </actuator>
</mujoco>
"""


@pytest.mark.parametrize("backend", BACKENDS)
def test_implicitfast_with_servos_steps_like_mj_step(backend):
    """implicitfast (damping and the servos' velocity gains in the implicit velocity step),
    with armature, a spring, a position and a velocity servo: 100 steps against mj_step."""
    model = jm.load(IMPLICITFAST, backend=backend)
    assert model.integrator == "implicitfast"
    m = model.mj_model
    d = random_state(m, np.random.default_rng(7))
    x0 = np.concatenate([d.qpos, d.qvel])
    U = np.random.default_rng(8).uniform(-1, 1, (100, m.nu))
    X = np.asarray(_rollout(model)(jnp.asarray(x0), jnp.asarray(U)))
    np.testing.assert_allclose(X, _mj_rollout(m, d, U), atol=1e-10, rtol=0)


def test_gauss_newton_square_has_the_gauss_newton_hessian(free_body):
    """`jilqr.costs.gauss_newton` of a site's distance to a target: the value and gradient
    are the plain square's, the Hessian is J^T J with J from MuJoCo C's own Jacobian
    (mj_jacSite, in the tangent space of the joints) and not the plain square's (which
    carries the kinematics' curvature)."""
    model = free_body
    m = model.mj_model
    d = random_state(m, np.random.default_rng(21))
    mujoco.mj_forward(m, d)
    x = jnp.asarray(np.concatenate([d.qpos, d.qvel]))
    target = jnp.array([0.2, -0.1, 1.1])
    M = model.manifold

    def residual(dx):  # in the tangent space at x, where MuJoCo's Jacobians live
        return model.site_position(M.retract(x, dx), "tip") - target

    gn = jilqr.costs.gauss_newton(residual)
    plain = lambda dx: 0.5 * jnp.sum(residual(dx) ** 2)  # noqa: E731
    zero = jnp.zeros(M.tangent_dim)
    jp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, None, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip"))
    J = np.concatenate([jp, np.zeros((3, m.nv))], axis=1)  # positions move with the qpos tangent only
    H = np.asarray(jax.jit(jax.hessian(gn))(zero))
    np.testing.assert_allclose(H, J.T @ J, atol=1e-12)
    assert np.abs(np.asarray(jax.jit(jax.hessian(plain))(zero)) - J.T @ J).max() > 1e-3
    np.testing.assert_allclose(float(gn(zero)), float(plain(zero)), rtol=1e-15)
    np.testing.assert_allclose(np.asarray(jax.grad(gn)(zero)), np.asarray(jax.grad(plain)(zero)), atol=1e-14)


@pytest.mark.parametrize("rows", [2, 9])
def test_gauss_newton_of_several_arguments(rows):
    """`jilqr.costs.gauss_newton` of a residual of (x, u), shorter than its arguments (the
    Jacobian by reverse mode) and longer (forward mode): the Hessian in (x, u) is J^T J with
    J from central differences, the value and gradient the plain square's."""
    rng = np.random.default_rng(rows)
    A = jnp.asarray(rng.normal(size=(rows, 3)))
    B = jnp.asarray(rng.normal(size=(rows, 2)))

    def residual(x, u):
        return jnp.sin(A @ x) * jnp.cos(B @ u) + A @ x

    gn = jilqr.costs.gauss_newton(residual)
    x, u = jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=2))
    z = np.concatenate([x, u])
    h = 1e-6
    J = np.stack([(np.asarray(residual(*np.split(z + h * e, [3]))) - np.asarray(residual(*np.split(z - h * e, [3]))))
                  / (2 * h) for e in np.eye(5)], axis=1)
    cost = lambda z: gn(z[:3], z[3:])  # noqa: E731
    np.testing.assert_allclose(np.asarray(jax.hessian(cost)(jnp.asarray(z))), J.T @ J, atol=1e-8)
    plain = lambda z: 0.5 * jnp.sum(residual(z[:3], z[3:]) ** 2)  # noqa: E731
    np.testing.assert_allclose(np.asarray(jax.grad(cost)(jnp.asarray(z))), np.asarray(jax.grad(plain)(jnp.asarray(z))),
                               atol=1e-14)
    np.testing.assert_allclose(float(cost(jnp.asarray(z))), float(plain(jnp.asarray(z))), rtol=1e-15)


UNDAMPED = IMPLICITFAST.replace('integrator="implicitfast"', 'integrator="Euler"').replace(
    ' damping="0.3"', "").replace(' damping="0.1"', "").replace(' damping="1"', "")


@pytest.mark.parametrize("backend", BACKENDS)
def test_damping_given_in_params_is_implicit_like_mujocos(backend):
    """A model without damping, given damping through `params`: MuJoCo's Euler decides on
    implicit damping from the damping it steps with, so the judge is mj_step on the model
    with that damping written into it (50 steps). With the damping of the loaded model
    deciding instead, the step is explicit and misses by far more than 1e-10."""
    model = jm.load(UNDAMPED, backend=backend)
    assert not np.any(model.mj_model.dof_damping > 0)
    damping = np.array([0.3, 0.1, 1.0])
    params = model.default_params()._replace(dof_damping=jnp.asarray(damping))
    m = copy.deepcopy(model.mj_model)
    m.dof_damping[:] = damping
    d = random_state(m, np.random.default_rng(9))
    x0 = np.concatenate([d.qpos, d.qvel])
    U = np.random.default_rng(10).uniform(-1, 1, (50, m.nu))
    run = jax.jit(lambda x0, U, p: jax.lax.scan(lambda x, u: (model.step(x, u, p),) * 2, x0, U)[1])
    X = np.asarray(run(jnp.asarray(x0), jnp.asarray(U), params))
    np.testing.assert_allclose(X, _mj_rollout(m, d, U), atol=1e-10, rtol=0)
    # without damping in params the step is MuJoCo's explicit Euler on the undamped model
    d0 = random_state(model.mj_model, np.random.default_rng(9))
    X0 = np.asarray(run(jnp.asarray(x0), jnp.asarray(U), model.default_params()))
    np.testing.assert_allclose(X0, _mj_rollout(model.mj_model, d0, U), atol=1e-10, rtol=0)


@pytest.mark.slow
def test_panda_reach_with_joint_ranges_and_an_obstacle_in_float32():
    """The 7-DoF arm with its joint ranges, a sphere its elbow stays out of and its torque
    limits, in float32 (the GPU default): its dual residual's round-off floor (1.3e-5) sits
    above float32's tol (100 eps), and it ended at regularization_limit after 49 iterations
    until a failed line search at an acceptable point counted as convergence. The reference:
    the float64 solve of the same problem, which float32's tol allows to about 2e-3."""
    model = jm.load(robot_urdf("panda_description/urdf/panda.urdf"),
                    locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}, meshes=False, timestep=0.01)
    limits = model.joint_limits()

    def build(dtype):
        x0 = jnp.concatenate([jnp.asarray([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], dtype), jnp.zeros(7, dtype)])
        target = model.body_position(x0, "panda_hand") + jnp.asarray([0.1, 0.2, -0.1], dtype)
        centre = jnp.asarray([-0.08, 0.03, 0.72], dtype)
        hand = jilqr.costs.gauss_newton(lambda x: model.body_position(x, "panda_hand") - target)

        def running(x, u, p):
            return 0.01 * (10.0 * hand(x) + 0.005 * jnp.sum((x - x0) ** 2) + 5e-5 * jnp.sum(u * u))

        def final(x, p):
            return 1000.0 * hand(x) + 0.005 * jnp.sum((x - x0) ** 2)

        def ineq(x, u, p):
            d = model.body_position(x, "panda_link4") - centre
            return jnp.concatenate([limits(x), (0.08**2 - d @ d)[None]])

        problem = model.problem(running, final, inequality=ineq)
        U0 = jnp.tile(model.gravity_compensation(x0), (100, 1)).astype(dtype)
        bounds = tuple(jnp.asarray(b, dtype) for b in model.ctrl_bounds())
        return jilqr.solve(problem, x0, U0, bounds=bounds)

    ref = build(jnp.float64)
    sol = build(jnp.float32)
    assert ref.status_name == "converged", ref.message
    assert sol.U.dtype == jnp.float32
    assert sol.status_name == "converged", sol.message
    assert float(sol.constraints.violation) <= 1e-4
    assert abs(float(sol.cost) - float(ref.cost)) <= 2e-3 * float(ref.cost), (float(sol.cost), float(ref.cost))
