"""The closed loop: `run` (a `lax.while_loop` to the goal, with fixed-size padded logs, so it
is jittable and vmappable over seeds), `run_chunked` (the same loop in chunks, for progress
reports) and `run_fixed` (a `lax.scan` of a fixed number of steps, for reverse-mode
gradients)."""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._batching import batched_carry
from .._bounds import normalize as normalize_bounds
from .._bounds import project as project_bounds
from .._problem import Problem, note_problem
from .._solution import THROW_TRACED, SolveError, Status, is_traced
from ._options import MPCOptions
from ._step import init_state, step
from ._types import MPCLog, MPCResult, MPCState, Plant, as_plant, first_solve_iterations


def initial_guess(kind, horizon: int, m: int = 1, dtype=None) -> jax.Array:
    """The paper's initial input sequences (section 3.3.1), or an array checked for shape.

    Args:
        kind: ``"zero"``, ``"sine"`` or ``"square"`` (unit amplitude, period equal to the
            horizon, on every input), or an array of shape (horizon, m).
        horizon: N, the number of inputs.
        m: The input dimension.
        dtype: The dtype of the result (default: JAX's default float dtype).

    Returns:
        The (horizon, m) inputs.

    Raises:
        ValueError: An unknown `kind`, or an array of another shape.
    """
    dtype = dtype or jnp.asarray(0.0).dtype
    if not isinstance(kind, str):
        U = jnp.asarray(kind, dtype)
        if U.shape != (horizon, m):
            raise ValueError(f"initial guess must have shape ({horizon}, {m}), got {U.shape}")
        return U
    t = np.arange(horizon) / horizon
    if kind == "zero":
        u = np.zeros(horizon)
    elif kind == "sine":
        u = np.sin(2 * np.pi * t)
    elif kind == "square":
        u = np.where(t < 0.5, 1.0, -1.0)  # the sign of the sine, without round-off at t = 1/2
    else:
        raise ValueError(f"initial guess must be 'zero', 'sine', 'square' or an array, got {kind!r}")
    return jnp.asarray(np.repeat(u[:, None], m, axis=1), dtype)


class LoopCarry(NamedTuple):
    state: MPCState
    step: jax.Array
    done: jax.Array
    reached: jax.Array
    error: jax.Array
    log: MPCLog


def _error(options: MPCOptions, x, params):
    return options.goal_distance(x, params)


def _reached(options: MPCOptions, err):
    return err < options.goal_tol if options.has_goal else jnp.array(False)


def _loop_init(problem, x0, U0, params, options: MPCOptions, bounds=None) -> LoopCarry:
    U0 = project_bounds(U0, bounds)
    N, m = U0.shape
    S = options.steps_for(N)
    n = x0.shape[0]
    dtype = x0.dtype
    state = init_state(problem, x0, U0, params, correction=options.correction)
    err = _error(options, x0, params)
    reached = _reached(options, err)
    nan = functools.partial(jnp.full, dtype=dtype, fill_value=jnp.nan)
    log = MPCLog(
        x=nan((S + 1, n)).at[0].set(x0),
        u=nan((S, m)),
        iterations=jnp.full((S,), -1, jnp.int32),
        mu=nan((S,)),
        alpha=nan((S,)),
        cost=nan((S,)),
        status=jnp.full((S,), -1, jnp.int32),
        gap=nan((S,)),
    )
    return LoopCarry(state, jnp.asarray(0, jnp.int32), reached, reached, err, log)


