"""The `jilqr` command line: `jilqr swingup`, `jilqr solve`, `jilqr sweep`, `jilqr systems`.

Every command takes ``--system NAME`` (a name of `jilqr.systems`, default the paper's
system); the system gives the problem, parameters, initial state, goal test, labels and
drawing. `swingup` and `sweep` need a closed-loop task (``System.mpc``); `solve` works for
every system. A flag that does not apply to the chosen system is an error (exit status 2)
that says why, e.g. ``--cost`` naming a problem the system does not have, or
``--init sine`` for a system with several inputs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

DEFAULT_SYSTEM = "acrobot"
# The paper's numbers, printed beside ours for its system (section 3.3).
PAPER_REFERENCE = {"first_iterations": 55, "mpc_steps": 1175}
INITS = ("system", "zero", "sine", "square")


class CLIError(Exception):
    """A flag that does not apply, or a bad value: printed as ``jilqr CMD: error: ...``."""


def _setup_jax(float32: bool):
    import jax

    jax.config.update("jax_enable_x64", not float32)


# ----------------------------------------------------------------------------- shared by the commands


def get_system(name: str, *, closed_loop: bool = False):
    """The system called `name`; with `closed_loop`, one that has an MPC task."""
    import jilqr.systems

    try:
        s = jilqr.systems.get(name)
    except KeyError as e:
        raise CLIError(f"--system {name}: {e.args[0]}") from None
    if closed_loop and s.mpc is None:
        with_mpc = [n for n in jilqr.systems.names() if jilqr.systems.get(n).mpc is not None]
        raise CLIError(
            f"--system {s.name}: this system has no closed-loop task (its System.mpc is None), so there is "
            f"nothing to swing up or sweep; systems with one: {', '.join(with_mpc)}. "
            f"`jilqr solve --system {s.name}` solves it open loop")
    return s


def get_problem(s, cost: str | None):
    """(name, Problem): `cost`, or the system's default problem when None."""
    if cost is None:
        return s.problem_names[0], s.problem()
    if cost not in s.problem_names:
        raise CLIError(f"--cost {cost}: system {s.name!r} has no such problem; it has: {', '.join(s.problem_names)}")
    return cost, s.problem(cost)


def get_horizon(value, default: int) -> int:
    N = default if value is None else value
    if N < 1:
        raise CLIError(f"--horizon must be >= 1, got {N}")
    return N


def check_init(s, init: str) -> None:
    if init in ("sine", "square") and s.m > 1:
        raise CLIError(
            f"--init {init}: the paper's {init} guess is a unit-amplitude wave on one input; system "
            f"{s.name!r} has {s.m} inputs ({', '.join(s.input_labels)}): use --init system (its own guess) "
            f"or --init zero")
    if init not in INITS:
        raise CLIError(f"--init: expected one of {', '.join(INITS)}, got {init!r}")


def initial_inputs(s, init: str | None, N: int, params, dtype):
    """(label, (N, m) array). ``None`` is the system's own guess, labelled ``"zero"`` when
    it is all zeros (the same guess as ``--init zero``) and ``"system"`` otherwise."""
    import jax.numpy as jnp
    import numpy as np

    import jilqr

    if init is None or init == "system":
        U = jnp.asarray(s.initial_inputs(N, params), dtype)
        label = "zero" if init is None and not np.any(np.asarray(U)) else "system"
        return label, U
    check_init(s, init)
    return init, jilqr.mpc.initial_guess(init, N, s.m, dtype)


def get_max_steps(s, value, N: int) -> int:
    """`value`, or the system's budget shifted with the horizon: N + (max_steps - horizon)
    of its `MPCSetup` (the paper's system: N + 500)."""
    if value is not None:
        if value < 1:
            raise CLIError(f"--max-steps must be >= 1, got {value}")
        return value
    return N + max(1, s.mpc.max_steps - s.mpc.horizon)


def get_bounds(u_max):
    if u_max is None:
        return None
    if not u_max > 0:
        raise CLIError(f"--u-max must be > 0, got {u_max}")
    return (-u_max, u_max)


CORRECTIONS = ("none", "disturbance", "parameters")
PLANT_INTEGRATORS = ("euler", "rk4")


