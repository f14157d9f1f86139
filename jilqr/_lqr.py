"""The regularized iLQR backward pass (eq. 2, 6, 7, 9) as one `lax.scan`.

Small matrix products are written as broadcast-multiply-and-sum instead of `dot`: inside
a scan body on CPU every `dot` costs a fixed overhead per step that dwarfs the arithmetic
of 4x4 matrices (see docs/design.md). For m == 1 the solve with Q_uu is a division;
the general path uses a Cholesky factorization. The choice is made from the static shape.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._problem import Derivatives


class BackwardPass(NamedTuple):
    """Gains and expected-reduction terms of one backward pass.

    - `K`: (N, m, n), `k`: (N, m).
    - `dV1`: sum_i k_i^T Q_u,i; `dV2`: sum_i 1/2 k_i^T Q_uu,i k_i (eq. 9): the expected
      cost change of a step alpha is ``alpha * dV1 + alpha**2 * dV2`` (negative).
    - `ok`: False when some regularized Q_uu was not positive definite.
    """

    K: jax.Array
    k: jax.Array
    dV1: jax.Array
    dV2: jax.Array
    ok: jax.Array


def _mTv(A, v):  # A^T v
    return jnp.sum(A * v[:, None], axis=0)


def _mTm(A, B):  # A^T B
    return jnp.sum(A[:, :, None] * B[:, None, :], axis=0)


def _mv(A, v):  # A v
    return jnp.sum(A * v[None, :], axis=1)


def _solve_spd(S, B):
    """Solve S X = B for an (m, m) S that should be positive definite; return (X, ok)."""
    L = jnp.linalg.cholesky(S)
    ok = jnp.all(jnp.isfinite(L))
    L = jnp.where(ok, L, jnp.eye(S.shape[0], dtype=S.dtype))
    X = jax.scipy.linalg.cho_solve((L, True), B)
    return X, ok


def backward_pass(d: Derivatives, mu, *, general: bool | None = None, unroll: int = 8) -> BackwardPass:
    """Run the backward pass with state-space regularization mu (eq. 6).

    The value update follows Tassa et al. (2012): the gains come from the regularized
    Q~_uu, Q~_ux, while V_x and V_xx are updated with the unregularized Q_uu, Q_ux
    (eq. 7). At mu = 0 the two readings of eq. 7 coincide.

    `general=None` picks the closed-form m == 1 path automatically.
    """
    n = d.n
    m = d.f_z.shape[-1] - n
    if general is None:
        general = m != 1
    dtype = d.l_x.dtype
    mu = jnp.asarray(mu, dtype)

    def step_scalar_input(carry, inputs):
        # m == 1, on packed inputs F = [f_x f_u] (n, n+1), L = [l_x; l_u], H = l_zz and
        # G = f_u^T F: Q_z and Q_zz come out of two products, Q_uu is a scalar and K a row.
        # About a third fewer XLA kernels per step than the general body.
        V_x, V_xx, dV1, dV2, ok = carry
        F, L, H, G = inputs
        VF = jnp.sum(V_xx[:, :, None] * F[None, :, :], axis=1)
        Q_zz = H + jnp.sum(F[:, :, None] * VF[:, None, :], axis=0)  # eq. 2c-2e
        Q_z = L + jnp.sum(F * V_x[:, None], axis=0)  # eq. 2a, 2b
        Q_x, Q_u = Q_z[:n], Q_z[n]
        Q_xx, Q_ux, Q_uu = Q_zz[:n, :n], Q_zz[n, :n], Q_zz[n, n]
        Q_u_row_reg = Q_zz[n] + mu * G  # (Q~_ux, Q~_uu), eq. 6a, 6b
        Q_uu_reg = Q_u_row_reg[n]
        step_ok = Q_uu_reg > 0
        inv = 1.0 / jnp.where(step_ok, Q_uu_reg, 1.0)
        k = -Q_u * inv  # eq. 6c
        K = -Q_u_row_reg[:n] * inv  # eq. 6d
        # eq. 7 with unregularized Q_uu, Q_ux
        V_x_new = Q_x + K * (Q_uu * k + Q_u) + Q_ux * k
        V_xx_new = Q_xx + K[:, None] * (Q_uu * K + Q_ux)[None, :] + Q_ux[:, None] * K[None, :]
        V_xx_new = 0.5 * (V_xx_new + V_xx_new.T)
        dV1 = dV1 + k * Q_u
        dV2 = dV2 + 0.5 * Q_uu * k * k
        return (V_x_new, V_xx_new, dV1, dV2, ok & step_ok), (K, k)

    def step(carry, inputs):
        V_x, V_xx, dV1, dV2, ok = carry
        f_x, f_u, l_x, l_u, l_xx, l_uu, l_ux = inputs
        # eq. 2a, 2b, 2c (Gauss-Newton: second derivatives of f dropped)
        Q_x = l_x + _mTv(f_x, V_x)
        Q_u = l_u + _mTv(f_u, V_x)
        Vxx_fx = _mTm(V_xx, f_x)  # V_xx symmetric: V_xx f_x
        Vxx_fu = _mTm(V_xx, f_u)
        Q_xx = l_xx + _mTm(f_x, Vxx_fx)
        Q_uu = l_uu + _mTm(f_u, Vxx_fu)
        Q_ux = l_ux + _mTm(f_u, Vxx_fx)
        # eq. 6a, 6b: mu added to V'_xx
        Q_uu_reg = Q_uu + mu * _mTm(f_u, f_u)
        Q_ux_reg = Q_ux + mu * _mTm(f_u, f_x)
        Q_uu_reg = 0.5 * (Q_uu_reg + Q_uu_reg.T)
        rhs = jnp.concatenate([Q_u[:, None], Q_ux_reg], axis=1)  # (m, 1 + n)
        sol, step_ok = _solve_spd(Q_uu_reg, rhs)
        k = -sol[:, 0]  # eq. 6c
        K = -sol[:, 1:]  # eq. 6d
        # eq. 7a, 7b with unregularized Q_uu, Q_ux
        Quu_k = _mv(Q_uu, k)
        Quu_K = _mTm(Q_uu, K)  # Q_uu symmetric
        V_x_new = Q_x + _mTv(K, Quu_k) + _mTv(K, Q_u) + _mTv(Q_ux, k)
        KtQux = _mTm(K, Q_ux)
        V_xx_new = Q_xx + _mTm(K, Quu_K) + KtQux + KtQux.T
        V_xx_new = 0.5 * (V_xx_new + V_xx_new.T)
        dV1 = dV1 + jnp.sum(k * Q_u)
        dV2 = dV2 + 0.5 * jnp.sum(k * Quu_k)
        return (V_x_new, V_xx_new, dV1, dV2, ok & step_ok), (K, k)

    zero = jnp.zeros((), dtype)
    init = (d.lf_x, d.lf_xx, zero, zero, jnp.array(True))
    if general:
        xs = (d.f_x, d.f_u, d.l_x, d.l_u, d.l_xx, d.l_uu, d.l_ux)
        (_, _, dV1, dV2, ok), (K, k) = jax.lax.scan(step, init, xs, reverse=True, unroll=unroll)
    else:
        F, L, H = d.f_z, d.l_z, d.l_zz
        G = jnp.sum(d.f_u * F, axis=1)  # f_u^T [f_x f_u], (N, n+1)
        xs = (F, L, H, G)
        (_, _, dV1, dV2, ok), (K, k) = jax.lax.scan(step_scalar_input, init, xs, reverse=True, unroll=unroll)
        K, k = K[:, None, :], k[:, None]
    return BackwardPass(K=K, k=k, dV1=dV1, dV2=dV2, ok=ok)
