"""Report on a sweep directory as it stands: the finished batches of `jilqr sweep --out DIR`,
whether or not the sweep is complete (a running or interrupted sweep keeps its finished
batches; rerunning the same command resumes it). Success rate per noise std with its
95 % Wilson interval, steps to goal, warm iterations, wall time, and a histogram of the
steps to goal.

    .venv/bin/python benchmarks/studies/sweep_report.py DIR [--out benchmarks/studies/results/sweep/seeds1000_report]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir")
    ap.add_argument("--out", default=None, help="where to write report.json / report.md / steps_histogram.png")
    a = ap.parse_args(argv)
    import jilqr

    with open(os.path.join(a.dir, "manifest.json")) as f:
        manifest = json.load(f)
    plan = manifest["args"]["plan"]
    files = sorted(glob.glob(os.path.join(a.dir, "batch_*.npz")))
    if not files:
        raise SystemExit(f"no finished batches in {a.dir}")
    cols = {}
    walls = []
    for path in files:
        z = np.load(path)
        walls.append(float(z["wall_s"]))
        for k in z.files:
            if k != "wall_s":
                cols.setdefault(k, []).append(np.asarray(z[k]))
    cols = {k: np.concatenate(v) for k, v in cols.items()}
    # batches written by jilqr 0.1 name the warm maximum peak_iterations
    warm_max = "max_warm_iterations" if "max_warm_iterations" in cols else "peak_iterations"
    n_planned = len(plan["noise_stds"]) * len(plan["inits"]) * len(plan["seeds"])
    rows = []
    for k, std in enumerate(plan["noise_stds"]):
        sel = cols["noise_index"] == k
        n = int(sel.sum())
        if n == 0:
            continue
        reached = cols["reached"][sel].astype(bool)
        steps = cols["steps"][sel][reached]
        lo, hi = jilqr.sweep.wilson_interval(int(reached.sum()), n)
        rows.append({"noise_std": std, "seeds_done": n, "reached": int(reached.sum()),
                     "success_rate": float(reached.mean()), "ci95_low": float(lo), "ci95_high": float(hi),
                     "steps_median": float(np.median(steps)) if steps.size else None,
                     "steps_mean": float(steps.mean()) if steps.size else None,
                     "steps_min": int(steps.min()) if steps.size else None,
                     "steps_max": int(steps.max()) if steps.size else None,
                     "mean_warm_iterations": float(np.nanmean(cols["mean_iterations"][sel])),
                     "peak_warm_iterations": int(cols[warm_max][sel].max()),
                     "failed_seeds": [int(s) for s in cols["seed"][sel][~reached]]})
    report = {"dir": a.dir, "batches_done": len(files), "tasks_done": int(cols["seed"].size),
              "tasks_planned": n_planned, "batch": plan["batch"], "wall_s_sum": float(np.sum(walls)),
              "wall_s_per_batch_median": float(np.median(walls)), "rows": rows,
              "seeds_done": sorted(int(s) for s in np.unique(cols["seed"]))[:3] + ["..."]}
    lines = [f"{report['tasks_done']} of {n_planned} runs done ({len(files)} batches of {plan['batch']}, "
             f"{report['wall_s_sum']:.0f} s of batch wall time, median {report['wall_s_per_batch_median']:.0f} s "
             f"per batch)", "",
             "| noise std | runs | reached | success rate [95 % Wilson CI] | steps to goal: median (min-max), mean "
             "| warm iterations/step: mean, peak | failed seeds |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        steps = (f"{r['steps_median']:.0f} ({r['steps_min']}-{r['steps_max']}), {r['steps_mean']:.1f}"
                 if r["steps_median"] is not None else "-")
        lines.append(f"| {r['noise_std']:g} | {r['seeds_done']} | {r['reached']} | {r['success_rate']:.3f} "
                     f"[{r['ci95_low']:.3f}, {r['ci95_high']:.3f}] | {steps} | {r['mean_warm_iterations']:.2f}, "
                     f"{r['peak_warm_iterations']} | {', '.join(map(str, r['failed_seeds'])) or 'none'} |")
    md = "\n".join(lines)
    print(md)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "report.json"), "w") as f:
            json.dump(report, f, indent=1)
        with open(os.path.join(a.out, "report.md"), "w") as f:
            f.write(md + "\n")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        for r, k in zip(rows, range(len(rows))):
            sel = (cols["noise_index"] == plan["noise_stds"].index(r["noise_std"])) & cols["reached"].astype(bool)
            ax.hist(cols["steps"][sel], bins=40, alpha=0.7,
                    label=f"noise std {r['noise_std']:g} ({r['seeds_done']} runs)")
        ax.set_xlabel("MPC steps to goal")
        ax.set_ylabel("runs")
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(a.out, "steps_histogram.png"), dpi=110)
        print("wrote", a.out)
    return report


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
