"""Sweeps: batched == per-seed, resumption after an interrupt, mismatched arguments,
sharded over two (forced host) devices == one device. Pendulum, short horizon."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
import scan_unroll
from helpers import PENDULUM, SWEEP_ARGS, SWEEP_BATCH, SWEEP_GRID, SWEEP_OPTS, SWEEP_X0, pendulum_goal, pendulum_params

import jilqr
from jilqr import sweep
from jilqr.cli import sweep as sweep_cli
from jilqr.sweep import _run

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def pendulum_error(x):
    return pendulum_goal(x, None)


OPTS, X0, GRID, BATCH, ARGS = SWEEP_OPTS, SWEEP_X0, SWEEP_GRID, SWEEP_BATCH, SWEEP_ARGS

SHARDED_SCRIPT = scan_unroll.PRELUDE + textwrap.dedent(f"""
    import sys
    sys.path.insert(0, {HERE!r})
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from helpers import SWEEP_GRID as GRID, SWEEP_BATCH as BATCH, SWEEP_OPTS as OPTS, SWEEP_X0 as X0
    from helpers import PENDULUM, pendulum_params
    import jilqr.sweep
    from jilqr.sweep import _run
    assert len(jax.devices()) == 2 and _run._mesh(None) is not None, jax.devices()
    r = jilqr.sweep.run(PENDULUM, X0, pendulum_params(), options=OPTS, batch=BATCH, **GRID)
    np.savez(sys.argv[1], **{{f: getattr(r.stats, f) for f in r.stats._fields}})
""")


@pytest.fixture(scope="module", autouse=True)
def sharded_run(tmp_path_factory):
    """Start the two-device run first, so that it overlaps the in-process tests."""
    path = str(tmp_path_factory.mktemp("sharded") / "stats.npz")
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen([sys.executable, "-c", SHARDED_SCRIPT, path], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc, path
    if proc.poll() is None:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted sweep into a fresh directory: (the directory, its result, the number of
    `_run_batch` programs it compiled)."""
    out = str(tmp_path_factory.mktemp("reference"))
    programs_before = _run._run_batch._cache_size()  # an earlier module of this process may have compiled some
    result = sweep.sweep_to_dir(out, ARGS, PENDULUM, X0, pendulum_params(), options=OPTS, batch=BATCH,
                                progress=False, **GRID)
    return out, result, _run._run_batch._cache_size() - programs_before


def assert_stats_equal(a, b):
    for f in sweep.SeedStats._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), err_msg=f)


def test_plan_and_wilson():
    plan = sweep.SweepPlan((0.0, 0.3), ("zero", "sine"), (0, 1, 2, 3), BATCH)
    assert plan.shape == (2, 2, 4) and plan.n_tasks == 16 and plan.n_batches == 6
    k, i, s = plan.tasks(5)
    assert list(zip(k, i, s)) == [(1, 1, 3)]
    k, i, s = plan.tasks(1)
    assert list(zip(k, i, s)) == [(0, 0, 3), (0, 1, 0), (0, 1, 1)]  # noise-major, then init, then seed
    with pytest.raises(ValueError, match="distinct"):
        sweep.SweepPlan((0.0,), ("zero",), (1, 1), 2)
    lo, hi = sweep.wilson_interval([0, 5, 10], 10)
    np.testing.assert_allclose(lo, [0.0, 0.2366, 0.7225], atol=1e-4)
    np.testing.assert_allclose(hi, [0.2775, 0.7634, 1.0], atol=1e-4)
    assert not hasattr(jilqr, "run_batch") and not hasattr(jilqr, "SeedStats")  # in jilqr.sweep only


def test_batched_equals_per_seed(reference):
    _, result, programs = reference
    assert result.stats.steps.shape == (2, 2, 4)
    assert result.computed == tuple(range(6))
    assert result.stats.reached.all()
    # one program per batch size (jilqr/sweep/_run.py): 16 tasks in batches of 3, the last of 1
    assert programs == 2
    for k, noise in enumerate(GRID["noise_stds"]):
        for i, init in enumerate(GRID["inits"]):
            for j, seed in enumerate(GRID["seeds"]):
                one = sweep.single_run(PENDULUM, X0, pendulum_params(), seed=seed, noise_std=noise, init=init,
                                       horizon=30, options=OPTS)
                stats = jax.tree.map(np.asarray, sweep.seed_stats(one))
                assert_stats_equal(stats, jax.tree.map(lambda a: a[k, i, j], result.stats))
    # the reductions, against numpy on the full log of the last run
    steps = int(one.steps)
    warm = np.asarray(one.log.iterations[1:steps])
    np.testing.assert_allclose(stats.mean_iterations, warm.mean())
    np.testing.assert_allclose(stats.p95_iterations, np.percentile(warm, 95))
    assert stats.max_warm_iterations == warm.max()
    assert stats.first_iterations == int(one.log.iterations[0])
    np.testing.assert_allclose(stats.max_mu, np.max(np.asarray(one.log.mu[:steps])))
    np.testing.assert_allclose(stats.max_abs_u, np.max(np.abs(np.asarray(one.U))))
    # the noise differs between seeds, and only the noise does
    assert len(set(result.stats.max_abs_u[1, 0].tolist())) == 4
    assert len(set(result.stats.max_abs_u[0, 0].tolist())) == 1


