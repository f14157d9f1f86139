"""Real robots against Crocoddyl: the Franka Panda reach, side by side in one process.

The robot: example-robot-data's ``panda.urdf`` (the `bench` extra), fingers locked at 0, on
both sides:

- jilqr: ``jilqr.mujoco.load(urdf, locked=..., meshes=False, timestep=0.01)``, the rigid
  backend (pure JAX, analytical derivatives), MuJoCo's Euler (semi-implicit);
- Crocoddyl 3.2.1 (pinocchio 4.0.0): ``buildReducedModel`` of the same URDF,
  ``DifferentialActionModelFreeFwdDynamics`` + ``IntegratedActionModelEuler`` (semi-implicit),
  ``problem.nthreads = 1``.

**Joint damping is set to zero on both sides.** The URDF gives every arm joint a damping of
0.003; MuJoCo's Euler treats it implicitly, ``(M + h D) qacc = tau - bias - D qvel``, and
Crocoddyl's free forward dynamics has no damping term at all (``armature += h D`` gives the
``M + h D`` but not the ``- D qvel``). So the loaded MjModel is copied with ``dof_damping = 0``
and loaded again (`panda`), and pinocchio's ``damping`` is zeroed (ABA ignores it anyway).
One step of both sides is compared at random (x, u) before anything is timed.

The task: N = 100 stages of dt = 0.01 from x0 = (q0, 0), q0 = (0, -0.785, 0, -2.356, 0, 1.571,
0.785), to the hand target p_hand(x0) + (0.1, 0.2, -0.1) (hand: the body ``panda_hand``, a
frame in pinocchio). Costs as Crocoddyl writes them (residual costs, quadratic activation,
the running cost times dt, the terminal one not):
running ``dt (0.5·10·|p - target|² + 0.5·0.01·|x - x0|² + 0.5·1e-4·|u|²)``, final
``0.5·1000·|p - target|² + 0.5·0.01·|x - x0|²``.

Two writings of the hand term on jilqr's side, with the same value and gradient:

- ``gn`` (the like-for-like one): ``jilqr.costs.gauss_newton`` of the hand error, whose
  Hessian (jilqr takes forward-over-reverse autodiff of the costs) is the Gauss-Newton ``w JᵀJ``
  that Crocoddyl's residual costs give;
- ``exact``: the plain ``0.5 w |p(x) - target|²``, whose autodiff Hessian also carries
  ``w Σ e_k ∇²p_k``, indefinite while the hand is far from the target.

Candidates (round-robin, `_harness.round_robin`, after a warm-up call each; every call timed
with ``block_until_ready``):

- jilqr (``Options(tol=1e-8, max_iterations=300)``, jitted; ``bounds=model.ctrl_bounds()``
  unless the row says "free"; the parallel line search unless the row says "staged" or
  "sequential"): `jilqr.solve` from zero torques, from ``model.gravity_compensation(x0)``
  tiled, and ``jilqr.solve_from(X = tile(x0), U = 0, Options(shooting="multiple"))`` from
  the state warm start;
- Crocoddyl: ``SolverFDDP`` and ``SolverDDP`` from the state warm start (x0 at every node,
  zero torques, ``is_feasible=False``), from the zero-torque rollout, and FDDP from the
  gravity-compensating rollout; ``SolverBoxFDDP`` with the same torque bounds from the state
  warm start. Default thresholds (``th_stop = 1e-9``), 300 iterations at most.

The first call (trace + compile + run) of jilqr's solves is measured in fresh subprocesses
(``python benchmarks/bench_robots.py --first-call VARIANT``); MJX (``backend="mjx"``) only as a
first call under a time limit (``--mjx-timeout``, 180 s by default), reported as not finished
when it does not compile in time.

Optionally (``--humanoid``): dm_control's humanoid (21 hinges on a free joint, contacts and
constraints disabled) timed per iteration against Crocoddyl on ``pin.buildModelFromMJCF`` of
the same file.

Writes benchmarks/results/bench_robots.json; `report_section` renders it for RESULTS.md.

Optionally (``--tracking``): the hand along a circle (`track_reference`), a time-varying
problem solved offline against Crocoddyl FDDP with per-node references, and under MPC with
MuJoCo C as the plant (tracking error, iterations per step, real-time factor).

Run: ``python benchmarks/bench_robots.py [--rounds 7] [--no-mjx] [--humanoid] [--tracking]``.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import sysconfig
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _harness import round_robin, stamp, write_result  # noqa: E402

import jilqr  # noqa: E402

N, DT = 100, 0.01
Q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
TARGET_OFFSET = np.array([0.1, 0.2, -0.1])
W_GOAL, W_STATE, W_CTRL, W_FINAL = 10.0, 0.01, 1e-4, 1000.0
LOCK = {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
HAND = "panda_hand"
TOL = 1e-8
MAX_ITERATIONS = 300
TARGETS = {"per_iteration_ratio": 1.5, "per_solve_ratio": 2.0, "iterations_within": 0.25, "first_call_s": 10.0,
           "same_optimum_rel": 1e-6}


def panda_urdf() -> str:
    path = os.path.join(sysconfig.get_paths()["purelib"],
                        "cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no {path}: install the bench extra (example-robot-data)")
    return path


# ----------------------------------------------------------------------------- jilqr side


def jilqr_panda(backend: str = "rigid"):
    """The jilqr model of the Panda, damping zeroed (module docstring), and the URDF's damping."""
    import jilqr.mujoco as jm

    loaded = jm.load(panda_urdf(), locked=LOCK, meshes=False, timestep=DT)
    m = copy.copy(loaded.mj_model)
    damping = np.asarray(m.dof_damping).copy()
    m.dof_damping[:] = 0.0
    return jm.load(m, backend=backend, name="panda"), damping


