"""Receding-horizon control around `jilqr.solve`: see `jilqr._mpc` for the design."""

from ._correction import CorrectionState as CorrectionState
from ._correction import CorrectionStatus as CorrectionStatus
from ._correction import DisturbanceEstimator as DisturbanceEstimator
from ._correction import ParameterEstimator as ParameterEstimator
from ._correction import estimate as estimate
from ._correction import estimated_params as estimated_params
from ._mpc import MPCLog as MPCLog
from ._mpc import MPCOptions as MPCOptions
from ._mpc import MPCResult as MPCResult
from ._mpc import MPCState as MPCState
from ._mpc import StepInfo as StepInfo
from ._mpc import init_state as init_state
from ._mpc import initial_guess as initial_guess
from ._mpc import rollout_fixed as rollout_fixed  # deprecated alias of run_fixed
from ._mpc import run as run
from ._mpc import run_chunked as run_chunked
from ._mpc import run_fixed as run_fixed
from ._mpc import step as step

# The loop's internals were exported here before; they are private now (progress
# reporting is `run_chunked(..., callback=...)`). Kept reachable, with a warning, for
# one release.
_DEPRECATED_INTERNALS = ("LoopCarry", "loop_init", "loop_advance", "loop_result")


def __getattr__(name):
    if name in _DEPRECATED_INTERNALS:
        from . import _deprecation, _mpc

        _deprecation.warn(f"jilqr.mpc.{name} (a loop internal)",
                          "jilqr.mpc.run_chunked(..., callback=...) for progress reports")
        return getattr(_mpc, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
