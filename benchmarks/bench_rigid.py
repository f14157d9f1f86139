"""The rigid-body backend (`jilqr.mujoco.RigidBackend`) on a 7-DoF Panda arm, against pinocchio.

The arm is the Franka Panda of example-robot-data (the URDF of the `bench` extra's
`example-robot-data`), fingers locked by pinocchio's `buildReducedModel`, written to an MJCF
from pinocchio's own joint placements and inertias (so both sides hold the same model, with
no armature, damping or joint limits). Timed, 100 stages vmapped, on this machine's CPU:

- ``forward``: `RigidBackend.qacc`;
- three ways to get ``∂qacc/∂(qpos, qvel, ctrl)`` with `jax.jacfwd`:
  - ``jacfwd_autodiff``: JAX differentiates the whole `qacc` (kinematics, CRBA, Cholesky, solve);
  - ``jacfwd_rnea_autodiff``: a `custom_jvp` that differentiates only the RNEA residual at the
    solved qacc, by forward-mode autodiff of the kinematics and the sweeps, and reuses M's factor;
  - ``jacfwd_vector_rule``: `RigidBackend.qacc_vector_rule`, the same residual with the motion
    axes' and the inertias' tangents written analytically (no derivative of the kinematics),
    one residual tangent per direction;
  - ``jacfwd_analytical``: `RigidBackend.qacc` (the default rule: the 2 nv + nu Jacobian columns
    formed once per stage, unbatched, then applied to the directions);
  - ``qacc_derivatives``: the module's explicit Jacobians (2 nv residual columns, ∂force/∂ctrl,
    one solve), equal to the others here because the Panda has hinges only;
- ``pinocchio``: `pinocchio.computeABADerivatives` in a Python loop over the 100 stages.

Then dm_control's humanoid (27 dofs, 17 bodies; `humanoid_rows`), and one Panda reach solved
with `jilqr.solve` on the backend (semi-implicit Euler, dt = 0.01, N = 100; the issue's
costs: hand position 10 per stage (times dt) and 1000 at the end, 0.01 on the state's distance
to the start, 1e-4 on the torques; gravity-compensating initial torques):
the first call's wall time (trace, compile, solve) and a second call's, with the iterations.

For each: compile seconds (`jax.jit(...).lower(...).compile()`) and the round-robin median of
the run. The results go to benchmarks/results/bench_rigid.json.

Run: ``python benchmarks/bench_rigid.py`` (needs the `bench` extra: pin, example-robot-data).
"""

from __future__ import annotations

import functools
import glob
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import mujoco
import numpy as np
from _harness import compiled, round_robin, timeit, write_result

from jilqr.mujoco import RigidBackend

STAGES = 100


def panda_urdf() -> str:
    """The path of example-robot-data's panda.urdf inside this environment."""
    pattern = os.path.join(
        sys.prefix, "lib", "python*", "site-packages", "cmeel.prefix", "share", "example-robot-data",
        "robots", "panda_description", "urdf", "panda.urdf",
    )
    found = glob.glob(pattern)
    if not found:
        raise FileNotFoundError(f"no panda.urdf under {pattern}: install the bench extra")
    return found[0]