def jilqr_problems(model, x0, target):
    """``{"gn": Problem, "exact": Problem}`` (module docstring)."""
    x0 = jnp.asarray(x0)
    target = jnp.asarray(target)

    def hand_error(x):
        return model.body_position(x, HAND) - target

    def exact_square(x):
        e = hand_error(x)
        return 0.5 * jnp.sum(e * e)

    out = {}
    for name, hand in (("gn", jilqr.costs.gauss_newton(hand_error)), ("exact", exact_square)):
        def running(x, u, p, hand=hand):
            return DT * (W_GOAL * hand(x) + 0.5 * W_STATE * jnp.sum((x - x0) ** 2) + 0.5 * W_CTRL * jnp.sum(u * u))

        def final(x, p, hand=hand):
            return W_FINAL * hand(x) + 0.5 * W_STATE * jnp.sum((x - x0) ** 2)

        out[name] = model.problem(running, final)
    return out


def jilqr_candidates(model, problems, x0):
    """``{row name: (zero-argument jitted solve, description)}``."""
    x0 = jnp.asarray(x0)
    nu = model.nu
    zeros = jnp.zeros((N, nu))
    Xs = jnp.tile(x0, (N + 1, 1))
    Ug = jnp.tile(model.gravity_compensation(x0), (N, 1))
    bounds = tuple(jnp.asarray(b) for b in model.ctrl_bounds())
    single = jilqr.Options(tol=TOL, max_iterations=MAX_ITERATIONS)
    multiple = single.replace(shooting="multiple")

    def single_from(problem, U, b, o=single):
        return jax.jit(lambda x0, U: jilqr.solve(problem, x0, U, options=o, bounds=b)), (x0, U)

    def multiple_from(problem, b, o=multiple):
        return jax.jit(lambda X, U: jilqr.solve_from(problem, X, U, options=o, bounds=b)), (Xs, zeros)

    rows = {
        "jilqr multiple, state warm start": multiple_from(problems["gn"], bounds),
        "jilqr multiple, state warm start, free": multiple_from(problems["gn"], None),
        "jilqr multiple, state warm start, staged": multiple_from(problems["gn"], bounds,
                                                                 multiple.replace(line_search="staged")),
        "jilqr multiple, state warm start, sequential": multiple_from(problems["gn"], bounds,
                                                                     multiple.replace(line_search="sequential")),
        "jilqr single, gravity compensation, sequential": single_from(problems["gn"], Ug, bounds,
                                                                      single.replace(line_search="sequential")),
        "jilqr single, gravity compensation": single_from(problems["gn"], Ug, bounds),
        "jilqr single, zero torques": single_from(problems["gn"], zeros, bounds),
        "jilqr multiple, state warm start, exact Hessian": multiple_from(problems["exact"], bounds),
        "jilqr multiple, state warm start, free, exact Hessian": multiple_from(problems["exact"], None),
        "jilqr single, gravity compensation, exact Hessian": single_from(problems["exact"], Ug, bounds),
    }
    return rows


def jilqr_history(sol):
    n = int(sol.iterations)
    h = sol.history
    keys = ("cost", "mu", "alpha", "expected_reduction", "actual_reduction", "accepted")
    return {k: [None if (v != v) else v for v in np.asarray(getattr(h, k))[:n].tolist()] for k in keys}


# ----------------------------------------------------------------------------- Crocoddyl side


def crocoddyl_panda(x0, target, bounds, w_goal=W_GOAL, w_final=W_FINAL):
    """(pinocchio model, Crocoddyl ShootingProblem, frame id, the first running model).

    `target` is the hand's (3,) target, or (N + 1, 3) targets, one per node (tracking)."""
    import crocoddyl
    import pinocchio as pin

    full = pin.buildModelFromUrdf(panda_urdf())
    pm = pin.buildReducedModel(full, [full.getJointId(n) for n in LOCK], pin.neutral(full))
    pm.damping[:] = 0.0
    pm.armature[:] = 0.0
    fid = pm.getFrameId(HAND)
    state = crocoddyl.StateMultibody(pm)
    actuation = crocoddyl.ActuationModelFull(state)
    nu = actuation.nu
    targets = np.broadcast_to(np.asarray(target, float), (N + 1, 3))

    def action(i: int):
        terminal = i == N
        costs = crocoddyl.CostModelSum(state, nu)
        goal = crocoddyl.ResidualModelFrameTranslation(state, fid, targets[i].copy(), nu)
        costs.addCost("goal", crocoddyl.CostModelResidual(state, goal), w_final if terminal else w_goal)
        costs.addCost("xreg", crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelState(state, x0, nu)), W_STATE)
        if not terminal:
            costs.addCost("ureg", crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state, nu)), W_CTRL)
        dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        iam = crocoddyl.IntegratedActionModelEuler(dam, 0.0 if terminal else DT)
        if not terminal:
            iam.u_lb, iam.u_ub = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
        return iam

    # one target: one running model for every node (its data are per node anyway)
    running = [action(0)] * N if np.ndim(target) == 1 else [action(i) for i in range(N)]
    problem = crocoddyl.ShootingProblem(np.asarray(x0), running, action(N))
    problem.nthreads = 1
    return pm, problem, fid, running[0]


