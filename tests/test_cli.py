"""The command line for every system (docs/design.md, "Command line for every system"), run in-process through
`jilqr.cli.main`: `jilqr systems`, `jilqr swingup --system NAME` end to end for every
system with a closed-loop task (short horizon, 5 MPC steps: the JSON keys and the figure
files), `jilqr solve --system NAME` for the others, a short `jilqr sweep --system`, flags
that do not apply, and the plots for every system."""

import json
import os
import re

import jax.numpy as jnp
import numpy as np
import pytest

import jilqr.systems
from jilqr import cli
from jilqr.cli import _common

CLOSED_LOOP = [n for n in jilqr.systems.names() if jilqr.systems.get(n).mpc is not None]
OPEN_LOOP = [n for n in jilqr.systems.names() if jilqr.systems.get(n).mpc is None]
# Each end-to-end run compiles its own loop (about 10 s of CPU each): the default run keeps
# the file under a minute on two cores, `-m slow` adds the rest.
FAST = ("acrobot", "cartpole", "pendulum", "double_integrator")


def _marked(names):
    return [n if n in FAST else pytest.param(n, marks=pytest.mark.slow) for n in names]
# The keys of `jilqr swingup --json` (the acrobot's original keys, plus "system").
KEYS = {"system", "scenario", "u_max", "first_iterations", "mpc_steps", "reached", "iterations_per_step",
        "mean_warm_iterations", "max_mu", "max_abs_u", "final_error", "compile_s", "wall_s", "sim_time_s",
        "realtime_factor", "ms_per_mpc_step", "solve_status"}
SCENARIO = {"init", "cost", "noise_std", "seed", "warm_start", "horizon", "dtype", "max_steps"}
FIGURES = ("fig1_snapshots.png", "fig2_states.png", "fig3_input.png", "iterations.png")


def test_the_lists_are_not_empty():
    assert "acrobot" in CLOSED_LOOP and {"pendulum", "cartpole"} <= set(CLOSED_LOOP)
    assert OPEN_LOOP, "some system has no MPC task (unicycle, double_integrator)"


