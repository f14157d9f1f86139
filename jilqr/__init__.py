"""jilqr: differentiable iLQR trajectory optimization and MPC in JAX."""

from . import costs as costs
from ._adjoint import AbstractAdjoint as AbstractAdjoint
from ._adjoint import ImplicitAdjoint as ImplicitAdjoint
from ._adjoint import Optimality as Optimality
from ._adjoint import UnrolledAdjoint as UnrolledAdjoint
from ._adjoint import optimality as optimality
from ._adjoint import solution_tangent as solution_tangent
from ._boxqp import BoxQPOptions as BoxQPOptions
from ._constrained import ALOptions as ALOptions
from ._constrained import constraint_values as constraint_values
from ._boxqp import BoxQPResult as BoxQPResult
from ._boxqp import box_qp as box_qp
from ._ilqr import solve as solve
from ._lqr import BackwardPass as BackwardPass
from ._lqr import backward_pass as backward_pass
from ._ilqr import solve_from as solve_from
from ._options import Options as Options
from ._problem import Problem as Problem
from ._problem import derivatives as derivatives
from ._problem import rollout as rollout
from ._problem import trajectory_cost as trajectory_cost
from ._solution import ConstraintInfo as ConstraintInfo
from ._solution import History as History
from ._solution import Multipliers as Multipliers
from ._solution import Solution as Solution
from ._solution import SolveError as SolveError
from ._solution import Status as Status

__version__ = "0.1.0"

from . import mpc as mpc  # noqa: E402
from ._mpc import MPCOptions as MPCOptions  # noqa: E402
from ._correction import DisturbanceEstimator as DisturbanceEstimator  # noqa: E402
from ._correction import ParameterEstimator as ParameterEstimator  # noqa: E402
from . import parts as parts  # noqa: E402
from ._sweep import SeedStats as SeedStats  # noqa: E402
from ._sweep import SweepPlan as SweepPlan  # noqa: E402
from ._sweep import SweepResult as SweepResult  # noqa: E402
from ._sweep import compile_batch as compile_batch  # noqa: E402
from ._sweep import run_batch as run_batch  # noqa: E402
from ._sweep import seed_stats as seed_stats  # noqa: E402
from ._sweep import summarize as summarize  # noqa: E402
from ._sweep import wilson_interval as wilson_interval  # noqa: E402
from ._sweep import sweep as sweep  # noqa: E402