def crocoddyl_candidates(problem, x0, u_gravity):
    """``{row name: (solver class, make (xs, us, is_feasible))}``."""
    import crocoddyl

    nu = problem.runningModels[0].nu
    zeros = [np.zeros(nu)] * N

    def state_start():
        return [np.asarray(x0)] * (N + 1), list(zeros), False

    def rollout(U):
        return lambda: (list(problem.rollout(U)), list(U), True)

    ug = [np.asarray(u_gravity)] * N
    return {
        "Crocoddyl FDDP, state warm start": (crocoddyl.SolverFDDP, state_start),
        "Crocoddyl DDP, state warm start": (crocoddyl.SolverDDP, state_start),
        "Crocoddyl BoxFDDP, state warm start": (crocoddyl.SolverBoxFDDP, state_start),
        "Crocoddyl FDDP, gravity compensation rollout": (crocoddyl.SolverFDDP, rollout(ug)),
        "Crocoddyl FDDP, zero-torque rollout": (crocoddyl.SolverFDDP, rollout(zeros)),
        "Crocoddyl DDP, zero-torque rollout": (crocoddyl.SolverDDP, rollout(zeros)),
    }


def crocoddyl_run(problem, cls, start, record: bool = False):
    """One solve: (seconds, iterations (= backward passes + line searches), cost, converged,
    history if `record`)."""
    import crocoddyl

    solver = cls(problem)
    history = []
    if record:
        class Record(crocoddyl.CallbackAbstract):
            def __init__(self):
                crocoddyl.CallbackAbstract.__init__(self)

            def __call__(self, s):
                history.append({"iter": int(s.iter), "cost": float(s.cost), "step": float(s.stepLength),
                                "reg": float(s.preg), "dV": float(s.dV), "dVexp": float(s.dVexp),
                                "stop": float(s.stop), "gap": float(s.ffeas)})

        solver.setCallbacks([Record()])
    xs, us, feasible = start()
    t = time.perf_counter()
    ok = solver.solve(xs, us, MAX_ITERATIONS, feasible)
    seconds = time.perf_counter() - t
    return seconds, int(solver.iter), float(solver.cost), bool(ok), history, np.asarray(solver.us)


# ----------------------------------------------------------------------------- checks


def model_checks(model, problems, pm, cproblem, fid, x0, seed=0):
    """One step of both sides, the hand position, and the stage costs at random (x, u)."""
    import pinocchio as pin

    rng = np.random.default_rng(seed)
    pd = pm.createData()
    running = cproblem.runningModels[0]
    data = running.createData()
    step_err = hand_err = cost_err = aba_err = 0.0
    p = problems["gn"]
    for _ in range(10):
        q = Q0 + 0.3 * rng.normal(size=7)
        v = rng.normal(size=7)
        u = 5.0 * rng.normal(size=7)
        x = np.concatenate([q, v])
        running.calc(data, x, u)
        ours = np.asarray(model.step(jnp.asarray(x), jnp.asarray(u)))
        step_err = max(step_err, float(np.abs(ours - data.xnext).max()))
        a = pin.aba(pm, pd, q, v, u)
        ours_a = (ours[7:] - v) / DT
        aba_err = max(aba_err, float(np.abs(ours_a - a).max()))
        pin.framesForwardKinematics(pm, pd, q)
        hand = np.asarray(model.body_position(x, HAND))
        hand_err = max(hand_err, float(np.abs(pd.oMf[fid].translation - hand).max()))
        ours_l = float(p.l(jnp.asarray(x), jnp.asarray(u), 0, None))
        cost_err = max(cost_err, abs(ours_l - data.cost) / abs(data.cost))
    return {"step_max_abs": step_err, "qacc_vs_aba_max_abs": aba_err, "hand_max_abs": hand_err,
            "stage_cost_max_rel": cost_err}


# ----------------------------------------------------------------------------- first call


FIRST_CALL_VARIANTS = ("multiple", "sequential", "gravity", "zero")


def first_call(variant: str, backend: str) -> dict:
    """In this (fresh) process: load, build, and time the first call of one jilqr solve."""
    t = time.perf_counter()
    model, _ = jilqr_panda(backend)
    load_s = time.perf_counter() - t
    x0 = np.concatenate([Q0, np.zeros(7)])
    target = np.asarray(model.body_position(jnp.asarray(x0), HAND)) + TARGET_OFFSET
    problems = jilqr_problems(model, x0, target)
    cands = jilqr_candidates(model, problems, x0)
    name = {"multiple": "jilqr multiple, state warm start",
            "sequential": "jilqr multiple, state warm start, sequential",
            "gravity": "jilqr single, gravity compensation", "zero": "jilqr single, zero torques"}[variant]
    fn, args = cands[name]
    t = time.perf_counter()
    sol = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    times = []
    for _ in range(3):
        t = time.perf_counter()
        sol = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    second = statistics.median(times)
    return {"variant": variant, "backend": backend, "load_s": load_s, "first_call_s": first, "second_call_s": second,
            "trace_compile_s": first - second, "iterations": int(sol.iterations), "cost": float(sol.cost),
            "status": sol.status_name, "jax_compilation_cache": bool(jax.config.jax_enable_compilation_cache
                                                                     and jax.config.jax_compilation_cache_dir)}


def first_call_subprocess(variant: str, backend: str, timeout: float) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--first-call", variant, "--backend", backend]
    t = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"variant": variant, "backend": backend, "finished": False, "timeout_s": timeout,
                "command": " ".join(cmd[1:])}
    wall = time.perf_counter() - t
    for line in reversed(out.stdout.splitlines()):
        if line.startswith("{"):
            return {**json.loads(line), "finished": True, "process_wall_s": wall}
    return {"variant": variant, "backend": backend, "finished": False, "error": out.stderr[-2000:]}


