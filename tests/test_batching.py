"""Decisions once per batch (`jilqr._batching`): a masked update under vmap equals the
per-member `lax.cond`, bit for bit, in each of its branches (no member active, a few
gathered into a sub-batch, most of the batch); and vmapped solves and closed loops, which
use it for the iteration loop, the lazy derivatives and the staged line search, equal
their single runs bit for bit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import PENDULUM, pendulum_params

import jilqr
from jilqr import _batching


def fn(state, a, b):
    x, y = state
    # a loop whose trip count depends on the member, as the line search and box QP have
    z = jax.lax.while_loop(lambda z: z[1] < 3 + (jnp.abs(x) * 7).astype(jnp.int32) % 5,
                           lambda z: (jnp.sin(z[0]) * a + b, z[1] + 1), (x, 0))[0]
    return z, y @ jnp.array([[1.0, 2.0], [0.5, -1.0]]) + a


@jax.jit  # one program (eagerly, each call's `lax.cond` compiled its own, with new branches)
def per_member(active, state, a, b):
    return jax.lax.cond(active, lambda s: fn(s, a, b), lambda s: s, state)


B = 16  # chunk_size 2
STATE = (jnp.linspace(-1.0, 1.0, B), jnp.arange(2 * B, dtype=float).reshape(B, 2))
A = jnp.linspace(0.5, 1.5, B)


@pytest.fixture(scope="module")
def batched():
    return jax.jit(jax.vmap(lambda act, s, a, b: _batching.masked_update(act, fn, s, a, b), in_axes=(0, 0, 0, None)))


@pytest.mark.parametrize("which", [[], [5], [3, 11], [0, 1, 2, 3, 4, 9, 15], list(range(B))],
                         ids=["none", "one", "gathered", "most", "all"])
def test_masked_update_equals_cond(batched, which):
    assert _batching.chunk_size(B) == 2
    active = jnp.zeros(B, bool).at[jnp.asarray(which, jnp.int32)].set(True)
    out = [np.asarray(o) for o in batched(active, STATE, A, 0.25)]
    # numpy: indexing compiles nothing
    act, state, a = np.asarray(active), [np.asarray(s) for s in STATE], np.asarray(A)
    for i in range(B):
        ref = per_member(act[i], (state[0][i], state[1][i]), a[i], 0.25)
        for got, want in zip(out, ref):
            np.testing.assert_array_equal(got[i], np.asarray(want))
        if i not in which:  # untouched
            assert out[0][i] == state[0][i]


def test_batched_carry_batches_a_loop_body_once():
    """`batched_carry`: the identity outside vmap; under vmap, a while loop whose carry
    enters partly unbatched has its body batched once, not once per pass of JAX's fixpoint
    on the carry's batching, with the same results bit for bit. Counted as the library's
    loops see it: by the traces of a `masked_update` in the body, whose batching rule
    traces its function again on every pass."""
    traces = []

    def step(c, a):
        traces.append(None)
        i, s, h = c
        return i + 1, s + a * jnp.sin(s + i), h.at[i].set(s)

    def loop(x, a, use):
        init = (jnp.asarray(0), x, jnp.zeros(8))  # i and the history h enter unbatched
        if use:
            init = _batching.batched_carry(init, a)
        return jax.lax.while_loop(lambda c: (c[1] < 2.0) & (c[0] < 8),
                                  lambda c: _batching.masked_update((c[1] < 2.0) & (c[0] < 8), step, c, a,
                                                                    compact=False), init)

    init = (jnp.asarray(0), jnp.asarray(0.3), jnp.zeros(8))
    assert _batching.batched_carry(init, jnp.asarray(1.0)) == init
    x, a = jnp.linspace(0.1, 0.9, 5), jnp.linspace(0.2, 0.6, 5)
    counts, outs = [], []
    for use in (False, True):
        traces.clear()
        outs.append(jax.jit(jax.vmap(lambda x, a: loop(x, a, use)))(x, a))
        counts.append(len(traces))
    for got, want in zip(outs[1], outs[0]):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    # one trace of the unbatched body, then one per batching of the loop body
    assert counts[1] == 2 and counts[0] > counts[1], counts


def test_unbatched_predicate_and_plain_cond():
    """An unbatched predicate under vmap is one real cond; `batched=False` is lax.cond."""
    # jitted: eagerly, each call's while loop (and each operation around it) compiled on its own
    f = jax.jit(jax.vmap(lambda s, a: _batching.masked_update(jnp.array(True), fn, s, a, 0.25)))
    out = np.asarray(f(STATE, A)[0])
    state, a = [np.asarray(s) for s in STATE], np.asarray(A)
    member = jax.jit(fn)
    for i in range(B):
        ref = member((state[0][i], state[1][i]), a[i], 0.25)
        np.testing.assert_array_equal(out[i], np.asarray(ref[0]))
    g = jax.jit(jax.vmap(lambda act, s, a: _batching.update_if(act, fn, s, a, 0.25, batched=False)))
    active = jnp.arange(B) % 3 == 0
    out = g(active, STATE, A)
    np.testing.assert_array_equal(np.asarray(out[0][1]), np.asarray(STATE[0][1]))
    # reverse mode goes through the plain-cond variant, not through custom_vmap
    smooth = lambda s, a: (jnp.sin(s[0]) * a, s[1])  # noqa: E731
    s0 = (STATE[0][3], STATE[1][3])
    grad = jax.grad(lambda a: _batching.update_if(jnp.array(True), smooth, s0, a, batched=False)[0])(1.0)
    np.testing.assert_allclose(grad, np.sin(STATE[0][3]))
    with pytest.raises(Exception):
        jax.grad(lambda a: _batching.masked_update(jnp.array(True), smooth, s0, a)[0])(1.0)


N = 30


@pytest.fixture(scope="module", params=["staged", "sequential"])
def pendulum_solves(request):
    params = pendulum_params()
    x0s = jnp.stack([jnp.array([0.1 * i, 0.0]) for i in range(6)])
    U0 = jnp.zeros((N, 1))
    bounds = (-jnp.ones((N, 1)) * 2.0, jnp.ones((N, 1)) * 2.0)
    opts = jilqr.Options(line_search=request.param)

    def one(x0, b):
        return jilqr.solve(PENDULUM, x0, U0, params, opts, bounds=b)

    batched = jax.jit(jax.vmap(one, in_axes=(0, None)))
    single = jax.jit(one)
    return x0s, bounds, batched, single


def test_vmapped_solves_equal_single(pendulum_solves):
    """With input limits (the box-QP gains); closed loops: tests/test_sweep.py."""
    x0s, b, batched, single = pendulum_solves
    out = batched(x0s, b)
    iters = set()
    for i in range(x0s.shape[0]):
        one = single(x0s[i], b)
        np.testing.assert_array_equal(np.asarray(out.U[i]), np.asarray(one.U))
        np.testing.assert_array_equal(np.asarray(out.cost[i]), np.asarray(one.cost))
        assert int(out.iterations[i]) == int(one.iterations) and int(out.status[i]) == int(one.status)
        iters.add(int(one.iterations))
    assert len(iters) > 1  # the members finish at different iterations: the loop's mask matters


def test_plain_select_semantics_give_the_same_batch(pendulum_solves):
    """`batch_decisions=False` (plain vmap: every branch for every member) and the default
    agree member by member, bit for bit."""
    x0s, b, batched, _ = pendulum_solves
    params = pendulum_params()
    U0 = jnp.zeros((N, 1))
    opts = jilqr.Options(line_search="staged", batch_decisions=False)
    plain = jax.jit(jax.vmap(lambda x0: jilqr.solve(PENDULUM, x0, U0, params, opts, bounds=b)))(x0s)
    ours = batched(x0s, b)
    np.testing.assert_array_equal(np.asarray(plain.U), np.asarray(ours.U))
    np.testing.assert_array_equal(np.asarray(plain.iterations), np.asarray(ours.iterations))
