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
(`augmented`, an `lru_cache`), so jit caches hit.

Gradients (`ImplicitAdjoint`): `constrained_tangent` differentiates the KKT conditions of
the single-shooting problem in U with the active constraints (equalities, inequalities with
positive multiplier or zero value, inputs on their bounds) held as equalities, by one dense
solve of the KKT matrix: O((N m + a)^3) time and O((N m + a)^2) memory for a active
constraints, plus the Hessian of the single-shooting Lagrangian (N m rollouts, vmapped).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ._problem import Problem, rollout, stage_times, trajectory_cost
from ._solution import ConstraintInfo, Multipliers, Solution, Status


@dataclasses.dataclass(frozen=True)
class ALOptions:
    """Options of the augmented Lagrangian (`Options(constraints=ALOptions(...))`).

    - `tol`: violation tolerance: stop when max(g, 0) and |h| are <= tol everywhere (and
      the inner iLQR converged). Default 1e-6 (ALTRO's).
    - `penalty_init`: initial penalty rho (1).
    - `penalty_growth`: factor of a penalty update (10).
    - `penalty_max`: cap on every penalty (1e8).
    - `multiplier_max`: cap on |lam| (1e8, as ALTRO).
    - `max_outer_iterations`: cap on multiplier updates (30).
    - `shrink`: adaptive schedule: a constraint's penalty grows only where its violation
      is above `tol` and did not fall below ``shrink`` times the previous one (0.25).
    - `schedule`: ``"adaptive"`` (default, per constraint and stage) or ``"trajax"`` (one
      penalty for all, multiplied by `penalty_growth` after every outer iteration; see
      `ALOptions.trajax()`).
    """

    tol: float = 1e-6
    penalty_init: float = 1.0
    penalty_growth: float = 10.0
    penalty_max: float = 1e8
    multiplier_max: float = 1e8
    max_outer_iterations: int = 30
    shrink: float = 0.25
    schedule: str = "adaptive"

    def __post_init__(self):
        if self.schedule not in ("adaptive", "trajax"):
            raise ValueError(f"schedule must be 'adaptive' or 'trajax', got {self.schedule!r}")
        if self.max_outer_iterations < 1:
            raise ValueError(f"max_outer_iterations must be >= 1, got {self.max_outer_iterations}")
        if not self.penalty_init > 0 or not self.penalty_growth >= 1 or not self.penalty_max >= self.penalty_init:
            raise ValueError("need penalty_init > 0, penalty_growth >= 1 and penalty_max >= penalty_init")
        if not 0 < self.shrink <= 1:
            raise ValueError(f"shrink must be in (0, 1], got {self.shrink}")
        if not self.tol > 0:
            raise ValueError(f"tol must be > 0, got {self.tol}")

    def replace(self, **changes) -> "ALOptions":
        return dataclasses.replace(self, **changes)

    @classmethod
    def trajax(cls, **changes) -> "ALOptions":
        """trajax's `constrained_ilqr` schedule: one penalty from 1, x10 after every outer
        iteration unconditionally, at most 5 outer iterations (our tolerance, for comparison)."""
        return dataclasses.replace(cls(schedule="trajax", max_outer_iterations=5), **changes)


# ----------------------------------------------------------------------------- constraint values


def _call_stage(problem: Problem, fun, x, u, t, params, dtype):
    if fun is None:
        return jnp.zeros((0,), dtype)
    out = fun(x, u, t, params) if problem.time_varying else fun(x, u, params)
    return jnp.asarray(out, dtype)


def _call_final(problem: Problem, fun, x, t, params, dtype):
    if fun is None:
        return jnp.zeros((0,), dtype)
    out = fun(x, t, params) if problem.time_varying else fun(x, params)
    return jnp.asarray(out, dtype)


def stage_values(problem: Problem, x, u, t, params):
    """(g, h) of one stage."""
    d = jnp.result_type(x, u)
    return (_call_stage(problem, problem.inequality, x, u, t, params, d),
            _call_stage(problem, problem.equality, x, u, t, params, d))


def final_values(problem: Problem, x, t, params):
    """(g_f, h_f) at x_N."""
    d = x.dtype
    return (_call_final(problem, problem.final_inequality, x, t, params, d),
            _call_final(problem, problem.final_equality, x, t, params, d))


def constraint_values(problem: Problem, X, U, params, t0=0) -> Multipliers:
    """The constraint values along (X, U) from stage t0, as a `Multipliers`-shaped tuple:
    inequality (N, p), equality (N, q), final_inequality (p_f,), final_equality (q_f,)."""
    T = stage_times(t0, U.shape[0])
    g, h = jax.vmap(lambda x, u, t: stage_values(problem, x, u, t, params))(X[:-1], U, T)
    gf, hf = final_values(problem, X[-1], T[-1] + 1, params)
    return Multipliers(g, h, gf, hf)


