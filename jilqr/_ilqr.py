"""The iLQR iteration loop: one jitted `lax.while_loop` over backward pass + line search."""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

import numpy as np

from ._adjoint import AbstractAdjoint, ImplicitAdjoint, implicit_solution
from ._linesearch import LineSearchResult, line_search
from ._lqr import backward_pass
from ._options import Options
from . import _bounds
from ._batching import update_if
from ._problem import (Derivatives, Problem, derivatives, dynamics_curvature, note_problem, rollout, stage_times,
                       trajectory_cost, validate)
from ._solution import THROW_TRACED, History, Solution, SolveError, Status, is_traced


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
            fixed_iterations: bool = False, bounds=None, t0=0, active=None) -> Solution:
    """Run iLQR from the trajectory (X, U), which need not be dynamically consistent.

    The starting cost is the cost of (X, U) as given (the paper's MPC uses stitched
    trajectories); every accepted iterate is a real rollout from X[0]. Traceable; call it
    inside `jax.jit`. `fixed_iterations=True` runs a `lax.scan` of `max_iterations` steps
    (finished steps pass through) instead of the `lax.while_loop`, so that reverse-mode
    autodiff can go through the iterations (`UnrolledAdjoint`). `bounds`: ``None`` or
    (lower, upper), each (N, m), with U already inside them (control-limited iLQR). `t0`:
    the absolute stage index of U[0] (time-varying problems). `active`: a bool; False runs
    no iteration (for members of a vmapped batch that have nothing to do: an MPC run that
    has reached its goal).

    Under `vmap`, the loop and its branches decide once per batch (`_batching`): members
    that have converged do not pay for the iterations of the others, and a branch runs only
    for the members that take it. The unrolled path (`fixed_iterations`) keeps `lax.cond`,
    which reverse mode can differentiate.
    """
    N, m = U.shape
    n = X.shape[-1]
    dtype = X.dtype
    t0 = jnp.asarray(t0, jnp.int32)
    cost = trajectory_cost(problem, X, U, params, t0)
    ok0 = jnp.isfinite(cost) & jnp.all(jnp.isfinite(X))
    if start_ok is not None:
        ok0 = ok0 & start_ok
    mu0 = jnp.asarray(options.mu_init if mu is None else mu, dtype)
    init = _Carry(
        X=X,
        U=U,
        cost=cost,
        derivs=jax.tree.map(
            lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(lambda X, U, p: derivatives(problem, X, U, p, t0), X, U, params)
        ),
        stale=jnp.array(True),
        K=jnp.zeros((N, m, n), dtype),
        k=jnp.zeros((N, m), dtype),
        mu=mu0,
        delta=jnp.asarray(1.0, dtype),
        iteration=jnp.asarray(0, jnp.int32),
        status=jnp.where(ok0, Status.MAX_ITERATIONS, Status.NONFINITE).astype(jnp.int32),
        done=~ok0 if active is None else ~ok0 | ~active,
        history=History.empty(options.max_iterations, dtype),
    )
    batched = options.batch_decisions and not fixed_iterations

    def body(c: _Carry, params, bounds, t0) -> _Carry:
        # Derivatives are computed lazily, at the start of the iteration that needs them:
        # never twice for one trajectory, and never for the trajectory a solve returns.
        derivs = update_if(c.stale, lambda _, X, U, p, t0: derivatives(problem, X, U, p, t0), c.derivs,
                           c.X, c.U, params, t0, batched=batched, compact=False)
        dbounds = None if bounds is None else (bounds[0] - c.U, bounds[1] - c.U)
        second = None
        if options.hessian == "exact":
            second = (dynamics_curvature(problem, params, n),
                      (jnp.concatenate([c.X[:-1], c.U], axis=1), stage_times(t0, N)))
        sequential = lambda: backward_pass(derivs, c.mu, bounds=dbounds, second_order=second, qp=options.qp)  # noqa: E731
        if options.backward_pass == "parallel":  # exact only at mu = 0: else the sequential pass
            if bounds is not None:
                raise NotImplementedError("backward_pass='parallel' does not support input bounds (the box-QP "
                                          "gains have no parallel form); use backward_pass='sequential'")
            bp = jax.lax.cond(c.mu == 0, lambda: backward_pass(derivs, c.mu, method="parallel"), sequential)
        else:
            bp = sequential()
        expected_full = -(bp.dV1 + bp.dV2)

        nan = jnp.asarray(jnp.nan, dtype)
        ls = update_if(
            bp.ok,
            lambda _, X, U, K, k, cost, dV1, dV2, p, b, t0: line_search(problem, X, U, K, k, cost, dV1, dV2, p,
                                                                       options, b, t0, batched=batched),
            LineSearchResult(c.X, c.U, c.cost, nan, nan, jnp.array(False)),
            c.X, c.U, bp.K, bp.k, c.cost, bp.dV1, bp.dV2, params, bounds, t0, batched=batched, compact=False)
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
        c, _ = jax.lax.scan(lambda c, _: (jax.lax.cond(c.done, lambda c: c, lambda c: body(c, params, bounds, t0), c),
                                          None), init, length=options.max_iterations)
    else:
        c = jax.lax.while_loop(lambda c: ~c.done, lambda c: update_if(~c.done, body, c, params, bounds, t0,
                                                                              batched=batched, unbatched_active=True),
                               init)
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


