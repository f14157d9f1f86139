"""Pure-JAX rigid-body dynamics of a MuJoCo kinematic tree: the smooth dynamics of `mj_forward`
(no contacts, constraints or joint-limit forces), traceable, `vmap`-able, differentiable, in
float32 and float64.

`RigidBackend.from_mjmodel(m)` reads the compiled `mujoco.MjModel` once: the tree's topology,
the joint kinds and address ranges, the fixed placements and the actuators are static numpy
data; the inertial parameters that a user may vary (`RigidParams`) are arrays.

Conventions (MuJoCo's, `mj_kinematics`, `mj_comPos`, `mj_comVel`, `mj_rne`, `mj_passive`,
`mj_fwdActuation`; google-deepmind/mujoco src/engine/engine_core_smooth.c):

- Quaternions are (w, x, y, z), Hamilton product; `xmat` rotates body-frame vectors into the
  world.
- A free joint's qpos is the body's world position (3) and world orientation (4); its qvel is
  the world-frame velocity of the body's origin (3), then the angular velocity in the body
  frame (3). A ball joint's qpos is its local quaternion (4) and its qvel the angular velocity
  in the body frame (3). Hinge and slide joints move by ``qpos - qpos0`` about or along
  `jnt_axis` at `jnt_pos`. Quaternions are normalized inside the kinematics, as MuJoCo does;
  they are not normalized in qpos.
- A body carries any number of joints, applied in order (a body without joints is welded to
  its parent).
- Spatial vectors are 6-vectors in world coordinates at the world origin: a motion is
  (angular, linear velocity of the point at the origin), a force is (moment about the origin,
  force). Each dof has its motion axis ``cdof`` (nv, 6): (a, p × a) for a rotation about the
  unit axis a through the point p, (0, a) for a translation. The ball's and the free joint's
  rotational axes are the body's final frame axes, as in MuJoCo ("assume no subsequent
  rotations").
- ``cdof_dot`` is the motion axis's rate, ``v_before × cdof``, with ``v_before`` the velocity of
  the frame the axis is fixed in: the parent's velocity plus the earlier joints of the same
  body, plus the free joint's translation for its rotational dofs (MuJoCo's `mj_comVel`).

The algorithms are dense O(n²) sweeps over static ancestor masks (n = nbody or nv, a few tens):
forward kinematics is a Python loop over the bodies unrolled at trace time (3×3 rotation
matrices, a handful of small products per joint; MuJoCo composes quaternions, which gives the
same poses to rounding); velocities, accelerations, the body forces of Newton-Euler (RNEA)
and the composite inertias of the mass matrix (CRBA) are each one small matrix product with a
mask instead of a recursion, and the accelerations come from a dense Cholesky factorization
of M. No scatters (slow on XLA:CPU): springs, actuator moments and coordinate maps are static
matrix products.

Derivatives: `qacc` carries a `jax.custom_jvp` that differentiates the residual of
``M(q) qacc = qfrc_smooth`` at the solved qacc (Carpentier & Mansard, RSS 2018):
``d qacc = M⁻¹ (d qfrc_smooth - dRNEA(q, v, qacc))``. The RNEA tangent is written out
(`RigidBackend._rnea_tangent`): the motion axes move as ``∂cdof_j/∂δ_k = cdof_k ×m cdof_j`` for
the dofs k that move dof j, a body's spatial inertia as ``dI = s ×f I - I s ×m`` with s the
body's displacement, so the kinematics are never differentiated; only the inertial
parameters' part goes through `jax.jvp` of the inertia assembly. M⁻¹ reuses the primal's
Cholesky factor. A quaternion's coordinate tangent dq enters as the body-frame tangent
``2 vec(conj(q̂) ⊗ dq) / |q|`` (the radial part drops out, because the dynamics normalize q).
That rule (`qacc_vector_rule`) costs one residual tangent per direction; `qacc`'s default
rule forms the 2 nv + nu Jacobian columns once per point (unbatched under `jax.jacfwd`, which
batches only the directions) and applies them: 1.6 against 2.1 ms for `jax.jacfwd` over 100
Panda stages (benchmarks/bench_rigid.py); the parameters' tangent, when there is one, goes
through the inertia assembly's `jax.jvp` and one more residual tangent.
`RigidBackend.qacc_derivatives` returns the same Jacobians explicitly in the tangent space
(nv position columns: body-frame rotation vectors for quaternions, `mj_integratePos`'s
convention), from 2 nv residual columns and one solve. `qacc_autodiff` is the same function
without the rule (JAX differentiates the kinematics, the factorization and the solve), the
tests' reference.

Not modelled (refused by `from_mjmodel`, with `UnsupportedModel` pointing to the MJX backend):
tendons, equality constraints and joint friction loss (unless the constraint, equality or
frictionloss disable flag makes them inert), flexes, plugins, actuators other than fixed-gain
none-or-affine-bias ones on a hinge or slide joint transmission (joint or jointinparent),
actuator activations and dynamics, delays, actuator-side damping, armature and polynomial
damping, several controls per actuator, gravity compensation, wind, fluid density and
viscosity, springs and actuator force ranges on ball and free joints, polynomial springs and
dampers, plasticity (spring yield), the sleep flag, a free joint outside a child of the world,
a ball joint followed by other joints in its body. Contacts and joint-limit forces are not
checked here and not modelled: inside the joint ranges and without active contacts, `qacc`
equals MuJoCo's. Mocap bodies sit at their model pose (`body_pos`/`body_quat`), not at a
changed `data.mocap_pos`. Modelled flags: gravity, actuation, clampctrl, damper and spring
disabled, `opt.disableactuator` groups, joint-level `actuatorfrcrange` on hinges and slides.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.scipy.linalg import cho_solve

_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
_BALL = int(mujoco.mjtJoint.mjJNT_BALL)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_JOINT_NAMES = {_FREE: "free", _BALL: "ball", _SLIDE: "slide", _HINGE: "hinge"}


class UnsupportedModel(ValueError):
    """The MuJoCo model has an element that the rigid backend does not model."""


class RigidParams(NamedTuple):
    """The differentiable inertial parameters (MuJoCo's compiled fields).

    Attributes:
        body_mass: (nbody,) masses (body 0, the world, has none).
        body_inertia: (nbody, 3) principal moments of inertia about the centre of mass, in the
            frame `body_iquat` (static) of each body.
        body_ipos: (nbody, 3) centres of mass in the body frames.
        dof_damping: (nv,) viscous damping coefficients.
        dof_armature: (nv,) armature inertias, added to M's diagonal.
        body_inertia_offdiag: (nbody, 3) the products of inertia (xy, xz, yz) in the same frame
            as `body_inertia`; zero for a compiled model, nonzero after `with_payload` moves the
            centre of mass off the principal axes.
    """

    body_mass: jax.Array
    body_inertia: jax.Array
    body_ipos: jax.Array
    dof_damping: jax.Array
    dof_armature: jax.Array
    body_inertia_offdiag: jax.Array


class Kinematics(NamedTuple):
    """Forward kinematics, equal to MuJoCo's `mj_kinematics`.

    Attributes:
        xpos: (nbody, 3) body frame origins in the world (body 0 is the world).
        xmat: (nbody, 3, 3) body orientations (columns: the body axes in world coordinates).
        site_xpos: (nsite, 3) site positions.
        site_xmat: (nsite, 3, 3) site orientations.
    """

    xpos: jax.Array
    xmat: jax.Array
    site_xpos: jax.Array
    site_xmat: jax.Array


class _Frames(NamedTuple):
    """What the dynamics need from the kinematics of one configuration."""

    xpos: jax.Array  # (nbody, 3)
    xmat: jax.Array  # (nbody, 3, 3)
    cdof: jax.Array  # (nv, 6) motion axes, world coordinates at the origin


class _Joint(NamedTuple):
    type: int
    qposadr: int
    dofadr: int
    pos: np.ndarray
    axis: np.ndarray
    qpos0: float


# --- small quaternion and spatial algebra ------------------------------------------------


def clip_closed(x, lo, hi):
    """``clip(x, lo, hi)`` whose derivative is 1 on the closed range [lo, hi] and 0 outside.

    ``jnp.clip`` splits the derivative at a tie (0.5 at ``x == hi``): a control that the box
    QP puts exactly on its bound would see half its effect, the backward pass's model would
    be wrong there, and the line search would fail until the regularization limit.
    """
    return jnp.where(x < lo, lo, jnp.where(x > hi, hi, x))


def _quat_mul(p, q):
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def _normalize(q):
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def _quat_to_mat(q, xp=jnp):
    """(..., 3, 3) rotation matrices of unit quaternions (w, x, y, z); `xp` is jnp, or np for
    the static model data."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def _np_quat_to_mat(q):
    q = np.asarray(q, dtype=np.float64)
    return _quat_to_mat(q / np.linalg.norm(q, axis=-1, keepdims=True), np)


def _np_skew(v):
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _skew(v):
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)], axis=-2
    )


