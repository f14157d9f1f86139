"""Write benchmarks/RESULTS.md from the JSONs in benchmarks/results/.

    python benchmarks/report.py            # the report from the JSONs as they are

`make bench` (`benchmarks/run_all.py`) measures every section first, `make bench-quick` the
headline only (`benchmarks/headline.py`); both end here. Each section of the report is one
JSON and the script that writes it (`SECTIONS`). Above each table stands the JSON's stamp
(`_harness.stamp`, `_harness.machine_info`): the commit, the date, the machine, the versions,
the load and the command of the measurement. A JSON measured on older code than the report's
commit (the library or the section's script changed since, uncommitted changes, or no stamp
at all) is marked as such, with the command that measures it again.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path
from typing import Callable

from _harness import HERE, RESULTS_DIR, git

Lines = list[str]


@dataclasses.dataclass(frozen=True)
class Section:
    """One section of the report: its title, the JSON it is made from, the script (and its
    arguments and environment) that writes that JSON, and a sentence on what it measures."""

    title: str
    json: str
    script: str
    args: tuple[str, ...] = ()
    about: str = ""
    env: tuple[tuple[str, str], ...] = ()
    render: Callable[[dict], Lines] | None = None  # None: `generic`
    needs: str = ""  # an optional package that the script cannot run without ("mujoco")

    @property
    def command(self) -> str:
        env = " ".join(f"{k}={v}" for k, v in self.env)
        return " ".join(filter(None, [env, "python", f"benchmarks/{self.script}", *self.args]))


# ----------------------------------------------------------------------------- tables


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return str(v).replace("|", "\\|")


def _scalar(v) -> bool:
    return v is None or isinstance(v, (bool, int, float, str)) or (
        isinstance(v, list) and len(v) <= 6 and all(isinstance(x, (bool, int, float, str)) for x in v))


def table(rows: list[dict], cols: list[str] | None = None, fmt: dict[str, str] | None = None) -> Lines:
    """A Markdown table of ``rows`` (dicts); ``cols`` default to every scalar key, in order."""
    if cols is None:
        cols = []
        for r in rows:
            cols += [k for k, v in r.items() if k not in cols and _scalar(v) and not _skipped(k)]
    fmt = fmt or {}

    def cell(r, c):
        v = r.get(c, "")
        return fmt[c].format(v) if c in fmt and isinstance(v, (int, float)) and not isinstance(v, bool) else _fmt(v)

    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols),
            *("| " + " | ".join(cell(r, c) for c in cols) + " |" for r in rows)]


def _skipped(key: str) -> bool:
    return key in ("machine", "stamp", "command") or key.startswith(("load", "samples"))


def generic(data, depth: int = 0) -> Lines:
    """Every number of a JSON in tables: scalars as one key / value table, lists of records
    and dicts of records as tables, anything deeper under a bold label, recursively."""
    if isinstance(data, list):
        data = {"rows": data}
    out: Lines = []
    scalars = {k: v for k, v in data.items() if _scalar(v) and not _skipped(k)}
    if scalars:
        out += table([{"key": k, "value": v} for k, v in scalars.items()]) + [""]
    for k, v in data.items():
        if _skipped(k) or _scalar(v):
            continue
        label = [f"**{k}**", ""] if depth < 3 else []
        if isinstance(v, list) and v and all(isinstance(r, dict) for r in v):
            out += label + table(v) + [""]
        elif isinstance(v, dict) and v and all(isinstance(r, dict) and all(map(_scalar, r.values()))
                                               for r in v.values()):
            out += label + table([{"": name, **r} for name, r in v.items()]) + [""]
        elif isinstance(v, dict):
            out += label + generic(v, depth + 1)
    return out


# ----------------------------------------------------------------------------- sections of results.json


def _cold_vs_warm(R) -> Lines:
    return table(R["cold_vs_warm"], ["cost", "init", "noise", "first_iterations", "warm_mean", "warm_p95",
                                     "warm_max", "mpc_steps", "reached", "wall_s", "ms_per_step", "max_abs_u"],
                 {"warm_mean": "{:.2f}", "warm_p95": "{:.1f}", "wall_s": "{:.2f}", "ms_per_step": "{:.2f}",
                  "max_abs_u": "{:.2f}"})


def _speed(R) -> Lines:
    ms = ("derivatives_ms", "backward_ms", "line_search_parallel_ms", "line_search_staged_ms", "rollout_ms",
          "ms_per_iteration_parallel", "ms_per_iteration_staged")
    return table(R["speed"], ["N", "dtype", *ms[:5], "iterations_parallel", *ms[5:], "compile_s_parallel"],
                 {k: "{:.3f}" for k in ms} | {"compile_s_parallel": "{:.2f}"})


def _warm_step(R) -> Lines:
    rows = [{"variant": k, **v} for k, v in R["warm_step"].items()]
    return table(rows, ["variant", "mpc_steps", "first_iterations", "warm_mean", "wall_s", "ms_per_step",
                        "ms_per_warm_step", "realtime_factor", "compile_s"],
                 {"warm_mean": "{:.2f}", "wall_s": "{:.2f}", "ms_per_step": "{:.2f}", "ms_per_warm_step": "{:.2f}",
                  "realtime_factor": "{:.2f}", "compile_s": "{:.1f}"})


def _batched(R) -> Lines:
    b = R["batched"]
    return [*table(b["solves"], ["batch", "s", "solves_per_s", "speedup_vs_batch1", "mean_iterations",
                                 "max_iterations", "compile_s"],
                   {"s": "{:.3f}", "solves_per_s": "{:.2f}", "speedup_vs_batch1": "{:.2f}",
                    "mean_iterations": "{:.1f}", "compile_s": "{:.1f}"}), "",
            *table(b["closed_loops"], ["batch", "steps_per_run", "s", "mpc_steps_per_s", "speedup_vs_batch1",
                                       "compile_s"],
                   {"s": "{:.2f}", "mpc_steps_per_s": "{:.1f}", "speedup_vs_batch1": "{:.2f}",
                    "compile_s": "{:.1f}"})]


def _crocoddyl(R) -> Lines:
    c = R.get("crocoddyl", {})
    if not c.get("available", False):
        return [f"Not measured: {c.get('reason', 'skipped')}."]
    return generic(c)


# ----------------------------------------------------------------------------- the headline

TARGETS = (  # (key, what, target, lower is better)
    ("ms_per_iteration_cold_parallel", "ms per cold iLQR iteration, parallel line search", 2.0, True),
    ("ms_per_iteration_cold_staged", "ms per cold iLQR iteration, staged line search", None, True),
    ("ms_per_warm_mpc_step", "ms per warm MPC step (`MPCOptions()` defaults)", 1.5, True),
    ("realtime_factor", "real-time factor of the paper's closed loop", 3.0, False),
)


def _headline(h) -> Lines:
    out = ["| measure | measured | target | met |", "|---|---:|---|---|"]
    for key, what, goal, low in TARGETS:
        v = h.get(key)
        met = "" if goal is None or v is None else ("yes" if (v <= goal if low else v >= goal) else "no")
        shown_goal = "" if goal is None else ("<= " if low else ">= ") + f"{goal:g}"
        out.append(f"| {what} | {'-' if v is None else f'{v:.3g}'} | {shown_goal} | {met} |")
    out += ["", f"The closed loop: {h.get('mpc_steps')} MPC steps of 5 ms (the paper's noiseless swing-up from "
            f"the zero guess), {h.get('closed_loop_wall_s', float('nan')):.2f} s of wall time, compilation "
            "excluded; the warm-step time leaves out the cold first solve."]
    return out


# ----------------------------------------------------------------------------- the sections


def _section_of(module: str, function: str = "report_section") -> Callable[[dict], Lines]:
    """The renderer a suite script keeps beside its measurement (``module.function(json)``,
    a Markdown string whose first line is its own heading, dropped here)."""

    def render(data):
        mod = __import__(module)
        text = getattr(mod, function)(data).splitlines()
        return text[1:] if text and text[0].startswith("#") else text

    return render


SECTIONS: tuple[Section, ...] = (
    Section("Headline", "headline.json", "headline.py", render=_headline,
            about="The paper's acrobot at N = 1000, float64: cold solves with `Options.paper()` and the default "
                  "closed loop, in about a minute (`make bench-quick`)."),
    Section("Cold vs warm start", "results.json", "run_all.py", ("--only", "results.json"), render=_cold_vs_warm,
            about="The closed loop from each initial guess and cost, with and without input noise (std 0.2)."),
    Section("Speed per iLQR iteration (cold solve from zero input)", "results.json", "run_all.py",
            ("--only", "results.json"), render=_speed,
            about="Component times are one call each on a fixed trajectory; ms per iteration is the whole cold "
                  "solve divided by its iterations."),
    Section("Warm MPC step and real-time factor (noiseless paper scenario)", "results.json", "run_all.py",
            ("--only", "results.json"), render=_warm_step,
            about="Each line search with each warm-start gain source. `ms_per_warm_step` takes the cold first "
                  "solve out of the loop's wall time; `realtime_factor` is simulated time over wall time."),
    Section("Batched throughput", "results.json", "run_all.py", ("--only", "results.json"), render=_batched,
            about="`vmap` of the cold solve over perturbed x0, and of closed loops over seeds (noise std 0.2). A "
                  "vmapped batch runs in lockstep and XLA on CPU runs it on one core: large batches belong on a "
                  "GPU."),
    Section("Crocoddyl on the same acrobot", "results.json", "run_all.py", ("--only", "results.json"),
            render=_crocoddyl,
            about="Crocoddyl's `SolverDDP` from the same start, in the same run (benchmarks/bench_crocoddyl.py)."),
    Section("Input limits and the exact Hessian", "bench_bounds.json", "bench_bounds.py",
            about="Solves within |u| <= u_max beside Crocoddyl's box-FDDP, and `hessian=\"exact\"` against "
                  "Gauss-Newton (docs/guide/input-limits.md, docs/guide/second-order.md)."),
    Section("Constraints", "bench_constraints.json", "bench_constraints.py",
            about="The interior point, the augmented Lagrangian and IPOPT on seven constrained problems (the "
                  "seventh the 7-DoF arm on the rigid backend), from the rollout and from interpolated states, "
                  "and warm constrained MPC, IPOPT warm-started on the same receding horizon beside it (the plan "
                  "and its multipliers shifted, `warm_start_init_point`, pushes 1e-9) (docs/constraints.md)."),
    Section("The interior point's stage Hessians", "bench_constraints_hessians.json", "bench_constraints.py",
            ("--hessians",),
            about="`InteriorPointOptions(hessian=...)` on the six small problems from their rollouts and on "
                  "benchmarks/fingerprint.py's unicycle around a disc, and vmapped over 32 perturbed starts, "
                  "`\"constraints\"` against `\"auto\"` (docs/constraints.md)."),
    Section("IPOPT on the single-shooting NLP", "bench_constraints_single_shooting.json", "bench_constraints.py",
            ("--single-shooting",),
            about="IPOPT on the transcription jilqr iterates on (inputs only, the states rolled out), from the "
                  "same U0 as the interior point's rows of the Constraints section (docs/constraints.md)."),
    Section("Parallel-in-time backward pass", "bench_parallel_lqr.json", "bench_parallel_lqr.py",
            about="The backward pass alone, sequential scan against the associative scan, float64."),
    Section("Parallel-in-time backward pass, float32", "bench_parallel_lqr_float32.json", "bench_parallel_lqr.py",
            ("--float32", "--out", "bench_parallel_lqr_float32.json")),
    Section("Every system with an MPC task", "bench_systems.json", "bench_systems.py",
            render=_section_of("bench_systems")),
    Section("Multiple shooting", "shooting.json", "bench_shooting.py", ("--out", "benchmarks/results/shooting.json"),
            render=_section_of("bench_shooting")),
    Section("Gradients", "bench_gradients.json", "bench_gradients.py",
            about="`jax.grad` and `jax.jvp` of the cold acrobot solve against the solve itself."),
    Section("Online model correction", "bench_correction.json", "bench_correction.py",
            about="What the estimators cost per warm MPC step (docs/robustness.md)."),
    Section("Sweep throughput", "sweep_throughput.json", "bench_sweep.py",
            about="MPC steps per second of batched closed loops (`jilqr.sweep`) beside a single `jilqr.mpc.run` "
                  "(docs/noise-sweeps.md)."),
    Section("Sweep throughput, parallel line search", "sweep_throughput_parallel_line_search.json", "bench_sweep.py",
            ("--line-search", "parallel", "--out", "sweep_throughput_parallel_line_search.json")),
    Section("Sweep throughput on two host devices", "sweep_throughput_2devices.json", "bench_sweep.py",
            ("--budgets", "full", "--batches", "8", "--out", "sweep_throughput_2devices.json"),
            env=(("XLA_FLAGS", "--xla_force_host_platform_device_count=2"),)),
    Section("Batching that pays?", "bench_batching_line_search.json", "bench_batching.py",
            ("--parts", "line_search", "--out", "bench_batching_line_search.json"),
            about="Cold solves of 64 perturbed starts under `vmap`, with the parallel and the staged line search."),
    Section("MuJoCo models (MJX) against hand-written systems", "mjx.json", "bench_mjx.py",
            ("--out", "benchmarks/results/mjx.json"), render=_section_of("bench_mjx"), needs="mujoco"),
    Section("MuJoCo C as the plant", "mujoco_c_plant.json", "mujoco_c_plant.py",
            ("--out", "benchmarks/results/mujoco_c_plant.json"), render=_section_of("bench_mjx", "plant_section"),
            needs="mujoco"),
    Section("Rigid-body backend: the Panda's dynamics derivatives", "bench_rigid.json", "bench_rigid.py",
            about="qacc and its Jacobians over 100 stages of the Panda arm (example-robot-data's URDF): the rigid "
                  "backend's variants against pinocchio's computeABADerivatives in a Python loop.",
            needs="mujoco"),
    Section("Robots against Crocoddyl", "bench_robots.json", "bench_robots.py", render=_section_of("bench_robots"),
            needs="mujoco"),
)


# ----------------------------------------------------------------------------- stamps


def _machine(m: dict) -> str:
    if not m:
        return "Machine and versions not recorded"
    devices = ", ".join(m.get("devices", [])) or "?"
    return (f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores, devices {devices}; python {m.get('python', '?')}, "
            f"jax {m.get('jax', '?')}, numpy {m.get('numpy', '?')}, jilqr {m.get('jilqr', '?')}")


def _old_load(data: dict) -> str:
    """The load a JSON from before the stamps recorded, under whichever key it used."""
    for k, v in data.items():
        if k.startswith("load") and v:
            return f"{k} {_fmt(v if not isinstance(v, dict) else list(v.values()))}"
    return "not recorded"


def is_current(data: dict, section: Section, head: str | None) -> bool:
    """Whether the JSON was measured on the code of ``head``: stamped at a commit from which
    neither jilqr/ nor the section's script changed, with no uncommitted changes."""
    st = data.get("stamp")
    if not st or st.get("dirty") or not st.get("commit") or not head:
        return False
    if head.startswith(st["commit"]) or st["commit"].startswith(head):
        return True
    diff = subprocess.run(["git", "-C", str(HERE.parent), "diff", "--quiet", st["commit"], head, "--", "jilqr",
                           f"benchmarks/{section.script}"], capture_output=True)
    return diff.returncode == 0


