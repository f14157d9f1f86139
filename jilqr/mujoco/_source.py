"""From what a user brings (an MJCF or URDF file, an XML string, a `mujoco.MjSpec`, a compiled
`mujoco.MjModel`) to one compiled `mujoco.MjModel` that jilqr can plan with, and the notes
of what was set aside on the way.

URDF files get what MuJoCo's own URDF reader leaves out for planning: static bodies kept (so
that a cost can name the hand), torque motors on the joints, ``package://`` mesh paths
resolved (or the geometry dropped, inertias kept), and ``<mimic>`` joints reported instead of
silently constrained. ``locked=`` removes joints by fixing them at given positions, as
pinocchio's ``buildReducedModel`` does.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import re
import xml.etree.ElementTree as ET
from typing import Any, Mapping, Sequence

import numpy as np

try:
    import mujoco
except ImportError:  # the optional extra is not installed: `compile_source` says so
    mujoco = None  # type: ignore[assignment]

# MuJoCo's mesh formats (mj_loadMesh); anything else (.dae) cannot be read
_MESH_FORMATS = (".stl", ".obj", ".msh")


class ModelError(ValueError):
    """A model that jilqr cannot load as given: the message names the model, the element
    and what to do."""


@dataclasses.dataclass(frozen=True)
class Compiled:
    """The compiled model, its name, where it came from and the loader's notes."""

    mj_model: Any
    name: str
    kind: str  # "mjcf", "urdf", "spec" or "mjmodel"
    notes: tuple[str, ...]
    mimic: tuple[tuple[str, str], ...]  # (joint, the joint it mimics) of the URDF


def _require_mujoco():
    if mujoco is None:
        raise ImportError("jilqr.mujoco needs MuJoCo: pip install 'jilqr[mujoco]'")


def _is_urdf_text(text: str) -> bool:
    head = re.sub(r"<\?xml[^>]*\?>|<!--.*?-->", "", text, flags=re.S).lstrip()
    return head.startswith("<robot")


def _package_roots(path: str | None, package_paths: Sequence[str]) -> list[str]:
    """The folders in which ``package://NAME/...`` is looked up as ``folder/NAME/...``: the
    caller's, then ROS_PACKAGE_PATH and AMENT_PREFIX_PATH/share, then the URDF file's own
    ancestors (a URDF inside ``share/NAME/...`` finds its package)."""
    roots = [os.path.abspath(p) for p in package_paths]
    for var, sub in (("ROS_PACKAGE_PATH", ""), ("AMENT_PREFIX_PATH", "share")):
        roots += [os.path.join(p, sub) for p in os.environ.get(var, "").split(os.pathsep) if p]
    if path is not None:
        d = os.path.dirname(os.path.abspath(path))
        while True:
            roots.append(os.path.dirname(d))
            parent = os.path.dirname(d)
            if parent == d:
                break
            d = parent
    return roots


def _resolve_package(uri: str, roots: Sequence[str]) -> str | None:
    rest = uri[len("package://"):]
    pkg, _, rel = rest.partition("/")
    for root in roots:
        cand = os.path.join(root, pkg, rel)
        if os.path.exists(cand):
            return cand
    return None