def _cross_motion(v, m):
    """v ×m m for motions (angular, linear), batched over leading axes."""
    w, vl = v[..., :3], v[..., 3:]
    mw, ml = m[..., :3], m[..., 3:]
    return jnp.concatenate([jnp.cross(w, mw), jnp.cross(vl, mw) + jnp.cross(w, ml)], axis=-1)


def _cross_force(v, f):
    """v ×f f for a motion v and a force f (moment, force), batched over leading axes."""
    w, vl = v[..., :3], v[..., 3:]
    n, fl = f[..., :3], f[..., 3:]
    return jnp.concatenate([jnp.cross(w, n) + jnp.cross(vl, fl), jnp.cross(w, fl)], axis=-1)


# --- the backend -------------------------------------------------------------------------


def _refuse(element, why):
    raise UnsupportedModel(f"the rigid backend does not model {element} ({why}); use backend='mjx'")


def _name(m, objtype, i):
    name = mujoco.mj_id2name(m, objtype, i)
    return repr(name) if name else f"#{i}"


def _check_supported(m):
    """Raise `UnsupportedModel` naming the first element that the backend does not model."""
    obj = mujoco.mjtObj
    bit = mujoco.mjtDisableBit
    constraints_off = bool(m.opt.disableflags & int(bit.mjDSBL_CONSTRAINT))
    if m.ntendon > 0:
        _refuse(f"tendon {_name(m, obj.mjOBJ_TENDON, 0)}", f"ntendon = {m.ntendon}")
    if m.neq > 0 and not (constraints_off or m.opt.disableflags & int(bit.mjDSBL_EQUALITY)):
        _refuse(f"equality constraint {_name(m, obj.mjOBJ_EQUALITY, 0)}", f"neq = {m.neq}")
    if m.nflex > 0:
        _refuse(f"flex {_name(m, obj.mjOBJ_FLEX, 0)}", f"nflex = {m.nflex}")
    if m.nplugin > 0:
        _refuse("plugins", f"nplugin = {m.nplugin}")
    for j in range(m.njnt):
        jtype = int(m.jnt_type[j])
        kind = _JOINT_NAMES[jtype]
        dofs = range(m.jnt_dofadr[j], m.jnt_dofadr[j] + (6 if jtype == _FREE else 3 if jtype == _BALL else 1))
        jname = f"{kind} joint {_name(m, obj.mjOBJ_JOINT, j)}"
        friction_off = constraints_off or m.opt.disableflags & int(bit.mjDSBL_FRICTIONLOSS)
        if not friction_off and any(m.dof_frictionloss[d] > 0 for d in dofs):
            _refuse(f"the frictionloss of {jname}", "dry friction is a constraint")
        if any(np.any(m.dof_dampingpoly[d] != 0) for d in dofs):
            _refuse(f"the polynomial damping (dampingpoly) of {jname}", "nonlinear damper")
        if np.any(m.jnt_stiffnesspoly[j] != 0):
            _refuse(f"the polynomial stiffness (stiffnesspoly) of {jname}", "nonlinear spring")
        if hasattr(m, "jnt_springyield") and np.any(m.jnt_springyield[j] != 0):
            _refuse(f"the spring yield (plasticity) of {jname}", "plastic spring")
        if jtype in (_FREE, _BALL) and m.jnt_stiffness[j] != 0:
            _refuse(f"the stiffness of {jname}", "springs on ball and free joints")
        if jtype in (_FREE, _BALL) and m.jnt_actfrclimited[j]:
            _refuse(f"the actuatorfrcrange of {jname}", "force limits on ball and free joints")
        body = int(m.jnt_bodyid[j])
        if jtype == _FREE and (m.body_parentid[body] != 0 or m.body_jntnum[body] != 1):
            _refuse(f"{jname}", "a free joint must be its body's only joint, in a child of the world")
        if jtype == _BALL and j != m.body_jntadr[body] + m.body_jntnum[body] - 1:
            _refuse(f"{jname}", "a ball joint followed by other joints in the same body")
    for b in range(m.nbody):
        if m.body_gravcomp[b] != 0:
            _refuse(f"the gravcomp of body {_name(m, obj.mjOBJ_BODY, b)}", "gravity compensation")
    for field in ("wind", "density", "viscosity"):
        if np.any(np.asarray(getattr(m.opt, field)) != 0):
            _refuse(f"opt.{field}", "fluid forces")
    if m.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_SLEEP):
        _refuse("the sleep enable flag", "sleeping trees freeze")
    for i in range(m.nactuator):
        aname = f"actuator {_name(m, obj.mjOBJ_ACTUATOR, i)}"
        trn = int(m.actuator_trntype[i])
        if trn not in (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT)):
            _refuse(aname, f"transmission {mujoco.mjtTrn(trn).name}; only joint transmissions")
        jtype = int(m.jnt_type[m.actuator_trnid[i, 0]])
        if jtype not in (_HINGE, _SLIDE):
            _refuse(aname, f"a transmission on a {_JOINT_NAMES[jtype]} joint; only hinge and slide joints")
        if int(m.actuator_dyntype[i]) != int(mujoco.mjtDyn.mjDYN_NONE):
            _refuse(aname, f"dyntype {mujoco.mjtDyn(int(m.actuator_dyntype[i])).name}; only none")
        if int(m.actuator_gaintype[i]) != int(mujoco.mjtGain.mjGAIN_FIXED):
            _refuse(aname, f"gaintype {mujoco.mjtGain(int(m.actuator_gaintype[i])).name}; only fixed")
        if int(m.actuator_biastype[i]) not in (int(mujoco.mjtBias.mjBIAS_NONE), int(mujoco.mjtBias.mjBIAS_AFFINE)):
            _refuse(aname, f"biastype {mujoco.mjtBias(int(m.actuator_biastype[i])).name}; only none or affine")
        if m.actuator_plugin[i] >= 0:
            _refuse(aname, "an actuator plugin")
        if hasattr(m, "actuator_delay") and np.any(m.actuator_delay[i] != 0):
            _refuse(aname, "a delay")
        for field in ("actuator_damping", "actuator_armature", "actuator_dampingpoly"):
            if hasattr(m, field) and np.any(getattr(m, field)[i] != 0):
                _refuse(aname, f"{field.removeprefix('actuator_')} on the actuator")
        if m.actuator_actnum[i] or m.actuator_ctrlnum[i] != 1 or m.actuator_outnum[i] != 1:
            _refuse(aname, "activation states or several controls or outputs")
    if m.na > 0:
        _refuse("actuator activations", f"na = {m.na}")
    if m.nu != m.nactuator:
        _refuse("actuators with several controls", f"nu = {m.nu}, nactuator = {m.nactuator}")


