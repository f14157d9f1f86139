"""The iLQR iteration loop: one jitted `lax.while_loop` over backward pass + line search."""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._adjoint import AbstractAdjoint, ImplicitAdjoint, implicit_solution
from ._linesearch import LineSearchResult, line_search
from ._lqr import backward_pass
from ._options import Options
from . import _bounds
from ._problem import Derivatives, Problem, derivatives, dynamics_curvature, rollout, trajectory_cost, validate
from ._solution import History, Solution, Status


class _Carry(NamedTuple):
    X: jax.Array
    U: jax.Array
    cost: jax.Array
    derivs: Derivatives
    stale: jax.Array  # derivs not yet computed at (X, U)
    K: jax.Array
    k: jax.Array
    mu: jax.Array
    delta: jax.Array  # Delta_mu of eq. 10, 11
    iteration: jax.Array
    status: jax.Array
    done: jax.Array
    history: History


def _all_finite(tree) -> jax.Array:
    leaves = [
        jnp.all(jnp.isfinite(leaf))
        for leaf in jax.tree_util.tree_leaves(tree)
        if jnp.issubdtype(jnp.result_type(leaf), jnp.inexact)
    ]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


def _increase_mu(mu, delta, options: Options):
    """Eq. 11."""
    delta = jnp.maximum(delta * options.delta_0, options.delta_0)
    return jnp.maximum(mu * delta, options.mu_min), delta


def _decrease_mu(mu, delta, options: Options):
    """Eq. 10, as in Tassa's code: mu drops to 0 once it falls below mu_min."""
    delta = jnp.minimum(delta / options.delta_0, 1.0 / options.delta_0)
    return jnp.where(mu * delta > options.mu_min, mu * delta, 0.0), delta


