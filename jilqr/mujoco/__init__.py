"""MuJoCo and URDF models as jilqr problems (the optional `mujoco` extra).

``model = jilqr.mujoco.load(source)`` takes an MJCF or URDF file, an XML string, a
`mujoco.MjSpec` or a compiled `mujoco.MjModel`, and gives a `Model`: the state
``x = concat(qpos, qvel)`` on the joints' manifold, one stage of the model's own integrator
(Euler with MuJoCo's implicit damping, implicitfast or RK4, equal to ``mj_step``), task-space
helpers (`Model.site_position`, `Model.body_jacobian`, `Model.sensor`, ...), the joint
ranges as constraints (`Model.joint_limits`), the ctrlrange as bounds (`Model.ctrl_bounds`),
and MuJoCo C as the plant of a closed loop (`Model.plant`).

Two dynamics backends sit behind the one `Model` (``load(..., backend=...)``):

- ``"rigid"``: rigid-body dynamics in pure JAX (forward kinematics, Newton-Euler, a
  factorized mass matrix) with analytical derivatives, for models without contacts,
  tendons or equality constraints; it does not model MuJoCo's joint-limit forces (inside
  the ranges its step equals ``mj_step``);
- ``"mjx"``: MuJoCo's MJX, for everything MJX compiles, contacts and constraints included.

``backend="auto"`` (the default) takes the rigid backend wherever the model allows it.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from ._mjx import MJXBackend
from ._mjx import MJXParams as MJXParams
from ._model import Model as Model
from ._plant import MuJoCoC as MuJoCoC
from ._plant import MuJoCoPlant as MuJoCoPlant
from ._rigid import Kinematics as Kinematics
from ._rigid import RigidBackend as RigidBackend
from ._rigid import RigidParams as RigidParams
from ._rigid import UnsupportedModel as UnsupportedModel
from ._source import ModelError as ModelError
from ._source import compile_source
from ._source import contact_pairs as contact_pairs
from ._task import TaskCost as TaskCost
from ._task import TaskModel as TaskModel
from ._task import TaskParams as TaskParams
from ._task import task_system as task_system
from .examples import ACROBOT_XML as ACROBOT_XML
from .examples import CARTPOLE_XML as CARTPOLE_XML

try:
    import mujoco
except ImportError:  # the optional extra is not installed: `load` says so
    mujoco = None  # type: ignore[assignment]

_BACKENDS = ("auto", "rigid", "mjx")


def load(source, *, backend: str = "auto", substeps: int = 1, meshes: bool = True,
         locked: Mapping[str, Any] | None = None, actuators: str = "auto", package_paths: Sequence[str] = (),
         timestep: float | None = None, name: str | None = None) -> Model:
    """Load a MuJoCo or URDF model for jilqr.

    Args:
        source: An MJCF or URDF file path, an XML string (MJCF or URDF), a `mujoco.MjSpec`,
            or a compiled `mujoco.MjModel`.
        backend: ``"auto"`` (the rigid backend where the model allows it, else MJX),
            ``"rigid"`` or ``"mjx"`` (module docstring).
        substeps: MuJoCo timesteps per jilqr stage (>= 1).
        meshes: ``False`` drops the geometry that only meshes describe (URDF visuals and
            mesh collisions, MJCF mesh geoms); the inertias stay. ``True`` resolves URDF
            mesh paths (``package://NAME/...`` against `package_paths`, ROS_PACKAGE_PATH,
            AMENT_PREFIX_PATH and the URDF's own folders) and drops, with a note, meshes in
            formats MuJoCo does not read (.dae) or that are not found.
        locked: ``{joint name: position}``: joints removed by fixing them there (a hinge's
            angle, a slide's offset, a ball's quaternion, a free joint's pose), as
            pinocchio's ``buildReducedModel`` does; their actuators go with them.
        actuators: ``"auto"`` (a URDF without actuators gets a torque motor of gear 1 per
            joint, its ctrlrange the URDF's effort limit; an MJCF keeps its own), ``"motors"``
            (replace the model's actuators by such motors) or ``"model"`` (keep them).
        package_paths: Extra folders for ``package://`` URIs.
        timestep: The MuJoCo timestep [s] in place of the model's own (a URDF's is
            MuJoCo's default, 0.002 s).
        name: The model's name in messages (default: the file name).

    Returns:
        The `Model`. ``model.notes`` lists what was set aside (MJX-only flags such as
        ``energy``), added (URDF motors) or dropped (meshes), and the URDF's ``<mimic>``
        joints, which are left independent (MuJoCo would constrain them): lock them, or
        couple them in the cost.

    Raises:
        ImportError: The `mujoco` extra is not installed.
        FileNotFoundError: No such file.
        jilqr.mujoco.ModelError: The model does not parse or compile (MuJoCo's message is
            included), a `locked` joint does not exist, the model has no actuator, or the
            chosen backend cannot model an element of it (the message names it and says
            what to do).
        ValueError: A bad `backend`, `substeps` or `actuators`.
    """
    if mujoco is None:
        raise ImportError("jilqr.mujoco needs MuJoCo: pip install 'jilqr[mujoco]'")
    if backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {_BACKENDS}, got {backend!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an int >= 1, got {substeps!r}")
    c = compile_source(source, name=name, locked=locked, meshes=meshes, actuators=actuators,
                       package_paths=package_paths)
    m, notes = c.mj_model, list(c.notes)
    if timestep is not None:
        if not timestep > 0:
            raise ValueError(f"timestep must be > 0, got {timestep!r}")
        m.opt.timestep = float(timestep)  # the compiled model is jilqr's own copy
    if m.nu == 0:
        raise ModelError(f"jilqr.mujoco.load: the model {c.name} has no actuator: nothing to control (a URDF gets "
                         "motors with actuators='auto' or 'motors')")
    if m.na:
        raise ModelError(f"jilqr.mujoco.load: {c.name} has actuators with internal states (na = {m.na}: filters, "
                         "integrators, muscles); jilqr's state is (qpos, qvel) only: make them direct actuators")
    integ = int(m.opt.integrator)
    if integ == int(mujoco.mjtIntegrator.mjINT_IMPLICIT):
        raise ModelError(f"jilqr.mujoco.load: {c.name} asks for integrator=\"implicit\", which jilqr does not follow "
                         "(it includes the Coriolis derivatives): use implicitfast, Euler or RK4")
    pairs = contact_pairs(m)
    be = _backend(m, c.name, backend, pairs, notes)
    if pairs and isinstance(be, MJXBackend):
        shown = ", ".join(f"{a}-{b}" for a, b in pairs[:3]) + (" ..." if len(pairs) > 3 else "")
        notes.append(f"{len(pairs)} geom pairs can touch ({shown}): MJX's contact model is differentiated, and "
                     "its gradients are stiff at contact changes; disable contacts where the task allows")
    kinematics = None
    if isinstance(be, MJXBackend):  # the task space through the rigid tree where it can be built
        try:
            kinematics = RigidBackend.from_mjmodel(m)
        except UnsupportedModel:
            pass
    return Model(c.name, m, be, int(substeps), tuple(notes), c.mimic, kinematics)


def _backend(m, name: str, backend: str, pairs, notes: list[str]):
    if backend == "mjx":
        return MJXBackend.from_mjmodel(m, name)
    reasons = []
    if pairs:
        shown = ", ".join(f"{a}-{b}" for a, b in pairs[:3]) + (" ..." if len(pairs) > 3 else "")
        reasons.append(f"{len(pairs)} geom pairs can touch ({shown})")
    else:
        try:
            return RigidBackend.from_mjmodel(m)
        except UnsupportedModel as e:
            reasons.append(str(e))
    if backend == "rigid":
        raise ModelError(f"jilqr.mujoco.load: the rigid backend cannot model {name}: {'; '.join(reasons)}. Use "
                         "backend='mjx', or remove what it names")
    notes.append(f"backend 'mjx': the rigid backend cannot model it ({'; '.join(reasons)})")
    return MJXBackend.from_mjmodel(m, name)
