"""Which pieces of a warm MPC step gain from batching: each piece jitted alone, unbatched
and vmapped over B copies of one warm state (the acrobot paper scenario, 300 noiseless steps
into the swing-up), median of 7 after a warm-up, `block_until_ready`.

    .venv/bin/python benchmarks/bench_batched_pieces.py B     (e.g. 8 or 64)
"""
import time, statistics, jax, jax.numpy as jnp, sys
jax.config.update("jax_enable_x64", True)
import jilqr
from jilqr.parts import backward_pass, forward_pass
from jilqr.systems import acrobot
problem = acrobot.problem(); p = acrobot.default_params(); x0 = acrobot.x0()
U0 = jnp.zeros((1000, 1)); opts = jilqr.MPCOptions(goal_error=acrobot.goal_error)
st = jilqr.mpc.run_fixed(problem, x0, U0, p, steps=300, options=opts).state
B = int(sys.argv[1])
stB = jax.tree.map(lambda a: jnp.broadcast_to(a, (B,) + a.shape) + 0.0, st)
key = jax.random.PRNGKey(0)
t = 300
D = jilqr.derivatives(problem, st.X, st.U, p, t)
bp = backward_pass(D, 0.0)
fns = {
 "step": (lambda s: jilqr.mpc.step(problem, s, p, key, 0.0, opts, t=t)[0], st),
 "derivs": (lambda s: jilqr.derivatives(problem, s.X, s.U, p, t), st),
 "backward": (lambda D: backward_pass(D, 0.0), D),
 "rollout": (lambda s: forward_pass(problem, s.X, s.U, s.K, jnp.zeros_like(s.U), 0.0, p, t0=t), st),
}
res = {}
for name, (f, arg) in fns.items():
    one = jax.jit(f); many = jax.jit(jax.vmap(f))
    argB = jax.tree.map(lambda a: jnp.broadcast_to(a, (B,) + a.shape) + 0.0, arg)
    jax.block_until_ready(one(arg)); jax.block_until_ready(many(argB))
    T1, TB = [], []
    for r in range(7):
        t0 = time.perf_counter(); jax.block_until_ready(one(arg)); T1.append(time.perf_counter() - t0)
        t0 = time.perf_counter(); jax.block_until_ready(many(argB)); TB.append(time.perf_counter() - t0)
    a, b = statistics.median(T1) * 1e3, statistics.median(TB) * 1e3
    print(f"{name:10s} one {a:7.3f} ms   batch {B}: {b:8.2f} ms = {b / B:6.3f} ms/member  speedup {a * B / b:5.2f}x", flush=True)