@dataclasses.dataclass(frozen=True, eq=False)
class RigidBackend:
    """Static description of a MuJoCo kinematic tree and its smooth dynamics.

    Hashed by identity (it is static data of a jitted function). Build it with
    `from_mjmodel`; the arrays here are numpy and never traced.
    """

    nq: int
    nv: int
    nu: int
    nbody: int
    nsite: int
    body_parentid: np.ndarray
    body_pos: np.ndarray
    body_mat: np.ndarray  # (nbody, 3, 3) body_quat as a rotation matrix
    body_iquat_mat: np.ndarray  # (nbody, 3, 3) rotation of the principal-axes frame in the body frame
    body_joints: tuple  # per body, a tuple of _Joint
    dof_bodyid: np.ndarray
    dof_rotational: np.ndarray  # (nv,) 1 for hinge, ball and free-rotation dofs, 0 for translations
    site_bodyid: np.ndarray
    site_pos: np.ndarray
    site_mat: np.ndarray
    anc_dof: np.ndarray  # (nbody, nv): dof j moves body b (body(j) is b or an ancestor)
    subtree: np.ndarray  # (nbody, nbody): [c, b] = b is in the subtree of c
    before: np.ndarray  # (nv, nv): [j, k] = dof k moves the frame that dof j's axis is fixed in
    moves: np.ndarray  # (nv, nv): [j, k] = moving dof k moves dof j's axis (before, plus the same ball)
    lower: np.ndarray  # (nv, nv): [j, k] = k < j and dof k moves dof j's body
    gravity: np.ndarray  # (3,), zero when disabled
    spring_dof: np.ndarray  # hinge/slide joints with stiffness: dof, qpos address, k, springref
    spring_qadr: np.ndarray
    spring_k: np.ndarray
    spring_ref: np.ndarray
    damper: bool
    quat_qadr: np.ndarray  # qpos addresses of the quaternions (ball and free joints)
    act_dof: np.ndarray  # (nu,) the dof of each actuator's joint
    act_qadr: np.ndarray
    act_gear: np.ndarray
    act_gain: np.ndarray
    act_bias: np.ndarray  # (nu, 3)
    act_ctrl_lo: np.ndarray  # (nu,) -inf where not clamped
    act_ctrl_hi: np.ndarray
    act_force_lo: np.ndarray
    act_force_hi: np.ndarray
    act_enabled: np.ndarray  # (nu,) 0 for a disabled group
    actuation: bool
    dof_frc_lo: np.ndarray  # (nv,) joint-level actuator force limits (jnt_actfrcrange)
    dof_frc_hi: np.ndarray
    defaults: tuple  # RigidParams' leaves as float64 numpy arrays, in field order

    @classmethod
    def from_mjmodel(cls, m: mujoco.MjModel) -> RigidBackend:
        """Read a compiled MuJoCo model.

        Args:
            m: The compiled model.

        Returns:
            The backend.

        Raises:
            UnsupportedModel: The model has an element that changes the smooth dynamics and is
                not modelled here (the module docstring lists them); the message names it and
                points to ``backend='mjx'``.
        """
        _check_supported(m)
        nbody, nv, nu = m.nbody, m.nv, m.nu
        bit = mujoco.mjtDisableBit

        def off(flag):
            return bool(m.opt.disableflags & int(flag))

        body_joints = []
        for b in range(nbody):
            joints = []
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                qadr = int(m.jnt_qposadr[j])
                joints.append(
                    _Joint(
                        int(m.jnt_type[j]),
                        qadr,
                        int(m.jnt_dofadr[j]),
                        np.array(m.jnt_pos[j], dtype=np.float64),
                        np.array(m.jnt_axis[j], dtype=np.float64),
                        float(m.qpos0[qadr]),
                    )
                )
            body_joints.append(tuple(joints))

        parent = np.array(m.body_parentid, dtype=np.int64)
        anc_body = np.zeros((nbody, nbody), dtype=bool)  # [b, a] = a is b or an ancestor of b
        for b in range(nbody):
            a = b
            while True:
                anc_body[b, a] = True
                if a == 0:
                    break
                a = parent[a]
        dof_body = np.array(m.dof_bodyid, dtype=np.int64)
        dof_jnt = np.array(m.dof_jntid, dtype=np.int64)
        anc_dof = anc_body[:, dof_body]
        before = np.zeros((nv, nv), dtype=bool)
        moves = np.zeros((nv, nv), dtype=bool)
        lower = np.zeros((nv, nv), dtype=bool)
        for j in range(nv):
            bj, jj = dof_body[j], dof_jnt[j]
            jtype = int(m.jnt_type[jj])
            rotational_free = jtype == _FREE and j - m.jnt_dofadr[jj] >= 3
            for k in range(nv):
                bk, jk = dof_body[k], dof_jnt[k]
                strict_ancestor = bk != bj and anc_body[bj, bk]
                earlier_joint = bk == bj and jk < jj
                free_translation = jk == jj and rotational_free and k - m.jnt_dofadr[jj] < 3
                before[j, k] = strict_ancestor or earlier_joint or free_translation
                same_rotation = jk == jj and jtype in (_BALL, _FREE) and (
                    jtype == _BALL or (rotational_free and k - m.jnt_dofadr[jj] >= 3)
                )
                moves[j, k] = before[j, k] or same_rotation
                lower[j, k] = k < j and anc_body[bj, bk]

        spring = [
            j
            for j in range(m.njnt)
            if int(m.jnt_type[j]) in (_HINGE, _SLIDE) and m.jnt_stiffness[j] != 0 and not off(bit.mjDSBL_SPRING)
        ]
        quats = [j for j in range(m.njnt) if int(m.jnt_type[j]) in (_BALL, _FREE)]
        quat_qadr = np.array([m.jnt_qposadr[j] + (3 if m.jnt_type[j] == _FREE else 0) for j in quats], np.int64)

        act_jnt = np.array(m.actuator_trnid[:, 0], dtype=np.int64) if nu else np.zeros(0, np.int64)
        clamp = not off(bit.mjDSBL_CLAMPCTRL)
        ctrl_limited = np.array(m.actuator_ctrllimited, dtype=bool) & clamp
        force_limited = np.array(m.actuator_forcelimited, dtype=bool)
        inf = np.inf
        group = [int(g) for g in m.actuator_group]
        enabled = np.array([0.0 if 0 <= g <= 30 and m.opt.disableactuator & (1 << g) else 1.0 for g in group])
        dof_frc_lo = np.full(nv, -inf)
        dof_frc_hi = np.full(nv, inf)
        for j in range(m.njnt):
            if m.jnt_actfrclimited[j]:
                dof_frc_lo[m.jnt_dofadr[j]], dof_frc_hi[m.jnt_dofadr[j]] = m.jnt_actfrcrange[j]

        gravity = np.zeros(3) if off(bit.mjDSBL_GRAVITY) else np.array(m.opt.gravity, dtype=np.float64)
        defaults = tuple(
            np.array(x, dtype=np.float64)
            for x in (m.body_mass, m.body_inertia, m.body_ipos, m.dof_damping, m.dof_armature, np.zeros((nbody, 3)))
        )
        return cls(
            nq=m.nq,
            nv=nv,
            nu=nu,
            nbody=nbody,
            nsite=m.nsite,
            body_parentid=parent,
            body_pos=np.array(m.body_pos, dtype=np.float64),
            body_mat=_np_quat_to_mat(m.body_quat),
            body_iquat_mat=_np_quat_to_mat(m.body_iquat),
            body_joints=tuple(body_joints),
            dof_bodyid=dof_body,
            dof_rotational=np.array(
                [
                    0.0
                    if m.jnt_type[m.dof_jntid[d]] == _SLIDE
                    or (m.jnt_type[m.dof_jntid[d]] == _FREE and d - m.jnt_dofadr[m.dof_jntid[d]] < 3)
                    else 1.0
                    for d in range(nv)
                ]
            ),
            site_bodyid=np.array(m.site_bodyid, dtype=np.int64),
            site_pos=np.array(m.site_pos, dtype=np.float64),
            site_mat=_np_quat_to_mat(m.site_quat).reshape(m.nsite, 3, 3),
            anc_dof=anc_dof.astype(np.float64),
            subtree=anc_body.T.astype(np.float64),
            before=before.astype(np.float64),
            moves=moves.astype(np.float64),
            lower=lower.astype(np.float64),
            gravity=gravity,
            spring_dof=np.array([m.jnt_dofadr[j] for j in spring], np.int64),
            spring_qadr=np.array([m.jnt_qposadr[j] for j in spring], np.int64),
            spring_k=np.array([m.jnt_stiffness[j] for j in spring], np.float64),
            spring_ref=np.array([m.qpos_spring[m.jnt_qposadr[j]] for j in spring], np.float64),
            damper=not off(bit.mjDSBL_DAMPER),
            quat_qadr=quat_qadr,
            act_dof=np.array(m.jnt_dofadr[act_jnt], dtype=np.int64),
            act_qadr=np.array(m.jnt_qposadr[act_jnt], dtype=np.int64),
            act_gear=np.array(m.actuator_gear[:, 0], dtype=np.float64),
            act_gain=np.array(m.actuator_gainprm[:, 0], dtype=np.float64),
            act_bias=np.array(m.actuator_biasprm[:, :3], dtype=np.float64)
            * (np.array(m.actuator_biastype) == int(mujoco.mjtBias.mjBIAS_AFFINE))[:, None],
            act_ctrl_lo=np.where(ctrl_limited, m.actuator_ctrlrange[:, 0], -inf),
            act_ctrl_hi=np.where(ctrl_limited, m.actuator_ctrlrange[:, 1], inf),
            act_force_lo=np.where(force_limited, m.actuator_forcerange[:, 0], -inf),
            act_force_hi=np.where(force_limited, m.actuator_forcerange[:, 1], inf),
            act_enabled=enabled.reshape(nu),
            actuation=not off(bit.mjDSBL_ACTUATION),
            dof_frc_lo=dof_frc_lo,
            dof_frc_hi=dof_frc_hi,
            defaults=defaults,
        )

    # --- parameters ----------------------------------------------------------------------

    def default_params(self, dtype=None) -> RigidParams:
        """The model's own inertial parameters.

        Args:
            dtype: The floating dtype; None for JAX's default (float64 with x64 enabled).

        Returns:
            `RigidParams` of jax arrays.
        """
        dtype = jax.dtypes.canonicalize_dtype(jnp.float64 if dtype is None else dtype)
        return RigidParams(*(jnp.asarray(x, dtype=dtype) for x in self.defaults))

    def with_payload(self, params: RigidParams, body_id: int, mass, pos) -> RigidParams:
        """Add a point mass rigidly to a body (parallel-axis theorem).

        Args:
            params: The parameters to start from.
            body_id: The body that carries the payload (static int).
            mass: () the payload's mass (may be traced).
            pos: (3,) its position in the body frame.

        Returns:
            New parameters: the body's mass, centre of mass and inertia about the new centre of
            mass (products of inertia in `body_inertia_offdiag`) of body and payload together.
        """
        dtype = params.body_mass.dtype
        mass = jnp.asarray(mass, dtype)
        pos = jnp.asarray(pos, dtype)
        q = jnp.asarray(self.body_iquat_mat[body_id], dtype)
        m0 = params.body_mass[body_id]
        c0 = params.body_ipos[body_id]
        inertia0 = q @ _inertia_matrix(params.body_inertia[body_id], params.body_inertia_offdiag[body_id]) @ q.T
        total = m0 + mass
        com = (m0 * c0 + mass * pos) / total

        def shift(d):
            return jnp.dot(d, d) * jnp.eye(3, dtype=dtype) - jnp.outer(d, d)

        inertia = inertia0 + m0 * shift(c0 - com) + mass * shift(pos - com)
        local = q.T @ inertia @ q
        return params._replace(
            body_mass=params.body_mass.at[body_id].set(total),
            body_ipos=params.body_ipos.at[body_id].set(com),
            body_inertia=params.body_inertia.at[body_id].set(jnp.diagonal(local)),
            body_inertia_offdiag=params.body_inertia_offdiag.at[body_id].set(
                jnp.stack([local[0, 1], local[0, 2], local[1, 2]])
            ),
        )

    # --- kinematics ----------------------------------------------------------------------

    def _frames(self, qpos) -> _Frames:
        """Forward kinematics (MuJoCo's `mj_kinematics`, with rotation matrices where MuJoCo
        composes quaternions: the same poses to rounding, in fewer operations) and the motion
        axes (`mj_comPos`).

        Fewer traced operations compile faster (the solver holds several copies of the
        dynamics): the hinges' local rotations are built at once, a body with a single hinge
        gets its origin, joint axis and anchor from one product of the parent's rotation with
        a constant 3×3 block, and the motion axes are assembled at once after the loop.
        """
        dtype = qpos.dtype
        c = functools.partial(jnp.asarray, dtype=dtype)
        hinges = [j for joints in self.body_joints for j in joints if j.type == _HINGE]
        hinge_index = {id(j): i for i, j in enumerate(hinges)}
        if hinges:
            angle = qpos[np.array([j.qposadr for j in hinges])] - c(np.array([j.qpos0 for j in hinges]))
            k = np.stack([_np_skew(j.axis) for j in hinges])
            local_hinge = c(np.eye(3)) + jnp.sin(angle)[:, None, None] * c(k) + (1.0 - jnp.cos(angle))[
                :, None, None
            ] * c(k @ k)
        xpos_list = [c(np.zeros(3))]
        xmat_list = [c(np.eye(3))]
        axes, anchors = [], []  # per dof, in dof order (MuJoCo's dofs follow the joints)
        for b in range(1, self.nbody):
            joints = self.body_joints[b]
            pid = self.body_parentid[b]
            if len(joints) == 1 and joints[0].type == _FREE:
                a = joints[0].qposadr
                p = qpos[a : a + 3]
                rot = _quat_to_mat(_normalize(qpos[a + 3 : a + 7]))
                axes += [c(np.eye(3)), rot.T]
                anchors += [jnp.broadcast_to(p, (3, 3))] * 2
            elif len(joints) == 1 and joints[0].type == _HINGE and pid:
                jnt = joints[0]
                body_mat = self.body_mat[b]
                block = np.stack([self.body_pos[b], body_mat @ jnt.axis, body_mat @ jnt.pos], axis=1)
                moved = xmat_list[pid] @ c(block)
                anchor = xpos_list[pid] + moved[:, 0] + moved[:, 2]
                rot = xmat_list[pid] @ (c(body_mat) @ local_hinge[hinge_index[id(jnt)]])
                p = anchor - rot @ c(jnt.pos) if np.any(jnt.pos != 0) else anchor
                axes.append(moved[:, 1][None])
                anchors.append(anchor[None])
            else:
                if pid:
                    p = xpos_list[pid] + xmat_list[pid] @ c(self.body_pos[b])
                    rot = xmat_list[pid] @ c(self.body_mat[b])
                else:
                    p = c(self.body_pos[b])
                    rot = c(self.body_mat[b])
                ball = None
                for jnt in joints:
                    offset = bool(np.any(jnt.pos != 0))
                    axis = rot @ c(jnt.axis)
                    anchor = rot @ c(jnt.pos) + p if offset else p
                    a = jnt.qposadr
                    if jnt.type == _SLIDE:
                        p = p + axis * (qpos[a] - jnt.qpos0)
                    else:
                        if jnt.type == _BALL:
                            local = _quat_to_mat(_normalize(qpos[a : a + 4]))
                        else:
                            local = local_hinge[hinge_index[id(jnt)]]
                        rot = rot @ local
                        p = anchor - rot @ c(jnt.pos) if offset else p
                    if jnt.type == _BALL:
                        ball = len(axes)
                        axes.append(None)  # the body's final axes, filled in below
                        anchors.append(jnp.broadcast_to(anchor, (3, 3)))
                    else:
                        axes.append(axis[None])
                        anchors.append(anchor[None])
                if ball is not None:
                    axes[ball] = rot.T  # rows: the body axes in world coordinates
            xpos_list.append(p)
            xmat_list.append(rot)
        body_xpos = jnp.stack(xpos_list)
        body_xmat = jnp.stack(xmat_list)
        if not axes:
            return _Frames(body_xpos, body_xmat, jnp.zeros((0, 6), dtype))
        axis = jnp.concatenate(axes)
        anchor = jnp.concatenate(anchors)
        rotational = c(self.dof_rotational[:, None])
        cdof = jnp.concatenate([axis * rotational, jnp.cross(anchor, axis) * rotational + axis * (1 - rotational)], 1)
        return _Frames(body_xpos, body_xmat, cdof)

    def kinematics(self, params: RigidParams, qpos) -> Kinematics:
        """Body and site poses, equal to MuJoCo's `mj_kinematics`.

        Args:
            params: The parameters (unused by the kinematics; kept for a uniform interface).
            qpos: (nq,) positions.

        Returns:
            `Kinematics` (xpos (nbody, 3), xmat (nbody, 3, 3), site_xpos (nsite, 3),
            site_xmat (nsite, 3, 3)).
        """
        del params
        qpos = self._check("qpos", qpos, self.nq)
        frames = self._frames(qpos)
        return self._kinematics_from(frames)

    def site_jacobians(self, params: RigidParams, qpos):
        """Site Jacobians from the same recursion, equal to MuJoCo's `mj_jacSite`.

        Args:
            params: The parameters (unused; a uniform interface).
            qpos: (nq,) positions.

        Returns:
            ``(jacp, jacr)``, each (nsite, 3, nv): the world-frame linear velocity of each site
            and the world-frame angular velocity of its body per unit qvel.
        """
        del params
        qpos = self._check("qpos", qpos, self.nq)
        frames = self._frames(qpos)
        kin = self._kinematics_from(frames)
        dtype = qpos.dtype
        moves = jnp.asarray(self.anc_dof[self.site_bodyid], dtype)[:, None, :]  # (nsite, 1, nv)
        angular = frames.cdof[:, :3].T  # (3, nv)
        linear = frames.cdof[:, 3:].T
        # the velocity of the point p: v_O + ω × p, per dof
        jacp = linear[None] + jnp.cross(angular.T[None, :, :], kin.site_xpos[:, None, :]).swapaxes(1, 2)
        return jacp * moves, angular[None] * moves

    def _kinematics_from(self, frames):
        dtype = frames.xpos.dtype
        bid = self.site_bodyid
        site_xpos = frames.xpos[bid] + jnp.einsum("sij,sj->si", frames.xmat[bid], jnp.asarray(self.site_pos, dtype))
        site_xmat = frames.xmat[bid] @ jnp.asarray(self.site_mat, dtype)
        return Kinematics(frames.xpos, frames.xmat, site_xpos, site_xmat)

    # --- dynamics pieces -----------------------------------------------------------------

    def _inertia6(self, params, frames):
        """(nbody, 6, 6) spatial inertias in world coordinates at the origin."""
        dtype = frames.xpos.dtype
        mass = params.body_mass.astype(dtype)
        rot = frames.xmat @ jnp.asarray(self.body_iquat_mat, dtype)
        inertia_c = rot @ _inertia_matrix(params.body_inertia.astype(dtype), params.body_inertia_offdiag.astype(dtype))
        inertia_c = inertia_c @ jnp.swapaxes(rot, -1, -2)
        com = frames.xpos + jnp.einsum("bij,bj->bi", frames.xmat, params.body_ipos.astype(dtype))
        cx = _skew(com)
        m = mass[:, None, None]
        top = jnp.concatenate([inertia_c - m * cx @ cx, m * cx], axis=-1)
        bottom = jnp.concatenate([-m * cx, m * jnp.eye(3, dtype=dtype)], axis=-1)
        return jnp.concatenate([top, bottom], axis=-2)

    def _rnea(self, cdof, inertia6, qvel, qacc, gravity=True):
        """Newton-Euler: M(q) qacc + qfrc_bias (without armature), (nv,)."""
        dtype = cdof.dtype
        anc = jnp.asarray(self.anc_dof, dtype)
        vj = cdof * qvel[:, None]
        cvel = anc @ vj
        cdof_dot = _cross_motion(jnp.asarray(self.before, dtype) @ vj, cdof)
        acc0 = jnp.concatenate([jnp.zeros(3, dtype), -jnp.asarray(self.gravity, dtype) * gravity])
        cacc = acc0 + anc @ (cdof * qacc[:, None] + cdof_dot * qvel[:, None])
        momentum = jnp.einsum("bij,bj->bi", inertia6, cvel)
        force = jnp.einsum("bij,bj->bi", inertia6, cacc) + _cross_force(cvel, momentum)
        return jnp.sum(cdof * (anc.T @ force), axis=-1)

    def _rnea_tangent(self, cdof, inertia6, qvel, qacc, dcdof, body_shift, dinertia6, dqvel):
        """The tangent of `_rnea` at fixed qacc, given the tangents of the motion axes (dcdof),
        of the bodies' placements (body_shift: each body's displacement as a motion; a spatial
        inertia moves as ``dI = s ×f I - I s ×m``), of the inertial parameters (dinertia6) and
        of qvel. Forward-mode of `_rnea` written out, so that dI is never formed. None stands
        for a zero tangent (dcdof and body_shift together), and its terms are skipped."""
        dtype = cdof.dtype
        anc = jnp.asarray(self.anc_dof, dtype)
        before = jnp.asarray(self.before, dtype)
        qd = qvel[:, None]
        moved = dcdof is not None
        vj = cdof * qd
        if not moved and dqvel is None:  # the inertial parameters' tangent only
            cvel = anc @ vj
            cacc = jnp.concatenate([jnp.zeros(3, dtype), -jnp.asarray(self.gravity, dtype)]) + anc @ (
                cdof * qacc[:, None] + _cross_motion(jnp.asarray(self.before, dtype) @ vj, cdof) * qd
            )
            df = jnp.einsum("bij,bj->bi", dinertia6, cacc) + _cross_force(
                cvel, jnp.einsum("bij,bj->bi", dinertia6, cvel)
            )
            return jnp.sum(cdof * (anc.T @ df), axis=-1)
        if moved and dqvel is not None:
            dvj = dcdof * qd + cdof * dqvel[:, None]
        else:
            dvj = dcdof * qd if moved else cdof * dqvel[:, None]
        cvel, dcvel = anc @ vj, anc @ dvj
        vb, dvb = before @ vj, before @ dvj
        cdof_dot = _cross_motion(vb, cdof)
        dcdof_dot = _cross_motion(dvb, cdof)
        acc0 = jnp.concatenate([jnp.zeros(3, dtype), -jnp.asarray(self.gravity, dtype)])
        cacc = acc0 + anc @ (cdof * qacc[:, None] + cdof_dot * qd)
        dacc_j = dcdof_dot * qd
        if moved:
            dacc_j = dacc_j + (dcdof * qacc[:, None] + _cross_motion(vb, dcdof) * qd)
        if dqvel is not None:
            dacc_j = dacc_j + cdof_dot * dqvel[:, None]
        dcacc = anc @ dacc_j

        def apply(inertia, v):
            return jnp.einsum("bij,bj->bi", inertia, v)

        ia = apply(inertia6, cacc)
        h = apply(inertia6, cvel)
        f = ia + _cross_force(cvel, h)
        if moved:
            dia = _cross_force(body_shift, ia) + apply(inertia6, dcacc - _cross_motion(body_shift, cacc))
            dh = _cross_force(body_shift, h) + apply(inertia6, dcvel - _cross_motion(body_shift, cvel))
        else:
            dia, dh = apply(inertia6, dcacc), apply(inertia6, dcvel)
        if dinertia6 is not None:
            dia = dia + apply(dinertia6, cacc)
            dh = dh + apply(dinertia6, cvel)
        df = dia + _cross_force(dcvel, h) + _cross_force(cvel, dh)
        dtau = jnp.sum(cdof * (anc.T @ df), axis=-1)
        return dtau + jnp.sum(dcdof * (anc.T @ f), axis=-1) if moved else dtau

    def _mass(self, cdof, inertia6, armature):
        """Composite-rigid-body mass matrix (nv, nv), armature on the diagonal."""
        dtype = cdof.dtype
        composite = jnp.einsum("cb,bij->cij", jnp.asarray(self.subtree, dtype), inertia6)
        y = jnp.einsum("jab,jb->ja", composite[self.dof_bodyid], cdof)
        f = y @ cdof.T  # f[j, k] = cdof_kᵀ Ic_body(j) cdof_j: M's entry when dof k moves body(j)
        low = f * jnp.asarray(self.lower, dtype)
        return low + low.T + jnp.diag(jnp.diagonal(f) + armature.astype(dtype))

    def _passive(self, params, qpos, qvel):
        dtype = qvel.dtype
        frc = jnp.zeros(self.nv, dtype)
        if self.damper:
            frc = frc - params.dof_damping.astype(dtype) * qvel
        if len(self.spring_dof):
            x = qpos[self.spring_qadr] - jnp.asarray(self.spring_ref, dtype)
            # a static matrix product, not a scatter (scatters are slow on XLA:CPU)
            frc = frc + jnp.asarray(self._spring_matrix(), dtype) @ (-jnp.asarray(self.spring_k, dtype) * x)
        return frc

    def _actuator(self, qpos, qvel, ctrl):
        dtype = qvel.dtype
        if not self.actuation or self.nu == 0:
            return jnp.zeros(self.nv, dtype)
        c = functools.partial(jnp.asarray, dtype=dtype)
        u = clip_closed(ctrl.astype(dtype), c(self.act_ctrl_lo), c(self.act_ctrl_hi))
        gear = c(self.act_gear)
        length = gear * qpos[self.act_qadr]
        velocity = gear * qvel[self.act_dof]
        bias = c(self.act_bias)
        force = c(self.act_gain) * u + bias[:, 0] + bias[:, 1] * length + bias[:, 2] * velocity
        force = clip_closed(force, c(self.act_force_lo), c(self.act_force_hi)) * c(self.act_enabled)
        frc = jnp.asarray(self._moment_matrix(), dtype) @ force
        return clip_closed(frc, c(self.dof_frc_lo), c(self.dof_frc_hi))

    def _check(self, name, x, n):
        x = jnp.asarray(x)
        if x.shape != (n,):
            raise ValueError(f"{name}: expected shape ({n},), got {x.shape}")
        if not jnp.issubdtype(x.dtype, jnp.floating):
            x = x.astype(jax.dtypes.canonicalize_dtype(jnp.float64))
        return x

    def _inputs(self, params, qpos, qvel, ctrl, diag):
        qpos = self._check("qpos", qpos, self.nq)
        dtype = jnp.result_type(qpos, params.body_mass)
        qpos = qpos.astype(dtype)
        qvel = self._check("qvel", qvel, self.nv).astype(dtype)
        ctrl = self._check("ctrl", ctrl, self.nu).astype(dtype)
        diag = jnp.zeros(self.nv, dtype) if diag is None else self._check("diag", diag, self.nv).astype(dtype)
        params = RigidParams(*(jnp.asarray(p).astype(dtype) for p in params))
        return params, qpos, qvel, ctrl, diag

    # --- public dynamics -----------------------------------------------------------------

    def mass_matrix(self, params: RigidParams, qpos) -> jax.Array:
        """The dense joint-space inertia M(q) (nv, nv), armature included (MuJoCo's
        `mj_fullM` of `qM`)."""
        params, qpos, *_ = self._inputs(params, qpos, jnp.zeros(self.nv), jnp.zeros(self.nu), None)
        frames = self._frames(qpos)
        return self._mass(frames.cdof, self._inertia6(params, frames), params.dof_armature)

    def rnea(self, params: RigidParams, qpos, qvel, qacc) -> jax.Array:
        """Inverse dynamics M(q) qacc + qfrc_bias(q, qvel), armature included, (nv,): the
        generalized force that gives qacc without passive or actuator forces."""
        params, qpos, qvel, _, _ = self._inputs(params, qpos, qvel, jnp.zeros(self.nu), None)
        qacc = self._check("qacc", qacc, self.nv).astype(qpos.dtype)
        frames = self._frames(qpos)
        return self._rnea(frames.cdof, self._inertia6(params, frames), qvel, qacc) + params.dof_armature * qacc

    def qfrc_passive(self, params: RigidParams, qpos, qvel) -> jax.Array:
        """MuJoCo's qfrc_passive (nv,): joint damping ``-damping * qvel`` and the hinge and
        slide springs ``-stiffness (q - springref)``."""
        params, qpos, qvel, _, _ = self._inputs(params, qpos, qvel, jnp.zeros(self.nu), None)
        return self._passive(params, qpos, qvel)

    def qfrc_actuator(self, params: RigidParams, qpos, qvel, ctrl) -> jax.Array:
        """MuJoCo's qfrc_actuator (nv,): the actuators' forces (ctrl clamped to ctrlrange,
        forcerange and the joints' actuatorfrcrange applied) through their gears."""
        _, qpos, qvel, ctrl, _ = self._inputs(params, qpos, qvel, ctrl, None)
        return self._actuator(qpos, qvel, ctrl)

    def qfrc_smooth(self, params: RigidParams, qpos, qvel, ctrl) -> jax.Array:
        """qfrc_passive - qfrc_bias + qfrc_actuator (nv,), MuJoCo's smooth force."""
        params, qpos, qvel, ctrl, _ = self._inputs(params, qpos, qvel, ctrl, None)
        frames = self._frames(qpos)
        bias = self._rnea(frames.cdof, self._inertia6(params, frames), qvel, jnp.zeros_like(qvel))
        return self._passive(params, qpos, qvel) - bias + self._actuator(qpos, qvel, ctrl)

    def qacc(self, params: RigidParams, qpos, qvel, ctrl, diag=None) -> jax.Array:
        """Accelerations: ``(M(q) + diag(diag)) qacc = qfrc_smooth`` (nv,).

        Args:
            params: `RigidParams`.
            qpos: (nq,) positions.
            qvel: (nv,) velocities.
            ctrl: (nu,) controls (clamped to ctrlrange where MuJoCo clamps them).
            diag: (nv,) or None, an extra term on M's diagonal (the implicit integrators'
                ``h * damping``); it enters as extra armature.

        Returns:
            (nv,) qacc, equal to MuJoCo's `mj_forward` qacc for models without contacts,
            constraints or active joint limits. Differentiable (forward and reverse mode)
            through an analytical rule (module docstring).
        """
        return _qacc_jacobian_rule(self, *self._inputs(params, qpos, qvel, ctrl, diag))

    def qacc_vector_rule(self, params: RigidParams, qpos, qvel, ctrl, diag=None) -> jax.Array:
        """`qacc` with the other analytical rule: each tangent direction costs one residual
        tangent (`qacc`'s rule forms the 2 nv + nu Jacobian columns once per point and applies
        them). Cheaper for a single `jax.jvp`; `qacc`'s is faster under `jax.jacfwd` of a
        whole stage (1.7 against 2.6 ms for 100 Panda stages, benchmarks/bench_rigid.py)."""
        return _qacc_vector_rule(self, *self._inputs(params, qpos, qvel, ctrl, diag))

    def qacc_derivatives(self, params: RigidParams, qpos, qvel, ctrl, diag=None):
        """qacc and its Jacobians in the tangent space, analytically (module docstring).

        The position tangent is the dof-space displacement δ (nv,): hinge and slide
        coordinates, a free joint's world translation, and rotation vectors in the body frame
        for ball and free joints (``q ⊗ exp(δ)``, MuJoCo's `mj_integratePos` convention), so
        that a quaternion's column is ``∂qacc/∂δ``, not a coordinate derivative.

        Args:
            params, qpos, qvel, ctrl, diag: As in `qacc`.

        Returns:
            ``(qacc (nv,), dqacc_dq (nv, nv), dqacc_dv (nv, nv), dqacc_du (nv, nu))``; the
            parameters are held fixed (use `jax.jacfwd` of `qacc` for those).
        """
        params, qpos, qvel, ctrl, diag = self._inputs(params, qpos, qvel, ctrl, diag)
        parts = self._solve_parts(params, qpos, qvel, ctrl, diag)
        return (parts[-1], *self._jacobians(params, qpos, qvel, ctrl, *parts))

    def _jacobians(self, params, qpos, qvel, ctrl, frames, inertia6, factor, qacc):
        """(∂qacc/∂δ, ∂qacc/∂qvel, ∂qacc/∂ctrl) at a solved qacc: 2 nv residual columns and
        one solve with M's factor."""
        dtype = qacc.dtype
        nv = self.nv
        moves = jnp.asarray(self.moves, dtype)
        anc = jnp.asarray(self.anc_dof, dtype)

        coordinates = jnp.asarray(self._coordinate_matrix(), dtype)

        def forces(q, v):
            return self._passive(params, q, v) + self._actuator(q, v, ctrl)

        def column(delta, dqvel):
            # one residual tangent per direction: a position displacement delta or a velocity
            # dqvel (the other zero), all 2 nv directions in one vmap (fewer, larger
            # operations than two vmaps of nv: 1.9 against 2.5 ms for 100 Panda stages)
            shift = frames.cdof * delta[:, None]
            dcdof = _cross_motion(moves @ shift, frames.cdof)
            drnea = self._rnea_tangent(frames.cdof, inertia6, qvel, qacc, dcdof, anc @ shift, None, dqvel)
            # passive and actuator forces depend on hinge and slide coordinates only
            _, dforce = jax.jvp(forces, (qpos, qvel), (coordinates @ delta, dqvel))
            return drnea - dforce

        eye = jnp.eye(nv, dtype=dtype)
        zero = jnp.zeros_like(eye)
        residual = jax.vmap(column)(jnp.concatenate([eye, zero]), jnp.concatenate([zero, eye]))  # (2nv, nv)
        dforce_du = jax.jacfwd(lambda u: self._actuator(qpos, qvel, u))(ctrl)  # (nv, nu)
        rhs = jnp.concatenate([-residual.T, dforce_du], axis=1)
        solved = cho_solve((factor, True), rhs)
        return solved[:, :nv], solved[:, nv : 2 * nv], solved[:, 2 * nv :]

    def _spring_matrix(self):
        """(nv, nspring) 0/1: which dof each joint spring acts on."""
        out = np.zeros((self.nv, len(self.spring_dof)))
        out[self.spring_dof, np.arange(len(self.spring_dof))] = 1.0
        return out

    def _moment_matrix(self):
        """(nv, nu) the actuators' moment arms (the gears on their joints' dofs)."""
        out = np.zeros((self.nv, self.nu))
        out[self.act_dof, np.arange(self.nu)] = self.act_gear
        return out

    def _coordinate_matrix(self):
        """(nq, nv) 0/1: the coordinates that map one to one to dofs (hinge, slide, free
        translation); quaternion rows are zero."""
        rows, cols = self._coordinate_rows()
        out = np.zeros((self.nq, self.nv))
        out[rows, cols] = 1.0
        return out

    def _coordinate_rows(self):
        """Static (qpos rows, dof columns) of the coordinates that map one to one to dofs."""
        quat_starts = {int(a) for a in self.quat_qadr}
        rows, cols = [], []
        q = dof = 0
        while q < self.nq:
            if q in quat_starts:
                q, dof = q + 4, dof + 3
            else:
                rows.append(q)
                cols.append(dof)
                q, dof = q + 1, dof + 1
        return np.array(rows, np.int64), np.array(cols, np.int64)

    def qacc_autodiff(self, params: RigidParams, qpos, qvel, ctrl, diag=None) -> jax.Array:
        """`qacc` without the custom derivative rule: JAX differentiates the recursions, the
        factorization and the solve (the reference for the analytical derivatives)."""
        return self._qacc_plain(*self._inputs(params, qpos, qvel, ctrl, diag))

    def _solve_parts(self, params, qpos, qvel, ctrl, diag):
        frames = self._frames(qpos)
        inertia6 = self._inertia6(params, frames)
        mass = self._mass(frames.cdof, inertia6, params.dof_armature + diag)
        bias = self._rnea(frames.cdof, inertia6, qvel, jnp.zeros_like(qvel))
        rhs = self._passive(params, qpos, qvel) - bias + self._actuator(qpos, qvel, ctrl)
        factor = jnp.linalg.cholesky(mass)
        return frames, inertia6, factor, cho_solve((factor, True), rhs)

    def _qacc_plain(self, params, qpos, qvel, ctrl, diag):
        return self._solve_parts(params, qpos, qvel, ctrl, diag)[-1]

    def _tangent(self, qpos, dqpos):
        """The tangent of qpos (nq,) as a dof-space displacement (nv,): hinge, slide and free
        translation coordinates as they are; a quaternion's as ``2 vec(conj(q̂) ⊗ dq) / |q|``."""
        if self.nq == self.nv:
            return dqpos
        parts = []
        for jnt in sorted((j for joints in self.body_joints for j in joints), key=lambda j: j.dofadr):
            a = jnt.qposadr
            if jnt.type in (_HINGE, _SLIDE):
                parts.append(dqpos[a : a + 1])
                continue
            if jnt.type == _FREE:
                parts.append(dqpos[a : a + 3])
                a += 3
            quat = qpos[a : a + 4]
            conj = jnp.concatenate([quat[:1], -quat[1:]])
            parts.append(2.0 * _quat_mul(conj, dqpos[a : a + 4])[1:] / jnp.dot(quat, quat))
        return jnp.concatenate(parts)


