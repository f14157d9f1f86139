"""One stage of the Riccati recursion, shared by every backward sweep in jilqr.

The iLQR backward pass (`_lqr.backward_pass`), the exact-Hessian KKT factorization of the
adjoint and its tangent sweep (`_adjoint`) are all the same recursion over stages
i = N-1 .. 0 on packed stage data in z = (x, u):

- `F` (n, n+m) = [f_x f_u], the linearized dynamics (with an optional offset `c` (n,):
  x_{i+1} = F z + c);
- `L` (n+m,) and `H` (n+m, n+m), the linear and quadratic terms of the stage cost (the
  Gauss-Newton ``l_zz`` or an exact Hessian of the Lagrangian);
- `G` (m, n+m) = f_u^T F, the term that the state-space regularization mu of eq. 6 adds to
  the u-rows of Q_zz (only used when mu is nonzero).

`backward_sweep` runs `stage` in one `lax.scan`. The solve with Q~_uu is pluggable (a `GainSolver`):
the m = 1 closed form, Cholesky, the box QP of `_boxqp`, or a masked symmetric inverse that
allows indefinite Q_uu (the adjoint). Optionally the exact second-order term of DDP,
the Hessian in z of V'_x^T f(z), is added to H inside the scan (`second_order`).

Small products are written as broadcast-multiply-and-sum rather than `dot`: in a scan body on
CPU every `dot` costs a fixed overhead per step that dwarfs the arithmetic of 4x4 matrices
(docs/design.md, "Performance pitfalls").
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp


class StageGains(NamedTuple):
    """What a `GainSolver` returns for one stage.

    - `k`: (m,) feedforward, `K`: (m, n) feedback.
    - `ok`: False when the solve failed (Q~_uu not positive definite, QP without progress).
    - `aux`: solver-specific per-stage outputs (stacked over the horizon by `backward_sweep`).
    - `carry`: solver-specific state passed to the next (earlier) stage, e.g. the QP warm
      start; ``None`` when there is none.
    """

    k: jax.Array
    K: jax.Array
    ok: jax.Array
    aux: Any = None
    carry: Any = None


class GainSolver:
    """Solve for (k, K) from Q~_uu (m, m), Q_u (m,) and Q~_ux (m, n) at one stage.

    `xs` are this stage's extra scan inputs (e.g. bounds), `carry` the solver's carry from
    the later stage. Subclasses set `init_carry(m, dtype)`.
    """

    def __call__(self, Q_uu, Q_u, Q_ux, xs, carry) -> StageGains:
        raise NotImplementedError

    def init_carry(self, m: int, dtype):
        return None


def chol_factor(S):
    """Factor a positive definite (m, m) S: returns (solve, ok), ``solve(B) = S^-1 B``."""
    L = jnp.linalg.cholesky(S)
    ok = jnp.all(jnp.isfinite(L))
    L = jnp.where(ok, L, jnp.eye(S.shape[0], dtype=S.dtype))
    return (lambda B: jax.scipy.linalg.cho_solve((L, True), B)), ok


def _chol_solve(S, B):
    """Solve S X = B for a positive definite (m, m) S; return (X, ok)."""
    solve, ok = chol_factor(S)
    return solve(B), ok


class ScalarGains(GainSolver):
    """m = 1: a division. Q~_uu must be positive."""

    def __call__(self, Q_uu, Q_u, Q_ux, xs, carry):
        q = Q_uu[0, 0]
        ok = q > 0
        inv = 1.0 / jnp.where(ok, q, 1.0)
        return StageGains(k=-Q_u * inv, K=-Q_ux * inv, ok=ok)


class CholeskyGains(GainSolver):
    """General m: one Cholesky factorization of Q~_uu, which must be positive definite."""

    def __call__(self, Q_uu, Q_u, Q_ux, xs, carry):
        rhs = jnp.concatenate([Q_u[:, None], Q_ux], axis=1)
        sol, ok = _chol_solve(0.5 * (Q_uu + Q_uu.T), rhs)
        return StageGains(k=-sol[:, 0], K=-sol[:, 1:], ok=ok)


def masked_matrix(S, free, fill):
    """S on the free x free block, `fill` on the diagonal of the fixed components, 0 elsewhere."""
    both = free[:, None] & free[None, :]
    eye = jnp.eye(S.shape[0], dtype=bool)
    return jnp.where(both, S, jnp.where(eye & ~free[:, None], fill, 0.0).astype(S.dtype))


def free_block_gains(Q_uu, Q_u, Q_ux, free, k_fixed, factor, fill=1.0):
    """Gains with the components ``~free`` held fixed at ``k_fixed``.

    The free rows minimize the stage model over the free block:
    k_F = -Q_FF^-1 (Q_u + Q_uu k_fixed)_F, K_F = -Q_FF^-1 Q_ux,F; the fixed rows have
    k = k_fixed and K = 0. `factor(S) -> (solve, ok)` factors the masked matrix, whose
    fixed diagonal is `fill` (the right-hand side is zero there, so those rows come out zero).
    k and K are solved separately so that K stays independent of the linear terms (the
    adjoint's tangent sweep is linear in them, and reverse mode transposes it).
    """
    k_fixed = jnp.where(free, 0.0, k_fixed)
    g = Q_u + jnp.sum(Q_uu * k_fixed[None, :], axis=1)
    solve, ok = factor(masked_matrix(Q_uu, free, fill))
    k = jnp.where(free, -solve(jnp.where(free, g, 0.0)), k_fixed)
    K = jnp.where(free[:, None], -solve(jnp.where(free[:, None], Q_ux, 0.0)), 0.0)
    return k, K, ok


class RiccatiResult(NamedTuple):
    """Output of `backward_sweep`: gains (N, m, n), (N, m); eq. 9 terms; V_x, V_xx at stage 0 and
    their sequence (N+1, ...) when requested; the solvers' stacked `aux`."""

    K: jax.Array
    k: jax.Array
    dV1: jax.Array
    dV2: jax.Array
    ok: jax.Array
    V_x0: jax.Array
    V_xx0: jax.Array
    aux: Any


def stage(V_x, V_xx, F, L, H, G, mu, solver: GainSolver, solver_xs, solver_carry, c=None,
          second_order: Callable | None = None):
    """One stage of the recursion (eq. 2, 6, 7, 9 of the paper).

    Returns (V_x, V_xx) of this stage, the eq. 9 terms (k^T Q_u, 1/2 k^T Q_uu k) and the
    `StageGains`. Q~ adds mu f_u^T F to the u-rows (eq. 6a, 6b: mu added to V'_xx); the
    value update uses the unregularized Q and the full formulas, valid for any (k, K)
    (a clamped k included):
    V_x = Q_x + K^T Q_uu k + K^T Q_u + Q_ux^T k, V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K.
    """
    n = F.shape[0]
    m = F.shape[1] - n
    if c is not None:  # affine dynamics x' = F z + c: V'(F z + c) = V'_x + V'_xx c at F z
        V_x = V_x + jnp.sum(V_xx * c[None, :], axis=1)
    if second_order is not None:
        H = H + second_order(V_x)
    VF = jnp.sum(V_xx[:, :, None] * F[None, :, :], axis=1)  # V'_xx F (V'_xx symmetric)
    Q_zz = H + jnp.sum(F[:, :, None] * VF[:, None, :], axis=0)  # eq. 2c-2e
    Q_z = L + jnp.sum(F * V_x[:, None], axis=0)  # eq. 2a, 2b
    Q_x, Q_u = Q_z[:n], Q_z[n:]
    Q_xx, Q_ux, Q_uu = Q_zz[:n, :n], Q_zz[n:, :n], Q_zz[n:, n:]
    rows_reg = Q_zz[n:] if G is None else Q_zz[n:] + mu * G  # (Q~_ux Q~_uu), eq. 6a, 6b
    gains = solver(rows_reg[:, n:], Q_u, rows_reg[:, :n], solver_xs, solver_carry)
    K, k = gains.K, gains.k
    if m == 1:
        Kr, kr, Qur, Qux, Quu = K[0], k[0], Q_u[0], Q_ux[0], Q_uu[0, 0]
        V_x_new = Q_x + Kr * (Quu * kr + Qur) + Qux * kr
        V_xx_new = Q_xx + Kr[:, None] * (Quu * Kr + Qux)[None, :] + Qux[:, None] * Kr[None, :]
        dV1 = kr * Qur
        dV2 = 0.5 * Quu * kr * kr
    else:
        Quu_k = jnp.sum(Q_uu * k[None, :], axis=1)
        Quu_K = jnp.sum(Q_uu[:, :, None] * K[None, :, :], axis=1)  # (m, n)
        V_x_new = Q_x + jnp.sum(K * (Quu_k + Q_u)[:, None], axis=0) + jnp.sum(Q_ux * k[:, None], axis=0)
        KtQux = jnp.sum(K[:, :, None] * Q_ux[:, None, :], axis=0)
        V_xx_new = Q_xx + jnp.sum(K[:, :, None] * Quu_K[:, None, :], axis=0) + KtQux + KtQux.T
        dV1 = jnp.sum(k * Q_u)
        dV2 = 0.5 * jnp.sum(k * Quu_k)
    V_xx_new = 0.5 * (V_xx_new + V_xx_new.T)
    return V_x_new, V_xx_new, dV1, dV2, gains


def scan_unroll(m: int, second_order: bool) -> int:
    """The backward scan's unroll factor: 8 for one input without a second-order term, else 1.

    Unrolling pays where the stage body is small: the m = 1 closed form, whose loop overhead
    is comparable to its arithmetic (the paper's acrobot runs 10 % slower unrolled by 1). A
    bigger body (a Cholesky or box QP for m > 1, a Hessian of the dynamics) gains nothing
    from it, and XLA compiles every unrolled copy: unrolled by 1, m > 1 solves compile in
    0.5-0.8 of the time and run in 0.75-0.95 of it, exact ones compile 2.7-3.5 times faster
    (benchmarks/studies/bench_scan_unroll.py, docs/design.md "Exact second order").
    """
    return 8 if m == 1 and not second_order else 1


def backward_sweep(F, L, H, lf_x, lf_xx, solver: GainSolver, *, G=None, mu=0.0, solver_xs=None, c=None,
          second_order: Callable | None = None, second_order_xs=None, unroll: int | None = None) -> RiccatiResult:
    """The backward recursion over all N stages as one reverse `lax.scan`.

    `F` (N, n, n+m), `L` (N, n+m), `H` (N, n+m, n+m), `G` (N, m, n+m) or ``None`` (no
    regularization), `c` (N, n) or ``None``, `solver_xs` per-stage inputs of the solver
    (leading axis N). `second_order(V_x, xs_i)` returns the (n+m, n+m) term added to H at
    stage i, with `second_order_xs` its per-stage inputs. `unroll`: the scan's unroll
    factor, ``None`` for `scan_unroll`'s.
    """
    n = F.shape[1]
    m = F.shape[2] - n
    if unroll is None:
        unroll = scan_unroll(m, second_order is not None)
    dtype = F.dtype
    mu = jnp.asarray(mu, dtype)

    def body(carry, inputs):
        V_x, V_xx, dV1, dV2, ok, s_carry = carry
        F_i, L_i, H_i, G_i, c_i, s_xs, so_xs = inputs
        so = None if second_order is None else (lambda V: second_order(V, so_xs))
        V_x, V_xx, d1, d2, g = stage(V_x, V_xx, F_i, L_i, H_i, G_i, mu, solver, s_xs, s_carry, c_i, so)
        return (V_x, V_xx, dV1 + d1, dV2 + d2, ok & g.ok, g.carry), (g.K, g.k, g.aux)

    zero = jnp.zeros((), dtype)
    init = (lf_x, lf_xx, zero, zero, jnp.array(True), solver.init_carry(m, dtype))
    xs = (F, L, H, G, c, solver_xs, second_order_xs)
    (V_x0, V_xx0, dV1, dV2, ok, _), (K, k, aux) = jax.lax.scan(body, init, xs, reverse=True, unroll=unroll)
    return RiccatiResult(K=K, k=k, dV1=dV1, dV2=dV2, ok=ok, V_x0=V_x0, V_xx0=V_xx0, aux=aux)
