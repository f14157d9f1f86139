"""Static solver configuration."""

from __future__ import annotations

import dataclasses

import numpy as np

from ._boxqp import BoxQPOptions
from ._constrained import ALOptions

_TASSA_ALPHAS = tuple(float(a) for a in 10.0 ** np.linspace(0.0, -3.0, 11))


@dataclasses.dataclass(frozen=True)
class Options:
    """Every number of the solver, as keyword fields.

    `Options` is hashable and passed to `jax.jit` as a static argument: two calls with
    equal options and the same shapes share one compilation; changing a field compiles
    once more for the new value.

    - `max_iterations`: cap on iLQR iterations (200 in the paper).
    - `tol`: absolute tolerance on the accepted cost decrease ``dcost`` (1e-4 in the paper).
    - `mu_init`: initial state-space regularization mu of eq. 6 (0 in the paper).
    - `mu_min`, `mu_max`, `delta_0`: the schedule of eq. 10, 11 (Tassa's 1e-6, 1e10, 1.6).
    - `alphas`: step sizes of the line search of eq. 8, largest first
      (Tassa's ``10**linspace(0, -3, 11)``).
    - `z_min`: minimum ratio of actual to expected reduction (eq. 9) to accept a step.
    - `accept_tol`: the paper's relaxed acceptance: also accept a step when
      ``|dcost| < accept_tol``. ``None`` (default) turns it off; the paper uses 1e-3.
    - `line_search`: ``"parallel"`` evaluates every alpha at once with `vmap`;
      ``"staged"`` tries alpha = 1 first and runs the parallel search over the remaining
      alphas only when the full step is rejected. Both accept the same alpha (and gave
      bit-identical solves in float64; in float32 the acrobot's cold solve took 55
      iterations with the parallel search and 56 with the staged one). Under `vmap`, with
      `batch_decisions`, the staged search is the faster (its fallback runs only for the
      members that need it: 336 against 249 member-iterations/s on 64 cold acrobot solves,
      and 3.67 against 4.64 ms per iteration unbatched; benchmarks/RESULTS.md). The default
      stays ``"parallel"`` so that single solves keep their results; `jilqr.MPCOptions` and
      `jilqr.sweep` use the staged search.
    - `hessian`: ``"gauss-newton"`` (default: second derivatives of the dynamics dropped,
      as in the paper, trajax and Crocoddyl) or ``"exact"`` (DDP: adds V'_x . f_zz to Q_xx,
      Q_uu and Q_ux, computed as the Hessian in z of the scalar V'_x^T f(x, u)).
    - `qp`: `BoxQPOptions` of the projected-Newton box QP used with input bounds and m > 1.
    - `backward_pass`: ``"sequential"`` (default: one `lax.scan` over the horizon, the
      faster one on CPU at every N measured, benchmarks/RESULTS.md) or ``"parallel"``
      (an associative scan over conditional value functions, depth O(log N), meant for
      GPUs). The parallel pass equals the sequential one at mu = 0 and is used only while
      mu == 0; iterations with mu > 0 run the sequential pass (the regularized value update
      has no parallel form, `jilqr._parallel_lqr`). It needs l_uu positive definite and
      does not support input bounds or ``hessian="exact"`` (NotImplementedError).
    - `constraints`: `ALOptions` of the augmented Lagrangian, used by problems with
      general constraints (`Problem(..., inequality=..., equality=...)`).
    - `batch_decisions`: under `jax.vmap`, take the loop's decisions once per batch
      (default True, `jilqr._batching`): a member that has converged pays for no further
      iteration of the others, the lazy derivatives and the staged line search's fallback
      run only for the members that need them, and nothing runs when none does. The
      results equal the single runs bit for bit either way. False gives plain `vmap`
      semantics (`lax.cond` becomes `select`: every member runs both branches, and every
      iteration until the slowest member converges), kept for comparison.
    """

    max_iterations: int = 200
    tol: float = 1e-4
    mu_init: float = 0.0
    mu_min: float = 1e-6
    mu_max: float = 1e10
    delta_0: float = 1.6
    alphas: tuple = _TASSA_ALPHAS
    z_min: float = 0.0
    accept_tol: float | None = None
    line_search: str = "parallel"
    hessian: str = "gauss-newton"
    qp: BoxQPOptions = BoxQPOptions()
    backward_pass: str = "sequential"
    constraints: ALOptions = ALOptions()
    batch_decisions: bool = True

    def __post_init__(self):
        object.__setattr__(self, "alphas", tuple(float(a) for a in self.alphas))
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if not self.alphas or any(a <= 0 for a in self.alphas):
            raise ValueError(f"alphas must be a non-empty set of positive numbers, got {self.alphas}")
        if list(self.alphas) != sorted(self.alphas, reverse=True):
            raise ValueError("alphas must be sorted from largest to smallest")
        if self.line_search not in ("parallel", "staged"):
            raise ValueError(f"line_search must be 'parallel' or 'staged', got {self.line_search!r}")
        if self.hessian not in ("gauss-newton", "exact"):
            raise ValueError(f"hessian must be 'gauss-newton' or 'exact', got {self.hessian!r}")
        if self.backward_pass not in ("sequential", "parallel"):
            raise ValueError(f"backward_pass must be 'sequential' or 'parallel', got {self.backward_pass!r}")
        if self.backward_pass == "parallel" and self.hessian == "exact":
            raise NotImplementedError("backward_pass='parallel' does not support hessian='exact' (the exact "
                                      "term depends on V'_x inside the recursion); use backward_pass='sequential'")
        if not isinstance(self.qp, BoxQPOptions):
            raise TypeError(f"qp must be a jilqr.BoxQPOptions, got {type(self.qp).__name__}")
        if not isinstance(self.constraints, ALOptions):
            raise TypeError(f"constraints must be a jilqr.ALOptions, got {type(self.constraints).__name__}")
        if self.delta_0 <= 1:
            raise ValueError(f"delta_0 must be > 1, got {self.delta_0}")

    def replace(self, **changes) -> "Options":
        return dataclasses.replace(self, **changes)

    @classmethod
    def paper(cls, **changes) -> "Options":
        """The paper's settings: mu_init 0, tol 1e-4, relaxed acceptance 1e-3, 200 iterations."""
        base = cls(max_iterations=200, tol=1e-4, mu_init=0.0, accept_tol=1e-3)
        return dataclasses.replace(base, **changes)