# ----------------------------------------------------------------------------- the humanoid


def humanoid(rounds: int, iterations: int = 10) -> dict:
    """dm_control's humanoid, contacts and constraints disabled, zero gravity: time per
    iteration of a fixed number of iterations (jilqr single shooting from zero controls,
    Crocoddyl DDP from the same rollout) on a state-regulation task to a bent pose."""
    import importlib.util

    import crocoddyl
    import mujoco
    import pinocchio as pin

    import jilqr.mujoco as jm

    path = importlib.util.find_spec("dm_control").submodule_search_locations[0] + "/suite/humanoid.xml"
    spec = mujoco.MjSpec.from_file(path)
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    mjm = spec.compile()
    model = jm.load(mjm, backend="rigid", name="humanoid")
    out = {"nq": model.nq, "nv": model.nv, "nu": model.nu, "njnt": int(mjm.njnt), "dt": model.dt,
           "integrator": model.integrator, "notes": list(model.notes), "iterations": iterations}
    x0 = np.asarray(model.state())
    nv, nu = model.nv, model.nu
    goal = x0.copy()
    rng = np.random.default_rng(0)
    goal[7:model.nq] += 0.2 * rng.uniform(-1, 1, model.nq - 7)
    xg, x0j = jnp.asarray(goal), jnp.asarray(x0)

    def running(x, u, p):
        dx = model.manifold.difference(xg, x) if hasattr(model.manifold, "difference") else x - xg
        return model.dt * (0.5 * jnp.sum(dx ** 2) + 0.5 * 1e-3 * jnp.sum(u * u))

    def final(x, p):
        dx = model.manifold.difference(xg, x) if hasattr(model.manifold, "difference") else x - xg
        return 0.5 * 100.0 * jnp.sum(dx ** 2)

    problem = model.problem(running, final)
    opts = jilqr.Options(tol=0.0, max_iterations=iterations)
    fn = jax.jit(lambda x0, U: jilqr.solve(problem, x0, U, options=opts))
    U0 = jnp.zeros((N, nu))
    t = time.perf_counter()
    sol = jax.block_until_ready(fn(x0j, U0))
    out["jilqr_first_call_s"] = time.perf_counter() - t
    out["jilqr_iterations"] = int(sol.iterations)
    out["jilqr_status"] = sol.status_name
    out["jilqr_accepted"] = int(np.sum(np.asarray(sol.history.accepted)))

    def jilqr_call():
        t = time.perf_counter()
        jax.block_until_ready(fn(x0j, U0))
        return time.perf_counter() - t

    cands = {"jilqr": jilqr_call}
    try:
        pm = pin.buildModelFromMJCF(path)
        out["pinocchio"] = {"nq": pm.nq, "nv": pm.nv, "njoints": pm.njoints}
        if pm.nv != nv:
            raise ValueError(f"pinocchio's model has nv = {pm.nv}, MuJoCo's {nv}")
        pm.gravity.linear[:] = mjm.opt.gravity
        state = crocoddyl.StateMultibody(pm)
        # the humanoid's motors act on the joints (gear in MuJoCo): Crocoddyl's floating-base
        # actuation with one torque per actuated dof (the gear folded into the torque)
        actuation = crocoddyl.ActuationModelFloatingBase(state)
        xg_p = pin.neutral(pm)
        xg_p = np.concatenate([xg_p, np.zeros(pm.nv)])

        def action(terminal):
            costs = crocoddyl.CostModelSum(state, actuation.nu)
            costs.addCost("x", crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelState(state, xg_p,
                                                                                                 actuation.nu)),
                          100.0 if terminal else 1.0)
            if not terminal:
                costs.addCost("u", crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state,
                                                                                                       actuation.nu)),
                              1e-3)
            dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
            return crocoddyl.IntegratedActionModelEuler(dam, 0.0 if terminal else model.dt)

        x0_p = np.concatenate([pin.neutral(pm), np.zeros(pm.nv)])
        cp = crocoddyl.ShootingProblem(x0_p, [action(False)] * N, action(True))
        cp.nthreads = 1
        us = [np.zeros(actuation.nu)] * N
        xs = cp.rollout(us)
        out["crocoddyl_nu"] = int(actuation.nu)

        class Count(crocoddyl.CallbackAbstract):
            def __init__(self):
                crocoddyl.CallbackAbstract.__init__(self)
                self.n = 0

            def __call__(self, s):
                self.n += 1

        def croc_call():
            s = crocoddyl.SolverDDP(cp)
            count = Count()
            s.setCallbacks([count])
            t = time.perf_counter()
            s.solve(list(xs), list(us), iterations, True)
            return time.perf_counter() - t, count.n

        cands["crocoddyl"] = croc_call
    except Exception as e:  # pinocchio may not read the file
        out["crocoddyl_error"] = f"{type(e).__name__}: {e}"
    rr = round_robin(cands, rounds=rounds, warmup=1, self_timed=True)
    out["jilqr_ms_per_iteration"] = 1e3 * rr.median["jilqr"] / max(out["jilqr_iterations"], 1)
    if "crocoddyl" in cands:
        its = rr.extras["crocoddyl"][-1][0]
        out["crocoddyl_iterations"] = its
        out["crocoddyl_ms_per_iteration"] = 1e3 * rr.median["crocoddyl"] / max(its, 1)
        out["per_iteration_ratio"] = out["jilqr_ms_per_iteration"] / out["crocoddyl_ms_per_iteration"]
    out["note"] = ("timing only: the two tasks are alike (state regulation, 100 stages) but not identical "
                   "(pinocchio's free-flyer quaternion is (x, y, z, w), the goals differ); both solvers run at most "
                   f"{iterations} iterations")
    return out


