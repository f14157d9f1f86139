"""General state and input constraints by an augmented Lagrangian around iLQR.

The problem

    min sum_i l(x_i, u_i) + l_f(x_N)   s.t.  x_{i+1} = f(x_i, u_i),
          g(x_i, u_i) <= 0, h(x_i, u_i) = 0 (i = 0..N-1),  g_f(x_N) <= 0, h_f(x_N) = 0

is solved by an outer loop (a `lax.while_loop`, inside the same jitted program as the
iLQR iterations) over inner iLQR solves of the augmented problem, whose running cost is

    l + sum_j (1/2 rho_j) (max(0, lam_j + rho_j g_j)^2 - lam_j^2)       (inequalities, PHR)
      + sum_k lam_k h_k + (rho_k / 2) h_k^2                              (equalities)

with one multiplier lam and one penalty rho per constraint and stage. After each inner
solve: lam <- max(0, lam + rho g) (inequalities), lam <- lam + rho h (equalities); then
each penalty whose violation did not shrink by `ALOptions.shrink` grows by
`penalty_growth`, up to `penalty_max` (`schedule="adaptive"`). `schedule="trajax"` is the
trajax `constrained_ilqr` schedule: one penalty, multiplied by `penalty_growth` after every
outer iteration, unconditionally. The inner solve warm-starts from the previous outer
iterate. The loop stops when the largest violation is <= `ALOptions.tol` and the inner solve
converged, or at `max_outer_iterations` (status CONSTRAINT_VIOLATION if still infeasible).

The augmented problem is a time-varying `Problem` whose params carry the user's params, the
first stage index t0, the multipliers and the penalties (all traced), so `iterate` runs
unchanged and nothing recompiles across outer iterations. It is built once per user problem
and `ALOptions.hessian` (`augmented`, an `lru_cache`), so jit caches hit. With
``hessian="gauss-newton"`` the constraints enter the penalty terms linearized about the
point of expansion (`_linearized`): the inner solver's Hessian of each term is
rho J^T J on its active rows, without the constraints' second derivatives (ALTRO's
expansion); values and gradients, and so the inner and outer optima, are unchanged.

Gradients (`ImplicitAdjoint`): `jilqr._kkt.constrained_tangent` differentiates the KKT conditions of
the single-shooting problem in U with the active constraints (equalities, inequalities with
positive multiplier or zero value, inputs on their bounds) held as equalities, by one dense
solve of the KKT matrix: O((N m + a)^3) time and O((N m + a)^2) memory for a active
constraints, plus the Hessian of the single-shooting Lagrangian (N m rollouts, vmapped).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ._batching import batched_carry
from ._constraints import constraint_values, final_values, max_violation, stage_values, violations
from ._iterate import iterate
from ._options import ALOptions
from ._problem import Problem, trajectory_cost
from ._solution import ConstraintInfo, Multipliers, Solution, Status


class ALParams(NamedTuple):
    params: Any
    t0: jax.Array
    lam: Multipliers
    rho: Multipliers


def _phr_inequality(g, lam, rho):
    """(1 / 2 rho) (max(0, lam + rho g)^2 - lam^2), summed: the PHR term of g <= 0."""
    return jnp.sum((jnp.maximum(lam + rho * g, 0.0) ** 2 - lam**2) / (2.0 * rho))


def _al_equality(h, lam, rho):
    return jnp.sum(lam * h + 0.5 * rho * h * h)


def _linearized(fun, *z):
    """fun(*z) with its first derivatives and no second ones: the first-order expansion of
    `fun` about a stop-gradient copy of z, evaluated at z. The value and the gradient are
    fun's; the Hessian of a function of it is the Gauss-Newton one (`ALOptions.hessian`)."""
    z0 = tuple(jax.lax.stop_gradient(a) for a in z)
    value, slope = jax.jvp(fun, z0, tuple(a - b for a, b in zip(z, z0, strict=True)))
    return jax.tree.map(jnp.add, value, slope)


