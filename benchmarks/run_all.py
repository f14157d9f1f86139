"""The benchmark suite (`make bench`): writes benchmarks/RESULTS.md and benchmarks/results/results.json.

Sections:
1. cold vs warm start: init (zero, sine, square) x cost (smooth-abs, quadratic) x noise (0, 0.2);
2. speed: ms per iLQR iteration split into derivatives / backward pass / line search, at
   N = 250 ... 4000, float64 and float32; parallel vs staged line search;
3. the warm MPC step, the real-time factor of the paper's closed loop, compile times;
4. batched throughput of solves and closed loops at batch 1, 8, 64, 256;
5. Crocoddyl on the same acrobot, in the same run (benchmarks/bench_crocoddyl.py).

Timings: a warm-up call, then the median of repeated calls with `block_until_ready`.
Ratios are measured side by side in this one run. `--quick` shrinks everything (smoke test).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _harness import HERE, RESULTS_DIR, compile_mpc_run, machine_info, result_path, timeit, write_result  # noqa: E402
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


def _table(rows, cols, fmt=None):
    fmt = fmt or {}
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            f = fmt.get(c)
            if f and isinstance(v, (int, float)) and v is not None:
                v = f.format(v)
            cells.append(str(v))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def write_report(R, path):
    L = []
    w = L.append
    m = R["machine"]
    w("# Benchmark results")
    w("")
    w(f"Produced by `make bench` (`benchmarks/run_all.py{' --quick' if R['quick'] else ''}`) on {R['date']}.")
    w("")
    w(f"- machine: {m['cpu']}, {m['cores']} cores, devices {m['devices']}")
    w(f"- python {m['python']}, jax {m['jax']}, numpy {m['numpy']}, jilqr {m['jilqr']}, {m['platform']}")
    w(f"- suite wall time: {R['total_s']:.0f} s")
    w("")
    w("The paper's acrobot, N = 1000, float64, `Options.paper()`, unless a table says otherwise. Times are "
      "medians after a warm-up call, with `block_until_ready`. The machine is shared: compare ratios within "
      "this run, not across runs.")
    w("")
    h = R["headline"]
    w("## Headline")
    w("")
    w(_table([h], list(h.keys()), {k: "{:.3g}" for k in h}))
    w("")
    w("## Targets (2-core CPU, N = 1000, float64)")
    w("")
    w("| target | measured | met |")
    w("|---|---|---|")
    for name, value, goal, better in (
        ("ms per cold iLQR iteration, parallel search (<= 2)", h.get("ms_per_iteration_cold"), 2.0, "low"),
        ("ms per warm MPC step (<= 1.5)", h.get("ms_per_warm_mpc_step"), 1.5, "low"),
        ("real-time factor (>= 3)", h.get("realtime_factor"), 3.0, "high"),
    ):
        met = None if value is None else (value <= goal if better == "low" else value >= goal)
        shown = "-" if value is None else f"{value:.3g}"
        w(f"| {name} | {shown} | {'-' if met is None else ('yes' if met else 'no')} |")
    la = R.get("loadavg")
    if R.get("loadavg_observed"):
        w("")
        w(f"Load during this run: {R['loadavg_observed']}. Absolute times are inflated by the shared CPU; "
          "`benchmarks/quiet_check.py` repeats the headline numbers in one minute.")
    if la and "end" in la:
        w("")
        w(f"Load average (1 min) at the start and end of the suite: {la['start']:.2f} and {la['end']:.2f} on "
          f"{m['cores']} cores. A load near or above the core count means another process shared the CPU and "
          "the absolute times above are inflated; see the closing notes / docs/design.md for quiet-machine numbers.")
    w("")
    w("## Cold vs warm start")
    w("")
    w(_table(R["cold_vs_warm"], ["cost", "init", "noise", "first_iterations", "warm_mean", "warm_p95", "warm_max",
                                 "mpc_steps", "reached", "wall_s", "ms_per_step", "max_abs_u"],
             {"warm_mean": "{:.2f}", "warm_p95": "{:.1f}", "wall_s": "{:.2f}", "ms_per_step": "{:.2f}",
              "max_abs_u": "{:.2f}"}))
    w("")
    w("## Speed per iLQR iteration (cold solve from zero input)")
    w("")
    w("Component times are one call each on a fixed trajectory; ms/iteration is the whole cold solve "
      "divided by its iterations.")
    w("")
    w(_table(R["speed"], ["N", "dtype", "derivatives_ms", "backward_ms", "line_search_parallel_ms",
                          "line_search_staged_ms", "rollout_ms", "iterations_parallel", "ms_per_iteration_parallel",
                          "ms_per_iteration_staged", "compile_s_parallel"],
             {k: "{:.3f}" for k in ("derivatives_ms", "backward_ms", "line_search_parallel_ms",
                                    "line_search_staged_ms", "rollout_ms", "ms_per_iteration_parallel",
                                    "ms_per_iteration_staged")} | {"compile_s_parallel": "{:.2f}"}))
    w("")
    w("## Warm MPC step and real-time factor (noiseless paper scenario)")
    w("")
    rows = [{"variant": k, **v} for k, v in R["warm_step"].items()]
    w(_table(rows, ["variant", "mpc_steps", "first_iterations", "warm_mean", "wall_s", "ms_per_step",
                    "ms_per_warm_step", "realtime_factor", "compile_s"],
             {"warm_mean": "{:.2f}", "wall_s": "{:.2f}", "ms_per_step": "{:.2f}", "ms_per_warm_step": "{:.2f}",
              "realtime_factor": "{:.2f}", "compile_s": "{:.1f}"}))
    w("")
    w("`ms_per_warm_step` takes the first (cold) solve out of the loop's wall time. `realtime_factor` is "
      "simulated time / wall time of the whole loop, compilation excluded.")
    w("")
    w("## Batched throughput")
    w("")
    w("Solves: `vmap` of the cold solve over perturbed x0. Closed loops: `vmap` over seeds, noise std 0.2, "
      f"{R['batched']['closed_loops'][0]['steps_per_run']} MPC steps each (the swing phase; full runs at "
      "large batch do not fit a 2-core machine's time budget).")
    w("")
    w(_table(R["batched"]["solves"], ["batch", "s", "solves_per_s", "speedup_vs_batch1", "mean_iterations",
                                      "max_iterations", "compile_s"],
             {"s": "{:.3f}", "solves_per_s": "{:.2f}", "speedup_vs_batch1": "{:.2f}", "mean_iterations": "{:.1f}",
              "compile_s": "{:.1f}"}))
    w("")
    w(_table(R["batched"]["closed_loops"], ["batch", "steps_per_run", "s", "mpc_steps_per_s", "speedup_vs_batch1",
                                            "compile_s"],
             {"s": "{:.2f}", "mpc_steps_per_s": "{:.1f}", "speedup_vs_batch1": "{:.2f}", "compile_s": "{:.1f}"}))
    w("")
    w("On a 2-core CPU the work is compute-bound, so batching buys little: a vmapped batch runs in lockstep "
      "(each iLQR loop until its slowest member converges, with `lax.cond` turned into `select`, so both "
      "branches run), and XLA on CPU runs a batch on one core. The large batches belong on a GPU.")
    w("")
    w("## Crocoddyl on the same acrobot")
    w("")
    c = R["crocoddyl"]
    w("```json")
    w(json.dumps(c, indent=1)[:6000])
    w("```")
    w("")
    systems_json = RESULTS_DIR / "bench_systems.json"
    if systems_json.exists():  # `python benchmarks/bench_systems.py` writes it (a few minutes)
        import bench_systems

        with open(systems_json) as f:
            w(bench_systems.report_section(json.load(f)))
    shooting_json = RESULTS_DIR / "shooting.json"
    if shooting_json.exists():  # `python benchmarks/bench_shooting.py --out benchmarks/results/shooting.json`
        import bench_shooting

        with open(shooting_json) as f:
            w(bench_shooting.report_section(json.load(f)))
    unroll_json = RESULTS_DIR / "scan_unroll.json"
    if unroll_json.exists():  # `python benchmarks/bench_scan_unroll.py --out benchmarks/results/scan_unroll.json`
        import bench_scan_unroll

        with open(unroll_json) as f:
            w(bench_scan_unroll.report_section(json.load(f)))
    mjx_json = RESULTS_DIR / "mjx.json"
    if mjx_json.exists():  # `python benchmarks/bench_mjx.py --out benchmarks/results/mjx.json` (minutes)
        import bench_mjx

        with open(mjx_json) as f:
            w(bench_mjx.report_section(json.load(f)))
        plant_json = RESULTS_DIR / "mujoco_c_plant.json"
        if plant_json.exists():  # `python benchmarks/mujoco_c_plant.py --out benchmarks/results/mujoco_c_plant.json`
            with open(plant_json) as f:
                w(bench_mjx.plant_section(json.load(f)))
    eager_json = RESULTS_DIR / "bench_eager_derivatives.json"
    if eager_json.exists():  # `python benchmarks/bench_eager_derivatives.py`
        import bench_eager_derivatives

        before_json = RESULTS_DIR / bench_eager_derivatives.BEFORE_JSON
        before = json.loads(before_json.read_text()) if before_json.exists() else None
        w(bench_eager_derivatives.report_section(json.loads(eager_json.read_text()), before))
    w("## GPU")
    w("")
    gpu = R.get("gpu")
    if gpu:
        w("```json")
        w(json.dumps(gpu, indent=1))
        w("```")
    else:
        w("No GPU was lent to the session that produced this report; the GPU tables are not measured. "
          "`benchmarks/run_all.py` runs unchanged on a CUDA machine (install `jax[cuda12]`), and "
          "`benchmarks/bench_sweep.py` measures batched sweeps.")
    with open(path, "w") as f:
        f.write("\n".join(L) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test of the suite")
    ap.add_argument("--out", default=str(HERE / "RESULTS.md"))
    ap.add_argument("--json", default="results.json",
                    help="a file name (in benchmarks/results/) or a path (default: %(default)s)")
    ap.add_argument("--skip", default="", help="comma-separated sections to skip")
    ap.add_argument("--report-only", action="store_true", help="rewrite RESULTS.md from the existing JSON")
    args = ap.parse_args(argv)
    if args.report_only:
        with open(result_path(args.json)) as f:
            write_report(json.load(f), args.out)
        return
    skip = set(filter(None, args.skip.split(",")))
    t0 = time.perf_counter()
    N = 200 if args.quick else 1000
    R = {"machine": machine_info(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "quick": args.quick,
         "loadavg": {"start": os.getloadavg()[0]}}
    R["crocoddyl"] = {"skipped": True} if "crocoddyl" in skip else crocoddyl_section(N)
    _log(f"crocoddyl: {json.dumps(R['crocoddyl'])[:400]}")
    R["speed"] = [] if "speed" in skip else speed(
        [250, 500] if args.quick else [250, 500, 1000, 2000, 4000], [jnp.float64, jnp.float32])
    R["warm_step"] = {} if "warm" in skip else warm_step(N)
    R["cold_vs_warm"] = [] if "coldwarm" in skip else cold_vs_warm(N, args.quick)
    R["batched"] = {"solves": [], "closed_loops": [{"steps_per_run": 0}]} if "batched" in skip else batched(
        N, [1, 8] if args.quick else [1, 8, 64, 256], 20 if args.quick else 100)
    gpu_path = RESULTS_DIR / "gpu_results.json"  # optional: GPU numbers measured elsewhere
    if gpu_path.exists():
        with open(gpu_path) as f:
            R["gpu"] = json.load(f)
    speed_1000 = next((r for r in R["speed"] if r["N"] == N and r["dtype"] == "float64"), {})
    default = R["warm_step"].get("default", {})
    croc = R["crocoddyl"].get("crocoddyl_ms_per_iteration")
    R["headline"] = {
        "ms_per_iteration_cold": speed_1000.get("ms_per_iteration_parallel"),
        "ms_per_iteration_cold_staged": speed_1000.get("ms_per_iteration_staged"),
        "ms_per_warm_mpc_step": default.get("ms_per_warm_step"),
        "realtime_factor": default.get("realtime_factor"),
        "crocoddyl_ms_per_iteration": croc,
        "crocoddyl_over_jilqr": (croc / speed_1000["ms_per_iteration_parallel"]) if croc and speed_1000 else None,
    }
    R.update(R["headline"])
    R["total_s"] = time.perf_counter() - t0
    R["loadavg"]["end"] = os.getloadavg()[0]
    path = write_result(args.json, R)
    write_report(R, args.out)
    _log(f"wrote {args.out} and {path} ({R['total_s']:.0f} s)")


if __name__ == "__main__":
    main()
