"""Multiple shooting (``Options(shooting="multiple")``): iterates with gaps between intervals.

An iterate (X, U) of horizon N has the gaps ``c_i = difference(X[i+1], f(X[i], U[i]))``
(i = 0 .. N-1; prediction minus node, in the tangent space at X[i+1] on a state manifold).
A rollout has no gaps; a state trajectory from a planner or an interpolation has. The
linearized dynamics around such an iterate are affine, ``dx_{i+1} = A_i dx_i + B_i du_i + c_i``,
which the Riccati stage takes as its affine term (`_riccati.stage`'s `c`). The forward pass
closes every gap by the factor (1 - alpha) (`_line_search.forward_pass`), as Crocoddyl's FDDP
does (Mastalli et al., ICRA 2020), so an accepted alpha = 1 makes the iterate a rollout.
The interior point moves the nodes by the linear step instead while its gaps exceed its
tolerance (`node_step`, `jilqr._interior_point`).

With gaps, the expected reduction of a step alpha comes from the local model itself: along
the step, the linearized deviations are ``alpha * dz*`` with dz* the model's full step from
dx_0 = 0 (k, K and the gaps all scale with alpha), so the model's cost change is
``alpha * g + alpha**2 / 2 * h`` with ``g = sum l_z . dz*`` and ``h = sum dz*^T l_zz dz*``
(`model_change`). It is exact on linear-quadratic problems. Without gaps the iteration uses
the backward pass's own terms (eq. 9), so a gap-free iterate behaves as single shooting.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._derivatives import Derivatives
from ._problem import Problem, stage_times, trajectory_cost


def gaps(problem: Problem, X, U, params, t0=0):
    """The (N, n) gaps ``difference(X[i+1], f(X[i], U[i]))`` of an iterate (n the tangent size).

    Args:
        problem: A `jilqr.Problem`.
        X: (N+1, n) states.
        U: (N, m) inputs.
        params: The problem's parameters.
        t0: The absolute index of the first stage.

    Returns:
        The (N, n) gaps; zero for a rollout.
    """
    T = stage_times(t0, U.shape[0])
    pred = jax.vmap(lambda x, u, t: problem.f(x, u, t, params))(X[:-1], U, T)
    return jax.vmap(problem.difference)(X[1:], pred)


def start_gaps(problem: Problem, X, U, params, t0, ok):
    """The gaps of a starting iterate, and `ok` and-ed with their being finite; zero gaps
    where the start is not ok (nothing then runs, and the outputs stay finite).

    Args:
        problem, X, U, params, t0: As `gaps`.
        ok: () bool, the start's other checks (a finite cost and states).

    Returns:
        ``(gaps (N, n), ok)``.
    """
    c = gaps(problem, X, U, params, t0)
    ok = ok & jnp.all(jnp.isfinite(c))
    return jnp.where(ok, c, 0.0), ok


def largest_gap(c):
    """The largest gap ``max_i ||c_i||_inf`` (0 for an empty or gap-free iterate)."""
    return jnp.max(jnp.abs(c)) if c.size else jnp.zeros((), c.dtype)


def model_change(d: Derivatives, K, k, c):
    """The local model's cost change along a full step (alpha = 1) from an iterate with gaps.

    The model's deviations: ``dx_0 = 0``, ``du_i = k_i + K_i dx_i``,
    ``dx_{i+1} = f_x dx_i + f_u du_i + c_i``; the change of a step alpha is
    ``alpha * g + alpha**2 / 2 * h`` (module docstring).

    Args:
        d: The `Derivatives` at the iterate.
        K: (N, m, n) feedback gains.
        k: (N, m) feedforward terms.
        c: (N, n) gaps.

    Returns:
        ``(g, h)``: the linear and quadratic coefficients.
    """
    n = d.n
    dtype = d.f_z.dtype

    def step(carry, inputs):
        dx, g, h = carry
        f_z, l_z, l_zz, K_i, k_i, c_i = inputs
        du = k_i + jnp.sum(K_i * dx[None, :], axis=1)
        dz = jnp.concatenate([dx, du])
        g = g + jnp.sum(l_z * dz)
        h = h + jnp.sum(dz[:, None] * l_zz * dz[None, :])
        return (jnp.sum(f_z * dz[None, :], axis=1) + c_i, g, h), None

    zero = jnp.zeros((), dtype)
    (dx, g, h), _ = jax.lax.scan(step, (jnp.zeros((n,), dtype), zero, zero), (d.f_z, d.l_z, d.l_zz, K, k, c))
    return g + jnp.sum(d.lf_x * dx), h + jnp.sum(dx[:, None] * d.lf_xx * dx[None, :])


def node_step(problem: Problem, X, U, dz, dx_N, params, t0=0):
    """Every node moved by the linear model's step, the gaps recomputed: the full-space
    Newton step that an NLP solver takes on the multiple-shooting transcription (the new gaps
    are (1 - alpha) c + O(|dz|^2)), where the closing rollout of `_line_search.forward_pass`
    propagates the step through the nonlinear dynamics.

    Args:
        problem: A `jilqr.Problem`.
        X: (N+1, n) states of the iterate.
        U: (N, m) its inputs.
        dz: (N, nt+m) the step (dx_i, du_i) of each stage, in the tangent space.
        dx_N: (nt,) the step of the last state.
        params: The problem's parameters.
        t0: The absolute index of the first stage.

    Returns:
        ``(X_new, U_new, cost, gaps_new)``.
    """
    nt = dx_N.shape[0]
    dX = jnp.concatenate([dz[:, :nt], dx_N[None, :]], axis=0)
    X_new = jax.vmap(problem.retract)(X, dX)
    U_new = U + dz[:, nt:]
    return X_new, U_new, trajectory_cost(problem, X_new, U_new, params, t0), gaps(problem, X_new, U_new, params, t0)
