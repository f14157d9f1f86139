"""Errors and public API (docs/design.md, "Public API and errors"): user-function errors name shapes, bad input, throw=,
status messages, MPC keys, x64 left alone, benchmarks on the public API only, renamed names
with deprecated aliases, the progress bar in logs, look-alike Problem warning, floors."""

import ast
import io
import os
import re
import subprocess
import sys
import textwrap
import tomllib
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import PENDULUM, pendulum_params

import jilqr
from jilqr.systems import acrobot

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
N = 20
ONE = jilqr.Options(max_iterations=1)
CONVERGE = jilqr.Options(max_iterations=100)


def pendulum_error(x):
    return jnp.abs(jilqr.costs.wrap(x[0] - jnp.pi)) + 0.1 * jnp.abs(x[1])


def pendulum_goal(x, params):
    return pendulum_error(x)


MPC_OPTS = jilqr.mpc.MPCOptions(goal_error=pendulum_goal, goal_tol=0.05, max_steps=4)


def _unpacking_dynamics(x, u, p):
    theta, omega = x  # a 2-state system
    return jnp.stack([theta + 0.1 * omega, omega + 0.1 * u[0]])


UNPACKING = jilqr.Problem(_unpacking_dynamics, lambda x, u, p: x @ x + u @ u, lambda x, p: x @ x)


# ----------------------------------------------------------------------------- errors


def test_error_in_user_dynamics_names_function_shapes_and_dtypes():
    with pytest.raises(ValueError) as info:
        jilqr.solve(UNPACKING, jnp.zeros(6), jnp.zeros((N, 1)), {"k": jnp.ones(3)})
    msg = str(info.value)
    assert "jilqr: dynamics(x, u, params) raised ValueError" in msg
    assert "x: float64[6]" in msg and "u: float64[1]" in msg and "params: {'k': float64[3]}" in msg
    assert "too many values to unpack" in msg
    assert isinstance(info.value.__cause__, ValueError)  # chained to the original
    assert "jilqr" not in str(info.value.__cause__)


def test_error_in_user_costs_keeps_type_and_names_function():
    bad_running = jilqr.Problem(PENDULUM.dynamics, lambda x, u, p: x @ jnp.ones(3), PENDULUM.final_cost)
    with pytest.raises(TypeError, match=r"running_cost\(x, u, params\) raised TypeError with x: float64\[2\]"):
        jilqr.solve(bad_running, jnp.zeros(2), jnp.zeros((N, 1)), pendulum_params())
    bad_final = jilqr.Problem(PENDULUM.dynamics, PENDULUM.running_cost, lambda x, p: p["missing"] * x[0])
    with pytest.raises(KeyError, match=r"final_cost\(x, params\) raised KeyError with x: float64\[2\], params: "):
        jilqr.solve(bad_final, jnp.zeros(2), jnp.zeros((N, 1)), pendulum_params())
    # the acrobot (4 states) given a 6-state x0: the message says what jilqr passed
    with pytest.raises((ValueError, TypeError), match=r"x: float64\[6\], u: float64\[1\]"):
        jilqr.solve(acrobot.problem(), jnp.zeros(6), jnp.zeros((N, 1)), acrobot.default_params(jnp.float64))


