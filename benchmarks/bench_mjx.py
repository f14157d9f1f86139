"""MuJoCo models through MJX against hand-written systems: compile time and ms per iteration.

- The cart-pole: `jilqr.systems.cartpole` (hand-written, RK4 with dt 0.05) against its
  MJCF twin `jilqr.mujoco.CARTPOLE_XML` loaded with ``substeps=2`` (two MuJoCo Euler steps of
  0.025 s per 0.05 s stage), both with the hand-written model's costs on the stored state,
  from the hand-written system's initial state and inputs, `Options(max_iterations=300)`.
- For the MJX model: ``derivatives="autodiff"`` (`jax.jacfwd` through mjx.step) against
  ``derivatives="fd"`` (central differences in the tangent space, the perturbed steps
  vmapped), each with the parallel and the staged line search.
- The paper's acrobot: `jilqr.systems.acrobot` (explicit Euler, dt 0.005, N = 1000) against
  `jilqr.mujoco.ACROBOT_XML` (MuJoCo's semi-implicit Euler, dt 0.005), the paper's costs and
  `Options.paper()`, autodiff and fd.
- The 3D quadrotor (quaternion state, 13 stored / 12 tangent numbers) against the
  hand-written planar quadrotor, same horizon, cold solves from their systems' initial
  inputs.

Compile time: ``jax.jit(solve).lower(...).compile()``. Solve times: `_harness.round_robin`
(warm-up, interleaved rounds, `block_until_ready`); ms per iteration is the median solve
time over the iterations it took. Where two candidates take different iteration counts the
per-iteration times are still like for like (one derivative pass, one backward pass and one
line search per iteration).

Usage: ``python benchmarks/bench_mjx.py [--rounds R] [--systems cartpole,acrobot,quadrotor,step_floor,solver_floor]
[--out benchmarks/results/mjx.json]``. With ``--systems`` a subset is measured and merged
into an existing ``--out`` file (each section records its own load average).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

import _harness  # noqa: E402

import jilqr  # noqa: E402
import jilqr.systems  # noqa: E402


def _compiled(problem, x0, U0, params, options):
    return _harness.compiled(lambda x0, U0, p: jilqr.solve(problem, x0, U0, p, options), x0, U0, params)


def rows_for(cands, rounds):
    """cands: {name: (problem, x0, U0, params, options, system name)}"""
    compiled, compile_s = {}, {}
    for k, (prob, x0, U0, p, opts, _) in cands.items():
        compiled[k], compile_s[k] = _compiled(prob, x0, U0, p, opts)
        print(f"  compiled {k}: {compile_s[k]:.1f} s", flush=True)
    args = {k: v[1:4] for k, v in cands.items()}
    rr = _harness.round_robin({k: (lambda k=k: compiled[k](*args[k])) for k in cands}, rounds=rounds, warmup=1)
    rows = []
    for k in cands:
        sol = rr.outputs[k]
        it = int(sol.iterations)
        rows.append({"candidate": k, "system": cands[k][5], "status": sol.status_name, "iterations": it,
                     "final_cost": float(sol.cost), "compile_s": compile_s[k], "solve_ms": 1e3 * rr.median[k],
                     "ms_per_iteration": 1e3 * rr.median[k] / max(it, 1)})
    base = rows[0]["ms_per_iteration"]
    for r in rows:
        r["per_iteration_ratio"] = r["ms_per_iteration"] / base
    return rows


def cartpole_rows(rounds):
    from jilqr import mujoco as mjx
    from jilqr.systems import cartpole as C

    s = jilqr.systems.get("cartpole")
    P = C.default_params(jnp.float64)
    x0, U0 = s.initial_state(), s.initial_inputs(s.horizon, P)
    m = mjx.load(mjx.CARTPOLE_XML, substeps=2, backend="mjx")
    costs = (lambda x, u, p: C.running_cost(x, u, P), lambda x, p: C.final_cost(x, P))
    ad, fd = m.problem(*costs), m.problem(*costs, derivatives="fd")
    base = jilqr.Options(max_iterations=300)
    staged = base.replace(line_search="staged")
    cands = {
        "hand-written, parallel line search": (s.problem(), x0, U0, P, base, "cartpole"),
        "hand-written, staged line search": (s.problem(), x0, U0, P, staged, "cartpole"),
        "MJX autodiff, parallel line search": (ad, x0, U0, None, base, "cartpole"),
        "MJX autodiff, staged line search": (ad, x0, U0, None, staged, "cartpole"),
        "MJX fd, parallel line search": (fd, x0, U0, None, base, "cartpole"),
        "MJX fd, staged line search": (fd, x0, U0, None, staged, "cartpole"),
    }
    return rows_for(cands, rounds)


def acrobot_rows(rounds):
    from jilqr import mujoco as mjx
    from jilqr.systems import acrobot as A

    s = jilqr.systems.get("acrobot")
    P = A.default_params(jnp.float64)
    x0, U0 = s.initial_state(), s.initial_inputs(s.horizon, P)
    m = mjx.load(mjx.ACROBOT_XML, backend="mjx")
    costs = (lambda x, u, p: A.running_cost(x, u, P), lambda x, p: A.final_cost(x, P))
    opts = jilqr.Options.paper()
    cands = {
        "hand-written (explicit Euler)": (s.problem(), x0, U0, P, opts, "acrobot"),
        "MJX autodiff (semi-implicit Euler)": (m.problem(*costs), x0, U0, None, opts, "acrobot"),
        "MJX fd (semi-implicit Euler)": (m.problem(*costs, derivatives="fd"), x0, U0, None, opts, "acrobot"),
    }
    return rows_for(cands, rounds)


def step_floor_rows(rounds):
    """The floor under the solver's ratio: the cart-pole stage (the dynamics) and its
    Jacobian, MJX (two Euler substeps) against the hand-written RK4 step, each vmapped over
    1024 states and inputs in one jitted call (so no dispatch is counted): compile seconds
    and microseconds per stage."""
    from jilqr import mujoco as mjx
    from jilqr.systems import cartpole as C

    P = C.default_params(jnp.float64)
    m = mjx.load(mjx.CARTPOLE_XML, substeps=2, backend="mjx")
    B = 1024
    keys = jax.random.split(jax.random.PRNGKey(0))
    x, u = jax.random.normal(keys[0], (B, 4), jnp.float64), jax.random.normal(keys[1], (B, 1), jnp.float64)
    hw = lambda x, u: C.dynamics(x, u, P)  # noqa: E731
    jac = lambda f: jax.jacfwd(f, argnums=(0, 1))  # noqa: E731
    fns = {"hand-written step": hw, "MJX step": m.step,
           "hand-written Jacobian": jac(hw), "MJX Jacobian (jacfwd)": jac(m.step)}
    compiled, compile_s = {}, {}
    for k, f in fns.items():
        compiled[k], compile_s[k] = _harness.compiled(jax.vmap(f), x, u)
        print(f"  compiled {k}: {compile_s[k]:.1f} s", flush=True)
    rr = _harness.round_robin({k: (lambda k=k: compiled[k](x, u)) for k in fns}, rounds=max(rounds, 5), warmup=1)
    return [{"candidate": k, "compile_s": compile_s[k], "us_per_call": 1e6 * rr.median[k] / B} for k in fns]


def solver_floor_rows(rounds, R=50):
    """The floor at the solver's own shapes (the cart-pole, N = 60): the parts of one iteration
    (the derivative pass, one rollout, one backward pass) each repeated R times in one jitted
    ``fori_loop`` (so no dispatch is counted; each repetition depends on the loop's carry, so
    XLA cannot hoist it), against the hand-written model's whole iteration (its staged-search
    solve time over its iterations). An MJX iteration does at least a derivative pass and a
    rollout, so their sum bounds its ratio from below, whatever the solver does around them."""
    from jilqr import mujoco as mjx
    from jilqr.parts import backward_pass, derivatives
    from jilqr.systems import cartpole as C

    rollout = jilqr.rollout

    s = jilqr.systems.get("cartpole")
    P = C.default_params(jnp.float64)
    x0, U0 = s.initial_state(), s.initial_inputs(s.horizon, P)
    m = mjx.load(mjx.CARTPOLE_XML, substeps=2, backend="mjx")
    costs = (lambda x, u, p: C.running_cost(x, u, P), lambda x, p: C.final_cost(x, P))
    staged = jilqr.Options(max_iterations=300, line_search="staged")

    def looped(part, *args):
        def run(*args):
            def body(_, c):
                out = part(c, *args)
                return c + 0.0 * sum(jnp.sum(v) for v in jax.tree_util.tree_leaves(out))
            return jax.lax.fori_loop(0, R, body, jnp.zeros((), jnp.float64))
        return jax.jit(run), args

    fns = {}
    for name, prob, p in (("hand-written", s.problem(), P), ("MJX autodiff", m.problem(*costs), None)):
        X = jax.jit(lambda U, prob=prob, p=p: rollout(prob, x0, U, p)[0])(U0)
        d = jax.jit(lambda X, U, prob=prob, p=p: derivatives(prob, X, U, p))(X, U0)
        fns[(name, "iteration")] = (jax.jit(lambda U, prob=prob, p=p: jilqr.solve(prob, x0, U, p, staged)), (U0,))
        fns[(name, "rollout")] = looped(lambda c, U, prob=prob, p=p: rollout(prob, x0, U + c * 1e-300, p), U0)
        fns[(name, "derivative pass")] = looped(
            lambda c, X, U, prob=prob, p=p: derivatives(prob, X + c * 1e-300, U, p), X, U0)
        fns[(name, "backward pass")] = looped(lambda c, d: backward_pass(d, 1e-6 + c * 1e-300), d)
    compiled = {k: f.lower(*a).compile() for k, (f, a) in fns.items()}
    rr = _harness.round_robin({k: (lambda k=k: compiled[k](*fns[k][1])) for k in fns}, rounds=max(rounds, 5),
                              warmup=1)
    ms = {}
    for k in fns:
        per = int(rr.outputs[k].iterations) if k[1] == "iteration" else R
        ms[k] = 1e3 * rr.median[k] / per
    base = ms[("hand-written", "iteration")]
    rows = [{"part": part, "hand_written_ms": ms[("hand-written", part)], "mjx_ms": ms[("MJX autodiff", part)],
             "mjx_over_hand_written_iteration": ms[("MJX autodiff", part)] / base}
            for part in ("derivative pass", "rollout", "backward pass", "iteration")]
    return rows


def quadrotor_rows(rounds):
    q3, q2 = jilqr.systems.get("quadrotor"), jilqr.systems.get("planar_quadrotor")
    N = q3.horizon
    opts = jilqr.Options(max_iterations=300)
    p3, p2 = q3.default_params(), q2.default_params()
    cands = {
        "planar quadrotor (hand-written, flat)": (q2.problem(), q2.initial_state(), q2.initial_inputs(N, p2), p2,
                                                  opts, "planar_quadrotor"),
        "3D quadrotor (quaternion, tangent space)": (q3.problem(), q3.initial_state(), q3.initial_inputs(N, p3), p3,
                                                     opts, "quadrotor"),
    }
    return rows_for(cands, rounds), N


def _load_text(result) -> str:
    by = result.get("load_average_by_system")
    if by:
        return "1-minute load average after each table: " + ", ".join(f"{k} {v[0]:.1f}" for k, v in by.items())
    return "load average " + ", ".join(f"{v:.1f}" for v in result.get("load_average", []))


def report_section(result) -> str:
    """The section of RESULTS.md (`run_all.py` includes it from results/mjx.json)."""
    lines = ["## MuJoCo models (MJX) against hand-written systems", "",
             f"`{result['command']}` (writes `benchmarks/results/mjx.json`), float64, the 2-core CPU "
             f"({_load_text(result)}). Per-iteration "
             "ratios are to the first row of each table, measured round-robin in one process.", ""]
    tables = [("Cart-pole, N = 60", result["cartpole"])]
    if "acrobot" in result:
        tables.append(("The paper's acrobot, N = 1000, `Options.paper()`", result["acrobot"]))
    tables.append((f"Quadrotors, N = {result['quadrotor_N']}", result["quadrotor"]))
    for title, rows in tables:
        lines += [f"### {title}", "", "| candidate | status | iterations | final cost | compile s | ms/iteration "
                  "| per-iteration ratio |", "|---|---|---:|---:|---:|---:|---:|"]
        lines += [f"| {r['candidate']} | {r['status']} | {r['iterations']} | {r['final_cost']:.6g} | "
                  f"{r['compile_s']:.1f} | {r['ms_per_iteration']:.2f} | {r['per_iteration_ratio']:.2f} |"
                  for r in rows]
        lines.append("")
    if "step_floor" in result:
        lines += ["### The floor: the cart-pole stage and its Jacobian, vmapped over 1024 states", "",
                  "| program | compile s | µs per stage |", "|---|---:|---:|"]
        lines += [f"| {r['candidate']} | {r['compile_s']:.1f} | {r['us_per_call']:.1f} |" for r in result["step_floor"]]
        lines.append("")
    if "solver_floor" in result:
        rows = result["solver_floor"]
        low = sum(r["mjx_over_hand_written_iteration"] for r in rows if r["part"] in ("derivative pass", "rollout"))
        lines += ["### The floor at the solver's shapes: the parts of one cart-pole iteration (N = 60)", "",
                  "Each part repeated 50 times in one jitted `fori_loop`; \"iteration\" is a whole staged-search "
                  "solve over its iterations. The last column divides by the hand-written model's whole iteration.", "",
                  "| part | hand-written ms | MJX ms | MJX / hand-written iteration |", "|---|---:|---:|---:|"]
        lines += [f"| {r['part']} | {r['hand_written_ms']:.4f} | {r['mjx_ms']:.4f} | "
                  f"{r['mjx_over_hand_written_iteration']:.2f} |" for r in rows]
        lines += ["", f"An MJX iteration does at least one derivative pass and one rollout: {low:.1f}x the whole "
                  "hand-written iteration before the backward pass, the line search's bookkeeping or the "
                  "convergence test.", ""]
    lines += ["Reading: the MJX cart-pole integrates with MuJoCo's Euler (two steps of 0.025 s), the hand-written one "
              "with RK4 (0.05 s), and the MJX acrobot with MuJoCo's semi-implicit Euler against the paper's explicit "
              "one, so their optima differ slightly; per iteration both do one derivative pass, one "
              "backward pass and one line search. The planar quadrotor converges in a few iterations, so its "
              "per-iteration time carries more of the fixed per-solve work; the ratio is an upper bound.", ""]
    return "\n".join(lines)


def plant_section(result) -> str:
    """The MuJoCo-C-as-plant paragraph of RESULTS.md, from results/mujoco_c_plant.json."""
    return "\n".join([
        "### MuJoCo C as the plant", "",
        f"`{result['command']}`: a jitted `jilqr.mpc.step` plans on the MJX cart-pole (N = 60) and the plant is "
        f"`mujoco.mj_step` (its pole {result['mass_scale']:g} times as heavy as the model's) through an ordered "
        f"`io_callback`, from a Python loop. Reached the upright: {result['reached']} in {result['steps']} steps. "
        f"Compile {result['compile_s']:.0f} s; a step (solve and plant) takes {result['median_step_ms']:.1f} ms "
        f"median, {result['p95_step_ms']:.1f} ms at the 95th percentile, for a stage of "
        f"{1e3 * result['stage_dt_s']:.0f} ms: real-time factor {result['realtime_factor']:.2f}.", ""])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--systems", default="cartpole,acrobot,quadrotor,step_floor,solver_floor")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    systems = a.systems.split(",")
    out = {}
    if a.out and pathlib.Path(a.out).exists():
        out = json.loads(pathlib.Path(a.out).read_text())
    load = {}
    for name in systems:
        if name == "quadrotor":
            out["quadrotor"], out["quadrotor_N"] = quadrotor_rows(a.rounds)
        elif name in ("cartpole", "acrobot", "step_floor", "solver_floor"):
            out[name] = {"cartpole": cartpole_rows, "acrobot": acrobot_rows, "step_floor": step_floor_rows,
                         "solver_floor": solver_floor_rows}[name](a.rounds)
        else:
            raise SystemExit(f"unknown system {name!r}: cartpole, acrobot, quadrotor, step_floor or solver_floor")
        load[name] = [float(v) for v in pathlib.Path("/proc/loadavg").read_text().split()[:3]]
    out.update({"machine": _harness.machine_info(), "stamp": _harness.stamp(),
                "command": "python benchmarks/bench_mjx.py"})
    out.setdefault("load_average_by_system", {}).update(load)
    if "load_average" not in out:
        out["load_average"] = load[systems[-1]]
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(report_section(out))


if __name__ == "__main__":
    main()
