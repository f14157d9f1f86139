"""`jilqr sweep`: a resumable noise-robustness sweep of a system's closed loop
(``--system NAME``, any system of `jilqr.systems` with an MPC task; the paper's swing-up
by default), or, with several ``--plant-scale`` / ``--correction`` values, a grid of such
sweeps (one per plant perturbation and correction) with a model-error report.

The output directory is a sweep directory of `jilqr.sweep.sweep_to_dir` (manifest, one file
per batch, lock), and once every batch is there it also holds the report of
`jilqr.sweep.write_report`: ``summary.md``, ``summary.json``, ``results.npz``,
``success_rate.png``, ``steps_histogram.png``, and the paper's Figures 5 and 6 for one seed
(``fig5_noisy_run.png``, ``fig6_difference.png``).
"""

from __future__ import annotations

import os
import signal
import sys
import time

from ._common import (
    CORRECTIONS,
    INITS,
    CLIError,
    add_cost,
    add_float32,
    add_horizon,
    add_init,
    add_max_steps,
    add_noise_std,
    add_quiet,
    add_system,
    add_u_max,
    add_warm_start,
    check_init,
    get_bounds,
    get_correction,
    get_horizon,
    get_max_steps,
    get_plant,
    get_problem,
    initial_inputs,
    mpc_options,
    parse_plant_scale,
    plant_flags,
    plant_params,
    setup_jax,
    system_from_args,
)


def _floats(text):
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"--noise-std: expected comma-separated numbers, got {text!r}") from None


def _inits(text):
    inits = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in inits if v not in INITS]
    if bad or not inits:
        raise SystemExit(f"--init: expected a comma-separated subset of {','.join(INITS)}, got {text!r}")
    return inits


def _initial_guesses(s, text, N, params, dtype):
    """(labels, inits for `jilqr.sweep.run`): names stay names, the system's own guess becomes a
    ("system", array) pair; no --init is the system's guess, labelled "zero" when it is all
    zeros (as `jilqr swingup`)."""
    if text is None:
        label, U = initial_inputs(s, None, N, params, dtype)
        return [label], [label if label == "zero" else (label, U)]
    labels, inits = [], []
    for name in _inits(text):
        check_init(s, name)
        labels.append(name)
        inits.append((name, initial_inputs(s, name, N, params, dtype)[1]) if name == "system" else name)
    return labels, inits


def _resolve(args) -> dict:
    """The system and everything taken from it: the flags' values or the system's defaults.
    Raises `CLIError` for a flag that does not apply."""
    import jax.numpy as jnp

    s = system_from_args(args, closed_loop=True)
    cost, problem = get_problem(s, args.cost)
    horizon = get_horizon(args.horizon, s.mpc.horizon)
    dtype = jnp.float32 if args.float32 else jnp.float64
    params = s.default_params(dtype)
    labels, inits = _initial_guesses(s, args.init, horizon, params, dtype)
    scales = [{} if t.strip() == "nominal" else parse_plant_scale(s, t) for t in (args.plant_scale or [])]
    corrections = [v.strip() for v in args.correction.split(",") if v.strip()]
    if not corrections or len(set(corrections)) != len(corrections):
        raise CLIError(f"--correction: expected distinct values from {','.join(CORRECTIONS)}, "
                           f"got {args.correction!r}")
    if args.identify_steps and "parameters" not in corrections:
        raise CLIError("--identify-steps applies to --correction parameters only")
    for c in corrections:
        # checks the name and that the system has parameters to estimate
        get_correction(s, c, args.identify_steps if c == "parameters" else 0)
    get_plant(s, args.plant_integrator)
    return dict(system=s, cost=cost, problem=problem, horizon=horizon, dtype=dtype, params=params,
                labels=labels, inits=inits, max_steps=get_max_steps(s, args.max_steps, horizon),
                bounds=get_bounds(args.u_max, s), scales=scales, corrections=corrections)


