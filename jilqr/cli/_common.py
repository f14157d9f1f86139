"""What the subcommands of `jilqr` share: `CLIError`, the JAX set-up, the flags, and the
resolution of a flag's value against the chosen system (its problem, horizon, initial
guess, step budget, bounds, plant and model correction).

JAX and the rest of jilqr are imported inside the functions that need them, as everywhere in
the command line.
"""

from __future__ import annotations

from typing import Callable

DEFAULT_SYSTEM = "acrobot"
# The paper's numbers, printed beside ours for its system (section 3.3).
PAPER_REFERENCE = {"first_iterations": 55, "mpc_steps": 1175}
INITS = ("system", "zero", "sine", "square")
CORRECTIONS = ("none", "disturbance", "parameters")
PLANT_INTEGRATORS = ("euler", "rk4")
SCALES = "NAME=FACTOR[,NAME=FACTOR...]"  # the metavar of --plant-scale


class CLIError(Exception):
    """A flag that does not apply, or a bad value: printed as ``jilqr CMD: error: ...``."""


def setup_jax(float32: bool) -> None:
    """Float64 unless `float32`: the one place the command line sets JAX's precision."""
    import jax

    jax.config.update("jax_enable_x64", not float32)


# ----------------------------------------------------------------------------- flags


def add_system(sp, *, closed_loop: bool) -> None:
    """--system; `closed_loop`: the command needs a system with an MPC task."""
    if closed_loop:
        what = "a system of jilqr.systems with an MPC task (`jilqr systems`"
    else:
        what = "a system of jilqr.systems (`jilqr systems` lists them"
    sp.add_argument("--system", default=DEFAULT_SYSTEM, help=f"{what}; default {DEFAULT_SYSTEM})")


def add_init(sp, *, several: bool) -> None:
    """--init: one initial guess, or (`several`, a sweep) a comma-separated list of them."""
    if several:
        sp.add_argument("--init", default=None,
                        help="comma-separated initial guesses from system,zero,sine,square (default: the "
                             "system's own; sine and square only for one-input systems)")
    else:
        sp.add_argument("--init", choices=INITS, default=None,
                        help="initial input guess: the system's own (default), zero, or the paper's unit "
                             "sine / square wave (one-input systems)")


def add_cost(sp) -> None:
    sp.add_argument("--cost", default=None,
                    help="the system's problem, e.g. smooth-abs or quadratic (default: its first; "
                         "see `jilqr systems`)")


def add_horizon(sp) -> None:
    sp.add_argument("--horizon", type=int, default=None,
                    help="horizon N (default: the system's; its MPC horizon for swingup and sweep)")


def add_float32(sp) -> None:
    sp.add_argument("--float32", action="store_true", help="run in float32 (default float64)")


def add_u_max(sp) -> None:
    sp.add_argument("--u-max", type=float, default=None,
                    help="input limit: optimize under |u_i| <= U_MAX for every input (default: unlimited)")


def add_noise_std(sp, *, several: bool) -> None:
    """--noise-std: one std, or (`several`, a sweep) a comma-separated list of them."""
    if several:
        sp.add_argument("--noise-std", default="0.2", help="comma-separated input-noise stds, e.g. 0,0.1,0.2")
    else:
        sp.add_argument("--noise-std", type=float, default=0.0, help="std of Gaussian input noise")


def add_warm_start(sp) -> None:
    sp.add_argument("--warm-start", choices=("feedback", "shift"), default="feedback")


def add_max_steps(sp) -> None:
    sp.add_argument("--max-steps", type=int, default=None,
                    help="cap on MPC steps (default: horizon + the system's budget past its MPC horizon; "
                         "paper: horizon + 500)")


def add_quiet(sp) -> None:
    sp.add_argument("--quiet", action="store_true", help="no progress bar")


def problem_flags(sp, *, closed_loop: bool) -> None:
    """--system (or --model and its task), --init, --cost, --horizon, --float32, --u-max: the
    problem to solve."""
    add_system(sp, closed_loop=closed_loop)
    model_flags(sp)
    add_init(sp, several=False)
    add_cost(sp)
    add_horizon(sp)
    add_float32(sp)
    add_u_max(sp)


def model_flags(sp) -> None:
    """--model FILE with its task (--site/--body and --target, or --goal-qpos), --locked,
    --backend, --substeps: a MuJoCo or URDF model instead of a built-in system."""
    g = sp.add_argument_group("a model file instead of --system (jilqr.mujoco)")
    g.add_argument("--model", default=None, metavar="FILE",
                   help="an MJCF or URDF file: solve a task on it (with --site or --body and --target, or "
                        "--goal-qpos)")
    g.add_argument("--site", default=None, help="the site to bring to --target")
    g.add_argument("--body", default=None, help="the body to bring to --target")
    g.add_argument("--target", default=None, metavar="X,Y,Z", help="the target world position [m]")
    g.add_argument("--goal-qpos", default=None, metavar="Q,...", help="a goal configuration (nq numbers)")
    g.add_argument("--locked", default=None, metavar="JOINT=VALUE[,...]",
                   help="joints fixed at these positions (a gripper's fingers)")
    g.add_argument("--backend", choices=("auto", "rigid", "mjx"), default="auto",
                   help="the dynamics backend (default auto: rigid where the model allows it)")
    g.add_argument("--substeps", type=int, default=1, help="model timesteps per stage (default 1)")
    g.add_argument("--goal-tol", type=float, default=0.01, help="the task's goal tolerance (default 0.01)")


