"""`jilqr sweep`: a resumable noise-robustness sweep of a system's closed loop
(``--system NAME``, any system of `jilqr.systems` with an MPC task; the paper's swing-up
by default).

The output directory holds

- ``manifest.json``: the arguments that define the results; a rerun with other
  arguments on the same directory raises `SweepDirError` instead of mixing results;
- ``batch_00000.npz``, ...: one file per finished batch (the batch's `SeedStats`, its
  task indices and its wall time), each written to a temporary file and renamed, so a
  killed run leaves only whole batches; a rerun loads them and computes the rest. A batch
  file that cannot be read is renamed aside to ``batch_00000.npz.corrupt`` (never
  deleted), with a `CorruptBatchWarning` naming it, and its batch is computed again;
- ``.lock``: held (``fcntl.flock``) by the run using the directory; a second run on the
  same directory raises `SweepDirError` at once instead of interleaving with it;
- once every batch is there: ``summary.md``, ``summary.json``, ``results.npz`` (every
  seed's statistics on the (noise, init, seed) grid), ``success_rate.png``,
  ``steps_histogram.png``, and the paper's Figures 5 and 6 for one seed
  (``fig5_noisy_run.png``, ``fig6_difference.png``).
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import signal
import sys
import tempfile
import time
import warnings

import numpy as np

try:
    import fcntl
except ImportError:  # not on Windows: no lock there (see `lock_dir`)
    fcntl = None

MANIFEST = "manifest.json"
LOCK = ".lock"
FORMAT = 1


class SweepDirError(ValueError):
    """The output directory holds a different sweep (or something that is not a sweep),
    is unreadable, or is in use by another run."""


class CorruptBatchError(SweepDirError):
    """A batch file of a sweep directory cannot be read (truncated, overwritten, not an
    ``.npz`` of this format). `path`: the file."""

    def __init__(self, message: str, path: str):
        super().__init__(message)
        self.path = path


class CorruptBatchWarning(UserWarning):
    """A batch file could not be read: `sweep_to_dir` renamed it aside (``.corrupt``) and
    computes its batch again."""


# ----------------------------------------------------------------------------- storage


def _atomic_write(path: str, write):
    """Write through ``write(fileobj)`` to a temporary file beside `path`, then rename."""
    d = os.path.dirname(path) or "."
    fd, tmp = tempfile.mkstemp(prefix=os.path.basename(path) + ".", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _write_json(path, obj):
    _atomic_write(path, lambda f: f.write((json.dumps(obj, indent=1) + "\n").encode()))


def batch_path(out: str, b: int) -> str:
    return os.path.join(out, f"batch_{b:05d}.npz")


def _normalize(obj):
    return json.loads(json.dumps(obj))


def _flatten(d: dict, prefix="") -> dict:
    flat = {}
    for k, v in d.items():
        if isinstance(v, dict):
            flat.update(_flatten(v, f"{prefix}{k}."))
        else:
            flat[prefix + k] = v
    return flat


def _read_manifest(out: str, path: str) -> dict:
    try:
        with open(path, "rb") as f:
            stored = json.loads(f.read().decode("utf-8"))
        if not isinstance(stored, dict):
            raise ValueError(f"a JSON {type(stored).__name__}, not an object")
    except ValueError as e:  # json.JSONDecodeError and UnicodeDecodeError included
        raise SweepDirError(
            f"{path} is not a readable sweep manifest ({e}). It records the arguments of the batch "
            f"files in {out}, which were left untouched. To resume, restore it (the same command "
            f"writes the same manifest.json into an empty directory before computing anything; "
            f"copy that one here), or choose another --out") from None
    return stored


@contextlib.contextmanager
def lock_dir(out: str):
    """Hold an exclusive lock on `out` (``fcntl.flock`` on ``out/.lock``, created if
    missing, never removed) for the ``with`` block. Raises `SweepDirError` at once when
    another open lock holds it (another process, or another `lock_dir` in this one). The
    kernel drops the lock when its holder exits, however it dies, so a killed run never
    blocks the next. Without `fcntl` (Windows) it locks nothing. On network file systems
    flock may be local to each host: run one sweep per directory there."""
    os.makedirs(out, exist_ok=True)
    if fcntl is None:
        yield
        return
    path = os.path.join(out, LOCK)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip()
            raise SweepDirError(
                f"{out} is in use by another sweep ({path} is locked" + (f" by {holder}" if holder else "") +
                "): wait until it ends, or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {os.uname().nodename}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def open_dir(out: str, args: dict) -> dict:
    """Create `out` with a manifest of `args`, or check that its manifest matches them.
    Returns the manifest. Raises `SweepDirError` on any difference."""
    args = _normalize(args)
    path = os.path.join(out, MANIFEST)
    if os.path.exists(path):
        stored = _read_manifest(out, path)
        old, new = _flatten(stored.get("args", {})), _flatten(args)
        diff = [f"  {k}: stored {old.get(k)!r}, given {new.get(k)!r}"
                for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
        if stored.get("format") != FORMAT or diff:
            raise SweepDirError(
                f"{out} holds a sweep with different arguments:\n" + "\n".join(diff or ["  format"]) +
                "\nrerun with the stored arguments to resume it, or choose another --out")
        return stored
    os.makedirs(out, exist_ok=True)
    if glob.glob(os.path.join(out, "batch_*.npz")):
        raise SweepDirError(f"{out} holds batch files but no {MANIFEST}; choose another --out")
    from . import __version__

    manifest = {"format": FORMAT, "args": args, "created": time.strftime("%Y-%m-%d %H:%M:%S"),
                "jilqr": __version__}
    _write_json(path, manifest)
    return manifest


def save_batch(out: str, b: int, plan, stats, wall_s: float):
    k, i, s = plan.tasks(b)
    arrays = {f: np.asarray(getattr(stats, f)) for f in stats._fields}
    arrays.update(noise_index=k, init_index=i, seed=np.asarray(plan.seeds)[s], wall_s=np.asarray(wall_s))
    _atomic_write(batch_path(out, b), lambda f: np.savez(f, **arrays))


def load_batch(out: str, b: int, plan):
    """The stored `SeedStats` of batch b, or None when it is not on disk yet. Raises
    `CorruptBatchError` (naming the file) when the file cannot be read, `SweepDirError`
    when it holds other tasks than batch b of `plan`."""
    from ._sweep import SeedStats

    path = batch_path(out, b)
    if not os.path.exists(path):
        return None
    k, i, s = plan.tasks(b)
    try:
        # our own file object: np.load leaks the one it opens when the file is no zip
        with open(path, "rb") as fh, np.load(fh) as z:
            arrays = {f: z[f] for f in z.files}  # reads (and CRC-checks) every member
    except PermissionError:
        raise
    except Exception as e:  # zipfile.BadZipFile, EOFError, ValueError (not an .npz), OSError, ...
        raise CorruptBatchError(f"{path} cannot be read ({type(e).__name__}: {e})", path) from e
    # files written before the rename of max_iterations to peak_iterations still load
    if "peak_iterations" not in arrays and "max_iterations" in arrays:
        arrays["peak_iterations"] = arrays["max_iterations"]
    missing = [f for f in ("noise_index", "init_index", "seed", *SeedStats._fields) if f not in arrays]
    if missing:
        raise CorruptBatchError(f"{path} cannot be read (no {', '.join(missing)} in it)", path)
    if not (np.array_equal(arrays["noise_index"], k) and np.array_equal(arrays["init_index"], i)
            and np.array_equal(arrays["seed"], np.asarray(plan.seeds)[s])):
        raise SweepDirError(f"{path} holds other tasks than batch {b} of this sweep")
    bad = [f for f in SeedStats._fields if np.shape(arrays[f]) != (len(k),)]
    if bad:
        raise CorruptBatchError(f"{path} cannot be read ({', '.join(bad)}: not {len(k)} values)", path)
    return SeedStats(**{f: arrays[f] for f in SeedStats._fields})


def set_aside(path: str) -> str:
    """Rename `path` to ``path + ".corrupt"`` (``.corrupt.1``, ... when taken; nothing is
    overwritten or deleted); returns the new name."""
    aside, n = path + ".corrupt", 0
    while os.path.lexists(aside):
        n += 1
        aside = f"{path}.corrupt.{n}"
    os.rename(path, aside)
    return aside


def _stored_batches(out: str, plan) -> tuple[dict, list]:
    """{b: SeedStats} of the readable batch files of `plan` in `out`; the unreadable ones
    are renamed aside. Returns (stored, messages of the ones set aside)."""
    stored, set_aside_msgs = {}, []
    for b in range(plan.n_batches):
        try:
            stats = load_batch(out, b, plan)
        except CorruptBatchError as e:
            aside = set_aside(e.path)
            set_aside_msgs.append(f"{e}; renamed to {aside} (kept for inspection), batch {b} is computed again")
            continue
        if stats is not None:
            stored[b] = stats
    return stored, set_aside_msgs


def _placeholder(n):
    from ._sweep import SeedStats

    ints = ("steps", "first_iterations", "peak_iterations")
    return SeedStats(**{f: np.zeros(n, bool) if f == "reached" else np.full(n, -1, np.int32) if f in ints
                        else np.full(n, np.nan) for f in SeedStats._fields})


def batch_wall_times(out: str) -> list[float]:
    times = []
    for path in sorted(glob.glob(os.path.join(out, "batch_*.npz"))):
        with np.load(path) as z:
            times.append(float(z["wall_s"]))
    return times


# ----------------------------------------------------------------------------- the sweep


def describe_options(options) -> dict:
    """`MPCOptions` (with its solver `Options`) as plain JSON values; callables by name."""
    import dataclasses

    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if callable(v):
            return f"{getattr(v, '__module__', '?')}.{getattr(v, '__qualname__', repr(v))}"
        return list(v) if isinstance(v, tuple) else v

    return plain(options)


def sweep_to_dir(out: str, args: dict, problem, x0, params, *, seeds, noise_stds, inits, horizon,
                 options, batch: int, devices=None, progress: bool = True, after_batch=None, bounds=None,
                 m: int = 1, plant=None, plant_params=None):
    """Run (or resume) a sweep into `out`: `args` (plain JSON values) go into the manifest
    beside the plan; finished batches are loaded, the others computed and saved one by
    one. `after_batch(b)` is called after each saved batch. `inits`, `m`, `plant`,
    `plant_params`: as `jilqr.sweep`. Returns the `SweepResult`.

    Faults: another run holding `out` (`lock_dir`: nothing is touched) and an unreadable or
    different manifest (nothing is touched), or a batch file of other tasks, raise
    `SweepDirError` before anything is computed; an unreadable batch file is renamed aside
    (`set_aside`), named in a `CorruptBatchWarning`, and its batch computed again."""
    import jax

    from ._progress import ProgressBar
    from ._sweep import SweepPlan, init_labels, sweep

    labels = init_labels(inits)
    plan = SweepPlan(tuple(float(s) for s in noise_stds), labels, tuple(int(s) for s in seeds), int(batch))
    # The plan and every MPC / solver option go in too: a rerun after a change of defaults
    # must not mix results computed under two settings.
    manifest_args = dict(args, plan={"noise_stds": list(plan.noise_stds), "inits": list(labels),
                                     "seeds": list(plan.seeds), "batch": plan.batch, "horizon": horizon},
                         options=describe_options(options))
    is_main = jax.process_index() == 0
    error, done, stored, set_aside_msgs = None, np.zeros(plan.n_batches, bool), {}, []
    with contextlib.ExitStack() as held:
        if is_main:
            try:
                # Held to the end: a second run on `out` fails here, before it touches a file
                # (it would otherwise delete this run's temporary files below).
                held.enter_context(lock_dir(out))
                open_dir(out, manifest_args)
                for path in glob.glob(os.path.join(out, "*.*.tmp")):  # left by a run killed mid-write
                    os.remove(path)
                stored, set_aside_msgs = _stored_batches(out, plan)
                done = np.array([b in stored for b in range(plan.n_batches)])
            except SweepDirError as e:
                error = e
        if jax.process_count() > 1:
            # Only process 0 touches the directory; every process must skip the same batches.
            from jax.experimental import multihost_utils

            flags = np.asarray(multihost_utils.broadcast_one_to_all(np.append(done, error is not None)))
            done = flags[:-1].astype(bool)
            if flags[-1] and error is None:
                error = SweepDirError(f"process 0 refused {out} (see its error)")
        if error is not None:
            raise error
        for msg in set_aside_msgs:  # once every unreadable file is set aside
            warnings.warn(msg, CorruptBatchWarning, stacklevel=2)
        bar = ProgressBar(f"sweep {plan.n_tasks} runs", enabled=progress and is_main)
        tally = {"done": 0, "reached": 0, "runs": 0, "computed": 0, "wall": 0.0, "t": time.perf_counter()}

        def count(stats):
            tally["done"] += 1
            tally["reached"] += int(np.sum(stats.reached))
            tally["runs"] += len(stats.reached)
            left = plan.n_batches - tally["done"]
            eta = f", ETA {tally['wall'] / tally['computed'] * left / 60:.1f} min" if tally["computed"] else ""
            bar.update(tally["done"], plan.n_batches,
                       f"batches, {tally['reached']}/{tally['runs']} reached{eta}")

        def load(b):
            if not done[b]:
                return None
            # Processes other than 0 keep placeholders for stored batches: only process 0's
            # result (and files) are complete.
            stats = stored.pop(b) if is_main else _placeholder(len(plan.tasks(b)[0]))
            count(stats)
            return stats

        def on_batch(b, plan, stats):
            wall = time.perf_counter() - tally["t"]
            if is_main:
                save_batch(out, b, plan, stats, wall)
            tally["computed"] += 1
            tally["wall"] += wall
            count(stats)
            if after_batch is not None:
                after_batch(b)
            tally["t"] = time.perf_counter()

        bar.update(0, plan.n_batches, "batches")
        try:
            return sweep(problem, x0, params, seeds=plan.seeds, noise_stds=plan.noise_stds, inits=inits,
                         horizon=horizon, m=m, options=options, batch=plan.batch, devices=devices,
                         load_batch=load, on_batch=on_batch, bounds=bounds, plant=plant,
                         plant_params=plant_params)
        finally:
            bar.close()


# ----------------------------------------------------------------------------- report


def _fmt(v, spec):
    return "–" if v is None else format(v, spec)


def summary_markdown(rows, title="Sweep summary") -> str:
    lines = [
        f"# {title}", "",
        "| noise std | init | seeds | reached | success rate [95 % Wilson CI] | steps to goal: median (min–max) "
        "| warm iterations/step: mean | p95 (median over seeds) | max | first solve iterations | max mu "
        "| peak abs(u): median / max | final error (median) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        steps = (f"{r['steps_median']:.0f} ({r['steps_min']}–{r['steps_max']})"
                 if r["steps_median"] is not None else "–")
        lines.append(
            f"| {r['noise_std']:g} | {r['init']} | {r['seeds']} | {r['reached']} "
            f"| {r['success_rate']:.3f} [{r['ci95_low']:.3f}, {r['ci95_high']:.3f}] | {steps} "
            f"| {_fmt(r['mean_iterations'], '.2f')} | {_fmt(r['p95_iterations_median'], '.2f')} "
            f"| {r['peak_iterations']} | {_fmt(r['first_iterations_median'], '.0f')} | {_fmt(r['max_mu'], '.3g')} "
            f"| {_fmt(r['max_abs_u_median'], '.3f')} / {_fmt(r['max_abs_u'], '.3f')} "
            f"| {_fmt(r['final_error_median'], '.4f')} |")
    return "\n".join(lines) + "\n"


def write_report(out: str, result, args: dict, extra: dict | None = None):
    """summary.md, summary.json, results.npz, success_rate.png, steps_histogram.png."""
    from . import plot
    from ._sweep import wilson_interval

    rows = result.summary()
    walls = batch_wall_times(out)
    info = {"args": _normalize(args), "rows": rows, "batches": len(walls),
            "batch_wall_s": walls, **(extra or {})}
    _write_json(os.path.join(out, "summary.json"), info)
    md = summary_markdown(rows)
    md += (f"\nSeeds {int(result.seeds[0])}–{int(result.seeds[-1])}; steps to goal over the seeds that "
           f"reached it; iteration statistics over the warm MPC steps (all but the first).\n")
    _atomic_write(os.path.join(out, "summary.md"), lambda f: f.write(md.encode()))
    arrays = {f: getattr(result.stats, f) for f in result.stats._fields}
    _atomic_write(os.path.join(out, "results.npz"), lambda f: np.savez(
        f, noise_stds=result.noise_stds, inits=np.asarray(result.inits), seeds=result.seeds, **arrays))

    reached = result.stats.reached  # (K, I, S)
    k = reached.sum(-1).T  # (I, K)
    n = reached.shape[-1]
    lo, hi = wilson_interval(k, n)
    figs = {
        "success_rate.png": plot.success_rate(result.noise_stds, k / n, lo, hi, labels=list(result.inits),
                                              title=f"Success rate against input noise ({n} seeds, 95 % Wilson CI)"),
        "steps_histogram.png": plot.steps_histogram(
            {f"std {s:g}, {lab}": result.stats.steps[a, b][reached[a, b]]
             for a, s in enumerate(result.noise_stds) for b, lab in enumerate(result.inits)}),
    }
    _save_figures(out, figs)
    return rows, md


def _save_figures(out, figs):
    import matplotlib.pyplot as plt

    for name, fig in figs.items():
        fig.savefig(os.path.join(out, name), dpi=110)
        plt.close(fig)


def write_seed_figures(out, problem, x0, params, *, seed, noise_std, init, horizon, options, dt,
                       bounds=None, m: int = 1, system=None) -> dict:
    """The paper's Figures 5 and 6 for one seed: the noisy closed loop (states and input)
    and its difference to the noiseless one. `init`: a name, an array or a (label, array)
    pair, as `jilqr.sweep`; `system` (optional) labels the plots."""
    from . import plot
    from ._sweep import init_labels, single_run

    kw = dict(init=init, horizon=horizon, m=m, options=options, bounds=bounds)
    noisy = single_run(problem, x0, params, seed=seed, noise_std=noise_std, **kw)
    clean = single_run(problem, x0, params, seed=seed, noise_std=0.0, **kw)
    X, U, X0, U0 = noisy.X, noisy.U, clean.X, clean.U
    label = init_labels([init])[0]
    name = f"{system.name}, " if system is not None else ""
    title = f"{name}seed {seed}, input noise std {noise_std:g}, init {label}"
    _save_figures(out, {
        "fig5_noisy_run.png": plot.noisy_run(X, U, dt, X0, U0, title=f"Figure 5: {title}", system=system),
        "fig6_difference.png": plot.state_difference(X, X0, dt, title=f"Figure 6: noisy minus noiseless, {title}",
                                                     system=system),
    })
    return {"seed": seed, "noise_std": noise_std, "init": label, "steps": int(noisy.steps),
            "reached": bool(noisy.reached), "noiseless_steps": int(clean.steps)}


def write_model_error_report(out: str, results: dict, cells: list, args: dict) -> str:
    """model_error.md, model_error.json, model_error_success.png, model_error_steps.png: success
    and steps to the goal against the plant perturbation, one series per (correction, noise
    std, initial guess)."""
    from . import plot

    rows = []
    for name, scale, corr in cells:
        for row in results[name].summary():
            rows.append({"cell": name, "plant_scale": scale, "perturbation": scale_label(scale),
                         "correction": corr, **row})
    _write_json(os.path.join(out, "model_error.json"), {"args": _normalize(args), "rows": rows})
    lines = ["# Model-error sweep", "",
             "| plant perturbation | correction | noise std | init | seeds | reached | success rate [95 % Wilson CI] "
             "| steps to goal: median (min–max) | final error (median) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        steps = (f"{r['steps_median']:.0f} ({r['steps_min']}–{r['steps_max']})"
                 if r["steps_median"] is not None else "–")
        lines.append(f"| {r['perturbation']} | {r['correction']} | {r['noise_std']:g} | {r['init']} | {r['seeds']} "
                     f"| {r['reached']} | {r['success_rate']:.3f} [{r['ci95_low']:.3f}, {r['ci95_high']:.3f}] "
                     f"| {steps} | {_fmt(r['final_error_median'], '.4f')} |")
    md = "\n".join(lines) + "\n"
    _atomic_write(os.path.join(out, "model_error.md"), lambda f: f.write(md.encode()))
    perturbations = list(dict.fromkeys(r["perturbation"] for r in rows))
    several_inits = len({r["init"] for r in rows}) > 1
    series = {}
    for r in rows:
        key = f"{r['correction']}, std {r['noise_std']:g}" + (f", {r['init']}" if several_inits else "")
        series.setdefault(key, {})[r["perturbation"]] = r
    pick = lambda f: {k: [v[p][f] if p in v and v[p][f] is not None else float("nan") for p in perturbations]  # noqa: E731
                      for k, v in series.items()}
    _save_figures(out, {
        "model_error_success.png": plot.against_perturbation(
            perturbations, pick("success_rate"), low=pick("ci95_low"), high=pick("ci95_high"),
            ylabel="success rate", title="Success within the step budget against plant perturbation"),
        "model_error_steps.png": plot.against_perturbation(
            perturbations, pick("steps_median"), ylabel="MPC steps to goal (median over successes)",
            title="Steps to the goal against plant perturbation"),
    })
    return md


# ----------------------------------------------------------------------------- command


def _floats(text):
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"--noise-std: expected comma-separated numbers, got {text!r}")


def _inits(text):
    from .cli import INITS

    inits = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in inits if v not in INITS]
    if bad or not inits:
        raise SystemExit(f"--init: expected a comma-separated subset of {','.join(INITS)}, got {text!r}")
    return inits


def _initial_guesses(s, text, N, params, dtype):
    """(labels, inits for `jilqr.sweep`): names stay names, the system's own guess becomes a
    ("system", array) pair; no --init is the system's guess, labelled "zero" when it is all
    zeros (as `jilqr swingup`)."""
    from . import cli

    if text is None:
        label, U = cli.initial_inputs(s, None, N, params, dtype)
        return [label], [label if label == "zero" else (label, U)]
    labels, inits = [], []
    for name in _inits(text):
        cli.check_init(s, name)
        labels.append(name)
        inits.append((name, cli.initial_inputs(s, name, N, params, dtype)[1]) if name == "system" else name)
    return labels, inits


def _resolve(args) -> dict:
    """The system and everything taken from it: the flags' values or the system's defaults.
    Raises `jilqr.cli.CLIError` for a flag that does not apply."""
    import jax.numpy as jnp

    from . import cli

    s = cli.get_system(args.system, closed_loop=True)
    cost, problem = cli.get_problem(s, args.cost)
    horizon = cli.get_horizon(args.horizon, s.mpc.horizon)
    dtype = jnp.float32 if args.float32 else jnp.float64
    params = s.default_params(dtype)
    labels, inits = _initial_guesses(s, args.init, horizon, params, dtype)
    scales = [{} if t.strip() == "nominal" else cli.parse_plant_scale(s, t) for t in (args.plant_scale or [])]
    corrections = [v.strip() for v in args.correction.split(",") if v.strip()]
    if not corrections or len(set(corrections)) != len(corrections):
        raise cli.CLIError(f"--correction: expected distinct values from {','.join(cli.CORRECTIONS)}, "
                           f"got {args.correction!r}")
    if args.identify_steps and "parameters" not in corrections:
        raise cli.CLIError("--identify-steps applies to --correction parameters only")
    for c in corrections:
        # checks the name and that the system has parameters to estimate
        cli.get_correction(s, c, args.identify_steps if c == "parameters" else 0)
    cli.get_plant(s, args.plant_integrator)
    return dict(system=s, cost=cost, problem=problem, horizon=horizon, dtype=dtype, params=params,
                labels=labels, inits=inits, max_steps=cli.get_max_steps(s, args.max_steps, horizon),
                bounds=cli.get_bounds(args.u_max), scales=scales, corrections=corrections)


def _result_args(args, resolved: dict | None = None) -> dict:
    """The arguments that define the results (and so go into the manifest), with the
    system's defaults filled in."""
    r = _resolve(args) if resolved is None else resolved
    out = {
        "system": r["system"].name, "seeds": args.seeds, "seed_start": args.seed_start,
        "noise_std": _floats(args.noise_std), "init": list(r["labels"]), "batch": args.batch,
        "horizon": r["horizon"], "max_steps": args.max_steps, "float32": args.float32,
        "warm_start": args.warm_start, "feedback_gains": args.feedback_gains,
        "line_search": args.line_search, "cost": r["cost"], "u_max": args.u_max,
    }
    # model-error keys only when given, so that sweeps from before them still resume
    if r["scales"]:
        out["plant_scale"] = r["scales"]
    if args.plant_integrator is not None:
        out["plant_integrator"] = args.plant_integrator
    if r["corrections"] != ["none"]:
        out["correction"] = r["corrections"]
    if args.identify_steps:
        out["identify_steps"] = args.identify_steps
    return out


