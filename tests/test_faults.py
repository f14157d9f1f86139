"""Faults tried, nothing lost; determinism. One line per fault, what its test guarantees:

1. Corrupt batch file (truncated, garbage, a foreign .npz): `CorruptBatchWarning` naming it; it is renamed to .corrupt (.corrupt.N if taken, nothing deleted); only that batch is recomputed; the other batch files stay byte-identical (same mtime); results equal an uninterrupted run's.
2. Corrupt manifest.json (truncated, not JSON, not an object): `SweepDirError` (exit status 2) naming the file and saying how to resume; no file in the directory changes.
3. `jilqr sweep` SIGKILLed while writing batch 1, rerun with the same command: batches 1 and 2 alone are computed, the leftover .tmp is deleted, batch 0 stays byte-identical, results.npz is bit-identical to an uninterrupted run's.
4. An exception from `run_chunked`'s callback (at the compile call or after a chunk) reaches the caller as the same object; a later call equals a clean one bit for bit, compiles nothing, changes no input and no jax config.
5. A plant returning NaN at MPC step k: the closed loop (`run_chunked`, equal to `run`) stops with steps == k and log.x[k] NaN, the log before k equals the good plant's, `throw=True` raises `jilqr.SolveError` naming step k.
6. Two runs on one sweep directory: while one holds it (flock on out/.lock), another fails at once with `SweepDirError` naming the lock, the directory and the holder's pid, changing no file; a killed holder never blocks the next run.
7. Determinism: a noisy sweep batch computed in a subprocess equals, bit for bit, the same batch computed in the test process.

Cheap: one subprocess (the killed run, started once the in-process reference has compiled,
so that it can load the persistent compilation cache when one is on, and so that it works
while the closed-loop tests run); every in-process sweep uses the same flags (those of
tests/test_cli.py's quick sweep, 3 batches here), so this process compiles its sweep once.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scan_unroll
from helpers import PENDULUM, pendulum_params

import jilqr
from jilqr import cli, sweep
from jilqr.sweep import _store

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

# 1 noise std x 2 inits x 3 seeds = 6 closed loops, 3 batches of 2
ARGV = ["sweep", "--system", "cartpole", "--seeds", "3", "--batch", "2", "--horizon", "20", "--max-steps", "4",
        "--noise-std", "0.1", "--init", "system,zero", "--quiet", "--no-figures"]
N_BATCHES = 3

# `jilqr sweep` whose write of batch 1 stops half-way (half its bytes in the temporary
# file) and hangs, so that the test kills it at a known point of the run.
HANG_IN_BATCH_1 = scan_unroll.PRELUDE + textwrap.dedent("""
    import io, sys, time
    from jilqr import cli
    from jilqr.sweep import _store

    out = sys.argv[sys.argv.index("--out") + 1]
    atomic_write = _store._atomic_write

    def hang_in_batch_1(path, fill):
        if not path.endswith("batch_00001.npz"):
            return atomic_write(path, fill)

        def half_then_hang(f):
            buf = io.BytesIO()
            fill(buf)
            f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
            f.flush()
            open(out + ".ready", "w").close()
            time.sleep(900)  # killed long before; bounded if the test run dies first

        return atomic_write(path, half_then_hang)

    _store._atomic_write = hang_in_batch_1
    sys.exit(cli.main(sys.argv[1:]))
""")


class KilledRun:
    """The subprocess of HANG_IN_BATCH_1 on `out`."""

    def __init__(self, out):
        self.out, self.ready, self.log = out, out + ".ready", out + ".log"
        with open(self.log, "w") as log:
            # the parent environment passes through (a persistent compilation cache with it)
            self.proc = subprocess.Popen([sys.executable, "-c", HANG_IN_BATCH_1, *ARGV, "--out", out], cwd=ROOT,
                                         env=dict(os.environ), stdout=log, stderr=subprocess.STDOUT)

    def wait_ready(self, timeout=600):
        t = time.monotonic()
        while not os.path.exists(self.ready):
            if self.proc.poll() is not None:
                pytest.fail(f"the sweep subprocess ended ({self.proc.returncode}) before batch 1:\n"
                            + read(self.log).decode())
            if time.monotonic() - t > timeout:
                pytest.fail("the sweep subprocess did not reach batch 1 in time:\n" + read(self.log).decode())
            time.sleep(0.05)

    def kill(self):
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted `jilqr sweep`, in this process: it compiles the closed loop that the
    other sweeps here reuse (and fills the persistent compilation cache, when one is on,
    for the subprocess)."""
    out = str(tmp_path_factory.mktemp("reference") / "sweep")
    assert cli.main([*ARGV, "--out", out]) == 0
    return out


