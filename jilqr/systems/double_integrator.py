"""A double integrator brought to rest at the goal: a linear-quadratic problem with an
exact answer (`exact_solution`).

State x = (p, v), input u = (a,), an acceleration. The continuous model ``(v, a)`` is
discretized exactly for an input held over the step (zero-order hold):

    p_next = p + dt v + dt^2 / 2 a,    v_next = v + dt a.

Costs, with e = x - x_des: ``running = 1/2 e^T diag(Q) e + 1/2 R a^2``,
``final = 1/2 e^T diag(Q_final) e``. The numbers are ours (a textbook LQ problem, no
external source): dt = 0.1, N = 50, x0 = (1, 0), goal (0, 0), Q = (1, 0.1), R = 0.1,
Q_final = (100, 100).

Because dynamics are linear and costs quadratic, iLQR converges in one step to the
unique optimum, which `exact_solution` computes independently by one dense solve of the
KKT system of the equality-constrained quadratic program.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._problem import Problem
from ._base import System, as_dtype, style, zero_inputs

DT = 0.1
HORIZON = 50
X0 = (1.0, 0.0)
X_GOAL = (0.0, 0.0)


class DoubleIntegratorParams(NamedTuple):
    """The double integrator's time step.

    Attributes:
        dt: The step of the zero-order-hold discretization (0.1 s).
    """
    dt: jax.Array


class CostParams(NamedTuple):
    """LQ weights.

    Attributes:
        Q: (2,) diagonal state weight.
        R: Scalar input weight.
        Q_final: (2,) diagonal final state weight.
        x_des: (2,) the goal, at rest at 0.
    """
    Q: jax.Array  # (2,) diagonal
    R: jax.Array  # scalar
    Q_final: jax.Array  # (2,) diagonal
    x_des: jax.Array


class Params(NamedTuple):
    """The double integrator's parameters, as every system's: ``Params(model, cost)``.

    Attributes:
        model: The `DoubleIntegratorParams`.
        cost: The `CostParams`.
    """
    model: DoubleIntegratorParams
    cost: CostParams


def default_params(dtype=None) -> Params:
    """The double integrator's default parameters.

    Args:
        dtype: The dtype of the values (default: float64 under x64, else float32).

    Returns:
        The `Params`.
    """
    dtype = as_dtype(dtype)
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return Params(
        DoubleIntegratorParams(dt=f(DT)),
        CostParams(Q=f([1.0, 0.1]), R=f(0.1), Q_final=f([100.0, 100.0]), x_des=f(X_GOAL)),
    )


def matrices(params: Params):
    """The zero-order-hold discretization x_next = A x + B u.

    Args:
        params: The double integrator's `Params`.

    Returns:
        ``(A, B)``, (2, 2) and (2, 1).
    """
    dt = params.model.dt
    one, zero = jnp.ones_like(dt), jnp.zeros_like(dt)
    A = jnp.stack([jnp.stack([one, dt]), jnp.stack([zero, one])])
    B = jnp.stack([0.5 * dt**2, dt])[:, None]
    return A, B


def continuous_dynamics(x, u, params: Params) -> jax.Array:
    """The double integrator's ODE.

    Args:
        x: (2,) state (p, v).
        u: (1,) acceleration.
        params: The double integrator's `Params`.

    Returns:
        (2,) dx/dt = (v, u).
    """
    return jnp.stack([x[1], u[0]])


def dynamics(x, u, params: Params) -> jax.Array:
    """The exact discrete dynamics, A x + B u (see `matrices`).

    Args:
        x: (2,) state (p, v).
        u: (1,) acceleration.
        params: The double integrator's `Params`.

    Returns:
        (2,) the next state.
    """
    A, B = matrices(params)
    return A @ x + B @ u


def running_cost(x, u, params: Params):
    """1/2 e^T diag(Q) e + 1/2 R |u|^2, e = x - x_des.

    Args:
        x: (2,) state.
        u: (1,) input.
        params: The double integrator's `Params`.

    Returns:
        The scalar stage cost.
    """
    c = params.cost
    e = x - c.x_des
    return 0.5 * jnp.sum(c.Q * e * e) + 0.5 * c.R * jnp.sum(u * u)


def final_cost(x, params: Params):
    """1/2 e^T diag(Q_final) e.

    Args:
        x: (2,) final state.
        params: The double integrator's `Params`.

    Returns:
        The scalar final cost.
    """
    c = params.cost
    e = x - c.x_des
    return 0.5 * jnp.sum(c.Q_final * e * e)


@functools.partial(jax.jit, static_argnames="N")
def exact_solution(x0, N: int, params: Params):
    """The optimum of the LQ problem from x0 over N steps, by one dense KKT solve.

    The unknowns are z = (x_0, ..., x_N, u_0, ..., u_{N-1}); the constraints are
    x_0 = x0 and x_{k+1} = A x_k + B u_k; the cost is 1/2 z^T H z + h^T z (+ const).
    The KKT system ``[[H, C^T], [C, 0]] [z; lam] = [-h; d]`` has (N+1) n + N m + (N+1) n
    unknowns: use it for small N (it is O(N^3)). Jitted (static in N: one program per
    horizon, where an eager call compiled each of its operations), traceable and
    differentiable.

    Args:
        x0: (2,) initial state.
        N: The horizon.
        params: The double integrator's `Params`.

    Returns:
        ``(X, U, cost)``: (N+1, 2) states, (N, 1) inputs and the scalar optimal cost.
    """
    A, B = matrices(params)
    c = params.cost
    n, m = B.shape
    dtype = A.dtype
    x0 = jnp.asarray(x0, dtype)
    nx, nu = (N + 1) * n, N * m
    q_diag = jnp.concatenate([jnp.tile(c.Q, N), c.Q_final])
    H = jnp.diag(jnp.concatenate([q_diag, jnp.full(nu, c.R, dtype)]))
    h = jnp.concatenate([-q_diag * jnp.tile(c.x_des, N + 1), jnp.zeros(nu, dtype)])
    # Row block 0: x_0 = x0; row block k + 1: x_{k+1} - A x_k - B u_k = 0.
    C = jnp.concatenate([
        jnp.kron(jnp.eye(N + 1, dtype=dtype), jnp.eye(n, dtype=dtype)) - jnp.kron(jnp.eye(N + 1, k=-1, dtype=dtype), A),
        -jnp.kron(jnp.eye(N + 1, N, k=-1, dtype=dtype), B),
    ], axis=1)
    d = jnp.concatenate([x0, jnp.zeros(N * n, dtype)])
    K = jnp.block([[H, C.T], [C, jnp.zeros((nx, nx), dtype)]])
    sol = jnp.linalg.solve(K, jnp.concatenate([-h, d]))
    X = sol[:nx].reshape(N + 1, n)
    U = sol[nx: nx + nu].reshape(N, m)
    running = jax.vmap(running_cost, in_axes=(0, 0, None))(X[:-1], U, params)
    return X, U, jnp.sum(running) + final_cost(X[-1], params)


def goal_error(x, params: Params) -> jax.Array:
    """The goal test: |x - x_des|.

    Args:
        x: (2,) state.
        params: The double integrator's `Params` (``params.cost.x_des`` is the goal).

    Returns:
        The scalar distance.
    """
    return jnp.linalg.norm(x - params.cost.x_des)


def draw(ax, x, params: Params, *, alpha: float = 1.0, color=None) -> list:
    """Draw a block at (p, 0) on a rail, with an arrow of length v (velocity).

    Args:
        ax: A matplotlib Axes.
        x: (2,) state.
        params: The double integrator's `Params`.
        alpha: Opacity.
        color: The color (default: matplotlib's).

    Returns:
        The matplotlib artists drawn.
    """

    x = np.asarray(x, float)
    (block,) = ax.plot([x[0]], [0.0], "s", ms=12, **style(alpha, color, "tab:red"))
    (velocity,) = ax.plot([x[0], x[0] + x[1]], [0.0, 0.0], "-", lw=1.5, **style(alpha, color, "tab:red"))
    return [block, velocity]


PROBLEM = Problem(dynamics, running_cost, final_cost)

SYSTEM = System(
    name="double_integrator",
    description="double integrator to rest at the goal: LQ, exact answer by a KKT solve",
    problems=(("quadratic", PROBLEM),),
    default_params=default_params,
    dt=DT,
    horizon=HORIZON,
    x0=X0,
    x_goal=X_GOAL,
    goal_error=goal_error,
    goal_tol=0.05,
    state_labels=("p", "v"),
    input_labels=("a",),
    angle_indices=(),
    draw=draw,
    initial_inputs=zero_inputs(1),
    continuous_dynamics=continuous_dynamics,
    integrator="exact",
    sources="ours (textbook LQ): dt 0.1, N 50, Q (1, 0.1), R 0.1, Q_final (100, 100)",
    mpc=None,
)
