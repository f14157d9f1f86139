"""The benchmark suite (`make bench`): measures every section of benchmarks/RESULTS.md, then
writes the report (`benchmarks/report.py`) from the JSONs in benchmarks/results/.

    python benchmarks/run_all.py                          # everything (hours on 2 cores)
    python benchmarks/run_all.py --only results.json      # this script's own sections
    python benchmarks/run_all.py --only headline.json,shooting.json
    python benchmarks/run_all.py --report-only            # the report from the JSONs there are

Each other section is its own script (`report.SECTIONS`), run here in a subprocess with the
arguments the report names; a script whose optional package (crocoddyl, mujoco) is not
installed is left out, and its table keeps its older JSON, marked as such.

This script's own sections (``results.json``):
1. cold vs warm start: init (zero, sine, square) x cost (smooth-abs, quadratic) x noise (0, 0.2);
2. speed: ms per iLQR iteration split into derivatives / backward pass / line search, at
   N = 250 ... 4000, float64 and float32; parallel vs staged line search;
3. the warm MPC step, the real-time factor of the paper's closed loop, compile times;
4. batched throughput of solves and closed loops at batch 1, 8, 64, 256;
5. Crocoddyl on the same acrobot, in the same run (benchmarks/bench_crocoddyl.py).

Timings: a warm-up call, then the median of repeated calls with `block_until_ready`.
Ratios are measured side by side in this one run. `--quick` shrinks them (a smoke test; it
writes ``results_quick.json``, which the report does not read).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import report  # noqa: E402
from _harness import HERE, ROOT, compile_mpc_run, machine_info, timeit, write_result  # noqa: E402
from profile_components import profile  # noqa: E402

import jilqr  # noqa: E402
from jilqr.systems import acrobot  # noqa: E402


def _log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _mpc_options(**kw):
    return jilqr.mpc.MPCOptions(goal_error=acrobot.goal_error, **kw)


def _compiled_run(problem, x0, U0, p, key, noise, options):
    """AOT-compiled closed loop; call it as ``compiled(x0, U0, p, key, noise, None)``."""
    return compile_mpc_run(problem, options, x0, U0, p, key, noise)


def _run_stats(r, wall, dt=0.005):
    steps = int(r.steps)
    it = np.asarray(r.log.iterations[:steps])
    warm = it[1:]
    return {
        "first_iterations": int(it[0]),
        "warm_mean": float(warm.mean()),
        "warm_p95": float(np.percentile(warm, 95)),
        "warm_max": int(warm.max()),
        "mpc_steps": steps,
        "reached": bool(r.reached),
        "wall_s": wall,
        "ms_per_step": 1e3 * wall / steps,
        "realtime_factor": steps * dt / wall,
        "max_abs_u": float(np.max(np.abs(np.asarray(r.log.u[:steps])))),
    }


def cold_vs_warm(N, quick):
    rows = []
    x0 = acrobot.x0(jnp.float64)
    p = acrobot.default_params(jnp.float64)
    options = _mpc_options()
    for cost in ("smooth-abs", "quadratic"):
        problem = acrobot.problem(cost)
        compiled, compile_s = _compiled_run(problem, x0, jnp.zeros((N, 1)), p, jax.random.PRNGKey(0),
                                            jnp.asarray(0.0), options)
        for init in ("zero", "sine", "square"):
            for noise in (0.0, 0.2):
                U0 = jilqr.mpc.initial_guess(init, N)
                t = time.perf_counter()
                r = compiled(x0, U0, p, jax.random.PRNGKey(0), jnp.asarray(noise), None)
                r.steps.block_until_ready()
                wall = time.perf_counter() - t
                row = {"cost": cost, "init": init, "noise": noise, "compile_s": compile_s, **_run_stats(r, wall)}
                _log(f"cold/warm {row}")
                rows.append(row)
    return rows


def speed(Ns, dtypes):
    rows = []
    for dtype in dtypes:
        for N in Ns:
            p = acrobot.default_params(dtype)
            x0 = acrobot.x0(dtype)
            U0 = jnp.zeros((N, 1), dtype)
            comp = profile(N, dtype)
            per_ls = {}
            for ls in ("parallel", "staged"):
                opts = jilqr.Options.paper(line_search=ls)
                t = time.perf_counter()
                sol = jilqr.solve(acrobot.problem(), x0, U0, p, opts)
                sol.cost.block_until_ready()
                first = time.perf_counter() - t
                solve_s = timeit(lambda: jilqr.solve(acrobot.problem(), x0, U0, p, opts), repeat=5)
                it = int(sol.iterations)
                per_ls[ls] = {
                    "iterations": it,
                    "cost": float(sol.cost),
                    "solve_ms": 1e3 * solve_s,
                    "ms_per_iteration": 1e3 * solve_s / it,
                    "compile_s": first - solve_s,
                }
            row = {"N": N, "dtype": jnp.dtype(dtype).name, **comp,
                   **{f"{k}_{ls}": v for ls, d in per_ls.items() for k, v in d.items()}}
            _log(f"speed {row}")
            rows.append(row)
    return rows


def warm_step(N):
    """The paper's noiseless closed loop with each line search and warm-start gain source."""
    x0 = acrobot.x0(jnp.float64)
    p = acrobot.default_params(jnp.float64)
    out = {}
    for name, opts in {
        "parallel_fresh": _mpc_options(solver=jilqr.Options.paper(), feedback_gains="fresh"),
        "staged_fresh": _mpc_options(solver=jilqr.Options.paper(line_search="staged"), feedback_gains="fresh"),
        "parallel_shifted": _mpc_options(solver=jilqr.Options.paper(), feedback_gains="shifted"),
        "staged_shifted": _mpc_options(solver=jilqr.Options.paper(line_search="staged"), feedback_gains="shifted"),
        "default": _mpc_options(),
    }.items():
        compiled, compile_s = _compiled_run(acrobot.problem(), x0, jnp.zeros((N, 1)), p, jax.random.PRNGKey(0),
                                            jnp.asarray(0.0), opts)
        walls = []
        for _ in range(2):
            t = time.perf_counter()
            r = compiled(x0, jnp.zeros((N, 1)), p, jax.random.PRNGKey(0), jnp.asarray(0.0), None)
            r.steps.block_until_ready()
            walls.append(time.perf_counter() - t)
        st = _run_stats(r, min(walls))
        # the cold first solve is part of the loop: take it out for the warm-step time
        sol_s = timeit(lambda: jilqr.solve(acrobot.problem(), x0, jnp.zeros((N, 1)), p, opts.solver), repeat=3)
        st["compile_s"] = compile_s
        st["ms_per_warm_step"] = 1e3 * (min(walls) - sol_s) / max(1, st["mpc_steps"] - 1)
        st["realtime_factor_excluding_first_solve"] = (st["mpc_steps"] - 1) * 0.005 / (min(walls) - sol_s)
        out[name] = st
        _log(f"warm step {name}: {st}")
    return out


