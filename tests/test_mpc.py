"""MPC: no recompilation, chunked == unchunked, vmap over seeds, the paper's scenarios."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jilqr
from jilqr.systems import acrobot

from helpers import PENDULUM, pendulum_params

P = acrobot.default_params(jnp.float64)
X0 = acrobot.x0(jnp.float64)
OPTS = jilqr.MPCOptions(error_fn=acrobot.position_error)


def pendulum_error(x):
    return jnp.abs(jilqr.costs.wrap(x[0] - jnp.pi)) + 0.1 * jnp.abs(x[1])


PEND_OPTS = jilqr.MPCOptions(error_fn=pendulum_error, goal_tol=0.05, max_steps=120)


def test_initial_guesses():
    z = jilqr.mpc.initial_guess("zero", 8)
    s = jilqr.mpc.initial_guess("sine", 8)
    q = jilqr.mpc.initial_guess("square", 8)
    assert z.shape == s.shape == q.shape == (8, 1)
    np.testing.assert_allclose(s[:, 0], np.sin(2 * np.pi * np.arange(8) / 8), atol=1e-12)
    np.testing.assert_array_equal(q[:, 0], [1, 1, 1, 1, -1, -1, -1, -1])
    assert float(jnp.max(jnp.abs(s))) == 1.0
    np.testing.assert_array_equal(jilqr.mpc.initial_guess(np.ones((8, 1)), 8), np.ones((8, 1)))
    with pytest.raises(ValueError, match="shape"):
        jilqr.mpc.initial_guess(np.ones((7, 1)), 8)
    with pytest.raises(ValueError):
        jilqr.mpc.initial_guess("triangle", 8)
    with pytest.raises(ValueError):
        jilqr.MPCOptions(warm_start="copy")


def test_step_does_not_recompile():
    p = pendulum_params()
    problem = PENDULUM
    state = jilqr.mpc.init_state(problem, jnp.zeros(2), jnp.zeros((30, 1)), p)
    f = jax.jit(jilqr.mpc.step, static_argnames=("problem", "options", "plant"))
    key = jax.random.PRNGKey(0)
    for i in range(5):
        state, info, _ = f(problem, state, p, jax.random.fold_in(key, i), 0.1, PEND_OPTS)
    assert f._cache_size() == 1
    assert info.x.shape == (2,)


def test_chunked_equals_unchunked_and_loop_does_not_recompile():
    p = pendulum_params()
    key = jax.random.PRNGKey(3)
    full = jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((30, 1)), p, key=key, noise_std=0.1, options=PEND_OPTS)
    before = jilqr.mpc.loop_advance._cache_size()
    calls = []
    chunked = jilqr.mpc.run_chunked(
        PENDULUM, jnp.zeros(2), jnp.zeros((30, 1)), p, key=key, noise_std=0.1, options=PEND_OPTS,
        chunk=7, callback=lambda d, t: calls.append(d),
    )
    assert len(calls) >= 2
    assert jilqr.mpc.loop_advance._cache_size() - before <= 1  # one compile for all chunks
    assert int(full.steps) == int(chunked.steps)
    for a, b in zip(jax.tree.leaves(full.log), jax.tree.leaves(chunked.log)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_pendulum_mpc_reaches_goal_and_vmap_over_seeds_equals_per_seed():
    p = pendulum_params()
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    run = lambda k: jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((30, 1)), p, key=k, noise_std=0.2,  # noqa: E731
                                  options=PEND_OPTS)
    batched = jax.vmap(run)(keys)
    for b in range(3):
        single = run(keys[b])
        assert bool(single.reached)
        assert int(batched.steps[b]) == int(single.steps)
        np.testing.assert_allclose(batched.log.x[b], single.log.x, rtol=1e-9, atol=1e-10)
        np.testing.assert_array_equal(batched.log.iterations[b], single.log.iterations)


def test_model_plant_mismatch_and_noise_enter_the_loop():
    p = pendulum_params()
    plant_p = dict(p, mass=jnp.asarray(1.2))
    a = jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((30, 1)), p, options=PEND_OPTS.replace(max_steps=20))
    b = jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros((30, 1)), p, options=PEND_OPTS.replace(max_steps=20),
                      plant_params=plant_p)
    assert not np.allclose(a.log.x[5], b.log.x[5])
    # noiseless: applied input equals the plan's first input, the plant equals the model
    np.testing.assert_allclose(a.log.x[1], PENDULUM.dynamics(a.log.x[0], a.log.u[0], p), rtol=1e-12)


@pytest.fixture(scope="module")
def noiseless_swingup():
    return jilqr.mpc.run(acrobot.problem(), X0, jnp.zeros((1000, 1)), P, options=OPTS)


def test_paper_scenario_reaches_goal(noiseless_swingup):
    r = noiseless_swingup
    steps = int(r.steps)
    it = np.asarray(r.log.iterations[:steps])
    print(f"noiseless swing-up: {steps} steps, first solve {int(r.first_iterations)} iterations")
    assert bool(r.reached)
    assert steps <= 1500
    assert 45 <= int(r.first_iterations) <= 65
    assert float(r.final_error) < 0.01
    assert np.mean(it[1:] <= 3) > 0.95  # "mostly 1 to 3 when warm"
    assert float(np.nanmax(np.asarray(r.log.mu[:steps]))) == 0.0  # mu never increases (section 3.2)


def test_shift_warm_start_noiseless(noiseless_swingup):
    """Without noise the shifted plan is dynamically consistent: shift == feedback."""
    r = jilqr.mpc.run(acrobot.problem(), X0, jnp.zeros((1000, 1)), P, options=OPTS.replace(warm_start="shift"))
    assert bool(r.reached)
    assert abs(int(r.steps) - int(noiseless_swingup.steps)) <= 5
    assert int(r.first_iterations) == int(noiseless_swingup.first_iterations)


def test_noise_02_feedback_warm_start_succeeds_for_several_seeds():
    keys = jax.random.split(jax.random.PRNGKey(42), 3)
    run = lambda k: jilqr.mpc.run(acrobot.problem(), X0, jnp.zeros((1000, 1)), P, key=k, noise_std=0.2,  # noqa: E731
                                  options=OPTS)
    r = jax.jit(jax.vmap(run))(keys)
    print("noise 0.2 steps:", np.asarray(r.steps), "max mu:", np.nanmax(np.asarray(r.log.mu), axis=1))
    assert np.all(np.asarray(r.reached))
    assert np.all(np.asarray(r.steps) <= 1500)
