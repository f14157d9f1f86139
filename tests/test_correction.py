"""Online model correction (jilqr/mpc/_estimators.py): the estimators against independent
references (a closed-form filter, a batch least-squares solve, the plant's true values),
the closed loop with an exact model, vmap over seeds, float32, bounds, failure reports."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    CORRECTION_IDENT,
    CORRECTION_N,
    CORRECTION_OPTS,
    CORRECTION_PARAMS,
    PENDULUM,
    correction_run_fixed,
    pendulum_params,
)

import jilqr
import jilqr.systems
from jilqr.mpc import CorrectionStatus, _estimators

N = CORRECTION_N
OPTS = CORRECTION_OPTS
PARAMS = CORRECTION_PARAMS
IDENT = CORRECTION_IDENT
_fixed = correction_run_fixed
DIST = jilqr.mpc.DisturbanceEstimator(gain=0.2)
C = np.array([0.01, -0.03])  # the plant's constant disturbance


def pushed(x, u, p):
    """The pendulum plus a known constant disturbance C on both states."""
    return PENDULUM.dynamics(x, u, p) + jnp.asarray(C, x.dtype)


def test_options_and_errors():
    with pytest.raises(TypeError, match="correction"):
        jilqr.mpc.MPCOptions(correction="parameters")
    with pytest.raises(ValueError, match="names"):
        jilqr.mpc.ParameterEstimator()
    with pytest.raises(ValueError, match="forgetting"):
        jilqr.mpc.ParameterEstimator(names=("mass",), forgetting=1.5)
    with pytest.raises(ValueError, match="gain"):
        jilqr.mpc.DisturbanceEstimator(gain=0.0)
    with pytest.raises(ValueError, match="identify_steps"):
        jilqr.mpc.ParameterEstimator(names=("mass",), identify_steps=-1)
    with pytest.raises(ValueError, match="probe_period"):
        jilqr.mpc.ParameterEstimator(names=("mass",), identify_steps=5, probe_period=0)
    with pytest.raises(ValueError, match="probe_amplitude"):
        jilqr.mpc.ParameterEstimator(names=("mass",), identify_steps=5, probe_amplitude=-1.0)
    assert jilqr.mpc.ParameterEstimator(names="mass").names == ("mass",)
    p = pendulum_params()
    with pytest.raises(ValueError, match="no key 'mas'"):
        jilqr.mpc.init_state(PENDULUM, jnp.zeros(2), jnp.zeros((N, 1)), p,
                             correction=jilqr.mpc.ParameterEstimator(names=("mas",)))
    params = jilqr.systems.get("acrobot").default_params()
    with pytest.raises(ValueError, match="fields: I1"):
        jilqr.mpc.ParameterEstimator(names=("model.mass",)).init(PENDULUM, params, jnp.zeros(4))
    with pytest.raises(ValueError, match="out of range"):
        jilqr.mpc.DisturbanceEstimator(components=(5,)).init(PENDULUM, p, jnp.zeros(2))
    # a step with a correction needs the estimator's state
    state = jilqr.mpc.init_state(PENDULUM, jnp.zeros(2), jnp.zeros((N, 1)), p)
    with pytest.raises(ValueError, match="init_state"):
        jilqr.mpc.step(PENDULUM, state, p, jax.random.PRNGKey(0), 0.0, OPTS.replace(correction=PARAMS))
    # hashable, so they can be static options of a jitted loop
    assert hash(OPTS.replace(correction=PARAMS)) == hash(OPTS.replace(correction=jilqr.mpc.ParameterEstimator(
        names=("mass",), forgetting=0.95)))


def test_disturbance_converges_to_a_known_constant():
    """The plant adds C every step: the filtered estimate follows the closed form
    d_k = C (1 - (1 - gain)^k) (the nominal model's error is exactly C)."""
    k = 40
    r = _fixed(DIST, steps=k, plant=pushed)
    cs = r.state.correction
    # (1 - gain)^k = 0.8^40 = 1.3e-4: the estimate is also within 0.1 % of C itself
    np.testing.assert_allclose(cs.disturbance, C * (1 - 0.8**k), rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(cs.disturbance, C, rtol=1e-3)
    assert int(cs.status) == 0 and bool(cs.active) and int(cs.updates) == k
    # only the chosen components
    r = _fixed(jilqr.mpc.DisturbanceEstimator(gain=0.2, components=(1,)), steps=k, plant=pushed)
    np.testing.assert_allclose(r.state.correction.disturbance, [0.0, C[1] * (1 - 0.8**k)], rtol=1e-9, atol=1e-14)


def test_parameter_converges_to_the_plants_value():
    p = pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(1.3))
    r = _fixed(PARAMS, steps=40, plant_params=plant_p, noise=0.1)
    est = jilqr.mpc.estimate(PARAMS, p, r.state.correction)
    assert abs(est["mass"] - 1.3) < 3e-3 * 1.3
    assert int(r.state.correction.status) == 0
    # two parameters at once (damping and mass are separately identifiable, the damping
    # less well: it shows only through the velocity); b is +50 % of its nominal 0.1, and the
    # first Gauss-Newton steps overshoot past the default trust region |delta| <= 0.9
    two = jilqr.mpc.ParameterEstimator(names=("mass", "b"), forgetting=0.95, max_deviation=3.0)
    plant_p = dict(p, mass=jnp.asarray(0.8), b=jnp.asarray(0.15))
    r = _fixed(two, steps=60, plant_params=plant_p, noise=0.1)
    est = jilqr.mpc.estimate(two, p, r.state.correction)
    assert int(r.state.correction.status) == 0
    assert abs(est["mass"] - 0.8) < 0.01 * 0.8 and abs(est["b"] - 0.15) < 0.1 * 0.15


def test_recursive_estimate_equals_batch_least_squares():
    """For a model linear in its parameters, the recursion is exactly the minimizer of
    sum_i lambda^(k-i) (|e_i|^2_W + (1 - lambda) |delta|^2_L0) + lambda^k |delta|^2_L0,
    solved here in one dense numpy solve."""

    def dyn(x, u, p):
        return jnp.array([[0.9, 0.1], [0.0, 0.95]]) @ x + p["b"] * u[0] + p["k"] * jnp.array([0.0, x[0]])

    prob = jilqr.Problem(dyn, lambda x, u, p: 0.0, lambda x, p: 0.0)
    p = {"b": jnp.array([0.5, 1.0]), "k": jnp.asarray(-0.2)}
    true = {"b": jnp.array([0.6, 0.7]), "k": jnp.asarray(-0.1)}
    est = jilqr.mpc.ParameterEstimator(names=("b", "k"), forgetting=0.9, prior_std=0.3, residual_std=(0.1, 0.2),
                                   max_deviation=100.0)
    rng = np.random.default_rng(0)
    cs = est.init(prob, p, jnp.zeros(2))
    lam, L0, W = 0.9, np.eye(3) / 0.3**2, np.diag([1 / 0.1**2, 1 / 0.2**2])
    H, g = L0.copy(), np.zeros(3)
    scale = np.array([0.5, 1.0, 0.2])
    # jitted: eagerly, each operation of the update would compile on its own
    update = jax.jit(lambda cs, x, u, x_next: est.update(prob, p, cs, x, u, x_next, 0))
    model = jax.jit(dyn)
    for i in range(25):
        x, u = rng.normal(size=2), rng.normal(size=1)
        x_next = np.asarray(model(x, u, true)) + 0.01 * rng.normal(size=2)
        cs = update(cs, x, u, x_next)
        # independent: the regressor of delta (relative deviations) by hand
        J = np.array([[u[0] * scale[0], 0, 0], [0, u[0] * scale[1], x[0] * scale[2]]])
        r = x_next - np.asarray(model(x, u, p))
        H = lam * H + (1 - lam) * L0 + J.T @ W @ J
        g = lam * g + J.T @ W @ r
    np.testing.assert_allclose(cs.delta, np.linalg.solve(H, g), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(cs.information, H, rtol=1e-12)


@pytest.mark.parametrize("correction", [PARAMS, DIST], ids=["parameters", "disturbance"])
def test_exact_model_closed_loop_matches_the_uncorrected_one(correction):
    p = pendulum_params()
    run = lambda c: jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((N, 1)), p, key=jax.random.PRNGKey(1),  # noqa: E731
                                  noise_std=0.1, options=OPTS.replace(correction=c))
    base, corr = run(None), run(correction)
    assert bool(base.reached) and int(base.steps) == int(corr.steps)
    np.testing.assert_allclose(corr.log.x, base.log.x, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(corr.log.u, base.log.u, rtol=1e-10, atol=1e-10)
    cs = corr.state.correction
    assert int(cs.status) == 0 and bool(cs.active)
    assert float(jnp.max(jnp.abs(cs.delta), initial=0.0)) < 1e-12
    assert float(jnp.max(jnp.abs(cs.disturbance))) < 1e-12


def test_vmapped_seeds_equal_single_runs():
    p = pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(1.25))
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    opts = OPTS.replace(correction=PARAMS)
    run = lambda k: jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((N, 1)), p, key=k, noise_std=0.2,  # noqa: E731
                                  options=opts, plant=jilqr.mpc.Plant(params=plant_p))
    batched = jax.vmap(run)(keys)
    for b in range(3):
        single = run(keys[b])
        assert int(batched.steps[b]) == int(single.steps)
        np.testing.assert_allclose(batched.log.x[b], single.log.x, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(batched.state.correction.delta[b], single.state.correction.delta,
                                   rtol=1e-8, atol=1e-12)
    # the seeds saw different noise, so their estimates differ, but all converged
    assert float(jnp.max(jnp.abs(batched.state.correction.delta - 0.25))) < 0.25 * 0.02


@pytest.mark.slow
def test_correction_helps_the_pendulum_with_a_heavy_plant():
    """The plant is twice as heavy as the model: uncorrected, the swing-up takes longer
    than with the estimate of the mass."""
    p = pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(2.0))
    run = lambda c: jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((N, 1)), p, key=jax.random.PRNGKey(0),  # noqa: E731
                                  options=OPTS.replace(correction=c, max_steps=200), plant=jilqr.mpc.Plant(params=plant_p))
    base, corr = run(None), run(PARAMS)
    assert bool(corr.reached)
    assert not bool(base.reached) or int(corr.steps) < int(base.steps)


