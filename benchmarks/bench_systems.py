"""Every system with an MPC task, and Crocoddyl's unicycle beside jilqr's (docs/systems.md).

For each system of `jilqr.systems` with ``System.mpc`` (float64, the public API only):

- **cold solve**: `jilqr.solve` of the MPC problem (horizon ``mpc.horizon``) from the
  system's x0 and initial guess (`System.initial_inputs`) with the MPC's solver options
  (``MPCOptions().solver`` = ``Options.paper(line_search="staged")``): iterations, final
  cost, status, median wall time over `--repeats` solves after a warm-up, and ms/iteration
  (median time / iterations). This solve is the closed loop's first MPC step.
- **closed loop**: `jilqr.mpc.run` jitted and compiled ahead of time (compilation not
  timed), goal test ``goal_error=system.goal_error`` with ``goal_tol``, ``max_steps`` from
  the system's `MPCSetup`: noiseless (median wall over `--loop-repeats` runs), and one run
  with the setup's noise std (seed 0) where that std is > 0. Steps to goal, reached, mean warm iterations per
  step (all steps but the first), ms per MPC step and the real-time factor
  (simulated time steps * dt over wall time; > 1 is faster than real time). The wall
  time includes the cold first solve.

Crocoddyl (``crocoddyl.ActionModelUnicycle``, its built-in C++ model: dt 0.1, cost weights
(10, 1), N 200, x0 (1, 0, 0), `SolverDDP` from zero inputs; ``problem.nthreads = 1``, and
also its default thread count) against jilqr's
unicycle on the same problem (`jilqr.solve`, default `Options()` and `Options.paper()`):
iterations, ms/iteration, final cost, timed round-robin. Before timing, the two models'
steps and costs are compared at random states and on a random trajectory (they agree to
round-off: the same cost, 1/2 |(10 x, u)|^2 per running node, not scaled by dt, and
1/2 |10 x|^2 at the end). Stopping rules differ: Crocoddyl stops when its expected
improvement falls below ``th_stop`` = 1e-9; jilqr when the cost decrease falls below
``tol`` = 1e-4.

Usage: ``python benchmarks/bench_systems.py [--quick] [--out FILE]``; writes
``benchmarks/results/bench_systems.json`` and prints the Markdown tables of RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from _harness import compile_mpc_run, machine_info, round_robin, write_result
from bench_crocoddyl import _history_callback

import jilqr
import jilqr.systems

CROC_MAX_ITERATIONS = 200


def _median_wall(fn, repeats):
    walls = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t)
    return statistics.median(walls), min(walls), out


def bench_system(s, repeats: int, loop_repeats: int, quick: bool) -> dict:
    dtype = jnp.float64
    p = s.default_params(dtype)
    problem = s.problem()
    N = s.mpc.horizon
    max_steps = s.mpc.max_steps if not quick else min(s.mpc.max_steps, N + 20)
    x0 = s.initial_state(dtype)
    U0 = jnp.asarray(s.initial_inputs(N, p), dtype)
    options = jilqr.mpc.MPCOptions(goal_error=s.goal_error, goal_tol=s.goal_tol, max_steps=max_steps)
    dt = float(p.model.dt)

    # cold solve, the MPC's solver options
    def solve():
        return jilqr.solve(problem, x0, U0, p, options.solver)

    t = time.perf_counter()
    jax.block_until_ready(solve())
    first_call = time.perf_counter() - t
    wall, wall_min, sol = _median_wall(solve, repeats)
    its = int(sol.iterations)
    cold = {"iterations": its, "status": sol.status_name, "final_cost": float(sol.cost),
            "goal_error_final_state": float(s.goal_error(sol.X[-1], p)),
            "first_call_s": first_call, "ms": 1e3 * wall, "ms_min": 1e3 * wall_min,
            "ms_per_iteration": 1e3 * wall / max(its, 1), "repeats": repeats}

    # closed loop, compiled ahead of time
    key = jax.random.PRNGKey(0)
    loops = {}
    compiled, compile_s = compile_mpc_run(problem, options, x0, U0, p, key, jnp.asarray(0.0, dtype))
    runs = [("noiseless", 0.0, loop_repeats)] + ([("noisy", s.mpc.noise_std, 1)] if s.mpc.noise_std > 0 else [])
    for label, noise, reps in runs:
        noise = jnp.asarray(noise, dtype)  # a traced argument: one compilation for both
        wall, wall_min, res = _median_wall(lambda: compiled(x0, U0, p, key, noise, None), reps)
        steps = int(res.steps)
        iters = np.asarray(res.log.iterations[:steps])
        loops[label] = {
            "noise_std": float(noise), "seed": 0, "reached": bool(res.reached), "steps": steps,
            "first_iterations": int(res.first_iterations),
            "mean_warm_iterations": float(iters[1:].mean()) if steps > 1 else None,
            "max_warm_iterations": int(iters[1:].max()) if steps > 1 else None,
            "final_error": float(res.final_error), "compile_s": compile_s, "wall_s": wall, "wall_s_min": wall_min,
            "ms_per_mpc_step": 1e3 * wall / max(steps, 1), "sim_time_s": steps * dt,
            "realtime_factor": steps * dt / wall, "repeats": reps,
        }
    return {"system": s.name, "n": s.n, "m": s.m, "dt": dt, "horizon": N, "max_steps": max_steps,
            "goal_tol": s.goal_tol, "problem": s.problem_names[0], "cold": cold, "mpc": loops}


# ----------------------------------------------------------------------------- Crocoddyl


def _croc_problem(crocoddyl, N, x0):
    model = crocoddyl.ActionModelUnicycle()
    return crocoddyl.ShootingProblem(np.asarray(x0, float), [model] * N, model), model


def _croc_check(crocoddyl, s, p, N, rng) -> dict:
    """Max abs differences between Crocoddyl's and jilqr's unicycle: steps and node costs
    at random (x, u), and the total cost of a random trajectory."""
    model = crocoddyl.ActionModelUnicycle()
    data = model.createData()
    d_step = d_cost = d_term = 0.0
    for _ in range(16):
        x, u = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 2)
        model.calc(data, x, u)
        ours_next = np.asarray(s.dynamics(jnp.asarray(x), jnp.asarray(u), p))
        ours_cost = float(s.problem().running_cost(jnp.asarray(x), jnp.asarray(u), p))
        d_step = max(d_step, float(np.abs(data.xnext - ours_next).max()))
        d_cost = max(d_cost, abs(data.cost - ours_cost))
        model.calc(data, x)
        d_term = max(d_term, abs(data.cost - float(s.problem().final_cost(jnp.asarray(x), p))))
    problem, _ = _croc_problem(crocoddyl, N, s.x0)
    us = [rng.uniform(-1, 1, 2) for _ in range(N)]
    xs = [np.asarray(s.x0, float)]
    for u in us:  # a dynamically consistent trajectory (Crocoddyl's rollout)
        model.calc(data, xs[-1], u)
        xs.append(data.xnext.copy())
    croc_total = float(problem.calc(xs, us))
    ours_total = float(jilqr.trajectory_cost(s.problem(), jnp.asarray(np.array(xs)), jnp.asarray(np.array(us)), p))
    return {"step": d_step, "running_cost": d_cost, "terminal_cost": d_term,
            "trajectory_cost_relative": abs(croc_total - ours_total) / abs(ours_total),
            "ok": max(d_step, d_cost, d_term) < 1e-9 and abs(croc_total - ours_total) < 1e-9 * abs(ours_total)}


def bench_crocoddyl_unicycle(repeats: int, N: int = 200, starts=((1.0, 0.0, 0.0), (1.0, 1.0, 0.5))) -> dict:
    """Crocoddyl's unicycle and jilqr's from each start in `starts` (the first is
    Crocoddyl's benchmark, x0 = (1, 0, 0): driving backwards along a line, linear-quadratic
    in effect, two iterations; the second needs a turn)."""
    try:
        import crocoddyl
    except ImportError as exc:
        return {"available": False, "reason": f"crocoddyl not importable ({exc}); pip install -e '.[bench]'"}
    from importlib import metadata

    s = jilqr.systems.get("unicycle")
    p = s.default_params(jnp.float64)
    check = _croc_check(crocoddyl, s, p, N, np.random.default_rng(0))
    out = {"available": True, "crocoddyl": metadata.version("crocoddyl"), "N": N, "dt": float(p.model.dt),
           "check_max_abs_difference": check}
    if not check["ok"]:
        out["skipped"] = "Crocoddyl's unicycle differs from jilqr's (see check): not timed"
        return out

    def croc_solve(x0, callback=False, nthreads=1):
        problem, _ = _croc_problem(crocoddyl, N, x0)
        if nthreads is not None:
            problem.nthreads = nthreads
        solver = crocoddyl.SolverDDP(problem)
        cb = _history_callback(crocoddyl)
        if callback:
            solver.setCallbacks([cb])
        xs, us = [], [np.zeros(2) for _ in range(N)]
        problem_rollout = problem.rollout(us)  # the rollout of zero inputs: feasible
        xs = [np.asarray(x) for x in problem_rollout]
        t = time.perf_counter()
        converged = solver.solve(xs, us, CROC_MAX_ITERATIONS, True, 1e-9)
        wall = time.perf_counter() - t
        return wall, solver, converged, cb

    default_threads = int(_croc_problem(crocoddyl, N, starts[0])[0].nthreads)
    problem = s.problem()
    U0 = jnp.zeros((N, 2), jnp.float64)
    jitted = {name: jax.jit(lambda x0, U0, p, o=o: jilqr.solve(problem, x0, U0, p, o))
              for name, o in (("Options()", jilqr.Options()), ("Options.paper()", jilqr.Options.paper()))}
    runs = []
    for start in starts:
        x0 = np.asarray(start, float)
        x0j = jnp.asarray(x0)
        _, solver, converged, cb = croc_solve(x0, callback=True)
        croc = {"solver": "SolverDDP", "model": "crocoddyl.ActionModelUnicycle (C++), costWeights (10, 1)",
                "nthreads": 1, "solver_iter": int(solver.iter), "iterations": len(cb.costs),
                "converged": bool(converged), "final_cost": float(solver.cost),
                "x_final": np.asarray(solver.xs[-1]).tolist(), "stopping_rule": f"th_stop {solver.th_stop:g}",
                "jilqr_cost_of_its_solution": float(jilqr.trajectory_cost(
                    problem, jnp.asarray(np.array(solver.xs)), jnp.asarray(np.array(solver.us)), p))}
        # ShootingProblem.nthreads defaults to the OpenMP thread count (2 here). On a loaded
        # 2-core machine its threaded calc / calcDiff cost about 15 ms each whatever N (threads
        # waiting for a core), so the default is timed separately; one thread is the main entry.
        entries = {"crocoddyl, nthreads=1": (croc, lambda x0=x0: croc_solve(x0)[0]),
                   f"crocoddyl, nthreads={default_threads} (its default)": (
                       dict(croc, nthreads=default_threads), lambda x0=x0: croc_solve(x0, nthreads=None)[0])}
        for name, fn in [*((f"jilqr {k}, jitted", f) for k, f in jitted.items()),
                         ("jilqr Options(), eager jilqr.solve",
                          lambda x0, U0, p: jilqr.solve(problem, x0, U0, p, jilqr.Options()))]:
            def solve(fn=fn, x0j=x0j):
                return jax.block_until_ready(fn(x0j, U0, p))

            t = time.perf_counter()
            sol = solve()
            info = {"iterations": int(sol.iterations), "status": sol.status_name, "final_cost": float(sol.cost),
                    "x_final": np.asarray(sol.X[-1]).tolist(), "first_call_s": time.perf_counter() - t,
                    "stopping_rule": "cost decrease < tol 1e-4"}

            def timed(solve=solve):
                t = time.perf_counter()
                solve()
                return time.perf_counter() - t

            entries[name] = (info, timed)
        # round-robin: every entry sees the same machine load; each times itself, so that
        # Crocoddyl's problem set-up stays out of its time
        rr = round_robin({k: timed for k, (_, timed) in entries.items()}, rounds=repeats, warmup=0,
                         self_timed=True)
        for k, (info, _) in entries.items():
            info.update(ms=1e3 * rr.median[k], ms_min=1e3 * rr.min[k],
                        ms_per_iteration=1e3 * rr.median[k] / info["iterations"], repeats=repeats)
        runs.append({"x0": list(start), "results": {k: info for k, (info, _) in entries.items()}})
    out["runs"] = runs
    out["cost_definitions"] = (
        "identical: running 1/2 |(10 (x - x_des), 1 u)|^2 per node (not multiplied by dt), terminal "
        "1/2 |10 (x - x_des)|^2, x_des = 0, heading not wrapped; dynamics explicit Euler, dt 0.1 "
        "(checked above to round-off)")
    return out


# ----------------------------------------------------------------------------- report


def markdown(result) -> str:
    lines = [
        "| system | n, m | N | cold iterations | cold ms | ms / iteration | MPC steps to goal (noiseless) "
        "| warm iterations / step | ms / MPC step | real-time factor | noisy run (std, seed 0) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["systems"]:
        c, q, z = r["cold"], r["mpc"]["noiseless"], r["mpc"].get("noisy")
        goal = f"{q['steps']}" if q["reached"] else f"not reached in {q['steps']}"
        if z is None:
            noisy = "– (setup noise std 0)"
        elif z["reached"]:
            noisy = f"{z['steps']} steps (std {z['noise_std']:g})"
        else:
            noisy = f"not reached in {z['steps']} (std {z['noise_std']:g})"
        lines.append(
            f"| {r['system']} | {r['n']}, {r['m']} | {r['horizon']} | {c['iterations']} | {c['ms']:.1f} "
            f"| {c['ms_per_iteration']:.2f} | {goal} | {q['mean_warm_iterations']:.2f} | {q['ms_per_mpc_step']:.2f} "
            f"| {q['realtime_factor']:.1f} | {noisy} |")
    cr = result.get("crocoddyl_unicycle", {})
    for run in cr.get("runs", []):
        x0 = ", ".join(f"{v:g}" for v in run["x0"])
        lines += ["", f"| unicycle, N {cr['N']}, x0 ({x0}) | iterations | ms / iteration | total ms | final cost |",
                  "|---|---|---|---|---|"]
        for name, info in run["results"].items():
            lines.append(f"| {name} | {info['iterations']} | {info['ms_per_iteration']:.3f} | {info['ms']:.2f} "
                         f"| {info['final_cost']:.6f} |")
    return "\n".join(lines) + "\n"


def report_section(result) -> str:
    """The section of RESULTS.md (`run_all.py` includes it from results/bench_systems.json)."""
    la = lambda v: ", ".join(f"{x:.1f}" for x in v)  # noqa: E731
    tables = markdown(result).strip().split("\n\n")
    cr = result.get("crocoddyl_unicycle", {})
    text = f"""## Every system with an MPC task