def test_bad_shapes_raise_value_errors_that_name_the_shapes():
    p = pendulum_params()
    with pytest.raises(ValueError, match=r"must return shape \(3,\).*got \(2,\)"):  # x0 wrong for the system
        jilqr.solve(PENDULUM, jnp.zeros(3), jnp.zeros((N, 1)), p)
    with pytest.raises(ValueError, match=r"U0 must have shape \(N, m\).*got shape \(20,\)"):  # U0 of rank 1
        jilqr.solve(PENDULUM, jnp.zeros(2), jnp.zeros(N), p)
    with pytest.raises(ValueError, match=r"U0 must have shape \(N, m\).*got shape \(1, 20, 1\)"):  # rank 3
        jilqr.solve(PENDULUM, jnp.zeros(2), jnp.zeros((1, N, 1)), p)
    with pytest.raises(ValueError, match=r"x0 must have shape \(n,\), got shape \(1, 2\)"):
        jilqr.solve(PENDULUM, jnp.zeros((1, 2)), jnp.zeros((N, 1)), p)
    with pytest.raises(ValueError, match=r"U0 must have shape \(N, m\), got shape \(20,\)"):
        jilqr.mpc.run(PENDULUM, jnp.zeros(2), jnp.zeros(N), p, options=MPC_OPTS)
    with pytest.raises(ValueError, match=r"X must have shape"):
        jilqr.solve_from(PENDULUM, jnp.zeros(2), jnp.zeros((N, 1)), p)
    with pytest.raises(ValueError, match=r"X of shape \(20, 2\) and U of shape \(20, 1\)"):
        jilqr.solve_from(PENDULUM, jnp.zeros((N, 2)), jnp.zeros((N, 1)), p)


def test_the_shape_checks_run_once_per_shapes(monkeypatch):
    """The checks evaluate the problem's functions abstractly (`jax.eval_shape`, about 0.3 ms
    each through JAX's dispatch); a second solve with the same shapes, dtypes and params
    structure skips them, and a call with other shapes is checked (and still raises)."""
    import jilqr._problem as problem_module

    calls = []
    real = jax.eval_shape

    def counting(fun, *args, **kwargs):
        calls.append(getattr(fun, "__name__", "?"))
        return real(fun, *args, **kwargs)

    monkeypatch.setattr(problem_module.jax, "eval_shape", counting)
    problem = jilqr.Problem(PENDULUM.dynamics, lambda x, u, p: PENDULUM.running_cost(x, u, p), PENDULUM.final_cost)
    p = pendulum_params()
    jilqr.solve(problem, jnp.zeros(2), jnp.zeros((N, 1)), p, ONE)
    first = len(calls)
    assert first >= 3  # dynamics, running and final cost
    jilqr.solve(problem, jnp.ones(2), jnp.zeros((N, 1)), p, ONE)
    assert len(calls) == first, calls[first:]
    with pytest.raises(ValueError, match=r"must return shape \(3,\).*got \(2,\)"):
        jilqr.solve(problem, jnp.zeros(3), jnp.zeros((N, 1)), p, ONE)
    with pytest.raises(ValueError, match=r"must return shape \(3,\).*got \(2,\)"):  # not cached as passed
        jilqr.solve(problem, jnp.zeros(3), jnp.zeros((N, 1)), p, ONE)
    before = len(calls)
    jilqr.solve(problem, jnp.zeros(2), jnp.zeros((N, 1)), {**p, "extra": jnp.zeros(3)}, ONE)  # other params
    assert len(calls) > before


def _assert_finite(sol):
    for name in ("X", "U", "K", "k", "mu"):
        assert np.all(np.isfinite(np.asarray(getattr(sol, name)))), name


def test_nan_in_x0_gives_nonfinite_status_and_finite_outputs():
    p = pendulum_params()
    sol = jilqr.solve(PENDULUM, jnp.array([jnp.nan, 0.0]), jnp.zeros((N, 1)), p, CONVERGE)
    assert int(sol.status) == jilqr.Status.NONFINITE and sol.status_name == "nonfinite"
    _assert_finite(sol)
    assert float(sol.cost) == np.inf
    assert sol.message.startswith("nonfinite")


@pytest.mark.slow  # compile-bound (> 100 s on a loaded 2-core machine); make test-all runs it
def test_nan_in_a_vmapped_batch_spoils_only_its_member():
    p = pendulum_params()
    x0s = jnp.array([[0.0, 0.0], [jnp.nan, 0.0], [0.2, 0.0]])
    U0 = jnp.zeros((N, 1))
    batch = jax.vmap(lambda x0: jilqr.solve(PENDULUM, x0, U0, p, CONVERGE))(x0s)
    np.testing.assert_array_equal(np.asarray(batch.status), [0, jilqr.Status.NONFINITE, 0])
    _assert_finite(batch)
    for i in (0, 2):
        one = jilqr.solve(PENDULUM, x0s[i], U0, p, CONVERGE)
        np.testing.assert_allclose(np.asarray(batch.X[i]), np.asarray(one.X), rtol=1e-9, atol=1e-12)
    messages = batch.message  # readable for a batch too
    assert isinstance(messages, np.ndarray) and messages.shape == (3,)
    assert messages[0].startswith("converged") and messages[1].startswith("nonfinite")