def _result_args(args, resolved: dict | None = None) -> dict:
    """The arguments that define the results (and so go into the manifest), with the
    system's defaults filled in."""
    r = _resolve(args) if resolved is None else resolved
    out = {
        "system": r["system"].name, "seeds": args.seeds, "seed_start": args.seed_start,
        "noise_std": _floats(args.noise_std), "init": list(r["labels"]), "batch": args.batch,
        "horizon": r["horizon"], "max_steps": args.max_steps, "float32": args.float32,
        "warm_start": args.warm_start, "feedback_gains": args.feedback_gains,
        "line_search": args.line_search, "cost": r["cost"], "u_max": args.u_max,
    }
    # model-error keys only when given, so that sweeps from before them still resume
    if r["scales"]:
        out["plant_scale"] = r["scales"]
    if args.plant_integrator is not None:
        out["plant_integrator"] = args.plant_integrator
    if r["corrections"] != ["none"]:
        out["correction"] = r["corrections"]
    if args.identify_steps:
        out["identify_steps"] = args.identify_steps
    return out


def model_error_cells(r) -> list:
    """(directory name, plant scale, correction name) of every cell of the model-error grid."""
    from jilqr.sweep import scale_label

    scales = r["scales"] or [{}]
    return [(f"{scale_label(sc)}-{c}", sc, c) for sc in scales for c in r["corrections"]]


