"""General constraints by a primal-dual interior-point iLQR (IPDDP-style), whose multipliers
move every iteration.

The problem

    min sum_i l(x_i, u_i) + l_f(x_N)   s.t.  x_{i+1} = f(x_i, u_i),
          g(x_i, u_i) <= 0, h(x_i, u_i) = 0 (i = 0..N-1),  g_f(x_N) <= 0, h_f(x_N) = 0

is solved with slacks s > 0 and duals y > 0 for the inequalities, g + s = 0 (the
infeasible-start variant of Pavlov, Shames & Manzie, "Interior Point Differential Dynamic
Programming", 2021: the residual r_p = g + s need not be zero along the way), a log barrier
-mu sum log s, and for the equalities a primal-dual augmented Lagrangian with multipliers
lam and a penalty rho whose multipliers take one Newton step every iteration (so the fixed
point is the exact KKT point for any rho). Final inequalities and equalities are handled
the same way at x_N.

One iteration linearizes the KKT conditions of each stage about the current point,

    Q_zz dz + G^T dy + C^T dlam = -(Q_z + G^T y + C^T lam)     (stationarity)
    G dz + ds = -(g + s),   S dy + Y ds = mu - S y,   C dz - dlam / rho = -h,

and eliminates (ds, dy, dlam) stage by stage: with Sigma = Y S^-1,

    L~ = l_z + G^T (y + (Y g + mu) / s) + C^T (lam + rho h),
    H~ = l_zz + sum_j y_j g_j,zz + sum_k (lam + rho h)_k h_k,zz + G^T Sigma G + rho C^T C,

(rho C^T C and the multiplier step below are the equalities' primal-dual augmented
Lagrangian: C dz - dlam / rho = -h, with rho = 10 * 0.1 / mu, at most 1e6 in float64),

which are the stage cost terms fed to the one Riccati stage kernel (`_riccati.stage`, via
`_backward_pass.backward_pass`); the final ones go into V_N likewise. The forward pass rolls
out du = alpha k + K dx (every alpha of `Options.alphas` in parallel with `vmap`, as
`_line_search`), and recovers with the realised dz(alpha)

    s+ = s - alpha (g + s) - G dz,   y+ = y + alpha (Y g + mu) / s + Sigma G dz,
    lam+ = lam + rho (alpha h + C dz),

with the fraction to the boundary (tau = max(0.99, 1 - mu)) as IPOPT applies it: dz(alpha)
of the linear model is linear in alpha, so is (s+, y+), and the primal step is at most
alpha_s, the largest keeping s+ >= (1 - tau) s (the alphas tried are fractions of it),
while the duals take their own largest step alpha_y whatever the primal backtracking
(IPOPT's alpha_z). A slack whose constraint the new point meets by more than the linear
model says is raised to -g(x+) (both theta and phi fall). The largest alpha acceptable to
a filter of (theta, phi) pairs is taken: theta = sum |g + s| (infeasibility), phi = J - mu
sum log s + the equalities' augmented Lagrangian. A trial whose theta exceeds 5 max(1,
theta) of the current point is rejected (IPOPT bounds theta by 1e4 max(1, theta_0), which
never binds from a rollout): theta is the residual of the linear model along the rollout.
Measured (bench_constraints.py's six problems from the rollout): without it the two-obstacle
unicycle's Gauss-Newton steps swung the rollout below both obstacles (theta 0.03, 1.2, 12.9
in two iterations), into its other local minimum (J 2.0212, 51 iterations); with it IPOPT's
1.8769 in 90. With a factor from 2 to 10 the other five take the same iterations (at 1 the
quadrotor 33 against 24; from 20 up the unicycle's other minimum); the 7-DoF arm 51
against 45. A rejected iteration raises Tassa's regularization (`Options.mu_*`), as
`_iterate` does.

Measured (benchmarks/bench_constraints.py, iterations on its six problems, IPOPT 23, 234,
31, 24, 39, 17): the earlier forward pass, which tried the alphas 1, 0.5, ... against the
slack bound and held each dual component at (1 - tau) y, took 36, 106, 13, 32, 21, 31;
a line search scaled by alpha_s with the dual step alpha_y and the slack reset takes 22,
54, 13, 26, 14, 30 at kappa_eps 10 and 22, 58, 18, 26, 23, 24 at 30 (the two-obstacle
unicycle then ends in its other local minimum, J 2.0212 against IPOPT's 1.8769: below both
obstacles instead of between them).

The barrier follows IPOPT's monotone rule: once the barrier subproblem's KKT error E_mu
(scaled dual residual, primal residual, centrality |s y - mu|) is at most kappa_eps mu (30),
mu <- max(tol / 10, min(kappa_mu mu, mu^theta_mu)) (0.2 and 1.5, IPOPT's), repeatedly
within one iteration while the test holds. The solve converges when E_0 <= tol. The dual
residual comes from the costates of the current trajectory (a backward scan of
lam_i = l_x + G_x^T y + C_x^T lam + f_x^T lam_{i+1}), so it is the KKT residual of the
original problem, independent of the condensation.

The stage Hessian (`InteriorPointOptions.hessian`, default ``"auto"``) includes the
constraints' second derivatives times their multipliers; where that backward pass fails
(an indefinite stage near a concave obstacle) the Gauss-Newton terms alone are used for the
rest of the barrier phase. Once a full step near the solution takes off less than half of
the KKT error (the linear rate of the dynamics' neglected curvature), ``"auto"`` adds the
dynamics' curvature too, in every iteration where that backward pass succeeds. Input
`bounds` become 2 m more stage inequalities of the same iteration (`_with_bound_rows`), not
the box QP: its clamped steps are not the Newton step of the KKT system, and with active
bounds the iteration cycled.

In multiple shooting (``Options(shooting="multiple")``, `jilqr._shooting`) the iterate keeps
the gaps c of its states: the backward pass takes them as the affine terms of its stages,
the linear model's step has dx_{i+1} = f_z dz_i + alpha c_i, their |c| joins theta and the
primal residual, and so only a gap-free point can converge. While the largest gap exceeds
tol, the trial point moves every node by that linear step and recomputes the gaps
(`_shooting.node_step`: the full-space Newton step IPOPT takes on the same NLP); below tol,
the forward pass's closing rollout. Measured (bench_constraints.py, from the states
interpolated to the goal): the closing rollout throughout took 14, 129, 9, 26, 15, 21
iterations (IPOPT 23, 36, 16, 24, 26, 17); the node step 14, 34, 8, 26, 15, 21. On the
two-obstacle unicycle the rollout's second-order deviations, accumulated along the
horizon, kept the filter's accepted steps at 0.002-0.01. A gap-free start takes the very
steps of single shooting.

The units of the cost. The barrier weight, Tassa's regularization, the tolerances and the
equalities' penalty are absolute numbers, so the iteration works on the cost times
1 / max(1, the largest second derivative of the running costs at the start) (IPOPT scales by
the gradient, which is 0 at most zero-input starts; a terminal weight does not set the
units: the 7-DoF arm's final cost has 223 there and needs no scaling), and multiplies the
equalities' penalty by max(1, the scaled largest second derivative, final cost included):
the multipliers contract by 1 / (1 + rho / H). Measured (bench_constraints.py's six
problems from the rollout, the cost times 1e2 and 1e4): 43, 65, 12, 26, 15, 34 and 43, 65,
12, 26, 15, 35 iterations, where the absolute constants took 48, 116, 185, 49, 200
(max_iterations), 57 and ended at constraint_violation on all six at 1e4; at the units of
the benchmark 22, 58, 11, 26, 17, 24 (the acrobot, whose terminal weight gives 67.8, 18
before).

On a state manifold every Jacobian is taken in the tangent space (the constraint functions
composed with the retraction at dz = 0, as `_derivatives` does for the costs).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ._backward_pass import backward_pass
from ._batching import update_if
from ._constraints import constraint_values, final_values, max_violation, stage_values
from ._derivatives import Derivatives, cost_derivatives, curvature_points, derivatives, dynamics_curvature
from ._iterate import _decrease_mu, _increase_mu
from ._line_search import forward_pass
from ._options import InteriorPointOptions, Options
from ._problem import Problem, stage_times, trajectory_cost
from ._shooting import largest_gap, node_step, start_gaps
from ._solution import ConstraintInfo, History, Multipliers, Solution, Status

_FILTER = 32  # entries of the line search's filter (a ring; the oldest is overwritten)
# A trial point's theta may be at most this times max(1, theta) of the current point (IPOPT:
# 1e4 max(1, theta of the start), which never binds here): theta is the residual of the
# inequalities' linear model along the rollout, and a trial far above it left the region
# where that model holds (module docstring).
_THETA_GROWTH = 5.0


class _Linearized(NamedTuple):
    """The constraints of one trajectory and their first derivatives in dz (tangent space)."""

    g: jax.Array  # (N, p)
    G: jax.Array  # (N, p, nt+m)
    h: jax.Array  # (N, q)
    C: jax.Array  # (N, q, nt+m)
    gf: jax.Array  # (pf,)
    Gf: jax.Array  # (pf, nt)
    hf: jax.Array  # (qf,)
    Cf: jax.Array  # (qf, nt)


class _Duals(NamedTuple):
    s: jax.Array  # (N, p) slacks
    y: jax.Array  # (N, p) inequality duals
    lam: jax.Array  # (N, q) equality multipliers
    sf: jax.Array  # (pf,)
    yf: jax.Array  # (pf,)
    lamf: jax.Array  # (qf,)


class _Carry(NamedTuple):
    X: jax.Array
    U: jax.Array
    cost: jax.Array
    duals: _Duals
    derivs: Derivatives
    lin: _Linearized
    stale: jax.Array
    K: jax.Array
    k: jax.Array
    barrier: jax.Array
    reg: jax.Array  # Tassa's mu
    delta: jax.Array
    filter: jax.Array  # (_FILTER, 2): (theta, phi), +inf where empty
    filter_at: jax.Array
    updates: jax.Array  # barrier updates so far
    kkt: jax.Array  # E_0 of the current point
    kkt_prev: jax.Array  # E_0 of the point before the last accepted step
    gauss_newton: jax.Array  # the curvature's backward pass failed in this barrier phase
    full: jax.Array  # the last accepted step was the full step (alpha = 1)
    newton: jax.Array  # hessian="auto": the dynamics' curvature from now on (the step's rate was linear)
    iteration: jax.Array
    status: jax.Array
    done: jax.Array
    history: History
    gaps: jax.Array | None  # multiple shooting: the (N, n) gaps of (X, U); None in single shooting


def _local_stage(problem: Problem, params):
    """(dz, x, u, t) -> (g, h) of the stage at (retract(x, dx), u + du)."""

    def fn(dz, x, u, t):
        nt = dz.shape[0] - u.shape[0]
        return stage_values(problem, problem.retract(x, dz[:nt]), u + dz[nt:], t, params)

    return fn


def _local_final(problem: Problem, params):
    def fn(dx, x, t):
        return final_values(problem, problem.retract(x, dx), t, params)

    return fn


def linearize(problem: Problem, X, U, params, t0) -> _Linearized:
    """Constraint values and Jacobians along (X, U), in the tangent space."""
    N, m = U.shape
    nt = problem.tangent_dim(X.shape[-1])
    T = stage_times(t0, N)
    zero = jnp.zeros((nt + m,), X.dtype)
    st = _local_stage(problem, params)

    def stage(x, u, t):
        g, h = st(zero, x, u, t)
        G, C = jax.jacfwd(lambda dz: st(dz, x, u, t))(zero)
        return g, G, h, C

    g, G, h, C = jax.vmap(stage)(X[:-1], U, T)
    fin = _local_final(problem, params)
    tf = T[-1] + 1
    gf, hf = fin(zero[:nt], X[-1], tf)
    Gf, Cf = jax.jacfwd(lambda dx: fin(dx, X[-1], tf))(zero[:nt])
    return _Linearized(g, G, h, C, gf, Gf, hf, Cf)


def _curvature(problem: Problem, X, U, params, t0, wg, wh, wgf, whf):
    """(N, nt+m, nt+m) and (nt, nt): the Hessians in dz of wg^T g + wh^T h per stage and of
    wgf^T g_f + whf^T h_f at x_N (the constraints' part of the Lagrangian's Hessian)."""
    N, m = U.shape
    nt = problem.tangent_dim(X.shape[-1])
    T = stage_times(t0, N)
    zero = jnp.zeros((nt + m,), X.dtype)
    st = _local_stage(problem, params)

    def stage(x, u, t, a, b):
        def w(dz):
            g, h = st(dz, x, u, t)
            return jnp.sum(a * g) + jnp.sum(b * h)

        return jax.hessian(w)(zero)

    H = jax.vmap(stage)(X[:-1], U, T, wg, wh)
    fin = _local_final(problem, params)

    def wf(dx):
        g, h = fin(dx, X[-1], T[-1] + 1)
        return jnp.sum(wgf * g) + jnp.sum(whf * h)

    return H, jax.hessian(wf)(zero[:nt])


def _mv(A, v):  # A v for stacked (.., r, c) and (.., c)
    return jnp.sum(A * v[..., None, :], axis=-1)


def _mTv(A, v):  # A^T v
    return jnp.sum(A * v[..., :, None], axis=-2)


def _AtDA(A, d):  # A^T diag(d) A
    return jnp.sum(A[..., :, :, None] * d[..., :, None, None] * A[..., :, None, :], axis=-3)


def _costate_residual(d: Derivatives, lin: _Linearized, du: _Duals):
    """(N, m) dual residuals l_u + G_u^T y + C_u^T lam + f_u^T p_{i+1}, with the costates
    p_N = l_f,x + G_f^T y_f + C_f^T lam_f, p_i = l_x + G_x^T y + C_x^T lam + f_x^T p_{i+1}."""
    n = d.n
    Lz = d.l_z + _mTv(lin.G, du.y) + _mTv(lin.C, du.lam)
    pN = d.lf_x + _mTv(lin.Gf, du.yf) + _mTv(lin.Cf, du.lamf)

    def step(p, inputs):
        f_z, L = inputs
        q = L + _mTv(f_z, p)
        return q[:n], q[n:]

    _, r = jax.lax.scan(step, pN, (d.f_z, Lz), reverse=True)
    return r


def _linear_step(f_z, K, k, alpha, gaps=None):
    """The step dz(alpha) of the linearized dynamics, dx_{i+1} = f_z dz_i (+ alpha c_i with
    the gaps c of multiple shooting, which the forward pass closes by alpha) with
    du_i = alpha k_i + K_i dx_i: the Newton step that the duals and slacks follow. Taken
    from the linear model rather than from the rollout's difference of states, whose
    round-off (eps |x|) the factor y / s of an active constraint (1e10 at mu = 2.5e-9) would
    turn into a dual residual floor of 5e-8."""
    nt = f_z.shape[1]

    def step(dx, inputs):
        F, K_i, k_i, c_i = inputs
        du = alpha * k_i + jnp.sum(K_i * dx[None, :], axis=1)
        dz = jnp.concatenate([dx, du])
        nxt = jnp.sum(F * dz[None, :], axis=1)
        return (nxt if c_i is None else nxt + alpha * c_i), dz

    dxN, dz = jax.lax.scan(step, jnp.zeros((nt,), f_z.dtype), (f_z, K, k, gaps))
    return dz, dxN


def _primal_error(lin: _Linearized, du: _Duals, gaps=None):
    """max |g + s|, |h| over every stage and x_N (and the gaps' |c| in multiple shooting)."""
    parts = [_primal_residual(lin.g, du.s), lin.h, _primal_residual(lin.gf, du.sf), lin.hf] + (
        [] if gaps is None else [gaps])
    one = jnp.zeros((1,), lin.g.dtype)
    return jnp.max(jnp.concatenate([one] + [jnp.abs(a).ravel() for a in parts]))


def _kkt_errors(d, lin, du: _Duals, gaps=None):
    """``E(mu)``: IPOPT's scaled KKT error of the barrier problem of weight mu (E(0): of the
    original problem); the dual and primal parts are computed once, here. Input bounds are
    inequality rows by then (`_with_bound_rows`). The gaps of multiple shooting are the
    dynamics' primal residual."""
    r_d = _costate_residual(d, lin, du)
    dtype = r_d.dtype
    one = jnp.zeros((1,), dtype)
    E_p = _primal_error(lin, du, gaps)
    ys = [du.y.ravel(), du.yf, du.lam.ravel(), du.lamf]
    count = sum(a.size for a in ys)
    s_max = 100.0
    s_d = jnp.maximum(s_max, sum(jnp.sum(jnp.abs(a)) for a in ys) / max(count, 1)) / s_max
    ineq = [du.y.ravel(), du.yf]
    n_in = sum(a.size for a in ineq)
    s_c = jnp.maximum(s_max, sum(jnp.sum(a) for a in ineq) / max(n_in, 1)) / s_max
    E_d = jnp.max(jnp.concatenate([one, jnp.abs(r_d).ravel()])) / s_d
    sy = jnp.concatenate([one, (du.s * du.y).ravel(), du.sf * du.yf])
    mask = jnp.concatenate([jnp.zeros((1,), bool), jnp.ones((sy.shape[0] - 1,), bool)])
    E_dp = jnp.maximum(E_d, E_p)

    def error(barrier):
        return jnp.maximum(E_dp, jnp.max(jnp.where(mask, jnp.abs(sy - barrier), 0.0)) / s_c)

    return error


def _max_step(tau, *pairs):
    """The largest alpha in (0, 1] with v + alpha dv >= (1 - tau) v for every (v, dv) pair:
    the fraction to the boundary."""
    a = jnp.asarray(1.0, pairs[0][0].dtype)
    for v, dv in pairs:
        if v.size:
            a = jnp.minimum(a, jnp.min(jnp.where(dv < 0, tau * v / jnp.where(dv < 0, -dv, 1.0), 1.0)))
    return a


def _primal_residual(g, s):
    """g + s, with the round-off of evaluating g (below 100 eps max(1, |g|, s)) taken as 0.

    The dual step multiplies r_p by Sigma = y / s, which grows like 1 / mu near an active
    constraint: a round-off r_p of 3e-17 then moved y by 4e-7 every iteration, and the dual
    residual never fell below 5e-8 (tests/test_interior_point.py's LQ problem)."""
    r = g + s
    return jnp.where(jnp.abs(r) <= 100 * jnp.finfo(r.dtype).eps * jnp.maximum(1.0, jnp.maximum(jnp.abs(g), s)),
                     0.0, r)


def _round_off_zero(h):
    """h with the entries below 100 eps (absolute) taken as 0: the equalities' round-off,
    which rho would otherwise carry into the multipliers every iteration."""
    return jnp.where(jnp.abs(h) <= 100 * jnp.finfo(h.dtype).eps, 0.0, h)


def _centring(g, s, y, barrier):
    """Y r_p - r_c = y (g + s) - (s y - mu): the inequality terms of the condensed step."""
    return y * _primal_residual(g, s) - (s * y - barrier)


def _condensed(problem, X, U, params, t0, d: Derivatives, lin: _Linearized, du: _Duals, barrier, rho,
               curvature: bool) -> Derivatives:
    """The stage and final terms with (ds, dy, dlam) eliminated (module docstring)."""
    sig = du.y / du.s
    sigf = du.yf / du.sf
    wg = du.y + _centring(lin.g, du.s, du.y, barrier) / du.s
    wgf = du.yf + _centring(lin.gf, du.sf, du.yf, barrier) / du.sf
    lam_h = du.lam + rho * _round_off_zero(lin.h)
    lam_hf = du.lamf + rho * _round_off_zero(lin.hf)
    L = d.l_z + _mTv(lin.G, wg) + _mTv(lin.C, lam_h)
    H = d.l_zz + _AtDA(lin.G, sig) + rho * _AtDA(lin.C, jnp.ones_like(lin.h))
    Lf = d.lf_x + _mTv(lin.Gf, wgf) + _mTv(lin.Cf, lam_hf)
    Hf = d.lf_xx + _AtDA(lin.Gf, sigf) + rho * _AtDA(lin.Cf, jnp.ones_like(lin.hf))
    if curvature:
        Hc, Hcf = _curvature(problem, X, U, params, t0, du.y, lam_h, du.yf, lam_hf)
        H, Hf = H + Hc, Hf + Hcf
    return Derivatives(f_z=d.f_z, l_z=L, l_zz=0.5 * (H + jnp.swapaxes(H, -1, -2)), lf_x=Lf,
                       lf_xx=0.5 * (Hf + Hf.T))


def cost_scales(problem: Problem, X, U, params, t0):
    """(scale, curvature) of the cost at (X, U): the iteration multiplies the cost by
    ``scale = 1 / max(1, running)``, running the largest second derivative of the running
    costs (their units: an input cost R u^2 has R there; a terminal weight does not set
    them), and the equalities' penalty by ``curvature = max(1, scale * H)``, H the largest
    of the running and final costs' (the multipliers' contraction is 1 / (1 + rho / H)).
    The barrier weight, Tassa's regularization and the tolerances are absolute: without
    the scale the iteration depended on the units of the cost (module docstring)."""
    _, l_zz, _, lf_xx = cost_derivatives(problem, X, U, params, t0)
    one = jnp.ones((), X.dtype)
    running = jnp.max(jnp.abs(l_zz))
    H = jnp.maximum(running, jnp.max(jnp.abs(lf_xx)))
    scale = 1 / jnp.where(jnp.isfinite(running) & (running > 1), running, one)
    curvature = jnp.where(jnp.isfinite(H), jnp.maximum(scale * H, 1.0), one)
    return scale.astype(X.dtype), curvature.astype(X.dtype)


def _scaled(d: Derivatives, scale) -> Derivatives:
    return d._replace(l_z=scale * d.l_z, l_zz=scale * d.l_zz, lf_x=scale * d.lf_x, lf_xx=scale * d.lf_xx)


def _merit(cost, g, h, gf, hf, s, sf, barrier, du: _Duals, rho, gaps=None):
    """(theta, phi) of the filter: theta = sum |g + s| (+ sum |c| over the gaps of multiple
    shooting), the inequalities' (and the dynamics') residual (their linearization is exact
    in the step); phi = J - mu sum log s + lam^T h + rho / 2 |h|^2,
    the barrier cost with the equalities' augmented Lagrangian at the multipliers of the
    step (the function whose Newton step the equality part of the step is)."""
    theta = jnp.sum(jnp.abs(g + s)) + jnp.sum(jnp.abs(gf + sf))
    if gaps is not None:
        theta = theta + jnp.sum(jnp.abs(gaps))
    phi = (cost - barrier * (jnp.sum(jnp.log(s)) + jnp.sum(jnp.log(sf))) + jnp.sum(du.lam * h)
           + jnp.sum(du.lamf * hf) + 0.5 * rho * (jnp.sum(h * h) + jnp.sum(hf * hf)))
    return theta, phi


def initial_duals(problem: Problem, X, U, params, t0, barrier, multipliers=None, slacks=None) -> _Duals:
    """Slacks pushed off zero (IPOPT's rule: s = max(-g, 1e-2 max(1, |g|))) and centred duals
    y = mu / s, zero equality multipliers; or the warm start given."""
    v = constraint_values(problem, X, U, params, t0)

    def push(g):
        return jnp.maximum(-g, 1e-2 * jnp.maximum(1.0, jnp.abs(g)))

    s, sf = push(v.inequality), push(v.final_inequality)
    y, yf = barrier / s, barrier / sf
    lam, lamf = jnp.zeros_like(v.equality), jnp.zeros_like(v.final_equality)
    if slacks is not None:
        s = jnp.where(slacks.inequality > 0, slacks.inequality, s)
        sf = jnp.where(slacks.final_inequality > 0, slacks.final_inequality, sf)
    if multipliers is not None:
        y = jnp.where(multipliers.inequality > 0, multipliers.inequality, y)
        yf = jnp.where(multipliers.final_inequality > 0, multipliers.final_inequality, yf)
        lam, lamf = multipliers.equality.astype(lam.dtype), multipliers.final_equality.astype(lamf.dtype)
    return _Duals(s, y, lam, sf, yf, lamf)


class _BoundedParams(NamedTuple):
    params: Any
    t0: jax.Array
    lower: jax.Array  # (N, m), finite (a free component gets -1 below u)
    upper: jax.Array


@functools.lru_cache(maxsize=None)
def _with_bound_rows(problem: Problem) -> Problem:
    """`problem` with the input bounds as 2 m more stage inequalities (lower - u, u - upper),
    time-varying with params `_BoundedParams`. Cached, so that jit caches hit.

    Why: the box QP's clamped steps are not the Newton step of the KKT system, and with
    active bounds the iteration cycled (tests/test_interior_point.py's disc at |u| <= 2.2:
    200 iterations against 24 with the limits written as inequalities)."""

    def call(fun, *a, P):  # a = (x, u, t) or (x, t)
        return fun(*a, P.params) if problem.time_varying else fun(*a[:-1], P.params)

    def ineq(x, u, t, P: _BoundedParams):
        i = t - P.t0
        rows = jnp.concatenate([P.lower[i] - u, u - P.upper[i]])
        if problem.inequality is None:
            return rows
        return jnp.concatenate([jnp.asarray(call(problem.inequality, x, u, t, P=P), rows.dtype), rows])

    def stage_fn(fun):
        return None if fun is None else (lambda x, u, t, P: call(fun, x, u, t, P=P))

    def final_fn(fun):
        return None if fun is None else (lambda x, t, P: call(fun, x, t, P=P))

    return Problem(lambda x, u, t, P: problem.f(x, u, t, P.params), lambda x, u, t, P: problem.l(x, u, t, P.params),
                   lambda x, t, P: problem.lf(x, t, P.params), time_varying=True, inequality=ineq,
                   equality=stage_fn(problem.equality), final_inequality=final_fn(problem.final_inequality),
                   final_equality=final_fn(problem.final_equality), state=problem.state,
                   derivatives=problem.derivatives)


def _bounded(problem, X, U, params, options, bounds, t0, multipliers, penalties, kw) -> Solution:
    """`ip_iterate` with `bounds` as inequality rows (`_with_bound_rows`); the bound rows'
    duals and slacks are dropped from the returned `ConstraintInfo`. The inputs stay
    strictly inside (by about mu / y); `ip_tangent` holds those within 1e-6 of a bound."""
    lower, upper = bounds
    m = U.shape[1]
    # a free component gets a far row (slack about 1e10, dual mu / 1e10: no weight)
    lo = jnp.where(jnp.isfinite(lower), lower, -1e10).astype(U.dtype)
    hi = jnp.where(jnp.isfinite(upper), upper, 1e10).astype(U.dtype)
    t0 = jnp.asarray(t0, jnp.int32)
    wide = _with_bound_rows(problem)

    def widen(mult, fill):
        if mult is None:
            return None
        rows = jnp.full(mult.inequality.shape[:1] + (2 * m,), fill, mult.inequality.dtype)
        return mult._replace(inequality=jnp.concatenate([mult.inequality, rows], axis=1))

    P = _BoundedParams(params, t0, lo, hi)
    sol = ip_iterate(wide, X, U, P, options, bounds=None, t0=t0, multipliers=widen(multipliers, 0.0),
                     penalties=widen(penalties, 0.0), **kw)
    info = sol.constraints
    assert info is not None and info.slacks is not None
    p = info.multipliers.inequality.shape[1] - 2 * m
    def narrow(mm):
        return mm._replace(inequality=mm.inequality[:, :p])

    info = info._replace(multipliers=narrow(info.multipliers), penalties=narrow(info.penalties),
                         slacks=narrow(info.slacks))
    return sol._replace(constraints=info)


def ip_iterate(problem: Problem, X, U, params, options: Options, *, mu=None, start_ok=None, bounds=None, t0=0,
               multipliers=None, penalties=None, active=None, barrier=None) -> Solution:
    """The interior-point iteration from (X, U) (a rollout). Traceable. `mu`: Tassa's starting
    regularization; `multipliers`, `penalties`: a warm start of the duals and of the slacks
    (`Multipliers`-shaped, as `ConstraintInfo.multipliers` and `.penalties` return them: the
    slacks on the inequality rows of `penalties`; zero entries take the cold start's
    values), and with both given the barrier starts from their mean complementarity,
    clipped to [100 tol, barrier_init]; `barrier`: the starting barrier weight instead
    (default `InteriorPointOptions.barrier_init`); `bounds`: (lower, upper) input bounds,
    which become inequality rows (`_bounded`), so that the iteration itself has none."""
    ip = options.constraints
    assert isinstance(ip, InteriorPointOptions)
    if bounds is not None:
        return _bounded(problem, X, U, params, options, bounds, t0, multipliers, penalties,
                        {"mu": mu, "start_ok": start_ok, "active": active, "barrier": barrier})
    if options.backward_pass == "parallel":
        raise NotImplementedError("jilqr: InteriorPointOptions (the default for constrained problems) needs "
                                  "backward_pass='sequential'; for the parallel backward pass use "
                                  "Options(constraints=jilqr.ALOptions())")
    exact = ip.hessian == "exact"  # the dynamics' curvature too
    # "auto": the dynamics' curvature too, once the full steps' rate was seen to be linear;
    # without second derivatives (derivatives="fd") the constraints' curvature alone
    auto = ip.hessian == "auto" and problem.derivatives != "fd"
    if exact and problem.derivatives == "fd":
        raise NotImplementedError("InteriorPointOptions(hessian='exact') needs the dynamics' second "
                                  "derivatives, which Problem(derivatives='fd') does not provide; use "
                                  "InteriorPointOptions(hessian='constraints')")
    N, m = U.shape
    n = X.shape[-1]
    nt = problem.tangent_dim(n)
    dtype = X.dtype
    t0 = jnp.asarray(t0, jnp.int32)
    tol = jnp.maximum(jnp.asarray(ip.tol, dtype), 100 * jnp.finfo(dtype).eps)
    barrier_min = tol / 10
    # IPOPT's acceptable_tol (1e-6), at least 100 tol: float32's tol is 100 eps, and its dual
    # residual's round-off floor on the 7-DoF arm (1.3e-5) is above it
    acceptable = jnp.maximum(jnp.asarray(1e-6, dtype), 100 * tol)
    # rho multiplies the round-off of h (eps |x|) into the multipliers' step: at 6.7e7 the
    # dual residual of the point mass stalled at 2.5e-8; 1e6 (float64) keeps it below 1e-9.
    rho_max = 1e6 if jnp.finfo(dtype).bits >= 64 else 1e3

    # the iteration works on the cost times `scale` (`cost_scales`): its multipliers and
    # barrier weight are those of the scaled cost, and go in and out divided by it
    scale, curvature = cost_scales(problem, X, U, params, t0)

    def penalty(barrier):  # rho grows as mu falls: the multipliers' contraction 1 / (1 + rho sigma)
        return curvature * jnp.clip(ip.equality_penalty * ip.barrier_init / barrier, ip.equality_penalty, rho_max)
    mu0 = jnp.asarray(ip.barrier_init, dtype) if barrier is None else scale * jnp.asarray(barrier, dtype)
    cost = scale * trajectory_cost(problem, X, U, params, t0)
    if multipliers is not None:
        multipliers = jax.tree.map(lambda a: scale * a, multipliers)
    slacks = None if penalties is None else penalties._replace(equality=penalties.equality * 0,
                                                               final_equality=penalties.final_equality * 0)
    duals = initial_duals(problem, X, U, params, t0, mu0, multipliers, slacks)
    if barrier is None and multipliers is not None and penalties is not None:
        # A warm start (an MPC step, `solve_from` with duals): mu from its complementarity,
        # at least 100 tol and at most barrier_init.
        sy = jnp.concatenate([(duals.s * duals.y).ravel(), duals.sf * duals.yf])
        warm = jnp.any(jnp.concatenate([jnp.zeros((1,), bool)] + [(a > 0).ravel() for a in penalties]))
        mean = jnp.sum(sy) / max(sy.shape[0], 1)
        mu0 = jnp.where(warm, jnp.clip(mean, 100 * ip.tol, ip.barrier_init), mu0)
    ok0 = jnp.isfinite(cost) & jnp.all(jnp.isfinite(X))
    if start_ok is not None:
        ok0 = ok0 & start_ok
    gaps0 = None
    if options.shooting == "multiple":  # (X, U) keeps its gaps, closed by the forward pass (`_shooting`)
        gaps0, ok0 = start_gaps(problem, X, U, params, t0, ok0)
    reg0 = jnp.asarray(options.mu_init if mu is None else mu, dtype)
    lin_shape = jax.eval_shape(lambda X, U, p: linearize(problem, X, U, p, t0), X, U, params)
    der_shape = jax.eval_shape(lambda X, U, p: derivatives(problem, X, U, p, t0), X, U, params)
    zeros = lambda tree: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), tree)  # noqa: E731
    init = _Carry(
        X=X, U=U, cost=cost, duals=duals, derivs=zeros(der_shape), lin=zeros(lin_shape), stale=jnp.array(True),
        K=jnp.zeros((N, m, nt), dtype), k=jnp.zeros((N, m), dtype), barrier=mu0, reg=reg0,
        delta=jnp.asarray(1.0, dtype), filter=jnp.full((_FILTER, 2), jnp.inf, dtype),
        filter_at=jnp.asarray(0, jnp.int32), updates=jnp.asarray(0, jnp.int32),
        kkt=jnp.asarray(jnp.inf, dtype), kkt_prev=jnp.asarray(jnp.inf, dtype), gauss_newton=jnp.array(False),
        full=jnp.array(False), newton=jnp.array(False),
        iteration=jnp.asarray(0, jnp.int32),
        status=jnp.where(ok0, Status.MAX_ITERATIONS, Status.NONFINITE).astype(jnp.int32),
        done=~ok0 if active is None else ~ok0 | ~active, history=History.empty(options.max_iterations, dtype),
        gaps=gaps0)
    alphas = jnp.asarray(options.alphas, dtype)
    second_fn = dynamics_curvature(problem, params, n) if exact else None

    def body(c: _Carry) -> _Carry:
        derivs, lin = jax.lax.cond(
            c.stale, lambda: (_scaled(derivatives(problem, c.X, c.U, params, t0), scale),
                              linearize(problem, c.X, c.U, params, t0)),
            lambda: (c.derivs, c.lin))
        du = c.duals
        # The barrier schedule (IPOPT's monotone rule), at most a few updates per iteration.
        barrier, updates = c.barrier, c.updates
        kkt_error = _kkt_errors(derivs, lin, du, c.gaps)
        E_mu, E_0 = kkt_error(barrier), kkt_error(0.0)
        fresh = jnp.array(False)
        for _ in range(4):
            up = (E_mu <= ip.kappa_eps * barrier) & (barrier > barrier_min) & (E_0 > tol)
            new = jnp.maximum(barrier_min, jnp.minimum(ip.kappa_mu * barrier, barrier**ip.theta_mu))
            barrier = jnp.where(up, new, barrier)
            updates = updates + up.astype(jnp.int32)
            fresh = fresh | up
            E_mu = jnp.where(up, kkt_error(barrier), E_mu)
        # IPOPT's "acceptable" exit, at its acceptable_tol (1e-6, at least 100 tol): the KKT
        # error stalled (no 10 % decrease in an iteration, or a line search that found no
        # step, as IPOPT stops where its line search fails at an acceptable point) with the
        # constraints met to tol. Near an active constraint y / s grows like 1 / mu, and the
        # round-off of the condensed step then left the dual residual of the disc problem at
        # 2.5e-8 for 180 iterations; in float32 the arm's stayed at 1.3e-5, above tol.
        E_p = _primal_error(lin, du, c.gaps)
        rejected = ~c.stale  # the last iteration's line search found no step (stale = accepted)
        stalled = (E_0 <= acceptable) & ((E_0 >= 0.9 * c.kkt_prev) | rejected) & (E_p <= tol)
        converged = (E_0 <= tol) | stalled
        filt = jnp.where(fresh, jnp.inf, c.filter)  # IPOPT resets the filter with mu
        tau = jnp.maximum(ip.tau_min, 1.0 - barrier)
        rho = penalty(barrier)

        second = None if second_fn is None else (second_fn, curvature_points(problem, c.X, c.U, t0))
        # The constraints' (and with "exact" the dynamics') curvature, and the Gauss-Newton
        # terms alone where that backward pass fails (an indefinite stage near a concave
        # obstacle): Tassa's regularization then rises only where neither is positive definite.
        cd_gn = _condensed(problem, c.X, c.U, params, t0, derivs, lin, du, barrier, rho, False)
        gn_phase, newton = jnp.array(True), c.newton
        if ip.hessian == "gauss-newton":
            bp = backward_pass(cd_gn, c.reg, qp=options.qp, gaps=c.gaps)
        else:
            cd = _condensed(problem, c.X, c.U, params, t0, derivs, lin, du, barrier, rho, True)
            # Gauss-Newton for the rest of the barrier phase once the curvature's pass failed
            gn_phase = c.gauss_newton & ~fresh
            cd = jax.tree.map(lambda a, b: jnp.where(gn_phase, a, b), cd_gn, cd)
            if auto:
                # Near the solution (KKT error at most 1e-2), a full step that took off less
                # than half of it: the neglected costate terms set a linear rate (the
                # fingerprint's unicycle around a disc: 7 % per iteration, unconverged after
                # 600; 111 with them). From then on the dynamics' curvature is added wherever
                # that backward pass succeeds (near a concave obstacle it may not: the step
                # is then the constraints' one).
                newton = c.newton | (c.full & (E_0 <= 1e-2) & (E_0 < c.kkt_prev) & (E_0 > 0.5 * c.kkt_prev))

                # The constraints' pass, and the one with the dynamics' curvature where it is
                # wanted and succeeds; under vmap only the members that want it pay for it
                # (`update_if`: the dynamics' Hessians cost the 7-DoF arm 6 times its iteration).
                bp = backward_pass(cd, c.reg, qp=options.qp, gaps=c.gaps)

                def with_dynamics(bp, cd, reg, X, U, params, t0, gaps):
                    pts = (dynamics_curvature(problem, params, n), curvature_points(problem, X, U, t0))
                    b = backward_pass(cd, reg, second_order=pts, qp=options.qp, gaps=gaps)
                    return jax.tree.map(lambda a, o: jnp.where(b.ok, a, o), b, bp)

                bp = update_if(newton & ~gn_phase, with_dynamics, bp, cd, c.reg, c.X, c.U, params, t0, c.gaps,
                               batched=options.batch_decisions)
            else:
                newton = c.newton
                bp = backward_pass(cd, c.reg, second_order=second, qp=options.qp, gaps=c.gaps)
            curv_failed = ~bp.ok & ~gn_phase
            bp = jax.lax.cond(curv_failed, lambda: backward_pass(cd_gn, c.reg, qp=options.qp, gaps=c.gaps),
                              lambda: bp)
            gn_phase = gn_phase | curv_failed

        theta0, phi0 = _merit(c.cost, lin.g, lin.h, lin.gf, lin.hf, du.s, du.sf, barrier, du, rho, c.gaps)
        theta_max = _THETA_GROWTH * jnp.maximum(1.0, theta0)

        # The slacks' and duals' steps are linear in alpha (so is dz(alpha) of the linear
        # model): s(alpha) = s + alpha ds, y(alpha) = y + alpha dy. The primal step is at
        # most alpha_s, the largest that keeps s >= (1 - tau) s (IPOPT's alpha_max: the
        # line search tries the fractions `Options.alphas` of it); the duals take their own
        # largest step alpha_y, whatever the primal backtracking (IPOPT's alpha_z).
        dz1, dzf1 = _linear_step(derivs.f_z, bp.K, bp.k, jnp.asarray(1.0, dtype), c.gaps)
        Gdz1, Gdzf1 = _mv(lin.G, dz1), _mv(lin.Gf, dzf1)
        ds = -_primal_residual(lin.g, du.s) - Gdz1
        dsf = -_primal_residual(lin.gf, du.sf) - Gdzf1
        dy = (_centring(lin.g, du.s, du.y, barrier) + du.y * Gdz1) / du.s
        dyf = (_centring(lin.gf, du.sf, du.yf, barrier) + du.yf * Gdzf1) / du.sf
        alpha_s = _max_step(tau, (du.s, ds), (du.sf, dsf))
        alpha_y = _max_step(tau, (du.y, dy), (du.yf, dyf))
        y_step, yf_step = du.y + alpha_y * dy, du.yf + alpha_y * dyf

        # gaps above tol: the trial nodes move by the linear step; below, the closing rollout
        node_steps = None if c.gaps is None else largest_gap(c.gaps) > tol

        def trial(frac):
            alpha = frac * alpha_s
            dz, dzf = _linear_step(derivs.f_z, bp.K, bp.k, alpha, c.gaps)
            if c.gaps is None:
                Xn, Un, Jn = forward_pass(problem, c.X, c.U, bp.K, bp.k, alpha, params, t0=t0)
                gaps_n = None
            else:
                Xn, Un, Jn, gaps_n = jax.lax.cond(
                    node_steps,
                    lambda: node_step(problem, c.X, c.U, dz, dzf, params, t0),
                    lambda: forward_pass(problem, c.X, c.U, bp.K, bp.k, alpha, params, t0=t0,
                                         gaps=c.gaps))
            Jn = scale * Jn
            v = constraint_values(problem, Xn, Un, params, t0)
            # The slack of a constraint that the new point meets by more than the linear
            # model says is raised to -g (a "magic step": g + s and -mu log s both fall).
            s = jnp.maximum(du.s + alpha * ds, -v.inequality)
            sf = jnp.maximum(du.sf + alpha * dsf, -v.final_inequality)
            # IPOPT's safeguard: keep s y within a factor kappa_sigma of mu.
            ks = 1e10
            s_safe = jnp.where(s > 0, s, 1.0)
            sf_safe = jnp.where(sf > 0, sf, 1.0)
            y = jnp.clip(y_step, barrier / (ks * s_safe), ks * barrier / s_safe)
            yf = jnp.clip(yf_step, barrier / (ks * sf_safe), ks * barrier / sf_safe)
            lam = du.lam + rho * (alpha * _round_off_zero(lin.h) + _mv(lin.C, dz))
            lamf = du.lamf + rho * (alpha * _round_off_zero(lin.hf) + _mv(lin.Cf, dzf))
            inside = jnp.all(s > 0) & jnp.all(sf > 0)  # s >= (1 - tau) s: alpha <= alpha_s
            theta, phi = _merit(Jn, v.inequality, v.equality, v.final_inequality, v.final_equality, s_safe, sf_safe,
                                barrier, du, rho, gaps_n)
            finite = jnp.isfinite(theta) & jnp.isfinite(phi) & jnp.all(jnp.isfinite(Xn))
            for a in (y, yf, lam, lamf):
                finite = finite & jnp.all(jnp.isfinite(a))
            gamma_t, gamma_p = 1e-5, 1e-5
            better = (theta <= (1 - gamma_t) * theta0) | (phi <= phi0 - gamma_p * theta0)
            not_dominated = jnp.all((theta < filt[:, 0]) | (phi < filt[:, 1]))
            ok = inside & finite & better & not_dominated & (theta <= theta_max)
            return ok, (Xn, Un, Jn, _Duals(s, y, lam, sf, yf, lamf), theta, phi, gaps_n)

        if options.line_search == "sequential":
            # One step size after the other, largest first, up to the first acceptable one:
            # the trial traced once (the constrained 7-DoF arm's first call 13 s against 47 s
            # staged), and the fewest rollouts where the full step is often shortened.
            def next_trial(carry):
                j, _, _ = carry
                ok, out = trial(alphas[j])
                return j + 1, ok, out

            blank = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(trial, alphas[0])[1])
            j_end, ok_any, pick = jax.lax.while_loop(
                lambda carry: ~carry[1] & (carry[0] < len(options.alphas)), next_trial,
                (jnp.asarray(0), jnp.array(False), blank))
            i = j_end - 1
        else:
            # Staged, as Options(line_search="staged"): the full step first, and the parallel
            # search (vmap) over the other step sizes only where it is rejected (near the
            # solution almost never). Under vmap the cond becomes a select: the parallel search.
            ok1, out1 = trial(alphas[0])

            def rest():
                oks, outs = jax.vmap(trial)(alphas[1:])
                j = jnp.argmax(oks)
                return oks[j], jax.tree.map(lambda a: a[j], outs), j + 1

            if len(options.alphas) > 1:
                ok_any, pick, i = jax.lax.cond(ok1, lambda: (ok1, out1, jnp.asarray(0)), rest)
            else:
                ok_any, pick, i = ok1, out1, jnp.asarray(0)
        found = ok_any & bp.ok
        Xn, Un, Jn, dn, theta, phi, gaps_n = pick
        accepted = found & ~converged
        # the filter takes the current point after a step that did not decrease phi
        add = accepted & (phi > phi0 - 1e-5 * theta0)
        entry = jnp.stack([(1 - 1e-5) * theta0, phi0 - 1e-5 * theta0])
        filt = jnp.where(add, filt.at[c.filter_at % _FILTER].set(entry), filt)
        filter_at = c.filter_at + add.astype(jnp.int32)

        reg_up, delta_up = _increase_mu(c.reg, c.delta, options)
        reg_down, delta_down = _decrease_mu(c.reg, c.delta, options)
        reg = jnp.where(accepted, reg_down, reg_up)
        delta = jnp.where(accepted, delta_down, delta_up)
        too_regularized = ~converged & ~accepted & (reg > options.mu_max)
        iteration = jnp.where(converged, c.iteration, c.iteration + 1)
        status = jnp.where(converged, Status.CONVERGED, c.status)
        status = jnp.where(too_regularized, Status.REGULARIZATION_LIMIT, status).astype(jnp.int32)
        done = converged | too_regularized | (iteration >= options.max_iterations)
        h = c.history
        a_taken = alpha_s * alphas[i]
        j = jnp.minimum(c.iteration, options.max_iterations - 1)
        record = ~converged
        history = History(
            cost=h.cost.at[j].set(jnp.where(record, jnp.where(accepted, Jn, c.cost) / scale, h.cost[j])),
            mu=h.mu.at[j].set(jnp.where(record, c.reg, h.mu[j])),
            alpha=h.alpha.at[j].set(jnp.where(record & accepted, a_taken, h.alpha[j])),
            expected_reduction=h.expected_reduction.at[j].set(
                jnp.where(record, -(a_taken * bp.dV1 + a_taken**2 * bp.dV2) / scale, h.expected_reduction[j])),
            actual_reduction=h.actual_reduction.at[j].set(
                jnp.where(record & accepted, (c.cost - Jn) / scale, h.actual_reduction[j])),
            accepted=h.accepted.at[j].set(jnp.where(record, accepted, h.accepted[j])),
        )
        sel = lambda a, b: jax.tree.map(lambda u, v: jnp.where(accepted, u, v), a, b)  # noqa: E731
        return _Carry(
            X=sel(Xn, c.X), U=sel(Un, c.U), cost=sel(Jn, c.cost), duals=sel(dn, du), derivs=derivs, lin=lin,
            stale=accepted, K=jnp.where(bp.ok, bp.K, c.K), k=jnp.where(bp.ok, bp.k, c.k), barrier=barrier,
            reg=jnp.where(converged, c.reg, reg), delta=jnp.where(converged, c.delta, delta), filter=filt,
            filter_at=filter_at, updates=updates, kkt=E_0,
            kkt_prev=jnp.where(accepted, E_0, c.kkt_prev), gauss_newton=gn_phase,
            full=jnp.where(accepted, a_taken >= 1, c.full), newton=newton, iteration=iteration,
            status=status, done=done, history=history, gaps=None if c.gaps is None else sel(gaps_n, c.gaps))

    c = jax.lax.while_loop(lambda c: ~c.done, body, init)
    vals = constraint_values(problem, c.X, c.U, params, t0)
    violation = max_violation(vals)
    status = jnp.where((c.status != Status.CONVERGED) & (c.status != Status.NONFINITE) & (violation > ip.tol),
                       Status.CONSTRAINT_VIOLATION, c.status).astype(jnp.int32)
    du = c.duals
    mult = Multipliers(du.y / scale, du.lam / scale, du.yf / scale, du.lamf / scale)
    slacks = Multipliers(du.s, jnp.zeros_like(du.lam), du.sf, jnp.zeros_like(du.lamf))
    rho = penalty(c.barrier)
    # `penalties` carries the slacks on the inequality rows: what MPC shifts and hands back
    # as the next step's warm start (`ip_iterate`'s `penalties`).
    pen = Multipliers(du.s, jnp.full_like(du.lam, rho), du.sf, jnp.full_like(du.lamf, rho))
    info = ConstraintInfo(violation=violation, multipliers=mult, penalties=pen, outer_iterations=c.updates,
                          inner_iterations=c.iteration, slacks=slacks, barrier=c.barrier / scale,
                          kkt_error=c.kkt)
    return Solution(X=c.X, U=c.U, K=c.K, k=c.k, cost=trajectory_cost(problem, c.X, c.U, params, t0),
                    iterations=c.iteration, converged=status == Status.CONVERGED, status=status, mu=c.reg,
                    history=c.history, constraints=info,
                    gap=jnp.zeros((), dtype) if c.gaps is None else largest_gap(c.gaps))


