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
tangent sweep are `_riccati.backward_sweep` with a masked symmetric solve (`KKTGains`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._options import Options
from ._problem import Problem
from ._solution import Solution


class AbstractAdjoint:
    """How `jilqr.solve` is differentiated (the `adjoint=` argument).

    Subclasses are frozen, hashable dataclasses: `ImplicitAdjoint` (the default) and
    `UnrolledAdjoint`. A subclass implements `solve`.
    """

    def solve(self, solve_fn: Callable, tangent: Callable, problem: Problem, x0, U0, params,
              options: Options, bounds=None, t0=0) -> Solution:
        """Run the solve so that JAX differentiates it this adjoint's way.

        Args:
            solve_fn: The jitted solve,
                ``solve_fn(problem, x0, U0, params, options, *, fixed_iterations, bounds, t0)``.
            tangent: The implicit tangent of its solution, ``tangent(problem, sol, x0,
                params, x0_dot, params_dot, bounds, bounds_dot, t0) -> (X_dot, U_dot,
                cost_dot)`` (chosen once per problem by `jilqr._solve`).
            problem: The `Problem`.
            x0: (n,) initial state.
            U0: (N, m) initial inputs.
            params: The problem's parameters (a pytree).
            options: The solver's `Options`.
            bounds: ``None`` or normalized ``(lower, upper)`` input bounds.
            t0: The first stage's index (time-varying problems).

        Returns:
            The `Solution`, with this adjoint's derivative rule.

        Raises:
            NotImplementedError: In the base class, and where a subclass does not support
                the case (see `UnrolledAdjoint`).
        """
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

    It has no fields: ``jilqr.solve(..., adjoint=jilqr.ImplicitAdjoint())``.
    """

    def solve(self, solve_fn, tangent, problem, x0, U0, params, options, bounds=None, t0=0):
        def primal(x0, U0, params, bounds, t0):
            return solve_fn(problem, x0, U0, params, options, bounds=bounds, t0=t0)

        return implicit_solution(primal, tangent, problem, x0, U0, params, bounds, t0)


@dataclasses.dataclass(frozen=True)
class UnrolledAdjoint(AbstractAdjoint):
    """Differentiate through the iterations (for comparison), with plain autodiff.

    The `lax.while_loop` becomes a `lax.scan` of exactly ``options.max_iterations``
    steps in which finished iterations pass the state through; memory grows with
    ``max_iterations``. Forward and reverse mode both work. The result is the derivative of
    the finite iteration, which approaches the implicit one as the iteration converges;
    the derivative with respect to `U0` is not exactly zero. Where a Cholesky factorization
    of the backward pass fails (m > 1, rejected iterations) the derivative may be NaN.
    With bounds (m = 1 only) it differentiates through the clipping.

    It has no fields: ``jilqr.solve(..., adjoint=jilqr.UnrolledAdjoint())``. Solves of
    m > 1 with bounds, and constrained problems, raise `NotImplementedError`.
    """

    def solve(self, solve_fn, tangent, problem, x0, U0, params, options, bounds=None, t0=0):
        if bounds is not None and U0.shape[-1] > 1:
            raise NotImplementedError(
                "jilqr: UnrolledAdjoint with bounds is supported for m = 1 only: with m > 1 the box QP "
                "of the backward pass is a lax.while_loop, which reverse-mode autodiff cannot unroll. "
                "Use ImplicitAdjoint (the default), which differentiates bounded solutions exactly."
            )
        return solve_fn(problem, x0, U0, params, options, fixed_iterations=True, bounds=bounds, t0=t0)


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


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _first_order_only(primal: Callable, args):
    """``primal(*args)``, which must not be differentiated (second order raises).

    It is also why a solve and its gradient share one compiled primal program. The JVP rule
    below is traced with its primals known (`jax.linearize`); a `custom_jvp` call whose
    inputs are all known is evaluated as it is, whereas a bare ``jax.jit`` call is partially
    evaluated, traced anew and compiled a second time."""
    return primal(*args)


@_first_order_only.defjvp
def _first_order_only_jvp(primal, primals, tangents):
    raise NotImplementedError(_SECOND_ORDER)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2))
def implicit_solution(primal: Callable, tangent: Callable, problem: Problem, x0, warm, params, bounds=None,
                      t0=0) -> Solution:
    """A solve differentiated implicitly in x0, params and bounds.

    The caller chooses the tangent rule, as optimistix's adjoints receive the rewrite
    function.

    Args:
        primal: ``primal(x0, warm, params, bounds, t0) -> Solution``; the returned solution
            must start at x0 (``X[0] == x0``).
        tangent: ``tangent(problem, sol, x0, params, x0_dot, params_dot, bounds,
            bounds_dot, t0)``, which returns (X_dot, U_dot, cost_dot) of the solution `sol`
            (`jilqr._kkt`).
        problem: The `Problem`.
        x0: (n,) initial state.
        warm: Where the iteration starts (U0, or a warm-start plan): zero derivatives.
        params: The problem's parameters.
        bounds: ``None`` or ``(lower, upper)``.
        t0: The first stage's index, an integer (no derivative).

    Returns:
        ``primal(x0, warm, params, bounds, t0)``, whose JVP is `tangent`'s.

    Raises:
        NotImplementedError: When differentiated twice (second order).
    """
    return primal(x0, warm, params, bounds, t0)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _tangent_program(tangent: Callable, problem: Problem, sol, x0, params, x0_dot, params_dot, bounds, bounds_dot,
                     t0):
    """``tangent(problem, sol, ...)`` as one jitted program. Under an outer `jax.jit` it is
    inlined; in an eager `jax.grad` or `jax.jvp` it is what keeps the tangent rule from running
    op by op (a constrained tangent's dense KKT assembly, a manifold's charts), each operation
    compiled on its own: one program instead of a few hundred (docs/design.md)."""
    return tangent(problem, sol, x0, params, x0_dot, params_dot, bounds, bounds_dot, t0)


@implicit_solution.defjvp
def _implicit_solution_jvp(primal, tangent, problem, primals, tangents):
    x0, warm, params, bounds, t0 = primals
    x0_dot, _, params_dot, bounds_dot, _ = tangents
    # The primal solve runs on undifferentiated values. Should an outer transformation
    # differentiate them once more (second order), `_first_order_only` sees a tangent and
    # raises, instead of differentiating the while loop or mixing rules silently.
    sol = _first_order_only(primal, (x0, warm, params, bounds, t0))
    X_dot, U_dot, cost_dot = _tangent_program(tangent, problem, sol, x0, params, x0_dot, params_dot, bounds,
                                              bounds_dot, t0)
    sol_dot = jax.tree.map(_zero_tangent, sol)._replace(X=X_dot, U=U_dot, cost=cost_dot)
    return sol, sol_dot