def _floats(flag: str, text: str, n: int | None = None) -> list:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CLIError(f"{flag}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and len(values) != n:
        raise CLIError(f"{flag}: expected {n} numbers, got {len(values)}")
    return values


def system_from_args(args, *, closed_loop: bool = False):
    """The built-in system of --system, or the task of --model on a loaded model."""
    if getattr(args, "model", None) is None:
        for flag in ("site", "body", "target", "goal_qpos", "locked"):
            if getattr(args, flag, None) is not None:
                raise CLIError(f"--{flag.replace('_', '-')} applies with --model only")
        return get_system(args.system, closed_loop=closed_loop)
    if args.system != DEFAULT_SYSTEM:
        raise CLIError("give --system or --model, not both")
    import jilqr.mujoco

    locked = {}
    if args.locked:
        for item in args.locked.split(","):
            name, sep, value = item.partition("=")
            if not sep:
                raise CLIError(f"--locked: expected JOINT=VALUE[,...], got {item!r}")
            locked[name.strip()] = _floats("--locked", value, 1)[0]
    try:
        model = jilqr.mujoco.load(args.model, backend=args.backend, substeps=args.substeps, locked=locked,
                                  meshes=False)
        target = None if args.target is None else _floats("--target", args.target, 3)
        goal = None if args.goal_qpos is None else _floats("--goal-qpos", args.goal_qpos, model.nq)
        return jilqr.mujoco.task_system(model, site=args.site, body=args.body, target=target, goal_qpos=goal,
                                        horizon=args.horizon or 100, goal_tol=args.goal_tol)
    except (ValueError, FileNotFoundError) as e:
        raise CLIError(f"--model {args.model}: {e}") from None


def plant_flags(sp, *, sweep: bool) -> None:
    """--plant-scale, --correction, --identify-steps, --plant-integrator (swingup: one value
    each; sweep: a grid)."""
    if sweep:
        sp.add_argument("--plant-scale", action="append", default=None, metavar=SCALES,
                        help="a plant perturbation: scale model parameters of the plant only, e.g. m2=1.1; "
                             "repeat for a grid of perturbations (add 'nominal' for the exact plant); "
                             "default: the model")
        sp.add_argument("--correction", default="none",
                        help=f"comma-separated online model corrections from {','.join(CORRECTIONS)} "
                             f"(default none)")
    else:
        sp.add_argument("--plant-scale", default=None, metavar=SCALES,
                        help="scale model parameters of the plant only, e.g. m2=1.1,l1=0.9 "
                             "(default: plant = model)")
        sp.add_argument("--correction", choices=CORRECTIONS, default="none",
                        help="online model correction: none (default), disturbance (offset-free MPC) or "
                             "parameters (online estimation of the system's default subset; "
                             "docs/robustness.md)")
    sp.add_argument("--identify-steps", type=int, default=0, metavar="K",
                    help="with --correction parameters: an identification phase of K MPC steps before the "
                         "first solve, applying a probe input (ParameterEstimator.identify_steps; "
                         "docs/robustness.md); default 0")
    sp.add_argument("--plant-integrator", choices=PLANT_INTEGRATORS, default=None,
                    help="integrate the plant with this method at the model's dt (default: the model's own "
                         "discrete dynamics)")


# ----------------------------------------------------------------------------- values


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
        raise CLIError(f"--cost {cost}: system {s.name!r} has no such problem; it has: "
                       f"{', '.join(s.problem_names)}")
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


def get_bounds(u_max, s=None):
    """``--u-max`` as symmetric bounds; without it, the system's actuator limits
    (`System.input_bounds`, ``None`` for most systems)."""
    if u_max is None:
        return None if s is None else s.input_bounds
    if not u_max > 0:
        raise CLIError(f"--u-max must be > 0, got {u_max}")
    return (-u_max, u_max)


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
            raise CLIError(f"--plant-scale {name}: system {s.name!r} has no model parameter {name!r}; "
                           f"it has: {', '.join(fields)}")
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
        raise CLIError(f"--plant-integrator: expected one of {', '.join(PLANT_INTEGRATORS)}, "
                       f"got {integrator!r}")
    if s.continuous_dynamics is None:
        raise CLIError(f"--plant-integrator {integrator}: system {s.name!r} is defined in discrete time "
                       f"(it has no continuous dynamics to integrate differently)")
    return _plant_function(s.name, integrator)


_PLANTS: dict[tuple[str, str], Callable] = {}


def _plant_function(name: str, integrator: str):
    # one function per (system, integrator), so repeated runs do not recompile
    key = (name, integrator)
    if key not in _PLANTS:
        import jilqr.integrators
        import jilqr.systems

        s = jilqr.systems.get(name)
        if s.continuous_dynamics is None:
            raise CLIError(f"--plant-integrator: system {name!r} is defined in discrete time")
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
        return jilqr.mpc.DisturbanceEstimator()
    if name == "parameters":
        names = s.estimation_names()
        if not names:
            raise CLIError(f"--correction parameters: system {s.name!r} has no model parameters to estimate "
                           f"(its params.model holds only dt)")
        return jilqr.mpc.ParameterEstimator(names=names, identify_steps=identify_steps)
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

    options = jilqr.mpc.MPCOptions(warm_start=warm_start, goal_error=s.goal_error, goal_tol=s.goal_tol,
                                   max_steps=max_steps, correction=correction)
    return options.replace(
        feedback_gains=feedback_gains or options.feedback_gains,
        solver=options.solver.replace(line_search=line_search or options.solver.line_search))


def paper_note(s, text: str) -> str:
    """`` (paper: TEXT)`` for the paper's system, else nothing."""
    return f" (paper: {text})" if s.name == DEFAULT_SYSTEM else ""