def stamp_lines(data: dict, section: Section, head: str | None) -> Lines:
    st = data.get("stamp")
    m = data.get("machine") or {}
    if st:
        load = st.get("load", {})
        when = (f"commit `{st['commit']}`{' with uncommitted changes' if st.get('dirty') else ''}, {st['date']}; "
                f"load {load.get('start', float('nan')):.2f} at the start, {load.get('end', float('nan')):.2f} at "
                "the end")
        command = st.get("command") or section.command
    else:
        last = git("log", "-1", "--format=%h %cs", "--", str((RESULTS_DIR / section.json).relative_to(HERE.parent)))
        commit, date = (last.split() + ["?", "?"])[:2] if last else ("?", "?")
        measured = f"on {data['date']}, " if data.get("date") else ""
        when = (f"no stamp ({measured}before the JSONs recorded their commit; committed in `{commit}` on {date}); "
                f"load {_old_load(data)}")
        command = data.get("command") or section.command
    out = [f"*Measured:* {when}. {_machine(m)}. `{command}`", ""]
    if not is_current(data, section, head):
        out += [f"**Measured on older code than this report's commit (`{head}`).** Measure it again with "
                f"`{section.command}`.", ""]
    return out


# ----------------------------------------------------------------------------- the report


def write(path: Path = HERE / "RESULTS.md") -> Path:
    head = git("rev-parse", "--short=12", "HEAD")
    body: Lines = []
    stale, missing = [], []
    previous = None
    for s in SECTIONS:
        body += [f"## {s.title}", ""]
        if s.about:
            body += [s.about, ""]
        file = RESULTS_DIR / s.json
        if not file.exists():
            missing.append(s.title)
            body += [f"Not measured yet: `{s.command}` writes `benchmarks/results/{s.json}`.", ""]
            continue
        data = json.loads(file.read_text())
        if not isinstance(data, dict):
            data = {"rows": data}
        if not is_current(data, s, head):
            stale.append(s.title)
        body += stamp_lines(data, s, head) if s.json != previous else ["*Measured:* in the run of the section above.",
                                                                       ""]
        body += (s.render or generic)(data) + [""]
        previous = s.json
    intro = [
        "# Benchmark results", "",
        f"Written by `python benchmarks/report.py` at commit `{head}` from the JSONs in `benchmarks/results/`. "
        "`make bench` measures every section again first; `make bench-quick` measures the headline only "
        "(about a minute). Above each table: the commit, the date, the machine, the versions, the load and the "
        "command of its measurement.", "",
        "The paper's acrobot, N = 1000, float64, `Options.paper()`, unless a section says otherwise. Times are "
        "medians after a warm-up call, with `block_until_ready`. A load near the core count means another "
        "process shared the CPU: compare ratios within one table, not absolute times across tables. The paper's "
        "numbers beside ours: docs/reproduction.md (`python benchmarks/reproduction.py`); the studies: "
        "benchmarks/studies/README.md.", "",
        f"Measured on this commit's code: {len(SECTIONS) - len(stale) - len(missing)} of {len(SECTIONS)} sections. "
        + (f"On older code: {', '.join(stale)}. " if stale else "")
        + (f"Not measured: {', '.join(missing)}." if missing else ""), "",
    ]
    path.write_text("\n".join(intro + body).rstrip() + "\n")
    return path


if __name__ == "__main__":
    print(f"wrote {write()}")