# ----------------------------------------------------------------------------- Cartesian tracking

TRACK_RADIUS, TRACK_PERIOD, W_TRACK, W_TRACK_FINAL = 0.1, 1.0, 100.0, 1000.0


def track_reference(p0, steps: int) -> np.ndarray:
    """(steps, 3): a circle of TRACK_RADIUS in the hand's y-z plane, one loop per TRACK_PERIOD,
    starting at p0 with zero offset."""
    t = np.arange(steps) * DT
    w = 2 * np.pi / TRACK_PERIOD
    return np.asarray(p0) + TRACK_RADIUS * np.stack([0 * t, np.sin(w * t), 1 - np.cos(w * t)], axis=1)


def tracking(rounds: int, mpc_steps: int = 200, horizon: int = 40) -> dict:
    """The hand along a circle (`track_reference`): the offline solve over N stages against
    Crocoddyl FDDP (per-node references), and MPC on MuJoCo C as the plant."""
    import crocoddyl

    model, _ = jilqr_panda("rigid")
    x0 = np.concatenate([Q0, np.zeros(7)])
    p0 = np.asarray(model.body_position(jnp.asarray(x0), HAND))
    ref_np = track_reference(p0, mpc_steps + horizon + 1)
    ref = jnp.asarray(ref_np)
    bounds = tuple(jnp.asarray(b) for b in model.ctrl_bounds())
    xr = jnp.asarray(x0)

    def hand_cost(x, t):  # a Gauss-Newton square of the hand's error to ref[t] (t closed over)
        return jilqr.costs.gauss_newton(lambda x: model.body_position(x, HAND) - ref[t])(x)

    def running(x, u, t, p):
        return DT * (W_TRACK * hand_cost(x, t) + 0.5 * W_STATE * jnp.sum((x - xr) ** 2) + 0.5 * W_CTRL * jnp.sum(u * u))

    def final(x, t, p):
        return W_TRACK_FINAL * hand_cost(x, t) + 0.5 * W_STATE * jnp.sum((x - xr) ** 2)

    problem = model.problem(running, final, time_varying=True)
    options = jilqr.Options(tol=TOL, max_iterations=MAX_ITERATIONS, shooting="multiple", line_search="sequential")
    Xs, zeros = jnp.tile(xr, (N + 1, 1)), jnp.zeros((N, model.nu))
    solve = jax.jit(lambda X, U: jilqr.solve_from(problem, X, U, None, options, bounds=bounds))
    t = time.perf_counter()
    sol = jax.block_until_ready(solve(Xs, zeros))
    first = time.perf_counter() - t

    _, cproblem, _, _ = crocoddyl_panda(x0, ref_np[: N + 1], bounds, w_goal=W_TRACK, w_final=W_TRACK_FINAL)
    nu = model.nu

    def crocoddyl_solve():
        solver = crocoddyl.SolverFDDP(cproblem)
        t = time.perf_counter()
        ok = solver.solve([x0] * (N + 1), [np.zeros(nu)] * N, MAX_ITERATIONS, False)
        return time.perf_counter() - t, solver, ok

    _, csolver, cok = crocoddyl_solve()

    def j_call():
        t = time.perf_counter()
        jax.block_until_ready(solve(Xs, zeros))
        return time.perf_counter() - t

    rr = round_robin({"jilqr": j_call, "crocoddyl": lambda: crocoddyl_solve()[0]}, rounds=rounds, warmup=1,
                     self_timed=True)
    hand = np.asarray(jax.vmap(lambda x: model.body_position(x, HAND))(sol.X))
    offline = {
        "jilqr": {"status": sol.status_name, "iterations": int(sol.iterations), "cost": float(sol.cost),
                  "solve_ms": 1e3 * rr.median["jilqr"], "first_call_s": first,
                  "rms_tracking_error_m": float(np.sqrt(np.mean(np.sum((hand - ref_np[: N + 1]) ** 2, axis=1))))},
        "crocoddyl": {"status": "converged" if cok else "not converged", "iterations": int(csolver.iter),
                      "cost": float(csolver.cost), "solve_ms": 1e3 * rr.median["crocoddyl"]},
    }
    offline["cost_rel"] = (offline["jilqr"]["cost"] - offline["crocoddyl"]["cost"]) / abs(offline["crocoddyl"]["cost"])
    offline["per_solve_ratio"] = offline["jilqr"]["solve_ms"] / offline["crocoddyl"]["solve_ms"]

    plant = model.plant()
    mpc_options = jilqr.mpc.MPCOptions(max_steps=mpc_steps)
    t = time.perf_counter()
    run = jilqr.mpc.run(problem, xr, sol.U[:horizon], None, options=mpc_options, plant=plant, bounds=bounds)
    wall = time.perf_counter() - t
    steps = int(run.steps)
    xs = np.asarray(run.log.x[: steps + 1])
    hand_mpc = np.asarray(jax.vmap(lambda x: model.body_position(x, HAND))(jnp.asarray(xs)))
    err = np.linalg.norm(hand_mpc - ref_np[: steps + 1], axis=1)
    iters = np.asarray(run.log.iterations[:steps])
    mpc = {"steps": steps, "horizon": horizon, "rms_tracking_error_m": float(np.sqrt(np.mean(err ** 2))),
           "max_tracking_error_m": float(err.max()), "iterations_median": float(np.median(iters)),
           "iterations_max": int(iters.max()), "wall_s_with_compile": wall,
           "realtime_factor": plant.realtime_factor,  # from MuJoCo C's first step: compilation excluded
           "statuses": {name: int(np.sum(np.asarray(run.log.status[:steps]) == code))
                        for name, code in (("converged", int(jilqr.Status.CONVERGED)),
                                           ("max_iterations", int(jilqr.Status.MAX_ITERATIONS)))}}
    return {"N": N, "radius_m": TRACK_RADIUS, "period_s": TRACK_PERIOD, "weights": {"track": W_TRACK,
            "final": W_TRACK_FINAL, "state": W_STATE, "ctrl": W_CTRL}, "offline": offline, "mpc": mpc,
            "jilqr_options": "Options(tol=1e-8, max_iterations=300, shooting='multiple', line_search='sequential')"}