def _iterate_any(problem: Problem, X, U, params, options: Options, *, multipliers=None, penalties=None, **kw):
    """`iterate`, or for a problem with general constraints the augmented Lagrangian
    (`_constrained.al_iterate`) around it."""
    if problem.constrained:
        from ._constrained import al_iterate

        if kw.get("fixed_iterations"):
            raise NotImplementedError(_UNROLLED_CONSTRAINED)
        kw.pop("fixed_iterations", None)
        return al_iterate(problem, X, U, params, options, multipliers=multipliers, penalties=penalties, **kw)
    return iterate(problem, X, U, params, options, **kw)


_UNROLLED_CONSTRAINED = (
    "jilqr: UnrolledAdjoint is not supported for problems with general constraints (the augmented "
    "Lagrangian's outer lax.while_loop cannot be unrolled for reverse mode). Use ImplicitAdjoint (the "
    "default), which differentiates the KKT conditions with the active constraints held fixed."
)


def iterate_implicit(problem: Problem, X, U, params, options: Options, *, mu=None, bounds=None,
                     t0=0, multipliers=None, penalties=None, active=None) -> Solution:
    """`iterate`, differentiable by `ImplicitAdjoint`'s rule in X[0], params and bounds (the
    warm start X[1:], U gets zero derivatives). For gradients through MPC. For a constrained
    problem the augmented Lagrangian, warm-started from `multipliers` and `penalties`.
    `active=False` runs no iteration (see `iterate`)."""

    def primal(x0, warm, params, bounds, t0):
        return _iterate_any(problem, warm[0].at[0].set(x0), warm[1], params, options, mu=mu, bounds=bounds, t0=t0,
                            multipliers=warm[2], penalties=warm[3], active=warm[4])

    return implicit_solution(primal, problem, X[0], (X, U, multipliers, penalties, active), params, bounds,
                             jnp.asarray(t0, jnp.int32))


