"""Reusable cost pieces: angle wrapping, smooth-abs, cosh input cost, quadratic, Gauss-Newton
squares.

These are plain JAX functions of arrays and know nothing about the solver.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree


def wrap(angle):
    """Wrap angles to [-pi, pi).

    Args:
        angle: An array of angles (any shape).

    Returns:
        The wrapped angles, same shape.
    """
    return jnp.mod(angle + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def weighted_square(e, W_diag):
    """e^T diag(W_diag) e.

    Args:
        e: (k,) error.
        W_diag: (k,) diagonal weights (or a scalar).

    Returns:
        The scalar weighted square.
    """
    return jnp.sum(W_diag * e * e)


def smooth_abs(e, W_diag, alpha):
    """Smooth absolute value of eq. 13, 14: sqrt(e^T W e + alpha^2) - alpha.

    Args:
        e: (k,) error.
        W_diag: (k,) diagonal weights.
        alpha: The smoothing scale (quadratic below it, linear above).

    Returns:
        The scalar cost.
    """
    return jnp.sqrt(weighted_square(e, W_diag) + alpha**2) - alpha


def cosh_input(u, alpha):
    """Tassa's input cost alpha^2 (cosh(u / alpha) - 1), summed over inputs.

    The paper's eq. 13 prints ``alpha^2 cosh(u/alpha - 1)``; that is a typo: its minimum
    sits at u = alpha, which biases the torque and leaves a steady offset at the goal.

    Args:
        u: (m,) input.
        alpha: The scale (quadratic below it, exponential above).

    Returns:
        The scalar cost.
    """
    return jnp.sum(alpha**2 * (jnp.cosh(u / alpha) - 1.0))


def quadratic_input(u):
    """u^T u.

    Args:
        u: (m,) input.

    Returns:
        The scalar cost.
    """
    return jnp.sum(u * u)


def gauss_newton(residual):
    """``0.5 |residual(*args)|^2`` whose second derivatives are Gauss-Newton's ``J^T J``.

    The value and the gradient are exact; the Hessian that the solver takes by autodiff
    leaves out the residual's own curvature (``sum_i r_i * hessian(r_i)``), as Crocoddyl's
    residual costs with a quadratic activation do. For a task-space error (a site's distance
    to a target) that curvature is indefinite far from the target, and the solver spends
    iterations regularizing it away: on the Panda reach of `benchmarks/bench_robots.py`, 33
    iterations against 11.

    Args:
        residual: ``residual(*args) -> (k,)``, a function of arrays (for example
            ``lambda x: model.site_position(x, "tip") - target``).

    Returns:
        ``cost(*args) -> scalar``, to use inside a running or final cost (multiply by a
        weight there).
    """

    @jax.custom_jvp
    def half_square(*args):
        r = residual(*args)
        return 0.5 * jnp.sum(r * r)

    @half_square.defjvp
    def _jvp(primals, tangents):
        # The Jacobian J as a dense matrix at a point the second derivative does not see:
        # differentiating this rule again gives J^T J from a few matrix products. Reverse
        # mode when the residual is shorter than the arguments (a task-space error: 3 rows
        # against 2 nq columns), forward mode otherwise.
        fixed = jax.lax.stop_gradient(primals)
        flat, unravel = ravel_pytree(fixed)
        r0 = residual(*fixed)

        def flat_residual(z):
            return jnp.ravel(residual(*unravel(z)))

        jacobian = jax.jacrev if r0.size < flat.size else jax.jacfwd
        J = jacobian(flat_residual)(flat)
        r = jnp.ravel(r0) + J @ (ravel_pytree(primals)[0] - flat)
        return 0.5 * jnp.sum(r0 * r0), jnp.dot(r, J @ ravel_pytree(tangents)[0])

    return half_square