# ----------------------------------------------------------------------------- main


def panda(rounds: int) -> dict:
    model, damping = jilqr_panda("rigid")
    x0 = np.concatenate([Q0, np.zeros(7)])
    target = np.asarray(model.body_position(jnp.asarray(x0), HAND)) + TARGET_OFFSET
    problems = jilqr_problems(model, x0, target)
    bounds = model.ctrl_bounds()
    pm, cproblem, fid, _ = crocoddyl_panda(x0, target, bounds)
    checks = model_checks(model, problems, pm, cproblem, fid, x0)
    j_cands = jilqr_candidates(model, problems, x0)
    c_cands = crocoddyl_candidates(cproblem, x0, np.asarray(model.gravity_compensation(jnp.asarray(x0))))

    rows = {}
    # untimed runs: iterations, costs, histories (the jilqr ones compile here)
    for name, (fn, args) in j_cands.items():
        t = time.perf_counter()
        sol = jax.block_until_ready(fn(*args))
        rows[name] = {"side": "jilqr", "in_process_first_call_s": time.perf_counter() - t,
                      "iterations": int(sol.iterations), "cost": float(sol.cost), "status": sol.status_name,
                      "gap": float(sol.gap), "history": jilqr_history(sol),
                      "rejected": int(sol.iterations) - int(np.sum(np.asarray(sol.history.accepted))),
                      "max_mu": float(np.nanmax(np.asarray(sol.history.mu)[: int(sol.iterations)])),
                      "u_max_abs": float(np.abs(np.asarray(sol.U)).max())}
    for name, (cls, start) in c_cands.items():
        _, it, cost, ok, hist, us = crocoddyl_run(cproblem, cls, start, record=True)
        rows[name] = {"side": "crocoddyl", "iterations": len(hist), "solver_iter": it, "cost": cost,
                      "rejected": None, "max_mu": max((e["reg"] for e in hist), default=None),
                      "status": "converged" if ok else "not converged", "history": hist,
                      "u_max_abs": float(np.abs(us).max()) if us.size else None}

    def j_timed(fn, args):
        def call():
            t = time.perf_counter()
            jax.block_until_ready(fn(*args))
            return time.perf_counter() - t
        return call

    def c_timed(cls, start):
        return lambda: crocoddyl_run(cproblem, cls, start)[0]

    timed = {name: c_timed(*c) for name, c in c_cands.items()}
    timed.update({name: j_timed(*c) for name, c in j_cands.items()})
    rr = round_robin(timed, rounds=rounds, warmup=1, self_timed=True)
    for name, row in rows.items():
        row["solve_ms"] = 1e3 * rr.median[name]
        row["solve_min_ms"] = 1e3 * rr.min[name]
        row["ms_per_iteration"] = row["solve_ms"] / max(row["iterations"], 1)

    ref = rows["Crocoddyl FDDP, state warm start"]
    for row in rows.values():
        row["cost_rel_to_fddp"] = (row["cost"] - ref["cost"]) / abs(ref["cost"])

    def targets(jname):
        j = rows[jname]
        return {
            "jilqr_row": jname, "crocoddyl_row": "Crocoddyl FDDP, state warm start",
            "per_iteration_ratio": j["ms_per_iteration"] / ref["ms_per_iteration"],
            "per_solve_ratio": j["solve_ms"] / ref["solve_ms"],
            "iterations": j["iterations"], "fddp_iterations": ref["iterations"],
            "iterations_excess": j["iterations"] / ref["iterations"] - 1.0,
            "cost_rel": j["cost_rel_to_fddp"],
        }

    def history_match(jname, cname="Crocoddyl FDDP, state warm start"):
        jc = rows[jname]["history"]["cost"]
        cc = [e["cost"] for e in rows[cname]["history"]]
        k = min(len(jc), len(cc))
        return {"jilqr_row": jname, "crocoddyl_row": cname, "compared": k,
                "max_rel_cost_difference": max(abs(a - b) / abs(b) for a, b in zip(jc[:k], cc[:k])) if k else None}

    result = {
        "history_match": history_match("jilqr multiple, state warm start, free"),
        "model": {"nq": model.nq, "nv": model.nv, "nu": model.nu, "dt": model.dt, "integrator": model.integrator,
                  "backend": model.backend_name, "urdf_damping": damping.tolist(), "damping_used": 0.0,
                  "ctrl_bounds": [b.tolist() for b in bounds]},
        "task": {"N": N, "x0": x0.tolist(), "target": target.tolist(), "weights": {
            "goal": W_GOAL, "state": W_STATE, "ctrl": W_CTRL, "final_goal": W_FINAL, "final_state": W_STATE},
            "jilqr_options": f"Options(tol={TOL}, max_iterations={MAX_ITERATIONS})",
            "crocoddyl": "default thresholds (th_stop 1e-9), problem.nthreads = 1"},
        "checks": checks,
        "rows": rows,
        "rounds": rounds,
        "targets_headline": targets("jilqr multiple, state warm start"),
        "targets_free": targets("jilqr multiple, state warm start, free"),
        "targets_staged": targets("jilqr multiple, state warm start, staged"),
        "targets_sequential": targets("jilqr multiple, state warm start, sequential"),
    }
    return result


