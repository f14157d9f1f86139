"""Receding-horizon control around `jilqr.solve`: see `jilqr._mpc` for the design."""

from ._mpc import LoopCarry as LoopCarry
from ._mpc import MPCLog as MPCLog
from ._mpc import MPCOptions as MPCOptions
from ._mpc import MPCResult as MPCResult
from ._mpc import MPCState as MPCState
from ._mpc import StepInfo as StepInfo
from ._mpc import init_state as init_state
from ._mpc import initial_guess as initial_guess
from ._mpc import loop_advance as loop_advance
from ._mpc import loop_init as loop_init
from ._mpc import loop_result as loop_result
from ._mpc import rollout_fixed as rollout_fixed
from ._mpc import run as run
from ._mpc import run_chunked as run_chunked
from ._mpc import step as step
