"""Plots shared by the commands (matplotlib, Agg backend, written atomically)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .fileio import save_figure  # noqa: E402


def top_view_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two axes along which a trajectory spreads most (its 'top view')."""
    spread = positions.max(0) - positions.min(0) if len(positions) else np.ones(3)
    a, b = sorted(np.argsort(spread)[-2:])
    return int(a), int(b)


def plot_trajectory_errors(path, ref: np.ndarray, est: np.ndarray, errors: np.ndarray,
                           distances: np.ndarray, title: str, unit: str = "m") -> None:
    a, b = top_view_axes(ref)
    names = "xyz"
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 5))
    ax0.plot(ref[:, a], ref[:, b], "--", color="0.4", lw=1.2, label="reference")
    sc = ax0.scatter(est[:, a], est[:, b], c=errors, s=6, cmap="viridis", label="estimate")
    fig.colorbar(sc, ax=ax0, label=f"error [{unit}]")
    ax0.set_xlabel(f"{names[a]} [m]")
    ax0.set_ylabel(f"{names[b]} [m]")
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.legend(loc="best")
    ax0.set_title(title)
    ax1.plot(distances, errors, lw=1)
    ax1.set_xlabel("distance along the reference path [m]")
    ax1.set_ylabel(f"error [{unit}]")
    ax1.grid(alpha=0.3)
    ax1.set_title("error along the path")
    save_figure(fig, path)
    plt.close(fig)


def plot_pose_graph(path, g, initial: dict, final: dict, title: str) -> None:
    """Top view of a pose graph: initial guess and optimised poses, loop edges in grey."""
    d = g.dim
    P0 = np.array([initial[k][:d, d] for k in g.ids])
    P1 = np.array([final[k][:d, d] for k in g.ids])
    a, b = (0, 1) if d == 2 else top_view_axes(P1)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    index = {k: n for n, k in enumerate(g.ids)}
    for ax, P, name in ((axes[0], P0, "initial guess"), (axes[1], P1, "optimised")):
        loops = [(index[i], index[j]) for i, j, _, _ in g.edges if abs(index[i] - index[j]) > 1]
        if loops:
            seg = np.array([[P[i, [a, b]], P[j, [a, b]]] for i, j in loops[:5000]])
            from matplotlib.collections import LineCollection
            ax.add_collection(LineCollection(seg, colors="0.8", linewidths=0.3))
        ax.plot(P[:, a], P[:, b], "-", color="tab:blue", lw=0.6)
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("xyz"[a])
        ax.set_ylabel("xyz"[b])
    fig.suptitle(title)
    save_figure(fig, path)
