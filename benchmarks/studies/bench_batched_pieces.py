"""Which pieces of a warm MPC step gain from batching: each piece jitted alone, unbatched
and vmapped over B copies of one warm state (the acrobot paper scenario, 300 noiseless steps
into the swing-up), median of 7 after a warm-up, `block_until_ready`, the unbatched and the
batched call timed round-robin (`_harness.round_robin`).

    .venv/bin/python benchmarks/studies/bench_batched_pieces.py B     (e.g. 8 or 64)
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # benchmarks/: _harness
from _harness import round_robin  # noqa: E402

import jilqr  # noqa: E402
from jilqr.parts import backward_pass, forward_pass  # noqa: E402
from jilqr.systems import acrobot  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("B", type=int, help="batch size")
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args(argv)
    B = a.B
    problem = acrobot.problem()
    p = acrobot.default_params()
    x0 = acrobot.x0()
    U0 = jnp.zeros((1000, 1))
    opts = jilqr.mpc.MPCOptions(goal_error=acrobot.goal_error)
    st = jilqr.mpc.run_fixed(problem, x0, U0, p, steps=300, options=opts).state
    key = jax.random.PRNGKey(0)
    t = 300
    D = jilqr.parts.derivatives(problem, st.X, st.U, p, t)
    fns = {
        "step": (lambda s: jilqr.mpc.step(problem, s, p, key, 0.0, opts, t=t)[0], st),
        "derivs": (lambda s: jilqr.parts.derivatives(problem, s.X, s.U, p, t), st),
        "backward": (lambda D: backward_pass(D, 0.0), D),
        "rollout": (lambda s: forward_pass(problem, s.X, s.U, s.K, jnp.zeros_like(s.U), 0.0, p, t0=t), st),
    }
    res = {}
    for name, (f, arg) in fns.items():
        one = jax.jit(f)
        many = jax.jit(jax.vmap(f))
        argB = jax.tree.map(lambda a: jnp.broadcast_to(a, (B,) + a.shape) + 0.0, arg)
        ms = round_robin({"one": lambda: one(arg), "batch": lambda: many(argB)}, rounds=a.rounds).ms()
        res[name] = ms
        x, y = ms["one"], ms["batch"]
        print(f"{name:10s} one {x:7.3f} ms   batch {B}: {y:8.2f} ms = {y / B:6.3f} ms/member  "
              f"speedup {x * B / y:5.2f}x", flush=True)
    return res


if __name__ == "__main__":
    main()