`{result['command']}` (writes `benchmarks/results/bench_systems.json`; {result['total_s']:.0f} s), float64, 2-core VM
shared with other work (load average {la(result['load_average_before'])} before,
{la(result['load_average_after'])} after:
absolute times are inflated; compare within the run). Cold: `jilqr.solve` of each system's MPC problem (horizon
`System.mpc.horizon`) from its x0 and own initial guess, with the MPC's solver options
(`Options.paper(line_search="staged")`), median of 5 after a warm-up; this is the closed loop's first step. Closed
loop: `jilqr.mpc.run` compiled ahead of time, `goal_error=system.goal_error`, `goal_tol` and `max_steps` from the
system; noiseless median of 3, plus one run at the setup's noise std (seed 0). ms / MPC step and the real-time factor
(simulated time over wall time) cover the whole loop, the cold first solve included. The same closed loops from the
command line: `jilqr swingup --system NAME --json F`.

{tables[0]}
"""
    if len(tables) > 1:
        text += f"""
### Crocoddyl's unicycle beside jilqr's

Crocoddyl {cr['crocoddyl']}'s built-in `crocoddyl.ActionModelUnicycle` (C++; dt 0.1, cost weights (10, 1)), N {cr['N']},
`SolverDDP` from zero inputs, against `jilqr.systems.get("unicycle")` on the same problem, timed round-robin. The cost
definitions are the same: per running node 1/2 |(10 (x - x_des), 1 u)|^2, not multiplied by dt, terminal
1/2 |10 (x - x_des)|^2, x_des = 0, heading not wrapped, explicit Euler; checked before timing at 16 random (x, u) and on
a random trajectory (largest differences: step {cr['check_max_abs_difference']['step']:.1g}, node cost
{cr['check_max_abs_difference']['running_cost']:.1g}, trajectory cost
{cr['check_max_abs_difference']['trajectory_cost_relative']:.1g} relative). x0 (1, 0, 0) is Crocoddyl's benchmark: the
unicycle drives backwards along a line, in effect linear-quadratic, two iterations; (1, 1, 0.5) needs a turn.