def parse_plant_scale(s, text: str | None) -> dict:
    """``"m2=1.1,l1=0.9"`` -> ``{"m2": 1.1, "l1": 0.9}``, checked against the fields of the
    system's ``params.model``."""
    if text is None or not text.strip():
        return {}
    model = s.default_params().model
    fields = tuple(model._fields) if hasattr(model, "_fields") else tuple(model)
    scale = {}
    for item in text.split(","):
        if not item.strip():
            continue
        name, sep, value = item.partition("=")
        name = name.strip()
        if name.startswith("model."):
            name = name[len("model."):]
        try:
            factor = float(value)
        except ValueError:
            factor = None
        if not sep or factor is None:
            raise CLIError(f"--plant-scale: expected NAME=FACTOR[,NAME=FACTOR...], got {item.strip()!r}")
        if name not in fields:
            raise CLIError(f"--plant-scale {name}: system {s.name!r} has no model parameter {name!r}; it has: "
                           f"{', '.join(fields)}")
        if name in scale:
            raise CLIError(f"--plant-scale: {name} given twice")
        if not factor > 0:
            raise CLIError(f"--plant-scale {name}={value}: the factor must be > 0")
        scale[name] = factor
    return scale


def plant_params(params, scale: dict):
    """`params` with the model parameters in `scale` multiplied by their factors."""
    model = params.model
    if hasattr(model, "_replace"):
        return params._replace(model=model._replace(**{k: getattr(model, k) * v for k, v in scale.items()}))
    return params._replace(model={**model, **{k: model[k] * v for k, v in scale.items()}})


def get_plant(s, integrator: str | None):
    """The plant function for ``--plant-integrator``: ``None`` (the model itself) when not
    given, else the system's continuous dynamics integrated with that method at the model's
    dt (read from ``params.model.dt``)."""
    if integrator is None:
        return None
    if integrator not in PLANT_INTEGRATORS:
        raise CLIError(f"--plant-integrator: expected one of {', '.join(PLANT_INTEGRATORS)}, got {integrator!r}")
    if s.continuous_dynamics is None:
        raise CLIError(f"--plant-integrator {integrator}: system {s.name!r} is defined in discrete time (it has no "
                       f"continuous dynamics to integrate differently)")
    return _plant_function(s.name, integrator)


_PLANTS = {}


def _plant_function(name: str, integrator: str):
    # one function per (system, integrator), so repeated runs do not recompile
    key = (name, integrator)
    if key not in _PLANTS:
        import jilqr.integrators
        import jilqr.systems

        s = jilqr.systems.get(name)
        _PLANTS[key] = jilqr.integrators.discretize(s.continuous_dynamics, _model_dt, integrator)
    return _PLANTS[key]


def _model_dt(params):
    return params.model.dt


def get_correction(s, name: str | None, identify_steps: int = 0):
    """The `MPCOptions.correction` for ``--correction``: ``None``, a `DisturbanceEstimator`
    (on every state component, over the whole horizon), or a `ParameterEstimator` of the
    system's default subset (`System.estimation_names`), with an identification phase of
    `identify_steps` probe steps (``--identify-steps``; parameters only)."""
    import jilqr

    if identify_steps and name != "parameters":
        raise CLIError(f"--identify-steps applies to --correction parameters only, not {name or 'none'!r}")
    if identify_steps < 0:
        raise CLIError(f"--identify-steps must be >= 0, got {identify_steps}")
    if name is None or name == "none":
        return None
    if name == "disturbance":
        return jilqr.DisturbanceEstimator()
    if name == "parameters":
        names = s.estimation_names()
        if not names:
            raise CLIError(f"--correction parameters: system {s.name!r} has no model parameters to estimate "
                           f"(its params.model holds only dt)")
        return jilqr.ParameterEstimator(names=names, identify_steps=identify_steps)
    raise CLIError(f"--correction: expected one of {', '.join(CORRECTIONS)}, got {name!r}")


def correction_summary(correction, params, cs) -> dict | None:
    """The final estimate and the estimator's report, as plain JSON values."""
    if correction is None:
        return None
    import jilqr

    return {"method": correction.method, "estimate": jilqr.mpc.estimate(correction, params, cs),
            "status": int(cs.status), "status_text": jilqr.mpc.CorrectionStatus.describe(cs.status),
            "updates": int(cs.updates), "rejected": int(cs.rejected), "active": bool(cs.active)}


def mpc_options(s, *, warm_start, max_steps, feedback_gains=None, line_search=None, correction=None):
    import jilqr

    options = jilqr.MPCOptions(warm_start=warm_start, goal_error=s.goal_error, goal_tol=s.goal_tol,
                               max_steps=max_steps, correction=correction)
    return options.replace(
        feedback_gains=feedback_gains or options.feedback_gains,
        solver=options.solver.replace(line_search=line_search or options.solver.line_search))


