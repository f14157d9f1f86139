"""The building blocks of one iLQR iteration, for profiling and for writing variants.

- `derivatives(problem, X, U, params) -> Derivatives` (also `jilqr.derivatives`);
- `backward_pass(derivs, mu) -> BackwardPass` (gains K, k, expected reductions dV1, dV2
  and whether Q_uu was positive definite);
- `forward_pass(problem, X, U, K, k, alpha, params) -> (X, U, cost)`, the rollout of eq. 8;
- `line_search(problem, X, U, K, k, cost, dV1, dV2, params, options) -> LineSearchResult`.

They are traceable and unjitted. Their signatures follow the solver's internals and may
change between releases more readily than `jilqr.solve`'s.
"""

from ._linesearch import LineSearchResult as LineSearchResult
from ._linesearch import forward_pass as forward_pass
from ._linesearch import line_search as line_search
from ._lqr import BackwardPass as BackwardPass
from ._lqr import backward_pass as backward_pass
from ._problem import Derivatives as Derivatives
from ._problem import derivatives as derivatives
