"""The optimal control problem, its validation, rollouts and automatic derivatives."""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, Callable

import jax
import jax.numpy as jnp

from .manifolds import AbstractManifold


@dataclasses.dataclass(frozen=True)
class Problem:
    """A discrete-time finite-horizon optimal control problem.

    With ``time_varying=True`` each function also gets the absolute stage index `t` (an
    int32 scalar, traced): ``dynamics(x, u, t, params)``, ``running_cost(x, u, t, params)``,
    ``final_cost(x, t, params)``, and the constraint functions take t too, like the costs.
    Stage i of a solve sees t = t0 + i (``jilqr.solve(..., t0=...)``), the final cost
    t = t0 + N, and MPC step s solves with t0 = s, so a reference trajectory indexed by t
    slides with the plan. Index arrays with `t` directly (e.g. ``ref[t]``; JAX clamps
    out-of-range indices) or with ``jnp.take(ref, t, mode="clip")``.

    All the functions are pure JAX functions; `params` is any pytree or ``None``.
    Derivatives are taken with `jax.jacfwd` / `jax.hessian`; nobody writes them by hand. A
    `Problem` is hashable (by the identity of its functions) and is a static argument of
    `jax.jit`.

    A problem with constraints (the optional keywords `inequality`, `equality`,
    `final_inequality`, `final_equality`) is solved by the primal-dual interior point
    (`jilqr.InteriorPointOptions`, the default of `Options`) or by an augmented Lagrangian
    around iLQR (`Options(constraints=jilqr.ALOptions())`); input box limits stay in ``bounds=``.

    Build a `Problem` once and reuse it: a new `Problem` made from freshly created
    functions (a lambda or closure re-created in a loop) is a new static argument, so every
    solve with it compiles again and the compilation cache grows. Pass the numbers that
    change through `params` instead. `jilqr.solve` warns (`UserWarning`, once) when it
    sees several such look-alike problems (same code) with the same shapes.

    Attributes:
        dynamics: ``dynamics(x, u, params) -> x_next``: (n,), (m,) -> (n,).
        running_cost: ``running_cost(x, u, params) -> scalar``, the cost of stages
            i = 0..N-1.
        final_cost: ``final_cost(x, params) -> scalar``, the cost of x_N.
        time_varying: Each function also gets the stage index t (keyword only, default
            False; see above).
        inequality: ``inequality(x, u, params) -> (p,)``, each component <= 0 at every
            stage i = 0..N-1, or ``None`` (keyword only, like the three below).
        equality: ``equality(x, u, params) -> (q,)``, == 0 at every stage, or ``None``.
        final_inequality: ``final_inequality(x, params) -> (p_f,)``, <= 0 on x_N, or
            ``None``.
        final_equality: ``final_equality(x, params) -> (q_f,)``, == 0 on x_N, or ``None``.
        state: The state space, a `jilqr.manifolds` manifold (``None``, the default, is the
            vector space R^n). With a manifold such as a `UnitQuaternion` part, the
            functions take and return stored states (``state.dim`` numbers) and the solver
            works in the tangent space (``state.tangent_dim``): the gains `K` are
            (N, m, tangent_dim). See docs/guide/manifolds.md.
        derivatives: How the solver's derivative pass gets the dynamics Jacobians:
            ``"autodiff"`` (the default, `jax.jacfwd`) or ``"fd"`` (central differences in
            the same coordinates, the tangent space on a manifold, with the 2(n+m) perturbed
            evaluations of each stage vmapped). ``"fd"`` serves dynamics whose autodiff is
            poor or slow to compile (MuJoCo contact through `jilqr.mujoco`'s MJX backend); the costs and
            constraints stay on autodiff, and so do `jilqr.ImplicitAdjoint`'s gradients
            and the estimators. ``hessian="exact"`` needs ``"autodiff"``.

    Raises:
        TypeError: `state` is neither ``None`` nor a `jilqr.manifolds` manifold.
        ValueError: `derivatives` is neither ``"autodiff"`` nor ``"fd"``.
    """

    dynamics: Callable[..., Any]
    running_cost: Callable[..., Any]
    final_cost: Callable[..., Any]
    time_varying: bool = dataclasses.field(default=False, kw_only=True)
    # General constraints (augmented Lagrangian, jilqr/_constrained.py): stage functions
    # (x, u, params) -> (p,) with g <= 0 / h == 0 at i = 0..N-1, final ones (x, params) on x_N.
    inequality: Callable[..., Any] | None = dataclasses.field(default=None, kw_only=True)
    equality: Callable[..., Any] | None = dataclasses.field(default=None, kw_only=True)
    final_inequality: Callable[..., Any] | None = dataclasses.field(default=None, kw_only=True)
    final_equality: Callable[..., Any] | None = dataclasses.field(default=None, kw_only=True)
    state: AbstractManifold | None = dataclasses.field(default=None, kw_only=True)
    derivatives: str = dataclasses.field(default="autodiff", kw_only=True)

    def __post_init__(self):
        if self.state is not None and not isinstance(self.state, AbstractManifold):
            raise TypeError(f"Problem: state must be None or a jilqr.manifolds manifold, got "
                            f"{type(self.state).__name__}")
        if self.derivatives not in ("autodiff", "fd"):
            raise ValueError(f"Problem: derivatives must be 'autodiff' or 'fd', got {self.derivatives!r}")

    @property
    def flat(self) -> bool:
        """Whether the state space is a vector space with the identity chart (no manifold,
        or `Euclidean`): the solver's plain code path."""
        return self.state is None or self.state.flat

    @property
    def manifold(self) -> AbstractManifold:
        """The state manifold (`state`).

        Raises:
            ValueError: The problem has no manifold (``state=None``).
        """
        if self.state is None:
            raise ValueError("this Problem has no state manifold (state=None: a vector space)")
        return self.state

    def tangent_dim(self, n: int) -> int:
        """The size of the state's tangent space.

        Args:
            n: The size of the stored states.

        Returns:
            `n` without a manifold, else ``state.tangent_dim``.
        """
        return n if self.state is None else self.state.tangent_dim

    def difference(self, x, y):
        """The tangent vector from x to y.

        Args:
            x: A stored state.
            y: A stored state.

        Returns:
            ``y - x`` in a vector space, else ``state.difference(x, y)``.
        """
        return y - x if self.state is None else self.state.difference(x, y)

    def retract(self, x, dx):
        """The state reached from x along the tangent vector dx.

        Args:
            x: A stored state.
            dx: A tangent vector at x.

        Returns:
            ``x + dx`` in a vector space, else ``state.retract(x, dx)``.
        """
        return x + dx if self.state is None else self.state.retract(x, dx)

    @property
    def constrained(self) -> bool:
        """Whether the problem has general (state / input) constraints."""
        return any(c is not None for c in (self.inequality, self.equality, self.final_inequality,
                                           self.final_equality))

    # The solver calls these: one signature, with t, for both kinds of problem.
    def f(self, x, u, t, params):
        """The dynamics at absolute stage t, in the solver's signature.

        Args:
            x: (n,) state.
            u: (m,) input.
            t: The absolute stage index (passed on only with ``time_varying=True``).
            params: The problem's parameters.

        Returns:
            The (n,) next state.
        """
        return self.dynamics(x, u, t, params) if self.time_varying else self.dynamics(x, u, params)

    def l(self, x, u, t, params):  # noqa: E743
        """The running cost at absolute stage t, in the solver's signature.

        Args:
            x: (n,) state.
            u: (m,) input.
            t: The absolute stage index (passed on only with ``time_varying=True``).
            params: The problem's parameters.

        Returns:
            The scalar stage cost.
        """
        return self.running_cost(x, u, t, params) if self.time_varying else self.running_cost(x, u, params)

    def lf(self, x, t, params):
        """The final cost at absolute stage t (= t0 + N), in the solver's signature.

        Args:
            x: (n,) final state.
            t: The absolute stage index (passed on only with ``time_varying=True``).
            params: The problem's parameters.

        Returns:
            The scalar final cost.
        """
        return self.final_cost(x, t, params) if self.time_varying else self.final_cost(x, params)