def test_resume_after_interrupt(reference, tmp_path):
    ref_dir, ref, _ = reference
    out = str(tmp_path / "sweep")

    def interrupt_after_second(b):
        if b == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.sweep_to_dir(out, ARGS, PENDULUM, X0, pendulum_params(), options=OPTS, batch=BATCH,
                           progress=False, after_batch=interrupt_after_second, **GRID)
    files = sorted(f for f in os.listdir(out) if f.startswith("batch_"))
    assert files == ["batch_00000.npz", "batch_00001.npz"]
    stamps = {f: os.stat(os.path.join(out, f)).st_mtime_ns for f in files}
    # a run killed mid-write leaves at most a temporary file, which is never read
    with open(os.path.join(out, "batch_00002.npz.x1y2.tmp"), "wb") as f:
        f.write(b"partial")

    computed = []
    result = sweep.sweep_to_dir(out, ARGS, PENDULUM, X0, pendulum_params(), options=OPTS, batch=BATCH,
                                progress=False, after_batch=computed.append, **GRID)
    assert computed == [2, 3, 4, 5] and result.computed == (2, 3, 4, 5)
    assert {f: os.stat(os.path.join(out, f)).st_mtime_ns for f in files} == stamps
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]
    assert_stats_equal(result.stats, ref.stats)
    for b in range(6):  # the files themselves equal the uninterrupted run's
        plan = sweep.SweepPlan(GRID["noise_stds"], GRID["inits"], GRID["seeds"], BATCH)
        assert_stats_equal(sweep.load_batch(out, b, plan), sweep.load_batch(ref_dir, b, plan))

    again = sweep.sweep_to_dir(out, ARGS, PENDULUM, X0, pendulum_params(), options=OPTS, batch=BATCH,
                               progress=False, **GRID)
    assert again.computed == ()


def test_mismatched_arguments_raise(reference, tmp_path):
    ref_dir, _, _ = reference
    with pytest.raises(sweep.SweepDirError, match=r"plan.seeds: stored \[0, 1, 2, 3\], given \[0, 1, 2\]"):
        sweep.sweep_to_dir(ref_dir, ARGS, PENDULUM, X0, pendulum_params(), options=OPTS, batch=BATCH,
                           progress=False, **dict(GRID, seeds=(0, 1, 2)))
    with pytest.raises(sweep.SweepDirError, match="options.goal_tol: stored 0.05, given 0.06"):
        sweep.sweep_to_dir(ref_dir, ARGS, PENDULUM, X0, pendulum_params(), options=OPTS.replace(goal_tol=0.06),
                           batch=BATCH, progress=False, **GRID)
    with open(os.path.join(ref_dir, "manifest.json")) as fh:
        manifest = json.load(fh)
    assert manifest["jilqr"] == jilqr.__version__
    stored_args = manifest["args"]
    with pytest.raises(sweep.SweepDirError, match="max_steps: stored 80, given 90"):
        sweep.open_dir(ref_dir, stored_args | {"max_steps": 90})
    # the command line: a clear error and exit status 2, before any computation
    from jilqr import cli

    out = str(tmp_path / "cli")
    argv = ["sweep", "--seeds", "2", "--noise-std", "0.2", "--batch", "2", "--out", out, "--quiet"]
    sweep.open_dir(out, sweep_cli._result_args(cli_args(argv)))
    assert cli.main(argv[:-1] + ["--batch", "1", "--quiet"]) == 2


def cli_args(argv):
    import argparse

    parser = argparse.ArgumentParser()
    sweep_cli.register(parser.add_subparsers())
    return parser.parse_args(argv)


def test_report_files(reference, tmp_path):
    _, result, _ = reference
    out = str(tmp_path)
    rows, md = sweep.write_report(out, result, ARGS)
    assert len(rows) == 4 and rows[0]["success_rate"] == 1.0 and "| 0.3 | sine | 4 | 4 |" in md
    info = sweep.write_seed_figures(out, PENDULUM, X0, pendulum_params(), seed=1, noise_std=0.3,
                                    init="zero", horizon=30, options=OPTS, dt=0.05)
    assert info["reached"]
    for name in ("summary.md", "summary.json", "results.npz", "success_rate.png", "steps_histogram.png",
                 "fig5_noisy_run.png", "fig6_difference.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    with np.load(os.path.join(out, "results.npz")) as z:
        np.testing.assert_array_equal(z["steps"], result.stats.steps)


def test_sharded_equals_single_device(reference, sharded_run):
    _, result, _ = reference
    proc, path = sharded_run
    log, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, log
    with np.load(path) as z:
        assert_stats_equal(sweep.SeedStats(**{f: z[f] for f in sweep.SeedStats._fields}), result.stats)
