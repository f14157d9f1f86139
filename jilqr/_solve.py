"""The solve API: `solve` and `solve_from`, and `warm_solve` for MPC steps.

Each chooses, once per problem, the iteration and the tangent of its solution (`_method`):
plain iLQR (`_iterate`) with the LQR tangent, or, for a problem with general constraints,
the augmented Lagrangian around it (`_augmented_lagrangian`) with the dense constrained
tangent (`_kkt`). Inputs are checked before tracing, non-finite inputs give status NONFINITE
with finite outputs, and ``throw=True`` raises `SolveError` for eager calls.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _bounds
from ._adjoint import AbstractAdjoint, ImplicitAdjoint, implicit_solution
from ._augmented_lagrangian import al_iterate
from ._interior_point import ip_iterate, ip_tangent_point
from ._iterate import iterate
from ._kkt import constrained_tangent, unconstrained_tangent
from ._options import InteriorPointOptions, Options
from ._problem import Problem, note_problem, rollout, validate
from ._solution import THROW_TRACED, Solution, SolveError, Status, is_traced


def _all_finite(tree) -> jax.Array:
    leaves = [
        jnp.all(jnp.isfinite(leaf))
        for leaf in jax.tree_util.tree_leaves(tree)
        if jnp.issubdtype(jnp.result_type(leaf), jnp.inexact)
    ]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


class _Method(NamedTuple):
    iterate: Callable  # (problem, X, U, params, options, *, mu, start_ok, bounds, t0, warm, active)
    tangent: Callable  # the implicit tangent of its solution (`_adjoint.implicit_solution`)


def _unconstrained(problem, X, U, params, options, *, multipliers=None, penalties=None, **kw):
    return iterate(problem, X, U, params, options, **kw)


def _constrained(problem, X, U, params, options, *, fixed_iterations=False, **kw):
    if fixed_iterations:
        raise NotImplementedError(_UNROLLED_CONSTRAINED)
    return al_iterate(problem, X, U, params, options, **kw)


def _interior(problem, X, U, params, options, *, fixed_iterations=False, **kw):
    if fixed_iterations:
        raise NotImplementedError(_UNROLLED_CONSTRAINED)
    return ip_iterate(problem, X, U, params, options, **kw)


def _interior_tangent(problem, sol, x0, params, x0_dot, params_dot, bounds=None, bounds_dot=None, t0=0):
    """`constrained_tangent` with the active set that complementarity gives (y > s)."""
    return constrained_tangent(problem, ip_tangent_point(sol, bounds), x0, params, x0_dot, params_dot, bounds,
                               bounds_dot, t0)


def _method(problem: Problem, options: Options) -> _Method:
    """How `problem` is solved and differentiated: decided here, once."""
    if problem.constrained and isinstance(options.constraints, InteriorPointOptions):
        return _Method(_interior, _interior_tangent)
    if problem.constrained:
        return _Method(_constrained, constrained_tangent)
    return _Method(_unconstrained, unconstrained_tangent)


_UNROLLED_CONSTRAINED = (
    "jilqr: UnrolledAdjoint is not supported for problems with general constraints (the augmented "
    "Lagrangian's outer lax.while_loop, and the interior point's loop, cannot be unrolled for reverse "
    "mode). Use ImplicitAdjoint (the default), which differentiates the KKT conditions with the active "
    "constraints held fixed."
)


def warm_solve(problem: Problem, X, U, params, options: Options, *, mu=None, bounds=None,
               t0=0, multipliers=None, penalties=None, active=None) -> Solution:
    """The iteration from the plan (X, U), differentiable by `ImplicitAdjoint`'s rule in
    X[0], params and bounds (the warm start X[1:], U gets zero derivatives): one MPC step's
    solve. Traceable. For a constrained problem the augmented Lagrangian, warm-started from
    `multipliers` and `penalties`. `active=False` runs no iteration (see `iterate`)."""
    method = _method(problem, options)

    def primal(x0, warm, params, bounds, t0):
        return method.iterate(problem, warm[0].at[0].set(x0), warm[1], params, options, mu=mu, bounds=bounds,
                              t0=t0, multipliers=warm[2], penalties=warm[3], active=warm[4])

    return implicit_solution(primal, method.tangent, problem, X[0], (X, U, multipliers, penalties, active),
                             params, bounds, jnp.asarray(t0, jnp.int32))


@functools.partial(jax.jit, static_argnames=("problem", "options", "fixed_iterations"))
def _solve(problem: Problem, x0, U0, params, options: Options, fixed_iterations: bool = False,
           bounds=None, t0=0) -> Solution:
    inputs_ok = jnp.all(jnp.isfinite(x0)) & _all_finite(params) & jnp.all(jnp.isfinite(U0))
    bounds_ok = _bounds.valid(bounds)
    bounds = _bounds.safe(bounds)
    x0_safe = jnp.where(jnp.isfinite(x0), x0, 0.0)
    U0 = _bounds.project(U0, bounds)
    X0, _ = rollout(problem, x0_safe, U0, params, t0)
    sol = _method(problem, options).iterate(problem, X0, U0, params, options, start_ok=inputs_ok & bounds_ok,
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

    A problem with general constraints (`Problem(..., inequality=, equality=, ...)`) is
    solved by the augmented Lagrangian of `options.constraints` (`jilqr.ALOptions`) around
    these iterations, in the same jitted program; `sol.constraints` then holds the violation,
    multipliers, penalties and iteration counts (docs/constraints.md). `bounds` combine with
    it. Works with and without `jax.jit` and under `jax.vmap` (over x0, U0, params and
    bounds).

    Args:
        problem: A `jilqr.Problem`.
        x0: (n,) initial state.
        U0: (N, m) initial input sequence; the initial states are its rollout from x0.
        params: Any pytree passed to the problem's functions, or ``None``.
        options: A `jilqr.Options`. The default `Options()` is the plain algorithm of
            Tassa et al.: strict acceptance (no relaxed ``accept_tol``, which can accept
            small cost increases) and the parallel line search (``line_search="staged"`` is
            the faster one, unbatched and under `jax.vmap`, but changes float32 results; see
            `Options`). `jilqr.mpc.MPCOptions` defaults instead to
            ``Options.paper(line_search="staged")``: the paper's settings, with the line
            search that suits warm-started MPC steps (they accept alpha = 1 almost always).
            Use `Options.paper()` to reproduce the paper's solves.
        adjoint: How derivatives are taken: `jilqr.ImplicitAdjoint()` (default: implicit
            differentiation of the optimality conditions; the derivative in U0 is zero) or
            `jilqr.UnrolledAdjoint()` (autodiff through `max_iterations` iterations).
        bounds: ``None`` (default) or ``(lower, upper)``: input limits
            ``lower <= u_i <= upper``, each broadcasting to (N, m); ``-inf`` / ``inf`` leave
            a component free. Traced (a sweep over limits compiles once). U0 is projected
            onto them; the backward pass solves a box QP per stage (control-limited DDP) and
            the forward pass clips. ``lower > upper`` raises `ValueError` (concrete bounds)
            or gives status INVALID_BOUNDS (traced); NaN bounds give INVALID_BOUNDS.
        t0: Absolute stage index of the first stage, for
            ``Problem(..., time_varying=True)``: stage i sees t = t0 + i (an int, traced;
            ignored by time-invariant problems).
        throw: Raise `jilqr.SolveError` with the status's message when the solve did not
            converge. Only for eager calls: under `jax.jit` / `jax.vmap` / `jax.grad` the
            status is not known at trace time and ``throw=True`` raises `ValueError`; keep
            the default ``throw=False`` there and check `status`.

    Returns:
        A `jilqr.Solution`; `sol.message` says what its status means. A non-finite x0, U0
            or params gives ``status == Status.NONFINITE`` and finite outputs instead of NaNs.

    Raises:
        ValueError: Wrong shapes (at trace time), malformed bounds or concrete bounds with
            ``lower > upper``, a `t0` that is not an integer scalar, or ``throw=True``
            under `jax.jit` / `jax.vmap` / `jax.grad`. An exception raised by the problem's
            own functions is re-raised (as the builtin type it derives from) naming the
            function and the shapes and dtypes it got.
        TypeError: `problem`, `options` or `adjoint` of the wrong type.
        NotImplementedError: `jilqr.UnrolledAdjoint` with bounds and m > 1, or with general
            constraints; ``backward_pass="parallel"`` with bounds.
        jilqr.SolveError: With ``throw=True``, when an eager solve did not converge.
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
    sol = adjoint.solve(_solve, _method(problem, options).tangent, problem, x0, U0, params, options, bounds, t0)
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

    method = _method(problem, options)

    def primal(x0, warm, params, bounds, t0):
        X, U, mu, ok = warm
        return method.iterate(problem, X.at[0].set(x0), U, params, options, mu=mu, start_ok=ok, bounds=bounds,
                              t0=t0)

    sol = implicit_solution(primal, method.tangent, problem, X_safe[0], (X_safe, U_safe, mu, ok), params, bounds,
                            t0)
    bad = sol.status == Status.NONFINITE
    return sol._replace(
        X=jnp.where(bad, X_safe, sol.X),
        U=jnp.where(bad, U_safe, sol.U),
        cost=jnp.where(bad, jnp.inf, sol.cost),
    )


def solve_from(problem: Problem, X, U, params=None, options: Options = Options(), *, mu=None,
               bounds=None, t0=0, throw: bool = False) -> Solution:
    """Run iLQR from a given trajectory (X, U) and regularization mu: a warm-started solve.

    Jitted, vmappable, and differentiable like `jilqr.solve` with `ImplicitAdjoint`: in
    ``X[0]`` and `params`; the rest of the warm start gets zero derivatives. One MPC step's
    solve is ``solve_from(problem, state.X, state.U, params, options.solver,
    mu=options.solver.mu_init)``.

    Args:
        problem: A `jilqr.Problem`.
        X: (N+1, n) states; they need not be dynamically consistent (e.g. an MPC plan
            shifted by one step): the starting cost is the cost of (X, U) as given, and
            every accepted iterate is a real rollout from ``X[0]``.
        U: (N, m) inputs (projected onto the bounds; the states are not re-simulated).
        params: As `jilqr.solve`.
        options: As `jilqr.solve`.
        mu: The starting regularization (default ``options.mu_init``); a traced value.
        bounds: As `jilqr.solve`.
        t0: As `jilqr.solve`.
        throw: As `jilqr.solve`.

    Returns:
        A `jilqr.Solution`. A non-finite X, U or params gives status NONFINITE with finite
            outputs.

    Raises:
        ValueError: X not (N+1, n), U not (N, m), mu not a scalar, or as `jilqr.solve`.
        TypeError: `problem` or `options` of the wrong type.
        jilqr.SolveError: With ``throw=True``, when an eager solve did not converge.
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