""" + "\n\n".join(tables[1:]) + """

- Iterations: Crocoddyl's are its callbacks (`solver.iter + 1`), jilqr's include the last, accepted step. The stopping
  rules differ: Crocoddyl stops when its expected improvement is below `th_stop` = 1e-9, jilqr when the cost decrease
  is below `tol` = 1e-4 (regularization and line search differ too), so the iteration counts are not like for like,
  and from (1, 1, 0.5) jilqr stops with a final cost a few 1e-4 above Crocoddyl's. From (1, 0, 0) both reach the
  optimum (it tends to 25 (1 + sqrt 5) = 80.901699 as N grows).
- Per iteration Crocoddyl on one thread is faster on this 3-state, 200-node problem, likely because jilqr's fixed
  per-iteration costs (XLA dispatch, the line search's rollouts) dominate at this size; on the acrobot with N = 1000
  jilqr was faster (above).
- Threads: in this install `ShootingProblem.nthreads` defaults to the OpenMP thread count (2) and setting it to 1
  takes effect; on a loaded 2-core machine the threaded default costs some 20 ms per iteration whatever the problem
  (threads waiting for a core). `bench_crocoddyl.py` leaves `nthreads` at its default.
"""
    return text


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke test: 1 repeat, at most horizon + 20 MPC steps")
    ap.add_argument("--repeats", type=int, default=5, help="timed cold solves per system")
    ap.add_argument("--loop-repeats", type=int, default=3, help="timed noiseless closed loops per system")
    ap.add_argument("--croc-repeats", type=int, default=7, help="timed solves of each unicycle entry")
    ap.add_argument("--out", default="bench_systems.json",
                    help="a file name (written into benchmarks/results/) or a path (default: %(default)s)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    if args.quick:
        args.repeats = args.loop_repeats = args.croc_repeats = 1
    t = time.perf_counter()
    result = {"command": "python benchmarks/bench_systems.py" + (" --quick" if args.quick else ""),
              "machine": machine_info(), "load_average_before": list(os.getloadavg()), "systems": []}
    for name in jilqr.systems.names():
        s = jilqr.systems.get(name)
        if s.mpc is None:
            continue
        print(f"{name} ...", file=sys.stderr, flush=True)
        result["systems"].append(bench_system(s, args.repeats, args.loop_repeats, args.quick))
    print("crocoddyl unicycle ...", file=sys.stderr, flush=True)
    result["crocoddyl_unicycle"] = bench_crocoddyl_unicycle(args.croc_repeats)
    result["load_average_after"] = list(os.getloadavg())
    result["total_s"] = time.perf_counter() - t
    path = write_result(args.out, result)
    print(report_section(result))
    print(f"wrote {path} in {result['total_s']:.0f} s", file=sys.stderr)
    return result


if __name__ == "__main__":
    main()