def _paper(s, text: str) -> str:
    return f" (paper: {text})" if s.name == DEFAULT_SYSTEM else ""


# ----------------------------------------------------------------------------- commands


def _cmd_systems(args):
    import jilqr.systems

    rows = [("name", "n", "m", "problems", "closed loop (N, max steps)", "description")]
    for name, n, m, description in jilqr.systems.describe():
        s = jilqr.systems.get(name)
        loop = f"{s.mpc.horizon}, {s.mpc.max_steps}" if s.mpc is not None else "-"
        rows.append((name, str(n), str(m), ", ".join(s.problem_names), loop, description))
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]) - 1)]
    for r in rows:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)) + "  " + r[-1])
    print(f"\n`jilqr swingup --system NAME` and `jilqr sweep --system NAME` need a closed loop; "
          f"`jilqr solve --system NAME` works for all (default: {DEFAULT_SYSTEM}).")
    return 0


def _cmd_solve(args):
    _setup_jax(args.float32)
    import jax.numpy as jnp

    import jilqr

    s = get_system(args.system)
    cost, problem = get_problem(s, args.cost)
    N = get_horizon(args.horizon, s.horizon)
    bounds = get_bounds(args.u_max)
    dtype = jnp.float32 if args.float32 else jnp.float64
    p = s.default_params(dtype)
    init, U0 = initial_inputs(s, args.init, N, p, dtype)
    x0 = s.initial_state(dtype)

    def solve():
        sol = jilqr.solve(problem, x0, U0, p, jilqr.Options.paper(), bounds=bounds)
        sol.cost.block_until_ready()
        return sol

    t = time.perf_counter()
    solve()
    first = time.perf_counter() - t
    t = time.perf_counter()
    sol = solve()
    run = time.perf_counter() - t
    its = int(sol.iterations)
    err = float(s.goal_error(sol.X[-1], p))
    limit = f", |u| <= {args.u_max:g}" if bounds is not None else ""
    print(f"cold {s.name} solve ({cost}, init {init}, N={N}{limit}, {jnp.dtype(dtype).name})")
    print(f"  status       {sol.status_name}")
    print(f"  iterations   {its}" + (_paper(s, "55") if cost == s.problem_names[0] and init == "zero" else ""))
    print(f"  final cost   {float(sol.cost):.6f}")
    print(f"  final state  {[round(float(v), 4) for v in sol.X[-1]]}")
    print(f"  goal error   {err:.4f} (goal < {s.goal_tol:g})")
    print(f"  compile+run  {first:.2f} s, run {run * 1e3:.1f} ms ({run * 1e3 / max(its, 1):.2f} ms/iteration)")
    return 0