def iterate(problem: Problem, X, U, params, options: Options, *, mu=None, start_ok=None,
            fixed_iterations: bool = False, bounds=None) -> Solution:
    """Run iLQR from the trajectory (X, U), which need not be dynamically consistent.

    The starting cost is the cost of (X, U) as given (the paper's MPC uses stitched
    trajectories); every accepted iterate is a real rollout from X[0]. Traceable; call it
    inside `jax.jit`. `fixed_iterations=True` runs a `lax.scan` of `max_iterations` steps
    (finished steps pass through) instead of the `lax.while_loop`, so that reverse-mode
    autodiff can go through the iterations (`UnrolledAdjoint`). `bounds`: ``None`` or
    (lower, upper), each (N, m), with U already inside them (control-limited iLQR).
    """
    N, m = U.shape
    n = X.shape[-1]
    dtype = X.dtype
    cost = trajectory_cost(problem, X, U, params)
    ok0 = jnp.isfinite(cost) & jnp.all(jnp.isfinite(X))
    if start_ok is not None:
        ok0 = ok0 & start_ok
    mu0 = jnp.asarray(options.mu_init if mu is None else mu, dtype)
    init = _Carry(
        X=X,
        U=U,
        cost=cost,
        derivs=jax.tree.map(
            lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(lambda X, U, p: derivatives(problem, X, U, p), X, U, params)
        ),
        stale=jnp.array(True),
        K=jnp.zeros((N, m, n), dtype),
        k=jnp.zeros((N, m), dtype),
        mu=mu0,
        delta=jnp.asarray(1.0, dtype),
        iteration=jnp.asarray(0, jnp.int32),
        status=jnp.where(ok0, Status.MAX_ITERATIONS, Status.NONFINITE).astype(jnp.int32),
        done=~ok0,
        history=History.empty(options.max_iterations, dtype),
    )

    def body(c: _Carry) -> _Carry:
        # Derivatives are computed lazily, at the start of the iteration that needs them:
        # never twice for one trajectory, and never for the trajectory a solve returns.
        derivs = jax.lax.cond(
            c.stale, lambda: derivatives(problem, c.X, c.U, params), lambda: c.derivs
        )
        dbounds = None if bounds is None else (bounds[0] - c.U, bounds[1] - c.U)
        second = None
        if options.hessian == "exact":
            second = (dynamics_curvature(problem, params, n), jnp.concatenate([c.X[:-1], c.U], axis=1))
        bp = backward_pass(derivs, c.mu, bounds=dbounds, second_order=second, qp=options.qp)
        expected_full = -(bp.dV1 + bp.dV2)

        def rejected():
            nan = jnp.asarray(jnp.nan, dtype)
            return LineSearchResult(c.X, c.U, c.cost, nan, nan, jnp.array(False))

        ls = jax.lax.cond(
            bp.ok,
            lambda: line_search(problem, c.X, c.U, bp.K, bp.k, c.cost, bp.dV1, bp.dV2, params, options, bounds),
            rejected,
        )
        accepted = bp.ok & ls.found
        dcost = c.cost - ls.cost
        mu_up, delta_up = _increase_mu(c.mu, c.delta, options)
        mu_down, delta_down = _decrease_mu(c.mu, c.delta, options)
        mu = jnp.where(accepted, mu_down, mu_up)
        delta = jnp.where(accepted, delta_down, delta_up)
        # Stop on dcost < tol after an accepted step (section 3.2). A rejected step whose
        # unregularized model predicts less than tol is also convergence: it only
        # rejected round-off.
        converged = (accepted & (dcost < options.tol)) | (
            bp.ok & ~ls.found & (c.mu <= options.mu_min) & (expected_full < options.tol)
        )
        too_regularized = ~converged & (mu > options.mu_max)
        status = jnp.where(converged, Status.CONVERGED, c.status)
        status = jnp.where(too_regularized, Status.REGULARIZATION_LIMIT, status).astype(jnp.int32)
        iteration = c.iteration + 1
        done = converged | too_regularized | (iteration >= options.max_iterations)
        i = c.iteration
        h = c.history
        history = History(
            cost=h.cost.at[i].set(ls.cost),
            mu=h.mu.at[i].set(c.mu),
            alpha=h.alpha.at[i].set(jnp.where(accepted, ls.alpha, jnp.nan)),
            expected_reduction=h.expected_reduction.at[i].set(
                jnp.where(accepted, ls.expected_reduction, expected_full)
            ),
            actual_reduction=h.actual_reduction.at[i].set(jnp.where(accepted, dcost, jnp.nan)),
            accepted=h.accepted.at[i].set(accepted),
        )
        return _Carry(
            X=ls.X,
            U=ls.U,
            cost=ls.cost,
            derivs=derivs,
            stale=accepted,
            K=jnp.where(bp.ok, bp.K, c.K),
            k=jnp.where(bp.ok, bp.k, c.k),
            mu=mu,
            delta=delta,
            iteration=iteration,
            status=status,
            done=done,
            history=history,
        )

    if fixed_iterations:
        c, _ = jax.lax.scan(lambda c, _: (jax.lax.cond(c.done, lambda c: c, body, c), None), init,
                            length=options.max_iterations)
    else:
        c = jax.lax.while_loop(lambda c: ~c.done, body, init)
    return Solution(
        X=c.X,
        U=c.U,
        K=c.K,
        k=c.k,
        cost=c.cost,
        iterations=c.iteration,
        converged=c.status == Status.CONVERGED,
        status=c.status,
        mu=c.mu,
        history=c.history,
    )


def iterate_implicit(problem: Problem, X, U, params, options: Options, *, mu=None, bounds=None) -> Solution:
    """`iterate`, differentiable by `ImplicitAdjoint`'s rule in X[0], params and bounds (the
    warm start X[1:], U gets zero derivatives). For gradients through MPC."""

    def primal(x0, warm, params, bounds):
        return iterate(problem, warm[0].at[0].set(x0), warm[1], params, options, mu=mu, bounds=bounds)

    return implicit_solution(primal, problem, X[0], (X, U), params, bounds)