def scale_label(scale: dict) -> str:
    """``{"m2": 1.1}`` -> ``"m2x1.1"``; ``{}`` -> ``"nominal"``."""
    return "_".join(f"{k}x{v:g}" for k, v in scale.items()) or "nominal"


def model_error_cells(r) -> list:
    """(directory name, plant scale, correction name) of every cell of the model-error grid."""
    scales = r["scales"] or [{}]
    return [(f"{scale_label(sc)}-{c}", sc, c) for sc in scales for c in r["corrections"]]


def _cmd_sweep(args):
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    if args.distributed:
        given = {"coordinator_address": args.coordinator, "num_processes": args.num_processes,
                 "process_id": args.process_id}
        jax.distributed.initialize(**{k: v for k, v in given.items() if v is not None})
    import jax.numpy as jnp

    from . import cli

    if args.batch is None:
        args.batch = 8 if jax.devices()[0].platform == "cpu" else 64
    r = _resolve(args)
    s, problem, horizon, dtype, params = r["system"], r["problem"], r["horizon"], r["dtype"], r["params"]
    inits, max_steps, bounds = r["inits"], r["max_steps"], r["bounds"]
    if args.seeds < 1 or args.batch < 1:
        print("jilqr sweep: error: --seeds and --batch must be >= 1", file=sys.stderr)
        return 2
    x0 = s.initial_state(dtype)
    result_args = _result_args(args, r)
    options = cli.mpc_options(s, warm_start=args.warm_start, max_steps=max_steps,
                              feedback_gains=args.feedback_gains, line_search=args.line_search)
    cells = model_error_cells(r)
    plant = cli.get_plant(s, args.plant_integrator)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    noise_stds = result_args["noise_std"]
    n_dev = len(jax.devices())
    if not args.quiet:
        print(f"jilqr sweep: {s.name}, {len(noise_stds)} noise stds x {len(inits)} inits x {len(seeds)} seeds, "
              f"batch {args.batch}, {n_dev} device{'s' * (n_dev > 1)} ({jax.devices()[0].platform}), "
              f"{jnp.dtype(dtype).name}, into {args.out}/", file=sys.stderr)
    # A running batch is one XLA call that Python cannot interrupt: the first Ctrl-C stops
    # the sweep once that batch is saved, a second one at once (losing the running batch).
    stop = {"requested": False}

    def on_sigint(signum, frame):
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True
        print("\nstopping after the running batch is saved (Ctrl-C again to stop now)", file=sys.stderr)

    def after_batch(b):
        if stop["requested"]:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    t = time.perf_counter()
    grid = len(cells) > 1
    try:
        results = {}
        for name, scale, corr in cells:
            # a grid: one resumable sub-sweep per (perturbation, correction) in out/NAME/
            cell_out = os.path.join(args.out, name) if grid else args.out
            cell_args = dict(result_args, cell={"plant_scale": scale, "correction": corr}) if grid else result_args
            if grid and not args.quiet:
                print(f"jilqr sweep: cell {name}", file=sys.stderr)
            results[name] = sweep_to_dir(
                cell_out, cell_args, problem, x0, params, seeds=seeds, noise_stds=noise_stds, inits=inits,
                horizon=horizon, options=options.replace(correction=cli.get_correction(
                    s, corr, args.identify_steps if corr == "parameters" else 0)),
                batch=args.batch, progress=not args.quiet, after_batch=after_batch, bounds=bounds, m=s.m,
                plant=plant, plant_params=cli.plant_params(params, scale) if scale else None)
    except SweepDirError as e:
        print(f"jilqr sweep: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished batches are in {args.out}/; rerun the same command to resume",
              file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGINT, previous)
    wall = time.perf_counter() - t
    if jax.process_index() != 0:
        return 0
    if grid:
        md = write_model_error_report(args.out, results, cells, result_args)
        print(md)
        computed = sum(len(res.computed) for res in results.values())
        print(f"computed {computed} batches in {wall:.1f} s; the model-error summary and plots in {args.out}/, "
              f"each cell in {args.out}/CELL/")
        return 0
    result = results[cells[0][0]]
    extra = {"wall_s_this_run": wall, "batches_computed_this_run": len(result.computed),
             "devices": n_dev, "platform": jax.devices()[0].platform}
    if not args.no_figures:
        fig_noise = args.figure_noise
        if fig_noise is None:
            fig_noise = 0.2 if 0.2 in noise_stds else max(noise_stds)
        extra["figure_run"] = write_seed_figures(
            args.out, problem, x0, params, seed=seeds[0] if args.figure_seed is None else args.figure_seed,
            noise_std=fig_noise, init=inits[0], horizon=horizon, options=options, dt=float(params.model.dt),
            bounds=bounds, m=s.m, system=s)
    _, md = write_report(args.out, result, result_args, extra)
    print(md)
    print(f"computed {len(result.computed)} of {-(-result.stats.steps.size // args.batch)} batches in {wall:.1f} s; "
          f"summary, plots and figures in {args.out}/")
    return 0