def stage_times(t0, N: int):
    """(N,) int32 absolute stage indices t0 .. t0 + N - 1."""
    return jnp.asarray(t0, jnp.int32) + jnp.arange(N, dtype=jnp.int32)


class _Spec(str):
    """A string that prints without quotes inside a container's repr."""

    __repr__ = str.__str__


def _describe(tree) -> str:
    """``float64[6]``-style description of the arrays of a pytree, for error messages."""

    def one(leaf):
        try:
            a = leaf if hasattr(leaf, "shape") and hasattr(leaf, "dtype") else jnp.asarray(leaf)
            return _Spec(f"{jnp.dtype(a.dtype).name}[{','.join(str(d) for d in a.shape)}]")
        except Exception:  # not an array: say what it is
            return _Spec(type(leaf).__name__)

    if tree is None:
        return "None"
    text = str(jax.tree.map(one, tree))
    return text if len(text) <= 300 else text[:297] + "..."


_PASSTHROUGH = (TypeError, ValueError, IndexError, KeyError, AttributeError, ArithmeticError)


def _eval_user(name: str, signature: str, fun, args: dict):
    """`jax.eval_shape(fun, *args)`, re-raising an error of the user's function with its
    name and the shapes and dtypes that jilqr passed, chained to the original."""
    try:
        return jax.eval_shape(fun, *args.values())
    except Exception as e:  # noqa: BLE001  (re-raised, chained)
        given = ", ".join(f"{k}: {_describe(v)}" for k, v in args.items())
        msg = f"jilqr: {name}({signature}) raised {type(e).__name__} with {given}: {e}"
        kind = next((t for t in _PASSTHROUGH if isinstance(e, t)), ValueError)
        raise kind(msg) from e


