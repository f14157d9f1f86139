"""The forward pass of eq. 8 and the acceptance test of eq. 9, over a set of step sizes."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._batching import update_if
from ._options import Options
from ._problem import Problem, stage_times


class LineSearchResult(NamedTuple):
    """The chosen step: `found` False means no alpha was acceptable (X, U unchanged).

    Attributes:
        X: (N+1, n) states of the accepted step (the old ones if none was accepted).
        U: (N, m) its inputs.
        cost: Its total cost (the old cost if none was accepted).
        alpha: The accepted step size, NaN if none was.
        expected_reduction: The expected reduction ``-(alpha * dV1 + alpha**2 * dV2)`` of
            the accepted alpha (of the largest alpha if none was accepted); with gaps, the
            local model's (`_shooting.model_change`).
        found: Whether some alpha was acceptable.
        gaps: Multiple shooting: the (N, n) gaps of the returned iterate; ``None`` in single
            shooting.
    """

    X: jax.Array
    U: jax.Array
    cost: jax.Array
    alpha: jax.Array
    expected_reduction: jax.Array
    found: jax.Array
    gaps: jax.Array | None = None


def forward_pass(problem: Problem, X, U, K, k, alpha, params, x_start=None, bounds=None, t0=0, gaps=None):
    """The rollout of eq. 8 with the gains (K, k) and the step size alpha.

    u^_i = u_i + alpha k_i + K_i (x^_i - x_i), x^_{i+1} = f(x^_i, u^_i); on a state
    manifold x^_i - x_i is ``problem.difference(x_i, x^_i)``. With `gaps` (multiple
    shooting) each gap is closed by (1 - alpha): x^_{i+1} = retract(f(x^_i, u^_i),
    (alpha - 1) c_i), so that the new gap is (1 - alpha) c_i (exactly so in a vector space);
    alpha = 1, or a zero gap, is the plain rollout.

    Args:
        problem: A `jilqr.Problem`.
        X: (N+1, n) current states.
        U: (N, m) current inputs.
        K: (N, m, n) feedback gains (n the tangent dimension on a state manifold).
        k: (N, m) feedforward terms.
        alpha: The step size.
        params: The problem's parameters.
        x_start: The first state of the rollout (default ``X[0]``, eq. 5a).
        bounds: ``None`` or (lower, upper), each (N, m): u^_i is clipped to them, feedback
            term included (control-limited DDP).
        t0: The absolute index of the first stage.
        gaps: ``None`` (single shooting) or the (N, n) gaps of (X, U) (multiple shooting).

    Returns:
        ``(X_new, U_new, cost)``: X^ (N+1, n), U^ (N, m) and the total cost; with `gaps`,
        ``(X_new, U_new, cost, gaps_new)``.
    """

    if gaps is not None:
        # A gap-free iterate takes the plain rollout, the very program of single shooting
        # (so that its X is the rollout of its U to the last bit, as there).
        def plain(X, U, K, k, alpha, params, x_start, bounds, t0, gaps):
            return forward_pass(problem, X, U, K, k, alpha, params, x_start, bounds, t0) + (jnp.zeros_like(gaps),)

        def closing(X, U, K, k, alpha, params, x_start, bounds, t0, gaps):
            return _rollout(problem, X, U, K, k, alpha, params, x_start, bounds, t0, gaps)

        return jax.lax.cond(jnp.any(gaps != 0), closing, plain, X, U, K, k, alpha, params, x_start, bounds, t0,
                            gaps)
    return _rollout(problem, X, U, K, k, alpha, params, x_start, bounds, t0, None)


def _rollout(problem, X, U, K, k, alpha, params, x_start, bounds, t0, gaps):
    T = stage_times(t0, U.shape[0])

    def step(x, inputs):
        x_bar, u_bar, K_i, k_i, b_i, t, c_i = inputs
        u = u_bar + alpha * k_i + jnp.sum(K_i * problem.difference(x_bar, x)[None, :], axis=1)
        if b_i is not None:
            u = jnp.clip(u, b_i[0], b_i[1])
        y = problem.f(x, u, t, params)
        out = (x, u, problem.l(x, u, t, params))
        if c_i is None:
            return y, out
        close = (alpha < 1) & jnp.any(c_i != 0)
        x_next = jnp.where(close, problem.retract(y, (alpha - 1) * c_i), y)
        return x_next, out + (jnp.where(close, problem.difference(x_next, y), jnp.zeros_like(c_i)),)

    x_first = X[0] if x_start is None else x_start
    x_final, outs = jax.lax.scan(step, x_first, (X[:-1], U, K, k, bounds, T, gaps))
    X_new, U_new, running = outs[:3]
    cost = jnp.sum(running) + problem.lf(x_final, T[-1] + 1, params)
    X_new = jnp.concatenate([X_new, x_final[None]], axis=0)
    if gaps is None:
        return X_new, U_new, cost
    return X_new, U_new, cost, outs[3]


def _acceptable(cost_old, costs, expected, options: Options, infeasible=None):
    actual = cost_old - costs
    finite = jnp.isfinite(costs)
    z = jnp.where(expected > 0, actual / jnp.where(expected > 0, expected, 1.0), jnp.sign(actual))
    ok = finite & (z > options.z_min)  # eq. 9
    if options.accept_tol is not None:  # the paper's relaxed acceptance, section 3.2
        ok = ok | (finite & (jnp.abs(actual) < options.accept_tol))
    if infeasible is not None:
        # While gaps remain, the cost may rise as they close: where the model predicts a
        # rise, accept one of up to twice the prediction (as FDDP does).
        ok = ok | (infeasible & finite & (expected < 0) & (actual > 2.0 * expected))
    return ok


def _expected(alphas, dV1, dV2, model, infeasible):
    """Expected reductions: eq. 9's, or with gaps the local model's (`_shooting.model_change`)."""
    plain = -(alphas * dV1 + alphas**2 * dV2)
    if model is None:
        return plain
    g, h = model
    return jnp.where(infeasible, -(alphas * g + 0.5 * alphas**2 * h), plain)


def _parallel(problem, X, U, K, k, alphas, cost_old, dV1, dV2, params, options, bounds, t0, gaps=None, model=None):
    infeasible = None if gaps is None else jnp.any(gaps != 0)
    passes = jax.vmap(forward_pass, in_axes=(None, None, None, None, None, 0, None, None, None, None, None))(
        problem, X, U, K, k, alphas, params, None, bounds, t0, gaps
    )
    X_all, U_all, costs = passes[:3]
    expected = _expected(alphas, dV1, dV2, model, infeasible)
    ok = _acceptable(cost_old, costs, expected, options, infeasible)
    i = jnp.argmax(ok)  # alphas are sorted largest first
    found = ok[i]
    return LineSearchResult(
        X=jnp.where(found, X_all[i], X),
        U=jnp.where(found, U_all[i], U),
        cost=jnp.where(found, costs[i], cost_old),
        alpha=jnp.where(found, alphas[i], jnp.nan),
        expected_reduction=jnp.where(found, expected[i], expected[0]),
        found=found,
        gaps=None if gaps is None else jnp.where(found, passes[3][i], gaps),
    )


def _sequential(problem, X, U, K, k, alphas, cost_old, dV1, dV2, params, options, bounds, t0, gaps=None,
                model=None):
    """The alphas one at a time, largest first, until one is acceptable: the fewest rollouts
    (one when the full step is accepted, j + 1 when the j-th alpha is), each unbatched."""
    infeasible = None if gaps is None else jnp.any(gaps != 0)
    expected = _expected(alphas, dV1, dV2, model, infeasible)

    def body(c):
        j, _, _ = c
        out = forward_pass(problem, X, U, K, k, alphas[j], params, None, bounds, t0, gaps)
        ok = _acceptable(cost_old, out[2][None], expected[j][None], options, infeasible)[0]
        return j + 1, ok, out

    start = (X, U, cost_old) if gaps is None else (X, U, cost_old, gaps)
    count = alphas.shape[0]
    j, found, out = jax.lax.while_loop(lambda c: ~c[1] & (c[0] < count), body,
                                       (jnp.asarray(0), jnp.asarray(False), start))
    i = jnp.maximum(j - 1, 0)
    return LineSearchResult(
        X=jnp.where(found, out[0], X),
        U=jnp.where(found, out[1], U),
        cost=jnp.where(found, out[2], cost_old),
        alpha=jnp.where(found, alphas[i], jnp.nan),
        expected_reduction=jnp.where(found, expected[i], expected[0]),
        found=found,
        gaps=None if gaps is None else jnp.where(found, out[3], gaps),
    )


def line_search(problem: Problem, X, U, K, k, cost_old, dV1, dV2, params, options: Options, bounds=None, t0=0,
                batched: bool = True, gaps=None, model=None):
    """Pick the largest alpha of `options.alphas` whose step is acceptable (eq. 9).

    ``options.line_search="parallel"`` evaluates every alpha at once; ``"staged"`` tries
    the largest first and the others only if it fails; ``"sequential"`` tries them one by
    one, largest first, in a `lax.while_loop` that stops at the first acceptable one. The
    staged search's fallback is a `_batching.update_if`: under vmap it runs only for the
    members whose full step failed. Where a `while_loop` cannot be used (``batched=False``:
    reverse-mode autodiff through the iterations) the sequential search is the staged one,
    which accepts the same alpha.

    Args:
        problem: A `jilqr.Problem`.
        X: (N+1, n) current states.
        U: (N, m) current inputs.
        K: (N, m, n) feedback gains.
        k: (N, m) feedforward terms.
        cost_old: The cost of (X, U).
        dV1: The expected-reduction term sum_i k_i^T Q_u,i of the backward pass (eq. 9).
        dV2: The term sum_i 1/2 k_i^T Q_uu,i k_i.
        params: The problem's parameters.
        options: The `jilqr.Options` (`alphas`, `z_min`, `accept_tol`, `line_search`).
        bounds: ``None`` or (lower, upper), each (N, m): the inputs are clipped to them.
        t0: The absolute index of the first stage.
        batched: False: the staged search's fallback is a plain `lax.cond`, and the
            sequential search is the staged one (for reverse-mode autodiff).
        gaps: Multiple shooting: the (N, n) gaps of (X, U), closed by (1 - alpha) in the
            forward pass; ``None`` in single shooting.
        model: With `gaps`: the ``(g, h)`` of `_shooting.model_change`, the expected
            reduction while some gap is nonzero.

    Returns:
        A `LineSearchResult` (X, U unchanged and `found` False when no alpha was acceptable).
    """
    dtype = X.dtype
    alphas = jnp.asarray(options.alphas, dtype)
    if options.line_search == "parallel" or len(options.alphas) == 1:
        return _parallel(problem, X, U, K, k, alphas, cost_old, dV1, dV2, params, options, bounds, t0, gaps, model)
    if options.line_search == "sequential" and batched:
        return _sequential(problem, X, U, K, k, alphas, cost_old, dV1, dV2, params, options, bounds, t0, gaps,
                           model)

    # staged: the full step alone first; the parallel search over the rest only if it fails
    infeasible = None if gaps is None else jnp.any(gaps != 0)
    first = forward_pass(problem, X, U, K, k, alphas[0], params, bounds=bounds, t0=t0, gaps=gaps)
    X1, U1, cost1 = first[:3]
    expected1 = -(alphas[0] * dV1 + alphas[0] ** 2 * dV2)
    if model is not None:
        expected1 = _expected(alphas[:1], dV1, dV2, model, infeasible)[0]
    ok1 = _acceptable(cost_old, cost1[None], expected1[None], options, infeasible)[0]
    full = LineSearchResult(X1, U1, cost1, alphas[0], expected1, ok1, None if gaps is None else first[3])

    def rest(full, X, U, K, k, cost_old, dV1, dV2, params, bounds, t0, gaps, model):
        r = _parallel(problem, X, U, K, k, alphas[1:], cost_old, dV1, dV2, params, options, bounds, t0, gaps, model)
        return r._replace(expected_reduction=jnp.where(r.found, r.expected_reduction, full.expected_reduction))

    return update_if(~ok1, rest, full, X, U, K, k, cost_old, dV1, dV2, params, bounds, t0, gaps, model,
                     batched=batched)