def register(sub):
    from .cli import DEFAULT_SYSTEM

    sp = sub.add_parser("sweep", help="noise-robustness sweep over seeds (resumable)",
                        description="A system's closed loop for many seeds, noise stds and initial guesses, "
                                    "vmapped in batches (sharded over all JAX devices). Rerun the same "
                                    "command on the same --out to resume.")
    sp.add_argument("--system", default=DEFAULT_SYSTEM,
                    help=f"a system of jilqr.systems with an MPC task (`jilqr systems`; default {DEFAULT_SYSTEM})")
    sp.add_argument("--seeds", type=int, default=100, help="number of seeds")
    sp.add_argument("--seed-start", type=int, default=0, help="first seed (seeds are consecutive)")
    sp.add_argument("--noise-std", default="0.2", help="comma-separated input-noise stds, e.g. 0,0.1,0.2")
    sp.add_argument("--init", default=None,
                    help="comma-separated initial guesses from system,zero,sine,square (default: the system's "
                         "own; sine and square only for one-input systems)")
    sp.add_argument("--batch", type=int, default=None,
                    help="closed loops per vmapped call (default: 8 on a CPU, where larger batches cost more per "
                         "run, benchmarks/RESULTS.md; 64 on other platforms)")
    sp.add_argument("--horizon", type=int, default=None, help="MPC horizon N (default: the system's; paper: 1000)")
    sp.add_argument("--max-steps", type=int, default=None,
                    help="cap on MPC steps (default: horizon + the system's budget past its MPC horizon; "
                         "paper: horizon + 500)")
    sp.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    sp.add_argument("--warm-start", choices=("feedback", "shift"), default="feedback")
    sp.add_argument("--feedback-gains", choices=("shifted", "fresh", "none"), default=None,
                    help="gains of the feedback warm start (default: MPCOptions' default)")
    sp.add_argument("--line-search", choices=("staged", "parallel"), default=None,
                    help="line search of each step's iLQR (default: MPCOptions' default)")
    sp.add_argument("--cost", default=None, help="the system's problem (default: its first; `jilqr systems`)")
    sp.add_argument("--u-max", type=float, default=None,
                    help="input limit |u_i| <= U_MAX on every input (default: unlimited)")
    sp.add_argument("--out", required=True, help="output directory (resumable)")
    sp.add_argument("--figure-seed", type=int, default=None, help="seed of Figures 5 and 6 (default: the first)")
    sp.add_argument("--figure-noise", type=float, default=None,
                    help="noise std of Figures 5 and 6 (default: 0.2 if swept, else the largest)")
    sp.add_argument("--no-figures", action="store_true", help="skip Figures 5 and 6 (two more closed loops)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    from .cli import plant_flags

    plant_flags(sp, sweep=True)
    sp.add_argument("--distributed", action="store_true",
                    help="call jax.distributed.initialize() first (several hosts; see docs/design.md)")
    sp.add_argument("--coordinator", default=None, help="with --distributed: coordinator host:port")
    sp.add_argument("--num-processes", type=int, default=None, help="with --distributed")
    sp.add_argument("--process-id", type=int, default=None, help="with --distributed")
    sp.set_defaults(func=_cmd_sweep)
    return sp