def test_status_messages():
    for s in jilqr.Status:
        msg = jilqr.Status.message(s)
        assert isinstance(msg, str) and msg.startswith(s.name.lower())
    grid = jilqr.Status.message(np.array([[0, 1], [2, 3]]))
    assert grid.shape == (2, 2) and grid[1, 0].startswith("regularization_limit")
    assert jilqr.Status.message(-1) == "unknown status -1"  # MPC log padding
    assert list(jilqr.Status.message([3, -1])) == [jilqr.Status.message(3), "unknown status -1"]


def test_throw_raises_on_failure_eagerly_and_refuses_tracing():
    p = pendulum_params()
    U0 = jnp.zeros((N, 1))
    ok = jilqr.solve(PENDULUM, jnp.zeros(2), U0, p, CONVERGE, throw=True)
    assert bool(ok.converged)
    quiet = jilqr.solve(PENDULUM, jnp.zeros(2), U0, p, ONE)  # default: no exception
    assert quiet.status_name == "max_iterations"
    with pytest.raises(jilqr.SolveError, match=r"jilqr.solve: max_iterations: stopped after") as info:
        jilqr.solve(PENDULUM, jnp.zeros(2), U0, p, ONE, throw=True)
    assert info.value.status == jilqr.Status.MAX_ITERATIONS
    np.testing.assert_array_equal(np.asarray(info.value.result.X), np.asarray(quiet.X))
    with pytest.raises(jilqr.SolveError, match="nonfinite"):
        jilqr.solve(PENDULUM, jnp.array([0.0, jnp.inf]), U0, p, ONE, throw=True)
    with pytest.raises(ValueError, match="(?i)use throw=False"):
        jax.jit(lambda x0: jilqr.solve(PENDULUM, x0, U0, p, ONE, throw=True))(jnp.zeros(2))
    with pytest.raises(ValueError, match="(?i)use throw=False"):
        jax.vmap(lambda x0: jilqr.solve(PENDULUM, x0, U0, p, ONE, throw=True))(jnp.zeros((2, 2)))


@pytest.mark.slow  # long (compile-bound); run by make test-all
def test_mpc_throw():
    p = pendulum_params()
    U0 = jnp.zeros((N, 1))
    quiet = jilqr.mpc.run(PENDULUM, jnp.zeros(2), U0, p, options=MPC_OPTS)
    assert not bool(quiet.reached) and int(quiet.steps) == 4
    with pytest.raises(jilqr.SolveError, match=r"jilqr.mpc.run: the closed loop did not reach the goal in 4 MPC"):
        jilqr.mpc.run(PENDULUM, jnp.zeros(2), U0, p, options=MPC_OPTS, throw=True)
    with pytest.raises(jilqr.SolveError, match="run_chunked"):
        jilqr.mpc.run_chunked(PENDULUM, jnp.zeros(2), U0, p, options=MPC_OPTS, chunk=2, throw=True)
    with pytest.raises(ValueError, match="(?i)use throw=False"):
        jax.jit(lambda x0: jilqr.mpc.run(PENDULUM, x0, U0, p, options=MPC_OPTS, throw=True))(jnp.zeros(2))


def test_noise_needs_a_key():
    p = pendulum_params()
    U0 = jnp.zeros((N, 1))
    for fn, kw in ((jilqr.mpc.run, {}), (jilqr.mpc.run_chunked, {}), (jilqr.mpc.run_fixed, {"steps": 2})):
        with pytest.raises(ValueError, match="needs an explicit key"):
            fn(PENDULUM, jnp.zeros(2), U0, p, noise_std=0.1, options=MPC_OPTS, **kw)
    with pytest.raises(ValueError, match="needs an explicit key"):  # a traced noise std may be nonzero
        jax.vmap(lambda s: jilqr.mpc.run(PENDULUM, jnp.zeros(2), U0, p, noise_std=s, options=MPC_OPTS))(
            jnp.array([0.0, 0.1]))
    r = jilqr.mpc.run_fixed(PENDULUM, jnp.zeros(2), U0, p, steps=2, options=MPC_OPTS)  # no noise: no key
    assert r.log.u.shape == (2, 1)


