"""Is the estimate too slow, or is the swing already lost? (docs/robustness.md, "The identification phase")

An oracle stands in for a perfect estimator: the MPC plans with the nominal model (Table 1)
for the first K steps and with the plant's exact parameters from step K on; at the switch
the plan is rolled out again under the exact model (from its own inputs, "warm", or from
zero inputs, "cold": a fresh solve from the current state). K = 0 is an MPC with the exact
model. The plant has one parameter scaled (default I1 x0.8), Euler, N = 1000, budget
N + 500 steps, goal error < 0.01. Public API only.

    python benchmarks/studies/model_switch_oracle.py [--plant I1=0.8] [--switch 0,50,150] [--noise 0] [--seeds 1]
        [--out benchmarks/studies/results/oracle/model_switch_oracle.json]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # benchmarks/: _harness
from _harness import write_result  # noqa: E402

import jilqr  # noqa: E402
import jilqr.systems  # noqa: E402

CHUNK = 50


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--plant", default="I1=0.8")
    ap.add_argument("--switch", default="0,50,150")
    ap.add_argument("--modes", default="warm,cold")
    ap.add_argument("--noise", type=float, default=0.0)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).resolve().parent / "results" / "oracle"
                                      / "model_switch_oracle.json"))
    args = ap.parse_args(argv)
    S = jilqr.systems.get("acrobot")
    N = S.mpc.horizon
    opts = jilqr.mpc.MPCOptions(goal_error=S.goal_error, goal_tol=S.goal_tol, max_steps=N + 500)
    problem, x0, params = S.problem(), S.initial_state(), S.default_params()
    U0 = S.initial_inputs(N, params)
    name, fac = args.plant.split("=")
    exact = params._replace(model=params.model._replace(**{name: getattr(params.model, name) * float(fac)}))

    @jax.jit
    def chunk(state, t0, model, key):
        def body(s, i):
            s2, info, _ = jilqr.mpc.step(problem, s, model, jax.random.fold_in(key, t0 + i), args.noise, opts,
                                         plant=jilqr.mpc.Plant(params=exact), t=t0 + i)
            return s2, S.goal_error(info.x, params)
        return jax.lax.scan(body, state, jnp.arange(CHUNK))

    rows = []
    for k in map(int, args.switch.split(",")):
        for mode in (["warm"] if k == 0 else args.modes.split(",")):
            for seed in range(args.seeds):
                state = jilqr.mpc.init_state(problem, x0, U0, exact if k == 0 else params)
                reached, trace = None, []
                for c in range((N + 500) // CHUNK):
                    t0 = c * CHUNK
                    if t0 == k and k > 0:
                        U = jnp.zeros_like(state.U) if mode == "cold" else state.U
                        X, _ = jilqr.rollout(problem, state.x, U, exact)
                        state = state._replace(X=X, U=U, K=jnp.zeros_like(state.K) if mode == "cold" else state.K)
                    state, err = chunk(state, t0, params if t0 < k else exact, jax.random.PRNGKey(seed))
                    err = np.asarray(err)
                    trace.append(round(float(err[0]), 3))
                    if (err < opts.goal_tol).any():
                        reached = t0 + int(np.argmax(err < opts.goal_tol)) + 1
                        break
                row = {"plant": args.plant, "switch_step": k, "mode": mode, "noise_std": args.noise, "seed": seed,
                       "reached_at": reached, "final_error": float(err[-1]), "error_every_50_steps": trace}
                rows.append(row)
                print(f"{args.plant}: exact model from step {k} ({mode}), seed {seed}: "
                      f"{'reached in ' + str(reached) if reached else 'not within %d steps' % (N + 500)}, "
                      f"final error {row['final_error']:.4f}", flush=True)
    print("wrote", write_result(args.out, rows))


if __name__ == "__main__":
    main()
