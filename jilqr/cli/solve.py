"""`jilqr solve`: one iLQR solve of a system's problem (open loop, any system), timed
twice (compile + run, then run): cold from the rollout of the initial inputs, or from a
state trajectory (``--start line``: the geodesic from the initial state to the goal) with
``--shooting multiple``; ``--derivatives fd`` takes the dynamics Jacobians by central
differences."""

from __future__ import annotations

import dataclasses
import time

from ._common import (
    get_bounds,
    get_horizon,
    get_problem,
    initial_inputs,
    paper_note,
    problem_flags,
    setup_jax,
    system_from_args,
)


def run(args) -> int:
    """`jilqr solve`: exit status 0."""
    setup_jax(args.float32)
    import jax.numpy as jnp

    import jilqr

    s = system_from_args(args)
    cost, problem = get_problem(s, args.cost)
    if args.derivatives != "autodiff":
        problem = dataclasses.replace(problem, derivatives=args.derivatives)
    N = get_horizon(args.horizon, s.horizon)
    bounds = get_bounds(args.u_max, s)
    dtype = jnp.float32 if args.float32 else jnp.float64
    p = s.default_params(dtype)
    init, U0 = initial_inputs(s, args.init, N, p, dtype)
    x0 = s.initial_state(dtype)
    options = jilqr.Options.paper(shooting=args.shooting)
    if args.start == "line":
        # the geodesic from x0 to the goal state (a straight line in a vector space)
        goal = jnp.asarray(s.x_goal, dtype)
        d = problem.difference(x0, goal)
        X0 = jnp.stack([problem.retract(x0, t * d) for t in jnp.linspace(0.0, 1.0, N + 1, dtype=dtype)])

    def solve():
        if args.start == "line":
            sol = jilqr.solve_from(problem, X0, U0, p, options, bounds=bounds)
        else:
            sol = jilqr.solve(problem, x0, U0, p, options, bounds=bounds)
        sol.cost.block_until_ready()
        return sol

    t = time.perf_counter()
    solve()
    first = time.perf_counter() - t
    t = time.perf_counter()
    sol = solve()
    run_s = time.perf_counter() - t
    its = int(sol.iterations)
    err = float(s.goal_error(sol.X[-1], p))
    if bounds is None:
        limit = ""
    elif args.u_max is not None:
        limit = f", |u| <= {args.u_max:g}"
    else:  # the system's own actuator limits
        limit = f", {_number(bounds[0])} <= u <= {_number(bounds[1])}"
    start = "cold" if args.start == "rollout" else "from the line to the goal,"
    print(f"{start} {s.name} solve ({cost}, init {init}, N={N}{limit}, {args.shooting} shooting, "
          f"{'' if args.derivatives == 'autodiff' else 'fd derivatives, '}{jnp.dtype(dtype).name})")
    print(f"  status       {sol.status_name}")
    print(f"  largest gap  {float(sol.gap):.3g}")
    paper = (paper_note(s, "55") if cost == s.problem_names[0] and init == "zero" and args.start == "rollout"
             else "")
    print(f"  iterations   {its}{paper}")
    print(f"  final cost   {float(sol.cost):.6f}")
    print(f"  final state  {[round(float(v), 4) for v in sol.X[-1]]}")
    print(f"  goal error   {err:.4f} (goal < {s.goal_tol:g})")
    print(f"  compile+run  {first:.2f} s, run {run_s * 1e3:.1f} ms "
          f"({run_s * 1e3 / max(its, 1):.2f} ms/iteration)")
    return 0


def _number(v) -> str:
    """A bound as text: ``-1`` or ``[-1, -2]``."""
    import numpy as np

    v = np.asarray(v, float)
    return f"{float(v):g}" if v.ndim == 0 else "[" + ", ".join(f"{x:g}" for x in v) + "]"


def register(sub):
    sp = sub.add_parser("solve", help="one iLQR solve of a system's problem")
    problem_flags(sp, closed_loop=False)
    sp.add_argument("--shooting", choices=("single", "multiple"), default="single",
                    help="single (default) or multiple shooting (iterates with gaps, closed by the line search)")
    sp.add_argument("--start", choices=("rollout", "line"), default="rollout",
                    help="rollout: the rollout of the initial inputs (default); line: the states on the "
                         "geodesic from the initial state to the goal, with the initial inputs (use it with "
                         "--shooting multiple)")
    sp.add_argument("--derivatives", choices=("autodiff", "fd"), default="autodiff",
                    help="the dynamics Jacobians: autodiff (jax.jacfwd, default) or fd (central differences "
                         "in the tangent space)")
    sp.set_defaults(func=run)
    return sp
