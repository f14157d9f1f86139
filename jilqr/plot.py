"""Figures of the paper (1, 2, 3, 5, 6), iteration plots and an animation, with matplotlib.

Every function takes plain arrays and returns a `matplotlib.figure.Figure`; nothing here
runs the solver.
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


def _links(X, l1=1.0, l2=0.5):
    X = np.asarray(X)
    q1, q2 = X[:, 0], X[:, 1]
    elbow = np.stack([l1 * np.sin(q1), -l1 * np.cos(q1)], -1)
    tip = elbow + np.stack([l2 * np.sin(q1 + q2), -l2 * np.cos(q1 + q2)], -1)
    return elbow, tip


def acrobot_snapshots(X, every: int = 40, l1=1.0, l2=0.5, title="Acrobot trajectory under MPC"):
    """Figure 1: the acrobot drawn every `every` steps, fading from light to dark."""
    plt = _plt()
    X = np.asarray(X)
    elbow, tip = _links(X, l1, l2)
    fig, ax = plt.subplots(figsize=(6, 6))
    idx = list(range(0, len(X), every)) + [len(X) - 1]
    for j, i in enumerate(idx):
        c = plt.cm.viridis(j / max(1, len(idx) - 1))
        ax.plot([0, elbow[i, 0], tip[i, 0]], [0, elbow[i, 1], tip[i, 1]], "-o", color=c, lw=1.5, ms=2.5, alpha=0.8)
    ax.plot(tip[:, 0], tip[:, 1], "k:", lw=0.6, label="tip path")
    ax.plot([0], [0], "ks")
    r = l1 + l2 + 0.1
    ax.set(xlim=(-r, r), ylim=(-r, r), aspect="equal", title=title, xlabel="x [m]", ylabel="y [m]")
    ax.legend(loc="lower right")
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, len(X) - 1))
    fig.colorbar(sm, ax=ax, label="MPC step", shrink=0.8)
    return fig


def states(X, dt, title="Positions and velocities", labels=("q1", "q2", "dq1", "dq2")):
    """Figure 2: positions (top) and velocities (bottom) against time."""
    plt = _plt()
    X = np.asarray(X)
    t = np.arange(len(X)) * dt
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    n = X.shape[1]
    half = n // 2
    for j in range(half):
        a.plot(t, X[:, j], label=labels[j])
    for j in range(half, n):
        b.plot(t, X[:, j], label=labels[j])
    a.axhline(np.pi, color="gray", ls=":", lw=0.8)
    a.set(ylabel="position [rad]", title=title)
    b.set(ylabel="velocity [rad/s]", xlabel="time [s]")
    a.legend(), b.legend()
    fig.tight_layout()
    return fig


def inputs(U, dt, title="Input at the actuated joint", label="tau2"):
    """Figure 3: the applied input against time."""
    plt = _plt()
    U = np.asarray(U).reshape(len(U), -1)
    t = np.arange(len(U)) * dt
    fig, ax = plt.subplots(figsize=(8, 3))
    for j in range(U.shape[1]):
        ax.plot(t, U[:, j], lw=0.9, label=label if U.shape[1] == 1 else f"u{j}")
    ax.set(xlabel="time [s]", ylabel="torque [N m]", title=title)
    ax.legend()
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
    ax.annotate(f"first solve: {int(iters[0])}", (0, iters[0]), xytext=(40, iters[0] * 0.7))
    fig.tight_layout()
    return fig


def state_difference(X, X_ref, dt, title="Difference to the noiseless trajectory"):
    """Figure 6: X - X_ref over their common length."""
    plt = _plt()
    X, X_ref = np.asarray(X), np.asarray(X_ref)
    L = min(len(X), len(X_ref))
    d = X[:L] - X_ref[:L]
    t = np.arange(L) * dt
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for j, lab in enumerate(("q1", "q2", "dq1", "dq2")[: d.shape[1]]):
        ax.plot(t, d[:, j], label=lab, lw=0.9)
    ax.set(xlabel="time [s]", ylabel="difference", title=title)
    ax.legend()
    fig.tight_layout()
    return fig


def animate(X, path, dt, every: int = 10, l1=1.0, l2=0.5, fps=20):
    """Write a GIF of the acrobot to `path` (one frame every `every` steps)."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    X = np.asarray(X)
    elbow, tip = _links(X, l1, l2)
    fig, ax = plt.subplots(figsize=(4, 4))
    r = l1 + l2 + 0.1
    ax.set(xlim=(-r, r), ylim=(-r, r), aspect="equal")
    (line,) = ax.plot([], [], "-o", lw=2)
    text = ax.text(-r + 0.05, r - 0.2, "")
    frames = list(range(0, len(X), every)) + [len(X) - 1]

    def draw(i):
        line.set_data([0, elbow[i, 0], tip[i, 0]], [0, elbow[i, 1], tip[i, 1]])
        text.set_text(f"t = {i * dt:.2f} s")
        return line, text

    anim = FuncAnimation(fig, draw, frames=frames, blit=True)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path


def noisy_run(X, U, dt, X_ref=None, U_ref=None, title="Closed loop with input noise"):
    """Figure 5: positions, velocities and the applied input of a noisy closed loop, with
    the noiseless run (X_ref, U_ref) dashed when given."""
    plt = _plt()
    X, U = np.asarray(X), np.asarray(U).reshape(len(U), -1)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    n = X.shape[1]
    labels = ("q1", "q2", "dq1", "dq2") if n == 4 else tuple(f"x{j}" for j in range(n))
    for panel, cols in ((0, range(n // 2)), (1, range(n // 2, n))):
        for j in cols:
            (line,) = axes[panel].plot(np.arange(len(X)) * dt, X[:, j], lw=0.9, label=labels[j])
            if X_ref is not None:
                X_ref = np.asarray(X_ref)
                axes[panel].plot(np.arange(len(X_ref)) * dt, X_ref[:, j], "--", lw=0.8, color=line.get_color(),
                                 alpha=0.7)
    axes[2].plot(np.arange(len(U)) * dt, U[:, 0], lw=0.6, label="tau2 (noisy)")
    if U_ref is not None:
        U_ref = np.asarray(U_ref).reshape(len(U_ref), -1)
        axes[2].plot(np.arange(len(U_ref)) * dt, U_ref[:, 0], "k--", lw=0.8, label="noiseless")
    axes[0].axhline(np.pi, color="gray", ls=":", lw=0.8)
    axes[0].set(ylabel="position [rad]", title=title + ("  (dashed: noiseless)" if X_ref is not None else ""))
    axes[1].set(ylabel="velocity [rad/s]")
    axes[2].set(ylabel="torque [N m]", xlabel="time [s]")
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
    ax.set(xlabel="input noise std [N m]", ylabel="success rate", ylim=(-0.03, 1.03), title=title)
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
