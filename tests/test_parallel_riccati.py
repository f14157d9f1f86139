"""The parallel-in-time backward pass (jilqr._parallel_riccati.py, docs/design.md "Parallel-in-time backward pass") against
the sequential one: random LQ stage data in float64 (1e-10) and float32 (a bound in eps),
the acrobot's derivatives, mu > 0 (documented difference), ok when Q_uu is not positive
definite, the unsupported combinations, and a solve end to end."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import PENDULUM, pendulum_params
from hypothesis import given, settings
from hypothesis import strategies as st

import jilqr
from jilqr._backward_pass import gain_solver
from jilqr._parallel_riccati import combine, parallel_backward_sweep, small_inverse, stage_elements
from jilqr.parts import backward_pass

jit_stage_elements = jax.jit(stage_elements)  # eagerly, each of its operations compiles on its own


def random_derivatives(seed, N, n, m, rho=1.1, dtype=np.float64):
    """Stage data of a random LQ subproblem: convex stage Hessians, dynamics with spectral
    radius `rho` (slightly unstable by default), nonzero linear terms."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N, n, n))
    A = rho * A / np.max(np.abs(np.linalg.eigvals(A)), axis=-1)[:, None, None]
    B = rng.normal(size=(N, n, m))
    Gh = rng.normal(size=(N, n + m, n + m))
    H = Gh @ np.swapaxes(Gh, -1, -2) / (n + m) + 0.1 * np.eye(n + m)
    Gf = rng.normal(size=(n, n))
    d = jilqr.parts.Derivatives(
        f_z=np.concatenate([A, B], axis=-1), l_z=rng.normal(size=(N, n + m)), l_zz=H,
        lf_x=rng.normal(size=n), lf_xx=Gf @ Gf.T + 0.1 * np.eye(n))
    return jax.tree.map(lambda a: jnp.asarray(a, dtype), d)


def rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


FIELDS = ("K", "k", "dV1", "dV2")

# Compiling the associative scan takes seconds (it inlines the combination ~2 log2 N
# times), so every test goes through one jitted function per (shape, dtype), cached here.
_PASSES = {}


def passes(d, mu=0.0):
    """(sequential, raw parallel `ParallelRiccatiResult`, backward_pass(method='parallel')) at mu."""
    key = (d.f_z.shape, d.f_z.dtype)
    if key not in _PASSES:
        m = d.f_z.shape[-1] - d.f_z.shape[-2]

        def run(d, mu):
            G = jnp.einsum("tnm,tnz->tmz", d.f_u, d.f_z)
            raw = parallel_backward_sweep(d.f_z, d.l_z, d.l_zz, d.lf_x, d.lf_xx, gain_solver(m, False), G=G, mu=mu)
            # unroll=1: the same results, a faster compile
            return backward_pass(d, mu, unroll=1), raw, backward_pass(d, mu, method="parallel", unroll=1)

        _PASSES[key] = jax.jit(run)
    return _PASSES[key](d, jnp.asarray(mu, d.f_z.dtype))


def errors(par, seq):
    return {f: rel_err(getattr(par, f), getattr(seq, f)) for f in FIELDS}


@pytest.mark.parametrize("N, n, m", [(9, 4, 1), (9, 3, 2)])
@settings(deadline=None, max_examples=5)
@given(seed=st.integers(0, 2**31 - 1))
def test_parallel_equals_sequential_float64(N, n, m, seed):
    seq, raw, par = passes(random_derivatives(seed, N, n, m))
    assert bool(seq.ok) and bool(raw.ok)  # the parallel pass itself, not the fallback
    for f, e in errors(raw, seq).items():
        assert e < 1e-10, (f, e)
    for f, e in errors(par, seq).items():
        assert e < 1e-10, (f, e)


