"""The iLQR iteration: a `lax.while_loop` over derivatives, backward pass and line search,
with Tassa's regularization schedule. It knows nothing of constraints, adjoints or MPC."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._backward_pass import backward_pass
from ._batching import batched_carry, update_if
from ._derivatives import Derivatives, curvature_points, derivatives, dynamics_curvature
from ._line_search import LineSearchResult, line_search
from ._options import Options
from ._problem import Problem, trajectory_cost
from ._shooting import largest_gap, model_change, start_gaps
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
    retried: jax.Array  # the flat-model retry at mu = 0 was used since the last accepted step
    boxed: jax.Array  # bounds with gaps: a step of the unconstrained gains was rejected (use the box QP's)
    iteration: jax.Array
    status: jax.Array
    done: jax.Array
    history: History
    gaps: jax.Array | None  # multiple shooting: the (N, n) gaps of (X, U); None in single shooting


def _increase_mu(mu, delta, options: Options):
    """Eq. 11."""
    delta = jnp.maximum(delta * options.delta_0, options.delta_0)
    return jnp.maximum(mu * delta, options.mu_min), delta


def _decrease_mu(mu, delta, options: Options):
    """Eq. 10, as in Tassa's code: mu drops to 0 once it falls below mu_min."""
    delta = jnp.minimum(delta / options.delta_0, 1.0 / options.delta_0)
    return jnp.where(mu * delta > options.mu_min, mu * delta, 0.0), delta


