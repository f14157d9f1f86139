"""Model correction in the closed loop (jilqr/mpc/): the warm start after an
estimate jump (the open-loop fallback), counting solves that could not start, general
constraints, and the identification phase (`ParameterEstimator.identify_steps`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CORRECTION_IDENT as IDENT
from helpers import CORRECTION_N as N
from helpers import CORRECTION_OPTS as OPTS
from helpers import CORRECTION_PARAMS as PARAMS
from helpers import PENDULUM, pendulum_params
from helpers import correction_run_fixed as _fixed

import jilqr
from jilqr.mpc._warm_start import FeedbackWarmStart


def _plan_with_huge_gains(gain=1e8):
    """A pendulum plan that is a rollout of its inputs under the nominal model, with
    feedback gains so large that any deviation from the plan blows up."""
    p = pendulum_params()
    U = 0.5 * jnp.sin(jnp.arange(N, dtype=jnp.float64))[:, None]
    X, _ = jilqr.rollout(PENDULUM, jnp.array([0.1, 0.0]), U, p)
    state = jilqr.mpc.init_state(PENDULUM, X[0], U, p, correction=PARAMS)
    return p, state._replace(K=jnp.full((N, 1, 2), gain))


def test_warm_start_falls_back_to_the_open_loop_rollout():
    """After a jump of the estimate, the plan's feedback law rolled out under the new model
    can overflow (a cost of inf, a solve that cannot start); the warm start is then the
    open-loop rollout of the plan's inputs under the new model (reference: jilqr.rollout).
    Where the model did not change, the feedback rollout reproduces the plan, gains or not."""
    from jilqr.parts import forward_pass

    p, state = _plan_with_huge_gains()
    heavy = dict(p, mass=1.3 * p["mass"])
    t = jnp.asarray(0)
    # the case is real: the feedback rollout under the heavier model overflows
    _, _, cost = forward_pass(PENDULUM, state.X, state.U, state.K, jnp.zeros_like(state.U), 0.0, heavy,
                              x_start=state.x)
    assert not np.isfinite(float(cost))
    ws = FeedbackWarmStart().replan(PENDULUM, heavy, state, None, t)
    X_ref, _ = jilqr.rollout(PENDULUM, state.x, state.U, heavy)
    np.testing.assert_allclose(ws.X, X_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(ws.U, state.U)
    same = FeedbackWarmStart().replan(PENDULUM, p, state, None, t)
    np.testing.assert_allclose(same.X, state.X, rtol=0, atol=1e-12)
    # vmapped (one member falls back, one does not) equals the single calls
    both = jax.vmap(lambda m: FeedbackWarmStart().replan(PENDULUM, dict(p, mass=m), state, None, t))(
        jnp.stack([heavy["mass"], p["mass"]]))
    np.testing.assert_array_equal(both.X[0], ws.X)
    np.testing.assert_array_equal(both.X[1], same.X)


def test_step_after_an_estimate_jump_iterates():
    """The MPC step with the jumped estimate starts its solve (no NONFINITE status) and
    iterates, where it used to apply the stale plan unoptimized."""
    p, state = _plan_with_huge_gains()
    cs = state.correction._replace(delta=jnp.array([0.3]))  # the estimate: mass x 1.3
    opts = OPTS.replace(correction=PARAMS)
    _, info, _ = jax.jit(lambda s: jilqr.mpc.step(PENDULUM, s, p, jax.random.PRNGKey(0), 0.0, opts))(
        state._replace(correction=cs))
    assert int(info.status) != jilqr.Status.NONFINITE
    assert int(info.iterations) > 0


def test_nonfinite_solves_are_counted():
    """`MPCResult.nonfinite_solves`: a plan whose last input is NaN has a NaN cost at every
    step (the shift keeps it); each step applies its first input unoptimized. Batched too."""
    p = pendulum_params()
    U_bad = np.zeros((N, 1))
    U_bad[-1] = np.nan

    def run(U):
        return jilqr.mpc.run_fixed(PENDULUM, jnp.zeros(2), U, p, steps=5, options=OPTS)

    r = run(U_bad)
    assert int(r.nonfinite_solves) == 5
    assert np.all(np.asarray(r.log.status) == jilqr.Status.NONFINITE)
    # batched: a stack of results (as vmap returns them), one clean run beside it, the
    # padding past `steps` of a shorter run not counted
    clean = run(np.zeros((N, 1)))
    short = r._replace(steps=jnp.asarray(3, jnp.int32))
    rb = jax.tree.map(lambda *a: np.stack(a), r, clean, short)
    np.testing.assert_array_equal(rb.nonfinite_solves, [5, 0, 3])
    # a sweep's SeedStats carry the count, of the steps that ran (jitted: eagerly, each
    # operation of the statistics compiles on its own)
    stats = jax.jit(jax.vmap(jilqr.sweep.seed_stats))(rb)
    np.testing.assert_array_equal(np.asarray(stats.nonfinite_solves), [5, 0, 3])
    assert jilqr.sweep.summarize(stats)["nonfinite_solves"] == 8


def test_general_constraints_with_parameter_estimation():
    """A pendulum with a general inequality constraint (an input limit u <= 1.2 written as
    `Problem.inequality`, handled by the augmented Lagrangian) and a heavier plant: the
    corrected closed loop estimates the plant's mass and its plans keep the constraint."""
    p = pendulum_params()
    limited = jilqr.Problem(PENDULUM.dynamics, PENDULUM.running_cost, PENDULUM.final_cost,
                            inequality=lambda x, u, p: jnp.concatenate([u - 1.2, -u - 1.2]))
    opts = OPTS.replace(correction=PARAMS, solver=jilqr.Options(
        tol=1e-8, max_iterations=50, constraints=jilqr.ALOptions(tol=1e-6)))
    r = jilqr.mpc.run_fixed(limited, jnp.zeros(2), jnp.zeros((N, 1)), p, steps=40, options=opts,
                            plant=jilqr.mpc.Plant(params=dict(p, mass=jnp.asarray(1.3))))
    assert r.state.multipliers is not None and r.state.penalties is not None
    u = np.asarray(r.log.u)
    assert np.max(np.abs(u)) <= 1.2 + 1e-4
    assert np.max(np.abs(u)) >= 1.1  # the limit is active somewhere
    assert int(r.state.correction.status) == 0
    assert abs(jilqr.mpc.estimate(PARAMS, p, r.state.correction)["mass"] - 1.3) < 2e-3


