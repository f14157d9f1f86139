"""The building blocks of one iLQR iteration, for profiling and for writing variants.

- `derivatives(problem, X, U, params) -> Derivatives`, and `dynamics_curvature` (the
  second-order term of exact DDP) with `curvature_points` (its per-stage inputs);
- `backward_pass(derivs, mu) -> BackwardPass` (gains K, k, expected reductions dV1, dV2
  and whether Q_uu was positive definite);
- `forward_pass(problem, X, U, K, k, alpha, params) -> (X, U, cost)`, the rollout of eq. 8;
- `line_search(problem, X, U, K, k, cost, dV1, dV2, params, options) -> LineSearchResult`;
- `box_qp(H, g, lower, upper, x_init, options) -> BoxQPResult`, the projected-Newton QP
  of the control-limited backward pass.

They are traceable and unjitted. Their signatures follow the solver's internals and may
change between releases more readily than `jilqr.solve`'s.
"""

from ._backward_pass import BackwardPass as BackwardPass
from ._backward_pass import backward_pass as backward_pass
from ._boxqp import BoxQPResult as BoxQPResult
from ._boxqp import box_qp as box_qp
from ._derivatives import Derivatives as Derivatives
from ._derivatives import curvature_points as curvature_points
from ._derivatives import derivatives as derivatives
from ._derivatives import dynamics_curvature as dynamics_curvature
from ._line_search import LineSearchResult as LineSearchResult
from ._line_search import forward_pass as forward_pass
from ._line_search import line_search as line_search