def test_parallel_values_equal_the_riccati_recursion():
    """V_x, V_xx at every stage against a plain numpy Riccati recursion (K = -Q_uu^-1 Q_ux)."""
    N, n, m = 9, 3, 2
    d = random_derivatives(7, N, n, m)
    _, r, _ = passes(d)
    Vx, Vxx = np.asarray(d.lf_x), np.asarray(d.lf_xx)
    F, L, H = (np.asarray(a) for a in (d.f_z, d.l_z, d.l_zz))
    for i in range(N, -1, -1):
        np.testing.assert_allclose(r.V_x[i], Vx, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(r.V_xx[i], Vxx, rtol=1e-11, atol=1e-11)
        if i == 0:
            break
        Qz = L[i - 1] + F[i - 1].T @ Vx
        Qzz = H[i - 1] + F[i - 1].T @ Vxx @ F[i - 1]
        Kk = -np.linalg.solve(Qzz[n:, n:], np.column_stack([Qzz[n:, :n], Qz[n:]]))
        Vx = Qz[:n] + Qzz[:n, n:] @ Kk[:, -1]
        Vxx = Qzz[:n, :n] + Qzz[:n, n:] @ Kk[:, :n]
        Vxx = 0.5 * (Vxx + Vxx.T)


@pytest.mark.parametrize("N, n, m", [(9, 3, 2)])
def test_parallel_float32_within_an_eps_bound(N, n, m):
    """float32: both passes against the float64 sequential pass. Each is a sequence of about
    N stage operations whose round-off (relative eps32 = 1.2e-7 each, amplified by the
    condition of the stage solves, here O(10)) adds up to O(N * 10 * eps): the bound is
    10 * (N + 1) * eps32, i.e. 1.2e-5 at N = 9. The parallel pass must
    also stay within 10x the sequential pass's own float32 error (or within 100 eps)."""
    eps = float(np.finfo(np.float32).eps)
    ref = passes(random_derivatives(3, N, n, m, rho=1.0))[0]
    seq, raw, _ = passes(random_derivatives(3, N, n, m, rho=1.0, dtype=np.float32))
    assert raw.K.dtype == jnp.float32 and bool(raw.ok)
    e_seq, e_par = errors(seq, ref), errors(raw, ref)
    bound = 10 * (N + 1) * eps
    for f in FIELDS:
        assert e_seq[f] < bound, (f, e_seq[f], bound)
        assert e_par[f] < bound, (f, e_par[f], bound)
        assert e_par[f] < max(10 * e_seq[f], 100 * eps), (f, e_par[f], e_seq[f])


def _acrobot_derivatives(N):
    from jilqr.systems import acrobot
    problem, p = acrobot.problem(), acrobot.default_params(jnp.float64)
    U = 3.0 * jnp.sin(jnp.linspace(0.0, 6.28, N))[:, None]

    @jax.jit
    def run(U):
        X, _ = jilqr.rollout(problem, acrobot.x0(jnp.float64), U, p)
        return jilqr.parts.derivatives(problem, X, U, p)

    return run(U)


def test_parallel_on_acrobot_derivatives():
    seq, raw, _ = passes(_acrobot_derivatives(9))  # shares the compiled (9, 4, 1) case
    assert bool(raw.ok)
    for f, e in errors(raw, seq).items():
        assert e < 1e-10, (f, e)


def test_mu_positive_changes_only_the_gains_in_the_parallel_pass():
    """For mu > 0 the sequential value update evaluates the regularized gains (eq. 7), the
    parallel pass keeps the unregularized optimal V: equal at the last stage (V' = lf
    there), different before. The parallel gains are those of the mu = 0 values, i.e. its K
    at mu > 0 is the sequential stage formula applied to the mu = 0 value functions."""
    N, n, m = 9, 3, 2
    d = random_derivatives(11, N, n, m)
    mu = 0.5
    seq, raw, par = passes(d, mu)
    np.testing.assert_allclose(raw.K[-1], seq.K[-1], rtol=1e-12, atol=1e-12)
    assert rel_err(raw.K[0], seq.K[0]) > 1e-4  # documented: not the sequential regularized pass
    assert rel_err(par.K, raw.K) == 0.0  # backward_pass(method='parallel') computes that too
    # V of the parallel pass does not depend on mu
    raw0 = passes(d, 0.0)[1]
    np.testing.assert_allclose(raw.V_xx, raw0.V_xx, rtol=0, atol=0)


def test_not_positive_definite_gives_ok_false_like_the_sequential_pass():
    N, n, m = 9, 3, 2
    d = random_derivatives(5, N, n, m)
    # an indefinite final cost: Q_uu of the last stage is not PD
    bad = d._replace(lf_xx=d.lf_xx - 1e3 * jnp.eye(n))
    seq, raw, par = passes(bad)
    assert not bool(seq.ok) and not bool(raw.ok) and not bool(par.ok)
    # and one stage in the middle: l_uu very negative there
    bad = d._replace(l_zz=d.l_zz.at[4, n:, n:].add(-1e3 * jnp.eye(m)))
    seq, raw, par = passes(bad)
    assert not bool(seq.ok) and not bool(raw.ok) and not bool(par.ok)


def test_negative_l_uu_with_positive_Q_uu_falls_back_to_the_sequential_pass():
    """The stage element needs l_uu PD; with l_uu < 0 but Q_uu > 0 the sequential pass is
    fine, the raw parallel pass reports ok False, and backward_pass(method='parallel')
    returns the sequential result."""
    N, n, m = 9, 3, 2
    d = random_derivatives(9, N, n, m)
    H = d.l_zz.at[8, n:, n:].add(-d.l_zz[8, n:, n:] - 1e-3 * jnp.eye(m))  # l_uu = -1e-3 I at the last stage
    d = d._replace(l_zz=H, lf_xx=d.lf_xx + 10 * jnp.eye(n))
    seq, raw, par = passes(d)
    assert bool(seq.ok)
    assert not bool(jnp.all(jit_stage_elements(d.f_z, d.l_z, d.l_zz)[1]))
    assert not bool(raw.ok)
    assert bool(par.ok)
    for f, e in errors(par, seq).items():
        assert e < 1e-12, (f, e)


def test_combine_is_associative_and_small_inverse_pivots():
    d = random_derivatives(2, 3, 3, 2)
    e, _ = jax.tree.map(np.asarray, jit_stage_elements(d.f_z, d.l_z, d.l_zz))  # numpy: slicing compiles nothing
    one = [jax.tree.map(lambda a: a[i], e) for i in range(3)]
    c = jax.jit(combine)
    left = c(c(one[0], one[1]), one[2])
    right = c(one[0], c(one[1], one[2]))
    for a, b in zip(left, right):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11)
    # a zero leading pivot (needs the row swap)
    A = jnp.asarray([[0.0, 1.0, 2.0], [1.0, 0.0, 3.0], [4.0, -2.0, 0.5]])
    np.testing.assert_allclose(jax.jit(small_inverse)(A[None])[0], np.linalg.inv(A), rtol=1e-13, atol=1e-13)