def test_systems_lists_every_system(capsys):
    assert cli.main(["systems"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["name", "n", "m"]
    for name, n, m, description in jilqr.systems.describe():
        row = next(line for line in lines if line.startswith(name + " "))
        assert row.split()[1:3] == [str(n), str(m)], row
        assert description in row
        s = jilqr.systems.get(name)
        assert ", ".join(s.problem_names) in row
        loop = f"{s.mpc.horizon}, {s.mpc.max_steps}" if s.mpc is not None else " - "
        assert loop in row, row


@pytest.mark.parametrize("name", _marked(CLOSED_LOOP))
def test_swingup_every_system_end_to_end(name, tmp_path, capsys):
    js, out = tmp_path / "run.json", tmp_path / "figs"
    rc = cli.main(["swingup", "--system", name, "--horizon", "20", "--max-steps", "5", "--json", str(js),
                   "--out", str(out), "--quiet"])
    summary = json.loads(js.read_text())
    assert rc == (0 if summary["reached"] else 1)
    assert set(summary) == KEYS
    assert set(summary["scenario"]) == SCENARIO
    s = jilqr.systems.get(name)
    assert summary["system"] == s.name
    assert summary["scenario"]["horizon"] == 20 and summary["scenario"]["max_steps"] == 5
    assert summary["scenario"]["cost"] == s.problem_names[0]
    assert 1 <= summary["mpc_steps"] <= 5 and len(summary["iterations_per_step"]) == summary["mpc_steps"]
    assert summary["first_iterations"] >= 1 and np.isfinite(summary["final_error"])
    for f in FIGURES:
        assert (out / f).stat().st_size > 1000, f
    text = capsys.readouterr().out
    assert f"{s.name} closed loop:" in text
    assert ("paper:" in text) == (name == _common.DEFAULT_SYSTEM)


@pytest.mark.parametrize("name", OPEN_LOOP)
def test_systems_without_a_closed_loop(name, capsys):
    assert cli.main(["swingup", "--system", name]) == 2
    err = capsys.readouterr().err
    assert f"jilqr swingup: error: --system {name}: this system has no closed-loop task" in err
    assert f"jilqr solve --system {name}" in err
    assert cli.main(["sweep", "--system", name, "--out", "unused"]) == 2
    assert "no closed-loop task" in capsys.readouterr().err


@pytest.mark.parametrize("name", _marked(OPEN_LOOP))
def test_solve_systems_without_a_closed_loop(name, capsys):
    assert cli.main(["solve", "--system", name, "--horizon", "20"]) == 0
    out = capsys.readouterr().out
    assert f"cold {name} solve (quadratic, init zero, N=20, single shooting, float64)" in out
    assert "status       converged" in out


def test_solve_multiple_shooting_from_the_line(capsys):
    """`--shooting multiple --start line`: the run the library gives for the same start."""
    assert cli.main(["solve", "--system", "pendulum", "--horizon", "20", "--shooting", "multiple",
                     "--start", "line"]) == 0
    out = capsys.readouterr().out
    assert "from the line to the goal, pendulum solve (quadratic, init zero, N=20, multiple shooting" in out
    s = jilqr.systems.get("pendulum")
    p = s.default_params()
    x0, goal = s.initial_state(), jnp.asarray(s.x_goal)
    X = x0 + jnp.linspace(0.0, 1.0, 21)[:, None] * (goal - x0)[None, :]
    sol = jilqr.solve_from(s.problem(), X, jnp.zeros((20, 1)), p, jilqr.Options.paper(shooting="multiple"))
    assert f"status       {sol.status_name}" in out
    assert f"iterations   {int(sol.iterations)}" in out
    assert "largest gap  0\n" in out


def test_solve_with_finite_difference_derivatives(capsys):
    """`--derivatives fd`: the same optimum as the library's autodiff solve."""
    assert cli.main(["solve", "--system", "pendulum", "--horizon", "20", "--derivatives", "fd"]) == 0
    out = capsys.readouterr().out
    assert "pendulum solve (quadratic, init zero, N=20, single shooting, fd derivatives, float64)" in out
    s = jilqr.systems.get("pendulum")
    p = s.default_params()
    sol = jilqr.solve(s.problem(), s.initial_state(), jnp.zeros((20, 1)), p, jilqr.Options.paper())
    assert f"status       {sol.status_name}" in out
    printed = float(out.split("final cost")[1].split()[0])
    assert abs(printed - float(sol.cost)) < 2e-6 * max(1.0, abs(float(sol.cost)))


@pytest.mark.parametrize("argv, message", [
    (["swingup", "--system", "pendulum", "--cost", "smooth-abs"],
     "--cost smooth-abs: system 'pendulum' has no such problem; it has: quadratic"),
    (["solve", "--system", "cartpole", "--cost", "smooth-abs"], "system 'cartpole' has no such problem"),
    (["swingup", "--system", "planar_quadrotor", "--init", "sine"],
     "--init sine: the paper's sine guess is a unit-amplitude wave on one input; system 'planar_quadrotor' "
     "has 2 inputs (u1, u2)"),
    (["solve", "--system", "unicycle", "--init", "square"], "system 'unicycle' has 2 inputs (v, omega)"),
    (["sweep", "--system", "planar_quadrotor", "--init", "zero,sine", "--out", "unused"],
     "--init sine: the paper's sine guess"),
    (["swingup", "--system", "segway"], "--system segway: no system named 'segway'; known systems: acrobot"),
    (["swingup", "--horizon", "0"], "--horizon must be >= 1"),
    (["swingup", "--system", "pendulum", "--u-max", "-1"], "--u-max must be > 0"),
])
def test_flags_that_do_not_apply_are_clear_errors(argv, message, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert err.startswith(f"jilqr {argv[0]}: error: ")


def test_defaults_keep_the_paper_scenario():
    a = jilqr.systems.get(_common.DEFAULT_SYSTEM)
    assert _common.get_horizon(None, a.mpc.horizon) == 1000
    assert _common.get_max_steps(a, None, 1000) == 1500  # horizon + 500
    assert _common.get_max_steps(a, None, 200) == 700
    assert _common.get_max_steps(a, 33, 200) == 33
    assert _common.get_problem(a, None)[0] == "smooth-abs"
    assert _common.get_problem(a, "quadratic")[0] == "quadratic"
    p = a.default_params(jnp.float64)
    label, U = _common.initial_inputs(a, None, 10, p, jnp.float64)
    assert label == "zero" and U.shape == (10, 1) and not np.any(np.asarray(U))
    c = jilqr.systems.get("cartpole")
    label, U = _common.initial_inputs(c, None, 10, c.default_params(jnp.float64), jnp.float64)
    assert label == "system" and np.any(np.asarray(U))  # its own 1 N sine
    q = jilqr.systems.get("planar_quadrotor")
    label, U = _common.initial_inputs(q, "zero", 10, q.default_params(jnp.float64), jnp.float64)
    assert label == "zero" and U.shape == (10, 2)
    options = _common.mpc_options(q, warm_start="feedback", max_steps=7)
    assert options.goal_error is q.goal_error and options.goal_tol == q.goal_tol and options.max_steps == 7


def test_no_acrobot_names_in_the_command_line_code():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cli_dir = os.path.join(root, "jilqr", "cli")
    files = sorted(f for f in os.listdir(cli_dir) if f.endswith(".py"))
    assert {"__init__.py", "_common.py", "swingup.py", "solve.py", "sweep.py", "systems.py"} <= set(files)
    for f in files:
        with open(os.path.join(cli_dir, f)) as fh:
            lines = [line for line in fh if "acrobot" in line.lower()]
        assert lines == (['DEFAULT_SYSTEM = "acrobot"\n'] if f == "_common.py" else []), (f, lines)


@pytest.mark.slow
def test_sweep_any_system(tmp_path, capsys):
    out = tmp_path / "sweep"
    common = ["sweep", "--system", "cartpole", "--seeds", "2", "--batch", "2", "--horizon", "20", "--max-steps",
              "4", "--noise-std", "0.1", "--out", str(out), "--quiet"]
    argv = [*common, "--init", "system,zero"]
    assert cli.main(argv) == 0
    for f in ("fig5_noisy_run.png", "fig6_difference.png"):  # Figures 5 and 6, the system's own guess
        assert (out / f).stat().st_size > 1000, f
    argv.append("--no-figures")
    common.append("--no-figures")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["args"]["system"] == "cartpole" and summary["args"]["init"] == ["system", "zero"]
    assert summary["args"]["cost"] == "quadratic" and summary["args"]["horizon"] == 20
    assert summary["figure_run"]["init"] == "system"
    assert [r["init"] for r in summary["rows"]] == ["system", "zero"]
    assert all(r["seeds"] == 2 for r in summary["rows"])
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["args"]["options"]["goal_error"] == "jilqr.systems.cartpole.goal_error"
    assert manifest["args"]["options"]["max_steps"] == 4
    for f in ("summary.md", "success_rate.png", "steps_histogram.png"):
        assert (out / f).exists(), f
    # rerunning resumes (nothing left to compute); other arguments are refused
    assert cli.main(argv) == 0
    assert "computed 0 of 2 batches" in capsys.readouterr().out
    assert cli.main([*common, "--init", "zero"]) == 2
    assert "holds a sweep with different arguments" in capsys.readouterr().err


@pytest.mark.parametrize("name", jilqr.systems.names())
def test_plots_for_every_system(name, tmp_path):
    import matplotlib.pyplot as plt

    from jilqr import plot

    s = jilqr.systems.get(name)
    p = s.default_params(jnp.float64)
    rng = np.random.default_rng(0)
    X = np.asarray(s.x0) + 0.3 * rng.standard_normal((12, s.n)).cumsum(0)
    U = rng.standard_normal((11, s.m))
    figs = [plot.snapshots(s, X, p, every=3), plot.states(X, s.dt, system=s), plot.inputs(U, s.dt, system=s),
            plot.noisy_run(X, U, s.dt, X[::-1], U[::-1], system=s), plot.state_difference(X, X[::-1], s.dt, system=s)]
    states_axes = figs[1].axes
    assert len(states_axes) == (2 if s.n % 2 == 0 else 1)
    legend = [t.get_text() for ax in states_axes for t in ax.get_legend().get_texts()]
    assert legend == list(s.state_labels)
    assert [t.get_text() for t in figs[2].axes[0].get_legend().get_texts()] == list(s.input_labels)
    assert len(figs[0].axes[0].lines) + len(figs[0].axes[0].patches) >= 5  # System.draw per snapshot
    for fig in figs:
        plt.close(fig)
    if name == "cartpole":
        path = plot.animate(X, str(tmp_path / "a.gif"), s.dt, every=4, system=s, params=p)
        assert os.path.getsize(path) > 1000


def test_acrobot_snapshots_figure_takes_the_link_lengths():
    import matplotlib.pyplot as plt

    from jilqr.systems import acrobot

    fig = acrobot.snapshots_figure(np.zeros((5, 4)), every=2, l1=2.0)
    ax = fig.axes[0]
    assert ax.get_ylim()[0] < -2.4  # hanging links of 2 + 0.5 m
    plt.close(fig)


def test_swingup_flags_u_max_animate_chunk_as_a_run(tmp_path, capsys):
    """--u-max limits the applied inputs (recomputed from the saved run: the JSON's peak |u|),
    --animate writes a GIF, --chunk sets the progress updates (one after every 2 steps here;
    the progress bar logs a plain line per update into a non-terminal stream)."""
    js, out = tmp_path / "run.json", tmp_path / "figs"
    rc = cli.main(["swingup", "--system", "pendulum", "--horizon", "20", "--max-steps", "5", "--u-max", "0.3",
                   "--animate", "--chunk", "2", "--json", str(js), "--out", str(out)])
    summary = json.loads(js.read_text())
    assert rc == (0 if summary["reached"] else 1)
    assert summary["u_max"] == 0.3
    assert summary["max_abs_u"] <= 0.3 + 1e-12
    assert summary["max_abs_u"] >= 0.3 - 1e-9  # a swing-up from rest saturates the limit
    with open(out / "swingup.gif", "rb") as f:
        assert f.read(6) in (b"GIF87a", b"GIF89a")
    err = capsys.readouterr().err
    done = [int(m) for m in re.findall(r"\] (\d+)/5 ", err)]
    assert done == [0, 2, 4, 5], err


def _reacher():
    import importlib.util

    spec = importlib.util.find_spec("gymnasium")
    if spec is None:
        pytest.skip("gymnasium is not installed")
    return os.path.join(spec.submodule_search_locations[0], "envs", "mujoco", "assets", "reacher.xml")


def test_solve_and_swingup_a_model_file(tmp_path, capsys):
    """`--model FILE` with a reach task: the solve converges to the target, and swingup
    writes the same JSON keys and figures as for a built-in system."""
    reacher = _reacher()
    task = ["--model", reacher, "--body", "fingertip", "--target", "0.1,-0.1,0.01", "--horizon", "20"]
    assert cli.main(["solve", *task]) == 0
    out = capsys.readouterr().out
    assert "status       converged" in out and "[-1, -1] <= u <= [1, 1]" in out
    err = float(re.search(r"goal error\s+([0-9.e-]+)", out).group(1))
    assert err < 0.01
    js = tmp_path / "run.json"
    cli.main(["swingup", *task, "--max-steps", "5", "--json", str(js), "--out", str(tmp_path), "--quiet",
              "--animate"])
    summary = json.loads(js.read_text())
    assert KEYS <= set(summary) and summary["system"] == "reacher.xml"
    assert all((tmp_path / f).exists() for f in (*FIGURES, "swingup.gif"))


@pytest.mark.parametrize("argv,message", [
    (["solve", "--site", "tip"], "--site applies with --model only"),
    (["solve", "--model", "missing.xml", "--body", "b", "--target", "0,0,0"], "no model file"),
    (["solve", "--model", "REACHER", "--body", "hand", "--target", "0,0,0"], "no body named 'hand'; its bodies are"),
    (["solve", "--model", "REACHER", "--body", "fingertip", "--target", "0,0"], "--target: expected 3 numbers"),
    (["solve", "--model", "REACHER", "--target", "0,0,0"], "give a site or a body with a target"),
])
def test_model_flag_errors(argv, message, capsys):
    argv = [_reacher() if a == "REACHER" else a for a in argv]
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err
