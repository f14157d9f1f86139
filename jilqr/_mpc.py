"""Receding-horizon control (section 3.2 of the paper) around the iLQR iteration.

One MPC step (a) optimizes the plan with iLQR from its warm start, mu reset to
`solver.mu_init`; (b) applies the first input, plus optional Gaussian noise, to the
plant; (c) shifts the plan one step for the next step. The closed loop is a
`lax.while_loop` with fixed-size, padded logs, so it is jittable and vmappable over seeds.

Warm starts (see docs/reproduction.md for the measurements):

- ``"shift"``: the paper's pseudo-code, literally: shift states and inputs, overwrite the
  first state with the measured one, append f(x_N, u_last) repeating the last input. The
  resulting trajectory is not dynamically consistent; its cost is the cost of the stitched
  trajectory, which under input noise no real rollout can match, so iLQR rejects every
  step and mu explodes.
- ``"feedback"`` (default): roll the shifted plan out from the measured state under the
  feedback law u_i = u_bar_{i+1} + K_{i+1} (x_i - x_bar_{i+1}), with the previous solve's
  gains shifted by one step (``feedback_gains="shifted"``, default) or gains from a fresh
  backward pass on the shifted plan (``"fresh"``). The warm start is then a real rollout.
  ``feedback_gains="none"`` re-simulates the shifted inputs open loop (K = 0), for
  comparison: it drifts apart near the upright.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _bounds, _correction, _deprecation
from ._batching import update_if
from ._ilqr import iterate_implicit
from ._linesearch import forward_pass
from ._lqr import backward_pass
from ._options import Options
from ._problem import Problem, derivatives, note_problem, rollout
from ._solution import THROW_TRACED, SolveError, Status, is_traced


@dataclasses.dataclass(frozen=True)
class MPCOptions:
    """Static configuration of the MPC loop.

    - `solver`: `Options` of each step's iLQR (default: the paper's preset, relaxed
      acceptance on, with the staged line search: warm steps almost always accept
      alpha = 1, and the staged search accepts the same alpha as the parallel one).
    - `warm_start`: ``"feedback"`` (default) or ``"shift"``.
    - `feedback_gains`: ``"shifted"`` (default), ``"fresh"`` or ``"none"`` (open-loop
      re-simulation), for the feedback warm start. Shifted and fresh gains gave the same
      swing-ups (docs/reproduction.md); shifted ones save a derivative and a backward pass
      per MPC step.
    - `overwrite_first_input`: the paper's pseudo-code also sets the first input of the
      shifted plan to the input just applied; off by default (see docs/reproduction.md).
    - `max_steps`: cap on MPC steps (the paper: horizon + 500; ``None`` means that).
    - `goal_error`: the goal test, ``(x, params) -> scalar`` distance of the plant state x
      (n,) to the goal, called inside the loop with the `params` the MPC was given (the
      model's, not `plant_params`), so a goal read from params (e.g. ``params.cost.x_des``)
      moves the test with it; traced values, no recompilation. Every system of
      `jilqr.systems` offers one: ``goal_error=system.goal_error``. ``None`` (default): no
      goal test, the loop runs to ``max_steps`` and `reached` stays False (`jilqr.sweep`
      refuses that).
    - `goal_tol`: the goal counts as reached when ``goal_error(x, params) < goal_tol``
      (0.01 in the paper).
    - `error_fn`: deprecated: ``x -> scalar``, a goal test that cannot see params (a goal
      hard-coded in it ignores a changed ``params.cost.x_des``). Still works, with a
      `DeprecationWarning`; use `goal_error`. At most one of the two may be set.
    - `correction`: online model correction (jilqr/_correction.py, docs/robustness.md):
      ``None`` (default: the loop plans with the given model, as the paper),
      ``jilqr.mpc.DisturbanceEstimator(...)`` (offset-free MPC) or
      ``jilqr.mpc.ParameterEstimator(names=...)`` (online parameter estimation). The
      estimator's state rides in `MPCState.correction`; the final one is
      ``MPCResult.state.correction``.
    """

    solver: Options = Options.paper(line_search="staged")
    warm_start: str = "feedback"
    feedback_gains: str = "shifted"
    overwrite_first_input: bool = False
    max_steps: int | None = None
    goal_tol: float = 0.01
    error_fn: Callable | None = None
    goal_error: Callable | None = None
    correction: object = None

    def __post_init__(self):
        if self.correction is not None and not isinstance(
                self.correction, (_correction.DisturbanceEstimator, _correction.ParameterEstimator)):
            raise TypeError("MPCOptions.correction must be None, a jilqr.mpc.DisturbanceEstimator or a "
                            f"jilqr.mpc.ParameterEstimator, got {type(self.correction).__name__}")
        if self.error_fn is not None:
            if self.goal_error is not None:
                raise ValueError("MPCOptions: give goal_error (x, params) or the deprecated error_fn (x), not both")
            _deprecation.warn("MPCOptions(error_fn=...) (a goal test x -> scalar that cannot see params)",
                              "MPCOptions(goal_error=...), a function (x, params) -> scalar, e.g. "
                              "system.goal_error", stacklevel=4)
        for name in ("error_fn", "goal_error"):
            if getattr(self, name) is not None and not callable(getattr(self, name)):
                raise TypeError(f"MPCOptions.{name} must be callable or None, got {type(getattr(self, name)).__name__}")
        if self.warm_start not in ("feedback", "shift"):
            raise ValueError(f"warm_start must be 'feedback' or 'shift', got {self.warm_start!r}")
        if self.feedback_gains not in ("fresh", "shifted", "none"):
            raise ValueError(
                f"feedback_gains must be 'fresh', 'shifted' or 'none', got {self.feedback_gains!r}"
            )
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")

    def replace(self, **changes) -> "MPCOptions":
        if self.error_fn is not None and "error_fn" not in changes:
            # the deprecated error_fn was warned about when these options were made
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                return dataclasses.replace(self, **changes)
        return dataclasses.replace(self, **changes)

    @property
    def has_goal(self) -> bool:
        """Whether the loop has a goal test (`goal_error`, or the deprecated `error_fn`)."""
        return self.goal_error is not None or self.error_fn is not None

    def goal_distance(self, x, params):
        """The goal test's distance of x to the goal (NaN without a goal test), in the
        dtype of x. Traceable."""
        if self.goal_error is not None:
            err, name = self.goal_error(x, params), "goal_error(x, params)"
        elif self.error_fn is not None:
            err, name = self.error_fn(x), "error_fn(x)"
        else:
            return jnp.asarray(jnp.nan, x.dtype)
        err = jnp.asarray(err)
        if err.shape != ():
            raise ValueError(f"MPCOptions.{name} must return a scalar, got shape {err.shape}")
        return err.astype(x.dtype)

    def steps_for(self, horizon: int) -> int:
        return horizon + 500 if self.max_steps is None else self.max_steps


class MPCState(NamedTuple):
    """What carries from one MPC step to the next.

    - `X`: (N+1, n) warm-start plan states, `X[0]` the measured state.
    - `U`: (N, m) warm-start plan inputs.
    - `K`: (N, m, n) gains of the last solve, aligned with the plan.
    - `x`: (n,) measured plant state.
    - `constraints`: for a problem with general constraints, the (multipliers, penalties)
      of the last solve (`jilqr.Multipliers` each), shifted one stage like the plan: the
      next step's augmented Lagrangian starts from them. ``None`` otherwise.
    - `correction`: with ``MPCOptions.correction``, the estimator's `CorrectionState`
      (jilqr/_correction.py); ``None`` otherwise.
    """

    X: jax.Array
    U: jax.Array
    K: jax.Array
    x: jax.Array
    constraints: tuple | None = None
    correction: _correction.CorrectionState | None = None


class StepInfo(NamedTuple):
    """What one MPC step records."""

    x: jax.Array  # (n,) plant state after the step
    u: jax.Array  # (m,) applied input (with noise)
    iterations: jax.Array
    mu: jax.Array  # final mu of the step's iLQR
    alpha: jax.Array  # last accepted step size of the step's iLQR (NaN if none)
    cost: jax.Array  # cost of the optimized plan
    status: jax.Array


def initial_guess(kind, horizon: int, m: int = 1, dtype=None) -> jax.Array:
    """Initial input sequence (horizon, m): ``"zero"``, ``"sine"`` or ``"square"``
    (unit amplitude, period equal to the horizon, section 3.3.1), or any array."""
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


@_deprecation.renamed_keyword("U_init", "U0")
def init_state(problem: Problem, x0, U0, params, *, correction=None) -> MPCState:
    """The first plan: the rollout of U0 from x0. `correction`: the
    ``MPCOptions.correction`` that `step` will run with (its estimator starts at the
    nominal model), or ``None``."""
    X, _ = rollout(problem, x0, U0, params)
    N, m = U0.shape
    cons = None
    if problem.constrained:  # zero multipliers, zero penalties (= ALOptions.penalty_init)
        from ._constrained import initial_multipliers

        cons = initial_multipliers(problem, X, U0, params)
    est = None if correction is None else _correction.init(correction, problem, params, x0)
    return MPCState(X=X, U=U0, K=jnp.zeros((N, m, x0.shape[0]), X.dtype), x=x0, constraints=cons, correction=est)


def _last_accepted_alpha(history, iterations):
    idx = jnp.arange(history.alpha.shape[0])
    valid = history.accepted & (idx < iterations)
    last = jnp.max(jnp.where(valid, idx, -1))
    return jnp.where(last >= 0, history.alpha[jnp.maximum(last, 0)], jnp.nan)


def step(problem: Problem, state: MPCState, params, key, noise_std, options: MPCOptions,
         plant: Callable | None = None, plant_params=None, bounds=None, t=0, active=None):
    """One MPC step; returns (next MPCState, StepInfo, Solution). Traceable.

    `t`: the index of this MPC step (int, traced). The step's solve starts at stage t0 = t,
    so a time-varying problem's reference slides with the plan; the plant is stepped at t,
    and the shifted plan starts at t + 1. A `plant` takes the problem's signature
    (``plant(x, u, t, plant_params)`` for a time-varying problem).

    `bounds`: ``None`` or (lower, upper), each (N, m), the input limits of every plan (stage
    i of each plan). The plan is optimized under them, and the applied input (noise
    included) saturates at them, as an actuator would.

    Differentiable: each solve by implicit differentiation in the measured state and
    `params` (the warm start gets zero derivatives), the rest by plain autodiff.

    `active`: ``None`` or a bool; False skips the solve's iterations (the plan is applied as
    it is). The closed loop passes ``~done``: under `vmap` a run that has reached its goal
    then costs the others no iLQR iterations (its results are discarded anyway).

    With ``options.correction`` set, the step plans with the corrected model and updates
    the estimate in ``state.correction`` (jilqr/_correction.py); `params` stay the nominal
    model's.
    """
    if options.correction is not None:  # model correction: plan with the corrected model
        return _correction.corrected_step(step, problem, state, params, key, noise_std, options, plant,
                                          plant_params, bounds, t, active=active)
    t = jnp.asarray(t, jnp.int32)
    N = state.U.shape[0]
    plant_params = params if plant_params is None else plant_params
    # (a) optimize from the warm start, mu reset
    cons = state.constraints
    sol = iterate_implicit(problem, state.X, state.U, params, options.solver, mu=options.solver.mu_init,
                           bounds=bounds, t0=t, multipliers=None if cons is None else cons[0],
                           penalties=None if cons is None else cons[1], active=active)
    if sol.constraints is not None:  # shift the multipliers and penalties like the plan
        from ._constrained import shift_multipliers

        cons = (shift_multipliers(sol.constraints.multipliers), shift_multipliers(sol.constraints.penalties))
    # (b) apply the first input, with noise, to the plant
    u = sol.U[0] + noise_std * jax.random.normal(key, sol.U[0].shape, sol.U.dtype)
    if bounds is not None:
        u = jnp.clip(u, bounds[0][0], bounds[1][0])
    if plant is None:
        x_next = problem.f(state.x, u, t, plant_params)
    elif problem.time_varying:
        x_next = plant(state.x, u, t, plant_params)
    else:
        x_next = plant(state.x, u, plant_params)
    # (c) shift the plan
    x_tail = problem.f(sol.X[-1], sol.U[-1], t + N, params)
    X_shift = jnp.concatenate([sol.X[1:], x_tail[None]], axis=0)
    U_shift = jnp.concatenate([sol.U[1:], sol.U[-1:]], axis=0)
    K_shift = jnp.concatenate([sol.K[1:], sol.K[-1:]], axis=0)
    if options.overwrite_first_input:
        U_shift = U_shift.at[0].set(sol.U[0])
    if options.warm_start == "shift":
        new = MPCState(X=X_shift.at[0].set(x_next), U=U_shift, K=K_shift, x=x_next, constraints=cons)
    else:
        K = K_shift
        if options.feedback_gains == "fresh":
            db = None if bounds is None else (bounds[0] - U_shift, bounds[1] - U_shift)
            bp = backward_pass(derivatives(problem, X_shift, U_shift, params, t + 1), 0.0, bounds=db,
                               qp=options.solver.qp)
            K = jnp.where(bp.ok, bp.K, K_shift)
        elif options.feedback_gains == "none":
            K = jnp.zeros_like(K_shift)

        def feedback(_, X_shift, U_shift, K, params, x_next, bounds, t1):
            X, U, _ = forward_pass(problem, X_shift, U_shift, K, jnp.zeros_like(U_shift), 0.0, params,
                                   x_start=x_next, bounds=bounds, t0=t1)
            return X, U

        X_fallback = X_shift.at[0].set(x_next)
        fb_args = (X_shift, U_shift, K, params, x_next, bounds, t + 1)
        if active is None:
            X_new, U_new = feedback(None, *fb_args)
        else:  # a finished member of a vmapped batch skips it (its step is discarded)
            X_new, U_new = update_if(active, feedback, (X_fallback, U_shift), *fb_args, batched=options.solver.batch_decisions,
                                               unbatched_active=True)
        ok = jnp.all(jnp.isfinite(X_new)) & jnp.all(jnp.isfinite(U_new))
        new = MPCState(X=jnp.where(ok, X_new, X_fallback), U=jnp.where(ok, U_new, U_shift), K=K, x=x_next,
                       constraints=cons)
    info = StepInfo(
        x=x_next,
        u=u,
        iterations=sol.iterations,
        mu=sol.mu,
        alpha=_last_accepted_alpha(sol.history, sol.iterations),
        cost=sol.cost,
        status=sol.status,
    )
    return new, info, sol


class MPCLog(NamedTuple):
    """Padded per-step records of a closed loop of at most S steps.

    `x` is (S+1, n) with `x[0]` the initial state; the rest are (S, ...) and hold the
    `StepInfo` fields. Entries past `MPCResult.steps` are padding (NaN / -1).
    """

    x: jax.Array
    u: jax.Array
    iterations: jax.Array
    mu: jax.Array
    alpha: jax.Array
    cost: jax.Array
    status: jax.Array


class LoopCarry(NamedTuple):
    state: MPCState
    step: jax.Array
    done: jax.Array
    reached: jax.Array
    error: jax.Array
    log: MPCLog


class MPCResult(NamedTuple):
    """A closed-loop run.

    - `log`: the padded `MPCLog`.
    - `steps`: number of MPC steps run.
    - `reached`: whether ``goal_error(x, params) < goal_tol`` was reached (always False
      without a goal test).
    - `final_error`: the goal test's distance of the final state (NaN without one).
    - `first_iterations`: iLQR iterations of the first (cold) solve.
    - `state`: the final `MPCState`.

    `nonfinite_solves` counts the steps whose solve could not start (status NONFINITE: the
    warm start's cost was not finite, and the step applied its plan unoptimized).
    """

    log: MPCLog
    steps: jax.Array
    reached: jax.Array
    final_error: jax.Array
    first_iterations: jax.Array
    state: MPCState

    @property
    def nonfinite_solves(self) -> jax.Array:
        """Number of MPC steps whose solve ended with status NONFINITE (its warm start had a
        non-finite cost, so the plan was applied without an iteration). Works batched."""
        S = self.log.status.shape[-1]
        ran = jnp.arange(S) < jnp.asarray(self.steps)[..., None]
        return jnp.sum((self.log.status == Status.NONFINITE) & ran, axis=-1)

    @property
    def X(self):
        """(steps+1, n) closed-loop states (only for an unbatched, concrete result)."""
        return self.log.x[: int(self.steps) + 1]

    @property
    def U(self):
        return self.log.u[: int(self.steps)]


def _error(options: MPCOptions, x, params):
    return options.goal_distance(x, params)


def _reached(options: MPCOptions, err):
    return err < options.goal_tol if options.has_goal else jnp.array(False)


def _loop_init(problem, x0, U_init, params, options: MPCOptions, bounds=None) -> LoopCarry:
    U_init = _bounds.project(U_init, bounds)
    N, m = U_init.shape
    S = options.steps_for(N)
    n = x0.shape[0]
    dtype = x0.dtype
    state = init_state(problem, x0, U_init, params, correction=options.correction)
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
    )
    return LoopCarry(state, jnp.asarray(0, jnp.int32), reached, reached, err, log)


def _loop_advance(problem, carry: LoopCarry, stop_at, params, key, noise_std, options: MPCOptions,
                  plant, plant_params, bounds=None) -> LoopCarry:
    S = carry.log.u.shape[0]

    def cond(c):
        return ~c.done & (c.step < stop_at)

    def body(c: LoopCarry) -> LoopCarry:
        k = jax.random.fold_in(key, c.step)  # chunking-independent noise
        state, info, _ = step(problem, c.state, params, k, noise_std, options, plant, plant_params, bounds, c.step,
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
        )
        err = _error(options, info.x, params)
        reached = _reached(options, err)
        finite = jnp.all(jnp.isfinite(info.x))
        done = reached | (i + 1 >= S) | ~finite
        return LoopCarry(state, i + 1, done, reached, err, log)

    return jax.lax.while_loop(cond, body, carry)


def _loop_result(carry: LoopCarry) -> MPCResult:
    return MPCResult(
        log=carry.log,
        steps=carry.step,
        reached=carry.reached,
        final_error=carry.error,
        first_iterations=carry.log.iterations[0],
        state=carry.state,
    )


loop_init = jax.jit(_loop_init, static_argnames=("problem", "options"))
loop_advance = jax.jit(_loop_advance, static_argnames=("problem", "options", "plant"))
loop_result = jax.jit(_loop_result)


def _as_inputs(problem, x0, U_init, noise_std, key):
    x0 = jnp.asarray(x0)
    U_init = jnp.asarray(U_init, x0.dtype)
    if x0.ndim != 1:
        raise ValueError(f"x0 must have shape (n,), got shape {x0.shape}")
    if U_init.ndim != 2:
        raise ValueError(f"U0 must have shape (N, m), got shape {U_init.shape}")
    if key is None:
        if is_traced(noise_std) or np.any(np.asarray(noise_std) != 0):
            raise ValueError(
                "jilqr.mpc: noise_std > 0 (or a traced noise_std) needs an explicit key, e.g. "
                "key=jax.random.PRNGKey(seed); without noise the key may be omitted")
        key = jax.random.PRNGKey(0)  # unused: the noise is zero
    note_problem(problem, x0.shape, U_init.shape)
    return x0, U_init, jnp.asarray(noise_std, x0.dtype), key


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


@functools.partial(jax.jit, static_argnames=("problem", "options", "plant"))
def _run(problem, x0, U_init, params, key, noise_std, options, plant, plant_params, bounds=None):
    carry = _loop_init(problem, x0, U_init, params, options, bounds)
    carry = _loop_advance(problem, carry, jnp.iinfo(jnp.int32).max, params, key, noise_std, options,
                          plant, plant_params, bounds)
    return _loop_result(carry)


@_deprecation.renamed_keyword("U_init", "U0")
def run(problem: Problem, x0, U0, params=None, *, key=None, noise_std=0.0,
        options: MPCOptions = MPCOptions(), plant: Callable | None = None, plant_params=None,
        bounds=None, throw: bool = False) -> MPCResult:
    """Run the closed loop from x0 with initial plan inputs U0 (N, m).

    `bounds=(lower, upper)` limits the inputs (each broadcasting to (N, m), +-inf free; see
    `step`): every plan is optimized under them and the applied input saturates at them.

    Stops when ``options.goal_error(x, params) < options.goal_tol`` (the goal test sees
    this call's `params`, e.g. their ``cost.x_des``) or after ``options.steps_for(N)``
    steps; without a goal test (``goal_error=None``, the default) it always runs
    ``options.steps_for(N)`` steps and `reached` is False. `key` seeds the input noise of std `noise_std`
    (a traced value: sweeps over it do not recompile); it is required when `noise_std`
    is nonzero or traced (`ValueError` otherwise). The plant defaults to the model
    (`problem.dynamics` with `params`). Jittable and vmappable over x0, U0, params,
    key and noise_std.

    The default `MPCOptions().solver` is ``Options.paper(line_search="staged")``, not
    `jilqr.solve`'s `Options()`: the MPC reproduces the paper, relaxed acceptance included
    (it changed nothing measurable in our runs, docs/reproduction.md), and warm steps
    accept alpha = 1 almost always, so the staged line search skips the other ten
    rollouts. `Options()` keeps the plain algorithm for one-off and vmapped solves.

    `throw=True` raises `jilqr.SolveError` when the plant state became non-finite or, with
    a goal test, the goal was not reached; eager calls only (under `jit` /
    `vmap` it raises `ValueError`). The old keyword ``U_init=`` still works, with a
    `DeprecationWarning`.
    """
    x0, U0, noise_std, key = _as_inputs(problem, x0, U0, noise_std, key)
    bounds = _bounds.normalize(bounds, U0.shape[0], U0.shape[1], x0.dtype)
    result = _run(problem, x0, U0, params, key, noise_std, options, plant, plant_params, bounds)
    if throw:
        _raise_if_failed(result, options, "jilqr.mpc.run")
    return result


@_deprecation.renamed_keyword("U_init", "U0")
def run_chunked(problem: Problem, x0, U0, params=None, *, key=None, noise_std=0.0,
                options: MPCOptions = MPCOptions(), plant=None, plant_params=None,
                chunk: int = 50, callback: Callable[[int, int], None] | None = None,
                bounds=None, throw: bool = False) -> MPCResult:
    """`run` in chunks of `chunk` MPC steps, for progress reports. The result is identical
    to `run`'s. Eager only (it reads the step count between chunks).

    ``callback(steps_done, max_steps)`` is called once with ``steps_done == 0`` when the
    loop is compiled and about to take its first step (so the time to that call is the
    compile time), then after every chunk. An exception raised by `callback` propagates
    unchanged (e.g. to stop the loop early); the loop keeps no state between calls, so a
    later call starts afresh."""
    x0, U0, noise_std, key = _as_inputs(problem, x0, U0, noise_std, key)
    bounds = _bounds.normalize(bounds, U0.shape[0], U0.shape[1], x0.dtype)
    carry = loop_init(problem, x0, U0, params, options, bounds)
    S = options.steps_for(U0.shape[0])
    if callback is not None:
        # Compile the loop first: advancing to step 0 runs no step.
        carry = loop_advance(problem, carry, jnp.asarray(0, jnp.int32), params, key, noise_std, options,
                             plant, plant_params, bounds)
        carry.step.block_until_ready()
        callback(0, S)
    while True:
        stop_at = jnp.asarray(min(int(carry.step) + chunk, S), jnp.int32)
        carry = loop_advance(problem, carry, stop_at, params, key, noise_std, options, plant, plant_params, bounds)
        steps = int(carry.step)
        if callback is not None:
            callback(steps, S)
        if bool(carry.done) or steps >= S:
            break
    result = loop_result(carry)
    if throw:
        _raise_if_failed(result, options, "jilqr.mpc.run_chunked")
    return result


@functools.partial(jax.jit, static_argnames=("problem", "steps", "options", "plant"))
def _rollout_fixed(problem, x0, U_init, params, steps, key, noise_std, options, plant, plant_params, bounds=None):
    state = init_state(problem, x0, _bounds.project(U_init, bounds), params, correction=options.correction)

    def body(state, i):
        state, info, _ = step(problem, state, params, jax.random.fold_in(key, i), noise_std, options,
                              plant, plant_params, bounds, i)
        return state, info

    state, info = jax.lax.scan(body, state, jnp.arange(steps, dtype=jnp.int32))
    x = jnp.concatenate([x0[None], info.x], axis=0)
    log = MPCLog(x=x, u=info.u, iterations=info.iterations, mu=info.mu, alpha=info.alpha, cost=info.cost,
                 status=info.status)
    errors = jax.vmap(lambda xi: _error(options, xi, params))(x)
    reached = jnp.any(_reached(options, errors))
    return MPCResult(log=log, steps=jnp.asarray(steps, jnp.int32), reached=reached, final_error=errors[-1],
                     first_iterations=info.iterations[0], state=state)


@_deprecation.renamed_keyword("U_init", "U0")
def run_fixed(problem: Problem, x0, U0, params=None, *, steps: int, key=None, noise_std=0.0,
              options: MPCOptions = MPCOptions(), plant: Callable | None = None,
              plant_params=None, bounds=None, throw: bool = False) -> MPCResult:
    """Exactly `steps` closed-loop MPC steps as a `lax.scan`, for gradients (formerly
    `rollout_fixed`: it is a closed loop, not an open-loop rollout).

    Same arguments as `run`, except that the loop neither stops at the goal nor reads
    ``options.max_steps``; `reached` says whether some state came within ``goal_tol``.
    `jax.grad` and `jax.jvp` go through it (`run`'s `lax.while_loop` admits forward mode
    only): unrolled across MPC steps, implicit within each solve, with respect to x0,
    `params` (the model: costs and dynamics) and `plant_params`. Each solve is treated as
    exact: use a tight ``options.solver.tol`` where the gradient matters. `throw` as in
    `run` (the goal counts as reached when some state came within ``goal_tol``).
    """
    x0, U0, noise_std, key = _as_inputs(problem, x0, U0, noise_std, key)
    bounds = _bounds.normalize(bounds, U0.shape[0], U0.shape[1], x0.dtype)
    result = _rollout_fixed(problem, x0, U0, params, int(steps), key, noise_std, options, plant, plant_params,
                            bounds)
    if throw:
        _raise_if_failed(result, options, "jilqr.mpc.run_fixed")
    return result


rollout_fixed = _deprecation.renamed_function(run_fixed, "jilqr.mpc.rollout_fixed", "jilqr.mpc.run_fixed")
