"""Bit-for-bit fingerprint of the library's results, for refactors.

Runs a fixed set of scenarios (cold and warm solves, bounds, augmented-Lagrangian
constraints, exact Hessian, the parallel backward pass, gradients, closed loops with and
without model correction, a vmapped sweep batch, float32) and writes every output array to
an ``.npz``. A refactor that keeps every number writes the same file:

    python benchmarks/fingerprint.py --out /tmp/after.npz
    PYTHONPATH=/tmp/old python benchmarks/fingerprint.py --package jilqr_old --out /tmp/before.npz
    python benchmarks/fingerprint.py --compare /tmp/before.npz /tmp/after.npz

``--package`` imports another copy of the library (an old commit's ``jilqr/`` copied to
``/tmp/old/jilqr_old``), so one script fingerprints both sides. The scenarios call only
the public API; `_api` bridges the spellings that changed between versions.
"""

from __future__ import annotations

import argparse
import importlib
import sys

import numpy as np


def _api(jl):
    """The spellings that differ between library versions."""
    mpc = jl.mpc
    has_plant = hasattr(mpc, "Plant")

    def plant_kw(plant_params):
        if plant_params is None:
            return {}
        return {"plant": mpc.Plant(params=plant_params)} if has_plant else {"plant_params": plant_params}

    sweep_mod = getattr(jl, "sweep")
    run_batch = getattr(sweep_mod, "run_batch", None) or jl.run_batch
    return mpc, plant_kw, run_batch


def obstacle_unicycle(jl):
    """(problem, x0, params): the unicycle of package `jl` around a round obstacle, with its
    final position held at the origin (an inequality and a final equality), from (-2, -1, 0.3)."""
    import jax.numpy as jnp

    unicycle = importlib.import_module(jl.__name__ + ".systems.unicycle")

    def obstacle(x, u, p):
        return jnp.stack([0.25 - jnp.sum((x[:2] - jnp.asarray([-1.0, -0.5])) ** 2)])

    def final_eq(x, p):
        return x[:2]

    problem = jl.Problem(unicycle.PROBLEM.dynamics, unicycle.PROBLEM.running_cost, unicycle.PROBLEM.final_cost,
                         inequality=obstacle, final_equality=final_eq)
    return problem, jnp.asarray([-2.0, -1.0, 0.3], jnp.float64), unicycle.default_params(jnp.float64)