def violations(values: Multipliers) -> Multipliers:
    """Per-constraint violation: max(g, 0) for inequalities, |h| for equalities."""
    return Multipliers(jnp.maximum(values.inequality, 0.0), jnp.abs(values.equality),
                       jnp.maximum(values.final_inequality, 0.0), jnp.abs(values.final_equality))


def max_violation(values: Multipliers) -> jax.Array:
    """The largest violation over all constraints and stages (0 without constraints)."""
    v = violations(values)
    dtype = v.inequality.dtype
    parts = [jnp.zeros((1,), dtype)] + [a.ravel() for a in v]
    return jnp.max(jnp.concatenate(parts))


# ----------------------------------------------------------------------------- augmented problem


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


@functools.lru_cache(maxsize=None)
def augmented(problem: Problem) -> Problem:
    """The augmented-Lagrangian inner problem of a constrained `problem`: time-varying, with
    params `ALParams`. Cached: the same object for the same problem, so jit caches hit."""

    def dynamics(x, u, t, P: ALParams):
        return problem.f(x, u, t, P.params)

    def running_cost(x, u, t, P: ALParams):
        i = t - P.t0
        g, h = stage_values(problem, x, u, t, P.params)
        return (problem.l(x, u, t, P.params)
                + _phr_inequality(g, P.lam.inequality[i], P.rho.inequality[i])
                + _al_equality(h, P.lam.equality[i], P.rho.equality[i]))

    def final_cost(x, t, P: ALParams):
        g, h = final_values(problem, x, t, P.params)
        return (problem.lf(x, t, P.params)
                + _phr_inequality(g, P.lam.final_inequality, P.rho.final_inequality)
                + _al_equality(h, P.lam.final_equality, P.rho.final_equality))

    return Problem(dynamics, running_cost, final_cost, time_varying=True)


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
    from ._ilqr import iterate

    al: ALOptions = options.constraints
    dtype = X.dtype
    t0 = jnp.asarray(t0, jnp.int32)
    aug = augmented(problem)
    zeros, _ = initial_multipliers(problem, X, U, params, t0)
    lam0 = zeros if multipliers is None else jax.tree.map(lambda a: jnp.asarray(a, dtype), multipliers)
    rho0 = jax.tree.map(lambda z: jnp.full_like(z, al.penalty_init), zeros)
    if penalties is not None:
        rho0 = jax.tree.map(lambda p, r: jnp.where(p > 0, jnp.asarray(p, dtype), r), penalties, rho0)
    if al.schedule == "trajax":  # one penalty for all constraints
        rho_all = jnp.max(jnp.concatenate([jnp.full((1,), al.penalty_init, dtype)] + [r.ravel() for r in rho0]))
        rho0 = jax.tree.map(lambda r: jnp.full_like(r, rho_all), rho0)
    viol0 = violations(constraint_values(problem, X, U, params, t0))

    def inner(X, U, lam, rho):
        P = ALParams(params, t0, lam, rho)
        return iterate(aug, X, U, P, options, mu=mu, start_ok=start_ok, bounds=bounds, t0=t0, active=active)

    sol_shape = jax.eval_shape(inner, X, U, lam0, rho0)
    sol0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), sol_shape)._replace(X=X, U=U)
    init = _Carry(sol0, lam0, rho0, viol0, max_violation(viol0), jnp.asarray(0, jnp.int32),
                  jnp.asarray(0, jnp.int32), jnp.array(False) if active is None else ~active)

    def body(c: _Carry) -> _Carry:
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
        done = ok | bad | (outer >= al.max_outer_iterations)
        # Keep the multipliers of a non-finite start as they were.
        lam = jax.tree.map(lambda a, b: jnp.where(bad, b, a), lam, c.lam)
        return _Carry(sol, lam, rho, viol, violation, outer, c.inner + sol.iterations, done)

    c = jax.lax.while_loop(lambda c: ~c.done, body, init)
    sol = c.sol
    status = jnp.where((sol.status != Status.NONFINITE) & (c.violation > al.tol),
                       Status.CONSTRAINT_VIOLATION, sol.status).astype(jnp.int32)
    cost = trajectory_cost(problem, sol.X, sol.U, params, t0)
    info = ConstraintInfo(violation=c.violation, multipliers=c.lam, penalties=c.rho, outer_iterations=c.outer,
                          inner_iterations=c.inner)
    return sol._replace(cost=cost, status=status, converged=status == Status.CONVERGED, iterations=c.inner,
                        constraints=info)


# ----------------------------------------------------------------------------- gradients


def _flat(m: Multipliers):
    return jnp.concatenate([a.ravel() for a in m])


def _has_float_leaves(tree) -> bool:
    return any(jnp.issubdtype(jnp.result_type(x), jnp.inexact) for x in jax.tree_util.tree_leaves(tree))


def active_constraints(values: Multipliers, lam: Multipliers, tol):
    """(flat bool) the constraints held as equalities by the tangent: every equality, and
    the inequalities with a positive multiplier or a value within tol of zero."""
    act = Multipliers((lam.inequality > 0) | (values.inequality >= -tol), jnp.ones(values.equality.shape, bool),
                      (lam.final_inequality > 0) | (values.final_inequality >= -tol),
                      jnp.ones(values.final_equality.shape, bool))
    return _flat(act)