X64_SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp
    assert not jax.config.jax_enable_x64
    import jilqr, jilqr.mpc, jilqr.cli, jilqr.parts, jilqr.plot
    from jilqr.systems import acrobot
    assert not jax.config.jax_enable_x64, "import"
    P = jilqr.Problem(lambda x, u, p: x + 0.1 * u, lambda x, u, p: x @ x + u @ u, lambda x, p: 10 * x @ x)
    sol = jilqr.solve(P, jnp.ones(2), jnp.zeros((5, 2)))
    acrobot.default_params()
    assert not jax.config.jax_enable_x64, "solve"
    print("dtype", sol.X.dtype)
""")


def test_library_leaves_x64_alone():
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", X64_SCRIPT], env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "dtype float32" in out.stdout
    # only the command line may switch it, in one place (jilqr/cli/_common.py, setup_jax)
    setup = os.path.join(ROOT, "jilqr", "cli", "_common.py")
    for dirpath, _, files in os.walk(os.path.join(ROOT, "jilqr")):
        for f in files:
            path = os.path.join(dirpath, f)
            if f.endswith(".py") and path != setup:
                with open(path) as fh:
                    assert "jax_enable_x64" not in fh.read(), path


# ----------------------------------------------------------------------------- public API


def private_jilqr_names(source: str) -> list[str]:
    """Private jilqr names a module's source uses: imports of ``jilqr._x`` / ``from jilqr
    import _x`` / ``from jilqr.x import _y``, and attributes ``jilqr._x``, ``jilqr.x._y`` or
    ``m._y`` for a module ``m`` imported from jilqr. Dunders (``__version__``) are public."""

    def private(part):
        return part.startswith("_") and not (part.startswith("__") and part.endswith("__"))

    found, aliases = [], {}
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "jilqr":
                    if any(private(p) for p in parts):
                        found.append(a.name)
                    aliases[a.asname or parts[0]] = a.asname and a.name or "jilqr"
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "jilqr":
            parts = node.module.split(".")
            if any(private(p) for p in parts):
                found.append(node.module)
            for a in node.names:
                if private(a.name):
                    found.append(f"{node.module}.{a.name}")
                aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            chain, n = [], node
            while isinstance(n, ast.Attribute):
                chain.append(n.attr)
                n = n.value
            if isinstance(n, ast.Name) and n.id in aliases and any(private(p) for p in chain):
                found.append(".".join([aliases[n.id], *reversed(chain)]))
    return found


def test_private_name_checker_can_fail():
    assert private_jilqr_names("from jilqr.mpc._loop import _run")
    assert private_jilqr_names("from jilqr.sweep import _run")
    assert private_jilqr_names("import jilqr\njilqr.sweep._run._mesh(None)")
    assert private_jilqr_names("import jilqr\njilqr.mpc._run")
    assert private_jilqr_names("import jilqr._solve as i")
    assert private_jilqr_names("from jilqr import mpc as m\nm._loop_init")
    assert not private_jilqr_names("import jilqr\njilqr.__version__; jilqr.mpc.run; x._private")
    assert not private_jilqr_names("from jilqr.parts import backward_pass\nimport jilqr.mpc")


def test_benchmarks_use_the_public_api_only():
    bench = os.path.join(ROOT, "benchmarks")
    files = sorted(os.path.relpath(os.path.join(d, f), bench) for d, _, names in os.walk(bench)
                   for f in names if f.endswith(".py"))
    assert "bench_sweep.py" in files and "run_all.py" in files and "studies/limits_study.py" in files
    bad = {}
    for f in files:
        with open(os.path.join(bench, f)) as fh:
            source = fh.read()
        names = private_jilqr_names(source) + re.findall(r"jilqr\._\w*", source)
        names += [f".{n}" for n in sorted(set(re.findall(r"\.(_[a-z]\w*)\b", source)) & PRIVATE_MEMBERS)]
        if names:
            bad[f] = names
    assert not bad, f"benchmarks use private jilqr names: {bad}"


def _private_members():
    """The private attributes of the classes the package exports (a `RigidBackend`'s
    ``_frames``, a `Problem`'s ``_check``...), which a benchmark could reach through an
    instance; NamedTuple's own ``_replace`` and kin are public."""
    import jilqr.mujoco

    public_tuple = {"_replace", "_fields", "_asdict", "_make", "_field_defaults"}
    members = set()
    for module in (jilqr, jilqr.mpc, jilqr.sweep, jilqr.parts, jilqr.mujoco, jilqr.manifolds, jilqr.systems):
        for name in dir(module):
            obj = getattr(module, name)
            if isinstance(obj, type) and obj.__module__.startswith("jilqr"):
                members |= {a for a in dir(obj) if a.startswith("_") and not a.startswith("__")}
    return members - public_tuple


PRIVATE_MEMBERS = _private_members()


def test_private_member_check_can_fail():
    assert {"_frames", "_solve_parts", "_passive"} <= PRIVATE_MEMBERS
    assert "_replace" not in PRIVATE_MEMBERS


def test_public_exports_and_mpc_internals_are_private():
    for name in ("solve_from", "SolveError", "sweep", "parts", "Status"):
        assert hasattr(jilqr, name), name
    for name in ("run", "SweepResult", "SeedStats", "SweepPlan", "run_batch", "compile_batch", "seed_stats",
                 "summarize", "wilson_interval", "sweep_to_dir"):
        assert hasattr(jilqr.sweep, name), name
    for name in ("MPCState", "StepInfo", "MPCResult", "MPCLog", "run", "run_chunked", "run_fixed", "step"):
        assert hasattr(jilqr.mpc, name), name
    public = [n for n in dir(jilqr.mpc) if not n.startswith("_")]
    for name in ("LoopCarry", "loop_init", "loop_advance", "loop_result"):
        assert name not in public and not hasattr(jilqr.mpc, name)
    with pytest.raises(AttributeError):
        jilqr.mpc.no_such_name  # noqa: B018
    with open(os.path.join(ROOT, "jilqr", "cli", "swingup.py")) as fh:
        cli = fh.read()
    assert not re.search(r"loop_init|loop_advance|loop_result|LoopCarry", cli)
    assert "run_chunked" in cli and "callback=" in cli


def test_parts_are_the_solver_pieces():
    @jax.jit
    def one_iteration(p, U0):
        X, cost = jilqr.rollout(PENDULUM, jnp.zeros(2), U0, p)
        bp = jilqr.parts.backward_pass(jilqr.parts.derivatives(PENDULUM, X, U0, p), 0.0)
        _, _, c1 = jilqr.parts.forward_pass(PENDULUM, X, U0, bp.K, bp.k, 1.0, p)
        ls = jilqr.parts.line_search(PENDULUM, X, U0, bp.K, bp.k, cost, bp.dV1, bp.dV2, p, jilqr.Options())
        return bp, cost, c1, ls

    bp, cost, c1, ls = one_iteration(pendulum_params(), 0.1 * jnp.ones((N, 1)))
    assert bool(bp.ok) and bp.K.shape == (N, 1, 2)
    assert bool(ls.found) and float(ls.cost) < float(cost) and float(c1) < float(cost)


def test_solve_from_equals_solve_and_the_mpc_step():
    p = pendulum_params()
    U0 = jnp.zeros((N, 1))
    x0 = jnp.array([0.1, 0.0])
    X0, _ = jilqr.rollout(PENDULUM, x0, U0, p)
    a = jilqr.solve(PENDULUM, x0, U0, p, CONVERGE)
    b = jilqr.solve_from(PENDULUM, X0, U0, p, CONVERGE)
    for f in ("X", "U", "K", "cost", "iterations", "status"):
        np.testing.assert_allclose(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), rtol=1e-12, atol=1e-14)
    # derivatives as solve's (implicit, in X[0] and params)
    ga = jax.grad(lambda x: jilqr.solve(PENDULUM, x, U0, p, CONVERGE).cost)(x0)
    gb = jax.grad(lambda x: jilqr.solve_from(PENDULUM, X0.at[0].set(x), U0, p, CONVERGE).cost)(x0)
    np.testing.assert_allclose(np.asarray(ga), np.asarray(gb), rtol=1e-8)
    # one MPC step's solve, from its warm start and mu
    step = jax.jit(jilqr.mpc.step, static_argnames=("problem", "options"))
    state = jilqr.mpc.init_state(PENDULUM, x0, U0, p)
    state, info, _ = step(PENDULUM, state, p, jax.random.PRNGKey(0), 0.0, MPC_OPTS)
    solver = MPC_OPTS.solver
    _, info2, sol2 = step(PENDULUM, state, p, jax.random.PRNGKey(1), 0.0, MPC_OPTS)
    c = jilqr.solve_from(PENDULUM, state.X, state.U, p, solver, mu=solver.mu_init)
    np.testing.assert_allclose(np.asarray(c.U), np.asarray(sol2.U), rtol=1e-12, atol=1e-14)
    assert int(c.iterations) == int(info2.iterations)
    # a NaN warm start: NONFINITE, finite outputs; throw=True says so
    d = jilqr.solve_from(PENDULUM, state.X.at[3, 0].set(jnp.nan), state.U, p, solver)
    assert int(d.status) == jilqr.Status.NONFINITE
    _assert_finite(d)
    with pytest.raises(jilqr.SolveError, match="jilqr.solve_from: nonfinite"):
        jilqr.solve_from(PENDULUM, state.X.at[3, 0].set(jnp.nan), state.U, p, solver, throw=True)


