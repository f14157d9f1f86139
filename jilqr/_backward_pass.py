"""The regularized iLQR backward pass (eq. 2, 6, 7, 9), with optional input bounds.

One `lax.scan` of `_riccati.stage` over the horizon. The solve with Q~_uu is picked from the
static shape and the presence of bounds: the m = 1 closed form (a division, or a clamp with
bounds), a Cholesky factorization, or the projected-Newton box QP of `_boxqp` (control-limited
DDP). The Hessian of the stage is the Gauss-Newton l_zz, or with `second_order` the exact
DDP one, l_zz + d^2/dz^2 [V'_x^T f(z)], evaluated inside the scan.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ._boxqp import BoxGains, ScalarBoxGains
from ._derivatives import Derivatives
from ._options import BoxQPOptions
from ._parallel_riccati import parallel_backward_sweep
from ._riccati import CholeskyGains, ScalarGains, backward_sweep


class BackwardPass(NamedTuple):
    """Gains and expected-reduction terms of one backward pass.

    The expected cost change of a step alpha is ``alpha * dV1 + alpha**2 * dV2``
    (negative).

    Attributes:
        K: (N, m, n) feedback gains (n the tangent dimension on a state manifold).
        k: (N, m) feedforward terms; with bounds, the clamped ones.
        dV1: sum_i k_i^T Q_u,i (eq. 9).
        dV2: sum_i 1/2 k_i^T Q_uu,i k_i (eq. 9).
        ok: False when some regularized Q_uu was not positive definite (on the free block).
    """

    K: jax.Array
    k: jax.Array
    dV1: jax.Array
    dV2: jax.Array
    ok: jax.Array


def gain_solver(m: int, bounded: bool, general: bool | None = None, qp: BoxQPOptions = BoxQPOptions()):
    """The `GainSolver` for m inputs: closed form for m == 1 unless `general`."""
    scalar = (m == 1) if general is None else not general
    if bounded:
        return ScalarBoxGains() if scalar else BoxGains(qp)
    return ScalarGains() if scalar else CholeskyGains()


def backward_pass(d: Derivatives, mu, *, bounds=None, general: bool | None = None,
                  second_order: tuple[Callable, object] | None = None,
                  qp: BoxQPOptions = BoxQPOptions(), unroll: int | None = None,
                  method: str = "sequential", gaps=None) -> BackwardPass:
    """Run the backward pass with state-space regularization mu (eq. 6).

    Gains come from the regularized Q~_uu, Q~_ux; V_x, V_xx are updated with the
    unregularized Q_uu, Q_ux (Tassa et al. 2012, eq. 7). At mu = 0 the two readings coincide.

    Args:
        d: The `Derivatives` along the trajectory.
        mu: The state-space regularization (eq. 6).
        bounds: ``None`` or (dlower, dupper), each (N, m): the limits of the step du_i
            (lower - u_i, upper - u_i); +-inf leaves a component free.
        general: ``None`` picks the closed-form m == 1 path automatically; True forces the
            general (Cholesky / box QP) path.
        second_order: ``(fn, xs)`` with ``fn(V_x, xs_i) -> (n+m, n+m)``, the exact term
            added to the stage Hessian (DDP; `dynamics_curvature` and its
            `curvature_points`); ``None`` is Gauss-Newton.
        qp: The `jilqr.BoxQPOptions` of the box QP (bounds with m > 1).
        unroll: The unroll factor of the backward `lax.scan`. ``None``: 8 for one input
            without `second_order`, else 1 (`jilqr._riccati.scan_unroll`: unrolling pays
            only for the small m = 1 body, and XLA compiles every unrolled copy).
        method: ``"sequential"`` (one `lax.scan`) or ``"parallel"`` (associative scan over
            conditional value functions, `jilqr._parallel_riccati`): equal at mu = 0; for
            mu > 0 the parallel pass takes V from the unregularized problem and applies mu
            to the gains only. Where it fails (ok False: some l_uu not positive definite, a
            nonconvex segment, some Q_uu not positive definite) the sequential pass is run
            instead and decides.
        gaps: ``None`` or the (N, n) gaps of a multiple-shooting iterate, the affine terms
            of the linearized dynamics ``dx_{i+1} = f_x dx_i + f_u du_i + c_i``
            (`jilqr._shooting`).

    Returns:
        A `BackwardPass`: the gains, the expected-reduction terms and `ok`.

    Raises:
        ValueError: An unknown `method`.
        NotImplementedError: ``method="parallel"`` with `bounds`, `second_order` or `gaps`.
    """
    n = d.n
    m = d.f_z.shape[-1] - n
    if method not in ("sequential", "parallel"):
        raise ValueError(f"method must be 'sequential' or 'parallel', got {method!r}")
    solver = gain_solver(m, bounds is not None, general, qp)
    G = jnp.sum(d.f_u[..., :, :, None] * d.f_z[..., :, None, :], axis=-3)  # f_u^T F, (N, m, n+m)
    if method == "parallel":
        if bounds is not None:
            raise NotImplementedError(
                "the parallel backward pass does not support input bounds: the box-QP gains make each "
                "stage's value update depend on its active set, which has no affine-quadratic "
                "element; use the sequential backward pass with bounds")
        if second_order is not None:
            raise NotImplementedError(
                "the parallel backward pass does not support hessian='exact': the exact term depends "
                "on V'_x inside the recursion; use the sequential backward pass")
        if gaps is not None:
            raise NotImplementedError(
                "the parallel backward pass does not support gaps (multiple shooting); use the sequential "
                "backward pass while the iterate has gaps")
        r = parallel_backward_sweep(d.f_z, d.l_z, d.l_zz, d.lf_x, d.lf_xx, solver, G=G, mu=mu)
        par = BackwardPass(K=r.K, k=r.k, dV1=r.dV1, dV2=r.dV2, ok=r.ok)
        # Where the parallel pass fails (an l_uu that is not PD, a nonconvex segment, a
        # Q_uu that is not PD), the sequential pass decides: same ok, same gains.
        return jax.lax.cond(r.ok, lambda: par, lambda: backward_pass(d, mu, general=general, unroll=unroll))
    fn, so_xs = (None, None) if second_order is None else second_order
    s = backward_sweep(d.f_z, d.l_z, d.l_zz, d.lf_x, d.lf_xx, solver, G=G, mu=mu, solver_xs=bounds, c=gaps,
                       second_order=fn, second_order_xs=so_xs, unroll=unroll)
    return BackwardPass(K=s.K, k=s.k, dV1=s.dV1, dV2=s.dV2, ok=s.ok)
