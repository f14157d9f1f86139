"""MuJoCo C as the plant of a closed loop: a `jilqr.mpc.Plant` whose step is ``mj_step`` on
an ``MjData`` of its own, called from the jitted loop through an ordered ``io_callback``."""

from __future__ import annotations

import copy
import time
from typing import Any

import jax
import numpy as np
from jax.experimental import io_callback

from ..mpc import Plant

try:
    import mujoco
except ImportError:  # the optional extra is not installed: `jilqr.mujoco.load` says so
    mujoco = None  # type: ignore[assignment]


class MuJoCoC:
    """The stateful MuJoCo C simulation behind `MuJoCoPlant` (its `dynamics`).

    It holds an ``MjData``: the first call (and each call after `reset`) sets its qpos and
    qvel from the state the loop passes; every call then applies the input for `substeps`
    ``mj_step``s from the simulation's own state (the loop's x is not fed back) and returns
    the measured ``concat(qpos, qvel)``, with Gaussian noise of standard deviation `noise`
    on the measurement (not on the simulation): on the hinge and slide positions and on all
    velocities (free and ball joints' positions are measured exactly).

    Attributes:
        mj_model: The simulated `mujoco.MjModel` (a copy: changing it changes only the plant).
        data: Its `mujoco.MjData`.
        substeps: ``mj_step`` calls per stage.
        steps: Stages simulated since the last `reset`.
        sim_time: Simulated seconds since the last `reset`.
        wall_time: Wall-clock seconds from the first call after `reset` to the last call.
    """

    def __init__(self, mj_model, substeps: int, noise: float = 0.0, seed: int = 0):
        self.mj_model = mj_model
        self.data = mujoco.MjData(mj_model)
        self.substeps = int(substeps)
        self.noise = float(noise)
        self._rng = np.random.default_rng(seed)
        mask = np.ones(mj_model.nq + mj_model.nv, bool)
        for j in range(mj_model.njnt):
            if mj_model.jnt_type[j] in (0, 1):  # free, ball: no noise on the stored pose
                a = int(mj_model.jnt_qposadr[j])
                mask[a: a + (7 if mj_model.jnt_type[j] == 0 else 4)] = False
        self._noise_mask = mask
        self.reset()

    def reset(self) -> None:
        """The next call starts the simulation from the state it is given."""
        self._started = False
        self._t0 = 0.0
        self.steps = 0
        self.sim_time = 0.0
        self.wall_time = 0.0

    @property
    def realtime_factor(self) -> float:
        """Simulated time / wall-clock time of the loop so far (above 1: faster than real
        time); NaN before two calls."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else float("nan")

    def measured_state(self) -> np.ndarray:
        """The simulation's ``concat(qpos, qvel)`` now, without noise."""
        return np.concatenate([self.data.qpos, self.data.qvel])

    def _step(self, x, u):
        m, d = self.mj_model, self.data
        if not self._started:
            d.qpos[:], d.qvel[:] = np.asarray(x[: m.nq]), np.asarray(x[m.nq:])
            mujoco.mj_forward(m, d)
            self._started = True
            self._t0 = time.perf_counter()
        d.ctrl[:] = np.asarray(u)
        for _ in range(self.substeps):
            mujoco.mj_step(m, d)
        self.steps += 1
        self.sim_time += self.substeps * float(m.opt.timestep)
        self.wall_time = time.perf_counter() - self._t0
        y = self.measured_state()
        if self.noise:
            y = y + self._noise_mask * self.noise * self._rng.standard_normal(y.shape)
        return y.astype(np.asarray(x).dtype)

    def __call__(self, x, u, params=None):
        del params  # the plant is its own model

        @jax.custom_batching.custom_vmap
        def mujoco_c(x, u):
            return io_callback(self._step, jax.ShapeDtypeStruct(x.shape, x.dtype), x, u, ordered=True)

        @mujoco_c.def_vmap
        def _batched(axis_size, in_batched, x, u):
            raise NotImplementedError("jilqr.mujoco.MuJoCoPlant is not batched: MuJoCo C steps one MjData, in "
                                      "order. Run its loop for one robot, and use the model itself as the plant "
                                      "of a vmapped loop or a sweep")

        return mujoco_c(x, u)


@jax.tree_util.register_pytree_node_class  # with Plant's flatten and unflatten
class MuJoCoPlant(Plant):
    """MuJoCo C as the plant (``model.plant()``): pass it as ``plant=`` to `jilqr.mpc.step`,
    `jilqr.mpc.run` and their kin.

    Limits: it is not batched (``jax.vmap`` of a loop with it fails: MuJoCo C steps one
    ``MjData``), and it is ordered (each stage applies its input exactly once, in order),
    so it cannot run inside a sweep.

    Attributes (besides `jilqr.mpc.Plant`'s):
        simulation: The `MuJoCoC` behind it (its ``data``, ``reset()``, ``steps``).
        realtime_factor: Simulated time / wall-clock time of the loop so far.
    """

    def __init__(self, model, *, noise: float = 0.0, seed: int = 0, mj_model=None):
        sim = MuJoCoC(copy.deepcopy(model.mj_model if mj_model is None else mj_model), model.substeps, noise, seed)
        object.__setattr__(self, "dynamics", sim)
        object.__setattr__(self, "params", None)

    def step(self, problem, x, u, t, model_params):
        """MuJoCo C's next state: one `mj_step` (per substep) of ``u``; the planning problem,
        the stage index (time-varying problems) and the parameters do not enter."""
        del problem, t, model_params
        return self.dynamics(x, u)

    @property
    def simulation(self) -> Any:
        return self.dynamics

    @property
    def realtime_factor(self) -> float:
        return self.simulation.realtime_factor
