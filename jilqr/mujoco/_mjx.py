"""The MJX dynamics backend: MuJoCo's accelerations (``mjx.forward``, constraints and contacts
included) and forward kinematics, for any model that MJX compiles."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import io
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._rigid import Kinematics, clip_closed
from ._source import ModelError

try:
    import mujoco

    with contextlib.redirect_stdout(io.StringIO()):  # MJX prints that its optional Warp backend is missing
        from mujoco import mjx
except ImportError:  # the optional extra is not installed: `jilqr.mujoco.load` says so
    mujoco = None  # type: ignore[assignment]
    mjx = None  # type: ignore[assignment]


class MJXParams(NamedTuple):
    """The model fields that the MJX backend's dynamics read from ``params``.

    Attributes:
        body_mass: (nbody,) body masses [kg].
        dof_damping: (nv,) joint damping.
    """

    body_mass: Any
    dof_damping: Any


@dataclasses.dataclass(frozen=True, eq=False)
class MJXBackend:
    """MJX's ``forward`` and ``kinematics`` on a compiled model. Hashed by identity."""

    mj_model: Any
    mjx_model: Any
    ctrl_lo: Any  # (nu,) numpy, -inf where MuJoCo does not clamp
    ctrl_hi: Any

    @classmethod
    def from_mjmodel(cls, m, name: str) -> "MJXBackend":
        # jilqr integrates itself (the Model's integrator), so MJX's own integrator setting
        # does not matter: put_model refuses some that jilqr follows
        m2 = copy.copy(m)
        m2.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        # jilqr clamps ctrl itself (`clip_closed`: MJX's jnp.clip halves the derivative of
        # a control exactly on its bound, where the box QP puts it)
        m2.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL)
        try:
            with warnings.catch_warnings():  # MJX's advice on meshes for its collision detection
                warnings.filterwarnings("ignore", message="Mesh .* has a coplanar face", category=UserWarning)
                mjx_model = mjx.put_model(m2)
        except NotImplementedError as e:
            raise ModelError(f"jilqr.mujoco.load: MJX does not support {e} in {name}; remove it from the model, "
                             "or use backend='rigid' where the model allows") from e
        clamp = (np.asarray(m.actuator_ctrllimited, bool)
                 & (not m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL)))
        rng = np.asarray(m.actuator_ctrlrange, float).reshape(m.nu, 2)
        return cls(m, mjx_model, np.where(clamp, rng[:, 0], -np.inf), np.where(clamp, rng[:, 1], np.inf))

    def default_params(self, dtype=None) -> MJXParams:
        dtype = dtype or jnp.asarray(0.0).dtype
        return MJXParams(jnp.asarray(self.mj_model.body_mass, dtype), jnp.asarray(self.mj_model.dof_damping, dtype))

    def _model(self, params):
        m = self.mjx_model
        if params is not None:
            m = m.replace(body_mass=jnp.asarray(params.body_mass, m.body_mass.dtype),
                          dof_damping=jnp.asarray(params.dof_damping, m.dof_damping.dtype))
        return m

    def qacc(self, params, qpos, qvel, ctrl, diag=None):
        """(nv,) accelerations of ``mjx.forward``; with `diag` (nv,), those of
        ``(M + diag(diag)) qacc = M qacc_forward`` (the implicit integrators' velocity step).

        A `jax.jit` of its own: a solve uses the dynamics several times (the first rollout,
        the line search, the derivatives), and MJX is traced once for all of them instead
        of once per use (the jitted function's trace is reused; vmap and jvp transform it)."""
        return _qacc(self, params, qpos, qvel, ctrl, diag)

    def _qacc(self, params, qpos, qvel, ctrl, diag):
        m = self._model(params)
        ctrl = clip_closed(ctrl, jnp.asarray(self.ctrl_lo, ctrl.dtype), jnp.asarray(self.ctrl_hi, ctrl.dtype))
        d = mjx.forward(m, mjx.make_data(m).replace(qpos=qpos, qvel=qvel, ctrl=ctrl))
        qacc = d.qacc.astype(qvel.dtype)
        if diag is None:
            return qacc
        M = mjx.full_m(m, d).astype(qvel.dtype)
        # a zero diag (an undamped model's Euler step) is the explicit step: qacc itself
        return jnp.where(jnp.any(diag != 0), jnp.linalg.solve(M + jnp.diag(diag), M @ qacc), qacc)

    def kinematics(self, params, qpos) -> Kinematics:
        """Body and site poses of ``mjx.kinematics`` (jitted on its own, as `qacc`)."""
        return _kinematics(self, params, qpos)

    def _kinematics(self, params, qpos) -> Kinematics:
        m = self._model(params)
        d = mjx.kinematics(m, mjx.make_data(m).replace(qpos=qpos))
        dt = qpos.dtype
        return Kinematics(d.xpos.astype(dt), d.xmat.astype(dt), d.site_xpos.astype(dt), d.site_xmat.astype(dt))


@functools.partial(jax.jit, static_argnums=0)
def _qacc(backend: MJXBackend, params, qpos, qvel, ctrl, diag):
    return backend._qacc(params, qpos, qvel, ctrl, diag)


@functools.partial(jax.jit, static_argnums=0)
def _kinematics(backend: MJXBackend, params, qpos):
    return backend._kinematics(params, qpos)
