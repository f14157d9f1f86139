"""Derivatives of a problem's dynamics and costs along a trajectory (`jax.jacfwd`,
forward-over-reverse Hessians), packed in z = (x, u), and the dynamics curvature of exact
DDP.

On a state manifold (`Problem(..., state=...)`) they are taken in local coordinates around
the trajectory: with dz = (dx, du), the dynamics are
``difference(X[i+1], f(retract(X[i], dx), U[i] + du))`` and the costs
``l(retract(X[i], dx), U[i] + du)``, differentiated at dz = 0, so x-blocks have the size of
the tangent space. The Hessians include the retraction's second-order term.

With ``Problem(..., derivatives="fd")`` the dynamics Jacobians are central differences
instead, in the same coordinates, all 2(n+m) perturbed evaluations of a stage vmapped (as
MJPC does); the costs stay on autodiff.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._problem import Problem, stage_times


class Derivatives(NamedTuple):
    """Derivatives along a trajectory of horizon N, stored packed in z = (x, u).

    The blocks f_x (N, n, n), f_u (N, n, m), l_x (N, n), l_u (N, m), l_xx (N, n, n),
    l_uu (N, m, m), l_ux (N, m, n) are properties (slices). Packing avoids splitting and
    re-concatenating the arrays between the derivative pass and the backward pass. On a
    state manifold n is the size of the tangent space (`jilqr.parts.derivatives`).

    Attributes:
        f_z: (N, n, n+m) dynamics Jacobians [f_x f_u].
        l_z: (N, n+m) running-cost gradients [l_x l_u].
        l_zz: (N, n+m, n+m) running-cost Hessians.
        lf_x: (n,) final-cost gradient.
        lf_xx: (n, n) final-cost Hessian.
    """

    f_z: jax.Array
    l_z: jax.Array
    l_zz: jax.Array
    lf_x: jax.Array
    lf_xx: jax.Array

    @property
    def n(self) -> int:
        """The size n of the state blocks (on a state manifold, of the tangent space)."""
        return self.f_z.shape[-2]

    @property
    def f_x(self):
        """(N, n, n) = ``f_z[..., :n]``."""
        return self.f_z[..., : self.n]

    @property
    def f_u(self):
        """(N, n, m) = ``f_z[..., n:]``."""
        return self.f_z[..., self.n :]

    @property
    def l_x(self):
        """(N, n) = ``l_z[..., :n]``."""
        return self.l_z[..., : self.n]

    @property
    def l_u(self):
        """(N, m) = ``l_z[..., n:]``."""
        return self.l_z[..., self.n :]

    @property
    def l_xx(self):
        """(N, n, n) = ``l_zz[..., :n, :n]``."""
        return self.l_zz[..., : self.n, : self.n]

    @property
    def l_uu(self):
        """(N, m, m) = ``l_zz[..., n:, n:]``."""
        return self.l_zz[..., self.n :, self.n :]

    @property
    def l_ux(self):
        """(N, m, n) = ``l_zz[..., n:, :n]``."""
        return self.l_zz[..., self.n :, : self.n]


def _grad_and_hessian(fun):
    """z -> (grad, hessian) of a scalar function in one forward-over-reverse pass."""
    g = jax.grad(fun)

    def both(z):
        gz = g(z)
        return gz, gz

    def value(z):
        H, gz = jax.jacfwd(both, has_aux=True)(z)
        return gz, H

    return value


def central_differences(fun, z0, scale):
    """The Jacobian of `fun` at z0 by central differences, all 2k evaluations vmapped.

    The step of coordinate j is ``cbrt(eps) * scale[j]`` (eps of z0's dtype; the error of
    a central difference is then O(eps^(2/3)) relative). The divisor is the step as it was
    actually represented, ``(z0 + h) - (z0 - h)``.

    Args:
        fun: (k,) -> (n,).
        z0: (k,) the point.
        scale: (k,) positive step scales (e.g. ``1 + |z0|``).

    Returns:
        The (n, k) Jacobian estimate.
    """
    k = z0.shape[-1]
    h = jnp.cbrt(jnp.finfo(z0.dtype).eps) * scale
    E = jnp.eye(k, dtype=z0.dtype) * h
    plus, minus = z0 + E, z0 - E
    values = jax.vmap(fun)(jnp.concatenate([plus, minus], axis=0))
    step = jnp.diagonal(plus) - jnp.diagonal(minus)
    return ((values[:k] - values[k:]) / step[:, None]).T


def derivatives(problem: Problem, X, U, params, t0=0) -> Derivatives:
    """Derivatives of dynamics and costs along (X, U) from stage t0, vmapped over the horizon.

    `jax.jacfwd` of the dynamics and `jax.hessian`-style forward-over-reverse of the costs,
    both in z = (x, u). On a state manifold they are taken in local coordinates around the
    trajectory, at dz = (dx, du) = 0: the dynamics
    ``difference(X[i+1], f(retract(X[i], dx), U[i] + du))`` and the costs
    ``l(retract(X[i], dx), U[i] + du)``, so the x-blocks have the size of the tangent space
    and the Hessians include the retraction's second-order term.

    Args:
        problem: A `jilqr.Problem`.
        X: (N+1, n) states.
        U: (N, m) inputs.
        params: The problem's parameters.
        t0: The absolute index of the first stage.

    Returns:
        A `Derivatives` (x-blocks of size n, or the tangent dimension on a manifold).
    """
    if not problem.flat:
        return _tangent_derivatives(problem, X, U, params, t0)
    n = X.shape[-1]
    Z = jnp.concatenate([X[:-1], U], axis=1)
    T = stage_times(t0, U.shape[0])

    def f_of_z(z, t):
        return problem.f(z[:n], z[n:], t, params)

    if problem.derivatives == "fd":
        f_z = jax.vmap(lambda z, t: central_differences(lambda z: f_of_z(z, t), z, 1 + jnp.abs(z)))(Z, T)
    else:
        f_z = jax.vmap(jax.jacfwd(f_of_z))(Z, T)
    l_z, l_zz, lf_x, lf_xx = cost_derivatives(problem, X, U, params, t0)
    return Derivatives(f_z=f_z, l_z=l_z, l_zz=l_zz, lf_x=lf_x, lf_xx=lf_xx)


def cost_derivatives(problem: Problem, X, U, params, t0=0):
    """``(l_z, l_zz, lf_x, lf_xx)`` of `derivatives`, without the dynamics' Jacobians."""
    T = stage_times(t0, U.shape[0])
    if not problem.flat:
        M = problem.manifold
        nt = M.tangent_dim
        zero = jnp.zeros((nt + U.shape[-1],), X.dtype)

        def l_local(dz, x, u, t):
            return problem.l(M.retract(x, dz[:nt]), u + dz[nt:], t, params)

        l_z, l_zz = jax.vmap(lambda x, u, t: _grad_and_hessian(lambda dz: l_local(dz, x, u, t))(zero))(X[:-1], U, T)
        lf_x, lf_xx = _grad_and_hessian(lambda dx: problem.lf(M.retract(X[-1], dx), T[-1] + 1, params))(zero[:nt])
        return l_z, l_zz, lf_x, lf_xx
    n = X.shape[-1]
    Z = jnp.concatenate([X[:-1], U], axis=1)

    def l_of_z(z, t):
        return problem.l(z[:n], z[n:], t, params)

    l_z, l_zz = jax.vmap(lambda z, t: _grad_and_hessian(lambda z: l_of_z(z, t))(z))(Z, T)
    lf_x, lf_xx = _grad_and_hessian(lambda x: problem.lf(x, T[-1] + 1, params))(X[-1])
    return l_z, l_zz, lf_x, lf_xx