def _loop_advance(problem, carry: LoopCarry, stop_at, params, key, noise_std, options: MPCOptions,
                  plant: Plant, bounds=None) -> LoopCarry:
    S = carry.log.u.shape[0]

    def cond(c):
        return ~c.done & (c.step < stop_at)

    def body(c: LoopCarry) -> LoopCarry:
        k = jax.random.fold_in(key, c.step)  # chunking-independent noise
        state, info, _ = step(problem, c.state, params, k, noise_std, options, plant, bounds, c.step,
                              active=~c.done)
        i = c.step
        log = c.log
        log = MPCLog(
            x=log.x.at[i + 1].set(info.x),
            u=log.u.at[i].set(info.u),
            iterations=log.iterations.at[i].set(info.iterations),
            mu=log.mu.at[i].set(info.mu),
            alpha=log.alpha.at[i].set(info.alpha),
            cost=log.cost.at[i].set(info.cost),
            status=log.status.at[i].set(info.status),
            gap=log.gap.at[i].set(info.gap),
        )
        err = _error(options, info.x, params)
        reached = _reached(options, err)
        finite = jnp.all(jnp.isfinite(info.x))
        done = reached | (i + 1 >= S) | ~finite
        return LoopCarry(state, i + 1, done, reached, err, log)

    if options.solver.batch_decisions:  # the body is batched once under vmap (`_batching.batched_carry`)
        carry = batched_carry(carry, stop_at, params, key, noise_std, plant, bounds)
    return jax.lax.while_loop(cond, body, carry)


def _loop_result(carry: LoopCarry) -> MPCResult:
    return MPCResult(
        log=carry.log,
        steps=carry.step,
        reached=carry.reached,
        final_error=carry.error,
        first_iterations=first_solve_iterations(carry.log),
        state=carry.state,
    )


_loop_init_jit = jax.jit(_loop_init, static_argnames=("problem", "options"))
_loop_advance_jit = jax.jit(_loop_advance, static_argnames=("problem", "options"))
_loop_result_jit = jax.jit(_loop_result)


def _as_inputs(problem, x0, U0, noise_std, key, plant, bounds):
    """Checks and normalises the arguments of a closed loop, once."""
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be a jilqr.Problem, got {type(problem).__name__}")
    x0 = jnp.asarray(x0)
    U0 = jnp.asarray(U0, x0.dtype)
    if x0.ndim != 1:
        raise ValueError(f"x0 must have shape (n,), got shape {x0.shape}")
    if U0.ndim != 2:
        raise ValueError(f"U0 must have shape (N, m), got shape {U0.shape}")
    if key is None:
        if is_traced(noise_std) or np.any(np.asarray(noise_std) != 0):
            raise ValueError(
                "jilqr.mpc: noise_std > 0 (or a traced noise_std) needs an explicit key, e.g. "
                "key=jax.random.PRNGKey(seed); without noise the key may be omitted")
        key = jax.random.PRNGKey(0)  # unused: the noise is zero
    note_problem(problem, x0.shape, U0.shape)
    bounds = normalize_bounds(bounds, U0.shape[0], U0.shape[1], x0.dtype)
    return x0, U0, jnp.asarray(noise_std, x0.dtype), key, as_plant(plant), bounds


def _raise_if_failed(result: MPCResult, options: MPCOptions, fn: str) -> None:
    """``throw=True``: raise `SolveError` when the closed loop failed: its plant state became
    non-finite, or (with a goal test) it did not reach the goal."""
    if is_traced(result.steps):
        raise ValueError(THROW_TRACED.format(fn=fn))
    steps = int(result.steps)
    x_last = np.asarray(result.log.x[steps])
    last = int(result.log.status[steps - 1]) if steps > 0 else None
    solve_msg = f"; last solve: {Status.message(last)}" if last is not None else ""
    if not np.all(np.isfinite(x_last)):
        why = f"the plant state became non-finite at MPC step {steps}"
    elif options.has_goal and not bool(result.reached):
        why = (f"the closed loop did not reach the goal in {steps} MPC steps (final error "
               f"{float(result.final_error):.4g}, goal_tol {options.goal_tol})")
    else:
        return
    raise SolveError(f"{fn}: {why}{solve_msg}", status=last, result=result)


@functools.partial(jax.jit, static_argnames=("problem", "options"))
def _run(problem, x0, U0, params, key, noise_std, options, plant, bounds=None):
    carry = _loop_init(problem, x0, U0, params, options, bounds)
    carry = _loop_advance(problem, carry, jnp.iinfo(jnp.int32).max, params, key, noise_std, options, plant,
                          bounds)
    return _loop_result(carry)