def validate(problem: Problem, x0, U0, params):
    """Check shapes at trace time; raise `ValueError` naming expected and given shapes.

    An exception raised by one of the problem's functions while it is traced with
    ``(n,)``, ``(m,)`` arguments is re-raised (as the builtin type it derives from, e.g.
    `ValueError` or `TypeError`) with the function's name and the shapes and dtypes that
    jilqr passed, chained to the original."""
    x0 = jnp.asarray(x0)
    U0 = jnp.asarray(U0)
    if x0.ndim != 1:
        raise ValueError(f"x0 must have shape (n,), got shape {x0.shape}")
    if U0.ndim != 2 or U0.shape[0] < 1:
        raise ValueError(f"U0 must have shape (N, m) with N >= 1, got shape {U0.shape}")
    n, m = x0.shape[0], U0.shape[1]
    if problem.state is not None and problem.state.dim != n:
        raise ValueError(f"x0 must have shape ({problem.state.dim},) for the state manifold "
                         f"{problem.state}, got shape {x0.shape}")
    dtype = jnp.result_type(x0.dtype, U0.dtype, jnp.float32)
    key = _check_key(problem, n, m, dtype, params)
    if key not in _CHECKED:  # None (no caching) is never in it
        _check_functions(problem, n, m, dtype, params)
        if key is not None:
            if len(_CHECKED) >= 1024:
                _CHECKED.clear()
            _CHECKED.add(key)
    return x0.astype(dtype), U0.astype(dtype)


# The problems, shapes, dtypes and params structures whose functions passed the checks. Each
# check is a `jax.eval_shape` of one of the problem's functions, cached by JAX but still a
# trip through its dispatch: the five of benchmarks/bench_constraints.py's point mass cost an
# eager solve 1.2 ms of its 4.3 (the interior point's compiled solve: 1.9 ms).
_CHECKED: set = set()


def _check_key(problem, n, m, dtype, params):
    """(problem, n, m, dtype, the treedef and each leaf's abstract value of `params`: what
    `jax.eval_shape` sees), or None where a leaf is not a JAX type or something cannot be
    hashed (then the checks run on every call)."""
    leaves, treedef = jax.tree.flatten(params)
    try:
        key = (problem, n, m, jnp.dtype(dtype), treedef, tuple(jax.typeof(a) for a in leaves))
        hash(key)
    except TypeError:
        return None
    return key


