"""Noise-robustness sweeps: the closed loop for many seeds, vmapped in batches.

A sweep (`run`) runs `jilqr.mpc.run` for every (noise std, initial guess, seed) of a grid.
The grid (`SweepPlan`) is flattened noise-major into tasks, the tasks are cut into batches
of `batch`, and each batch (`run_batch`, `compile_batch`) is one jitted, vmapped call whose
output is a small `SeedStats` per seed: the padded per-step logs are reduced inside the
jitted function and never reach the host. Noise stds, initial guesses and seeds are
traced, so a whole sweep compiles once per batch size: once when ``batch`` divides the
number of tasks, and once more for a shorter last batch otherwise (choose ``batch`` to
divide it to compile once). The short batch is not padded to the full size (only to a
multiple of the device count, below): its closed loops are the grid's alone.

Seed ``s`` draws its input noise from ``jax.random.PRNGKey(s)`` (exactly as
``jilqr swingup --seed s``), and the same seed sees the same noise sequence, scaled, at
every noise std: the noise levels are compared on common random numbers.

With several JAX devices, each batch is split across a 1-D mesh with `jax.shard_map`:
every device runs the vmapped loop over its own slice and stops when its slice is done,
without talking to the others. Batches are padded (with copies of their last task) to a
multiple of the device count, and the batch boundaries depend on `batch` alone, so the
results do not depend on the number of devices. See docs/design.md ("Sweeps") for
several hosts.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from .._bounds import normalize as normalize_bounds
from ..mpc import MPCOptions, MPCResult, Plant, initial_guess
from ..mpc import run as run_mpc
from ..mpc._types import as_plant
from ._stats import SeedStats, SweepResult, seed_stats

AXIS = "tasks"


def _batch_stats(problem, x0, U_table, params, plant, bounds, seeds, noise_stds, init_index, options):
    def one(seed, noise_std, i):
        result = run_mpc(problem, x0, U_table[i], params, key=jax.random.PRNGKey(seed),
                         noise_std=noise_std, options=options, plant=plant, bounds=bounds)
        return seed_stats(result)

    return jax.vmap(one)(seeds, noise_stds, init_index)


@functools.partial(jax.jit, static_argnames=("problem", "options", "mesh"))
def _run_batch(problem, x0, U_table, params, plant, bounds, seeds, noise_stds, init_index, options, mesh):
    f = functools.partial(_batch_stats, problem, options=options)
    if mesh is None:
        return f(x0, U_table, params, plant, bounds, seeds, noise_stds, init_index)
    # Each device loops over its own slice: no collective inside the while loops.
    sharded = jax.shard_map(
        f, mesh=mesh, in_specs=(P(), P(), P(), P(), P(), P(AXIS), P(AXIS), P(AXIS)), out_specs=P(AXIS),
        check_vma=False,
    )
    return sharded(x0, U_table, params, plant, bounds, seeds, noise_stds, init_index)


def _to_global(tree, sharding):
    """Host arrays -> global jax.Arrays with `sharding`; every process passes the same values
    (works on one host and on several after `jax.distributed.initialize`)."""

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def _to_host(tree):
    if jax.process_count() > 1:
        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree.map(np.asarray, tree)


@dataclasses.dataclass(frozen=True)
class SweepPlan:
    """The grid of a sweep, flattened noise-major (noise std, then initial guess, then seed)
    into tasks and cut into batches of `batch` consecutive tasks."""

    noise_stds: tuple
    init_labels: tuple
    seeds: tuple
    batch: int

    def __post_init__(self):
        if self.batch < 1:
            raise ValueError(f"batch must be >= 1, got {self.batch}")
        if not (self.noise_stds and self.init_labels and self.seeds):
            raise ValueError("a sweep needs at least one noise std, one initial guess and one seed")
        if any(s < 0 for s in self.noise_stds):
            raise ValueError(f"noise stds must be >= 0, got {self.noise_stds}")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError("seeds must be distinct")

    @property
    def shape(self):
        """(noise stds, initial guesses, seeds)."""
        return len(self.noise_stds), len(self.init_labels), len(self.seeds)

    @property
    def n_tasks(self) -> int:
        return math.prod(self.shape)

    @property
    def n_batches(self) -> int:
        return -(-self.n_tasks // self.batch)

    def tasks(self, b: int):
        """Batch `b`'s tasks: (noise_index, init_index, seed_index), int arrays."""
        if not 0 <= b < self.n_batches:
            raise IndexError(f"batch {b} out of range [0, {self.n_batches})")
        flat = np.arange(b * self.batch, min((b + 1) * self.batch, self.n_tasks))
        return np.unravel_index(flat, self.shape)


