"""The forward pass of eq. 8 and the acceptance test of eq. 9, over a set of step sizes."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._batching import update_if
from ._options import Options
from ._problem import Problem, stage_times


class LineSearchResult(NamedTuple):
    """The chosen step: `found` False means no alpha was acceptable (X, U unchanged)."""

    X: jax.Array
    U: jax.Array
    cost: jax.Array
    alpha: jax.Array
    expected_reduction: jax.Array
    found: jax.Array


def forward_pass(problem: Problem, X, U, K, k, alpha, params, x_start=None, bounds=None, t0=0):
    """Eq. 8: u^_i = u_i + alpha k_i + K_i (x^_i - x_i), x^_{i+1} = f(x^_i, u^_i).

    With `bounds` (lower, upper), each (N, m), u^_i is clipped to them, feedback term
    included (control-limited DDP). The rollout starts at `x_start` (default X[0], eq. 5a),
    at stage t0.
    Returns X^ (N+1, n), U^ (N, m) and the total cost.
    """

    T = stage_times(t0, U.shape[0])

    def step(x, inputs):
        x_bar, u_bar, K_i, k_i, b_i, t = inputs
        u = u_bar + alpha * k_i + jnp.sum(K_i * (x - x_bar)[None, :], axis=1)
        if b_i is not None:
            u = jnp.clip(u, b_i[0], b_i[1])
        return problem.f(x, u, t, params), (x, u, problem.l(x, u, t, params))

    x_first = X[0] if x_start is None else x_start
    x_final, (X_new, U_new, running) = jax.lax.scan(step, x_first, (X[:-1], U, K, k, bounds, T))
    cost = jnp.sum(running) + problem.lf(x_final, T[-1] + 1, params)
    return jnp.concatenate([X_new, x_final[None]], axis=0), U_new, cost


def _acceptable(cost_old, costs, expected, options: Options):
    actual = cost_old - costs
    finite = jnp.isfinite(costs)
    z = jnp.where(expected > 0, actual / jnp.where(expected > 0, expected, 1.0), jnp.sign(actual))
    ok = finite & (z > options.z_min)  # eq. 9
    if options.accept_tol is not None:  # the paper's relaxed acceptance, section 3.2
        ok = ok | (finite & (jnp.abs(actual) < options.accept_tol))
    return ok


def _parallel(problem, X, U, K, k, alphas, cost_old, dV1, dV2, params, options, bounds, t0):
    X_all, U_all, costs = jax.vmap(forward_pass, in_axes=(None, None, None, None, None, 0, None, None, None, None))(
        problem, X, U, K, k, alphas, params, None, bounds, t0
    )
    expected = -(alphas * dV1 + alphas**2 * dV2)
    ok = _acceptable(cost_old, costs, expected, options)
    i = jnp.argmax(ok)  # alphas are sorted largest first
    found = ok[i]
    return LineSearchResult(
        X=jnp.where(found, X_all[i], X),
        U=jnp.where(found, U_all[i], U),
        cost=jnp.where(found, costs[i], cost_old),
        alpha=jnp.where(found, alphas[i], jnp.nan),
        expected_reduction=jnp.where(found, expected[i], expected[0]),
        found=found,
    )


def line_search(problem: Problem, X, U, K, k, cost_old, dV1, dV2, params, options: Options, bounds=None, t0=0,
                batched: bool = True):
    """Pick the largest alpha of `options.alphas` whose step is acceptable (inputs clipped
    to `bounds` when given). The staged search's fallback is a `_batching.update_if`: under
    vmap it runs only for the members whose full step failed (`batched=False`: a plain
    `lax.cond`, for reverse-mode autodiff)."""
    dtype = X.dtype
    alphas = jnp.asarray(options.alphas, dtype)
    if options.line_search == "parallel" or len(options.alphas) == 1:
        return _parallel(problem, X, U, K, k, alphas, cost_old, dV1, dV2, params, options, bounds, t0)

    # staged: the full step alone first; the parallel search over the rest only if it fails
    X1, U1, cost1 = forward_pass(problem, X, U, K, k, alphas[0], params, bounds=bounds, t0=t0)
    expected1 = -(alphas[0] * dV1 + alphas[0] ** 2 * dV2)
    ok1 = _acceptable(cost_old, cost1[None], expected1[None], options)[0]
    full = LineSearchResult(X1, U1, cost1, alphas[0], expected1, ok1)

    def rest(full, X, U, K, k, cost_old, dV1, dV2, params, bounds, t0):
        r = _parallel(problem, X, U, K, k, alphas[1:], cost_old, dV1, dV2, params, options, bounds, t0)
        return r._replace(expected_reduction=jnp.where(r.found, r.expected_reduction, full.expected_reduction))

    return update_if(~ok1, rest, full, X, U, K, k, cost_old, dV1, dV2, params, bounds, t0, batched=batched)