def test_one_export_per_name_and_no_aliases():
    """Each public object has one public home (the top level, `jilqr.mpc`, `jilqr.sweep` or
    `jilqr.parts`), and the names of the unreleased 0.1 are gone, not aliased."""
    homes = {}
    for mod in (jilqr, jilqr.mpc, jilqr.sweep, jilqr.parts):
        for name in dir(mod):
            obj = getattr(mod, name)
            if name.startswith("_") or isinstance(obj, type(jilqr)) or not callable(obj):
                continue
            homes.setdefault(id(obj), []).append(f"{mod.__name__}.{name}")
    twice = [h for h in homes.values() if len(h) > 1]
    assert not twice, twice
    p = pendulum_params()
    U0 = jnp.zeros((N, 1))
    with pytest.raises(TypeError, match="U_init"):
        jilqr.mpc.run(PENDULUM, jnp.zeros(2), U_init=U0, params=p, options=MPC_OPTS)
    with pytest.raises(TypeError, match="plant_params"):
        jilqr.mpc.run(PENDULUM, jnp.zeros(2), U0, p, options=MPC_OPTS, plant_params=p)
    with pytest.raises(TypeError, match="error_fn"):
        jilqr.mpc.MPCOptions(error_fn=lambda x: x[0])
    for gone in ("rollout_fixed",):
        assert not hasattr(jilqr.mpc, gone)
    for gone in ("MPCOptions", "DisturbanceEstimator", "ParameterEstimator", "backward_pass", "derivatives",
                 "run_batch", "SeedStats"):
        assert not hasattr(jilqr, gone), gone
    assert not hasattr(jilqr.systems.get("pendulum"), "error_fn")
    assert jilqr.__version__ == "0.2.0"