def panda_models():
    """(pinocchio model with the fingers locked, the MJCF string of the same 7-link arm)."""
    import pinocchio as pin

    full = pin.buildModelFromUrdf(panda_urdf())
    fingers = [full.getJointId(n) for n in full.names if "finger" in n]
    model = pin.buildReducedModel(full, fingers, pin.neutral(full))
    model.armature[:] = 0.0
    model.damping[:] = 0.0
    def num(values):
        return " ".join(f"{float(v):.17g}" for v in values)

    bodies, closing = [], []
    for i in range(1, model.njoints):
        placement = model.jointPlacements[i]
        x, y, z, w = pin.Quaternion(placement.rotation).coeffs()
        inertia = model.inertias[i]
        full_inertia = inertia.inertia
        axis = {"JointModelRX": "1 0 0", "JointModelRY": "0 1 0", "JointModelRZ": "0 0 1"}[model.joints[i].shortname()]
        fi = [full_inertia[0, 0], full_inertia[1, 1], full_inertia[2, 2], full_inertia[0, 1], full_inertia[0, 2],
              full_inertia[1, 2]]
        bodies.append(
            f'<body name="link{i}" pos="{num(placement.translation)}" quat="{num([w, x, y, z])}">'
            f'<joint name="joint{i}" axis="{axis}"/>'
            f'<inertial pos="{num(inertia.lever)}" mass="{float(inertia.mass):.17g}" fullinertia="{num(fi)}"/>'
        )
        closing.append("</body>")
    hand = '<site name="hand" pos="0 0 0.107"/>'
    motors = "".join(f'<motor joint="joint{i}"/>' for i in range(1, model.njoints))
    xml = (
        '<mujoco model="panda_from_pinocchio"><compiler angle="radian"/>'
        '<option gravity="0 0 -9.81"/><worldbody>'
        + "".join(bodies) + hand + "".join(closing)
        + f"</worldbody><actuator>{motors}</actuator></mujoco>"
    )
    return model, xml


def rnea_autodiff_qacc(backend):
    """A `qacc` whose `custom_jvp` differentiates the RNEA residual
    ``rnea(q, v, a) + diag a - qfrc_passive - qfrc_actuator`` by forward-mode autodiff of the
    whole O(n) RNEA, kinematics included (the first-step variant measured against the
    module's analytical tangents), written with the backend's public functions."""

    @jax.custom_jvp
    def qacc(params, qpos, qvel, ctrl, diag):
        return backend.qacc_autodiff(params, qpos, qvel, ctrl, diag)

    @qacc.defjvp
    def qacc_jvp(primals, tangents):
        params, qpos, qvel, ctrl, diag = primals
        factor = jnp.linalg.cholesky(backend.mass_matrix(params, qpos) + jnp.diag(diag))
        a = jax.scipy.linalg.cho_solve((factor, True), backend.qfrc_smooth(params, qpos, qvel, ctrl))

        def residual(params, qpos, qvel, ctrl, diag):
            return (backend.rnea(params, qpos, qvel, a) + diag * a - backend.qfrc_passive(params, qpos, qvel)
                    - backend.qfrc_actuator(params, qpos, qvel, ctrl))

        _, dres = jax.jvp(residual, primals, tangents)
        return a, -jax.scipy.linalg.cho_solve((factor, True), dres)

    return lambda params, qpos, qvel, ctrl: qacc(params, qpos, qvel, ctrl, jnp.zeros_like(qvel))


def panda_reach(backend, params, dt=0.01, horizon=100):
    """The first and second `jilqr.solve` of a Panda reach on the rigid backend."""
    import jilqr

    nq, nv = backend.nq, backend.nv
    q0 = jnp.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    x0 = jnp.concatenate([q0, jnp.zeros(nv)])
    target = jnp.array([0.4, 0.3, 0.4])

    def hand(x, p):
        return backend.kinematics(p, x[:nq]).site_xpos[0]

    def dynamics(x, u, p):
        q, v = x[:nq], x[nq:]
        v_next = v + dt * backend.qacc(p, q, v, u)
        return jnp.concatenate([q + dt * v_next, v_next])

    def running_cost(x, u, p):
        e = hand(x, p) - target
        return dt * (5.0 * e @ e + 0.005 * (x - x0) @ (x - x0) + 5e-5 * u @ u)

    def final_cost(x, p):
        e = hand(x, p) - target
        return 500.0 * e @ e + 0.005 * (x - x0) @ (x - x0)

    problem = jilqr.Problem(dynamics, running_cost, final_cost)
    gravity = backend.rnea(params, q0, jnp.zeros(nv), jnp.zeros(nv))
    U0 = jnp.tile(gravity, (horizon, 1))
    solve = jax.jit(lambda x0, U0, p: jilqr.solve(problem, x0, U0, p))
    t = time.perf_counter()
    sol = jax.block_until_ready(solve(x0, U0, params))
    first = time.perf_counter() - t
    t = time.perf_counter()
    sol = jax.block_until_ready(solve(x0, U0, params))
    second = time.perf_counter() - t
    iterations = int(sol.iterations)
    return {
        "first_call_s": first,
        "solve_s": second,
        "iterations": iterations,
        "per_iteration_ms": second / max(iterations, 1) * 1e3,
        "cost": float(sol.cost),
        "status": sol.status_name,
        "hand_error_m": float(jnp.linalg.norm(hand(sol.X[-1], params) - target)),
    }