@pytest.fixture(scope="module", autouse=True)
def killed_run(reference, tmp_path_factory):
    """Started before the first test, once the reference is built: the closed-loop tests
    below run while the subprocess works."""
    run = KilledRun(str(tmp_path_factory.mktemp("killed") / "sweep"))
    yield run
    run.kill()


def run_sweep(out, monkeypatch):
    """`jilqr sweep ARGV --out out` in this process; returns (exit status, computed batches)."""
    computed = []
    save = _store.save_batch

    def recording_save(out, b, *rest):
        computed.append(b)
        return save(out, b, *rest)

    monkeypatch.setattr(_store, "save_batch", recording_save)
    rc = cli.main([*ARGV, "--out", out])
    monkeypatch.setattr(_store, "save_batch", save)
    return rc, computed


def read(path):
    with open(path, "rb") as f:
        return f.read()


def write(path, data):
    with open(path, "wb") as f:
        f.write(data)


def snapshot(d):
    """{name: (bytes, mtime)} of every file in d but the lock (each run writes its pid there)."""
    return {f: (read(os.path.join(d, f)), os.stat(os.path.join(d, f)).st_mtime_ns)
            for f in sorted(os.listdir(d)) if f != ".lock"}


def batch(b):
    return f"batch_{b:05d}.npz"


def assert_npz_equal(a, b, skip=()):
    with np.load(a) as za, np.load(b) as zb:
        assert sorted(za.files) == sorted(zb.files)
        for f in za.files:
            if f not in skip:
                np.testing.assert_array_equal(za[f], zb[f], err_msg=f"{a} {f}")


def plan():
    from jilqr.sweep import SweepPlan

    return SweepPlan((0.1,), ("system", "zero"), (0, 1, 2), 2)


# ----------------------------------------------------------------------------- 1. batch file


