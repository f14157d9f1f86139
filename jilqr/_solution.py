"""Results of a solve: status codes, per-iteration history and the `Solution` pytree."""

from __future__ import annotations

import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp


class Status(enum.IntEnum):
    """Integer status codes returned (traced) in `Solution.status`."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    REGULARIZATION_LIMIT = 2
    NONFINITE = 3
    INVALID_BOUNDS = 4

    @classmethod
    def name_of(cls, code) -> str:
        """Readable name of a (concrete) status code, e.g. ``"converged"``."""
        return cls(int(code)).name.lower()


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
    - `history`: per-iteration `History`.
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

    @property
    def status_name(self) -> str:
        """Readable status (only for an unbatched, concrete solution)."""
        return Status.name_of(self.status)