def constrained_tangent(problem: Problem, sol: Solution, x0, params, x0_dot, params_dot, bounds=None,
                        bounds_dot=None, t0=0, active_tol=1e-8):
    """Tangent (X_dot, U_dot, cost_dot) of a constrained solution in the direction (x0_dot,
    params_dot, bounds_dot): implicit differentiation of the KKT conditions of the
    single-shooting problem in U, with the active set held fixed (see `active_constraints`;
    inputs on a bound move with it). One dense symmetric solve of size N m + (number of
    constraints) + N m: O((N m + a)^3); fine for the horizons of tests and examples, not for
    long horizons with many inputs."""
    U = sol.U
    N, m = U.shape
    dtype = U.dtype
    lam = _flat(sol.constraints.multipliers)
    has_p = _has_float_leaves(params)

    def X_of(x0, u, p):
        return rollout(problem, x0, u.reshape(N, m), p, t0)[0]

    def cons(x0, u, p):
        return _flat(constraint_values(problem, X_of(x0, u, p), u.reshape(N, m), p, t0))

    def lagrangian(x0, u, p):
        return trajectory_cost(problem, X_of(x0, u, p), u.reshape(N, m), p, t0) + jnp.dot(lam, cons(x0, u, p))

    u = U.ravel()
    grad_u = jax.grad(lagrangian, argnums=1)
    H = jax.jacfwd(grad_u, argnums=1)(x0, u, params)
    A = jax.jacfwd(cons, argnums=1)(x0, u, params)
    vals = cons(x0, u, params)
    act_c = active_constraints(constraint_values(problem, sol.X, U, params, t0), sol.constraints.multipliers,
                               active_tol)
    act_c = act_c & jnp.any(A != 0, axis=1)  # a constraint that does not depend on U (e.g. 0 = 0) is not held

    def theta_terms(x0_dot, params_dot):
        if has_p:
            _, r1 = jax.jvp(lambda x, p: grad_u(x, u, p), (x0, params), (x0_dot, params_dot))
            _, r2 = jax.jvp(lambda x, p: cons(x, u, p), (x0, params), (x0_dot, params_dot))
        else:
            _, r1 = jax.jvp(lambda x: grad_u(x, u, params), (x0,), (x0_dot,))
            _, r2 = jax.jvp(lambda x: cons(x, u, params), (x0,), (x0_dot,))
        return r1, r2

    r1, r2 = theta_terms(x0_dot, params_dot)
    # Input bounds: u_j - b_j = 0 for components on a bound.
    if bounds is None:
        act_b = jnp.zeros((N * m,), bool)
        rb = jnp.zeros((N * m,), dtype)
    else:
        lower, upper = bounds
        at_lo, at_hi = (U <= lower).ravel(), (U >= upper).ravel()
        act_b = at_lo | at_hi
        if bounds_dot is None:
            rb = jnp.zeros((N * m,), dtype)
        else:
            lo_dot, hi_dot = (jnp.zeros_like(U) if b is None else jnp.broadcast_to(b, U.shape) for b in bounds_dot)
            rb = -jnp.where(at_lo, lo_dot.ravel(), jnp.where(at_hi, hi_dot.ravel(), 0.0))
    C = jnp.concatenate([A, jnp.eye(N * m, dtype=dtype)], axis=0)
    d = jnp.concatenate([act_c, act_b]).astype(dtype)
    r = jnp.concatenate([r2, rb])
    nc = C.shape[0]
    DC = d[:, None] * C
    KKT = jnp.block([[H, DC.T], [DC, jnp.diag(1.0 - d)]])
    rhs = -jnp.concatenate([r1, d * r])
    w = jnp.linalg.solve(KKT, rhs)
    du = w[: N * m]
    del vals, nc
    if has_p:
        _, X_dot = jax.jvp(lambda x, v, p: X_of(x, v, p), (x0, u, params), (x0_dot, du, params_dot))
        _, cost_dot = jax.jvp(lambda X, V, p: trajectory_cost(problem, X, V.reshape(N, m), p, t0),
                              (sol.X, u, params), (X_dot, du, params_dot))
    else:
        _, X_dot = jax.jvp(lambda x, v: X_of(x, v, params), (x0, u), (x0_dot, du))
        _, cost_dot = jax.jvp(lambda X, V: trajectory_cost(problem, X, V.reshape(N, m), params, t0),
                              (sol.X, u), (X_dot, du))
    return X_dot, du.reshape(N, m), cost_dot


def shift_multipliers(m: Multipliers) -> Multipliers:
    """Shift the running multipliers (or penalties) one stage, like the MPC plan (the last
    stage repeats); the final ones stay."""
    def sh(a):
        return jnp.concatenate([a[1:], a[-1:]], axis=0)

    return Multipliers(sh(m.inequality), sh(m.equality), m.final_inequality, m.final_equality)
