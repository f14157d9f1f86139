"""Results of a solve: status codes, per-iteration history and the `Solution` pytree."""

from __future__ import annotations

import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Status(enum.IntEnum):
    """Integer status codes returned (traced) in `Solution.status`."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    REGULARIZATION_LIMIT = 2
    NONFINITE = 3
    INVALID_BOUNDS = 4
    CONSTRAINT_VIOLATION = 5
    NOT_SOLVED = 6

    @classmethod
    def name_of(cls, code) -> str:
        """Readable name of a (concrete) status code, e.g. ``"converged"``."""
        return cls(int(code)).name.lower()

    @classmethod
    def message(cls, code):
        """What a (concrete) status code means, in a sentence.

        A scalar code gives a `str`; an array of codes (a vmapped batch) gives a numpy
        array of `str` of the same shape. Unknown codes (e.g. the -1 padding of MPC logs)
        give ``"unknown status <code>"``."""
        codes = np.asarray(code)
        if codes.ndim == 0:
            return _message(int(codes))
        return np.vectorize(_message, otypes=[object])(codes.astype(int))


_MESSAGES = {
    Status.CONVERGED: "converged: the accepted cost decrease fell below Options.tol",
    Status.MAX_ITERATIONS: (
        "max_iterations: stopped after Options.max_iterations iterations without converging "
        "(raise max_iterations, loosen tol, or start from a better U0)"
    ),
    Status.REGULARIZATION_LIMIT: (
        "regularization_limit: the regularization mu exceeded Options.mu_max, no step reduced "
        "the cost (a poor initial guess, a non-smooth or ill-conditioned problem, or the "
        "optimum already reached to round-off)"
    ),
    Status.NONFINITE: (
        "nonfinite: x0, U0, params or the initial cost is not finite (NaN or inf); nothing "
        "was solved and the returned arrays are the finite inputs, cost = inf"
    ),
    Status.INVALID_BOUNDS: (
        "invalid_bounds: some input bound is NaN, lower > upper, lower = +inf or upper = -inf; "
        "nothing was optimized (the returned U0 is clipped to the valid entries)"
    ),
    Status.CONSTRAINT_VIOLATION: (
        "constraint_violation: the augmented Lagrangian stopped at ALOptions.max_outer_iterations "
        "(or the penalty cap) with the constraint violation still above ALOptions.tol (an "
        "infeasible problem, or raise max_outer_iterations / penalty_max)"
    ),
    Status.NOT_SOLVED: (
        "not_solved: this MPC step ran no solve by design (a probe step of the identification "
        "phase, ParameterEstimator.identify_steps); it applied the probe input"
    ),
}


def _message(code: int) -> str:
    try:
        return _MESSAGES[Status(code)]
    except ValueError:
        return f"unknown status {code}"


class SolveError(RuntimeError):
    """Raised by ``jilqr.solve(..., throw=True)`` (and the MPC loops) when a solve fails.

    - `status`: the `Status` code (an int, or a numpy array for a batch).
    - `result`: the `Solution` (or `MPCResult`) that would have been returned.
    """

    def __init__(self, message: str, status=None, result=None):
        super().__init__(message)
        self.status = status
        self.result = result


def is_traced(tree) -> bool:
    """Whether some leaf of `tree` is a JAX tracer (inside `jit`, `vmap`, `grad`, ...)."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


THROW_TRACED = (
    "throw=True needs concrete results, but {fn} is being traced (under jax.jit, jax.vmap, "
    "jax.grad or similar): the status is only known when the compiled code runs. Use "
    "throw=False (the default) there and check `status` (or `Status.message(status)`) on the "
    "result instead."
)


class History(NamedTuple):
    """Fixed-size per-iteration record, length ``max_iterations``.

    Entries past ``Solution.iterations`` are NaN (``accepted`` is False there).

    - `cost`: (I,) cost after the iteration (the kept trajectory's cost).
    - `mu`: (I,) regularization used by the iteration's backward pass.
    - `alpha`: (I,) accepted step size, NaN when the iteration was rejected.
    - `expected_reduction`: (I,) -Delta J(alpha) of eq. 9 at the accepted alpha
      (at alpha = 1 when rejected).
    - `actual_reduction`: (I,) J_old - J_new at the accepted alpha.
    - `accepted`: (I,) bool.
    """

    cost: jax.Array
    mu: jax.Array
    alpha: jax.Array
    expected_reduction: jax.Array
    actual_reduction: jax.Array
    accepted: jax.Array

    @staticmethod
    def empty(max_iterations: int, dtype) -> "History":
        nan = jnp.full((max_iterations,), jnp.nan, dtype)
        return History(nan, nan, nan, nan, nan, jnp.zeros((max_iterations,), bool))


class Multipliers(NamedTuple):
    """Per-constraint arrays of a constrained problem: `inequality` (N, p), `equality`
    (N, q), `final_inequality` (p_f,), `final_equality` (q_f,); absent constraints have
    zero-size arrays."""

    inequality: jax.Array
    equality: jax.Array
    final_inequality: jax.Array
    final_equality: jax.Array


class ConstraintInfo(NamedTuple):
    """What the augmented Lagrangian returns (`Solution.constraints`).

    - `violation`: the largest violation over all constraints and stages: max(g, 0) for
      inequalities, |h| for equalities, of the returned (X, U).
    - `multipliers`: `Multipliers` (inequality ones >= 0).
    - `penalties`: `Multipliers`-shaped penalties rho.
    - `outer_iterations`: augmented Lagrangian (multiplier update) iterations.
    - `inner_iterations`: total iLQR iterations over all outer iterations.
    """

    violation: jax.Array
    multipliers: Multipliers
    penalties: Multipliers
    outer_iterations: jax.Array
    inner_iterations: jax.Array


class Solution(NamedTuple):
    """The result of `jilqr.solve`.

    - `X`: (N+1, n) states of the returned trajectory, `X[0] == x0`.
    - `U`: (N, m) inputs.
    - `K`: (N, m, n) feedback gains of the last successful backward pass.
    - `k`: (N, m) feedforward terms of the last successful backward pass.
    - `cost`: scalar total cost of (X, U).
    - `iterations`: number of iLQR iterations run (each is one backward pass attempt
      plus, when it succeeded, one line search).
    - `converged`: bool, ``status == Status.CONVERGED``.
    - `status`: int32 code, see `Status`.
    - `mu`: final regularization.
    - `history`: per-iteration `History` (of the last inner solve for a constrained problem).
    - `constraints`: a `ConstraintInfo` for a problem with constraints (augmented
      Lagrangian), ``None`` otherwise. `iterations` then counts all inner iLQR iterations.
    """

    X: jax.Array
    U: jax.Array
    K: jax.Array
    k: jax.Array
    cost: jax.Array
    iterations: jax.Array
    converged: jax.Array
    status: jax.Array
    mu: jax.Array
    history: History
    constraints: "ConstraintInfo | None" = None

    @property
    def status_name(self) -> str:
        """Readable status (only for an unbatched, concrete solution)."""
        return Status.name_of(self.status)

    @property
    def message(self):
        """What `status` means, in a sentence: a `str`, or a numpy array of `str` for a
        batched solution (concrete solutions only). See `Status.message`."""
        return Status.message(self.status)