def _inertia_matrix(principal, offdiag):
    """(…, 3, 3) symmetric inertia from the diagonal (…, 3) and (xy, xz, yz) (…, 3)."""
    xx, yy, zz = principal[..., 0], principal[..., 1], principal[..., 2]
    xy, xz, yz = offdiag[..., 0], offdiag[..., 1], offdiag[..., 2]
    return jnp.stack(
        [jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([xz, yz, zz], -1)], axis=-2
    )


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _qacc_vector_rule(backend, params, qpos, qvel, ctrl, diag):
    return backend._qacc_plain(params, qpos, qvel, ctrl, diag)


@_qacc_vector_rule.defjvp
def _qacc_vector_rule_jvp(backend, primals, tangents):
    """One residual tangent per tangent direction (batched by `jax.jacfwd`)."""
    params, qpos, qvel, ctrl, diag = primals
    dparams, dqpos, dqvel, dctrl, ddiag = tangents
    frames, inertia6, factor, qacc = backend._solve_parts(*primals)
    dtype = qacc.dtype

    # ∂cdof_j along the dof displacement δ: (Σ_k moves[j, k] δ_k cdof_k) ×m cdof_j; a body
    # moves with s_b = Σ_k anc[b, k] δ_k cdof_k, and its inertia with it.
    delta = backend._tangent(qpos, dqpos)
    shift = frames.cdof * delta[:, None]
    dcdof = _cross_motion(jnp.asarray(backend.moves, dtype) @ shift, frames.cdof)
    body_shift = jnp.asarray(backend.anc_dof, dtype) @ shift
    _, dinertia6 = jax.jvp(lambda p: backend._inertia6(p, frames), (params,), (dparams,))
    drnea = backend._rnea_tangent(frames.cdof, inertia6, qvel, qacc, dcdof, body_shift, dinertia6, dqvel)
    _, dforce = jax.jvp(
        lambda p, q, v, u: backend._passive(p, q, v) + backend._actuator(q, v, u),
        (params, qpos, qvel, ctrl),
        (dparams, dqpos, dqvel, dctrl),
    )
    dresidual = drnea + (dparams.dof_armature + ddiag) * qacc - dforce
    return qacc, -cho_solve((factor, True), dresidual)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _qacc_jacobian_rule(backend, params, qpos, qvel, ctrl, diag):
    return backend._qacc_plain(params, qpos, qvel, ctrl, diag)