def _cmd_swingup(args):
    _setup_jax(args.float32)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jilqr
    from jilqr import plot
    from jilqr._progress import ProgressBar

    s = get_system(args.system, closed_loop=True)
    cost, problem = get_problem(s, args.cost)
    N = get_horizon(args.horizon, s.mpc.horizon)
    S = get_max_steps(s, args.max_steps, N)
    bounds = get_bounds(args.u_max)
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
    started = []

    def progress(done, total):
        if not started:
            started.append(time.perf_counter())
        bar.update(done, total)

    result = jilqr.mpc.run_chunked(
        problem, x0, U0, p, key=key, noise_std=noise, options=options, chunk=args.chunk,
        callback=progress, bounds=bounds, plant=plant, plant_params=pp,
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
        "first_iterations": int(iters[K0]) if steps > K0 else int(result.first_iterations),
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
    if scale or args.plant_integrator or correction is not None:  # only then: default summaries keep their keys
        summary["plant"] = {"scale": scale, "integrator": args.plant_integrator or s.integrator}
        summary["correction"] = correction_summary(correction, p, result.state.correction) or {"method": "none"}
    reached = "reached the goal" if summary["reached"] else "did NOT reach the goal"
    print(f"{s.name} closed loop: {reached} in {steps} MPC steps ({summary['sim_time_s']:.2f} s simulated"
          f"{'; paper: ' + str(PAPER_REFERENCE['mpc_steps']) if s.name == DEFAULT_SYSTEM else ''})")
    paper_first = _paper(s, str(PAPER_REFERENCE["first_iterations"]))
    print(f"  first solve iterations  {summary['first_iterations']}{paper_first}")
    if steps > K0 + 1:
        counts = np.bincount(iters[K0 + 1:])
        hist = ", ".join(f"{k}: {c}" for k, c in enumerate(counts) if c)
        print(f"  warm iterations/step    mean {summary['mean_warm_iterations']:.2f}, "
              f"max {int(iters[K0 + 1:].max())} ({hist})")
    print(f"  final error             {summary['final_error']:.4f} (goal < {options.goal_tol:g})")
    if steps:
        print("  solve status            " + ", ".join(f"{k}: {c}" for k, c in summary["solve_status"].items()))
        if summary["solve_status"].get("nonfinite"):
            print(f"  WARNING: {summary['solve_status']['nonfinite']} MPC steps applied their plan unoptimized "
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


def _common(sp):
    sp.add_argument("--system", default=DEFAULT_SYSTEM,
                    help=f"a system of jilqr.systems (`jilqr systems` lists them; default {DEFAULT_SYSTEM})")
    sp.add_argument("--init", choices=INITS, default=None,
                    help="initial input guess: the system's own (default), zero, or the paper's unit sine / "
                         "square wave (one-input systems)")
    sp.add_argument("--cost", default=None,
                    help="the system's problem, e.g. smooth-abs or quadratic (default: its first; see `jilqr systems`)")
    sp.add_argument("--horizon", type=int, default=None,
                    help="horizon N (default: the system's; its MPC horizon for swingup and sweep)")
    sp.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    sp.add_argument("--u-max", type=float, default=None,
                    help="input limit: optimize under |u_i| <= U_MAX for every input (default: unlimited)")


def plant_flags(sp, *, sweep: bool):
    """--plant-scale, --plant-integrator, --correction (swingup: one value each; sweep: a grid)."""
    if sweep:
        sp.add_argument("--plant-scale", action="append", default=None, metavar="NAME=FACTOR[,NAME=FACTOR...]",
                        help="a plant perturbation: scale model parameters of the plant only, e.g. m2=1.1; repeat "
                             "for a grid of perturbations (add 'nominal' for the exact plant); default: the model")
        sp.add_argument("--correction", default="none",
                        help=f"comma-separated online model corrections from {','.join(CORRECTIONS)} (default none)")
    else:
        sp.add_argument("--plant-scale", default=None, metavar="NAME=FACTOR[,NAME=FACTOR...]",
                        help="scale model parameters of the plant only, e.g. m2=1.1,l1=0.9 (default: plant = model)")
        sp.add_argument("--correction", choices=CORRECTIONS, default="none",
                        help="online model correction: none (default), disturbance (offset-free MPC) or parameters "
                             "(online estimation of the system's default subset; docs/robustness.md)")
    sp.add_argument("--identify-steps", type=int, default=0, metavar="K",
                    help="with --correction parameters: an identification phase of K MPC steps before the first "
                         "solve, applying a probe input (ParameterEstimator.identify_steps; docs/robustness.md); "
                         "default 0")
    sp.add_argument("--plant-integrator", choices=PLANT_INTEGRATORS, default=None,
                    help="integrate the plant with this method at the model's dt (default: the model's own "
                         "discrete dynamics)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="jilqr",
        description=f"iLQR / MPC for the systems of jilqr.systems (default {DEFAULT_SYSTEM}: the swing-up of "
                    f"Tassa et al. 2012)")
    sub = parser.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("swingup", help="the closed-loop MPC task of a system (the paper's swing-up by default)")
    _common(sp)
    sp.add_argument("--noise-std", type=float, default=0.0, help="std of Gaussian input noise")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--warm-start", choices=("feedback", "shift"), default="feedback")
    sp.add_argument("--out", default=None, help="directory for the figures")
    sp.add_argument("--json", default=None, help="file for the JSON summary")
    sp.add_argument("--animate", action="store_true", help="also write swingup.gif into --out")
    sp.add_argument("--chunk", type=int, default=50, help="MPC steps between progress updates")
    sp.add_argument("--max-steps", type=int, default=None,
                    help="cap on MPC steps (default: horizon + the system's budget past its MPC horizon; "
                         "paper: horizon + 500)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    plant_flags(sp, sweep=False)
    sp.set_defaults(func=_cmd_swingup)

    sp = sub.add_parser("solve", help="one cold iLQR solve of a system's problem")
    _common(sp)
    sp.set_defaults(func=_cmd_solve)

    sp = sub.add_parser("systems", help="list the systems")
    sp.set_defaults(func=_cmd_systems)

    from . import _sweep_cli

    _sweep_cli.register(sub)

    args = parser.parse_args(argv)
    try:
        return args.func(args) or 0
    except CLIError as e:
        print(f"jilqr {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