@functools.lru_cache(maxsize=None)
def augmented(problem: Problem, hessian: str = "full") -> Problem:
    """The augmented-Lagrangian inner problem of a constrained `problem`: time-varying, with
    params `ALParams`. Cached: the same object for the same problem and `hessian`, so jit
    caches hit. ``hessian="gauss-newton"``: the constraints enter the penalty terms through
    their first-order expansion (`_linearized`), so the terms' Hessian drops the
    constraints' own second derivatives (ALTRO's expansion) and stays positive
    semidefinite; values and gradients are unchanged."""

    def constraints(values, *z):
        return values(*z) if hessian == "full" else _linearized(values, *z)

    def dynamics(x, u, t, P: ALParams):
        return problem.f(x, u, t, P.params)

    def running_cost(x, u, t, P: ALParams):
        i = t - P.t0
        g, h = constraints(lambda x, u: stage_values(problem, x, u, t, P.params), x, u)
        return (problem.l(x, u, t, P.params)
                + _phr_inequality(g, P.lam.inequality[i], P.rho.inequality[i])
                + _al_equality(h, P.lam.equality[i], P.rho.equality[i]))

    def final_cost(x, t, P: ALParams):
        g, h = constraints(lambda x: final_values(problem, x, t, P.params), x)
        return (problem.lf(x, t, P.params)
                + _phr_inequality(g, P.lam.final_inequality, P.rho.final_inequality)
                + _al_equality(h, P.lam.final_equality, P.rho.final_equality))

    return Problem(dynamics, running_cost, final_cost, time_varying=True, state=problem.state)


# ----------------------------------------------------------------------------- the outer loop


class _Carry(NamedTuple):
    sol: Solution  # last inner solution (of the augmented problem)
    lam: Multipliers
    rho: Multipliers
    viol: Multipliers  # per-constraint violation of the current iterate
    violation: jax.Array
    outer: jax.Array
    inner: jax.Array
    done: jax.Array
    tol: jax.Array | None  # the next inner solve's tolerance (`ALOptions.inner_tol`); None: options.tol
    tight: jax.Array | None = None  # with inner_tol: the last inner solve ran at options.tol


def initial_multipliers(problem: Problem, X, U, params, t0=0):
    """Zero multipliers and zero penalties (zero penalty means `penalty_init`) shaped like
    the constraints of (X, U)."""
    shapes = jax.eval_shape(lambda X, U, p: constraint_values(problem, X, U, p, t0), X, U, params)
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    return zeros, zeros