def scenarios(jl):
    import jax
    import jax.numpy as jnp

    from_systems = importlib.import_module(jl.__name__ + ".systems")
    acrobot, pendulum, cartpole = from_systems.acrobot, from_systems.pendulum, from_systems.cartpole
    mpc, plant_kw, run_batch = _api(jl)
    out = {}

    def put(name, tree):
        for i, leaf in enumerate(jax.tree_util.tree_leaves(tree)):
            out[f"{name}/{i}"] = np.asarray(leaf)

    f64 = jnp.float64
    # the paper's cold solve (55 iterations)
    P = acrobot.default_params(f64)
    x0 = acrobot.x0(f64)
    sol = jl.solve(acrobot.problem("smooth-abs"), x0, jnp.zeros((acrobot.HORIZON, 1), f64), P, jl.Options.paper())
    put("acrobot_cold", sol)
    # a warm solve from the shifted plan
    warm = jl.solve_from(acrobot.problem(), jnp.concatenate([sol.X[1:], sol.X[-1:]]),
                         jnp.concatenate([sol.U[1:], sol.U[-1:]]), P, jl.Options.paper(line_search="staged"))
    put("acrobot_warm", warm)
    # float32
    P32 = acrobot.default_params(jnp.float32)
    put("acrobot_f32", jl.solve(acrobot.problem(), acrobot.x0(jnp.float32), jnp.zeros((200, 1), jnp.float32), P32,
                                jl.Options(max_iterations=40)))
    # bounds, exact Hessian, parallel backward pass on the cart-pole
    Pc = cartpole.default_params(f64)
    xc = jnp.asarray(cartpole.SYSTEM.x0, f64)
    Uc = jnp.zeros((cartpole.HORIZON, 1), f64)
    put("cartpole_bounds", jl.solve(cartpole.PROBLEM, xc, Uc, Pc, jl.Options(max_iterations=60), bounds=(-8.0, 8.0)))
    put("cartpole_exact", jl.solve(cartpole.PROBLEM, xc, Uc, Pc, jl.Options(max_iterations=60, hessian="exact")))
    put("cartpole_parallel", jl.solve(cartpole.PROBLEM, xc, Uc, Pc,
                                      jl.Options(max_iterations=60, backward_pass="parallel")))
    # a unicycle with an obstacle and a final equality, plus bounds: the augmented Lagrangian,
    # and the interior point (the default of Options since 0.3.0)
    cons, xu, Pu = obstacle_unicycle(jl)
    put("unicycle_al", jl.solve(cons, xu, jnp.zeros((60, 2), f64), Pu,
                                jl.Options(max_iterations=100, constraints=jl.ALOptions()), bounds=(-2.0, 2.0)))
    put("unicycle_ip", jl.solve(cons, xu, jnp.zeros((60, 2), f64), Pu,
                                jl.Options(max_iterations=100, constraints=jl.InteriorPointOptions()),
                                bounds=(-2.0, 2.0)))
    # gradients: implicit and unrolled, in x0 and a parameter
    Pp = pendulum.default_params(f64)
    xp = jnp.asarray(pendulum.SYSTEM.x0, f64)
    Up = jnp.zeros((40, 1), f64)
    opts_g = jl.Options(max_iterations=30, tol=1e-10)

    def cost_of(x0_, dt, adjoint):
        p = Pp._replace(model=Pp.model._replace(dt=dt))
        return jl.solve(pendulum.PROBLEM, x0_, Up, p, opts_g, adjoint).cost

    dt = Pp.model.dt
    put("grad_implicit", jax.grad(cost_of, argnums=(0, 1))(xp, dt, jl.ImplicitAdjoint()))
    put("grad_unrolled", jax.grad(cost_of, argnums=(0, 1))(xp, dt, jl.UnrolledAdjoint()))
    # closed loops: the acrobot with noise, bounds and a changed plant
    Pa = acrobot.default_params(f64)
    opts = mpc.MPCOptions(goal_error=acrobot.goal_error, max_steps=40)
    plant_p = Pa._replace(model=Pa.model._replace(m2=Pa.model.m2 * 1.1))
    put("mpc_noise", mpc.run(acrobot.problem(), x0, jnp.zeros((120, 1), f64), Pa, key=jax.random.PRNGKey(3),
                             noise_std=0.2, options=opts, bounds=(-20.0, 20.0), **plant_kw(plant_p)))
    put("mpc_fresh", mpc.run(acrobot.problem(), x0, jnp.zeros((120, 1), f64), Pa,
                             options=opts.replace(feedback_gains="fresh")))
    put("mpc_shift", mpc.run(acrobot.problem(), x0, jnp.zeros((120, 1), f64), Pa,
                             options=opts.replace(warm_start="shift")))
    put("mpc_constrained", mpc.run(cons, xu, jnp.zeros((30, 2), f64), Pu,
                                   options=mpc.MPCOptions(solver=jl.Options(constraints=jl.ALOptions()),
                                                          max_steps=15)))
    # model correction: parameters (with an identification phase) and disturbance
    opts_c = mpc.MPCOptions(goal_error=pendulum.SYSTEM.goal_error, max_steps=60)
    plant_c = Pp._replace(model=Pp.model._replace(m=Pp.model.m * 1.3))
    est_p = mpc.ParameterEstimator(names=("model.m",), forgetting=0.95, identify_steps=5, probe_period=8)
    est_d = mpc.DisturbanceEstimator(gain=0.3)
    for name, est in (("corr_params", est_p), ("corr_disturbance", est_d)):
        put(name, mpc.run(pendulum.PROBLEM, xp, jnp.zeros((30, 1), f64), Pp, key=jax.random.PRNGKey(1),
                          noise_std=0.05, options=opts_c.replace(correction=est), **plant_kw(plant_c)))
        put(name + "_fixed", mpc.run_fixed(pendulum.PROBLEM, xp, jnp.zeros((30, 1), f64), Pp, steps=12,
                                           options=opts_c.replace(correction=est), **plant_kw(plant_c)))
    # a vmapped sweep batch
    U_table = jnp.zeros((2, 30, 1), f64).at[1].set(0.5)
    stats = run_batch(pendulum.PROBLEM, xp, U_table, Pp, np.arange(4), np.array([0.0, 0.1, 0.2, 0.3]),
                      np.array([0, 1, 0, 1]), options=opts_c)
    put("sweep_batch", [getattr(stats, f) for f in ("reached", "steps", "final_error", "first_iterations")])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--package", default="jilqr")
    ap.add_argument("--out")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    a = ap.parse_args(argv)
    if a.compare:
        before, after = (np.load(p) for p in a.compare)
        keys = sorted(set(before) | set(after))
        bad = [k for k in keys if k not in before or k not in after
               or before[k].shape != after[k].shape or before[k].tobytes() != after[k].tobytes()]
        print(f"{len(keys)} arrays compared, {len(bad)} differ")
        for k in bad[:40]:
            print("  differs:", k)
        return 1 if bad else 0
    import jax

    jax.config.update("jax_enable_x64", True)
    jl = importlib.import_module(a.package)
    out = scenarios(jl)
    np.savez(a.out, **out)
    print(f"{len(out)} arrays written to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