def judge(result) -> dict:
    """The targets, for the default (parallel) line search and for the sequential one."""
    out = {}
    for key, variant, label in (("targets_headline", "multiple", "parallel"),
                                ("targets_sequential", "sequential", "sequential")):
        t = result[key]
        fc = [r for r in result.get("first_call", []) if r.get("backend") == "rigid" and r.get("variant") == variant]
        first = fc[0].get("first_call_s") if fc and fc[0].get("finished") else None
        out.update({
            f"per_iteration_ratio_le_1.5 ({label})": t["per_iteration_ratio"] <= TARGETS["per_iteration_ratio"],
            f"per_solve_ratio_le_2 ({label})": t["per_solve_ratio"] <= TARGETS["per_solve_ratio"],
            f"iterations_within_25pct ({label})": abs(t["iterations_excess"]) <= TARGETS["iterations_within"],
            f"same_optimum_1e-6 ({label})": abs(t["cost_rel"]) <= TARGETS["same_optimum_rel"],
            f"first_call_le_10s ({label})": first is not None and first <= TARGETS["first_call_s"],
            f"first_call_s ({label})": first,
        })
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--no-mjx", action="store_true", help="skip the MJX first call")
    ap.add_argument("--mjx-timeout", type=float, default=180.0)
    ap.add_argument("--humanoid", action="store_true")
    ap.add_argument("--tracking", action="store_true", help="the hand along a circle, offline and under MPC")
    ap.add_argument("--first-call", choices=FIRST_CALL_VARIANTS)
    ap.add_argument("--backend", default="rigid", choices=("rigid", "mjx"))
    ap.add_argument("--out", default="bench_robots")
    a = ap.parse_args(argv)
    if a.first_call:
        print(json.dumps(first_call(a.first_call, a.backend)))
        return
    import crocoddyl
    import mujoco
    import pinocchio

    command = stamp()["command"]
    result = panda(a.rounds)
    fc = [first_call_subprocess(v, "rigid", 600) for v in FIRST_CALL_VARIANTS]
    if not a.no_mjx:
        fc.append(first_call_subprocess("multiple", "mjx", a.mjx_timeout))
    result["first_call"] = fc
    if a.humanoid:
        try:
            result["humanoid"] = humanoid(max(3, a.rounds // 2))
        except Exception as e:
            result["humanoid"] = {"error": f"{type(e).__name__}: {e}"}
    if a.tracking:
        result["tracking"] = tracking(a.rounds)
    result["judged"] = judge(result)
    result["versions"] = {"jax": jax.__version__, "mujoco": mujoco.__version__, "crocoddyl": crocoddyl.__version__,
                          "pinocchio": pinocchio.__version__}
    result["command"] = command
    path = write_result(a.out, result)
    print(report_section(result))
    print(f"wrote {path}")


# ----------------------------------------------------------------------------- report


def report_section(result) -> str:
    """The Panda section of RESULTS.md, from results/bench_robots.json."""
    task = result["task"]
    load = result.get("stamp", {}).get("load", {})
    lines = ["## Real robots: the Panda reach against Crocoddyl", "",
             f"`{result['command']}` (writes `benchmarks/results/bench_robots.json`), float64, the 2-core CPU"
             + (f" (1-minute load {load.get('start', 0):.1f} at the start, {load.get('end', 0):.1f} at the end)"
                if load else "")
             + f", {result['rounds']} round-robin rounds, medians. Versions: "
             + ", ".join(f"{k} {v}" for k, v in result.get("versions", {}).items()) + ".", "",
             f"example-robot-data's Panda URDF, fingers locked, N = {task['N']}, dt = {result['model']['dt']}, "
             "semi-implicit Euler, joint damping set to zero on both sides (Crocoddyl's free dynamics has none; the "
             f"URDF's is {result['model']['urdf_damping'][0]}). Costs as Crocoddyl writes them. jilqr: the rigid "
             f"backend, `{task['jilqr_options']}`, `bounds=model.ctrl_bounds()` unless \"free\"; "
             "\"exact Hessian\" rows "
             "write the hand cost plainly (autodiff Hessian with the kinematic curvature), the others with a "
             "`jilqr.costs.gauss_newton` (Crocoddyl's JᵀJ); \"staged\" and \"sequential\" rows set "
             "`Options(line_search=...)` (the default is the parallel search). Crocoddyl: " + task["crocoddyl"] + ". "
             "Iterations count backward passes with their line searches (jilqr's include rejected ones; "
             "Crocoddyl's are its callbacks).", "",
             f"Models agree: one step {result['checks']['step_max_abs']:.1e}, hand position "
             f"{result['checks']['hand_max_abs']:.1e}, stage cost {result['checks']['stage_cost_max_rel']:.1e} "
             "(relative), at 10 random (x, u).", "",
             "| candidate | status | iterations | rejected | largest mu / reg | cost | rel. to FDDP | ms/solve "
             "| ms/iteration |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    fmt = lambda v, f: "" if v is None else format(v, f)  # noqa: E731
    for name, r in result["rows"].items():
        lines.append(f"| {name} | {r['status']} | {r['iterations']} | {fmt(r.get('rejected'), 'd')} | "
                     f"{fmt(r.get('max_mu'), '.2g')} | {r['cost']:.10g} | {r['cost_rel_to_fddp']:.1e} "
                     f"| {r['solve_ms']:.1f} | {r['ms_per_iteration']:.2f} |")
    hm = result.get("history_match")
    if hm and hm.get("compared"):
        lines += ["", f"Per-iteration costs of \"{hm['jilqr_row']}\" against \"{hm['crocoddyl_row']}\": "
                  f"{hm['compared']} iterations compared, largest relative difference "
                  f"{hm['max_rel_cost_difference']:.1e}."]
    lines += ["", "### Targets (jilqr multiple shooting from the state warm start against Crocoddyl FDDP)", "",
              "| jilqr row | per-iteration ratio (≤ 1.5) | per-solve ratio (≤ 2) | iterations / FDDP's "
              "(within 25 %) | cost rel. (≤ 1e-6) |", "|---|---:|---:|---:|---:|"]
    for key in ("targets_headline", "targets_free", "targets_staged", "targets_sequential"):
        if key not in result:
            continue
        t = result[key]
        lines.append(f"| {t['jilqr_row']} | {t['per_iteration_ratio']:.1f} | {t['per_solve_ratio']:.1f} | "
                     f"{t['iterations']} / {t['fddp_iterations']} | {t['cost_rel']:.1e} |")
    lines += ["", "### First call (trace + compile + run) in a fresh process", "",
              "| solve | backend | first call s | of which trace + compile s | load s | iterations | status |",
              "|---|---|---:|---:|---:|---:|---|"]
    for r in result.get("first_call", []):
        if r.get("finished"):
            lines.append(f"| {r['variant']} | {r['backend']} | {r['first_call_s']:.1f} | {r['trace_compile_s']:.1f} | "
                         f"{r['load_s']:.1f} | {r['iterations']} | {r['status']} |")
        else:
            why = f"not finished in {r['timeout_s']:.0f} s" if "timeout_s" in r else "failed"
            lines.append(f"| {r['variant']} | {r['backend']} | {why} | | | | |")
    j = result.get("judged", {})
    if j:
        lines += ["", "Targets met: " + ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in j.items()
                                                if isinstance(v, bool)) + "."]
    tr = result.get("tracking")
    if tr:
        o, mp = tr["offline"], tr["mpc"]
        lines += ["", "### Cartesian tracking: the hand along a circle", "",
                  f"A circle of {tr['radius_m']} m in the hand's y-z plane, one loop per {tr['period_s']} s, from "
                  f"the start pose; per-stage costs {tr['weights']['track']}·½|p - ref(t)|² (final "
                  f"{tr['weights']['final']}) plus the reach's state and torque terms, torque bounds; jilqr's "
                  f"`Model.problem(..., time_varying=True)` with `{tr['jilqr_options']}`, Crocoddyl FDDP with one "
                  "action model per node, both from the state warm start.", "",
                  "| solver | status | iterations | cost | ms/solve |", "|---|---|---:|---:|---:|",
                  f"| jilqr | {o['jilqr']['status']} | {o['jilqr']['iterations']} | {o['jilqr']['cost']:.10g} | "
                  f"{o['jilqr']['solve_ms']:.1f} |",
                  f"| Crocoddyl FDDP | {o['crocoddyl']['status']} | {o['crocoddyl']['iterations']} | "
                  f"{o['crocoddyl']['cost']:.10g} | {o['crocoddyl']['solve_ms']:.1f} |", "",
                  f"Costs {o['cost_rel']:.1e} apart (relative), per-solve ratio {o['per_solve_ratio']:.1f}; RMS "
                  f"tracking error of the plan {1e3 * o['jilqr']['rms_tracking_error_m']:.1f} mm. Under MPC "
                  f"(`jilqr.mpc.run`, `MPCOptions()` defaults, horizon {mp['horizon']}, MuJoCo C as the plant, "
                  f"{mp['steps']} steps): RMS error {1e3 * mp['rms_tracking_error_m']:.1f} mm, largest "
                  f"{1e3 * mp['max_tracking_error_m']:.1f} mm, iterations per step median "
                  f"{mp['iterations_median']:.0f} (at most {mp['iterations_max']}), "
                  f"{mp['statuses']['converged']} of {mp['steps']} steps converged, real-time factor "
                  f"{mp['realtime_factor']:.2f} (compilation excluded)."]
    h = result.get("humanoid")
    if h:
        lines += ["", "### A 20+-joint tree: dm_control's humanoid, contacts disabled", ""]
        if "error" in h:
            lines.append(f"Not measured: {h['error']}")
        else:
            text = (f"nq = {h['nq']}, nv = {h['nv']}, nu = {h['nu']}, {h['integrator']}, dt = {h['dt']}, N = {N}, "
                    f"{h['iterations']} iterations at most each. jilqr {h['jilqr_ms_per_iteration']:.1f} ms/iteration "
                    f"({h.get('jilqr_accepted', '?')} of {h['jilqr_iterations']} accepted; first call "
                    f"{h['jilqr_first_call_s']:.0f} s)")
            if "crocoddyl_ms_per_iteration" in h:
                text += (f"; Crocoddyl DDP on pinocchio's MJCF model (nu = {h.get('crocoddyl_nu')}: every non-root "
                         f"dof actuated) {h['crocoddyl_ms_per_iteration']:.2f} ms/iteration over "
                         f"{h['crocoddyl_iterations']} iterations; ratio {h['per_iteration_ratio']:.1f}.")
            else:
                text += f"; Crocoddyl not run: {h.get('crocoddyl_error')}."
            lines.append(text + " " + h["note"] + ".")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