def run(args) -> int:
    """`jilqr sweep`: exit status 0 when done, 2 for a flag that does not apply or a
    directory that holds another sweep, 130 when interrupted."""
    setup_jax(args.float32)
    import jax

    if args.distributed:
        given = {"coordinator_address": args.coordinator, "num_processes": args.num_processes,
                 "process_id": args.process_id}
        jax.distributed.initialize(**{k: v for k, v in given.items() if v is not None})
    import jax.numpy as jnp

    import jilqr.mpc
    from jilqr.sweep import (
        SweepDirError,
        sweep_to_dir,
        write_model_error_report,
        write_report,
        write_seed_figures,
    )

    if args.batch is None:
        args.batch = 8 if jax.devices()[0].platform == "cpu" else 64
    r = _resolve(args)
    s, problem, horizon, dtype, params = r["system"], r["problem"], r["horizon"], r["dtype"], r["params"]
    inits, max_steps, bounds = r["inits"], r["max_steps"], r["bounds"]
    if args.seeds < 1 or args.batch < 1:
        print("jilqr sweep: error: --seeds and --batch must be >= 1", file=sys.stderr)
        return 2
    x0 = s.initial_state(dtype)
    result_args = _result_args(args, r)
    options = mpc_options(s, warm_start=args.warm_start, max_steps=max_steps,
                              feedback_gains=args.feedback_gains, line_search=args.line_search)
    cells = model_error_cells(r)
    plant = get_plant(s, args.plant_integrator)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    noise_stds = result_args["noise_std"]
    n_dev = len(jax.devices())
    if not args.quiet:
        print(f"jilqr sweep: {s.name}, {len(noise_stds)} noise stds x {len(inits)} inits x "
              f"{len(seeds)} seeds, batch {args.batch}, {n_dev} device{'s' * (n_dev > 1)} "
              f"({jax.devices()[0].platform}), "
              f"{jnp.dtype(dtype).name}, into {args.out}/", file=sys.stderr)
    # A running batch is one XLA call that Python cannot interrupt: the first Ctrl-C stops
    # the sweep once that batch is saved, a second one at once (losing the running batch).
    stop = {"requested": False}

    def on_sigint(signum, frame):
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True
        print("\nstopping after the running batch is saved (Ctrl-C again to stop now)", file=sys.stderr)

    def after_batch(b):
        if stop["requested"]:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    t = time.perf_counter()
    grid = len(cells) > 1
    try:
        results = {}
        for name, scale, corr in cells:
            # a grid: one resumable sub-sweep per (perturbation, correction) in out/NAME/
            cell_out = os.path.join(args.out, name) if grid else args.out
            cell_args = (dict(result_args, cell={"plant_scale": scale, "correction": corr}) if grid
                         else result_args)
            if grid and not args.quiet:
                print(f"jilqr sweep: cell {name}", file=sys.stderr)
            results[name] = sweep_to_dir(
                cell_out, cell_args, problem, x0, params, seeds=seeds, noise_stds=noise_stds, inits=inits,
                horizon=horizon, options=options.replace(correction=get_correction(
                    s, corr, args.identify_steps if corr == "parameters" else 0)),
                batch=args.batch, progress=not args.quiet, after_batch=after_batch, bounds=bounds, m=s.m,
                plant=jilqr.mpc.Plant(plant, plant_params(params, scale) if scale else None))
    except SweepDirError as e:
        print(f"jilqr sweep: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished batches are in {args.out}/; rerun the same command to resume",
              file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGINT, previous)
    wall = time.perf_counter() - t
    if jax.process_index() != 0:
        return 0
    if grid:
        md = write_model_error_report(args.out, results, cells, result_args)
        print(md)
        computed = sum(len(res.computed) for res in results.values())
        print(f"computed {computed} batches in {wall:.1f} s; the model-error summary and plots in "
              f"{args.out}/, each cell in {args.out}/CELL/")
        return 0
    result = results[cells[0][0]]
    extra = {"wall_s_this_run": wall, "batches_computed_this_run": len(result.computed),
             "devices": n_dev, "platform": jax.devices()[0].platform}
    if not args.no_figures:
        fig_noise = args.figure_noise
        if fig_noise is None:
            fig_noise = 0.2 if 0.2 in noise_stds else max(noise_stds)
        extra["figure_run"] = write_seed_figures(
            args.out, problem, x0, params, seed=seeds[0] if args.figure_seed is None else args.figure_seed,
            noise_std=fig_noise, init=inits[0], horizon=horizon, options=options, dt=float(params.model.dt),
            bounds=bounds, m=s.m, system=s)
    _, md = write_report(args.out, result, result_args, extra)
    print(md)
    n_batches = -(-result.stats.steps.size // args.batch)
    print(f"computed {len(result.computed)} of {n_batches} batches in {wall:.1f} s; "
          f"summary, plots and figures in {args.out}/")
    return 0


def register(sub):
    sp = sub.add_parser("sweep", help="noise-robustness sweep over seeds (resumable)",
                        description="A system's closed loop for many seeds, noise stds and initial guesses, "
                                    "vmapped in batches (sharded over all JAX devices). Rerun the same "
                                    "command on the same --out to resume.")
    add_system(sp, closed_loop=True)
    sp.add_argument("--seeds", type=int, default=100, help="number of seeds")
    sp.add_argument("--seed-start", type=int, default=0, help="first seed (seeds are consecutive)")
    add_noise_std(sp, several=True)
    add_init(sp, several=True)
    sp.add_argument("--batch", type=int, default=None,
                    help="closed loops per vmapped call (default: 8 on a CPU, where larger batches cost "
                         "more per run, benchmarks/RESULTS.md; 64 on other platforms)")
    add_horizon(sp)
    add_max_steps(sp)
    add_float32(sp)
    add_warm_start(sp)
    sp.add_argument("--feedback-gains", choices=("shifted", "fresh", "none"), default=None,
                    help="gains of the feedback warm start (default: MPCOptions' default)")
    sp.add_argument("--line-search", choices=("staged", "parallel", "sequential"), default=None,
                    help="line search of each step's iLQR (default: MPCOptions' default)")
    add_cost(sp)
    add_u_max(sp)
    sp.add_argument("--out", required=True, help="output directory (resumable)")
    sp.add_argument("--figure-seed", type=int, default=None,
                    help="seed of Figures 5 and 6 (default: the first)")
    sp.add_argument("--figure-noise", type=float, default=None,
                    help="noise std of Figures 5 and 6 (default: 0.2 if swept, else the largest)")
    sp.add_argument("--no-figures", action="store_true", help="skip Figures 5 and 6 (two more closed loops)")
    add_quiet(sp)
    plant_flags(sp, sweep=True)
    sp.add_argument("--distributed", action="store_true",
                    help="call jax.distributed.initialize() first (several hosts; see docs/design.md)")
    sp.add_argument("--coordinator", default=None, help="with --distributed: coordinator host:port")
    sp.add_argument("--num-processes", type=int, default=None, help="with --distributed")
    sp.add_argument("--process-id", type=int, default=None, help="with --distributed")
    sp.set_defaults(func=run)
    return sp
