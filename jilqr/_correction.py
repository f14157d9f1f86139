"""Online model correction for MPC: the loop learns from its one-step prediction errors.

After every MPC step the loop knows the state it measured, x, the input it applied, u
(noise and saturation included), and the state the plant went to, x_next. The model
predicted ``f(x, u, params)``; the difference is the one-step prediction error

    e = x_next - f(x, u, params_hat).

Two estimators turn it into a corrected model, which the next step's solve plans with.
Both are plain JAX, run inside the jitted closed loop (`lax.while_loop`) and vmap over
seeds; their state rides in `MPCState.correction`.

- `DisturbanceEstimator` (offset-free MPC): an additive disturbance d on the dynamics,
  ``f(x, u, params) + d``, filtered from the prediction errors of the nominal model,
  ``d <- (1 - gain) d + gain e``, on the state components in `components` (default all),
  held over the first `horizon` stages of the plan (default all).
- `ParameterEstimator` (online parameter estimation): the model parameters named in
  `names` (paths into params, e.g. ``"model.m2"``) by recursive Gauss-Newton steps on the
  prediction error, with a prior at the nominal values and exponential forgetting. The
  parameters are estimated as relative deviations delta from their nominal values p0,
  ``p = p0 + |p0| delta`` (delta = 0 is the nominal model). With J = d f / d delta (by
  `jax.jacfwd` of the model), W = I / residual_std^2 and the prior precision
  L0 = I / prior_std^2, each step does

      L     <- forgetting L + (1 - forgetting) L0 + J^T W J
      delta <- delta + L^-1 (J^T W e - (1 - forgetting) L0 delta)

  the recursive minimizer of the forgetting-weighted squared prediction errors plus a
  prior pseudo-measurement per step. The information matrix L never falls below
  (1 - forgetting) L0, however little excitation there is (no covariance wind-up), and
  directions the data do not determine (combinations of parameters that the dynamics do
  not depend on separately) are held near the nominal values by the prior.

Failures are reported, never applied silently (`CorrectionState.status`, bit flags of
`CorrectionStatus`): an update that is not finite, or that leaves the trust region
``|delta| <= max_deviation`` (parameters), is rejected and counted; and when the corrected
model's filtered prediction error exceeds ``divergence_ratio`` times the nominal model's
(after `warmup` steps), the correction is switched off for the rest of the run and the
solver plans with the nominal model again.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._problem import Problem


class CorrectionStatus:
    """Bit flags of `CorrectionState.status` (OR-ed over the run; 0: every update applied)."""

    OK = 0
    REJECTED_NONFINITE = 1  # an update was not finite: not applied
    REJECTED_RANGE = 2  # a parameter update left |delta| <= max_deviation: not applied
    DIVERGED = 4  # the corrected predictions became worse than the nominal ones: correction off

    @staticmethod
    def describe(status) -> str:
        status = int(status)
        if status == 0:
            return "ok"
        names = [n for n, bit in (("rejected non-finite update", 1), ("rejected out-of-range update", 2),
                                  ("diverged: correction switched off", 4)) if status & bit]
        return ", ".join(names)


def _check_common(self):
    if not 0.0 < self.divergence_ratio:
        raise ValueError(f"divergence_ratio must be > 0, got {self.divergence_ratio}")
    if self.warmup < 0:
        raise ValueError(f"warmup must be >= 0, got {self.warmup}")


@dataclasses.dataclass(frozen=True)
class DisturbanceEstimator:
    """Offset-free MPC: plan with ``f(x, u, params) + d``, d filtered from the nominal
    model's one-step prediction errors.

    - `gain`: filter coefficient in (0, 1]: ``d <- (1 - gain) d + gain e`` (1: the last error).
    - `components`: indices of the state components d acts on (default ``None``: all). For
      a mechanical system whose model integrates positions kinematically from velocities
      (the acrobot's Euler step), pass the velocity components: parameter errors act on
      the accelerations, and a disturbance on positions cannot be compensated by an
      underactuated input anyway.
    - `horizon`: d acts on the first `horizon` stages of each plan (default ``None``: all);
      the one-step error of a fast swing is state dependent, so a constant held over the
      whole horizon is a poor model of it far ahead.
    - `divergence_ratio`, `warmup`, `error_filter`: the divergence test (module docstring):
      filtered squared errors with coefficient `error_filter`.
    """

    gain: float = 0.1
    components: tuple | None = None
    horizon: int | None = None
    divergence_ratio: float = 4.0
    warmup: int = 20
    error_filter: float = 0.05

    method = "disturbance"

    def __post_init__(self):
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"DisturbanceEstimator: gain must be in (0, 1], got {self.gain}")
        if self.components is not None:
            object.__setattr__(self, "components", tuple(int(i) for i in self.components))
            if not self.components:
                raise ValueError("DisturbanceEstimator: components must be None (all) or non-empty")
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"DisturbanceEstimator: horizon must be >= 1 or None, got {self.horizon}")
        _check_common(self)


@dataclasses.dataclass(frozen=True)
class ParameterEstimator:
    """Online estimation of the model parameters named in `names` (module docstring).

    - `names`: paths into params, dot-separated attribute names or dict keys, e.g.
      ``("model.m2",)`` for a system of `jilqr.systems` or ``("mass",)`` for a dict.
      Each names a float array (a scalar, usually); all of its entries are estimated.
    - `forgetting`: exponential forgetting factor in (0, 1] (1: no forgetting).
    - `prior_std`: prior std of each parameter, relative to its nominal value (|p0|, or
      1 where p0 = 0).
    - `residual_std`: the std assumed for the one-step prediction error, in state units,
      one number or one per state component; it weighs the data against the prior.
    - `max_deviation`: the trust region ``|delta| <= max_deviation`` (relative); an update
      that leaves it is rejected and reported.
    - `divergence_ratio`, `warmup`, `error_filter`: the divergence test, as
      `DisturbanceEstimator`.
    - `identify_steps`: an identification phase before the first plan (default 0: none).
      For the first `identify_steps` MPC steps the loop solves nothing: it applies a probe,
      ``u_j = probe_amplitude sin(2 pi (j + 1) t / probe_period)`` on input j (plus the
      input noise, saturated at the bounds), and the estimator learns from it; the first
      solve, at step `identify_steps`, is then a cold solve of the initial plan with the
      estimate. Those steps log status `Status.NOT_SOLVED`. Why: a swing begun under a
      wrong model is not saved by a correct model later (docs/robustness.md, "The
      identification phase").
    """

    names: tuple = ()
    forgetting: float = 0.99
    prior_std: float = 0.5
    residual_std: float | tuple = 1e-3
    max_deviation: float = 0.9
    divergence_ratio: float = 4.0
    warmup: int = 20
    error_filter: float = 0.05
    identify_steps: int = 0
    probe_amplitude: float = 1.0
    probe_period: int = 100

    method = "parameters"

    def __post_init__(self):
        names = (self.names,) if isinstance(self.names, str) else tuple(self.names)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"ParameterEstimator: names must be non-empty paths like 'model.m2', got {self.names!r}")
        if len(set(names)) != len(names):
            raise ValueError(f"ParameterEstimator: names must be distinct, got {names}")
        object.__setattr__(self, "names", names)
        if isinstance(self.residual_std, (list, tuple)):
            object.__setattr__(self, "residual_std", tuple(float(v) for v in self.residual_std))
            bad = any(not v > 0 for v in self.residual_std)
        else:
            bad = not self.residual_std > 0
        if bad:
            raise ValueError(f"ParameterEstimator: residual_std must be > 0, got {self.residual_std}")
        if not 0.0 < self.forgetting <= 1.0:
            raise ValueError(f"ParameterEstimator: forgetting must be in (0, 1], got {self.forgetting}")
        if not self.prior_std > 0 or not self.max_deviation > 0:
            raise ValueError("ParameterEstimator: prior_std and max_deviation must be > 0")
        if int(self.identify_steps) != self.identify_steps or self.identify_steps < 0:
            raise ValueError(f"ParameterEstimator: identify_steps must be an int >= 0, got {self.identify_steps}")
        if int(self.probe_period) != self.probe_period or self.probe_period < 1:
            raise ValueError(f"ParameterEstimator: probe_period must be an int >= 1, got {self.probe_period}")
        if not self.probe_amplitude >= 0:
            raise ValueError(f"ParameterEstimator: probe_amplitude must be >= 0, got {self.probe_amplitude}")
        object.__setattr__(self, "identify_steps", int(self.identify_steps))
        object.__setattr__(self, "probe_period", int(self.probe_period))
        _check_common(self)


Estimator = DisturbanceEstimator | ParameterEstimator


class CorrectionState(NamedTuple):
    """The estimator's state, carried from one MPC step to the next (`MPCState.correction`).

    - `delta`: (p,) relative parameter deviations (`ParameterEstimator`; (0,) otherwise).
    - `nominal`: (p,) the nominal values p0 of the estimated parameters, flattened.
    - `information`: (p, p) the information matrix L.
    - `disturbance`: (n,) the disturbance d (`DisturbanceEstimator`; zeros otherwise).
    - `error`, `nominal_error`: filtered squared one-step prediction errors of the
      corrected and of the nominal model.
    - `updates`, `rejected`: updates applied and rejected.
    - `status`: `CorrectionStatus` bit flags, OR-ed over the run.
    - `active`: False once the correction diverged and was switched off.
    """

    delta: jax.Array
    nominal: jax.Array
    information: jax.Array
    disturbance: jax.Array
    error: jax.Array
    nominal_error: jax.Array
    updates: jax.Array
    rejected: jax.Array
    status: jax.Array
    active: jax.Array


# ----------------------------------------------------------------------------- parameter paths


def _get(tree, path: str):
    node = tree
    for part in path.split("."):
        if isinstance(node, dict):
            if part not in node:
                raise ValueError(f"ParameterEstimator: params have no {path!r} (no key {part!r}; keys: "
                                 f"{', '.join(map(str, node))})")
            node = node[part]
        elif hasattr(node, part):
            node = getattr(node, part)
        else:
            fields = getattr(node, "_fields", None)
            extra = f"; fields: {', '.join(fields)}" if fields else ""
            raise ValueError(f"ParameterEstimator: params have no {path!r} (no field {part!r} in a "
                             f"{type(node).__name__}{extra})")
    return node


def _set(tree, parts, value):
    head, rest = parts[0], parts[1:]
    if isinstance(tree, dict):
        new = dict(tree)
        new[head] = value if not rest else _set(tree[head], rest, value)
        return new
    child = value if not rest else _set(getattr(tree, head), rest, value)
    if hasattr(tree, "_replace"):
        return tree._replace(**{head: child})
    if dataclasses.is_dataclass(tree):
        return dataclasses.replace(tree, **{head: child})
    raise TypeError(f"ParameterEstimator: cannot set field {head!r} of a {type(tree).__name__} "
                    f"(NamedTuples, dataclasses and dicts are supported)")


def _selected(est: ParameterEstimator, params):
    leaves = []
    for name in est.names:
        v = jnp.asarray(_get(params, name))
        if not jnp.issubdtype(v.dtype, jnp.floating):
            raise ValueError(f"ParameterEstimator: params.{name} must be a float array, got {v.dtype}")
        leaves.append(v)
    return leaves


def _with_values(est: ParameterEstimator, params, flat):
    """params with the estimated parameters set from the flat vector `flat`."""
    leaves = _selected(est, params)
    i = 0
    for name, leaf in zip(est.names, leaves):
        value = flat[i:i + leaf.size].reshape(leaf.shape).astype(leaf.dtype)
        params = _set(params, name.split("."), value)
        i += leaf.size
    return params


def _scale(nominal):
    return jnp.where(nominal != 0, jnp.abs(nominal), jnp.ones_like(nominal))


def estimated_params(est, params, cs: CorrectionState):
    """The params that the corrected model plans with (`ParameterEstimator`): the nominal
    params with the current estimate in; the nominal ones once the correction is off."""
    if not isinstance(est, ParameterEstimator):
        return params
    delta = jnp.where(cs.active, cs.delta, jnp.zeros_like(cs.delta))
    return _with_values(est, params, cs.nominal + _scale(cs.nominal) * delta)


def estimate(est, params, cs: CorrectionState) -> dict:
    """The current estimate as plain numbers: ``{name: value}`` for a `ParameterEstimator`
    (scalars as floats, arrays as lists), ``{"disturbance": [...]}`` for a
    `DisturbanceEstimator`. Eager, unbatched."""
    import numpy as np

    if isinstance(est, ParameterEstimator):
        p = estimated_params(est, params, cs)
        out = {}
        for name in est.names:
            v = np.asarray(_get(p, name))
            out[name] = float(v) if v.ndim == 0 else v.tolist()
        return out
    return {"disturbance": np.asarray(cs.disturbance).tolist()}


# ----------------------------------------------------------------------------- the planning model


class _Disturbed(NamedTuple):
    params: object
    d: jax.Array
    t0: jax.Array


@functools.lru_cache(maxsize=None)
def disturbed_problem(problem: Problem, horizon: int | None) -> Problem:
    """`problem` whose dynamics add ``p.d`` on stages t0 .. t0 + horizon - 1 of the plan,
    with params ``_Disturbed(params, d, t0)``. Time varying (it needs the stage index).
    One `Problem` per (problem, horizon), so jitted loops do not recompile."""

    def dynamics(x, u, t, p):
        x_next = problem.f(x, u, t, p.params)
        d = p.d if horizon is None else jnp.where(t - p.t0 < horizon, p.d, jnp.zeros_like(p.d))
        return x_next + d.astype(x_next.dtype)

    def stage(fn):
        if fn is None:
            return None
        return (lambda x, u, t, p: fn(x, u, t, p.params)) if problem.time_varying else (
            lambda x, u, t, p: fn(x, u, p.params))

    def final(fn):
        if fn is None:
            return None
        return (lambda x, t, p: fn(x, t, p.params)) if problem.time_varying else (lambda x, t, p: fn(x, p.params))

    return Problem(dynamics, stage(problem.running_cost), final(problem.final_cost), time_varying=True,
                   inequality=stage(problem.inequality), equality=stage(problem.equality),
                   final_inequality=final(problem.final_inequality), final_equality=final(problem.final_equality))


def _components_mask(est: DisturbanceEstimator, n: int, dtype):
    if est.components is None:
        return jnp.ones(n, dtype)
    if any(not -n <= i < n for i in est.components):
        raise ValueError(f"DisturbanceEstimator: components {est.components} out of range for n = {n}")
    return jnp.zeros(n, dtype).at[jnp.asarray(est.components)].set(1)


# ----------------------------------------------------------------------------- the estimators


def init(est, problem: Problem, params, x0) -> CorrectionState:
    """The estimator's first state: the nominal model, no data yet."""
    x0 = jnp.asarray(x0)
    n, dtype = x0.shape[0], x0.dtype
    if isinstance(est, ParameterEstimator):
        nominal = jnp.concatenate([jnp.ravel(v).astype(dtype) for v in _selected(est, params)])
    elif isinstance(est, DisturbanceEstimator):
        nominal = jnp.zeros((0,), dtype)
        _components_mask(est, n, dtype)  # range check
    else:
        raise TypeError(f"MPCOptions.correction must be a DisturbanceEstimator, a ParameterEstimator or None, "
                        f"got {type(est).__name__}")
    p = nominal.shape[0]
    L0 = jnp.eye(p, dtype=dtype) / jnp.asarray(getattr(est, "prior_std", 1.0), dtype) ** 2
    zero = jnp.zeros((), dtype)
    return CorrectionState(delta=jnp.zeros((p,), dtype), nominal=nominal, information=L0,
                           disturbance=jnp.zeros((n,), dtype), error=zero, nominal_error=zero,
                           updates=jnp.zeros((), jnp.int32), rejected=jnp.zeros((), jnp.int32),
                           status=jnp.zeros((), jnp.int32), active=jnp.asarray(True))


def planning_model(est, problem: Problem, params, cs: CorrectionState, t):
    """(problem, params) that the solver plans with at MPC step t."""
    if isinstance(est, ParameterEstimator):
        return problem, estimated_params(est, params, cs)
    d = jnp.where(cs.active, cs.disturbance, jnp.zeros_like(cs.disturbance))
    return disturbed_problem(problem, est.horizon), _Disturbed(params, d, jnp.asarray(t, jnp.int32))


def update(est, problem: Problem, params, cs: CorrectionState, x, u, x_next, t) -> CorrectionState:
    """One estimator update from the transition (x, u) -> x_next at stage t. Traceable."""
    dtype = x.dtype
    e_nominal = x_next - problem.f(x, u, t, params)
    if isinstance(est, ParameterEstimator):
        scale = _scale(cs.nominal)

        def model(delta):
            return problem.f(x, u, t, _with_values(est, params, cs.nominal + scale * delta))

        delta = jnp.where(cs.active, cs.delta, jnp.zeros_like(cs.delta))
        pred, J = model(delta), jax.jacfwd(model)(delta)  # (n,), (n, p)
        e = x_next - pred
        w = 1.0 / jnp.broadcast_to(jnp.asarray(est.residual_std, dtype), e.shape) ** 2
        lam = jnp.asarray(est.forgetting, dtype)
        p = delta.shape[0]
        L0 = jnp.eye(p, dtype=dtype) / jnp.asarray(est.prior_std, dtype) ** 2
        L = lam * cs.information + (1 - lam) * L0 + J.T @ (w[:, None] * J)
        g = J.T @ (w * e) - (1 - lam) * (L0 @ delta)
        new_delta = delta + jnp.linalg.solve(L, g)
        finite = jnp.all(jnp.isfinite(new_delta)) & jnp.all(jnp.isfinite(L))
        in_range = jnp.all(jnp.abs(new_delta) <= est.max_deviation)
        ok = finite & in_range
        flags = jnp.where(finite, 0, CorrectionStatus.REJECTED_NONFINITE) | jnp.where(
            finite & ~in_range, CorrectionStatus.REJECTED_RANGE, 0)
        new = cs._replace(delta=jnp.where(ok, new_delta, cs.delta), information=jnp.where(ok, L, cs.information))
    else:
        mask = _components_mask(est, x.shape[0], dtype)
        e = x_next - (problem.f(x, u, t, params) + jnp.where(cs.active, cs.disturbance, 0) * mask)
        a = jnp.asarray(est.gain, dtype)
        new_d = ((1 - a) * cs.disturbance + a * e_nominal) * mask
        ok = jnp.all(jnp.isfinite(new_d))
        flags = jnp.where(ok, 0, CorrectionStatus.REJECTED_NONFINITE)
        new = cs._replace(disturbance=jnp.where(ok, new_d, cs.disturbance))
    # the divergence test, on genuine predictions (the estimate before this update)
    b = jnp.asarray(est.error_filter, dtype)
    sq = jnp.where(jnp.isfinite(e), e, jnp.inf)
    err = (1 - b) * cs.error + b * jnp.sum(sq * sq)
    nom = (1 - b) * cs.nominal_error + b * jnp.sum(e_nominal * e_nominal)
    floor = jnp.asarray(jnp.finfo(dtype).eps, dtype) * (1 + jnp.sum(x_next * x_next))
    diverged = cs.active & (cs.updates + cs.rejected >= est.warmup) & ~(err <= est.divergence_ratio * nom + floor)
    status = cs.status | flags.astype(jnp.int32) | jnp.where(diverged, CorrectionStatus.DIVERGED, 0)
    return new._replace(error=err.astype(dtype), nominal_error=nom.astype(dtype),
                        updates=cs.updates + ok.astype(jnp.int32), rejected=cs.rejected + (~ok).astype(jnp.int32),
                        status=status.astype(jnp.int32), active=cs.active & ~diverged)


def _consistent_warm_start(plan_problem, plan_params, state, bounds, t, batched=True):
    """The warm start rolled out again under the model that this step plans with, from the
    measured state, under the plan's feedback law. The estimate changed since the plan was
    shifted, and a plan that is not a rollout of the planning model has a cost that no real
    rollout matches: iLQR would reject every step and mu explode (as with the ``"shift"``
    warm start). Where the model did not change, the rollout reproduces the plan exactly.

    When the estimate jumped (the first updates of a run), the plan's feedback gains
    (hundreds, after a cold solve) can drive that rollout far off: inputs of thousands, a
    cosh input cost of inf, and a solve that gives up at once (status NONFINITE) and leaves
    the loop applying a stale plan open loop. Then the open-loop rollout of the plan's
    inputs under the planning model is the warm start; under `vmap` only the members that
    need it run it (`_batching`). If that fails too, the shifted plan stays."""
    from ._batching import update_if
    from ._linesearch import forward_pass

    def rollout(_, X, U, K, p, x_start, b, t0):
        Xr, Ur, cost = forward_pass(plan_problem, X, U, K, jnp.zeros_like(U), 0.0, p, x_start=x_start, bounds=b,
                                    t0=t0)
        ok = jnp.isfinite(cost) & jnp.all(jnp.isfinite(Xr)) & jnp.all(jnp.isfinite(Ur))
        return Xr, Ur, ok

    X, U, ok = rollout(None, state.X, state.U, state.K, plan_params, state.x, bounds, t)
    X, U, ok = update_if(~ok, rollout, (X, U, ok), state.X, state.U, jnp.zeros_like(state.K), plan_params, state.x,
                         bounds, t, batched=batched)
    return state._replace(X=jnp.where(ok, X, state.X), U=jnp.where(ok, U, state.U))


def corrected_step(step_fn, problem: Problem, state, params, key, noise_std, options, plant, plant_params,
                   bounds, t, **kw):
    """`jilqr.mpc.step` with model correction: plan with the corrected model, apply the
    input to the plant (the model with `plant_params` when no plant is given), then update
    the estimate from the transition. Called by `step` when ``options.correction`` is set."""
    est = options.correction
    cs = state.correction
    if cs is None:
        raise ValueError(
            "jilqr.mpc.step: options.correction is set but the MPCState has no estimator state; build the "
            "state with jilqr.mpc.init_state(problem, x0, U0, params, correction=options.correction)")
    t = jnp.asarray(t, jnp.int32)
    plan_problem, plan_params = planning_model(est, problem, params, cs, t)
    if options.warm_start == "feedback":
        state = _consistent_warm_start(plan_problem, plan_params, state, bounds, t,
                                       batched=options.solver.batch_decisions)
    true_params = params if plant_params is None else plant_params
    if plant is None:
        def true_plant(x, u, tt, pp):
            return problem.f(x, u, tt, pp)
    elif problem.time_varying:
        true_plant = plant
    else:
        def true_plant(x, u, tt, pp):
            return plant(x, u, pp)
    if plan_problem.time_varying:
        inner_plant = true_plant
    else:
        def inner_plant(x, u, pp):
            return true_plant(x, u, t, pp)
    inner_options = options.replace(correction=None)
    K = getattr(est, "identify_steps", 0)
    if K == 0:
        new, info, sol = step_fn(plan_problem, state._replace(correction=None), plan_params, key, noise_std,
                                 inner_options, inner_plant, true_params, bounds, t, **kw)
    else:
        new, info, sol = _probe_or_step(step_fn, est, plan_problem, state._replace(correction=None), plan_params, key,
                                        noise_std, inner_options, inner_plant, true_params, bounds, t, **kw)
    cs = update(est, problem, params, cs, state.x, info.u, info.x, t)
    return new._replace(correction=cs), info, sol


def probe_input(est: ParameterEstimator, t, m: int, dtype):
    """The identification probe at MPC step t: ``A sin(2 pi (j + 1) t / period)`` on input j."""
    j = jnp.arange(1, m + 1, dtype=dtype)
    phase = 2 * jnp.pi * j * jnp.asarray(t, dtype) / est.probe_period
    return jnp.asarray(est.probe_amplitude, dtype) * jnp.sin(phase)


def _probe_or_step(step_fn, est, plan_problem, state, plan_params, key, noise_std, options, plant, plant_params,
                   bounds, t, active=None):
    """The identification phase: before step `identify_steps` apply the probe and keep the
    initial plan (its inputs are not shifted, so the first solve starts from them); from
    then on the ordinary step. The step's solve is skipped while probing (under `vmap`
    too: it gets ``active=False``); the rest of it is computed and discarded."""
    from ._mpc import StepInfo
    from ._solution import Status

    probing = t < est.identify_steps
    solve_active = ~probing if active is None else (active & ~probing)
    new, info, sol = step_fn(plan_problem, state, plan_params, key, noise_std, options, plant, plant_params, bounds,
                             t, active=solve_active)
    m, dtype = state.U.shape[1], state.U.dtype
    u = probe_input(est, t, m, dtype) + noise_std * jax.random.normal(key, (m,), dtype)
    if bounds is not None:
        u = jnp.clip(u, bounds[0][0], bounds[1][0])
    x_next = plant(state.x, u, t, plant_params) if plan_problem.time_varying else plant(state.x, u, plant_params)
    nan = jnp.asarray(jnp.nan, dtype)
    probe_info = StepInfo(x=x_next, u=u, iterations=jnp.zeros_like(info.iterations), mu=nan, alpha=nan, cost=nan,
                          status=jnp.asarray(Status.NOT_SOLVED, info.status.dtype))
    probe_state = state._replace(x=x_next)

    def pick(a, b):
        return jax.tree.map(lambda p, q: jnp.where(probing, p, q), a, b)

    return pick(probe_state, new), pick(probe_info, info), sol