def test_identification_phase_probes_then_solves_cold():
    """identify_steps = K: steps 0..K-1 apply the probe A sin(2 pi t / period) (no noise
    here) and solve nothing (status NOT_SOLVED); the estimator learns from them; step K
    solves the initial plan cold, under the estimate. Reference for the first solve: a
    jilqr.solve from the state after the probe, with the estimated mass, from the initial
    plan (zeros)."""
    K, p = IDENT.identify_steps, pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(1.3))
    r = _fixed(IDENT, steps=K + 4, plant_params=plant_p)
    t = np.arange(K)
    np.testing.assert_allclose(np.asarray(r.log.u[:K, 0]), 0.8 * np.sin(2 * np.pi * t / 8), rtol=0, atol=1e-14)
    status = np.asarray(r.log.status)
    assert np.all(status[:K] == jilqr.Status.NOT_SOLVED) and np.all(status[K:] == jilqr.Status.CONVERGED)
    assert np.all(np.asarray(r.log.iterations[:K]) == 0) and int(r.log.iterations[K]) > 0
    assert "probe" in jilqr.Status.message(jilqr.Status.NOT_SOLVED)
    # the plant state after the probe is the plant's own rollout of the probe
    X_probe, _ = jilqr.rollout(PENDULUM, jnp.zeros(2), r.log.u[:K], plant_p)
    np.testing.assert_allclose(r.log.x[K], X_probe[-1], rtol=0, atol=1e-12)
    # the first solve: cold, from the state after the probe, with the estimate of then
    probe_only = _fixed(IDENT, steps=K, plant_params=plant_p)
    mass_K = jilqr.mpc.estimate(IDENT, p, probe_only.state.correction)["mass"]
    assert abs(mass_K - 1.3) < 0.05  # the probe alone identified the mass roughly
    sol = jilqr.solve(PENDULUM, r.log.x[K], jnp.zeros((N, 1)), dict(p, mass=jnp.asarray(mass_K)),
                      OPTS.solver)
    np.testing.assert_allclose(r.log.u[K], sol.U[0], rtol=1e-6, atol=1e-8)


@pytest.mark.slow  # vmap of the correction stays covered by test_correction::test_vmapped_seeds_equal_single_runs
def test_identification_phase_vmapped_and_with_bounds():
    """Vmapped seeds (the probe steps decided per member by select) equal single runs, and
    the probe saturates at the bounds like any applied input."""
    p = pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(1.3))
    run = lambda k: _fixed(IDENT, steps=12, plant_params=plant_p, key=k, noise=0.2, bounds=(-0.7, 0.7))  # noqa: E731
    batched = jax.vmap(run)(jnp.arange(2))
    for b in range(2):
        single = run(b)
        np.testing.assert_allclose(batched.log.x[b], single.log.x, rtol=1e-9, atol=1e-10)
        np.testing.assert_array_equal(batched.log.status[b], single.log.status)
    assert float(jnp.max(jnp.abs(batched.log.u))) <= 0.7
    assert float(jnp.max(jnp.abs(batched.log.u[:, :IDENT.identify_steps]))) == 0.7  # the probe saturated