def humanoid_rows(stages=STAGES):
    """dm_control's humanoid (free base, 21 hinges, 17 bodies; its contacts and limits are not
    modelled, so the states are random): forward and derivative timings, 100 stages."""
    import importlib.util

    spec = importlib.util.find_spec("dm_control")
    if spec is None:
        return None
    path = os.path.join(spec.submodule_search_locations[0], "suite", "humanoid.xml")
    mj_spec = mujoco.MjSpec.from_file(path)
    mj_spec.option.enableflags = 0
    m = mj_spec.compile()
    backend = RigidBackend.from_mjmodel(m)
    params = backend.default_params()
    rng = np.random.default_rng(1)
    qpos = np.tile(m.qpos0, (stages, 1))
    qpos[:, 3:7] = rng.normal(size=(stages, 4))
    qpos[:, 7:] += rng.uniform(-0.3, 0.3, (stages, m.nq - 7))
    qvel = rng.normal(size=(stages, m.nv))
    ctrl = rng.uniform(-1, 1, (stages, m.nu))
    judge = m
    judge.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    d = mujoco.MjData(judge)
    err = 0.0
    for k in range(3):
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[k], qvel[k], ctrl[k]
        mujoco.mj_forward(judge, d)
        ours = np.asarray(backend.qacc(params, qpos[k], qvel[k], ctrl[k]))
        err = max(err, float(np.abs(ours - d.qacc).max() / np.abs(d.qacc).max()))
    args = (params, jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(ctrl))
    programs = {
        "forward": jax.vmap(backend.qacc, in_axes=(None, 0, 0, 0)),
        "jacfwd_analytical": jax.vmap(jax.jacfwd(backend.qacc, argnums=(1, 2, 3)), in_axes=(None, 0, 0, 0)),
        "qacc_derivatives": jax.vmap(lambda *a: backend.qacc_derivatives(*a)[1:], in_axes=(None, 0, 0, 0)),
    }
    compile_s, candidates = {}, {}
    for name, fn in programs.items():
        executable, compile_s[name] = compiled(fn, *args)
        candidates[name] = executable
    rr = round_robin(candidates, *args, rounds=11, warmup=1)
    return {
        "model": {"nq": m.nq, "nv": m.nv, "nu": m.nu, "nbody": m.nbody},
        "qacc_vs_mujoco_max_relative": err,
        "rows": {
            k: {"compile_s": compile_s[k], "run_ms": rr.median[k] * 1e3, "min_ms": rr.min[k] * 1e3}
            for k in candidates
        },
    }