def batched(N, batches, loop_steps):
    x0 = acrobot.x0(jnp.float64)
    p = acrobot.default_params(jnp.float64)
    problem = acrobot.problem()
    opts = jilqr.Options.paper()
    solves = []
    for B in batches:
        x0s = x0 + 0.01 * jax.random.normal(jax.random.PRNGKey(1), (B, 4))
        f = jax.jit(jax.vmap(lambda x: jilqr.solve(problem, x, jnp.zeros((N, 1)), p, opts)))
        t = time.perf_counter()
        sol = f(x0s)
        sol.cost.block_until_ready()
        first = time.perf_counter() - t
        s = timeit(f, x0s, repeat=2)
        its = np.asarray(sol.iterations)
        solves.append({"batch": B, "s": s, "solves_per_s": B / s, "mean_iterations": float(its.mean()),
                       "max_iterations": int(its.max()), "compile_s": first - s})
        _log(f"batched solve {solves[-1]}")
    loops = []
    mpc_opts = _mpc_options(max_steps=loop_steps)
    for B in batches:
        keys = jax.random.split(jax.random.PRNGKey(2), B)
        f = jax.jit(jax.vmap(lambda k: jilqr.mpc.run(problem, x0, jnp.zeros((N, 1)), p, key=k, noise_std=0.2,
                                                     options=mpc_opts)))
        t = time.perf_counter()
        r = f(keys)
        r.steps.block_until_ready()
        first = time.perf_counter() - t
        s = timeit(f, keys, repeat=1)
        total_steps = int(np.asarray(r.steps).sum())
        loops.append({"batch": B, "steps_per_run": loop_steps, "s": s, "mpc_steps_per_s": total_steps / s,
                      "compile_s": first - s})
        _log(f"batched loop {loops[-1]}")
    base_s = solves[0]["solves_per_s"]
    base_l = loops[0]["mpc_steps_per_s"]
    for r in solves:
        r["speedup_vs_batch1"] = r["solves_per_s"] / base_s
    for r in loops:
        r["speedup_vs_batch1"] = r["mpc_steps_per_s"] / base_l
    return {"solves": solves, "closed_loops": loops}