@functools.partial(jax.jit, static_argnames=("problem", "options", "fixed_iterations"))
def _solve(problem: Problem, x0, U0, params, options: Options, fixed_iterations: bool = False,
           bounds=None, t0=0) -> Solution:
    inputs_ok = jnp.all(jnp.isfinite(x0)) & _all_finite(params) & jnp.all(jnp.isfinite(U0))
    bounds_ok = _bounds.valid(bounds)
    bounds = _bounds.safe(bounds)
    x0_safe = jnp.where(jnp.isfinite(x0), x0, 0.0)
    U0 = _bounds.project(U0, bounds)
    X0, _ = rollout(problem, x0_safe, U0, params, t0)
    sol = _iterate_any(problem, X0, U0, params, options, start_ok=inputs_ok & bounds_ok,
                       fixed_iterations=fixed_iterations, bounds=bounds, t0=t0)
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
          adjoint: AbstractAdjoint = ImplicitAdjoint(), *, bounds=None, t0=0, throw: bool = False) -> Solution:
    """Solve the optimal control problem from x0 with iLQR, starting from the inputs U0.

    **Arguments**
    - `problem`: a `jilqr.Problem`.
    - `x0`: (n,) initial state.
    - `U0`: (N, m) initial input sequence; the initial states are its rollout from x0.
    - `params`: any pytree passed to the problem's functions, or ``None``.
    - `options`: a `jilqr.Options`. The default `Options()` is the plain algorithm of
      Tassa et al.: strict acceptance (no relaxed ``accept_tol``, which can accept small cost
      increases) and the parallel line search (``line_search="staged"`` is the faster one,
      unbatched and under `jax.vmap`, but changes float32 results; see `Options`).
      `jilqr.MPCOptions` defaults instead to
      ``Options.paper(line_search="staged")``: the paper's settings, with the line search
      that suits warm-started MPC steps (they accept alpha = 1 almost always). Use
      `Options.paper()` to reproduce the paper's solves.
    - `adjoint`: how derivatives are taken: `jilqr.ImplicitAdjoint()` (default: implicit
      differentiation of the optimality conditions; the derivative in U0 is zero) or
      `jilqr.UnrolledAdjoint()` (autodiff through `max_iterations` iterations).
    - `bounds`: ``None`` (default) or ``(lower, upper)``: input limits
      ``lower <= u_i <= upper``, each broadcasting to (N, m); ``-inf`` / ``inf`` leave a
      component free. Traced (a sweep over limits compiles once). U0 is projected onto
      them; the backward pass solves a box QP per stage (control-limited DDP) and the
      forward pass clips. ``lower > upper`` raises `ValueError` (concrete bounds) or gives
      status INVALID_BOUNDS (traced); NaN bounds give INVALID_BOUNDS.
    - `t0`: absolute stage index of the first stage, for ``Problem(..., time_varying=True)``:
      stage i sees t = t0 + i (an int, traced; ignored by time-invariant problems).
    - `throw`: raise `jilqr.SolveError` with the status's message when the solve did not
      converge. Only for eager calls: under `jax.jit` / `jax.vmap` / `jax.grad` the status
      is not known at trace time and ``throw=True`` raises `ValueError`; keep the default
      ``throw=False`` there and check `status`.

    A problem with general constraints (`Problem(..., inequality=, equality=, ...)`) is
    solved by the augmented Lagrangian of `options.constraints` (`jilqr.ALOptions`) around
    these iterations, in the same jitted program; `sol.constraints` then holds the violation,
    multipliers, penalties and iteration counts (docs/constraints.md). `bounds` combine with it.

    **Returns** a `jilqr.Solution`. Works with and without `jax.jit` and under `jax.vmap`
    (over x0, U0, params and bounds). Shape errors raise `ValueError` at trace time (an error
    raised by the problem's own functions is re-raised naming the function and the shapes
    it got); a non-finite x0, U0 or params gives ``status == Status.NONFINITE`` and
    finite outputs instead of NaNs. `sol.message` says what the status means.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be a jilqr.Problem, got {type(problem).__name__}")
    if not isinstance(options, Options):
        raise TypeError(f"options must be a jilqr.Options, got {type(options).__name__}")
    if not isinstance(adjoint, AbstractAdjoint):
        raise TypeError(f"adjoint must be a jilqr.ImplicitAdjoint or UnrolledAdjoint, got {type(adjoint).__name__}")
    x0, U0 = validate(problem, x0, U0, params)
    bounds = _bounds.normalize(bounds, U0.shape[0], U0.shape[1], U0.dtype)
    note_problem(problem, x0.shape, U0.shape)
    t0 = _check_t0(t0)
    sol = adjoint.solve(_solve, problem, x0, U0, params, options, bounds, t0)
    if throw:
        _raise_if_failed(sol, "jilqr.solve")
    return sol


def _check_t0(t0):
    t0 = jnp.asarray(t0)
    if t0.shape != () or not jnp.issubdtype(t0.dtype, jnp.integer):
        raise ValueError(f"t0 must be an integer scalar (the index of the first stage), got {t0.dtype}{list(t0.shape)}")
    return t0.astype(jnp.int32)


def _raise_if_failed(sol: Solution, fn: str) -> None:
    if is_traced(sol.status):
        raise ValueError(THROW_TRACED.format(fn=fn))
    status = np.asarray(sol.status)
    failed = status != Status.CONVERGED
    if not np.any(failed):
        return
    first = int(status[failed][0]) if status.ndim else int(status)
    where = f"{int(failed.sum())} of {status.size} solves failed; first: " if status.ndim else ""
    raise SolveError(
        f"{fn}: {where}{Status.message(first)} [iterations {np.asarray(sol.iterations).max()}, "
        f"cost {np.asarray(sol.cost).ravel()[0]:.6g}]",
        status=status if status.ndim else first,
        result=sol,
    )


@functools.partial(jax.jit, static_argnames=("problem", "options"))
def _solve_from(problem: Problem, X, U, params, mu, options: Options, bounds=None, t0=0) -> Solution:
    ok = jnp.all(jnp.isfinite(X)) & jnp.all(jnp.isfinite(U)) & _all_finite(params) & _bounds.valid(bounds)
    bounds = _bounds.safe(bounds)
    X_safe = jnp.where(jnp.isfinite(X), X, 0.0)
    U_safe = jnp.where(jnp.isfinite(U), U, 0.0)

    U_safe = _bounds.project(U_safe, bounds)

    def primal(x0, warm, params, bounds, t0):
        X, U, mu, ok = warm
        return _iterate_any(problem, X.at[0].set(x0), U, params, options, mu=mu, start_ok=ok, bounds=bounds, t0=t0)

    sol = implicit_solution(primal, problem, X_safe[0], (X_safe, U_safe, mu, ok), params, bounds, t0)
    bad = sol.status == Status.NONFINITE
    return sol._replace(
        X=jnp.where(bad, X_safe, sol.X),
        U=jnp.where(bad, U_safe, sol.U),
        cost=jnp.where(bad, jnp.inf, sol.cost),
    )


def solve_from(problem: Problem, X, U, params=None, options: Options = Options(), *, mu=None,
               bounds=None, t0=0, throw: bool = False) -> Solution:
    """Run iLQR from a given trajectory (X, U) and regularization mu: a warm-started solve.

    - `X`: (N+1, n) states; they need not be dynamically consistent (e.g. an MPC plan
      shifted by one step): the starting cost is the cost of (X, U) as given, and every
      accepted iterate is a real rollout from ``X[0]``.
    - `U`: (N, m) inputs.
    - `mu`: the starting regularization (default ``options.mu_init``); a traced value.
    - `options`, `bounds`, `t0`, `throw`: as `jilqr.solve` (U is projected onto the bounds; the
      states are not re-simulated).

    Jitted, vmappable, and differentiable like `jilqr.solve` with `ImplicitAdjoint`: in
    ``X[0]`` and `params`; the rest of the warm start gets zero derivatives. One MPC step's
    solve is ``solve_from(problem, state.X, state.U, params, options.solver,
    mu=options.solver.mu_init)``. A non-finite X, U or params gives status NONFINITE with
    finite outputs.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be a jilqr.Problem, got {type(problem).__name__}")
    if not isinstance(options, Options):
        raise TypeError(f"options must be a jilqr.Options, got {type(options).__name__}")
    X = jnp.asarray(X)
    U = jnp.asarray(U)
    if X.ndim != 2:
        raise ValueError(f"X must have shape (N+1, n), got shape {X.shape}")
    if U.ndim != 2 or U.shape[0] != X.shape[0] - 1:
        raise ValueError(f"U must have shape (N, m) with N = X.shape[0] - 1 = {X.shape[0] - 1}, "
                         f"got X of shape {X.shape} and U of shape {U.shape}")
    x0, U = validate(problem, X[0], U, params)
    X = X.astype(x0.dtype)
    note_problem(problem, X.shape, U.shape)
    mu = jnp.asarray(options.mu_init if mu is None else mu, x0.dtype)
    if mu.shape != ():
        raise ValueError(f"mu must be a scalar, got shape {mu.shape}")
    bounds = _bounds.normalize(bounds, U.shape[0], U.shape[1], U.dtype)
    sol = _solve_from(problem, X, U, params, mu, options, bounds, _check_t0(t0))
    if throw:
        _raise_if_failed(sol, "jilqr.solve_from")
    return sol
