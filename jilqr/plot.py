"""Figures of the paper (1, 2, 3, 5, 6) for any system, iteration plots and an animation,
with matplotlib.

Every function takes plain arrays and returns a `matplotlib.figure.Figure` (`animate`
writes a file); nothing here runs the solver. Labels, goals and drawings come from the
caller or from a `jilqr.systems.System` passed as ``system=``: its `state_labels`,
`input_labels`, `x_goal` and `draw(ax, x, params, *, alpha, color)`. Without one, states
are labelled ``x0, x1, ...`` and inputs ``u0, u1, ...``.
"""

from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib

    # "inline" is how matplotlib >= 3.9 names the notebook backend after %matplotlib inline
    if matplotlib.get_backend().lower() not in ("agg", "inline", "module://matplotlib_inline.backend_inline"):
        try:
            matplotlib.use("Agg")
        except Exception:  # pragma: no cover - an interactive backend already in use
            pass
    import matplotlib.pyplot as plt

    return plt


def _labels(labels, n: int, prefix: str, system_labels=None) -> tuple:
    if labels is None:
        labels = system_labels
    if labels is None:
        return tuple(f"{prefix}{j}" for j in range(n))
    if isinstance(labels, str):
        labels = (labels,)
    labels = tuple(labels)
    if len(labels) < n:
        raise ValueError(f"got {len(labels)} labels for {n} columns: {labels}")
    return labels


def _state_panels(n: int, split):
    """Column groups: the first half (configuration) above the second half (its rates)
    when n is even, else one panel."""
    if split is None:
        split = n % 2 == 0 and n > 1
    return (range(n // 2), range(n // 2, n)) if split else (range(n),)


def _goal(goal, system, n):
    if goal is None and system is not None:
        goal = system.x_goal
    if goal is None:
        return None
    goal = np.asarray(goal, float).ravel()
    if goal.shape != (n,):
        raise ValueError(f"goal must have {n} entries, got shape {goal.shape}")
    return goal


def _default_params(system, params):
    return system.default_params() if params is None else params


def _frames(length: int, every: int) -> list:
    idx = list(range(0, length, max(1, int(every))))
    if idx[-1] != length - 1:
        idx.append(length - 1)
    return idx


def snapshots(system, X, params=None, every: int | None = None, title: str | None = None):
    """Figure 1 for any system: ``system.draw`` every `every` steps (default: about 30
    snapshots), fading from light to dark along the viridis map; `params` default to
    ``system.default_params()`` (they give the geometry, e.g. link lengths)."""
    plt = _plt()
    X = np.asarray(X)
    params = _default_params(system, params)
    every = max(1, len(X) // 30) if every is None else every
    fig, ax = plt.subplots(figsize=(6, 6))
    idx = _frames(len(X), every)
    for j, i in enumerate(idx):
        system.draw(ax, X[i], params, alpha=0.8, color=plt.cm.viridis(j / max(1, len(idx) - 1)))
    ax.relim()
    ax.autoscale_view()
    ax.margins(0.08)
    ax.set(aspect="equal", title=title or f"{system.name} under MPC", xlabel="x [m]", ylabel="y [m]")
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, len(X) - 1))
    fig.colorbar(sm, ax=ax, label="MPC step", shrink=0.8)
    fig.tight_layout()
    return fig


def acrobot_snapshots(X, every: int = 40, l1=1.0, l2=0.5, title="Acrobot trajectory under MPC"):
    """Figure 1 of the paper: `snapshots` of the acrobot with links l1, l2 (kept for the
    notebooks; a thin wrapper)."""
    from .systems import acrobot

    p = acrobot.default_params()
    p = p._replace(model=p.model._replace(l1=p.model.l1 * 0 + l1, l2=p.model.l2 * 0 + l2))
    return snapshots(acrobot.SYSTEM, X, p, every=every, title=title)


def _goal_levels(goal_j, values, is_angle):
    """The goal of one state, and for an angle its copies 2 pi k apart within the data."""
    if not is_angle:
        return [goal_j]
    finite = values[np.isfinite(values)]
    lo, hi = (finite.min(), finite.max()) if finite.size else (goal_j, goal_j)
    ks = range(int(np.floor((lo - goal_j) / (2 * np.pi) + 0.5)), int(np.ceil((hi - goal_j) / (2 * np.pi) - 0.5)) + 1)
    return sorted({goal_j, *(goal_j + 2 * np.pi * k for k in ks)})


def states(X, dt, title="States", labels=None, goal=None, *, system=None, split=None, angle_indices=None):
    """Figure 2: the states against time, the first half (positions) above the second half
    (velocities) when n is even (`split`), with the goal `goal` (default: ``system.x_goal``)
    dotted in each state's colour; for angles (`angle_indices`, default
    ``system.angle_indices``) also the goal's copies 2 pi k away that the data reach."""
    plt = _plt()
    X = np.asarray(X)
    n = X.shape[1]
    labels = _labels(labels, n, "x", getattr(system, "state_labels", None))
    goal = _goal(goal, system, n)
    angles = set(getattr(system, "angle_indices", ()) if angle_indices is None else angle_indices)
    t = np.arange(len(X)) * dt
    panels = _state_panels(n, split)
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.75 * len(panels) + 0.5), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, cols in zip(axes, panels):
        for j in cols:
            (line,) = ax.plot(t, X[:, j], label=labels[j])
            if goal is not None:
                for level in _goal_levels(goal[j], X[:, j], j in angles):
                    ax.axhline(level, color=line.get_color(), ls=":", lw=0.8)
        ax.legend(loc="upper right")
    axes[0].set(title=title + ("  (dotted: goal)" if goal is not None else ""))
    if len(panels) == 2:
        axes[0].set(ylabel="positions")
        axes[1].set(ylabel="velocities")
    else:
        axes[0].set(ylabel="state")
    axes[-1].set(xlabel="time [s]")
    fig.tight_layout()
    return fig