def test_float32():
    p = pendulum_params(jnp.float32)
    plant_p = dict(p, mass=jnp.asarray(1.3, jnp.float32))
    r = _fixed(PARAMS, steps=40, plant_params=plant_p, noise=0.1, dtype=jnp.float32, params=p)
    cs = r.state.correction
    assert cs.delta.dtype == jnp.float32 and r.log.x.dtype == jnp.float32
    assert int(cs.status) == 0
    assert abs(jilqr.mpc.estimate(PARAMS, p, cs)["mass"] - 1.3) < 0.01
    r = _fixed(DIST, steps=40, plant=pushed, dtype=jnp.float32, params=p)
    np.testing.assert_allclose(r.state.correction.disturbance, C, rtol=2e-3)
    # the identification phase in float32: probe steps, then solves
    r = _fixed(IDENT, steps=10, plant_params=plant_p, dtype=jnp.float32, params=p)
    assert r.log.u.dtype == jnp.float32
    status = np.asarray(r.log.status)
    assert np.all(status[:IDENT.identify_steps] == jilqr.Status.NOT_SOLVED)
    assert np.all(status[IDENT.identify_steps:] == jilqr.Status.CONVERGED)


def test_bounds():
    """Under input limits the estimator sees the saturated input that the plant got."""
    p = pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(1.3))
    r = _fixed(PARAMS, steps=40, plant_params=plant_p, noise=0.5, bounds=(-1.5, 1.5))
    assert float(jnp.max(jnp.abs(r.log.u))) <= 1.5
    assert float(jnp.max(jnp.abs(r.log.u))) == 1.5  # some inputs saturated
    assert abs(jilqr.mpc.estimate(PARAMS, p, r.state.correction)["mass"] - 1.3) < 2e-3


