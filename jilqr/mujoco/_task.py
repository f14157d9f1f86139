"""A task on a loaded model as a `jilqr.systems.System`: a site or body to a target position,
or the joints to a goal configuration. The command line, plots, GIFs and closed loops that
serve the built-in systems then serve the model too (``jilqr solve --model FILE ...``)."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .._problem import Problem
from ..systems._base import MPCSetup, System
from ._model import Model


class TaskModel(NamedTuple):
    """``params.model`` of a task: the stage ``dt`` (read, not varied: the model's timestep is
    compiled in) and the backend's physical parameters (`Model.default_params`)."""

    dt: Any
    physics: Any


class TaskCost(NamedTuple):
    """``params.cost`` of a task: the goal state ``x_des`` (for plots and `goal_error` of a
    configuration task) and the target position (3,) of a reach task."""

    x_des: Any
    target: Any


class TaskParams(NamedTuple):
    model: TaskModel
    cost: TaskCost


def task_system(model: Model, *, site: str | None = None, body: str | None = None, target=None, goal_qpos=None,
                x0=None, horizon: int = 100, position_weight: float = 10.0, final_position_weight: float = 1000.0,
                state_weight: float = 1e-4, velocity_weight: float = 1.0, control_weight: float = 1e-4,
                goal_tol: float = 0.01, mpc_steps: int | None = None, name: str | None = None) -> System:
    """A `jilqr.systems.System` for a task on `model`.

    Reach (`site` or `body` with `target`): running cost ``position_weight * |p - target|^2 +
    state_weight * |x (-) x0|^2 + control_weight * |u|^2`` (times dt, as Crocoddyl's Euler
    models), final cost ``final_position_weight * |p - target|^2 + velocity_weight *
    |qvel|^2``; the goal is reached when ``|p - target| < goal_tol`` [m]. Configuration
    (`goal_qpos`): the same with ``|x (-) x_goal|^2`` in place of the position terms, and the
    goal error the tangent distance to the goal state.

    Args:
        model: A `jilqr.mujoco.Model`.
        site: The site to bring to `target` (or `body`).
        body: The body to bring to `target` (or `site`).
        target: (3,) world position.
        goal_qpos: (nq,) goal configuration (zero velocities), instead of a reach.
        x0: (nq + nv,) initial state (default: ``model.state()``, the reference pose at rest).
        horizon: N of a solve, and of each MPC solve.
        position_weight: The running position weight.
        final_position_weight: The final position weight.
        state_weight: The weight of the state's distance to x0.
        velocity_weight: The final velocity weight.
        control_weight: The control weight.
        goal_tol: The goal test's tolerance.
        mpc_steps: Closed-loop step budget (default 3 * horizon).
        name: The system's name (default: the model's).

    Returns:
        The `System` (``System.problem()`` is the task's `jilqr.Problem`; its initial inputs
        hold the model's gravity-compensating torques at x0).

    Raises:
        ValueError: Neither or both of a reach and a configuration goal, or an unknown name.
    """
    reach = site is not None or body is not None
    if reach == (goal_qpos is not None) or (site is not None and body is not None):
        raise ValueError("task_system: give a site or a body with a target, or a goal_qpos (exactly one)")
    if reach and target is None:
        raise ValueError("task_system: a reach needs target=(x, y, z)")
    M = model.manifold
    x0 = np.asarray(model.state() if x0 is None else x0, float)
    if x0.shape != (model.nq + model.nv,):
        raise ValueError(f"task_system: x0 must have nq + nv = {model.nq + model.nv} entries, got {x0.shape}")
    if reach:
        kind, frame = ("site", str(site)) if site is not None else ("body", str(body))
        model._id(kind, frame)  # an unknown name raises here, listing the names
        position = getattr(model, f"{kind}_position")
        target = np.asarray(target, float).reshape(3)
        x_goal = x0
    else:
        goal_qpos = np.asarray(goal_qpos, float)
        if goal_qpos.shape != (model.nq,):
            raise ValueError(f"task_system: goal_qpos must have nq = {model.nq} entries, got {goal_qpos.shape}")
        x_goal = np.concatenate([goal_qpos, np.zeros(model.nv)])
        target = np.zeros(3)
    dt = model.dt
    x0_ref = jnp.asarray(x0)
    nq = model.nq

    def tracking(x, p):
        if reach:
            e = position(x, frame, p.model.physics) - p.cost.target
            return jnp.sum(e * e)
        d = M.difference(x, p.cost.x_des)
        return jnp.sum(d * d)

    def running_cost(x, u, p):
        d = M.difference(x, x0_ref.astype(x.dtype))
        w = position_weight if reach else state_weight
        reg = 0.0 if not reach else state_weight * jnp.sum(d * d)
        return dt * (w * tracking(x, p) + reg + control_weight * jnp.sum(u * u))

    def final_cost(x, p):
        v = x[nq:]
        return final_position_weight * tracking(x, p) + velocity_weight * jnp.sum(v * v)

    def dynamics(x, u, p):
        return model.step(x, u, p.model.physics)

    def default_params(dtype=None):
        dtype = dtype or jnp.asarray(0.0).dtype
        return TaskParams(TaskModel(jnp.asarray(dt, dtype), model.default_params(dtype)),
                          TaskCost(jnp.asarray(x_goal, dtype), jnp.asarray(target, dtype)))

    def goal_error(x, p):
        if reach:
            return jnp.linalg.norm(position(x, frame, p.model.physics) - p.cost.target)
        return jnp.linalg.norm(M.difference(x, p.cost.x_des))

    lo, hi = model.ctrl_bounds()
    u_hold = np.asarray(model.gravity_compensation(jnp.asarray(x0)))

    def initial_inputs(N, p):
        return jnp.tile(jnp.asarray(u_hold, p.cost.x_des.dtype), (N, 1))

    kin_bodies = list(range(1, model.mj_model.nbody))
    parents = np.asarray(model.mj_model.body_parentid)
    i, j = _drawing_plane(model, x0)

    def draw(ax, x, p, *, alpha=1.0, color=None):
        xp = np.asarray(model.kinematics(jnp.asarray(x)[:nq]).xpos)
        artists = []
        for b in kin_bodies:  # the kinematic tree, projected on the plane it moves in most
            a = parents[b]
            artists += ax.plot([xp[a, i], xp[b, i]], [xp[a, j], xp[b, j]], "-o", color=color or "C0", alpha=alpha,
                               ms=3)
        if reach:
            pt = np.asarray(position(jnp.asarray(x), frame))
            artists += ax.plot([pt[i]], [pt[j]], "o", color="C1", alpha=alpha, ms=5)
            artists += ax.plot([target[i]], [target[j]], "x", color="C3", ms=8)
        return artists

    problem = Problem(dynamics, running_cost, final_cost, state=M)
    labels_q = [f"q{i}" for i in range(model.nq)]
    labels_v = [f"v{i}" for i in range(model.nv)]
    return System(
        name=name or model.name, description=f"{model.name}: " + (f"{kind} {frame} to {target.tolist()}" if reach
                                                                   else "to a goal configuration"),
        problems=(("reach" if reach else "configuration", problem),), default_params=default_params, dt=dt,
        horizon=horizon, x0=tuple(x0), x_goal=tuple(x_goal), goal_error=goal_error, goal_tol=goal_tol,
        state_labels=tuple(labels_q + labels_v), input_labels=tuple(f"u{i}" for i in range(model.nu)),
        angle_indices=(), draw=draw, initial_inputs=initial_inputs, continuous_dynamics=None,
        integrator=model.integrator.lower(), sources=f"jilqr.mujoco.load({model.name!r})",
        mpc=MPCSetup(horizon, mpc_steps or 3 * horizon),
        input_bounds=None if not np.all(np.isfinite(np.r_[lo, hi])) else (tuple(lo), tuple(hi)),
    )


def _drawing_plane(model: Model, x0) -> tuple[int, int]:
    """The two world axes along which the bodies move most, over random configurations
    (a planar reacher draws in x-y, an arm hanging in x-z)."""
    m = model.mj_model
    rng = np.random.default_rng(0)
    spread = []
    for _ in range(8):
        qpos = np.array(x0[: model.nq])
        for jnt in range(m.njnt):
            if m.jnt_type[jnt] in (2, 3):
                lo, hi = m.jnt_range[jnt] if m.jnt_limited[jnt] else (-np.pi, np.pi)
                qpos[m.jnt_qposadr[jnt]] = rng.uniform(lo, hi)
        spread.append(np.asarray(model.kinematics(jnp.asarray(qpos)).xpos))
    var = np.var(np.stack(spread), axis=(0, 1))
    i, j = sorted(np.argsort(var)[-2:].tolist())
    return int(i), int(j)