def ip_tangent_point(sol: Solution, bounds) -> Solution:
    """`sol` as `_kkt.constrained_tangent` should see it: the duals of the inequalities that
    complementarity calls inactive (y <= s) set to zero, and inputs within 1e-6 (relative)
    of a bound put on it, so that the tangent holds exactly the active set."""
    sol = ip_multipliers_for_tangent(sol)
    if bounds is None:
        return sol
    lower, upper = bounds
    near_lo = jnp.isfinite(lower) & (sol.U - lower <= 1e-6 * (1 + jnp.abs(lower)))
    near_hi = jnp.isfinite(upper) & (upper - sol.U <= 1e-6 * (1 + jnp.abs(upper)))
    return sol._replace(U=jnp.where(near_lo, lower, jnp.where(near_hi, upper, sol.U)))


def ip_multipliers_for_tangent(sol: Solution) -> Solution:
    """`sol` with the duals of the inequalities that complementarity calls inactive (y <= s)
    set to zero, so that `_kkt.constrained_tangent` holds exactly the active set."""
    info = sol.constraints
    assert info is not None and info.slacks is not None
    m, s = info.multipliers, info.slacks
    mult = m._replace(inequality=jnp.where(m.inequality > s.inequality, m.inequality, 0.0),
                      final_inequality=jnp.where(m.final_inequality > s.final_inequality, m.final_inequality, 0.0))
    return sol._replace(constraints=info._replace(multipliers=mult))
