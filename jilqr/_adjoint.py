"""Gradients of a solve: implicit differentiation of the KKT conditions, or unrolling.

The problem  min_{X,U} sum_i l(x_i, u_i) + l_f(x_N)  s.t.  x_{i+1} = f(x_i, u_i), x_0 = x0
has the Lagrangian

    L = sum_i [l(x_i, u_i) + lam_{i+1}^T (f(x_i, u_i) - x_{i+1})] + l_f(x_N) + lam_0^T (x0 - x_0)

and first-order (KKT) conditions F(w, theta) = 0 in w = (X, U, lam), theta = (x0, params):
the costates lam_N = l_f,x, lam_i = l_x + f_x^T lam_{i+1}; stationarity
l_u + f_u^T lam_{i+1} = 0; the dynamics. The Jacobian dF/dw is the symmetric KKT matrix of
an equality-constrained QP whose Hessian is the Hessian of the Lagrangian, so

    dw/dtheta . theta_dot = -(dF/dw)^-1 (dF/dtheta . theta_dot)

is the solution of one time-varying LQR problem: exact second-order terms
H_i = d^2/dz^2 [l + lam_{i+1}^T f] (the dynamics Hessians contracted with the costate),
linear terms d/dtheta grad_z [l + lam_{i+1}^T f] . theta_dot, and the dynamics offsets
f_theta . theta_dot from x0_dot. One Riccati pass factors it (O(N) time and memory); the
tangent is one more backward and one forward sweep. The rule is written as a
`jax.custom_jvp`, so forward mode (`jax.jvp`, `jax.jacfwd`) works, and reverse mode
(`jax.grad`, `jax.vjp`) is its transpose, computed by JAX: the adjoint of the same LQR.
Nothing is stored per iLQR iteration.

With input bounds the active set is fixed at the solution: a component of u_i that sits on
its bound is held there (its tangent is the bound's tangent, so derivatives in `bounds`
come out too), and the recursion runs on the free block. Both the factorization and the
tangent sweep are `_riccati.sweep` with a masked symmetric solve (`KKTGains`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._options import Options
from ._problem import Problem, stage_times, trajectory_cost
from ._riccati import GainSolver, StageGains, free_block_gains, sweep
from ._solution import Solution


# ----------------------------------------------------------------------------- public choices


class AbstractAdjoint:
    """How `jilqr.solve` is differentiated. Subclasses are frozen, hashable dataclasses."""

    def solve(self, solve_fn: Callable, problem: Problem, x0, U0, params, options: Options,
              bounds=None, t0=0) -> Solution:
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class ImplicitAdjoint(AbstractAdjoint):
    """Differentiate the optimality (KKT) conditions at the returned (X, U) (the default).

    - Derivatives of `X`, `U` and `cost` with respect to `x0`, any floating leaf of
      `params` and the `bounds`, in reverse mode (`jax.grad`, `jax.vjp`) and forward mode
      (`jax.jvp`, `jax.jacfwd`), under `jax.jit` and `jax.vmap`.
    - With bounds, the active set is that of the returned U (components on a bound); it is
      held fixed, which is the derivative wherever the active set does not change under the
      perturbation (strict complementarity). An active component moves with its bound.
    - The derivative with respect to `U0` is zero: the optimum does not depend on where
      the iteration started.
    - `K`, `k`, `mu` and `history` carry zero derivatives; integer and boolean outputs
      none.
    - The derivative is exact for the true problem (exact Hessians of the Lagrangian, not
      Gauss-Newton). It costs one LQR factorization plus two sweeps, independent of the
      number of iterations the solve took.
    - A solve that did not converge still gets a derivative, and `status` says so: it is
      the derivative of the KKT-linearized solution map at the returned, non-stationary
      point, i.e. of the target of one exact Newton step on the KKT conditions from there,
      to first order in the KKT residual. See `jilqr.optimality` for that residual.
    - At a stationary point that is not a strict local minimum (some Q_uu of the exact
      Riccati recursion indefinite) the derivative is still the implicit-function one as
      long as every Q_uu is invertible. Where some Q_uu is singular the derivative does not
      exist and the returned derivatives are NaN (never a crash); `jilqr.optimality` tells
      which case holds.
    - Second-order derivatives (`jax.hessian`, grad of grad) raise `NotImplementedError`.
    """

    def solve(self, solve_fn, problem, x0, U0, params, options, bounds=None, t0=0):
        def primal(x0, U0, params, bounds, t0):
            return solve_fn(problem, x0, U0, params, options, bounds=bounds, t0=t0)

        return implicit_solution(primal, problem, x0, U0, params, bounds, t0)


@dataclasses.dataclass(frozen=True)
class UnrolledAdjoint(AbstractAdjoint):
    """Differentiate through the iterations (for comparison), with plain autodiff.

    The `lax.while_loop` becomes a `lax.scan` of exactly ``options.max_iterations``
    steps in which finished iterations pass the state through; memory grows with
    ``max_iterations``. Forward and reverse mode both work. The result is the derivative of
    the finite iteration, which approaches the implicit one as the iteration converges;
    the derivative with respect to `U0` is not exactly zero. Where a Cholesky factorization
    of the backward pass fails (m > 1, rejected iterations) the derivative may be NaN.
    With bounds (m = 1 only) it differentiates through the clipping; m > 1 with bounds
    raises `NotImplementedError`.
    """

    def solve(self, solve_fn, problem, x0, U0, params, options, bounds=None, t0=0):
        if problem.constrained:
            from ._ilqr import _UNROLLED_CONSTRAINED

            raise NotImplementedError(_UNROLLED_CONSTRAINED)
        if bounds is not None and U0.shape[-1] > 1:
            raise NotImplementedError(
                "jilqr: UnrolledAdjoint with bounds is supported for m = 1 only: with m > 1 the box QP "
                "of the backward pass is a lax.while_loop, which reverse-mode autodiff cannot unroll. "
                "Use ImplicitAdjoint (the default), which differentiates bounded solutions exactly."
            )
        return solve_fn(problem, x0, U0, params, options, fixed_iterations=True, bounds=bounds, t0=t0)


# ----------------------------------------------------------------------------- KKT factorization


def _mTv(A, v):  # A^T v
    return jnp.sum(A * v[:, None], axis=0)


class KKTFactor(NamedTuple):
    """The exact-Hessian Riccati factorization of the KKT system at (X, U).

    - `lam`: (N+1, n) costates lam_0 .. lam_N (lam_0 is d cost / d x0).
    - `F`: (N, n, n+m) = [f_x f_u]; `H`: (N, n+m, n+m) Hessians of l + lam_{i+1}^T f.
    - `K`: (N, m, n) gains of the free block (zero rows for active components).
    - `Q_u`: (N, m) stationarity residual l_u + f_u^T lam_{i+1}.
    - `free`: (N, m) bool, components not on a bound.
    - `min_eig`: (N,) smallest eigenvalue of each free block of Q_uu; `invertible`: (N,) bool.
    """

    lam: jax.Array
    F: jax.Array
    H: jax.Array
    K: jax.Array
    Q_u: jax.Array
    free: jax.Array
    min_eig: jax.Array
    invertible: jax.Array


def _lagrangian_stage(problem: Problem, n: int):
    """(z, lam_next, t, params) -> l(x, u, t) + lam_next^T f(x, u, t), z = (x, u)."""

    def h(z, lam_next, t, params):
        x, u = z[:n], z[n:]
        return problem.l(x, u, t, params) + jnp.sum(lam_next * problem.f(x, u, t, params))

    return h


class KKTGains(GainSolver):
    """Gains of the KKT system: Q_uu may be indefinite (a saddle point still has an
    implicit derivative), the components ``~free`` are held at ``k_fixed``. Per-stage
    inputs (free, k_fixed); aux (smallest free eigenvalue, invertible). A numerically
    singular free block gives NaN gains, so that derivatives which do not exist come out
    NaN."""

    def __call__(self, Q_uu, Q_u, Q_ux, xs, carry):
        free, k_fixed = xs
        m = Q_uu.shape[0]
        eps = jnp.finfo(Q_uu.dtype).eps
        if m == 1:
            s = Q_uu[0, 0]
            ok = (jnp.abs(s) > 0) | ~free[0]
            inv = jnp.where(ok, 1.0 / jnp.where(s == 0, 1.0, s), jnp.nan)
            k = jnp.where(free, -Q_u * inv, k_fixed)
            K = jnp.where(free[:, None], -Q_ux * inv, 0.0)
            min_eig = jnp.where(free[0], s, jnp.inf)
            return StageGains(k=k, K=K, ok=ok, aux=(min_eig, ok))
        # The fixed diagonal is filled above the spectral radius of the free block, so the
        # smallest eigenvalue of the masked matrix is the free block's.
        S = 0.5 * (Q_uu + Q_uu.T)
        fill = 1.0 + jnp.sum(jnp.abs(S))
        found = {}

        def factor(Sm):
            w, V = jnp.linalg.eigh(Sm)
            ok = jnp.all(jnp.isfinite(w)) & (jnp.min(jnp.abs(w)) > 1e3 * eps * jnp.max(jnp.abs(w)))
            inv_w = jnp.where(ok, 1.0 / jnp.where(w == 0, 1.0, w), jnp.nan)
            found["w"] = w
            Vs = V * inv_w[None, :]

            def solve(B):
                return jnp.tensordot(Vs, jnp.tensordot(V.T, B, axes=1), axes=1)

            return solve, ok

        k, K, ok = free_block_gains(S, Q_u, Q_ux, free, k_fixed, factor, fill=fill)
        min_eig = jnp.where(jnp.any(free), found["w"][0], jnp.inf)
        return StageGains(k=k, K=K, ok=ok, aux=(min_eig, ok))


def active_set(U, bounds):
    """(N, m) bool: components of U on a bound (the forward pass clips exactly onto them)."""
    if bounds is None:
        return jnp.zeros(U.shape, bool)
    lower, upper = bounds
    return (U <= lower) | (U >= upper)


def _stage_derivatives(problem: Problem, X, U, params, T):
    n = X.shape[-1]
    Z = jnp.concatenate([X[:-1], U], axis=1)
    F = jax.vmap(jax.jacfwd(lambda z, t, p: problem.f(z[:n], z[n:], t, p)), in_axes=(0, 0, None))(Z, T, params)
    l_z = jax.vmap(jax.grad(lambda z, t, p: problem.l(z[:n], z[n:], t, p)), in_axes=(0, 0, None))(Z, T, params)
    return Z, F, l_z


def _final(problem: Problem, T):
    """x, params -> final cost at t = T[-1] + 1."""
    return lambda x, p: problem.lf(x, T[-1] + 1, p)


def kkt_factor(problem: Problem, X, U, params, bounds=None, t0=0) -> KKTFactor:
    """Costates and the exact-Hessian Riccati factorization at (X, U), with the active set
    of `bounds` held fixed. Traceable."""
    N, m = U.shape
    n = X.shape[-1]
    T = stage_times(t0, N)
    Z, F, l_z = _stage_derivatives(problem, X, U, params, T)
    lf_x = jax.grad(_final(problem, T))(X[-1], params)
    lf_xx = jax.hessian(_final(problem, T))(X[-1], params)

    def costate(lam_next, inputs):
        F_i, lz = inputs
        return lz[:n] + _mTv(F_i[:, :n], lam_next), lam_next

    lam_0, lam_next = jax.lax.scan(costate, lf_x, (F, l_z), reverse=True)
    lam = jnp.concatenate([lam_0[None], lam_next], axis=0)
    Q_u = l_z[:, n:] + jax.vmap(_mTv)(F[:, :, n:], lam_next)

    h = _lagrangian_stage(problem, n)
    H = jax.vmap(jax.hessian(h), in_axes=(0, 0, 0, None))(Z, lam_next, T, params)
    free = ~active_set(U, bounds)
    r = sweep(F, jnp.zeros_like(l_z), H, jnp.zeros_like(lf_x), lf_xx, KKTGains(),
              solver_xs=(free, jnp.zeros_like(U)))
    min_eig, invertible = r.aux
    return KKTFactor(lam, F, H, r.K, Q_u, free, min_eig, invertible)


class Optimality(NamedTuple):
    """First- and second-order optimality of a trajectory, from `jilqr.optimality`.

    - `stationarity`: the KKT residual: max_i of |l_u + f_u^T lam_{i+1}| over free
      components and, with bounds, of the wrong-signed multiplier over active ones (0 at a
      KKT point of the box problem; the dynamics residual is 0 for every rollout).
    - `min_eigenvalue`: smallest eigenvalue of the exact-Hessian Q_uu (free blocks) over
      the horizon.
    - `local_minimum`: every Q_uu positive definite: with zero stationarity, a strict local
      minimum (second-order sufficient condition, with strict complementarity).
    - `invertible`: every Q_uu invertible: the implicit derivative exists (else NaN).
    - `costate`: (N+1, n) lam_0 .. lam_N; lam_0 is the gradient of the cost in x0.
    """

    stationarity: jax.Array
    min_eigenvalue: jax.Array
    local_minimum: jax.Array
    invertible: jax.Array
    costate: jax.Array


def projected_gradient(U, Q_u, bounds):
    """The box-projected gradient: Q_u on free components; on a lower (upper) bound only the
    part that points into the box, min(Q_u, 0) (max(Q_u, 0))."""
    if bounds is None:
        return Q_u
    lower, upper = bounds
    at_lower, at_upper = U <= lower, U >= upper
    return jnp.where(at_lower, jnp.minimum(Q_u, 0.0), jnp.where(at_upper, jnp.maximum(Q_u, 0.0), Q_u))


@functools.partial(jax.jit, static_argnames=("problem",))
def optimality(problem: Problem, X, U, params=None, bounds=None, t0=0) -> Optimality:
    """Check the KKT conditions that `ImplicitAdjoint` differentiates, at X (N+1, n),
    U (N, m), optionally for the box problem with `bounds` (lower, upper). Traceable and
    vmappable."""
    U = jnp.asarray(U)
    if bounds is not None:
        bounds = tuple(jnp.broadcast_to(jnp.asarray(b, U.dtype), U.shape) for b in bounds)
    fac = kkt_factor(problem, jnp.asarray(X), U, params, bounds, t0)
    return Optimality(
        stationarity=jnp.max(jnp.abs(projected_gradient(U, fac.Q_u, bounds))),
        min_eigenvalue=jnp.min(fac.min_eig),
        local_minimum=jnp.all(fac.min_eig > 0) & jnp.all(fac.invertible),
        invertible=jnp.all(fac.invertible),
        costate=fac.lam,
    )


# ----------------------------------------------------------------------------- the tangent


def _linear_terms(problem: Problem, X, U, lam, params, params_dot, T):
    """d/dtheta of grad_z (l + lam^T f) and of f along the horizon, and of grad l_f, in the
    direction params_dot: (N, n+m), (N, n), (n,)."""
    n = X.shape[-1]
    h = _lagrangian_stage(problem, n)
    Z = jnp.concatenate([X[:-1], U], axis=1)

    def stages(p):
        g = jax.vmap(jax.grad(h), in_axes=(0, 0, 0, None))(Z, lam[1:], T, p)
        f = jax.vmap(problem.f, in_axes=(0, 0, 0, None))(X[:-1], U, T, p)
        gf = jax.grad(_final(problem, T))(X[-1], p)
        return g, f, gf

    _, (q, c, q_f) = jax.jvp(stages, (params,), (params_dot,))
    return q, c, q_f


def _has_float_leaves(tree) -> bool:
    return any(jnp.issubdtype(jnp.result_type(x), jnp.inexact) for x in jax.tree_util.tree_leaves(tree))


def _bound_tangent(U, bounds, bounds_dot):
    """Tangent of the active components: the tangent of the bound they sit on."""
    if bounds is None:
        return jnp.zeros_like(U)
    lower, upper = bounds
    if bounds_dot is None:
        return jnp.zeros_like(U)
    lo_dot, hi_dot = (jnp.zeros_like(U) if b is None else jnp.broadcast_to(b, U.shape) for b in bounds_dot)
    return jnp.where(U <= lower, lo_dot, jnp.where(U >= upper, hi_dot, 0.0))


@functools.partial(jax.jit, static_argnames=("problem",))
def solution_tangent(problem: Problem, X, U, params, x0_dot, params_dot, bounds=None, bounds_dot=None, t0=0):
    """Tangent (X_dot, U_dot, cost_dot) of the KKT solution at (X, U) in the direction
    (x0_dot, params_dot, bounds_dot): dw = -(dF/dw)^-1 dF/dtheta of the module docstring,
    as one more Riccati sweep (the same `_riccati.sweep` as the factorization, now with the
    linear terms and offsets of the direction) and one forward sweep."""
    N, m = U.shape
    n = X.shape[-1]
    fac = kkt_factor(problem, X, U, params, bounds, t0)
    T = stage_times(t0, N)
    if _has_float_leaves(params):
        q, c, q_f = _linear_terms(problem, X, U, fac.lam, params, params_dot, T)
    else:
        q = jnp.zeros((N, n + m), X.dtype)
        c = jnp.zeros((N, n), X.dtype)
        q_f = jnp.zeros((n,), X.dtype)
    u_fixed = _bound_tangent(U, bounds, bounds_dot)
    lf_xx = jax.hessian(_final(problem, T))(X[-1], params)
    r = sweep(fac.F, q, fac.H, q_f, lf_xx, KKTGains(), solver_xs=(fac.free, u_fixed), c=c)

    def forward(x, inputs):
        F_i, K, k_i, c_i = inputs
        u = jnp.sum(K * x[None, :], axis=1) + k_i
        return jnp.sum(F_i * jnp.concatenate([x, u])[None, :], axis=1) + c_i, (x, u)

    x_last, (X_dot, U_dot) = jax.lax.scan(forward, x0_dot, (fac.F, r.K, r.k, c))
    X_dot = jnp.concatenate([X_dot, x_last[None]], axis=0)
    _, cost_dot = jax.jvp(
        lambda X, U, p: trajectory_cost(problem, X, U, p, t0), (X, U, params), (X_dot, U_dot, params_dot)
    )
    return X_dot, U_dot, cost_dot


# ----------------------------------------------------------------------------- custom_jvp


def _zero_tangent(x):
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, jax.dtypes.float0)


_SECOND_ORDER = (
    "jilqr: second-order derivatives (jax.hessian, grad of grad, jvp of grad) through a solve "
    "with ImplicitAdjoint are not supported. UnrolledAdjoint differentiates the finite iteration "
    "with plain autodiff instead."
)


@jax.custom_jvp
def _first_order_only(x):
    return x


@_first_order_only.defjvp
def _first_order_only_jvp(primals, tangents):
    raise NotImplementedError(_SECOND_ORDER)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def implicit_solution(primal: Callable, problem: Problem, x0, warm, params, bounds=None, t0=0) -> Solution:
    """``primal(x0, warm, params, bounds, t0) -> Solution``, differentiated implicitly in x0,
    params and bounds (`t0`, the first stage's index, is an integer).

    `warm` (where the iteration starts: U0, or a warm-start plan) gets zero derivatives.
    The returned solution must start at x0 (``X[0] == x0``).
    """
    return primal(x0, warm, params, bounds, t0)


@implicit_solution.defjvp
def _implicit_solution_jvp(primal, problem, primals, tangents):
    x0, warm, params, bounds, t0 = primals
    x0_dot, _, params_dot, bounds_dot, _ = tangents
    # The primal solve runs on undifferentiated values. Should an outer transformation
    # differentiate them once more (second order), `_first_order_only` sees a tangent and
    # raises, instead of differentiating the while loop or mixing rules silently.
    marked = jax.tree.map(
        lambda v: _first_order_only(v) if jnp.issubdtype(jnp.result_type(v), jnp.inexact) else v,
        (x0, warm, params, bounds, t0),
    )
    sol = primal(*marked)
    if problem.constrained:  # dense KKT solve with the active constraints (jilqr/_constrained.py)
        from ._constrained import constrained_tangent

        X_dot, U_dot, cost_dot = constrained_tangent(problem, sol, x0, params, x0_dot, params_dot, bounds,
                                                     bounds_dot, t0)
    else:
        X_dot, U_dot, cost_dot = solution_tangent(problem, sol.X, sol.U, params, x0_dot, params_dot, bounds,
                                                  bounds_dot, t0)
    sol_dot = jax.tree.map(_zero_tangent, sol)._replace(X=X_dot, U=U_dot, cost=cost_dot)
    return sol, sol_dot