def _tangent_derivatives(problem: Problem, X, U, params, t0) -> Derivatives:
    M = problem.manifold
    nt, m = M.tangent_dim, U.shape[-1]
    T = stage_times(t0, U.shape[0])
    zero = jnp.zeros((nt + m,), X.dtype)

    def f_local(dz, x, u, x_next, t):
        return M.difference(x_next, problem.f(M.retract(x, dz[:nt]), u + dz[nt:], t, params))

    if problem.derivatives == "fd":
        def f_z_stage(x, u, xn, t):  # tangent steps of cbrt(eps), input steps scaled like flat ones
            scale = jnp.concatenate([jnp.ones((nt,), X.dtype), 1 + jnp.abs(u)])
            return central_differences(lambda dz: f_local(dz, x, u, xn, t), zero, scale)
    else:
        def f_z_stage(x, u, xn, t):
            return jax.jacfwd(f_local)(zero, x, u, xn, t)
    f_z = jax.vmap(f_z_stage)(X[:-1], U, X[1:], T)
    l_z, l_zz, lf_x, lf_xx = cost_derivatives(problem, X, U, params, t0)
    return Derivatives(f_z=f_z, l_z=l_z, l_zz=l_zz, lf_x=lf_x, lf_xx=lf_xx)


def curvature_points(problem: Problem, X, U, t0=0):
    """The per-stage inputs of `dynamics_curvature`'s term along (X, U) from stage t0.

    Args:
        problem: A `jilqr.Problem`.
        X: (N+1, n) states.
        U: (N, m) inputs.
        t0: The absolute index of the first stage.

    Returns:
        ``(Z, T)``: the (N, n+m) points z = (x, u) and the (N,) stage indices; on a state
            manifold ``(X[:-1], U, X[1:], T)``, the base points of each stage's chart.
    """
    T = stage_times(t0, U.shape[0])
    if problem.flat:
        return jnp.concatenate([X[:-1], U], axis=1), T
    return X[:-1], U, X[1:], T


def dynamics_curvature(problem: Problem, params, n: int):
    """The second-order term of exact DDP, ``d^2/dz^2 [V_x^T f(z, t)]``.

    The dynamics Hessians contracted with the next stage's value gradient, without forming
    the (n, n+m, n+m) tensor. Its per-stage inputs are `curvature_points` (on a state
    manifold, ``(x, u, x_next, t)``, and the term is taken in local coordinates:
    ``V_x^T difference(x_next, f(retract(x, dx), u + du))`` at dz = 0).

    Args:
        problem: A `jilqr.Problem`.
        params: The problem's parameters.
        n: The state dimension (of stored states; unused on a state manifold).

    Returns:
        A function ``(V_x, xs) -> (n+m, n+m)``, with `xs` one stage of
            `curvature_points` (n the tangent dimension on a manifold).
    """
    if not problem.flat:
        M = problem.manifold
        nt = M.tangent_dim

        def local_term(V_x, xs):
            x, u, x_next, t = xs

            def g(dz):
                x_new = problem.f(M.retract(x, dz[:nt]), u + dz[nt:], t, params)
                return jnp.sum(V_x * M.difference(x_next, x_new))

            return jax.hessian(g)(jnp.zeros((nt + u.shape[-1],), x.dtype))

        return local_term

    def term(V_x, zt):
        z, t = zt
        return jax.hessian(lambda z: jnp.sum(V_x * problem.f(z[:n], z[n:], t, params)))(z)

    return term