def _is_labelled(init) -> bool:
    return isinstance(init, tuple) and len(init) == 2 and isinstance(init[0], str)


def init_labels(inits) -> tuple:
    """Names of initial guesses: the string itself, the label of a ``(label, array)`` pair,
    ``"array<j>"`` for an array."""
    return tuple(init if isinstance(init, str) else init[0] if _is_labelled(init) else f"array{j}"
                 for j, init in enumerate(inits))


def _require_goal(options: MPCOptions, fn: str) -> None:
    if not options.has_goal:
        raise ValueError(
            f"{fn}: the MPCOptions have no goal test (goal_error is None), so no closed loop can "
            f"reach the goal and every success rate would be 0 %; pass "
            f"MPCOptions(goal_error=..., goal_tol=...), e.g. goal_error=system.goal_error, "
            f"goal_tol=system.goal_tol for a system of jilqr.systems")


def _init_table(inits, horizon, m, dtype):
    table = []
    for init in inits:
        if _is_labelled(init):
            init = init[1]
        if isinstance(init, str):
            if horizon is None:
                raise ValueError("horizon is required for named initial guesses")
        else:
            init = np.asarray(init)
            horizon = init.shape[0] if horizon is None else horizon
            m = init.shape[1] if init.ndim == 2 else m
        table.append(initial_guess(init, horizon, m, dtype))
    return init_labels(inits), jnp.stack(table)


def _mesh(devices):
    devices = jax.devices() if devices is None else list(devices)
    return None if len(devices) <= 1 else Mesh(np.asarray(devices), (AXIS,))


def run_batch(problem, x0, U_table, params, seeds, noise_stds, init_index, *,
              options: MPCOptions, plant: Plant | Callable | None = None, devices=None,
              bounds=None) -> SeedStats:
    """One batch: `SeedStats` (numpy, leading axis B) of B closed loops, seed ``seeds[b]``
    with noise std ``noise_stds[b]`` from the initial inputs ``U_table[init_index[b]]``.

    `U_table`: (I, N, m) initial input sequences. `devices` (default: all) > 1 shards the
    batch over a 1-D mesh; the batch is padded to a multiple of their number. `plant`,
    `bounds`: the plant and the input limits, as `jilqr.mpc.run`. Raises `ValueError` when `options` have no goal
    test, as `run`.
    """
    _require_goal(options, "jilqr.sweep.run_batch")
    mesh = _mesh(devices)
    args, batched = _batch_inputs(mesh, x0, U_table, params, plant, seeds, noise_stds, init_index, bounds)
    out = _run_batch(problem, *args, *batched, options=options, mesh=mesh)
    return jax.tree.map(lambda a: a[: len(seeds)], _to_host(out))


def _batch_inputs(mesh, x0, U_table, params, plant, seeds, noise_stds, init_index, bounds=None):
    """The arguments of `_run_batch`, padded to a multiple of the mesh size and placed."""
    B = len(seeds)
    x0 = jnp.asarray(x0)
    pad = 0 if mesh is None else -B % mesh.size
    take = np.concatenate([np.arange(B), np.full(pad, B - 1, int)])
    seeds = np.asarray(seeds)[take]
    noise_stds = np.asarray(noise_stds, x0.dtype)[take]
    init_index = np.asarray(init_index, np.int32)[take]
    U_table = jnp.asarray(U_table, x0.dtype)
    bounds = normalize_bounds(bounds, U_table.shape[1], U_table.shape[2], x0.dtype)
    args = (x0, U_table, params, as_plant(plant), bounds)
    batched = (seeds, noise_stds, init_index)
    if mesh is not None:
        args = _to_global(args, NamedSharding(mesh, P()))
        batched = _to_global(batched, NamedSharding(mesh, P(AXIS)))
    return args, batched


