"""Deploying a plan on MuJoCo C: `jilqr.mpc.step` plans on the MJX model, the plant is
``mujoco.mj_step`` on its own `MjData`, stepped from a Python loop. The real-time factor.

This is how a robotics user deploys: the controller is one jitted MPC step; the robot (here
MuJoCo C, standing in for it) lives outside JAX. The plant enters the step through
`jilqr.mujoco.MuJoCoPlant` (``model.plant()``: an ordered ``io_callback``, each step applies
its input exactly once and reads back the measured qpos, qvel), so the warm start of the next
plan starts from the measured state.

The system is the MJCF cart-pole `jilqr.mujoco.CARTPOLE_XML` (two MuJoCo steps of 0.025 s per
0.05 s stage) with jilqr's cart-pole costs on the stored state, from hanging at rest.
``--mass-scale S`` makes the plant's pole S times as heavy as the model's (an unmodelled
mismatch that the feedback of MPC absorbs).

Reported: whether the measured state reached the upright (the cart-pole's goal test), the
steps, the compile time of the step, the median and 95th-percentile wall time of a step
after it (solve + the MuJoCo C call), and the real-time factor ``stage dt / median step``
(above 1: faster than real time).

Usage: ``python benchmarks/mujoco_c_plant.py [--mass-scale 1.1] [--out benchmarks/results/mujoco_c_plant.json]``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import _harness  # noqa: E402
import mujoco  # noqa: E402

import jilqr  # noqa: E402
import jilqr.systems  # noqa: E402
from jilqr import mujoco as mjx  # noqa: E402
from jilqr.systems import cartpole as C  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--mass-scale", type=float, default=1.1, help="the plant's pole mass / the model's")
    ap.add_argument("--max-steps", type=int, default=200)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    model = mjx.load(mjx.CARTPOLE_XML, substeps=2, backend="mjx")
    P = C.default_params(jnp.float64)
    s = jilqr.systems.get("cartpole")
    problem = model.problem(lambda x, u, p: C.running_cost(x, u, P), lambda x, p: C.final_cost(x, P))
    opts = jilqr.mpc.MPCOptions(goal_error=lambda x, p: s.goal_error(x, P), goal_tol=s.goal_tol,
                                max_steps=a.max_steps)

    # the plant: MuJoCo C (`Model.plant`), with its own model (pole mass scaled) and data
    plant_model = mujoco.MjModel.from_xml_string(mjx.CARTPOLE_XML)
    pole = mujoco.mj_name2id(plant_model, mujoco.mjtObj.mjOBJ_BODY, "pole")
    plant_model.body_mass[pole] *= a.mass_scale
    plant = model.plant(mj_model=plant_model)
    data = plant.simulation.data
    x0 = jnp.zeros(4)
    state = jilqr.mpc.init_state(problem, x0, s.initial_inputs(s.mpc.horizon, P), None)
    step = jax.jit(lambda state, t: jilqr.mpc.step(problem, state, None, jax.random.PRNGKey(0), 0.0, opts,
                                                   plant=plant, t=t))
    t0 = time.perf_counter()
    compiled = step.lower(state, 0).compile()
    compile_s = time.perf_counter() - t0

    walls, reached, steps = [], False, 0
    for t in range(a.max_steps):
        t1 = time.perf_counter()
        state, info, _ = compiled(state, t)
        jax.block_until_ready(state)
        walls.append(time.perf_counter() - t1)
        steps = t + 1
        if float(s.goal_error(jnp.asarray(np.concatenate([data.qpos, data.qvel])), P)) < s.goal_tol:
            reached = True
            break
    walls = np.asarray(walls[1:] if len(walls) > 1 else walls)  # the first call carries dispatch set-up
    dt = s.dt
    out = {
        "machine": _harness.machine_info(), "stamp": _harness.stamp(), "command": "python benchmarks/mujoco_c_plant.py"
        + f" --mass-scale {a.mass_scale:g}", "mass_scale": a.mass_scale, "reached": reached, "steps": steps,
        "compile_s": compile_s, "median_step_ms": 1e3 * float(np.median(walls)),
        "p95_step_ms": 1e3 * float(np.percentile(walls, 95)), "stage_dt_s": dt,
        "realtime_factor": dt / float(np.median(walls)), "plant_realtime_factor": plant.realtime_factor,
        "final_measured_state": [float(v) for v in np.concatenate([data.qpos, data.qvel])],
    }
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k != "machine"}, indent=1))


if __name__ == "__main__":
    main()