def al_iterate(problem: Problem, X, U, params, options, *, mu=None, start_ok=None, bounds=None, t0=0,
               multipliers=None, penalties=None, active=None) -> Solution:
    """The augmented Lagrangian from (X, U): `iterate` on the augmented problem inside a
    `lax.while_loop` over multiplier and penalty updates. Traceable. `multipliers`,
    `penalties`: warm starts (`Multipliers`; a penalty <= 0 means `penalty_init`)."""

    al: ALOptions = options.constraints
    dtype = X.dtype
    t0 = jnp.asarray(t0, jnp.int32)
    aug = augmented(problem, al.hessian)
    zeros, _ = initial_multipliers(problem, X, U, params, t0)
    lam0 = zeros if multipliers is None else jax.tree.map(lambda a: jnp.asarray(a, dtype), multipliers)
    rho0 = jax.tree.map(lambda z: jnp.full_like(z, al.penalty_init), zeros)
    if penalties is not None:
        rho0 = jax.tree.map(lambda p, r: jnp.where(p > 0, jnp.asarray(p, dtype), r), penalties, rho0)
    if al.schedule == "trajax":  # one penalty for all constraints
        rho_all = jnp.max(jnp.concatenate([jnp.full((1,), al.penalty_init, dtype)] + [r.ravel() for r in rho0]))
        rho0 = jax.tree.map(lambda r: jnp.full_like(r, rho_all), rho0)
    viol0 = violations(constraint_values(problem, X, U, params, t0))

    loose = al.inner_tol is not None
    final_tol = jnp.asarray(options.tol, dtype)

    def inner(X, U, lam, rho, mu=mu, tol=None):
        P = ALParams(params, t0, lam, rho)
        return iterate(aug, X, U, P, options, mu=mu, start_ok=start_ok, bounds=bounds, t0=t0, active=active,
                       tol=tol)

    sol_shape = jax.eval_shape(inner, X, U, lam0, rho0)
    sol0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), sol_shape)._replace(X=X, U=U)
    if loose:
        mu0 = jnp.asarray(options.mu_init if mu is None else mu, dtype)
        sol0 = sol0._replace(mu=mu0)
    by_penalty = loose and al.inner_tol_rule == "penalty"
    if not loose:
        tol0 = None
    elif by_penalty:  # the first inner solve converges fully (ALOptions.inner_tol_rule)
        tol0 = final_tol
    else:
        tol0 = jnp.maximum(jnp.asarray(al.inner_tol, dtype), final_tol)
    init = _Carry(sol0, lam0, rho0, viol0, max_violation(viol0), jnp.asarray(0, jnp.int32),
                  jnp.asarray(0, jnp.int32), jnp.array(False) if active is None else ~active, tol0,
                  jnp.array(True) if loose else None)

    def body(c: _Carry) -> _Carry:
        if loose:  # the loose inner solve, from the previous one's mu
            sol = inner(c.sol.X, c.sol.U, c.lam, c.rho, mu=c.sol.mu, tol=c.tol)
        else:
            sol = inner(c.sol.X, c.sol.U, c.lam, c.rho)
        vals = constraint_values(problem, sol.X, sol.U, params, t0)
        viol = violations(vals)
        violation = max_violation(vals)
        cap = al.multiplier_max
        lam = Multipliers(
            jnp.clip(c.lam.inequality + c.rho.inequality * vals.inequality, 0.0, cap),
            jnp.clip(c.lam.equality + c.rho.equality * vals.equality, -cap, cap),
            jnp.clip(c.lam.final_inequality + c.rho.final_inequality * vals.final_inequality, 0.0, cap),
            jnp.clip(c.lam.final_equality + c.rho.final_equality * vals.final_equality, -cap, cap),
        )
        if al.schedule == "trajax":
            rho = jax.tree.map(lambda r: jnp.minimum(r * al.penalty_growth, al.penalty_max), c.rho)
        else:
            rho = jax.tree.map(
                lambda r, v, v_old: jnp.where((v > al.tol) & (v > al.shrink * v_old),
                                              jnp.minimum(r * al.penalty_growth, al.penalty_max), r),
                c.rho, viol, c.viol)
        outer = c.outer + 1
        bad = sol.status == Status.NONFINITE
        ok = (violation <= al.tol) & (sol.status == Status.CONVERGED)
        tol = None
        if loose:  # done only after a solve at the final tolerance; then tighten
            assert c.tol is not None
            ok = ok & (c.tol <= final_tol)
            if by_penalty:  # what the penalties still charge for the infeasibility
                owed = sum(jnp.sum(r * v * v) for r, v in zip(jax.tree.leaves(rho), jax.tree.leaves(viol), strict=True))
                tol = jnp.clip(owed, final_tol, al.inner_tol)
            else:
                tol = jnp.clip(violation / al.inner_tol_decrease, final_tol, al.inner_tol)
            tol = jnp.where(violation <= al.tol, final_tol, tol)
        done = ok | bad | (outer >= al.max_outer_iterations)
        # Keep the multipliers of a non-finite start as they were.
        lam = jax.tree.map(lambda a, b: jnp.where(bad, b, a), lam, c.lam)
        tight = None if c.tol is None else c.tol <= final_tol  # c.tol is None unless loose
        return _Carry(sol, lam, rho, viol, violation, outer, c.inner + sol.iterations, done, tol, tight)

    if options.batch_decisions:  # the outer loop's body is batched once under vmap (`_batching`)
        init = batched_carry(init, params, bounds, t0, start_ok, active)
    c = jax.lax.while_loop(lambda c: ~c.done, body, init)
    sol = c.sol
    status = jnp.where((sol.status != Status.NONFINITE) & (c.violation > al.tol),
                       Status.CONSTRAINT_VIOLATION, sol.status).astype(jnp.int32)
    if c.tight is not None:  # loose: stopped by max_outer_iterations before a solve at options.tol
        status = jnp.where((status == Status.CONVERGED) & ~c.tight, Status.MAX_ITERATIONS, status).astype(jnp.int32)
    cost = trajectory_cost(problem, sol.X, sol.U, params, t0)
    info = ConstraintInfo(violation=c.violation, multipliers=c.lam, penalties=c.rho, outer_iterations=c.outer,
                          inner_iterations=c.inner)
    return sol._replace(cost=cost, status=status, converged=status == Status.CONVERGED, iterations=c.inner,
                        constraints=info)


def shift_multipliers(m: Multipliers) -> Multipliers:
    """Shift the running multipliers (or penalties) one stage, like the MPC plan (the last
    stage repeats); the final ones stay."""
    def sh(a):
        return jnp.concatenate([a[1:], a[-1:]], axis=0)

    return Multipliers(sh(m.inequality), sh(m.equality), m.final_inequality, m.final_equality)