def inputs(U, dt, title="Inputs", labels=None, *, system=None, label=None):
    """Figure 3: the applied inputs against time, labelled by `labels` (default:
    ``system.input_labels``; `label` is the old one-input spelling)."""
    plt = _plt()
    U = np.asarray(U).reshape(len(U), -1)
    labels = _labels(labels if labels is not None else label, U.shape[1], "u", getattr(system, "input_labels", None))
    t = np.arange(len(U)) * dt
    fig, ax = plt.subplots(figsize=(8, 3))
    for j in range(U.shape[1]):
        ax.plot(t, U[:, j], lw=0.9, label=labels[j])
    ax.set(xlabel="time [s]", ylabel="input", title=title)
    ax.legend(loc="upper right")
    fig.tight_layout()
    return fig


def iterations(iters, title="iLQR iterations per MPC step"):
    """iLQR iterations of every MPC step (log scale: the first, cold solve dominates)."""
    plt = _plt()
    iters = np.asarray(iters)
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.step(np.arange(len(iters)), iters, where="mid", lw=0.9)
    ax.set_yscale("log")
    ax.set(xlabel="MPC step", ylabel="iterations", title=title)
    if len(iters):
        ax.annotate(f"first solve: {int(iters[0])}", (0, iters[0]), xytext=(min(40, len(iters)), iters[0] * 0.7))
    fig.tight_layout()
    return fig


def state_difference(X, X_ref, dt, title="Difference to the noiseless trajectory", labels=None, *, system=None):
    """Figure 6: X - X_ref over their common length."""
    plt = _plt()
    X, X_ref = np.asarray(X), np.asarray(X_ref)
    L = min(len(X), len(X_ref))
    d = X[:L] - X_ref[:L]
    labels = _labels(labels, d.shape[1], "x", getattr(system, "state_labels", None))
    t = np.arange(L) * dt
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for j in range(d.shape[1]):
        ax.plot(t, d[:, j], label=labels[j], lw=0.9)
    ax.set(xlabel="time [s]", ylabel="difference", title=title)
    ax.legend(loc="upper right")
    fig.tight_layout()
    return fig