def run(problem: Problem, x0, U0, params=None, *, key=None, noise_std=0.0,
        options: MPCOptions = MPCOptions(), plant: Plant | Callable | None = None,
        bounds=None, throw: bool = False) -> MPCResult:
    """Run the closed loop from x0 to the goal (a `lax.while_loop` with padded logs).

    Stops when ``options.goal_error(x, params) < options.goal_tol`` (the goal test sees
    this call's `params`, e.g. their ``cost.x_des``) or after ``options.steps_for(N)``
    steps; without a goal test (``goal_error=None``, the default) it always runs
    ``options.steps_for(N)`` steps and `reached` is False. Jittable and vmappable over
    x0, U0, params, the plant's params, key and noise_std.

    The default `MPCOptions().solver` is ``Options.paper(line_search="staged")``, not
    `jilqr.solve`'s `Options()`: the MPC reproduces the paper, relaxed acceptance included
    (it changed nothing measurable in our runs, docs/reproduction.md), and warm steps
    accept alpha = 1 almost always, so the staged line search skips the other ten
    rollouts. `Options()` keeps the plain algorithm for one-off and vmapped solves.

    Args:
        problem: The planning `jilqr.Problem` (a static argument: build it once).
        x0: (n,) initial plant state.
        U0: (N, m) initial plan inputs; N is the MPC horizon.
        params: The model's parameters (the plan, the goal test, and the plant unless
            `plant` has its own).
        key: A `jax.random.PRNGKey` for the input noise; required when `noise_std` is
            nonzero or traced. Step i draws from ``fold_in(key, i)``.
        noise_std: Std of the Gaussian noise added to every applied input (traced: sweeps
            over it do not recompile).
        options: The `MPCOptions`.
        plant: The system the loop drives, a `jilqr.mpc.Plant(dynamics, params)` (a
            dynamics function alone means ``Plant(dynamics=plant)``); default: the model
            (`problem.dynamics` with `params`).
        bounds: ``(lower, upper)`` input limits, each broadcasting to (N, m), +-inf free
            (see `step`): every plan is optimized under them and the applied input
            saturates at them.
        throw: Raise `jilqr.SolveError` when the plant state became non-finite or, with a
            goal test, the goal was not reached (eager calls only).

    Returns:
        An `MPCResult`: the padded log, the number of steps, whether the goal was reached,
            the final distance, the first solve's iterations and the final `MPCState`.

    Raises:
        TypeError: `problem` is not a `jilqr.Problem`, or `plant` is not a `Plant`, a
            function or ``None``.
        ValueError: x0 not (n,) or U0 not (N, m), `noise_std` nonzero without a `key`,
            bounds that cannot broadcast or with lower > upper, or ``throw=True`` under
            `jit` / `vmap`.
        jilqr.SolveError: With ``throw=True``, when the loop failed.
    """
    x0, U0, noise_std, key, plant, bounds = _as_inputs(problem, x0, U0, noise_std, key, plant, bounds)
    result = _run(problem, x0, U0, params, key, noise_std, options, plant, bounds)
    if throw:
        _raise_if_failed(result, options, "jilqr.mpc.run")
    return result