def compile_batch(problem, x0, U_table, params, seeds, noise_stds, init_index, *,
                  options: MPCOptions, plant: Plant | Callable | None = None,
                  devices=None, bounds=None) -> Callable[[], SeedStats]:
    """`run_batch`, compiled ahead of time and not yet run: returns a function of no
    arguments that runs the batch and returns its `SeedStats`, as `run_batch` would.

    For timing: the compilation happens here, so the returned function's wall time is the
    run alone. Same arguments as `run_batch`."""
    _require_goal(options, "jilqr.sweep.compile_batch")
    mesh = _mesh(devices)
    B = len(seeds)
    args, batched = _batch_inputs(mesh, x0, U_table, params, plant, seeds, noise_stds, init_index, bounds)
    compiled = _run_batch.lower(problem, *args, *batched, options=options, mesh=mesh).compile()

    def run_compiled():
        return jax.tree.map(lambda a: a[:B], _to_host(compiled(*args, *batched)))

    return run_compiled


def run(problem, x0, params=None, *, seeds: Sequence[int], noise_stds: Sequence[float] = (0.0,),
        inits: Sequence = ("zero",), horizon: int | None = None, m: int = 1,
        options: MPCOptions = MPCOptions(), batch: int = 64, devices=None,
        plant: Plant | Callable | None = None, bounds=None,
        load_batch: Callable[[int], SeedStats | None] | None = None,
        on_batch: Callable[[int, SweepPlan, SeedStats], None] | None = None) -> SweepResult:
    """Closed-loop MPC for every (noise std, initial guess, seed), vmapped in batches.

    - `problem`, `x0` (n,), `params`, `options`, `plant` (a `jilqr.mpc.Plant`), `bounds`:
      as `jilqr.mpc.run`.
    - `seeds`: S distinct ints; seed s uses ``jax.random.PRNGKey(s)``.
    - `noise_stds`: K input-noise stds.
    - `inits`: I initial guesses: ``"zero"``, ``"sine"``, ``"square"`` (these need
      `horizon` and `m`, the number of inputs: default 1, pass ``system.m``), (N, m)
      arrays, or ``(label, array)`` pairs (e.g. ``("system", system.initial_inputs(N,
      params))``), labelled so in the result.
    - `batch`: closed loops per jitted call. `devices`: as `run_batch`.
    - `load_batch(b)`: returns the stored `SeedStats` of batch b, or None to compute it
      (for resuming). `on_batch(b, plan, stats)`: called after each computed batch.

    Returns a `SweepResult` whose `stats` have shape (K, I, S). Raises `ValueError` when
    `options` have no goal test (``goal_error``): the success rate would be 0 %.
    """
    _require_goal(options, "jilqr.sweep.run")
    x0 = jnp.asarray(x0)
    labels, U_table = _init_table(inits, horizon, m, x0.dtype)
    seeds = tuple(int(s) for s in seeds)
    plan = SweepPlan(tuple(float(s) for s in noise_stds), labels, seeds, int(batch))
    seed_array = np.asarray(seeds)
    noise_array = np.asarray(plan.noise_stds)
    parts, computed = [], []
    for b in range(plan.n_batches):
        k, i, s = plan.tasks(b)
        stats = load_batch(b) if load_batch is not None else None
        if stats is None:
            stats = run_batch(problem, x0, U_table, params, seed_array[s], noise_array[k], i,
                              options=options, plant=plant, devices=devices, bounds=bounds)
            computed.append(b)
            if on_batch is not None:
                on_batch(b, plan, stats)
        elif len(stats.steps) != len(s):
            raise ValueError(f"stored batch {b} holds {len(stats.steps)} tasks, the plan {len(s)}")
        parts.append(stats)
    flat = jax.tree.map(lambda *a: np.concatenate(a), *parts)
    grid = jax.tree.map(lambda a: a.reshape(plan.shape), flat)
    return SweepResult(noise_array, labels, seed_array, grid, tuple(computed))


def single_run(problem, x0, params=None, *, seed: int = 0, noise_std: float = 0.0, init="zero",
               horizon: int | None = None, m: int = 1, options: MPCOptions = MPCOptions(),
               plant: Plant | Callable | None = None, bounds=None) -> MPCResult:
    """One seed of a sweep with its full `MPCResult` (logs included), for figures:
    the same closed loop as the sweep's task (seed, noise_std, init)."""
    x0 = jnp.asarray(x0)
    _, U_table = _init_table([init], horizon, m, x0.dtype)
    return run_mpc(problem, x0, U_table[0], params, key=jax.random.PRNGKey(seed),
                   noise_std=noise_std, options=options, plant=plant, bounds=bounds)