def animate(X, path, dt, every: int = 10, *, system, params=None, fps=20):
    """Write a GIF of ``system.draw`` along X to `path` (one frame every `every` steps),
    on fixed limits that hold the whole trajectory."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    X = np.asarray(X)
    params = _default_params(system, params)
    frames = _frames(len(X), every)
    fig, ax = plt.subplots(figsize=(4, 4))
    # Limits: draw every frame once, read the data limits, clear.
    drawn = [a for i in frames for a in system.draw(ax, X[i], params, alpha=1.0)]
    ax.relim()
    ax.autoscale_view()
    ax.margins(0.08)
    xlim, ylim = ax.get_xlim(), ax.get_ylim()
    for a in drawn:
        a.remove()
    ax.set(xlim=xlim, ylim=ylim, aspect="equal")
    ax.set_autoscale_on(False)
    text = ax.text(0.03, 0.95, "", transform=ax.transAxes, va="top")
    current = []

    def draw(i):
        while current:
            current.pop().remove()
        current.extend(system.draw(ax, X[i], params, alpha=1.0))
        text.set_text(f"t = {i * dt:.2f} s")
        return [*current, text]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path


def noisy_run(X, U, dt, X_ref=None, U_ref=None, title="Closed loop with input noise", labels=None,
              input_labels=None, *, system=None, split=None):
    """Figure 5: the states (positions above velocities when n is even) and the applied
    inputs of a noisy closed loop, with the noiseless run (X_ref, U_ref) dashed when given."""
    plt = _plt()
    X, U = np.asarray(X), np.asarray(U).reshape(len(U), -1)
    n, m = X.shape[1], U.shape[1]
    labels = _labels(labels, n, "x", getattr(system, "state_labels", None))
    input_labels = _labels(input_labels, m, "u", getattr(system, "input_labels", None))
    panels = _state_panels(n, split)
    fig, axes = plt.subplots(len(panels) + 1, 1, figsize=(8, 2.5 * (len(panels) + 1)), sharex=True)
    X_ref = None if X_ref is None else np.asarray(X_ref)
    for ax, cols in zip(axes, panels):
        for j in cols:
            (line,) = ax.plot(np.arange(len(X)) * dt, X[:, j], lw=0.9, label=labels[j])
            if X_ref is not None:
                ax.plot(np.arange(len(X_ref)) * dt, X_ref[:, j], "--", lw=0.8, color=line.get_color(), alpha=0.7)
    U_ref = None if U_ref is None else np.asarray(U_ref).reshape(len(U_ref), -1)
    for j in range(m):
        (line,) = axes[-1].plot(np.arange(len(U)) * dt, U[:, j], lw=0.6, label=f"{input_labels[j]} (noisy)")
        if U_ref is not None:
            axes[-1].plot(np.arange(len(U_ref)) * dt, U_ref[:, j], "--", lw=0.8, color=line.get_color(),
                          label=f"{input_labels[j]} noiseless")
    axes[0].set(title=title + ("  (dashed: noiseless)" if X_ref is not None else ""))
    if len(panels) == 2:
        axes[0].set(ylabel="positions")
        axes[1].set(ylabel="velocities")
    else:
        axes[0].set(ylabel="state")
    axes[-1].set(ylabel="input", xlabel="time [s]")
    for a in axes:
        a.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def success_rate(noise_stds, rates, low, high, labels=None, title="Success rate against input noise"):
    """Success rate against noise std with confidence intervals as error bars.
    `rates`, `low`, `high`: (K,) or (I, K), one row per label (initial guess)."""
    plt = _plt()
    noise_stds = np.asarray(noise_stds, float)
    rates, low, high = (np.atleast_2d(np.asarray(a, float)) for a in (rates, low, high))
    labels = labels or [None] * len(rates)
    fig, ax = plt.subplots(figsize=(6, 4))
    for r, lo, hi, lab in zip(rates, low, high, labels):
        yerr = np.maximum(0, [r - lo, hi - r])  # round-off can put a bound a hair past r
        ax.errorbar(noise_stds, r, yerr=yerr, marker="o", capsize=4, label=lab)
    ax.set(xlabel="input noise std", ylabel="success rate", ylim=(-0.03, 1.03), title=title)
    ax.grid(alpha=0.3)
    if any(lab is not None for lab in labels):
        ax.legend()
    fig.tight_layout()
    return fig


def steps_histogram(steps, title="MPC steps to goal", bins=30):
    """Histogram of steps to goal; `steps` is one array or a dict label -> array."""
    plt = _plt()
    groups = steps if isinstance(steps, dict) else {None: steps}
    fig, ax = plt.subplots(figsize=(6, 4))
    data = [np.asarray(v) for v in groups.values()]
    nonempty = [d for d in data if d.size]
    edges = np.histogram_bin_edges(np.concatenate(nonempty), bins=bins) if nonempty else bins
    style = dict(alpha=0.6) if len(groups) <= 2 else dict(histtype="step", lw=1.6)  # outlines stay readable
    for label, d in zip(groups, data):
        if d.size:
            ax.hist(d, bins=edges, label=f"{label} (n={d.size})" if label is not None else None, **style)
    ax.set(xlabel="MPC steps to goal", ylabel="seeds", title=title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def against_perturbation(labels, series: dict, *, low: dict | None = None, high: dict | None = None,
                         ylabel: str = "success rate", title: str = "Against plant perturbation"):
    """One line per series (e.g. correction and noise std) over categorical plant
    perturbations `labels`; `series`, `low`, `high`: name -> values, one per label (NaN for
    none). With `low` and `high`, error bars (e.g. Wilson intervals)."""
    plt = _plt()
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * len(labels) + 2), 4))
    for j, (name, values) in enumerate(series.items()):
        v = np.asarray(values, float)
        offset = (j - (len(series) - 1) / 2) * 0.08
        if low is not None and high is not None:
            lo, hi = np.asarray(low[name], float), np.asarray(high[name], float)
            ax.errorbar(x + offset, v, yerr=np.maximum(0, [v - lo, hi - v]), marker="o", capsize=3, lw=1,
                        label=name)
        else:
            ax.plot(x + offset, v, marker="o", lw=1, label=name)
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=8)
    ax.set(ylabel=ylabel, title=title)
    if ylabel == "success rate":
        ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