def test_run_chunked_reports_compilation_then_chunks():
    p = pendulum_params()
    calls = []
    r = jilqr.mpc.run_chunked(PENDULUM, jnp.zeros(2), jnp.zeros((N, 1)), p, options=MPC_OPTS, chunk=3,
                              callback=lambda d, t: calls.append((d, t)))
    assert calls == [(0, 4), (3, 4), (4, 4)]
    assert int(r.steps) == 4


def test_compile_batch_equals_run_batch():
    p = pendulum_params()
    opts = MPC_OPTS.replace(max_steps=3)
    U_table = jnp.stack([jnp.zeros((10, 1)), 0.1 * jnp.ones((10, 1))])
    args = (PENDULUM, jnp.zeros(2), U_table, p, np.array([0, 1]), np.array([0.0, 0.2]), np.array([0, 1]))
    a = jilqr.sweep.run_batch(*args, options=opts)
    b = jilqr.sweep.compile_batch(*args, options=opts)()
    assert isinstance(b, jilqr.sweep.SeedStats) and b.steps.shape == (2,)
    for f in jilqr.sweep.SeedStats._fields:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    # both against each task's own unbatched closed loop, reduced by seed_stats
    for t in range(2):
        one = jilqr.mpc.run(PENDULUM, jnp.zeros(2), U_table[t], p, key=jax.random.PRNGKey(t),
                            noise_std=[0.0, 0.2][t], options=opts)
        single = jilqr.sweep.seed_stats(one)
        for f in jilqr.sweep.SeedStats._fields:
            np.testing.assert_allclose(np.asarray(getattr(b, f))[t], np.asarray(getattr(single, f)), rtol=1e-12,
                                       err_msg=f)


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_writes_no_carriage_returns_into_logs():
    from jilqr._progress import ProgressBar

    log = io.StringIO()
    bar = ProgressBar("sweep", stream=log)
    for done in range(101):
        bar.update(done, 100)
    bar.close("done")
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 12, lines  # 0 %, 10 %, ..., 100 %, and the closing line
    assert "100/100" in lines[-2] and lines[-1].startswith("sweep: done")
    tty = _Terminal()
    bar = ProgressBar("sweep", stream=tty)
    bar.update(1, 2)
    bar.update(2, 2)
    bar.close("done")
    assert tty.getvalue().count("\r") == 2 and tty.getvalue().endswith(" done\n")