def test_out_of_range_updates_are_rejected_and_reported():
    p = pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(10.0))  # +900 %, outside |delta| <= 0.5
    est = jilqr.mpc.ParameterEstimator(names=("mass",), forgetting=0.95, max_deviation=0.5)
    r = _fixed(est, steps=20, plant_params=plant_p)
    cs = r.state.correction
    assert int(cs.status) & CorrectionStatus.REJECTED_RANGE
    assert int(cs.rejected) > 0 and int(cs.updates) + int(cs.rejected) == 20
    assert float(jnp.max(jnp.abs(cs.delta))) <= 0.5
    assert "out-of-range" in CorrectionStatus.describe(cs.status)


def test_divergence_is_detected_and_the_nominal_model_restored():
    """An error that alternates in sign: a disturbance filtered with gain 1 predicts the
    opposite of the next error, twice as bad as the nominal model; the test switches the
    correction off and the planning model goes back to the nominal one."""
    p = pendulum_params()
    est = jilqr.mpc.DisturbanceEstimator(gain=1.0, divergence_ratio=2.0, warmup=3, error_filter=0.5)
    cs = est.init(PENDULUM, p, jnp.zeros(2))
    x, u = jnp.array([0.1, 0.0]), jnp.array([0.0])
    for i in range(10):
        x_next = PENDULUM.dynamics(x, u, p) + (-1) ** i * jnp.array([0.0, 0.01])
        cs = est.update(PENDULUM, p, cs, x, u, x_next, i)
    assert not bool(cs.active) and int(cs.status) & CorrectionStatus.DIVERGED
    assert "diverged" in CorrectionStatus.describe(cs.status)
    problem, params = est.planning_model(PENDULUM, p, cs, 0)
    np.testing.assert_array_equal(params.d, 0.0)
    # non-finite updates are rejected
    est = jilqr.mpc.ParameterEstimator(names=("mass",))
    cs = est.init(PENDULUM, p, jnp.zeros(2))
    cs = est.update(PENDULUM, p, cs, x, u, jnp.array([jnp.nan, 0.0]), 0)
    assert int(cs.status) & CorrectionStatus.REJECTED_NONFINITE and float(cs.delta[0]) == 0.0


def test_disturbed_problem_keeps_costs_constraints_and_is_cached():
    p = pendulum_params()
    cons = jilqr.Problem(PENDULUM.dynamics, PENDULUM.running_cost, PENDULUM.final_cost,
                         inequality=lambda x, u, p: u - 3.0)
    a = _estimators.disturbed_problem(cons, 5)
    assert a is _estimators.disturbed_problem(cons, 5) and a.time_varying and a.constrained
    dp = _estimators._Disturbed(p, jnp.array([1.0, 2.0]), jnp.asarray(10, jnp.int32))
    x, u = jnp.array([0.3, 0.1]), jnp.array([0.5])
    np.testing.assert_allclose(a.f(x, u, 12, dp), PENDULUM.dynamics(x, u, p) + jnp.array([1.0, 2.0]))
    np.testing.assert_allclose(a.f(x, u, 15, dp), PENDULUM.dynamics(x, u, p))  # past the horizon
    assert float(a.l(x, u, 12, dp)) == float(PENDULUM.running_cost(x, u, p))
    assert float(a.lf(x, 12, dp)) == float(PENDULUM.final_cost(x, p))
    np.testing.assert_allclose(a.inequality(x, u, 12, dp), u - 3.0)


