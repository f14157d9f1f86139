"""`jilqr swingup`: a system's closed-loop MPC task, once (the paper's swing-up by default),
with its summary (printed, and as JSON with ``--json``) and figures (``--out``)."""

from __future__ import annotations

import json
import os
import sys
import time

from ._common import (
    DEFAULT_SYSTEM,
    PAPER_REFERENCE,
    CLIError,
    add_max_steps,
    add_noise_std,
    add_quiet,
    add_warm_start,
    correction_summary,
    get_bounds,
    get_correction,
    get_horizon,
    get_max_steps,
    get_plant,
    get_problem,
    initial_inputs,
    mpc_options,
    paper_note,
    parse_plant_scale,
    plant_flags,
    plant_params,
    problem_flags,
    setup_jax,
    system_from_args,
)


def run(args) -> int:
    """`jilqr swingup`: exit status 0 when the goal was reached, 1 when not."""
    setup_jax(args.float32)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jilqr
    from jilqr import plot
    from jilqr._progress import ProgressBar

    s = system_from_args(args, closed_loop=True)
    cost, problem = get_problem(s, args.cost)
    N = get_horizon(args.horizon, s.mpc.horizon)
    S = get_max_steps(s, args.max_steps, N)
    bounds = get_bounds(args.u_max, s)
    if args.chunk < 1:
        raise CLIError(f"--chunk must be >= 1, got {args.chunk}")
    dtype = jnp.float32 if args.float32 else jnp.float64
    p = s.default_params(dtype)
    init, U0 = initial_inputs(s, args.init, N, p, dtype)
    x0 = s.initial_state(dtype)
    scale = parse_plant_scale(s, args.plant_scale)
    plant = get_plant(s, args.plant_integrator)
    pp = plant_params(p, scale) if scale else None
    correction = get_correction(s, args.correction, args.identify_steps)
    options = mpc_options(s, warm_start=args.warm_start, max_steps=S, correction=correction)
    key = jax.random.PRNGKey(args.seed)
    noise = jnp.asarray(args.noise_std, dtype)

    # run_chunked calls back with 0 steps done once the loop is compiled, so that wall_s
    # excludes compilation.
    bar = ProgressBar(f"{s.name} closed loop", enabled=not args.quiet)
    t = time.perf_counter()
    started: list = []

    def progress(done, total):
        if not started:
            started.append(time.perf_counter())
        bar.update(done, total)

    result = jilqr.mpc.run_chunked(
        problem, x0, U0, p, key=key, noise_std=noise, options=options, chunk=args.chunk,
        callback=progress, bounds=bounds, plant=jilqr.mpc.Plant(plant, pp),
    )
    result.steps.block_until_ready()
    compile_s = started[0] - t
    wall_s = time.perf_counter() - started[0]
    bar.close("done")

    steps = int(result.steps)
    iters = np.asarray(result.log.iterations[:steps])
    K0 = getattr(correction, "identify_steps", 0) or 0  # probe steps before the first solve
    X = np.asarray(result.log.x[: steps + 1])
    U = np.asarray(result.log.u[:steps])
    dt = float(p.model.dt)
    summary = {
        "system": s.name,
        "scenario": {
            "init": init, "cost": cost, "noise_std": args.noise_std, "seed": args.seed,
            "warm_start": args.warm_start, "horizon": N, "dtype": jnp.dtype(dtype).name,
            "max_steps": S,
        },
        "u_max": args.u_max,
        # the first solve: step 0, or the step after an identification phase
        "first_iterations": int(result.first_iterations),
        "mpc_steps": steps,
        "reached": bool(result.reached),
        "iterations_per_step": [int(v) for v in iters],
        "mean_warm_iterations": float(iters[K0 + 1:].mean()) if steps > K0 + 1 else None,
        "max_mu": float(np.nanmax(np.asarray(result.log.mu[:steps]))) if steps else None,
        "max_abs_u": float(np.max(np.abs(U))) if steps else None,
        "final_error": float(result.final_error),
        "solve_status": {jilqr.Status.name_of(k): int(c) for k, c in enumerate(np.bincount(
            np.asarray(result.log.status[:steps]), minlength=1)) if c},
        "compile_s": compile_s,
        "wall_s": wall_s,
        "sim_time_s": steps * dt,
        "realtime_factor": steps * dt / wall_s if wall_s > 0 else None,
        "ms_per_mpc_step": 1e3 * wall_s / max(steps, 1),
    }
    # only then: the default summaries keep their keys
    if scale or args.plant_integrator or correction is not None:
        summary["plant"] = {"scale": scale, "integrator": args.plant_integrator or s.integrator}
        summary["correction"] = (correction_summary(correction, p, result.state.correction)
                                 or {"method": "none"})
    reached = "reached the goal" if summary["reached"] else "did NOT reach the goal"
    print(f"{s.name} closed loop: {reached} in {steps} MPC steps ({summary['sim_time_s']:.2f} s simulated"
          f"{'; paper: ' + str(PAPER_REFERENCE['mpc_steps']) if s.name == DEFAULT_SYSTEM else ''})")
    paper_first = paper_note(s, str(PAPER_REFERENCE["first_iterations"]))
    print(f"  first solve iterations  {summary['first_iterations']}{paper_first}")
    if steps > K0 + 1:
        counts = np.bincount(iters[K0 + 1:])
        hist = ", ".join(f"{k}: {c}" for k, c in enumerate(counts) if c)
        print(f"  warm iterations/step    mean {summary['mean_warm_iterations']:.2f}, "
              f"max {int(iters[K0 + 1:].max())} ({hist})")
    print(f"  final error             {summary['final_error']:.4f} (goal < {options.goal_tol:g})")
    if steps:
        status = summary["solve_status"]
        print("  solve status            " + ", ".join(f"{k}: {c}" for k, c in status.items()))
        if status.get("nonfinite"):
            print(f"  WARNING: {status['nonfinite']} MPC steps applied their plan unoptimized "
                  "(non-finite warm start)", file=sys.stderr)
    if scale or args.plant_integrator:
        scaled = ", ".join(f"{k} x{v:g}" for k, v in scale.items()) or "model parameters"
        print(f"  plant                   {scaled}, {summary['plant']['integrator']}")
    if correction is not None:
        c = summary["correction"]
        est = ", ".join(f"{k.split('.')[-1]} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                        for k, v in c["estimate"].items())
        print(f"  correction              {c['method']}: {est} ({c['status_text']})")
    if steps:
        print(f"  max mu                  {summary['max_mu']:.3g}")
        print(f"  max |u|                 {summary['max_abs_u']:.3f}")
    print(f"  compile                 {compile_s:.2f} s")
    rtf = f"{summary['realtime_factor']:.2f}x real time" if summary["realtime_factor"] is not None else ""
    print(f"  closed loop             {wall_s:.2f} s wall, {summary['ms_per_mpc_step']:.2f} ms/step, {rtf}")

    if args.out:
        os.makedirs(args.out, exist_ok=True)
        figs = {
            "fig1_snapshots.png": plot.snapshots(s, X, p, every=max(1, steps // 30),
                                                 title=f"{s.name} under MPC"),
            "fig2_states.png": plot.states(X, dt, title=f"{s.name}: states", system=s),
            "fig3_input.png": plot.inputs(U, dt, title=f"{s.name}: applied inputs", system=s),
            "iterations.png": plot.iterations(iters),
        }
        import matplotlib.pyplot as plt

        for name, fig in figs.items():
            fig.savefig(os.path.join(args.out, name), dpi=110)
            plt.close(fig)
        if args.animate:
            plot.animate(X, os.path.join(args.out, "swingup.gif"), dt, every=max(1, steps // 100), system=s,
                         params=p)
        print(f"  figures in {args.out}/")
    if args.json:
        d = os.path.dirname(args.json)
        if d:
            os.makedirs(d, exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)
        print(f"  summary in {args.json}")
    return 0 if summary["reached"] else 1


def register(sub):
    sp = sub.add_parser("swingup",
                        help="the closed-loop MPC task of a system (the paper's swing-up by default)")
    problem_flags(sp, closed_loop=True)
    add_noise_std(sp, several=False)
    sp.add_argument("--seed", type=int, default=0)
    add_warm_start(sp)
    sp.add_argument("--out", default=None, help="directory for the figures")
    sp.add_argument("--json", default=None, help="file for the JSON summary")
    sp.add_argument("--animate", action="store_true", help="also write swingup.gif into --out")
    sp.add_argument("--chunk", type=int, default=50, help="MPC steps between progress updates")
    add_max_steps(sp)
    add_quiet(sp)
    plant_flags(sp, sweep=False)
    sp.set_defaults(func=run)
    return sp