def _fresh_problem(scale):
    # a new Problem of new lambdas, as a loop that re-creates its problem makes
    return jilqr.Problem(lambda x, u, p: x + 0.1 * u, lambda x, u, p: scale * (x @ x + u @ u),
                         lambda x, p: x @ x)


def test_lookalike_problems_warn_once():
    x0, U0 = jnp.ones(1), jnp.zeros((3, 1))

    def solve(problem):  # traced, not compiled: the count is taken at trace time
        return jax.eval_shape(lambda: jilqr.solve(problem, x0, U0, options=ONE))

    same = _fresh_problem(1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(4):  # one Problem reused: no warning
            solve(same)
        solve(_fresh_problem(1.0))  # 2 look-alikes: no warning yet
    with pytest.warns(UserWarning, match="3 different Problem objects .* compiles again"):
        solve(_fresh_problem(1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once only
        solve(_fresh_problem(1.0))
    # other shapes are counted apart
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jax.eval_shape(lambda: jilqr.solve(_fresh_problem(1.0), x0, jnp.zeros((4, 1)), options=ONE))
    assert "identity of its functions" in jilqr.Problem.__doc__


def test_declared_floors_and_cuda_extra():
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        project = tomllib.load(f)["project"]
    deps = {re.split(r"[<>=\[ ]", d)[0]: d for d in project["dependencies"]}

    def floor(spec):
        return tuple(int(v) for v in re.search(r">=\s*([\d.]+)", spec).group(1).split("."))

    assert floor(deps["jax"]) >= (0, 6, 1)  # jax.shard_map(..., check_vma=...) appeared in 0.6.1
    assert floor(deps["jax"]) <= tuple(int(v) for v in jax.__version__.split(".")[:3])
    cuda = project["optional-dependencies"]["cuda"]
    assert any(d.startswith("jax[cuda12]") and floor(d) == floor(deps["jax"]) for d in cuda)


def test_python_m_jilqr():
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-m", "jilqr", "solve", "--help"], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "--horizon" in out.stdout