def _truncate(path):
    data = read(path)
    write(path, data[: len(data) // 2])


def _garbage(path):
    write(path, b"this is not an npz file\n" * 40)


def _foreign(path):  # a valid .npz, but not a batch
    np.savez(path, x=np.arange(3))


@pytest.mark.parametrize("corrupt", [_truncate, _garbage, _foreign], ids=["truncated", "garbage", "foreign"])
def test_corrupt_batch_file_is_set_aside_and_recomputed(corrupt, reference, tmp_path, monkeypatch):
    out = str(tmp_path / "sweep")
    shutil.copytree(reference, out)
    broken = os.path.join(out, batch(1))
    corrupt(broken)
    older = broken + ".corrupt"
    if corrupt is _garbage:  # a file set aside by an earlier incident is kept too
        write(older, b"older")
    before = snapshot(out)
    with pytest.raises(sweep.CorruptBatchError, match="batch_00001.npz cannot be read") as e:
        sweep.load_batch(out, 1, plan())
    assert e.value.path == broken

    with pytest.warns(sweep.CorruptBatchWarning, match=r"batch_00001\.npz cannot be read.*renamed to") as w:
        rc, computed = run_sweep(out, monkeypatch)
    assert rc == 0 and computed == [1]
    assert len(w) == 1 and broken in str(w[0].message)
    after = snapshot(out)
    aside = older + ".1" if corrupt is _garbage else older
    assert after[os.path.basename(aside)][0] == before[batch(1)][0]  # kept as it was
    if corrupt is _garbage:
        assert after[os.path.basename(older)][0] == b"older"
    for b in (0, 2):  # untouched: same bytes, same mtime
        assert after[batch(b)] == before[batch(b)]
    assert_npz_equal(broken, os.path.join(reference, batch(1)), skip=("wall_s",))
    assert_npz_equal(os.path.join(out, "results.npz"), os.path.join(reference, "results.npz"))

    rc, computed = run_sweep(out, monkeypatch)  # warnings are errors in the suite: none here
    assert rc == 0 and computed == []


# ----------------------------------------------------------------------------- 2. manifest


def test_corrupt_manifest_is_a_clear_error(reference, tmp_path, monkeypatch, capsys):
    out = str(tmp_path / "sweep")
    shutil.copytree(reference, out)
    manifest = os.path.join(out, "manifest.json")
    good = read(manifest)
    for content in (good[: len(good) // 2], b"\x00\xff garbage", b"[1, 2]\n"):
        write(manifest, content)
        before = snapshot(out)
        with pytest.raises(sweep.SweepDirError, match="manifest.json is not a readable sweep manifest") as e:
            sweep.open_dir(out, json.loads(good)["args"])
        assert manifest in str(e.value) and "To resume, restore it" in str(e.value)
        capsys.readouterr()
        rc, computed = run_sweep(out, monkeypatch)
        err = capsys.readouterr().err
        assert rc == 2 and computed == []
        assert f"error: {manifest} is not a readable sweep manifest" in err and "choose another --out" in err
        assert snapshot(out) == before  # nothing changed, moved or deleted


# ----------------------------------------------------------------------------- 4, 5. closed loop


def pendulum_goal(x, params):
    return jnp.abs(jilqr.costs.wrap(x[0] - jnp.pi)) + 0.1 * jnp.abs(x[1])


LOOP = dict(key=jax.random.PRNGKey(7), noise_std=0.1,
            options=jilqr.mpc.MPCOptions(goal_error=pendulum_goal, goal_tol=0.05, max_steps=40))
X0 = np.zeros(2)
U0 = np.zeros((20, 1))


def cut_plant(x, u, pp):
    """The model's dynamics, until the angle passes pp["angle"]: NaN from then on."""
    x_next = PENDULUM.dynamics(x, u, pp["model"])
    return jnp.where(x_next[0] > pp["angle"], jnp.nan, x_next)


def plant_params(angle=np.inf):
    return {"model": pendulum_params(), "angle": jnp.asarray(angle, jnp.float64)}  # one dtype: one compile


class Boom(Exception):
    pass


def chunked(angle=np.inf, callback=None, throw=False, x0=X0, U0=U0):
    """`run_chunked` with `cut_plant`: every closed loop here shares one compile."""
    return jilqr.mpc.run_chunked(PENDULUM, x0, U0, pendulum_params(), plant=jilqr.mpc.Plant(cut_plant, plant_params(angle)),
                                 chunk=8, callback=callback, throw=throw, **LOOP)


@pytest.fixture(scope="module")
def good_loop():
    return chunked()


def test_run_chunked_callback_exception_propagates(good_loop):
    x0, U0_ = X0.copy(), U0.copy()
    compiled = jilqr.mpc._loop._loop_advance_jit._cache_size()
    x64 = jax.config.jax_enable_x64
    for raise_at in (0, 8):  # the compile call, the first chunk
        boom = Boom(f"at {raise_at}")

        def callback(done, total):
            if done >= raise_at:
                raise boom

        with pytest.raises(Boom) as e:
            chunked(callback=callback, x0=x0, U0=U0_)
        assert e.value is boom and e.traceback[-1].name == "callback"
    calls = []
    again = chunked(callback=lambda d, t: calls.append(d), x0=x0, U0=U0_)
    steps = int(good_loop.steps)
    assert calls == [0, *range(8, steps, 8), steps] and steps > 8
    for a, b in zip(jax.tree.leaves(good_loop), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jilqr.mpc._loop._loop_advance_jit._cache_size() == compiled  # nothing new compiled
    assert jax.config.jax_enable_x64 == x64
    np.testing.assert_array_equal(x0, X0)
    np.testing.assert_array_equal(U0_, U0)


def test_plant_returning_nan_stops_the_loop(good_loop):
    good = good_loop
    S = int(good.steps)
    angle = np.asarray(good.log.x[: S + 1, 0])
    # the first step, past a few, whose state sets a new record angle: the plant's NaN from there
    k = next(i for i in range(5, S) if angle[i] > angle[:i].max() + 1e-3)
    cut = (angle[:k].max() + angle[k]) / 2
    bad = chunked(cut)
    assert int(bad.steps) == k < S and not bool(bad.reached)
    assert np.all(np.isnan(np.asarray(bad.log.x[k])))
    assert np.all(np.isfinite(np.asarray(bad.log.x[:k])))
    for f in jilqr.mpc.MPCLog._fields:  # the log before step k is the good plant's (x[k] is the NaN)
        np.testing.assert_array_equal(np.asarray(getattr(bad.log, f))[:k], np.asarray(getattr(good.log, f))[:k],
                                      err_msg=f)
    assert np.all(np.isnan(np.asarray(bad.log.u[k:]))) and np.all(np.asarray(bad.log.iterations[k:]) == -1)
    with pytest.raises(jilqr.SolveError, match=rf"run_chunked: the plant state became non-finite at MPC step {k}\b"
                       ) as e:
        chunked(cut, throw=True)
    assert int(e.value.result.steps) == k


# ----------------------------------------------------------------------------- 6. two processes


def test_lock_in_one_process(tmp_path):
    out = str(tmp_path / "sweep")
    with sweep.lock_dir(out):
        with pytest.raises(sweep.SweepDirError, match=re.escape(f"{out} is in use by another sweep") +
                           r" \(.*\.lock is locked " + f"by pid {os.getpid()} "):
            with sweep.lock_dir(out):
                pass
    with sweep.lock_dir(out):  # released
        pass


def test_second_run_on_a_directory_is_locked_out(killed_run, monkeypatch, capsys):
    killed_run.wait_ready()
    assert killed_run.proc.poll() is None, "the first run must still hold the directory"
    out = killed_run.out
    before = snapshot(out)
    assert [f for f in before if f.startswith(batch(1)) and f.endswith(".tmp")]  # its write in progress
    capsys.readouterr()
    rc, computed = run_sweep(out, monkeypatch)
    err = capsys.readouterr().err
    assert rc == 2 and computed == []
    lock = os.path.join(out, ".lock")
    assert f"{out} is in use by another sweep ({lock} is locked by pid {killed_run.proc.pid} " in err
    assert snapshot(out) == before  # the other run's files, its .tmp included, untouched


# ----------------------------------------------------------------------------- 3. SIGKILL


def test_killed_run_resumes_bit_identical(killed_run, reference, monkeypatch):
    killed_run.wait_ready()
    killed_run.kill()
    assert killed_run.proc.returncode == -signal.SIGKILL
    out = killed_run.out
    files = sorted(f for f in os.listdir(out) if f.startswith("batch_"))
    assert files[0] == batch(0) and len(files) == 2 and files[1].startswith(batch(1) + ".")
    assert files[1].endswith(".tmp")  # the half-written batch 1
    assert os.path.exists(os.path.join(out, ".lock"))  # left behind, but its flock died with the run
    kept = snapshot(out)[batch(0)]

    rc, computed = run_sweep(out, monkeypatch)  # the same command again
    assert rc == 0 and computed == [1, 2]
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]
    assert snapshot(out)[batch(0)] == kept
    assert_npz_equal(os.path.join(out, "results.npz"), os.path.join(reference, "results.npz"))


# ----------------------------------------------------------------------------- 7. determinism


def test_same_seeds_bit_identical_in_two_processes(killed_run, reference):
    killed_run.wait_ready()
    mine, theirs = os.path.join(reference, batch(0)), os.path.join(killed_run.out, batch(0))
    assert_npz_equal(mine, theirs, skip=("wall_s",))
    with np.load(mine) as z:
        assert list(z["seed"]) == [0, 1] and len(set(z["max_abs_u"].tolist())) == 2  # noise, by seed