@functools.partial(_qacc_jacobian_rule.defjvp, symbolic_zeros=True)
def _qacc_jacobian_rule_jvp(backend, primals, tangents):
    """The same derivative through the explicit Jacobians: computed once per point from the
    primals (unbatched under `jax.jacfwd`), then applied to the tangents."""
    params, qpos, qvel, ctrl, diag = primals
    dparams, dqpos, dqvel, dctrl, ddiag = tangents
    parts = backend._solve_parts(*primals)
    frames, inertia6, factor, qacc = parts
    jac_q, jac_v, jac_u = backend._jacobians(params, qpos, qvel, ctrl, *parts)
    zero = jax.custom_derivatives.SymbolicZero
    dqacc = jnp.zeros_like(qacc)
    if not isinstance(dqpos, zero):
        dqacc = dqacc + jac_q @ backend._tangent(qpos, dqpos)
    if not isinstance(dqvel, zero):
        dqacc = dqacc + jac_v @ dqvel
    if not isinstance(dctrl, zero) and backend.nu:
        dqacc = dqacc + jac_u @ dctrl
    residual = jnp.zeros_like(qacc)
    if not isinstance(ddiag, zero):
        residual = residual + ddiag * qacc
    leaves = jax.tree_util.tree_leaves(dparams, is_leaf=lambda x: isinstance(x, zero))
    if not all(isinstance(x, zero) for x in leaves):
        dparams = jax.tree_util.tree_map(
            lambda t, p: jnp.zeros_like(p) if isinstance(t, zero) else t, dparams, params,
            is_leaf=lambda x: isinstance(x, zero),
        )
        _, dinertia6 = jax.jvp(lambda p: backend._inertia6(p, frames), (params,), (dparams,))
        drnea = backend._rnea_tangent(frames.cdof, inertia6, qvel, qacc, None, None, dinertia6, None)
        _, dpassive = jax.jvp(lambda p: backend._passive(p, qpos, qvel), (params,), (dparams,))
        residual = residual + drnea + dparams.dof_armature * qacc - dpassive
    return qacc, dqacc - cho_solve((factor, True), residual)