def crocoddyl_section(N):
    try:
        import bench_crocoddyl
    except Exception as e:  # pragma: no cover
        return {"available": False, "reason": f"import failed: {e}"}
    try:
        return bench_crocoddyl.run(N=N)
    except Exception as e:  # pragma: no cover
        return {"available": False, "reason": f"{type(e).__name__}: {e}"}



def measure(quick: bool, skip: set[str], json_name: str) -> None:
    """This script's own sections, into ``benchmarks/results/<json_name>``."""
    t0 = time.perf_counter()
    N = 200 if quick else 1000
    R = {"machine": machine_info(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "quick": quick}
    R["crocoddyl"] = {"skipped": True} if "crocoddyl" in skip else crocoddyl_section(N)
    _log(f"crocoddyl: {json.dumps(R['crocoddyl'])[:400]}")
    R["speed"] = [] if "speed" in skip else speed(
        [250, 500] if quick else [250, 500, 1000, 2000, 4000], [jnp.float64, jnp.float32])
    R["warm_step"] = {} if "warm" in skip else warm_step(N)
    R["cold_vs_warm"] = [] if "coldwarm" in skip else cold_vs_warm(N, quick)
    R["batched"] = {"solves": [], "closed_loops": [{"steps_per_run": 0}]} if "batched" in skip else batched(
        N, [1, 8] if quick else [1, 8, 64, 256], 20 if quick else 100)
    speed_N = next((r for r in R["speed"] if r["N"] == N and r["dtype"] == "float64"), {})
    croc = R["crocoddyl"].get("crocoddyl_ms_per_iteration")
    if croc and speed_N:
        R["crocoddyl"]["crocoddyl_over_jilqr"] = croc / speed_N["ms_per_iteration_parallel"]
    R["total_s"] = time.perf_counter() - t0
    _log(f"wrote {write_result(json_name, R)} ({R['total_s']:.0f} s)")


def run_section(section: report.Section) -> bool:
    """Run the script of one section of the report in a subprocess; False when it failed or
    its optional package is missing (its JSON, if any, then stays as it was)."""
    if section.needs and importlib.util.find_spec(section.needs) is None:
        _log(f"skipped {section.json}: {section.needs} is not installed")
        return False
    _log(f"running {section.command}")
    env = {**os.environ, **dict(section.env)}
    done = subprocess.run([sys.executable, str(HERE / section.script), *section.args], cwd=ROOT, env=env)
    if done.returncode:
        _log(f"{section.script} failed (exit status {done.returncode}); {section.json} keeps its older result")
    return done.returncode == 0


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="tiny sizes for this script's own sections (smoke test)")
    ap.add_argument("--only", default="", help="comma-separated JSON names (report.SECTIONS) to measure")
    ap.add_argument("--skip", default="", help="comma-separated own sections to skip: crocoddyl,speed,warm,"
                                               "coldwarm,batched")
    ap.add_argument("--report-only", action="store_true", help="rewrite RESULTS.md from the JSONs there are")
    args = ap.parse_args(argv)
    if not args.report_only:
        only = set(filter(None, args.only.split(",")))
        if args.quick:
            measure(True, set(filter(None, args.skip.split(","))), "results_quick.json")
            return
        names = list(dict.fromkeys(s.json for s in report.SECTIONS))
        for name in names:
            if only and name not in only:
                continue
            if name == "results.json":
                measure(False, set(filter(None, args.skip.split(","))), name)
            else:
                run_section(next(s for s in report.SECTIONS if s.json == name))
    _log(f"wrote {report.write()}")


if __name__ == "__main__":
    main()