def _urdf_prepare(text: str, path: str | None, name: str, meshes: bool, package_paths: Sequence[str],
                  notes: list[str]) -> tuple[str, dict[str, float], list[tuple[str, str]]]:
    """The URDF text MuJoCo should read: static bodies kept, meshes resolved or dropped.
    Returns it with each joint's effort limit and the URDF's ``<mimic>`` pairs."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ModelError(f"jilqr.mujoco.load: the URDF {name} does not parse: {e}") from e
    effort: dict[str, float] = {}
    mimic: list[tuple[str, str]] = []
    for j in root.iter("joint"):
        jname = j.get("name", "")
        lim = j.find("limit")
        if lim is not None:
            effort[jname] = float(lim.get("effort", "0"))
        m = j.find("mimic")
        if m is not None:
            mimic.append((jname, m.get("joint", "")))
    roots = _package_roots(path, package_paths)
    dropped = {"dae": 0, "missing": 0, "all": 0}
    base = os.path.dirname(os.path.abspath(path)) if path is not None else os.getcwd()
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in list(link.findall(tag)):
                mesh = el.find("geometry/mesh")
                if not meshes:
                    if mesh is not None or tag == "visual":
                        link.remove(el)
                        dropped["all"] += 1
                    continue
                if mesh is None:
                    continue
                fn = mesh.get("filename", "")
                if fn.startswith("package://"):
                    resolved = _resolve_package(fn, roots)
                elif fn.startswith("file://"):
                    resolved = fn[len("file://"):]
                else:
                    resolved = fn if os.path.isabs(fn) else os.path.join(base, fn)
                if resolved is None or not os.path.exists(resolved):
                    link.remove(el)
                    dropped["missing"] += 1
                elif not resolved.lower().endswith(_MESH_FORMATS):
                    link.remove(el)
                    dropped["dae"] += 1
                else:
                    mesh.set("filename", os.path.abspath(resolved))
    if dropped["all"]:
        notes.append(f"meshes=False: {dropped['all']} visual and mesh collision elements dropped (inertias kept)")
    if dropped["dae"]:
        notes.append(f"{dropped['dae']} geometry elements dropped: their meshes are in a format MuJoCo does not "
                     "read (MuJoCo reads .stl, .obj and .msh; the dynamics need only the inertias)")
    if dropped["missing"]:
        notes.append(f"{dropped['missing']} geometry elements dropped: their mesh files were not found (give "
                     "package_paths= for package:// paths; the dynamics need only the inertias)")
    # MuJoCo's own compiler options for a URDF: keep the static bodies (a cost may name the
    # hand or the tool frame), keep the visual geoms only when meshes are wanted
    mj = root.find("mujoco")
    if mj is None:
        mj = ET.SubElement(root, "mujoco")
    comp = mj.find("compiler")
    if comp is None:
        comp = ET.SubElement(mj, "compiler")
    comp.set("fusestatic", "false")
    comp.set("discardvisual", "false" if meshes else "true")
    comp.set("strippath", "false")
    return ET.tostring(root, encoding="unicode"), effort, mimic


def _spec_from(source, name_hint: str | None, meshes: bool, package_paths: Sequence[str],
               notes: list[str]):
    """(spec, name, kind, efforts, mimic) for every kind of source but a compiled MjModel."""
    if isinstance(source, mujoco.MjSpec):
        return source, name_hint or (source.modelname or "<spec>"), "spec", {}, []
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError("jilqr.mujoco.load: source must be a file path, an XML string, a mujoco.MjSpec or a "
                        f"mujoco.MjModel, got {type(source).__name__}")
    text = os.fspath(source)
    is_file = "<" not in text
    path = None
    if is_file:
        if not os.path.exists(text):
            raise FileNotFoundError(f"jilqr.mujoco.load: no model file {text!r}")
        path = text
        with open(path) as fh:
            content = fh.read()
        name = os.path.basename(path)
    else:
        content, name = text, name_hint or "<xml>"
    if _is_urdf_text(content):
        prepared, effort, mimic = _urdf_prepare(content, path, name, meshes, package_paths, notes)
        try:
            spec = mujoco.MjSpec.from_string(prepared)
        except Exception as e:
            raise ModelError(f"jilqr.mujoco.load: the URDF {name} does not load: {e}") from e
        return spec, name, "urdf", effort, mimic
    try:
        spec = mujoco.MjSpec.from_file(path) if path is not None else mujoco.MjSpec.from_string(content)
    except Exception as e:
        raise ModelError(f"jilqr.mujoco.load: the MJCF model {name} does not load: {e}") from e
    if not is_file and name_hint is None and spec.modelname and spec.modelname != "MuJoCo Model":
        name = spec.modelname
    if not meshes:
        _drop_mjcf_meshes(spec, name, notes)
    return spec, name, "mjcf", {}, []


def _drop_mjcf_meshes(spec, name: str, notes: list[str]) -> None:
    dropped = 0
    for body in spec.bodies:
        mesh_geoms = [g for g in body.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH]
        if mesh_geoms and not body.explicitinertial:
            raise ModelError(f"jilqr.mujoco.load: meshes=False, but the body {body.name!r} of {name} takes its "
                             "inertia from its mesh geoms: keep the meshes (meshes=True), or give the body an "
                             "explicit <inertial>")
        for g in mesh_geoms:
            spec.delete(g)
            dropped += 1
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    if dropped:
        notes.append(f"meshes=False: {dropped} mesh geoms dropped (inertias kept)")


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _quat_rotate(q, v):
    qv = _quat_mul(_quat_mul(q, np.concatenate([[0.0], v])), q * np.array([1.0, -1, -1, -1]))
    return qv[1:]


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _lock(spec, name: str, locked: Mapping[str, Any], notes: list[str]) -> None:
    """Fix each locked joint at its position: the body's frame absorbs the joint's motion
    at that position (pinocchio's buildReducedModel), then the joint is deleted, with the
    actuators and equality constraints that act on it."""
    joints = {j.name: j for j in spec.joints}
    for jname, value in locked.items():
        if jname not in joints:
            raise ModelError(f"jilqr.mujoco.load: locked= names the joint {jname!r}, which {name} does not have; "
                             f"its joints are {sorted(joints)}")
        j = joints[jname]
        body = j.parent
        if len(body.joints) > 1:
            raise ModelError(f"jilqr.mujoco.load: cannot lock {jname!r}: its body {body.name!r} has "
                             f"{len(body.joints)} joints, and locking one joint of several on a body is not "
                             "supported")
        value = np.atleast_1d(np.asarray(value, float))
        pos, quat = np.asarray(body.pos, float), np.asarray(body.quat, float)
        quat = quat / np.linalg.norm(quat)
        jt = j.type
        if jt == mujoco.mjtJoint.mjJNT_HINGE:
            if value.shape != (1,):
                raise ModelError(f"jilqr.mujoco.load: the hinge {jname!r} is locked at one angle, got {value}")
            r = _axis_angle(j.axis, value[0] - j.ref)
            p = np.asarray(j.pos, float)
            pos = pos + _quat_rotate(quat, p - _quat_rotate(r, p))
            quat = _quat_mul(quat, r)
        elif jt == mujoco.mjtJoint.mjJNT_SLIDE:
            if value.shape != (1,):
                raise ModelError(f"jilqr.mujoco.load: the slide {jname!r} is locked at one position, got {value}")
            axis = np.asarray(j.axis, float) / np.linalg.norm(j.axis)
            pos = pos + _quat_rotate(quat, axis * (value[0] - j.ref))
        elif jt == mujoco.mjtJoint.mjJNT_BALL:
            if value.shape != (4,):
                raise ModelError(f"jilqr.mujoco.load: the ball joint {jname!r} is locked at a quaternion (4,), "
                                 f"got {value}")
            r = value / np.linalg.norm(value)
            p = np.asarray(j.pos, float)
            pos = pos + _quat_rotate(quat, p - _quat_rotate(r, p))
            quat = _quat_mul(quat, r)
        else:  # free: the pose in the parent's frame
            if value.shape != (7,):
                raise ModelError(f"jilqr.mujoco.load: the free joint {jname!r} is locked at a pose (7,), got {value}")
            pos, quat = value[:3], value[3:] / np.linalg.norm(value[3:])
        body.pos, body.quat = pos, quat
        for act in list(spec.actuators):
            if act.target == jname and act.trntype == mujoco.mjtTrn.mjTRN_JOINT:
                spec.delete(act)
                notes.append(f"the actuator {act.name or '(unnamed)'} of the locked joint {jname!r} is removed")
        for eq in list(spec.equalities):
            if eq.type == mujoco.mjtEq.mjEQ_JOINT and jname in (eq.name1, eq.name2):
                spec.delete(eq)
        spec.delete(j)
    if locked:
        notes.append(f"locked: {', '.join(f'{k}={np.asarray(v).tolist()}' for k, v in locked.items())}")


def _add_motors(spec, efforts: Mapping[str, float], notes: list[str]) -> None:
    """A torque (or force) motor of gear 1 on each hinge and slide joint, its ctrlrange the
    URDF's effort limit where it gives one."""
    n = 0
    for j in spec.joints:
        if j.type not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            continue
        a = spec.add_actuator(name=j.name, target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gear[0] = 1.0
        e = efforts.get(j.name, 0.0)
        if e > 0:
            a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            a.ctrlrange = [-e, e]
        else:
            a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        n += 1
    notes.append(f"URDF: {n} torque motors added, one per joint (gear 1, ctrlrange from the effort limits)")


# Flags that do not change the dynamics but that MJX refuses: set aside with a note
_ENABLE_ASIDE = ("mjENBL_ENERGY",)


def _set_aside(option, notes: list[str]) -> None:
    """Clear the flags of `_ENABLE_ASIDE` in `option` (an MjSpec's or an MjModel's), with a note."""
    for flag in _ENABLE_ASIDE:
        bit = int(getattr(mujoco.mjtEnableBit, flag))
        if option.enableflags & bit:
            option.enableflags &= ~bit
            flag_name = flag.split("_", 1)[1].lower()
            notes.append(f"<flag {flag_name}=\"enable\"/> set aside: it computes energies for display and does not "
                         "change the dynamics")


def compile_source(source, *, name: str | None = None, locked: Mapping[str, Any] | None = None,
                   meshes: bool = True, actuators: str = "auto", package_paths: Sequence[str] = ()) -> Compiled:
    """The compiled model of `source` and the loader's notes (`jilqr.mujoco.load`'s
    arguments)."""
    _require_mujoco()
    notes: list[str] = []
    locked = dict(locked or {})
    if actuators not in ("auto", "motors", "model"):
        raise ValueError(f"actuators must be 'auto', 'motors' or 'model', got {actuators!r}")
    if isinstance(source, mujoco.MjModel):
        if locked or not meshes:
            raise ModelError("jilqr.mujoco.load: locked= and meshes=False need the model's source (a file, an XML "
                             "string or a mujoco.MjSpec), not a compiled mujoco.MjModel")
        m = copy.copy(source)  # never change the caller's model
        _set_aside(m.opt, notes)
        return Compiled(m, name or "<MjModel>", "mjmodel", tuple(notes), ())
    spec, name, kind, efforts, mimic = _spec_from(source, name, meshes, package_paths, notes)
    mimic_kept = [(a, b) for a, b in mimic if a not in locked and b not in locked]
    _lock(spec, name, locked, notes)
    if kind == "urdf":
        # MuJoCo turns a <mimic> into a joint equality constraint; jilqr reports it instead
        for eq in list(spec.equalities):
            if eq.type == mujoco.mjtEq.mjEQ_JOINT and any({eq.name1, eq.name2} == {a, b} for a, b in mimic_kept):
                spec.delete(eq)
        if mimic_kept:
            notes.append("URDF <mimic>: " + ", ".join(f"{a} mimics {b}" for a, b in mimic_kept)
                         + "; jilqr leaves them independent joints (MuJoCo would add an equality constraint): lock "
                         "them with locked=, or couple them in the cost")
    if actuators == "motors" or (actuators == "auto" and kind == "urdf" and not spec.actuators):
        for a in list(spec.actuators):
            spec.delete(a)
        _add_motors(spec, efforts, notes)
    _set_aside(spec.option, notes)
    try:
        m = spec.compile()
    except Exception as e:
        raise ModelError(f"jilqr.mujoco.load: {name} does not compile: {e}") from e
    return Compiled(m, name, kind, tuple(notes), tuple(mimic_kept))


def contact_pairs(m) -> list[tuple[str, str]]:
    """The geom pairs of a compiled model that MuJoCo's collision detection can bring into
    contact: the explicit ``<pair>`` elements, and every pair of geoms whose contype of one
    AND conaffinity of the other share a bit, except geoms of the same body (or of bodies
    welded together), of a body and its parent when the parent is not the world (the
    ``filterparent`` flag), and of the body pairs named in ``<exclude>``. Empty when
    contacts are disabled (``<flag contact="disable"/>``)."""
    _require_mujoco()
    dis = int(m.opt.disableflags)
    if dis & int(mujoco.mjtDisableBit.mjDSBL_CONTACT) or dis & int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT):
        return []

    def gname(g):
        return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom {g}"

    pairs = [(gname(int(a)), gname(int(b))) for a, b in zip(m.pair_geom1, m.pair_geom2, strict=True)]
    contype, conaff = np.asarray(m.geom_contype), np.asarray(m.geom_conaffinity)
    body, weld, parent = np.asarray(m.geom_bodyid), np.asarray(m.body_weldid), np.asarray(m.body_parentid)
    exclude = {frozenset((int(s >> 16), int(s & 0xFFFF))) for s in np.asarray(m.exclude_signature)}
    filterparent = not dis & int(mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    for i in range(m.ngeom):
        for j in range(i + 1, m.ngeom):
            if not (contype[i] & conaff[j] or contype[j] & conaff[i]):
                continue
            w1, w2 = weld[body[i]], weld[body[j]]
            if w1 == w2:
                continue
            p1, p2 = weld[parent[w1]], weld[parent[w2]]
            if filterparent and w1 != 0 and w2 != 0 and (p1 == w2 or p2 == w1):
                continue
            if frozenset((int(body[i]), int(body[j]))) in exclude:
                continue
            pairs.append((gname(i), gname(j)))
    return pairs