def _check_functions(problem: Problem, n: int, m: int, dtype, params):
    """The shapes that the problem's functions return for (n,) states and (m,) inputs."""
    x_s = jax.ShapeDtypeStruct((n,), dtype)
    u_s = jax.ShapeDtypeStruct((m,), dtype)
    if problem.time_varying:
        t_s = jax.ShapeDtypeStruct((), jnp.int32)
        f_args = {"x": x_s, "u": u_s, "t": t_s, "params": params}
        lf_args = {"x": x_s, "t": t_s, "params": params}
    else:
        f_args = {"x": x_s, "u": u_s, "params": params}
        lf_args = {"x": x_s, "params": params}
    sig, sig_f = ", ".join(f_args), ", ".join(lf_args)
    out = _eval_user("dynamics", sig, problem.dynamics, f_args)
    if getattr(out, "shape", None) != (n,):
        raise ValueError(
            f"dynamics({sig}) must return shape ({n},) for x of shape ({n},) "
            f"and u of shape ({m},), got {getattr(out, 'shape', type(out))}"
        )
    out = _eval_user("running_cost", sig, problem.running_cost, f_args)
    if getattr(out, "shape", None) != ():
        raise ValueError(
            f"running_cost({sig}) must return a scalar of shape (), got "
            f"{getattr(out, 'shape', type(out))}"
        )
    out = _eval_user("final_cost", sig_f, problem.final_cost, lf_args)
    if getattr(out, "shape", None) != ():
        raise ValueError(
            f"final_cost({sig_f}) must return a scalar of shape (), got "
            f"{getattr(out, 'shape', type(out))}"
        )
    for name, fun, args, sg in (("inequality", problem.inequality, f_args, sig),
                                ("equality", problem.equality, f_args, sig),
                                ("final_inequality", problem.final_inequality, lf_args, sig_f),
                                ("final_equality", problem.final_equality, lf_args, sig_f)):
        if fun is None:
            continue
        out = _eval_user(name, sg, fun, args)
        if getattr(out, "ndim", None) != 1:
            raise ValueError(f"{name}({sg}) must return a 1-D array of shape (p,), got "
                             f"{getattr(out, 'shape', type(out))}")


def rollout(problem: Problem, x0, U, params, t0=0):
    """Open-loop rollout of the inputs U from x0, starting at stage t0.

    Args:
        problem: A `jilqr.Problem`.
        x0: (n,) initial state.
        U: (N, m) inputs.
        params: The problem's parameters.
        t0: The absolute index of the first stage (time-varying problems).

    Returns:
        ``(X, cost)``: the (N+1, n) states and the scalar total cost.
    """
    T = stage_times(t0, U.shape[0])

    def step(x, ut):
        u, t = ut
        return problem.f(x, u, t, params), (x, problem.l(x, u, t, params))

    x_final, (X, running) = jax.lax.scan(step, x0, (U, T))
    X = jnp.concatenate([X, x_final[None]], axis=0)
    return X, jnp.sum(running) + problem.lf(x_final, T[-1] + 1, params)


def trajectory_cost(problem: Problem, X, U, params, t0=0):
    """Total cost of a given (X, U) from stage t0, without re-simulating.

    Args:
        problem: A `jilqr.Problem`.
        X: (N+1, n) states (they need not be a rollout of U).
        U: (N, m) inputs.
        params: The problem's parameters.
        t0: The absolute index of the first stage (time-varying problems).

    Returns:
        The scalar sum of the running costs and the final cost.
    """
    T = stage_times(t0, U.shape[0])
    running = jax.vmap(problem.l, in_axes=(0, 0, 0, None))(X[:-1], U, T, params)
    return jnp.sum(running) + problem.lf(X[-1], T[-1] + 1, params)


# Look-alike problems: Problems whose functions have the same code (e.g. a lambda re-created
# in a loop) but are distinct objects, so each one compiles anew. Keyed by the code objects
# and the shapes; holds hashes, not the problems.
_LOOKALIKES: dict = {}
LOOKALIKE_WARN_AT = 3


def _code_of(fun):
    fun = getattr(fun, "func", fun)  # functools.partial
    return getattr(fun, "__code__", None)


def note_problem(problem: Problem, *shapes) -> None:
    """Count distinct `Problem` objects with the same function code and argument shapes;
    warn once (`UserWarning`) when the count reaches `LOOKALIKE_WARN_AT`. Called by the
    public entry points outside `jit`; cheap (a dict look-up)."""
    codes = tuple(_code_of(f) for f in (problem.dynamics, problem.running_cost, problem.final_cost))
    if any(c is None for c in codes):
        return
    key = (codes, tuple(tuple(s) for s in shapes))
    seen, warned = _LOOKALIKES.get(key, (set(), False))
    if warned:
        return
    try:
        seen.add(hash(problem))
    except TypeError:
        return
    if len(seen) >= LOOKALIKE_WARN_AT and not warned:
        warnings.warn(
            f"jilqr: {len(seen)} different Problem objects with the same functions' code and the "
            f"same shapes were solved; each one compiles again, because a Problem is hashed by the "
            f"identity of its functions. Create the Problem once and reuse it, passing the numbers "
            f"that change through params.",
            UserWarning,
            stacklevel=3,
        )
        warned = True
    _LOOKALIKES[key] = (seen, warned)