def iterate(problem: Problem, X, U, params, options: Options, *, mu=None, start_ok=None,
            fixed_iterations: bool = False, bounds=None, t0=0, active=None, tol=None) -> Solution:
    """Run iLQR from the trajectory (X, U), which need not be dynamically consistent.

    The starting cost is the cost of (X, U) as given (the paper's MPC uses stitched
    trajectories). In single shooting (`options.shooting`) every accepted iterate is a real
    rollout from X[0]; in multiple shooting the iterates keep the gaps of (X, U), closed by
    (1 - alpha) per accepted step, until a full step (alpha = 1) makes them a rollout
    (`jilqr._shooting`); only a gap-free iterate can converge. Traceable; call it
    inside `jax.jit`. `fixed_iterations=True` runs a `lax.scan` of `max_iterations` steps
    (finished steps pass through) instead of the `lax.while_loop`, so that reverse-mode
    autodiff can go through the iterations (`UnrolledAdjoint`). `bounds`: ``None`` or
    (lower, upper), each (N, m), with U already inside them (control-limited iLQR). `t0`:
    the absolute stage index of U[0] (time-varying problems). `active`: a bool; False runs
    no iteration (for members of a vmapped batch that have nothing to do: an MPC run that
    has reached its goal). `tol`: a traced tolerance in place of `options.tol` (the
    augmented Lagrangian's loose inner solves).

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
    multiple = options.shooting == "multiple"
    gaps0 = None
    if multiple:
        gaps0, ok0 = start_gaps(problem, X, U, params, t0, ok0)
    if start_ok is not None:
        ok0 = ok0 & start_ok
    mu0 = jnp.asarray(options.mu_init if mu is None else mu, dtype)
    init = _Carry(
        X=X,
        U=U,
        cost=cost,
        derivs=jax.tree.map(
            lambda s: jnp.zeros(s.shape, s.dtype),
            jax.eval_shape(lambda X, U, p: derivatives(problem, X, U, p, t0), X, U, params),
        ),
        stale=jnp.array(True),
        K=jnp.zeros((N, m, problem.tangent_dim(n)), dtype),
        k=jnp.zeros((N, m), dtype),
        mu=mu0,
        delta=jnp.asarray(1.0, dtype),
        retried=jnp.asarray(False),
        boxed=jnp.asarray(False),
        iteration=jnp.asarray(0, jnp.int32),
        status=jnp.where(ok0, Status.MAX_ITERATIONS, Status.NONFINITE).astype(jnp.int32),
        done=~ok0 if active is None else ~ok0 | ~active,
        history=History.empty(options.max_iterations, dtype),
        gaps=gaps0,
    )
    batched = options.batch_decisions and not fixed_iterations

    # `tol` is passed to the body, not closed over: under `vmap` a traced tolerance may be
    # batched (the augmented Lagrangian's loose inner solves), and `update_if`'s batching
    # rule rejects batched values closed over.
    def body(c: _Carry, params, bounds, t0, tol) -> _Carry:
        # Derivatives are computed lazily, at the start of the iteration that needs them:
        # never twice for one trajectory, and never for the trajectory a solve returns.
        derivs = update_if(c.stale, lambda _, X, U, p, t0: derivatives(problem, X, U, p, t0), c.derivs,
                           c.X, c.U, params, t0, batched=batched, compact=False)
        dbounds = None if bounds is None else (bounds[0] - c.U, bounds[1] - c.U)
        gapped = None if c.gaps is None else jnp.any(c.gaps != 0)
        if dbounds is not None and gapped is not None:
            # While gaps remain, the gains are the unconstrained ones and only the forward
            # pass clamps (as Crocoddyl's BoxFDDP does): the box QP's gains around a
            # trajectory with gaps are a poor model of the step that closes them. Once such
            # a step is rejected (the clamp made the unconstrained model wrong), the box
            # QP's gains again, until the gaps are closed.
            infinite = jnp.asarray(jnp.inf, dtype)
            free = gapped & ~c.boxed
            dbounds = (jnp.where(free, -infinite, dbounds[0]), jnp.where(free, infinite, dbounds[1]))
        second = None
        if options.hessian == "exact":
            if problem.derivatives == "fd":
                raise NotImplementedError("hessian='exact' needs the dynamics' second derivatives, which "
                                          "Problem(derivatives='fd') does not provide; use "
                                          "derivatives='autodiff' or hessian='gauss-newton'")
            second = (dynamics_curvature(problem, params, n), curvature_points(problem, c.X, c.U, t0))
        feasible = None if c.gaps is None else ~jnp.any(c.gaps != 0)
        sequential = lambda: backward_pass(derivs, c.mu, bounds=dbounds, second_order=second, qp=options.qp,  # noqa: E731
                                           gaps=c.gaps)
        if options.backward_pass == "parallel":  # exact only at mu = 0: else the sequential pass
            if bounds is not None:
                raise NotImplementedError("backward_pass='parallel' does not support input bounds (the box-QP "
                                          "gains have no parallel form); use backward_pass='sequential'")
            # with gaps, the sequential pass (the parallel one has no affine terms; once the
            # iterate is feasible its gaps are zero and the parallel pass is exact again)
            use_parallel = c.mu == 0 if feasible is None else (c.mu == 0) & feasible
            bp = jax.lax.cond(use_parallel, lambda: backward_pass(derivs, c.mu, method="parallel"), sequential)
        else:
            bp = sequential()
        expected_full = -(bp.dV1 + bp.dV2)
        model = None
        if multiple:
            assert c.gaps is not None and feasible is not None
            model = model_change(derivs, bp.K, bp.k, c.gaps)
            expected_full = jnp.where(feasible, expected_full, -(model[0] + 0.5 * model[1]))

        nan = jnp.asarray(jnp.nan, dtype)
        ls = update_if(
            bp.ok,
            lambda _, X, U, K, k, cost, dV1, dV2, p, b, t0, gaps, model: line_search(
                problem, X, U, K, k, cost, dV1, dV2, p, options, b, t0, batched=batched, gaps=gaps, model=model),
            LineSearchResult(c.X, c.U, c.cost, nan, nan, jnp.array(False), c.gaps),
            c.X, c.U, bp.K, bp.k, c.cost, bp.dV1, bp.dV2, params, bounds, t0, c.gaps, model, batched=batched,
            compact=False)
        accepted = bp.ok & ls.found
        dcost = c.cost - ls.cost
        mu_up, delta_up = _increase_mu(c.mu, c.delta, options)
        mu_down, delta_down = _decrease_mu(c.mu, c.delta, options)
        mu = jnp.where(accepted, mu_down, mu_up)
        delta = jnp.where(accepted, delta_down, delta_up)
        # Stop on dcost < tol after an accepted step (section 3.2). A rejected step whose
        # unregularized model predicts less than tol is also convergence: it only
        # rejected round-off.
        tol_ = options.tol if tol is None else tol
        # A rejected step whose regularized model already predicts less than tol cannot be
        # helped by more regularization (it only predicts less): try the unregularized
        # model next, once per run of rejections, which either converges by the test below
        # or finds a step. Without this, a flat cost (every input on its bound, a reached
        # goal) climbs to mu_max.
        flat = bp.ok & ~ls.found & (c.mu > options.mu_min) & (expected_full < tol_) & ~c.retried
        mu = jnp.where(flat, 0.0, mu)
        delta = jnp.where(flat, 1.0, delta)
        retried = (c.retried | flat) & ~accepted
        # A rejected step whose model predicts less than the dtype's resolution of the cost
        # (10 eps |J|: 1.6e-6 at J = 1.3 in float32) is convergence too, whatever tol asks: a
        # float32 solve at tol 1e-10 otherwise rejected round-off until mu_max.
        resolution = 10 * jnp.finfo(dtype).eps * jnp.maximum(1.0, jnp.abs(c.cost))
        converged = (accepted & (dcost < tol_)) | (
            bp.ok & ~ls.found & (((c.mu <= options.mu_min) & (expected_full < tol_)) | (expected_full < resolution))
        )
        if multiple:  # only between gap-free iterates (a step that closes the gaps may raise the cost)
            converged = converged & feasible & ~jnp.any(ls.gaps != 0)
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
            retried=retried,
            boxed=c.boxed if gapped is None else c.boxed | (gapped & ~accepted),
            iteration=iteration,
            status=status,
            done=done,
            history=history,
            gaps=ls.gaps,
        )

    if fixed_iterations:
        c, _ = jax.lax.scan(lambda c, _: (jax.lax.cond(c.done, lambda c: c,
                                                       lambda c: body(c, params, bounds, t0, tol), c), None),
                            init, length=options.max_iterations)
    else:
        if batched:
            init = batched_carry(init, params, bounds, t0, tol)
        c = jax.lax.while_loop(lambda c: ~c.done, lambda c: update_if(~c.done, body, c, params, bounds, t0, tol,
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
        gap=jnp.zeros((), dtype) if c.gaps is None else largest_gap(c.gaps),
    )
