"""Pose-graph optimisation (``vslam posegraph``; the loop closer uses the same back end):
a spanning-tree initial guess when a file has no vertices, SE-Sync's objective for comparing
solutions with certified optima, and the optimisation pipeline: chordal initialisation, then
Levenberg–Marquardt (the GTSAM calls live in ``vslam.optimize``)."""
from __future__ import annotations

import time
from collections import deque

import numpy as np

from .geometry import inv_pose


def _inv(T):
    return inv_pose(T) if T.shape == (4, 4) else np.linalg.inv(T)


def spanning_tree_guess(g) -> dict:
    """Poses by composing edges breadth-first from the first vertex (odometry when the edges
    are a chain plus loop closures). Vertices not connected to it are left at the origin."""
    adj = {k: [] for k in g.ids}
    for i, j, Z, _ in g.edges:
        adj[i].append((j, Z))
        adj[j].append((i, _inv(Z)))
    eye = np.eye(g.dim + 1)
    poses = {g.ids[0]: eye}
    queue = deque([g.ids[0]])
    while queue:
        a = queue.popleft()
        for b, Z in adj[a]:
            if b not in poses:
                poses[b] = poses[a] @ Z
                queue.append(b)
    for k in g.ids:
        poses.setdefault(k, eye)
    return poses


def initial_guess(g) -> dict:
    """The file's own vertices where it has them all, else the spanning-tree guess."""
    if all(k in g.poses for k in g.ids):
        return dict(g.poses)
    return spanning_tree_guess(g)


def sesync_objective(g, poses: dict) -> float:
    """F = Σ κ‖R_j − R_i R̃_ij‖²_F + τ‖t_j − t_i − R_i t̃_ij‖² with SE-Sync's κ, τ from each
    edge's information matrix (3D: τ = 3/tr(M_tt⁻¹), κ = 3/(2 tr(M_rr⁻¹)); 2D: τ = 2/tr(M_tt⁻¹),
    κ = I33)."""
    d = g.dim
    I = np.array([e[0] for e in g.edges])
    J = np.array([e[1] for e in g.edges])
    Z = np.stack([e[2] for e in g.edges])
    M = np.stack([e[3] for e in g.edges])
    P = {k: v for k, v in poses.items()}
    Ti = np.stack([P[k] for k in I])
    Tj = np.stack([P[k] for k in J])
    Mt = M[:, :d, :d]
    tau = d / np.trace(np.linalg.inv(Mt), axis1=1, axis2=2)
    if d == 3:
        kappa = 3.0 / (2.0 * np.trace(np.linalg.inv(M[:, 3:, 3:]), axis1=1, axis2=2))
    else:
        kappa = M[:, 2, 2]
    Ri, Rj, ti, tj = Ti[:, :d, :d], Tj[:, :d, :d], Ti[:, :d, d], Tj[:, :d, d]
    rot = ((Rj - Ri @ Z[:, :d, :d]) ** 2).sum((1, 2))
    tr = ((tj - ti - np.einsum("nij,nj->ni", Ri, Z[:, :d, d])) ** 2).sum(1)
    return float((kappa * rot + tau * tr).sum())


def solve(g, init: str = "chordal", max_iterations: int = 100) -> tuple[dict, dict]:
    """Optimise a pose graph. ``init``: "chordal" (chordal relaxation, then LM) or "file" (LM
    from the file's initial guess). Returns (poses, report)."""
    from .optimize import chordal_initialization, optimize_pose_graph
    anchor = min(g.fixed) if g.fixed else g.ids[0]
    t0 = time.perf_counter()
    if init == "chordal":
        start = chordal_initialization(g, anchor)
        # chordal solutions are anchored at the identity; keep the file's frame when it has one
        if anchor in g.poses:
            A = g.poses[anchor]
            start = {k: A @ T for k, T in start.items()}
    elif init == "file":
        start = initial_guess(g)
    else:
        raise ValueError(f"unknown initialisation {init!r}")
    t_init = time.perf_counter() - t0
    poses, info = optimize_pose_graph(g, start, anchor, max_iterations)
    wall = time.perf_counter() - t0
    report = dict(dim=g.dim, poses=len(g.ids), edges=g.n_edges, init=init,
                  initial_F=sesync_objective(g, start), F=sesync_objective(g, poses),
                  gtsam_initial_error=info["initial_error"], gtsam_error=info["final_error"],
                  iterations=info["iterations"], init_s=t_init, wall_s=wall)
    return poses, report


def run_posegraph(path, out, init: str = "chordal", max_iterations: int = 100,
                  force: bool = False) -> dict:
    """``vslam posegraph``: optimise a g2o file; write DIR/optimized.g2o, report.json and a
    top-view plot of the initial guess and the solution."""
    from pathlib import Path

    from .fileio import atomic_dir, write_json, write_text
    from .io.g2o import format_g2o, read_g2o
    from .plotting import plot_pose_graph
    g = read_g2o(path)
    poses, report = solve(g, init, max_iterations)
    report["file"] = str(path)
    guess = initial_guess(g)
    report["file_guess_F"] = sesync_objective(g, guess)
    with atomic_dir(Path(out), force) as tmp:
        write_text(tmp / "optimized.g2o", format_g2o(g, poses))
        write_json(tmp / "report.json", report)
        plot_pose_graph(tmp / "posegraph.png", g, guess, poses,
                        f"{Path(path).name}: SE-Sync F {report['file_guess_F']:.4g} (file) -> "
                        f"{report['F']:.4g} (optimised)")
    return report
