"""`Model`: a MuJoCo model as jilqr dynamics (the model's own integrator on a backend's
accelerations), its state manifold, and its task space (sites, bodies, sensors, joint ranges)."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._problem import Problem
from ..manifolds import AbstractManifold, mujoco_state
from ._mjx import MJXBackend
from ._plant import MuJoCoPlant

try:
    import mujoco
except ImportError:  # the optional extra is not installed: `jilqr.mujoco.load` says so
    mujoco = None  # type: ignore[assignment]

_JOINTS = ("free", "ball", "slide", "hinge")
INTEGRATORS = {0: "Euler", 1: "RK4", 2: "implicit", 3: "implicitfast"}

# MuJoCo's RK4 tableau (mj_RungeKutta): the stage weights A (row i weighs stages < i), the
# final weights B
_RK4_A = ((0.0, 0.0, 0.0, 0.0), (0.5, 0.0, 0.0, 0.0), (0.0, 0.5, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0))
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


def _names(m, obj, count: int) -> list[str]:
    return [mujoco.mj_id2name(m, obj, i) or "" for i in range(count)]


def _quat_from_matrix(R):
    """The unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method,
    branch by the largest diagonal term; differentiable away from the switching surfaces)."""
    t = jnp.trace(R)
    cands = jnp.stack([
        jnp.stack([1 + t, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
        jnp.stack([R[2, 1] - R[1, 2], 1 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]]),
        jnp.stack([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 - R[0, 0] + R[1, 1] - R[2, 2], R[1, 2] + R[2, 1]]),
        jnp.stack([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 - R[0, 0] - R[1, 1] + R[2, 2]]),
    ])
    k = jnp.argmax(jnp.stack([t, R[0, 0], R[1, 1], R[2, 2]]))
    q = cands[k]
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)


@dataclasses.dataclass(frozen=True, eq=False)
class Model:
    """A MuJoCo model loaded for jilqr (`jilqr.mujoco.load`). Hashed by identity: build it once.

    The state is ``x = concat(qpos, qvel)`` on the joints' manifold (`manifold`: free and
    ball joints carry unit quaternions). One stage (`step`) is `substeps` steps of the
    model's own integrator (``<option integrator=...>``), each equal to MuJoCo's ``mj_step``
    on the same model: Euler (with MuJoCo's implicit joint damping unless ``eulerdamp`` is
    disabled), implicitfast or RK4, on the backend's accelerations. The positions move by
    jilqr's retraction (MuJoCo's ``mj_integratePos``, exact and differentiable at zero
    angular velocity).

    Attributes:
        name: The model's name (its file name, or ``"<xml>"``).
        mj_model: The compiled `mujoco.MjModel` (what `jilqr.mujoco.load` made of the source).
        backend: The dynamics backend (`backend_name` says which).
        substeps: MuJoCo steps per jilqr stage.
        notes: What the loader set aside, added or changed, one sentence each.
        mimic: The URDF's ``(joint, mimicked joint)`` pairs left independent.
        kinematics_backend: Where the task space is computed when not by `backend`: the
            rigid tree's kinematics under MJX dynamics (the same poses, a smaller program:
            the reacher's MJX solve traced and compiled in 25 s instead of 38 s on the 2-core
            CPU); ``None``: `backend` itself.
    """

    name: str
    mj_model: Any
    backend: Any
    substeps: int
    notes: tuple[str, ...] = ()
    mimic: tuple[tuple[str, str], ...] = ()
    kinematics_backend: Any = None

    def __repr__(self) -> str:
        m = self.mj_model
        lim = int(np.sum(np.asarray(m.jnt_limited, bool)))
        text = (f"jilqr.mujoco.Model({self.name!r}, backend={self.backend_name!r}, nq={self.nq}, nv={self.nv}, "
                f"nu={self.nu}, dt={self.dt:g}, integrator={self.integrator!r}, substeps={self.substeps})")
        if lim and self.backend_name == "rigid":
            text += (f"\n  {lim} joint ranges are not modelled as forces (the rigid backend): use "
                     "model.joint_limits() as inequality constraints")
        return text + "".join(f"\n  note: {n}" for n in self.notes)

    @property
    def backend_name(self) -> str:
        """``"mjx"`` or ``"rigid"``."""
        return "mjx" if isinstance(self.backend, MJXBackend) else "rigid"

    # ----- layout ---------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        """Number of position coordinates."""
        return int(self.mj_model.nq)

    @property
    def nv(self) -> int:
        """Number of velocity coordinates (degrees of freedom)."""
        return int(self.mj_model.nv)

    @property
    def nu(self) -> int:
        """Number of actuators (inputs)."""
        return int(self.mj_model.nu)

    @property
    def dt(self) -> float:
        """One jilqr stage: ``substeps`` MuJoCo timesteps [s]."""
        return float(self.mj_model.opt.timestep) * self.substeps

    @property
    def integrator(self) -> str:
        """The model's integrator: ``"Euler"``, ``"implicitfast"`` or ``"RK4"``."""
        return INTEGRATORS[int(self.mj_model.opt.integrator)]

    @property
    def manifold(self) -> AbstractManifold:
        """The state manifold of ``concat(qpos, qvel)``, from the model's joints."""
        return mujoco_state([_JOINTS[int(j)] for j in self.mj_model.jnt_type], self.nv)

    @property
    def qpos_manifold(self) -> AbstractManifold:
        """The manifold of qpos alone (its tangent is qvel's space)."""
        return mujoco_state([_JOINTS[int(j)] for j in self.mj_model.jnt_type], 0)

    def state(self, qpos=None, qvel=None):
        """``concat(qpos, qvel)``, checking the lengths (nq, nv); ``None`` gives the model's
        reference configuration ``qpos0`` and zero velocities."""
        qpos = jnp.asarray(self.mj_model.qpos0 if qpos is None else qpos)
        qvel = jnp.zeros(self.nv, qpos.dtype) if qvel is None else jnp.asarray(qvel)
        if qpos.shape != (self.nq,) or qvel.shape != (self.nv,):
            raise ValueError(f"{self.name}: qpos must have nq = {self.nq} and qvel nv = {self.nv} entries, got "
                             f"shapes {qpos.shape} and {qvel.shape}")
        return jnp.concatenate([qpos, qvel])

    def split(self, x):
        """``(qpos, qvel)`` of a state of nq + nv numbers."""
        x = jnp.asarray(x)
        if x.shape[-1] != self.nq + self.nv:
            raise ValueError(f"{self.name}: a state has nq + nv = {self.nq} + {self.nv} = {self.nq + self.nv} "
                             f"numbers, got shape {x.shape}")
        return x[..., : self.nq], x[..., self.nq:]

    def ctrl_bounds(self):
        """(lower, upper) of the actuators' ``ctrlrange``, ±inf where unlimited."""
        lim = np.asarray(self.mj_model.actuator_ctrllimited, bool)
        rng = np.asarray(self.mj_model.actuator_ctrlrange, float).reshape(self.nu, 2)
        return np.where(lim, rng[:, 0], -np.inf), np.where(lim, rng[:, 1], np.inf)

    def default_params(self, dtype=None):
        """The backend's parameters at the model's own values (a NamedTuple of arrays:
        `jilqr.mujoco.RigidParams` or `jilqr.mujoco.MJXParams`)."""
        return self.backend.default_params(dtype)

    def _params(self, params, dtype):
        """`params`, or the model's own values in `dtype` for ``None``."""
        return self.backend.default_params(dtype) if params is None else params

    # ----- dynamics -------------------------------------------------------------------------
    def _implicit_diag(self, dtype, params):
        """The term on M's diagonal that the model's implicit velocity step adds (None for
        the explicit steps): h * damping for Euler (eulerdamp), h * (damping - gear^2 * b2)
        for implicitfast."""
        m = self.mj_model
        h = float(m.opt.timestep)
        damping = jnp.asarray(params.dof_damping, dtype)
        dis = int(m.opt.disableflags)
        if dis & int(mujoco.mjtDisableBit.mjDSBL_DAMPER):
            damping = jnp.zeros_like(damping)
        kind = self.integrator
        if kind == "Euler":
            if dis & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP):
                return None
            # MuJoCo's Euler is implicit in the damping when some dof has damping > 0: decided
            # on the damping it steps with, which `params` may give to an undamped model. A zero
            # diag leaves the step explicit (the backends' qacc is then the explicit one).
            return jnp.where(jnp.any(damping > 0), h * damping, jnp.zeros_like(damping))
        if kind == "implicitfast":
            extra = np.zeros(self.nv)
            for a in range(self.nu):
                b2 = float(m.actuator_biasprm[a, 2]) if m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE else 0
                if b2 == 0:
                    continue
                if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or m.jnt_type[m.actuator_trnid[a, 0]] in (0, 1):
                    raise NotImplementedError(f"{self.name}: implicitfast with the velocity-dependent actuator "
                                              f"{a} on a non-hinge/slide transmission is not supported")
                dof = int(m.jnt_dofadr[m.actuator_trnid[a, 0]])
                extra[dof] -= float(m.actuator_gear[a, 0]) ** 2 * b2
            return h * (damping + jnp.asarray(extra, dtype))
        return None

    def step(self, x, u, params=None):
        """One jilqr stage: `substeps` steps of the model's integrator (`Model`).

        Args:
            x: (nq + nv,) state ``concat(qpos, qvel)``.
            u: (nu,) controls (clamped to ctrlrange inside, as MuJoCo does).
            params: The backend's parameters (`default_params`), or ``None`` for the
                model's own values.

        Returns:
            The (nq + nv,) next state.
        """
        h = float(self.mj_model.opt.timestep)
        qm = self.qpos_manifold
        qpos, qvel = self.split(x)
        u = jnp.asarray(u, qvel.dtype)
        params = self._params(params, qvel.dtype)
        qacc = self.backend.qacc
        kind = self.integrator
        if kind == "RK4":
            A = jnp.asarray(_RK4_A, qvel.dtype)
            B = jnp.asarray(_RK4_B, qvel.dtype)

            def substep(_, z):
                q0, v0 = z

                # the four stages as one loop: the backend's accelerations are traced once
                def stage(i, c):
                    vs, accs = c
                    qi = qm.retract(q0, h * (A[i] @ vs))
                    vi = v0 + h * (A[i] @ accs)
                    return vs.at[i].set(vi), accs.at[i].set(qacc(params, qi, vi, u))

                zero = jnp.zeros((4, self.nv), v0.dtype)
                vs, accs = jax.lax.fori_loop(0, 4, stage, (zero, zero))
                return qm.retract(q0, h * (B @ vs)), v0 + h * (B @ accs)
        else:
            diag = self._implicit_diag(qvel.dtype, params)

            def substep(_, z):
                q0, v0 = z
                v1 = v0 + h * qacc(params, q0, v0, u, diag)
                return qm.retract(q0, h * v1), v1

        # one traced copy of the step however many substeps (XLA compiles it once)
        if self.substeps == 1:
            qpos, qvel = substep(0, (qpos, qvel))
        else:
            qpos, qvel = jax.lax.fori_loop(0, self.substeps, substep, (qpos, qvel))
        return jnp.concatenate([qpos, qvel]).astype(x.dtype)

    def problem(self, running_cost: Callable, final_cost: Callable, *, derivatives: str = "autodiff",
                time_varying: bool = False, **constraints) -> Problem:
        """A `jilqr.Problem` with these costs (``running_cost(x, u, params)``,
        ``final_cost(x, params)``) on the model's dynamics and state manifold.

        Args:
            running_cost, final_cost: The costs, on the stored state.
            derivatives: ``"autodiff"`` (`jax.jacfwd` through `step`; the rigid backend's
                accelerations carry analytical derivatives) or ``"fd"`` (central
                differences in the tangent space, `jilqr.Problem`'s `derivatives`).
            time_varying: The costs and constraints also take the absolute stage index t
                (``running_cost(x, u, t, params)``, ``final_cost(x, t, params)``), as in
                `jilqr.Problem`: a reference path indexed by t, which slides with the plan
                under MPC. The model's step does not depend on t. A constraint written
                without t, such as `joint_limits`, then goes in as
                ``lambda x, u, t, p: g(x, u, p)``.
            **constraints: `inequality=`, `equality=`, ... as `jilqr.Problem`'s (for
                example ``inequality=model.joint_limits()``).

        Returns:
            The `jilqr.Problem`.

        Raises:
            ValueError: `derivatives` is neither ``"autodiff"`` nor ``"fd"``.
        """
        if derivatives not in ("autodiff", "fd"):
            raise ValueError(f"derivatives must be 'autodiff' or 'fd', got {derivatives!r}")
        dynamics = self._dynamics_at if time_varying else self._dynamics
        return Problem(dynamics, running_cost, final_cost, state=self.manifold, derivatives=derivatives,
                       time_varying=time_varying, **constraints)

    def _dynamics(self, x, u, params):
        return self.step(x, u, params)

    def _dynamics_at(self, x, u, t, params):
        del t  # the model's step does not depend on the stage
        return self.step(x, u, params)

    # ----- task space -----------------------------------------------------------------------
    def _id(self, kind: str, name: str) -> int:
        obj = {"body": mujoco.mjtObj.mjOBJ_BODY, "site": mujoco.mjtObj.mjOBJ_SITE,
               "joint": mujoco.mjtObj.mjOBJ_JOINT, "sensor": mujoco.mjtObj.mjOBJ_SENSOR}[kind]
        if not isinstance(name, str):
            raise TypeError(f"{self.name}: a {kind} is named by a string, got {type(name).__name__}")
        i = mujoco.mj_name2id(self.mj_model, obj, name)
        if i < 0:
            count = {"body": self.mj_model.nbody, "site": self.mj_model.nsite, "joint": self.mj_model.njnt,
                     "sensor": self.mj_model.nsensor}[kind]
            names = [n for n in _names(self.mj_model, obj, count) if n]
            plural = "bodies" if kind == "body" else kind + "s"
            listing = f"its {plural} are {names}" if names else f"it has no named {plural}"
            raise ValueError(f"{self.name} has no {kind} named {name!r}; {listing}")
        return i

    def kinematics(self, x, params=None):
        """The world poses of every body and site at state (or qpos) x: a
        `jilqr.mujoco.Kinematics` (MuJoCo's ``xpos``, ``xmat``, ``site_xpos``, ``site_xmat``)."""
        x = jnp.asarray(x)
        qpos = x[: self.nq] if x.shape[-1] == self.nq + self.nv else x
        kb = self.kinematics_backend
        if kb is None:
            return self.backend.kinematics(self._params(params, qpos.dtype), qpos)
        return kb.kinematics(kb.default_params(qpos.dtype), qpos)  # the poses need no inertias

    def _pose(self, x, kind: str, i: int, params):
        k = self.kinematics(x, params)
        if kind == "body":
            return k.xpos[i], k.xmat[i]
        return k.site_xpos[i], k.site_xmat[i]

    def _frame_motion(self, x, kind: str, name: str, params, directions):
        """``(dp, w)``, (3, k) each: the frame's world velocity and angular velocity along each
        of the k qvel directions (the columns of `directions`, (nv, k)): the Jacobian for the
        identity, the velocity for qvel itself (one tangent, not nv)."""
        i = self._id(kind, name)
        qpos = self.split(x)[0]
        qm = self.qpos_manifold

        def pose(dq):
            return self._pose(qm.retract(qpos, dq), kind, i, params)

        (_, R0), along = jax.linearize(pose, jnp.zeros(self.nv, qpos.dtype))
        dp, dR = jax.vmap(along, in_axes=1, out_axes=-1)(directions)  # (3, k), (3, 3, k)
        # the angular velocity w of dR: [w]x = dR R^T
        W = jnp.einsum("ijk,lj->ilk", dR, R0)
        return dp, jnp.stack([W[2, 1], W[0, 2], W[1, 0]])

    def _frame_jacobian(self, x, kind: str, name: str, params):
        return self._frame_motion(x, kind, name, params, jnp.eye(self.nv, dtype=jnp.asarray(x).dtype))

    def _frame_velocity(self, x, kind: str, name: str, params):
        v, w = self._frame_motion(x, kind, name, params, self.split(x)[1][:, None])
        return v[:, 0], w[:, 0]

    def body_position(self, x, name: str, params=None):
        """(3,) world position of the body's frame (MuJoCo's ``xpos``) at state (or qpos) x."""
        return self._pose(jnp.asarray(x), "body", self._id("body", name), params)[0]

    def body_rotation(self, x, name: str, params=None):
        """(3, 3) rotation matrix of the body's frame in the world (MuJoCo's ``xmat``)."""
        return self._pose(jnp.asarray(x), "body", self._id("body", name), params)[1]

    def body_quaternion(self, x, name: str, params=None):
        """(4,) unit quaternion (w, x, y, z), w >= 0, of the body's frame in the world."""
        return _quat_from_matrix(self.body_rotation(x, name, params))

    def site_position(self, x, name: str, params=None):
        """(3,) world position of the site (MuJoCo's ``site_xpos``) at state (or qpos) x."""
        return self._pose(jnp.asarray(x), "site", self._id("site", name), params)[0]

    def site_rotation(self, x, name: str, params=None):
        """(3, 3) rotation matrix of the site's frame in the world (MuJoCo's ``site_xmat``)."""
        return self._pose(jnp.asarray(x), "site", self._id("site", name), params)[1]

    def site_quaternion(self, x, name: str, params=None):
        """(4,) unit quaternion (w, x, y, z), w >= 0, of the site's frame in the world."""
        return _quat_from_matrix(self.site_rotation(x, name, params))

    def site_jacobian(self, x, name: str, params=None):
        """``(jacp, jacr)``, each (3, nv): the site's world linear and angular velocity per
        unit qvel (MuJoCo's ``mj_jacSite``). `x` is a full state."""
        return self._frame_jacobian(jnp.asarray(x), "site", name, params)

    def body_jacobian(self, x, name: str, params=None):
        """``(jacp, jacr)``, each (3, nv), of the body frame's origin (MuJoCo's
        ``mj_jacBody``). `x` is a full state."""
        return self._frame_jacobian(jnp.asarray(x), "body", name, params)

    def site_velocity(self, x, name: str, params=None):
        """``(v, w)``: the site's (3,) world linear and angular velocity at state x."""
        return self._frame_velocity(jnp.asarray(x), "site", name, params)

    def body_velocity(self, x, name: str, params=None):
        """``(v, w)``: the body frame's (3,) world linear and angular velocity at state x."""
        return self._frame_velocity(jnp.asarray(x), "body", name, params)

    def joint_position(self, x, name: str):
        """The joint's qpos entries (1 for hinge and slide, 4 for ball, 7 for free)."""
        j = self._id("joint", name)
        a = int(self.mj_model.jnt_qposadr[j])
        return jnp.asarray(x)[a: a + (7, 4, 1, 1)[int(self.mj_model.jnt_type[j])]]

    def joint_velocity(self, x, name: str):
        """The joint's qvel entries (1, 3 or 6)."""
        j = self._id("joint", name)
        a = self.nq + int(self.mj_model.jnt_dofadr[j])
        return jnp.asarray(x)[a: a + (6, 3, 1, 1)[int(self.mj_model.jnt_type[j])]]

    def sensor(self, x, name: str, params=None):
        """The model's sensor `name` at state x, for the kinds computed from the state:
        jointpos, jointvel, framepos, framequat, framexaxis, frameyaxis, framezaxis,
        framelinvel and frameangvel, of a site or a body (world frame; no ``reftype``).

        Raises:
            ValueError: No such sensor (the message lists the names).
            NotImplementedError: A kind of sensor, or a reference frame, not computed here.
        """
        m = self.mj_model
        s = self._id("sensor", name)
        st, obj, oid = int(m.sensor_type[s]), int(m.sensor_objtype[s]), int(m.sensor_objid[s])
        T = mujoco.mjtSensor
        x = jnp.asarray(x)
        if st == T.mjSENS_JOINTPOS:
            return self.joint_position(x, mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, oid))
        if st == T.mjSENS_JOINTVEL:
            return self.joint_velocity(x, mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, oid))
        frame = {int(mujoco.mjtObj.mjOBJ_SITE): "site", int(mujoco.mjtObj.mjOBJ_BODY): "inertial",
                 int(mujoco.mjtObj.mjOBJ_XBODY): "body"}.get(obj)
        kinds = (T.mjSENS_FRAMEPOS, T.mjSENS_FRAMEQUAT, T.mjSENS_FRAMEXAXIS, T.mjSENS_FRAMEYAXIS,
                 T.mjSENS_FRAMEZAXIS, T.mjSENS_FRAMELINVEL, T.mjSENS_FRAMEANGVEL)
        if st not in kinds or frame is None or int(m.sensor_reftype[s]) != int(mujoco.mjtObj.mjOBJ_UNKNOWN):
            raise NotImplementedError(f"{self.name}: the sensor {name!r} ({mujoco.mjtSensor(st).name}) is not "
                                      "computed by jilqr (supported: jointpos, jointvel, framepos, framequat, "
                                      "frame[xyz]axis of a site, body or xbody, framelinvel and frameangvel of a "
                                      "site or xbody; no reftype)")
        oname = mujoco.mj_id2name(m, obj, oid)
        if frame == "inertial":  # MuJoCo's objtype="body" is the body's inertial frame
            if st in (T.mjSENS_FRAMELINVEL, T.mjSENS_FRAMEANGVEL):
                raise NotImplementedError(f"{self.name}: the velocity sensor {name!r} on a body's inertial frame is "
                                          "not computed by jilqr: put it on a site or use objtype=\"xbody\"")
            xpos, xmat = self._pose(x, "body", oid, params)
            ipos, iquat = np.asarray(m.body_ipos[oid]), np.asarray(m.body_iquat[oid])
            Ri = np.zeros(9)
            mujoco.mju_quat2Mat(Ri, iquat)
            pos, R = xpos + xmat @ jnp.asarray(ipos, xmat.dtype), xmat @ jnp.asarray(Ri.reshape(3, 3), xmat.dtype)
        else:
            pos, R = self._pose(x, frame, oid, params)
        if st == T.mjSENS_FRAMEPOS:
            return pos
        if st == T.mjSENS_FRAMEQUAT:
            return _quat_from_matrix(R)
        if st in (T.mjSENS_FRAMEXAXIS, T.mjSENS_FRAMEYAXIS, T.mjSENS_FRAMEZAXIS):
            return R[:, (T.mjSENS_FRAMEXAXIS, T.mjSENS_FRAMEYAXIS, T.mjSENS_FRAMEZAXIS).index(st)]
        v, w = (self.site_velocity if frame == "site" else self.body_velocity)(x, oname, params)
        return v if st == T.mjSENS_FRAMELINVEL else w

    def joint_limits(self, margin: float = 0.0) -> Callable:
        """The ranges of the limited hinge and slide joints as an inequality constraint.

        Returns:
            ``g(x, u, params) -> (2 * n_limited,)``, ``<= 0`` inside the ranges (``lower +
            margin - q`` and ``q - upper + margin``), for `jilqr.Problem`'s `inequality=`
            (its final version is ``lambda x, p: g(x, None, p)``). The rigid backend does
            not model MuJoCo's limit forces; inside the ranges its step equals ``mj_step``.

        Raises:
            ValueError: The model has no limited hinge or slide joint.
        """
        m = self.mj_model
        idx, lo, hi = [], [], []
        for j in range(m.njnt):
            if m.jnt_limited[j] and m.jnt_type[j] in (2, 3):
                idx.append(int(m.jnt_qposadr[j]))
                lo.append(float(m.jnt_range[j, 0]) + margin)
                hi.append(float(m.jnt_range[j, 1]) - margin)
        if not idx:
            raise ValueError(f"{self.name} has no limited hinge or slide joint")
        idx_a, lo_a, hi_a = np.asarray(idx), np.asarray(lo), np.asarray(hi)

        def joint_limits(x, u=None, params=None):
            q = jnp.asarray(x)[idx_a]
            return jnp.concatenate([jnp.asarray(lo_a, q.dtype) - q, q - jnp.asarray(hi_a, q.dtype)])

        return joint_limits

    # ----- helpers for a start --------------------------------------------------------------
    def gravity_compensation(self, x, params=None):
        """(nu,) controls that hold state x still (zero acceleration) as nearly as the
        actuators can, by least squares on the actuators' moments: the gravity-compensating
        initial torques for a robot arm (issue a warm start of ``tile(u, (N, 1))``)."""
        qpos, qvel = self.split(jnp.asarray(x))
        params = self._params(params, qvel.dtype)
        zero = jnp.zeros(self.nu, qvel.dtype)
        a0 = self.backend.qacc(params, qpos, qvel, zero)
        B = jax.jacfwd(lambda u: self.backend.qacc(params, qpos, qvel, u))(zero)
        u, *_ = jnp.linalg.lstsq(B, -a0)
        lo, hi = self.ctrl_bounds()
        return jnp.clip(u, jnp.asarray(lo, u.dtype), jnp.asarray(hi, u.dtype))

    def plant(self, *, noise: float = 0.0, seed: int = 0, mj_model=None):
        """MuJoCo C as the plant of a closed loop (`jilqr.mujoco.MuJoCoPlant`)."""
        return MuJoCoPlant(self, noise=noise, seed=seed, mj_model=mj_model)
