"""Results of a solve: status codes, per-iteration history and the `Solution` pytree."""

from __future__ import annotations

import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Status(enum.IntEnum):
    """Integer status codes returned (traced) in `Solution.status`.

    `Status.message(code)` (or `Solution.message`) says what a code means.

    Attributes:
        CONVERGED: 0, the accepted cost decrease fell below `Options.tol`.
        MAX_ITERATIONS: 1, stopped after `Options.max_iterations` without converging.
        REGULARIZATION_LIMIT: 2, mu exceeded `Options.mu_max`: no step reduced the cost.
        NONFINITE: 3, x0, U0, params or the initial cost is not finite; nothing was solved.
        INVALID_BOUNDS: 4, some input bound is NaN, lower > upper, lower = +inf or
            upper = -inf; nothing was optimized.
        CONSTRAINT_VIOLATION: 5, the augmented Lagrangian stopped with the violation still
            above `ALOptions.tol`, or the interior point without converging and with the
            violation above `InteriorPointOptions.tol` (an infeasible problem).
        NOT_SOLVED: 6, an MPC step that ran no solve by design (a probe step of the
            identification phase).
    """

    CONVERGED = 0
    MAX_ITERATIONS = 1
    REGULARIZATION_LIMIT = 2
    NONFINITE = 3
    INVALID_BOUNDS = 4
    CONSTRAINT_VIOLATION = 5
    NOT_SOLVED = 6

    @classmethod
    def name_of(cls, code) -> str:
        """Readable name of a (concrete) status code.

        Args:
            code: A status code (an int or a concrete scalar array).

        Returns:
            The lower-case name, e.g. ``"converged"``.

        Raises:
            ValueError: `code` is not a status code.
        """
        return cls(int(code)).name.lower()

    @classmethod
    def message(cls, code):
        """What a (concrete) status code means, in a sentence.

        Args:
            code: A status code, or an array of codes (a vmapped batch). Not a tracer.

        Returns:
            A `str` for a scalar code; for an array of codes, a numpy array of `str` of
                the same shape. Unknown codes (e.g. the -1 padding of MPC logs) give
                ``"unknown status <code>"``.
        """
        codes = np.asarray(code)
        if codes.ndim == 0:
            return _message(int(codes))
        return np.vectorize(_message, otypes=[object])(codes.astype(int))


_IP_CONVERGED = ("converged: the KKT error (dual and primal residuals, complementarity) fell below "
                 "InteriorPointOptions.tol")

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
        "infeasible problem, or raise max_outer_iterations / penalty_max); or the interior point "
        "(InteriorPointOptions) stopped without converging with the violation above its tol (an "
        "infeasible problem, or raise Options.max_iterations)"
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

    Args:
        message: What failed, with the status's message.
        status: The `Status` code (an int, or a numpy array for a batch).
        result: The `Solution` (or `jilqr.mpc.MPCResult`) that would have been returned.

    Attributes:
        status: The `Status` code (an int, or a numpy array for a batch).
        result: The `Solution` (or `jilqr.mpc.MPCResult`) that would have been returned.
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
    """Fixed-size per-iteration record, length I = ``max_iterations``.

    Entries past ``Solution.iterations`` are NaN (``accepted`` is False there).

    Attributes:
        cost: (I,) cost after the iteration (the kept trajectory's cost).
        mu: (I,) regularization used by the iteration's backward pass.
        alpha: (I,) accepted step size, NaN when the iteration was rejected.
        expected_reduction: (I,) -Delta J(alpha) of eq. 9 at the accepted alpha
            (at alpha = 1 when rejected).
        actual_reduction: (I,) J_old - J_new at the accepted alpha.
        accepted: (I,) bool.
    """

    cost: jax.Array
    mu: jax.Array
    alpha: jax.Array
    expected_reduction: jax.Array
    actual_reduction: jax.Array
    accepted: jax.Array

    @staticmethod
    def empty(max_iterations: int, dtype) -> "History":
        """A history with no iteration recorded.

        Args:
            max_iterations: Its length I.
            dtype: The floating dtype of its arrays.

        Returns:
            NaN arrays of length I and `accepted` all False.
        """
        nan = jnp.full((max_iterations,), jnp.nan, dtype)
        return History(nan, nan, nan, nan, nan, jnp.zeros((max_iterations,), bool))