def test_unsupported_combinations_raise():
    d = random_derivatives(1, 4, 2, 1)
    with pytest.raises(NotImplementedError, match="input bounds"):
        backward_pass(d, 0.0, bounds=(-jnp.ones((4, 1)), jnp.ones((4, 1))), method="parallel")
    with pytest.raises(NotImplementedError, match="exact"):
        backward_pass(d, 0.0, second_order=(lambda V, xs: jnp.zeros((3, 3)), None), method="parallel")
    with pytest.raises(ValueError, match="method"):
        backward_pass(d, 0.0, method="tree")
    with pytest.raises(NotImplementedError, match="exact"):
        jilqr.Options(backward_pass="parallel", hessian="exact")
    with pytest.raises(ValueError, match="backward_pass"):
        jilqr.Options(backward_pass="tree")
    p = pendulum_params()
    with pytest.raises(NotImplementedError, match="input bounds"):
        jilqr.solve(PENDULUM, jnp.zeros(2), jnp.zeros((5, 1)), p, jilqr.Options(backward_pass="parallel"),
                    bounds=(-1.0, 1.0))


def test_solve_with_the_parallel_pass_matches_the_sequential_one():
    """End to end: the same iterations, cost and gains as the sequential pass, from mu = 0
    (mu stays 0: the parallel pass is the one compared) and from mu = 1 (iterate falls back
    to the sequential pass while mu > 0). `solve_from` takes mu traced: one compile each."""
    p = pendulum_params()
    U0 = jnp.zeros((30, 1))
    X0, _ = jilqr.rollout(PENDULUM, jnp.zeros(2), U0, p)
    seq, par = jilqr.Options(), jilqr.Options(backward_pass="parallel")
    for mu in (0.0, 1.0):
        a = jilqr.solve_from(PENDULUM, X0, U0, p, seq, mu=mu)
        b = jilqr.solve_from(PENDULUM, X0, U0, p, par, mu=mu)
        assert a.status_name == "converged" and int(a.iterations) > 3
        if mu == 0.0:
            assert np.all(np.asarray(a.history.mu)[: int(a.iterations)] == 0.0)
        else:
            assert np.any(np.asarray(a.history.mu)[: int(a.iterations)] > 0.0)
        assert int(a.iterations) == int(b.iterations)
        np.testing.assert_allclose(b.cost, a.cost, rtol=1e-10)
        np.testing.assert_allclose(b.U, a.U, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(b.K, a.K, rtol=1e-8, atol=1e-10)