def main():
    import pinocchio as pin

    pmodel, xml = panda_models()
    m = mujoco.MjModel.from_xml_string(xml)
    backend = RigidBackend.from_mjmodel(m)
    params = backend.default_params()
    rng = np.random.default_rng(0)
    qpos = rng.uniform(-1.0, 1.0, (STAGES, m.nq))
    qvel = rng.normal(size=(STAGES, m.nv))
    ctrl = rng.normal(size=(STAGES, m.nu)) * 5.0

    # The same arm on both sides: MuJoCo C, pinocchio's ABA and the backend.
    pdata = pmodel.createData()
    d = mujoco.MjData(m)
    err_mj, err_pin = 0.0, 0.0
    for k in range(5):
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[k], qvel[k], ctrl[k]
        mujoco.mj_forward(m, d)
        ours = np.asarray(backend.qacc(params, qpos[k], qvel[k], ctrl[k]))
        err_mj = max(err_mj, float(np.abs(ours - d.qacc).max()))
        err_pin = max(err_pin, float(np.abs(pin.aba(pmodel, pdata, qpos[k], qvel[k], ctrl[k]) - d.qacc).max()))

    forward = jax.vmap(backend.qacc, in_axes=(None, 0, 0, 0))
    argnums = (1, 2, 3)
    variants = {
        "jacfwd_autodiff": backend.qacc_autodiff,
        "jacfwd_rnea_autodiff": rnea_autodiff_qacc(backend),
        "jacfwd_vector_rule": backend.qacc_vector_rule,
        "jacfwd_analytical": backend.qacc,
    }
    jacobians = {k: jax.vmap(jax.jacfwd(f, argnums=argnums), in_axes=(None, 0, 0, 0)) for k, f in variants.items()}
    # The module's explicit tangent-space Jacobians: nv + nv residual columns and one solve.
    jacobians["qacc_derivatives"] = jax.vmap(lambda *a: backend.qacc_derivatives(*a)[1:], in_axes=(None, 0, 0, 0))
    args = (params, jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(ctrl))

    compile_s, executables = {}, {}
    for name, fn in {"forward": forward, **jacobians}.items():
        executables[name], compile_s[name] = compiled(fn, *args)

    ref = executables["jacfwd_autodiff"](*args)
    agree = {
        k: float(max(jnp.abs(a - b).max() for a, b in zip(executables[k](*args), ref, strict=True)))
        for k in jacobians
    }

    # pinocchio's analytical ABA derivatives, one stage at a time from Python.
    def pinocchio_loop(*_):
        for k in range(STAGES):
            pin.computeABADerivatives(pmodel, pdata, qpos[k], qvel[k], ctrl[k])
        return pdata.ddq_dq

    candidates = {name: functools.partial(executables[name]) for name in executables}
    candidates["pinocchio"] = pinocchio_loop
    rr = round_robin(candidates, *args, rounds=21, warmup=2)
    # Back to back as well: on a loaded shared machine the interleaved medians carry the
    # scheduler's hand-offs between the XLA worker and the caller; the minima and these do not.
    isolated = {name: timeit(fn, *args, repeat=21) for name, fn in candidates.items()}

    rows = {
        name: {
            "compile_s": compile_s.get(name),
            "run_ms": rr.median[name] * 1e3,
            "min_ms": rr.min[name] * 1e3,
            "back_to_back_ms": isolated[name] * 1e3,
        }
        for name in candidates
    }
    result = {
        "stages": STAGES,
        "model": {"nq": m.nq, "nv": m.nv, "nu": m.nu, "nbody": m.nbody},
        "qacc_vs_mujoco_max_abs": err_mj,
        "pinocchio_aba_vs_mujoco_max_abs": err_pin,
        "jacobian_vs_autodiff_max_abs": agree,
        "rows": rows,
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "pinocchio": pin.__version__,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    result["panda_reach"] = panda_reach(backend, params)
    result["humanoid"] = humanoid_rows()
    path = write_result("bench_rigid", result)
    print(f"{'':24s} {'compile s':>10s} {'run ms':>9s} {'min ms':>9s} {'b2b ms':>9s}")
    for name, row in rows.items():
        c = "" if row["compile_s"] is None else f"{row['compile_s']:.2f}"
        print(f"{name:24s} {c:>10s} {row['run_ms']:9.3f} {row['min_ms']:9.3f} {row['back_to_back_ms']:9.3f}")
    print("panda reach:", result["panda_reach"])
    print("humanoid:", result["humanoid"])
    print(f"qacc vs MuJoCo {err_mj:.1e}, pinocchio ABA vs MuJoCo {err_pin:.1e}, Jacobians vs autodiff {agree}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