@functools.partial(jax.jit, static_argnames=("problem", "options", "fixed_iterations"))
def _solve(problem: Problem, x0, U0, params, options: Options, fixed_iterations: bool = False,
           bounds=None) -> Solution:
    inputs_ok = jnp.all(jnp.isfinite(x0)) & _all_finite(params) & jnp.all(jnp.isfinite(U0))
    bounds_ok = _bounds.valid(bounds)
    bounds = _bounds.safe(bounds)
    x0_safe = jnp.where(jnp.isfinite(x0), x0, 0.0)
    U0 = _bounds.project(U0, bounds)
    X0, _ = rollout(problem, x0_safe, U0, params)
    sol = iterate(problem, X0, U0, params, options, start_ok=inputs_ok & bounds_ok,
                  fixed_iterations=fixed_iterations, bounds=bounds)
    # A non-finite start returns finite, unchanged inputs and status NONFINITE, so that a
    # vmapped batch survives one bad member; invalid bounds give INVALID_BOUNDS likewise.
    bad = sol.status == Status.NONFINITE
    U0_safe = jnp.where(jnp.isfinite(U0), U0, 0.0)
    status = jnp.where(inputs_ok & ~bounds_ok, Status.INVALID_BOUNDS, sol.status).astype(jnp.int32)
    return sol._replace(
        X=jnp.where(bad, jnp.broadcast_to(x0_safe, sol.X.shape), sol.X),
        U=jnp.where(bad, U0_safe, sol.U),
        cost=jnp.where(bad, jnp.inf, sol.cost),
        status=status,
    )


def solve(problem: Problem, x0, U0, params=None, options: Options = Options(),
          adjoint: AbstractAdjoint = ImplicitAdjoint(), *, bounds=None) -> Solution:
    """Solve the optimal control problem from x0 with iLQR, starting from the inputs U0.

    **Arguments**
    - `problem`: a `jilqr.Problem`.
    - `x0`: (n,) initial state.
    - `U0`: (N, m) initial input sequence; the initial states are its rollout from x0.
    - `params`: any pytree passed to the problem's functions, or ``None``.
    - `options`: a `jilqr.Options`.
    - `adjoint`: how derivatives are taken: `jilqr.ImplicitAdjoint()` (default: implicit
      differentiation of the optimality conditions; the derivative in U0 is zero) or
      `jilqr.UnrolledAdjoint()` (autodiff through `max_iterations` iterations).
    - `bounds`: ``None`` (default) or ``(lower, upper)``: input limits
      ``lower <= u_i <= upper``, each broadcasting to (N, m); ``-inf`` / ``inf`` leave a
      component free. Traced (a sweep over limits compiles once). U0 is projected onto
      them; the backward pass solves a box QP per stage (control-limited DDP) and the
      forward pass clips. ``lower > upper`` raises `ValueError` (concrete bounds) or gives
      status INVALID_BOUNDS (traced); NaN bounds give INVALID_BOUNDS.

    **Returns** a `jilqr.Solution`. Works with and without `jax.jit` and under `jax.vmap`
    (over x0, U0, params and bounds). Shape errors raise `ValueError` at trace time; a
    non-finite x0, U0 or params gives ``status == Status.NONFINITE`` instead of NaNs.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be a jilqr.Problem, got {type(problem).__name__}")
    if not isinstance(options, Options):
        raise TypeError(f"options must be a jilqr.Options, got {type(options).__name__}")
    if not isinstance(adjoint, AbstractAdjoint):
        raise TypeError(f"adjoint must be a jilqr.ImplicitAdjoint or UnrolledAdjoint, got {type(adjoint).__name__}")
    x0, U0 = validate(problem, x0, U0, params)
    bounds = _bounds.normalize(bounds, U0.shape[0], U0.shape[1], U0.dtype)
    return adjoint.solve(_solve, problem, x0, U0, params, options, bounds)