def run_chunked(problem: Problem, x0, U0, params=None, *, key=None, noise_std=0.0,
                options: MPCOptions = MPCOptions(), plant: Plant | Callable | None = None,
                chunk: int = 50, callback: Callable[[int, int], None] | None = None,
                bounds=None, throw: bool = False) -> MPCResult:
    """`run` in chunks of `chunk` MPC steps, for progress reports.

    The result is identical to `run`'s, bit for bit. Eager only (it reads the step count
    between chunks).

    Args:
        problem: As in `run`.
        x0: As in `run`.
        U0: As in `run`.
        params: As in `run`.
        key: As in `run`.
        noise_std: As in `run`.
        options: As in `run`.
        plant: As in `run`.
        chunk: MPC steps per jitted call.
        callback: ``callback(steps_done, max_steps)``, called once with
            ``steps_done == 0`` when the loop is compiled and about to take its first step
            (so the time to that call is the compile time), then after every chunk. An
            exception raised by it propagates unchanged (e.g. to stop the loop early); the
            loop keeps no state between calls, so a later call starts afresh.
        bounds: As in `run`.
        throw: As in `run`.

    Returns:
        The `MPCResult`, equal to `run`'s.

    Raises:
        TypeError: As in `run`.
        ValueError: As in `run`.
        jilqr.SolveError: With ``throw=True``, when the loop failed.
    """
    x0, U0, noise_std, key, plant, bounds = _as_inputs(problem, x0, U0, noise_std, key, plant, bounds)
    carry = _loop_init_jit(problem, x0, U0, params, options, bounds)
    S = options.steps_for(U0.shape[0])
    if callback is not None:
        # Compile the loop first: advancing to step 0 runs no step.
        carry = _loop_advance_jit(problem, carry, jnp.asarray(0, jnp.int32), params, key, noise_std, options,
                                  plant, bounds)
        carry.step.block_until_ready()
        callback(0, S)
    while True:
        stop_at = jnp.asarray(min(int(carry.step) + chunk, S), jnp.int32)
        carry = _loop_advance_jit(problem, carry, stop_at, params, key, noise_std, options, plant, bounds)
        steps = int(carry.step)
        if callback is not None:
            callback(steps, S)
        if bool(carry.done) or steps >= S:
            break
    result = _loop_result_jit(carry)
    if throw:
        _raise_if_failed(result, options, "jilqr.mpc.run_chunked")
    return result


@functools.partial(jax.jit, static_argnames=("problem", "steps", "options"))
def _run_fixed(problem, x0, U0, params, steps, key, noise_std, options, plant, bounds=None):
    state = init_state(problem, x0, project_bounds(U0, bounds), params, correction=options.correction)

    def body(state, i):
        state, info, _ = step(problem, state, params, jax.random.fold_in(key, i), noise_std, options, plant,
                              bounds, i)
        return state, info

    state, info = jax.lax.scan(body, state, jnp.arange(steps, dtype=jnp.int32))
    x = jnp.concatenate([x0[None], info.x], axis=0)
    log = MPCLog(x=x, u=info.u, iterations=info.iterations, mu=info.mu, alpha=info.alpha, cost=info.cost,
                 status=info.status, gap=info.gap)
    errors = jax.vmap(lambda xi: _error(options, xi, params))(x)
    reached = jnp.any(_reached(options, errors))
    return MPCResult(log=log, steps=jnp.asarray(steps, jnp.int32), reached=reached, final_error=errors[-1],
                     first_iterations=first_solve_iterations(log), state=state)


def run_fixed(problem: Problem, x0, U0, params=None, *, steps: int, key=None, noise_std=0.0,
              options: MPCOptions = MPCOptions(), plant: Plant | Callable | None = None,
              bounds=None, throw: bool = False) -> MPCResult:
    """Exactly `steps` closed-loop MPC steps as a `lax.scan`, for gradients.

    The loop neither stops at the goal nor reads ``options.max_steps``. `jax.grad` and
    `jax.jvp` go through it (`run`'s `lax.while_loop` admits forward mode only):
    unrolled across MPC steps, implicit within each solve, with respect to x0, `params`
    (the model: costs and dynamics) and the plant's params. Each solve is treated as
    exact: use a tight ``options.solver.tol`` where the gradient matters.

    Args:
        problem: As in `run`.
        x0: As in `run`.
        U0: As in `run`.
        params: As in `run`.
        steps: The number of MPC steps S (static: each value compiles once).
        key: As in `run`.
        noise_std: As in `run`.
        options: As in `run`.
        plant: As in `run`.
        bounds: As in `run`.
        throw: As in `run`; the goal counts as reached when some state came within
            ``goal_tol``.

    Returns:
        An `MPCResult` of exactly `steps` steps; `reached` says whether some state came
            within ``goal_tol``.

    Raises:
        TypeError: As in `run`.
        ValueError: As in `run`.
        jilqr.SolveError: With ``throw=True``, when the loop failed.
    """
    x0, U0, noise_std, key, plant, bounds = _as_inputs(problem, x0, U0, noise_std, key, plant, bounds)
    result = _run_fixed(problem, x0, U0, params, int(steps), key, noise_std, options, plant, bounds)
    if throw:
        _raise_if_failed(result, options, "jilqr.mpc.run_fixed")
    return result
