"""The `jilqr` command line: `jilqr swingup`, `jilqr solve`."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _setup_jax(float32: bool):
    import jax

    jax.config.update("jax_enable_x64", not float32)


def _cmd_solve(args):
    _setup_jax(args.float32)
    import jax.numpy as jnp

    import jilqr
    from jilqr.systems import acrobot

    dtype = jnp.float32 if args.float32 else jnp.float64
    p = acrobot.default_params(dtype)
    U0 = jilqr.mpc.initial_guess(args.init, args.horizon, 1, dtype)
    problem = acrobot.problem(args.cost)
    t = time.perf_counter()
    sol = jilqr.solve(problem, acrobot.x0(dtype), U0, p, jilqr.Options.paper())
    sol.cost.block_until_ready()
    first = time.perf_counter() - t
    t = time.perf_counter()
    sol = jilqr.solve(problem, acrobot.x0(dtype), U0, p, jilqr.Options.paper())
    sol.cost.block_until_ready()
    run = time.perf_counter() - t
    print(f"cold acrobot solve ({args.cost}, init {args.init}, N={args.horizon}, {jnp.dtype(dtype).name})")
    print(f"  status       {sol.status_name}")
    print(f"  iterations   {int(sol.iterations)}  (paper: 55)")
    print(f"  final cost   {float(sol.cost):.6f}")
    print(f"  final state  {[round(float(v), 4) for v in sol.X[-1]]}")
    print(f"  goal error   {float(acrobot.position_error(sol.X[-1])):.4f}")
    print(f"  compile+run  {first:.2f} s, run {run * 1e3:.1f} ms ({run * 1e3 / int(sol.iterations):.2f} ms/iteration)")


def _cmd_swingup(args):
    _setup_jax(args.float32)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jilqr
    from jilqr import plot
    from jilqr._progress import ProgressBar
    from jilqr.systems import acrobot

    dtype = jnp.float32 if args.float32 else jnp.float64
    p = acrobot.default_params(dtype)
    problem = acrobot.problem(args.cost)
    U0 = jilqr.mpc.initial_guess(args.init, args.horizon, 1, dtype)
    x0 = acrobot.x0(dtype)
    options = jilqr.MPCOptions(warm_start=args.warm_start, error_fn=acrobot.position_error,
                               max_steps=args.max_steps)
    bounds = None if args.u_max is None else (-args.u_max, args.u_max)
    key = jax.random.PRNGKey(args.seed)
    noise = jnp.asarray(args.noise_std, dtype)
    S = options.steps_for(args.horizon)

    # run_chunked calls back with 0 steps done once the loop is compiled, so that wall_s
    # excludes compilation.
    bar = ProgressBar("swing-up", enabled=not args.quiet)
    t = time.perf_counter()
    started = []

    def progress(done, total):
        if not started:
            started.append(time.perf_counter())
        bar.update(done, total)

    result = jilqr.mpc.run_chunked(
        problem, x0, U0, p, key=key, noise_std=noise, options=options, chunk=args.chunk,
        callback=progress, bounds=bounds,
    )
    result.steps.block_until_ready()
    compile_s = started[0] - t
    wall_s = time.perf_counter() - started[0]
    bar.close("done")

    steps = int(result.steps)
    iters = np.asarray(result.log.iterations[:steps])
    X = np.asarray(result.log.x[: steps + 1])
    U = np.asarray(result.log.u[:steps])
    dt = float(p.model.dt)
    summary = {
        "scenario": {
            "init": args.init, "cost": args.cost, "noise_std": args.noise_std, "seed": args.seed,
            "warm_start": args.warm_start, "horizon": args.horizon, "dtype": jnp.dtype(dtype).name,
            "max_steps": S,
        },
        "u_max": args.u_max,
        "first_iterations": int(result.first_iterations),
        "mpc_steps": steps,
        "reached": bool(result.reached),
        "iterations_per_step": [int(v) for v in iters],
        "mean_warm_iterations": float(iters[1:].mean()) if steps > 1 else None,
        "max_mu": float(np.nanmax(np.asarray(result.log.mu[:steps]))),
        "max_abs_u": float(np.max(np.abs(U))),
        "final_error": float(result.final_error),
        "compile_s": compile_s,
        "wall_s": wall_s,
        "sim_time_s": steps * dt,
        "realtime_factor": steps * dt / wall_s,
        "ms_per_mpc_step": 1e3 * wall_s / max(steps, 1),
    }
    print(f"swing-up: {'reached the goal' if summary['reached'] else 'did NOT reach the goal'} "
          f"in {steps} MPC steps ({summary['sim_time_s']:.2f} s simulated; paper: 1175)")
    print(f"  first solve iterations  {summary['first_iterations']} (paper: 55)")
    if steps > 1:
        counts = np.bincount(iters[1:])
        hist = ", ".join(f"{k}: {c}" for k, c in enumerate(counts) if c)
        print(f"  warm iterations/step    mean {summary['mean_warm_iterations']:.2f}, max {int(iters[1:].max())} ({hist})")
    print(f"  final error             {summary['final_error']:.4f} (goal < {options.goal_tol})")
    print(f"  max mu                  {summary['max_mu']:.3g}")
    print(f"  max |u|                 {summary['max_abs_u']:.3f}")
    print(f"  compile                 {compile_s:.2f} s")
    print(f"  closed loop             {wall_s:.2f} s wall, {summary['ms_per_mpc_step']:.2f} ms/step, "
          f"{summary['realtime_factor']:.2f}x real time")

    if args.out:
        os.makedirs(args.out, exist_ok=True)
        figs = {
            "fig1_snapshots.png": plot.acrobot_snapshots(X, every=max(1, steps // 30)),
            "fig2_states.png": plot.states(X, dt),
            "fig3_input.png": plot.inputs(U, dt),
            "iterations.png": plot.iterations(iters),
        }
        for name, fig in figs.items():
            fig.savefig(os.path.join(args.out, name), dpi=110)
        if args.animate:
            plot.animate(X, os.path.join(args.out, "swingup.gif"), dt)
        print(f"  figures in {args.out}/")
    if args.json:
        d = os.path.dirname(args.json)
        if d:
            os.makedirs(d, exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)
        print(f"  summary in {args.json}")
    return 0 if summary["reached"] else 1


def _common(sp):
    sp.add_argument("--init", choices=("zero", "sine", "square"), default="zero", help="initial input guess")
    sp.add_argument("--cost", choices=("smooth-abs", "quadratic"), default="smooth-abs")
    sp.add_argument("--horizon", type=int, default=1000, help="MPC horizon N (paper: 1000)")
    sp.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    sp.add_argument("--u-max", type=float, default=None,
                    help="input limit: optimize under |u| <= U_MAX (default: unlimited)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jilqr", description="iLQR / MPC acrobot swing-up (Tassa et al. 2012)")
    sub = parser.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("swingup", help="the paper's closed-loop MPC swing-up")
    _common(sp)
    sp.add_argument("--noise-std", type=float, default=0.0, help="std of Gaussian input noise")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--warm-start", choices=("feedback", "shift"), default="feedback")
    sp.add_argument("--out", default=None, help="directory for the figures")
    sp.add_argument("--json", default=None, help="file for the JSON summary")
    sp.add_argument("--animate", action="store_true", help="also write swingup.gif into --out")
    sp.add_argument("--chunk", type=int, default=50, help="MPC steps between progress updates")
    sp.add_argument("--max-steps", type=int, default=None, help="cap on MPC steps (default: horizon + 500)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_swingup)

    sp = sub.add_parser("solve", help="one cold iLQR solve of the acrobot swing-up")
    _common(sp)
    sp.set_defaults(func=_cmd_solve)

    from . import _sweep_cli  # noqa: F401  (registers `jilqr sweep` when present)

    _sweep_cli.register(sub)

    args = parser.parse_args(argv)
    return args.func(args) or 0


if __name__ == "__main__":
    sys.exit(main())
