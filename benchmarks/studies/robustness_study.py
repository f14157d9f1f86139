"""The acrobot swing-up with a wrong model (docs/robustness.md): plant perturbations of each
mass, length and inertia, and an RK4 plant, with and without online model correction.

Every cell (plant, correction, noise std) is one job over its seeds and, at noise std 0,
over all its perturbations at once (seeds are identical without noise): one jitted run per
seed (`SEQUENTIAL`, the default) or one vmapped call.
Each finished call is appended to a JSON-lines file, so an interrupted study resumes where
it stopped: rerun the same command.

    taskset -c 1 env XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \
        PYTHONPATH=$PWD python benchmarks/studies/robustness_study.py \
        --out benchmarks/studies/results/robustness/study.jsonl

Public API only.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jilqr  # noqa: E402
import jilqr.integrators  # noqa: E402
import jilqr.systems  # noqa: E402

SYSTEM = jilqr.systems.get("acrobot")
PHYSICAL = ("I1", "I2", "m1", "m2", "l1", "l2", "lc1", "lc2")


def corrections():
    return {
        "none": None,
        "parameters": jilqr.mpc.ParameterEstimator(names=SYSTEM.estimated_params),
        # an identification phase of 40 probe steps (0.2 s) before the first solve
        "parameters-identify": jilqr.mpc.ParameterEstimator(names=SYSTEM.estimated_params, identify_steps=40),
        "disturbance": jilqr.mpc.DisturbanceEstimator(components=(2, 3)),
        "disturbance-h50": jilqr.mpc.DisturbanceEstimator(components=(2, 3), horizon=50),
    }


def scaled(params, scale: dict):
    return params._replace(model=params.model._replace(
        **{k: getattr(params.model, k) * v for k, v in scale.items()}))


_CACHE = {}


def batch_fn(correction: str, plant: str):
    key = (correction, plant)
    if key in _CACHE:
        return _CACHE[key]
    N = SYSTEM.mpc.horizon
    options = jilqr.mpc.MPCOptions(goal_error=SYSTEM.goal_error, goal_tol=SYSTEM.goal_tol, max_steps=N + 500,
                                   correction=corrections()[correction])
    plant_fn = None if plant == "euler" else jilqr.integrators.rk4(SYSTEM.continuous_dynamics,
                                                                   lambda p: p.model.dt)
    problem = SYSTEM.problem()
    x0 = SYSTEM.initial_state()
    params = SYSTEM.default_params()
    U0 = SYSTEM.initial_inputs(N, params)

    def one(seed, noise_std, plant_params):
        r = jilqr.mpc.run(problem, x0, U0, params, key=jax.random.PRNGKey(seed), noise_std=noise_std,
                          options=options, plant=jilqr.mpc.Plant(plant_fn, plant_params))
        out = {"steps": r.steps, "reached": r.reached, "final_error": r.final_error}
        cs = r.state.correction
        if cs is not None:
            est = jilqr.mpc.estimated_params(options.correction, params, cs) if cs.delta.shape[0] else None
            out.update(status=cs.status, rejected=cs.rejected, active=cs.active)
            if est is not None:
                out["estimate"] = jnp.stack([getattr(est.model, k) for k in PHYSICAL])
        return out

    f = jax.jit(one) if SEQUENTIAL else jax.jit(jax.vmap(one))
    _CACHE[key] = f
    return f


# One jitted run per lane (compiled once per correction and plant: seeds, noise and plant
# params are traced). A vmapped while loop carries every lane until the slowest one is
# done, so in a batch where some plants fail at the step cap, the lanes that succeeded
# early are computed to the cap too (docs/design.md, "Model correction").
SEQUENTIAL = True


def jobs():
    """(name, correction, plant, noise_std, [(label, scale)], seeds), in priority order."""
    nominal = [("nominal", {})]
    fine = [(f"{k}x{f:g}", {k: f}) for k in PHYSICAL for f in (0.8, 0.9, 1.1, 1.2)]
    big = [(f"{k}x{f:g}", {k: f}) for k in PHYSICAL for f in (0.8, 1.2)]
    mid = [(f"{k}x{f:g}", {k: f}) for k in PHYSICAL for f in (0.9, 1.1)]
    seeds20 = list(range(20))
    out = []
    for corr in ("none", "parameters"):
        out.append((f"n0-euler-{corr}", corr, "euler", 0.0, nominal + fine, [0]))
        out.append((f"n0-rk4-{corr}", corr, "rk4", 0.0, nominal, [0]))
    # l2 does not enter eq. 12 (only the drawing): its plants are the nominal one, so the
    # noisy cells skip them (their noise-0 rows show it).
    big = [c for c in big if not c[0].startswith("l2x")]
    first = [c for c in big if c[0] in ("m2x0.8", "m2x1.2")]
    big = first + [c for c in big if c not in first]
    for corr in ("parameters", "parameters-identify", "none"):
        cells = [(f"n01-euler-{corr}-{label}", corr, "euler", 0.1, [(label, scale)], seeds20)
                 for label, scale in big]
        if corr == "parameters-identify":  # the inertia and lc2 cells first: where "parameters" failed
            hard = [c for c in cells if c[4][0][0] in ("I1x0.8", "I1x1.2", "lc2x0.8", "lc2x1.2")]
            cells = hard + [c for c in cells if c not in hard]
            out += cells + [(f"n01-rk4-{corr}", corr, "rk4", 0.1, nominal, seeds20),
                            (f"n0-euler-{corr}", corr, "euler", 0.0, nominal + fine, [0]),
                            (f"n0-rk4-{corr}", corr, "rk4", 0.0, nominal, [0])]
            continue
        out += cells[1:2] + [(f"n01-rk4-{corr}", corr, "rk4", 0.1, nominal, seeds20)] + cells[:1] + cells[2:]
    for corr in ("disturbance", "disturbance-h50"):
        # a subset first (the offset-free comparison), then the rest of the grid
        sub = [c for c in fine if c[0] in ("m2x1.1", "m2x1.2", "I1x0.8", "l1x1.2", "lc2x0.8")]
        out.append((f"n0sub-euler-{corr}", corr, "euler", 0.0, sub, [0]))
        out.append((f"n0-euler-{corr}", corr, "euler", 0.0, nominal + [c for c in fine if c not in sub], [0]))
        out.append((f"n0-rk4-{corr}", corr, "rk4", 0.0, nominal, [0]))
    for corr in ("parameters-identify", "parameters", "none"):
        for label, scale in (c for c in mid if not c[0].startswith("l2x")):
            out.append((f"n01-euler-{corr}-{label}", corr, "euler", 0.1, [(label, scale)], seeds20))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="benchmarks/studies/results/robustness/study.jsonl")
    ap.add_argument("--only", default=None, help="comma-separated job-name prefixes")
    ap.add_argument("--report", default=None, metavar="MD",
                    help="write the tables of the results so far to MD (and the figure beside it); run nothing; "
                         "--out may then name several files, comma-separated")
    args = ap.parse_args(argv)
    if args.report:
        print(report(args.out, args.report, os.path.splitext(args.report)[0] + ".png"))
        return
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    done = set()
    if os.path.exists(args.out):
        with open(args.out) as f:
            done = {json.loads(line)["job"] for line in f if line.strip()}
    params = SYSTEM.default_params()
    for name, corr, plant, noise, perturbations, seeds in jobs():
        if name in done or (args.only and not any(name.startswith(p) for p in args.only.split(","))):
            continue
        lanes = [(label, scale, seed) for label, scale in perturbations for seed in seeds]
        pp = jax.tree.map(lambda *a: jnp.stack(a), *[scaled(params, scale) for _, scale, _ in lanes])
        seed_arr = jnp.asarray([s for _, _, s in lanes])
        noise_arr = jnp.full((len(lanes),), noise)
        t = time.perf_counter()
        f = batch_fn(corr, plant)
        if SEQUENTIAL:
            outs = [jax.tree.map(np.asarray, f(seed_arr[j], noise_arr[j], jax.tree.map(lambda a: a[j], pp)))
                    for j in range(len(lanes))]
            out = jax.tree.map(lambda *a: np.stack(a), *outs)
        else:
            out = jax.tree.map(np.asarray, f(seed_arr, noise_arr, pp))
        wall = time.perf_counter() - t
        rows = []
        for j, (label, scale, seed) in enumerate(lanes):
            row = {"perturbation": label, "scale": scale, "seed": seed}
            for k, v in out.items():
                row[k] = v[j].tolist()
            rows.append(row)
        record = {"job": name, "correction": corr, "plant": plant, "noise_std": noise, "wall_s": wall,
                  "lanes": len(lanes), "rows": rows}
        with open(args.out, "a") as f:
            f.write(json.dumps(record) + "\n")
        reached = sum(r["reached"] for r in rows)
        print(f"{name}: {reached}/{len(rows)} reached, median steps "
              f"{np.median([r['steps'] for r in rows]):.0f}, {wall:.1f} s", flush=True)


# ----------------------------------------------------------------------------- report


def load(paths):
    """The records of one JSON-lines file, or of several (comma-separated)."""
    records = []
    for path in paths.split(","):
        with open(path) as f:
            new = [json.loads(line) for line in f if line.strip()]
        base = os.path.basename(path)
        for tag, suffix in (("stale", " (stale warm start)"), ("before_fallback", " (no open-loop fallback)")):
            if tag in base:  # results of an earlier version (docs/robustness.md says which)
                for rec in new:
                    if rec["correction"] == "parameters":
                        rec["correction"] += suffix
        records += new
    seen, unique = set(), []  # a job run by two processes (two files) counts once
    for rec in records:
        key = (rec["job"], rec["correction"])  # the earlier versions' files keep their own
        if key not in seen:
            seen.add(key)
            unique.append(rec)
    return unique


def _wilson(k, n, z=1.959964):
    p = k / n
    d = 1 + z**2 / n
    c = (p + z**2 / (2 * n)) / d
    h = z / d * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    return max(0.0, c - h), min(1.0, c + h)


def _order(label):
    if label == "nominal":
        return (-1, 0.0)
    name, _, f = label.partition("x")
    return (PHYSICAL.index(name), float(f))


def report(path, out_md, figure):
    """Markdown tables of the study (steps to goal and success within N + 500 steps) and
    a figure of success against model error."""
    records = load(path)
    cells = {}  # (noise, plant, correction, perturbation) -> rows
    for rec in records:
        for row in rec["rows"]:
            cells.setdefault((rec["noise_std"], rec["plant"], rec["correction"], row["perturbation"]), []).append(row)
    corrs = [c for c in ("none", "parameters", "parameters-identify", "disturbance", "disturbance-h50",
                         "parameters (no open-loop fallback)", "parameters (stale warm start)")
             if any(k[2] == c for k in cells)]
    lines = []

    def cell_text(rows, noise):
        if noise == 0:
            r = rows[0]
            return (f"{r['steps']}" if r["reached"] else f"over 1,500 ({r['final_error']:.3f} rad)")
        k = sum(r["reached"] for r in rows)
        steps = sorted(r["steps"] for r in rows if r["reached"])
        med = f", median {np.median(steps):.0f} ({steps[0]}–{steps[-1]})" if steps else ""
        return f"{k}/{len(rows)}{med}"

    for noise in sorted({k[0] for k in cells}):
        keys = sorted({(k[1], k[3]) for k in cells if k[0] == noise}, key=lambda pk: (pk[0] != "euler", _order(pk[1])))
        present = [c for c in corrs if any(k[0] == noise and k[2] == c for k in cells)]
        head = ("steps to the goal (or the final distance after 1,500 steps)" if noise == 0
                else "seeds that reached the goal within 1,500 steps, steps to the goal")
        lines += [f"### Noise std {noise:g}: {head}", "",
                  "| plant | " + " | ".join(present) + " |", "|---|" + "---|" * len(present)]
        for plant, label in keys:
            name = (label if plant == "euler" else f"RK4 plant ({label} parameters)")
            vals = [cell_text(cells[(noise, plant, c, label)], noise) if (noise, plant, c, label) in cells else "–"
                    for c in present]
            lines.append(f"| {name} | " + " | ".join(vals) + " |")
        lines.append("")
    # estimates at noise 0 (parameters)
    est_rows = [(k, v[0]) for k, v in cells.items() if k[0] == 0 and k[2] == "parameters" and "estimate" in v[0]]
    if est_rows:
        lines += ["### Final estimates of the default subset (noise std 0, parameters)", "",
                  "| plant | " + " | ".join(PHYSICAL) + " | status |", "|---|" + "---|" * (len(PHYSICAL) + 1)]
        for k, r in sorted(est_rows, key=lambda kr: (kr[0][1] != "euler", _order(kr[0][3]))):
            name = k[3] if k[1] == "euler" else f"RK4 plant ({k[3]})"
            lines.append(f"| {name} | " + " | ".join(f"{v:.4g}" for v in r["estimate"]) + f" | {r['status']} |")
        lines.append("")
    md = "\n".join(lines)
    with open(out_md, "w") as f:
        f.write(md)
    # figure: success against model error, per correction, noise 0 and 0.1
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(14, 4.4))
    # left: noise 0, steps to the goal (a failure is an x at the cap)
    ax = axes[0]
    keys = sorted({(k[1], k[3]) for k in cells if k[0] == 0.0}, key=lambda pk: (pk[0] != "euler", _order(pk[1])))
    for j, c in enumerate(corrs):
        off = (j - (len(corrs) - 1) / 2) * 0.12
        ok = [(i + off, cells[(0.0, p_, c, lab)][0]["steps"]) for i, (p_, lab) in enumerate(keys)
              if (0.0, p_, c, lab) in cells and cells[(0.0, p_, c, lab)][0]["reached"]]
        bad = [i + off for i, (p_, lab) in enumerate(keys)
               if (0.0, p_, c, lab) in cells and not cells[(0.0, p_, c, lab)][0]["reached"]]
        line = ax.plot([a for a, _ in ok], [b for _, b in ok], "o", ms=4, label=c, color=f"C{j}")[0]
        ax.plot(bad, [1540] * len(bad), "x", color=line.get_color(), ms=6)
    ax.axhline(1500, color="k", lw=0.8, ls="--")
    ax.set_xticks(np.arange(len(keys)))
    ax.set_xticklabels([lab if p_ == "euler" else f"RK4 ({lab})" for p_, lab in keys], rotation=70, fontsize=7)
    ax.set(title="input noise std 0: MPC steps to the goal (x: not within 1,500)", ylabel="MPC steps")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    for ax, noise in zip(axes[1:], (0.1,)):
        keys = sorted({(k[1], k[3]) for k in cells if k[0] == noise}, key=lambda pk: (pk[0] != "euler", _order(pk[1])))
        labels = [lab if plant == "euler" else f"RK4 ({lab})" for plant, lab in keys]
        x = np.arange(len(keys))
        for j, c in enumerate(corrs):
            ys, lo, hi, xs = [], [], [], []
            for i, (plant, lab) in enumerate(keys):
                rows = cells.get((noise, plant, c, lab))
                if not rows:
                    continue
                k, n = sum(r["reached"] for r in rows), len(rows)
                a, b = _wilson(k, n) if n > 1 else (k / n, k / n)
                xs.append(i + (j - (len(corrs) - 1) / 2) * 0.12)
                ys.append(k / n)
                lo.append(k / n - a)
                hi.append(b - k / n)
            if xs:
                ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", ls="none", capsize=2, label=c, color=f"C{j}")
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=70, fontsize=7)
        seeds = "1 run" if noise == 0 else "20 seeds, 95 % Wilson CI"
        ax.set(title=f"input noise std {noise:g} ({seeds})", ylim=(-0.05, 1.05))
        ax.grid(alpha=0.3)
    axes[1].set_ylabel("success within N + 500 steps")
    axes[1].legend(fontsize=7)
    fig.suptitle("Acrobot swing-up with a wrong model: plant parameter scaled (model unchanged)")
    fig.tight_layout()
    fig.savefig(figure, dpi=110)
    return md


if __name__ == "__main__":
    main()
