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
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._options import Options
from ._problem import Problem, trajectory_cost
from ._solution import Solution


# ----------------------------------------------------------------------------- public choices


class AbstractAdjoint:
    """How `jilqr.solve` is differentiated. Subclasses are frozen, hashable dataclasses."""

    def solve(self, solve_fn: Callable, problem: Problem, x0, U0, params, options: Options) -> Solution:
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class ImplicitAdjoint(AbstractAdjoint):
    """Differentiate the optimality (KKT) conditions at the returned (X, U) (the default).

    - Derivatives of `X`, `U` and `cost` with respect to `x0` and any floating leaf of
      `params`, in reverse mode (`jax.grad`, `jax.vjp`) and forward mode (`jax.jvp`,
      `jax.jacfwd`), under `jax.jit` and `jax.vmap`.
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

    def solve(self, solve_fn, problem, x0, U0, params, options):
        def primal(x0, U0, params):
            return solve_fn(problem, x0, U0, params, options)

        return implicit_solution(primal, problem, x0, U0, params)


@dataclasses.dataclass(frozen=True)
class UnrolledAdjoint(AbstractAdjoint):
    """Differentiate through the iterations (for comparison), with plain autodiff.

    The `lax.while_loop` becomes a `lax.scan` of exactly ``options.max_iterations``
    steps in which finished iterations pass the state through; memory grows with
    ``max_iterations``. Forward and reverse mode both work. The result is the derivative of
    the finite iteration, which approaches the implicit one as the iteration converges;
    the derivative with respect to `U0` is not exactly zero. Where a Cholesky factorization
    of the backward pass fails (m > 1, rejected iterations) the derivative may be NaN.
    """

    def solve(self, solve_fn, problem, x0, U0, params, options):
        return solve_fn(problem, x0, U0, params, options, fixed_iterations=True)


# ----------------------------------------------------------------------------- KKT factorization


def _mv(A, v):  # A v
    return jnp.sum(A * v[None, :], axis=1)


def _mTv(A, v):  # A^T v
    return jnp.sum(A * v[:, None], axis=0)


def _mTm(A, B):  # A^T B
    return jnp.sum(A[:, :, None] * B[:, None, :], axis=0)


class KKTFactor(NamedTuple):
    """The exact-Hessian Riccati factorization of the KKT system at (X, U).

    - `lam`: (N+1, n) costates lam_0 .. lam_N (lam_0 is d cost / d x0).
    - `f_x`: (N, n, n), `f_u`: (N, n, m).
    - `K`: (N, m, n) gains, `Quu_inv`: (N, m, m) inverses of Q_uu.
    - `P`: (N+1, n, n) value Hessians P_0 .. P_N.
    - `Q_u`: (N, m) stationarity residual l_u + f_u^T lam_{i+1}.
    - `min_eig`: (N,) smallest eigenvalue of each Q_uu; `invertible`: (N,) bool.
    """

    lam: jax.Array
    f_x: jax.Array
    f_u: jax.Array
    K: jax.Array
    Quu_inv: jax.Array
    P: jax.Array
    Q_u: jax.Array
    min_eig: jax.Array
    invertible: jax.Array


def _lagrangian_stage(problem: Problem, n: int):
    """(z, lam_next, params) -> l(x, u) + lam_next^T f(x, u), z = (x, u)."""

    def h(z, lam_next, params):
        x, u = z[:n], z[n:]
        return problem.running_cost(x, u, params) + jnp.sum(lam_next * problem.dynamics(x, u, params))

    return h


def _inverse_sym(S):
    """Inverse of a small symmetric (m, m) S, which may be indefinite.

    Returns (inverse, smallest eigenvalue, invertible); a numerically singular S gives a
    NaN inverse, so that derivatives which do not exist come out NaN.
    """
    m = S.shape[0]
    eps = jnp.finfo(S.dtype).eps
    if m == 1:
        s = S[0, 0]
        ok = jnp.abs(s) > 0
        inv = jnp.where(ok, 1.0 / jnp.where(ok, s, 1.0), jnp.nan)
        return inv.reshape(1, 1), s, ok
    w, V = jnp.linalg.eigh(S)
    ok = jnp.all(jnp.isfinite(w)) & (jnp.min(jnp.abs(w)) > 1e3 * eps * jnp.max(jnp.abs(w)))
    inv_w = jnp.where(ok, 1.0 / jnp.where(w == 0, 1.0, w), jnp.nan)
    return (V * inv_w[None, :]) @ V.T, w[0], ok


def kkt_factor(problem: Problem, X, U, params) -> KKTFactor:
    """Costates and the exact-Hessian Riccati factorization at (X, U). Traceable."""
    N, m = U.shape
    n = X.shape[-1]
    xs = X[:-1]
    f_x, f_u = jax.vmap(jax.jacfwd(problem.dynamics, argnums=(0, 1)), in_axes=(0, 0, None))(xs, U, params)
    l_x, l_u = jax.vmap(jax.grad(problem.running_cost, argnums=(0, 1)), in_axes=(0, 0, None))(xs, U, params)
    lf_x = jax.grad(problem.final_cost)(X[-1], params)
    lf_xx = jax.hessian(problem.final_cost)(X[-1], params)

    def costate(lam_next, inputs):
        fx, lx = inputs
        return lx + _mTv(fx, lam_next), lam_next

    lam_0, lam_next = jax.lax.scan(costate, lf_x, (f_x, l_x), reverse=True)
    lam = jnp.concatenate([lam_0[None], lam_next], axis=0)
    Q_u = l_u + jax.vmap(_mTv)(f_u, lam_next)

    h = _lagrangian_stage(problem, n)
    Z = jnp.concatenate([xs, U], axis=1)
    H = jax.vmap(jax.hessian(h), in_axes=(0, 0, None))(Z, lam_next, params)

    def riccati(P_next, inputs):
        A, B, H_i = inputs
        PA = _mTm(P_next, A)  # P symmetric: P A
        PB = _mTm(P_next, B)
        Qxx = H_i[:n, :n] + _mTm(A, PA)
        Quu = H_i[n:, n:] + _mTm(B, PB)
        Qux = H_i[n:, :n] + _mTm(B, PA)
        Quu = 0.5 * (Quu + Quu.T)
        Quu_inv, min_eig, ok = _inverse_sym(Quu)
        K = -_mTm(Quu_inv, Qux)  # Quu_inv symmetric
        P = Qxx + _mTm(Qux, K)
        P = 0.5 * (P + P.T)
        return P, (K, Quu_inv, P_next, min_eig, ok)

    P_0, (K, Quu_inv, P_next, min_eig, ok) = jax.lax.scan(riccati, lf_xx, (f_x, f_u, H), reverse=True)
    P = jnp.concatenate([P_0[None], P_next], axis=0)
    return KKTFactor(lam, f_x, f_u, K, Quu_inv, P, Q_u, min_eig, ok)


class Optimality(NamedTuple):
    """First- and second-order optimality of a trajectory, from `jilqr.optimality`.

    - `stationarity`: max_i |l_u + f_u^T lam_{i+1}|, the KKT residual (0 at a stationary
      point; the dynamics residual is 0 for every rollout).
    - `min_eigenvalue`: smallest eigenvalue of the exact-Hessian Q_uu over the horizon.
    - `local_minimum`: every Q_uu positive definite: with zero stationarity, a strict local
      minimum (second-order sufficient condition).
    - `invertible`: every Q_uu invertible: the implicit derivative exists (else NaN).
    - `costate`: (N+1, n) lam_0 .. lam_N; lam_0 is the gradient of the cost in x0.
    """

    stationarity: jax.Array
    min_eigenvalue: jax.Array
    local_minimum: jax.Array
    invertible: jax.Array
    costate: jax.Array


@functools.partial(jax.jit, static_argnames=("problem",))
def optimality(problem: Problem, X, U, params=None) -> Optimality:
    """Check the KKT conditions that `ImplicitAdjoint` differentiates, at X (N+1, n),
    U (N, m). Traceable and vmappable."""
    fac = kkt_factor(problem, jnp.asarray(X), jnp.asarray(U), params)
    return Optimality(
        stationarity=jnp.max(jnp.abs(fac.Q_u)),
        min_eigenvalue=jnp.min(fac.min_eig),
        local_minimum=jnp.all(fac.min_eig > 0) & jnp.all(fac.invertible),
        invertible=jnp.all(fac.invertible),
        costate=fac.lam,
    )


# ----------------------------------------------------------------------------- the tangent


def _linear_terms(problem: Problem, X, U, lam, params, params_dot):
    """d/dtheta of grad_z (l + lam^T f) and of f along the horizon, and of grad l_f, in the
    direction params_dot: (N, n+m), (N, n), (n,)."""
    n = X.shape[-1]
    h = _lagrangian_stage(problem, n)
    Z = jnp.concatenate([X[:-1], U], axis=1)

    def stages(p):
        g = jax.vmap(jax.grad(h), in_axes=(0, 0, None))(Z, lam[1:], p)
        f = jax.vmap(problem.dynamics, in_axes=(0, 0, None))(X[:-1], U, p)
        gf = jax.grad(problem.final_cost)(X[-1], p)
        return g, f, gf

    _, (q, c, q_f) = jax.jvp(stages, (params,), (params_dot,))
    return q, c, q_f


def _has_float_leaves(tree) -> bool:
    return any(jnp.issubdtype(jnp.result_type(x), jnp.inexact) for x in jax.tree_util.tree_leaves(tree))


@functools.partial(jax.jit, static_argnames=("problem",))
def solution_tangent(problem: Problem, X, U, params, x0_dot, params_dot):
    """Tangent (X_dot, U_dot, cost_dot) of the KKT solution at (X, U) in the direction
    (x0_dot, params_dot): eq. dw = -(dF/dw)^-1 dF/dtheta of the module docstring."""
    N, m = U.shape
    n = X.shape[-1]
    fac = kkt_factor(problem, X, U, params)
    if _has_float_leaves(params):
        q, c, q_f = _linear_terms(problem, X, U, fac.lam, params, params_dot)
    else:
        q = jnp.zeros((N, n + m), X.dtype)
        c = jnp.zeros((N, n), X.dtype)
        q_f = jnp.zeros((n,), X.dtype)

    def backward(p_next, inputs):
        A, B, K, Quu_inv, P_next, q_i, c_i = inputs
        s = p_next + _mv(P_next, c_i)
        Q_x = q_i[:n] + _mTv(A, s)
        Q_u = q_i[n:] + _mTv(B, s)
        k = -_mv(Quu_inv, Q_u)
        return Q_x + _mTv(K, Q_u), k  # p = Q_x + K^T Q_u (as k = -Q_uu^-1 Q_u)

    _, k = jax.lax.scan(backward, q_f, (fac.f_x, fac.f_u, fac.K, fac.Quu_inv, fac.P[1:], q, c), reverse=True)

    def forward(x, inputs):
        A, B, K, k_i, c_i = inputs
        u = _mv(K, x) + k_i
        return _mv(A, x) + _mv(B, u) + c_i, (x, u)

    x_last, (X_dot, U_dot) = jax.lax.scan(forward, x0_dot, (fac.f_x, fac.f_u, fac.K, k, c))
    X_dot = jnp.concatenate([X_dot, x_last[None]], axis=0)
    _, cost_dot = jax.jvp(
        lambda X, U, p: trajectory_cost(problem, X, U, p), (X, U, params), (X_dot, U_dot, params_dot)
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
def implicit_solution(primal: Callable, problem: Problem, x0, warm, params) -> Solution:
    """``primal(x0, warm, params) -> Solution``, differentiated implicitly in x0 and params.

    `warm` (where the iteration starts: U0, or a warm-start plan) gets zero derivatives.
    The returned solution must start at x0 (``X[0] == x0``).
    """
    return primal(x0, warm, params)


@implicit_solution.defjvp
def _implicit_solution_jvp(primal, problem, primals, tangents):
    x0, warm, params = primals
    x0_dot, _, params_dot = tangents
    # The primal solve runs on undifferentiated values. Should an outer transformation
    # differentiate them once more (second order), `_first_order_only` sees a tangent and
    # raises, instead of differentiating the while loop or mixing rules silently.
    marked = jax.tree.map(
        lambda v: _first_order_only(v) if jnp.issubdtype(jnp.result_type(v), jnp.inexact) else v,
        (x0, warm, params),
    )
    sol = primal(*marked)
    X_dot, U_dot, cost_dot = solution_tangent(problem, sol.X, sol.U, params, x0_dot, params_dot)
    sol_dot = jax.tree.map(_zero_tangent, sol)._replace(X=X_dot, U=U_dot, cost=cost_dot)
    return sol, sol_dot
