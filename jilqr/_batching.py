"""Decisions once per batch: a conditional update that, under `jax.vmap`, runs only for
the members that need it.

Under `vmap`, `lax.cond` with a batched predicate becomes `select`: both branches run
for every member. `masked_update(active, fn, state, *args)` is ``fn(state, *args)`` where
`active`, `state` where not. For one member it is a `lax.cond`. Under `vmap` its own rule
(`jax.custom_batching.custom_vmap`) decides on the batch as a whole, with a real
`lax.switch` on unbatched scalars:

- no member active: nothing runs;
- few members active (at most `chunk` of them, see `chunk_size`): they are gathered into a
  sub-batch of `chunk` members, `fn` runs on it (vmapped), and the results are scattered
  back, repeated while active members remain;
- otherwise: `fn` runs on the whole batch and `select` keeps the active results.

Each member's result is the one `fn` gives it alone: vmap computes every member
independently, whatever the batch size (checked bit for bit by tests/test_batching.py).

`fn` must not close over batched values (`custom_vmap` rejects them): pass them in
`args`. Reverse-mode autodiff does not go through `custom_vmap`; `iterate` keeps
`lax.cond` on its unrolled path (`UnrolledAdjoint`), and the implicit adjoints never
differentiate the primal solve.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


def chunk_size(batch: int) -> int:
    """Sub-batch size for a batch of `batch` members: an eighth of it, at least one. Not
    tuned: at batch 64 a vmapped warm acrobot step cost 264 ms against 36 ms at batch 8
    (benchmarks/studies/bench_batched_pieces.py), so a sub-batch of 8 costs a seventh of the whole
    batch; the whole batch runs once more than `chunk` members are active."""
    return max(1, batch // 8)


def masked_update(active, fn, state, *args, compact: bool = True, unbatched_active: bool = False):
    """``fn(state, *args)`` if `active` else `state`; under `vmap`, only the active members
    pay (see the module docstring). `fn` returns a pytree like `state`. `compact=False`
    drops the sub-batch branch (fewer compiled copies of `fn`, for an `fn` that nearly every
    member needs whenever any does). `unbatched_active=True`: the caller guarantees that an
    unbatched `active` is True (a `while_loop` body under its own condition), and one member
    runs ``fn`` without a `lax.cond`: the program of a single run stays what it was."""

    @custom_vmap
    def update(active, state, args):
        if unbatched_active:
            return fn(state, *args)
        return jax.lax.cond(active, lambda s: fn(s, *args), lambda s: s, state)

    @update.def_vmap
    def rule(axis_size, in_batched, active, state, args):
        active_b, state_b, args_b = in_batched
        # Batch every state leaf (the output is batched anyway); args keep their axes.
        state = _batch_all(axis_size, state, state_b)
        in_axes = jax.tree.map(lambda b: 0 if b else None, args_b)
        run_all = jax.vmap(lambda s, a: fn(s, *a), in_axes=(0, in_axes))
        if not active_b:  # one decision for the whole batch already
            out = jax.lax.cond(active, lambda s: run_all(s, args), lambda s: s, state)
            return out, jax.tree.map(lambda _: True, out)
        out = _batched_update(axis_size, active, state, args, args_b, run_all, fn, compact)
        return out, jax.tree.map(lambda _: True, out)

    return update(active, state, args)


def update_if(active, fn, state, *args, batched: bool = True, compact: bool = True,
              unbatched_active: bool = False):
    """`masked_update` when `batched` (decisions once per batch under vmap), else a plain
    `lax.cond` (for paths that reverse-mode autodiff goes through)."""
    if batched:
        return masked_update(active, fn, state, *args, compact=compact, unbatched_active=unbatched_active)
    if unbatched_active:
        return fn(state, *args)
    return jax.lax.cond(active, lambda s: fn(s, *args), lambda s: s, state)


def batched_carry(carry, *refs):
    """`carry` unchanged; under `vmap`, with every leaf batched when any leaf of `carry` or
    `refs` is (what a `lax.while_loop` reads besides its carry: pass it in `refs`).

    For the initial carry of a `while_loop` that may run under `vmap`. JAX batches a loop
    by a fixpoint on which carry leaves are batched: one batching of the body per pass,
    and one more for the final program unless the last pass can be reused (it can when the
    whole carry is batched). A loop body with a batched condition ends up with the whole
    carry batched anyway; entering so, the fixpoint ends after its first pass and the final
    program reuses it, so the body (the rules of `masked_update` inside it included) is
    batched once instead of twice or three times, and nested loops multiply the saving.
    The program is the same: only tracing gets cheaper. Outside `vmap` it is the identity.
    Forward mode only, like `masked_update`."""

    @custom_vmap
    def same(carry, refs):
        return carry

    @same.def_vmap
    def rule(axis_size, in_batched, carry, refs):
        out = _batch_all(axis_size, carry, in_batched[0])
        return out, jax.tree.map(lambda _: True, out)

    return same(carry, refs)


def _batch_all(axis_size, tree, batched):
    """Every leaf of `tree` with a leading batch axis: the unbatched ones (`batched` False)
    broadcast to `axis_size`."""
    return jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)), tree, batched)


def _select(mask, new, old):
    return jax.tree.map(lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b), new, old)


def _batched_update(B, active, state, args, args_b, run_all, fn, compact):
    c = chunk_size(B)
    count = jnp.sum(active.astype(jnp.int32))

    def none(state):
        return state

    def full(state):
        return _select(active, run_all(state, args), state)

    if not compact or c >= B:
        return jax.lax.cond(count == 0, none, full, state)

    # Active members first (stable), padded with an out-of-range index B: gathers clip it,
    # scatters drop it.
    order = jnp.argsort(~active, stable=True).astype(jnp.int32)
    n_pad = math.ceil(B / c) * c
    order = jnp.concatenate([order, jnp.full((n_pad - B,), B, jnp.int32)])
    in_axes = jax.tree.map(lambda b: 0 if b else None, args_b)
    run_chunk = jax.vmap(lambda s, a: fn(s, *a), in_axes=(0, in_axes))

    def gathered(state):
        def body(j, state):
            ids = jax.lax.dynamic_slice(order, (j * c,), (c,))
            valid = (j * c + jnp.arange(c)) < count
            ids = jnp.where(valid, ids, B)
            take = functools.partial(jnp.take, indices=ids, axis=0, mode="clip")
            sub = jax.tree.map(take, state)
            sub_args = jax.tree.map(lambda a, b: take(a) if b else a, args, args_b)
            new = run_chunk(sub, sub_args)
            return jax.tree.map(lambda s, n: s.at[ids].set(n, mode="drop"), state, new)

        return jax.lax.fori_loop(0, (count + c - 1) // c, body, state)

    branch = jnp.where(count == 0, 0, jnp.where(count <= c, 1, 2))
    return jax.lax.switch(branch, [none, gathered, full], state)