class Multipliers(NamedTuple):
    """Per-constraint arrays of a constrained problem (multipliers, penalties or values).

    Absent constraints have zero-size arrays.

    Attributes:
        inequality: (N, p), one row per stage.
        equality: (N, q), one row per stage.
        final_inequality: (p_f,), at x_N.
        final_equality: (q_f,), at x_N.
    """

    inequality: jax.Array
    equality: jax.Array
    final_inequality: jax.Array
    final_equality: jax.Array


class ConstraintInfo(NamedTuple):
    """What a constrained solve returns (`Solution.constraints`): the augmented Lagrangian's
    (`jilqr.ALOptions`) or the interior point's (`jilqr.InteriorPointOptions`).

    Attributes:
        violation: The largest violation over all constraints and stages: max(g, 0) for
            inequalities, |h| for equalities, of the returned (X, U).
        multipliers: `Multipliers` (inequality ones >= 0); the interior point's duals y
            (inequalities) and lam (equalities).
        penalties: `Multipliers`-shaped penalties rho. The interior point: its equality
            penalty rho on the equality rows and the slacks s on the inequality rows (so
            that MPC, which carries `multipliers` and `penalties` to the next step shifted
            like the plan, warm-starts duals and slacks).
        outer_iterations: Augmented Lagrangian: multiplier updates. Interior point: barrier
            updates.
        inner_iterations: Total iLQR iterations (all outer iterations; the interior point's
            iterations).
        slacks: Interior point: `Multipliers`-shaped slacks s > 0 of the inequalities
            (g + s = 0 at convergence; zero on the equality rows). ``None`` for the
            augmented Lagrangian.
        barrier: Interior point: the final barrier weight mu. ``None`` for the augmented
            Lagrangian.
        kkt_error: Interior point: IPOPT's scaled KKT error (dual residual, primal residual,
            complementarity s y) of the returned point. ``None`` for the augmented Lagrangian.
    """

    violation: jax.Array
    multipliers: Multipliers
    penalties: Multipliers
    outer_iterations: jax.Array
    inner_iterations: jax.Array
    slacks: "Multipliers | None" = None
    barrier: "jax.Array | None" = None
    kkt_error: "jax.Array | None" = None


class Solution(NamedTuple):
    """The result of `jilqr.solve` and `jilqr.solve_from`, a pytree (batched under `vmap`).

    Attributes:
        X: (N+1, n) states of the returned trajectory, ``X[0] == x0``.
        U: (N, m) inputs.
        K: (N, m, n) feedback gains of the last successful backward pass.
        k: (N, m) feedforward terms of the last successful backward pass.
        cost: Scalar total cost of (X, U).
        iterations: Number of iLQR iterations run (each is one backward pass attempt
            plus, when it succeeded, one line search).
        converged: Bool, ``status == Status.CONVERGED``.
        status: Int32 code, see `Status`.
        mu: Final regularization.
        history: Per-iteration `History` (of the last inner solve for a constrained problem).
        constraints: A `ConstraintInfo` for a problem with constraints (augmented
            Lagrangian), ``None`` otherwise. `iterations` then counts all inner iLQR
            iterations.
        gap: Multiple shooting (``Options(shooting="multiple")``): the largest gap
            ``max_i ||difference(X[i+1], f(X[i], U[i]))||_inf`` of the returned iterate,
            0 once a full step has made it a rollout. A solve converges only without gaps;
            one that stops with gaps (``gap > 0``, status MAX_ITERATIONS or
            REGULARIZATION_LIMIT) returns an X that is not the rollout of its U. Single
            shooting does not measure it (0): there X is the rollout of U once any step
            was accepted, and a `jilqr.solve_from` that accepted none returns the given X.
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
    gap: "jax.Array | None" = None

    @property
    def status_name(self) -> str:
        """Readable status, e.g. ``"converged"`` (an unbatched, concrete solution only).

        Returns:
            `Status.name_of(status)`.
        """
        return Status.name_of(self.status)

    @property
    def message(self):
        """What `status` means, in a sentence (concrete solutions only). A converged interior
        point says what converged (its KKT error), not the cost decrease of `Status.message`.

        Returns:
            A `str`, or a numpy array of `str` for a batched solution. See
                `Status.message`.
        """
        text = Status.message(self.status)
        if self.constraints is None or self.constraints.barrier is None:
            return text
        done = np.asarray(self.status) == Status.CONVERGED
        if np.ndim(text) == 0:
            return _IP_CONVERGED if done else text
        return np.where(done, _IP_CONVERGED, text)
