"""Topological maps of a mapped route: a node every ``spacing`` metres of arc length along the
mapping run's trajectory, and a node label for every frame of every run in that map's frame.

Labelling rule (written into topomap.json): a frame's position is projected onto the route
polyline, considering only route stretches whose heading agrees with the camera's (viewing
directions within 90°, in the ground plane), so a frame facing the other way on the same spot
is not taken for a match; its node is the one nearest in route distance to the projection. A
frame farther than ``max_offset`` from the route, or lost, gets no label. Projecting onto the
route makes labels insensitive to sideways offsets between laps.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vslam.errors import VslamError

FORMAT, VERSION = "gen-slam-topomap", 1
RULE = ("project the frame onto the route where the route heading agrees with the camera's "
        "(within 90 degrees in the ground plane); node = nearest node by route distance; "
        "no label when lost or farther than max_offset_m from the route")


class TopomapError(VslamError):
    """Bad input to topomap (empty trajectory, wrong map, bad spacing, ...)."""


@dataclass
class Run:
    name: str
    map_id: str | None
    frames: list  # (frame index, timestamp, pose 4×4 or None)


def _ground(v, up):
    """Components of direction vectors ``v`` in the plane orthogonal to ``up``, unit length."""
    g = v - np.outer(v @ up, up)
    n = np.linalg.norm(g, axis=1, keepdims=True)
    return g / np.maximum(n, 1e-12)


def read_run(run_dir) -> Run:
    """A ``vslam map`` or ``vslam relocalize`` output folder."""
    from vslam.io.trajectory import read_tum
    d = Path(run_dir)
    traj_file = d / "trajectory.tum"
    if not traj_file.is_file():
        raise TopomapError(f"{d}: no trajectory.tum (not a vslam map/relocalize folder)")
    traj = read_tum(traj_file) if traj_file.stat().st_size else None
    stamps = {} if traj is None else {round(float(t), 6): P for t, P in
                                      zip(traj.timestamps, traj.poses)}
    status = d / "status.json" if (d / "status.json").is_file() else d / "stats.json"
    if not status.is_file():
        raise TopomapError(f"{d}: no status.json or stats.json")
    meta = json.loads(status.read_text())
    rows = meta.get("frames", [])
    map_id = meta.get("summary", {}).get("map_id")
    frames = []
    for r in sorted(rows, key=lambda r: r["frame"]):
        P = stamps.get(round(float(r["timestamp"]), 6))
        lost = r.get("lost", r.get("state") == "lost")
        frames.append((int(r["frame"]), float(r["timestamp"]), None if lost else P))
    return Run(d.name, map_id, frames)


def build_nodes(poses: np.ndarray, spacing: float, up=np.array([0.0, -1.0, 0.0])) -> dict:
    """Nodes along a trajectory (N×4×4). The route is cut where it first comes back to its
    start facing the same way (then it is closed and wraps around)."""
    if not spacing > 0:
        raise TopomapError(f"spacing must be positive (got {spacing})")
    if len(poses) < 2:
        raise TopomapError("trajectory too short: need at least two poses")
    P = poses[:, :3, 3]
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < spacing:
        raise TopomapError(f"trajectory too short: {s[-1]:.2f} m of route for a "
                           f"{spacing:g} m spacing")
    view = _ground(poses[:, :3, 2], up)
    closed, end = False, len(P) - 1
    back = np.flatnonzero((s > 4 * spacing) & (np.linalg.norm(P - P[0], axis=1) < spacing / 2)
                          & (view @ view[0] > 0.7))
    if back.size:
        # the closest approach in the first return
        first = back[0]
        run_end = first
        while run_end + 1 < len(P) and run_end + 1 in set(back.tolist()):
            run_end += 1
        end = first + int(np.argmin(np.linalg.norm(P[first:run_end + 1] - P[0], axis=1)))
        closed = True
    length = s[end] + (np.linalg.norm(P[end] - P[0]) if closed else 0.0)
    n = max(1, int(round(length / spacing))) if closed else int(np.floor(s[end] / spacing)) + 1
    step = length / n if closed else spacing  # a closed route gets evenly spaced nodes
    node_s = np.arange(n) * step
    pos = np.stack([np.interp(node_s, s[:end + 1], P[:end + 1, k]) for k in range(3)], 1)
    idx = np.clip(np.searchsorted(s[:end + 1], node_s), 0, end)
    head = view[idx]
    nodes = []
    for i in range(n):
        nb = [j for j in (i - 1, i + 1) if 0 <= j < n]
        if closed and n > 2:
            nb = [(i - 1) % n, (i + 1) % n]
        nodes.append(dict(id=i, position=pos[i].tolist(), heading=head[i].tolist(),
                          route_distance=float(node_s[i]), neighbours=sorted(set(nb))))
    return dict(nodes=nodes, closed=closed, route_length_m=float(length), spacing_m=spacing,
                step_m=float(step), route=P[:end + 1].tolist(), route_s=s[:end + 1].tolist(),
                route_view=view[:end + 1].tolist(), up=up.tolist())


def label(topo: dict, poses: np.ndarray, max_offset: float = 2.0):
    """(node id or -1, distance to the node) for each pose."""
    R = np.asarray(topo["route"])
    S = np.asarray(topo["route_s"])
    V = np.asarray(topo["route_view"])
    up = np.asarray(topo["up"])
    nodes = topo["nodes"]
    n, step, length = len(nodes), topo["step_m"], topo["route_length_m"]
    if topo["closed"]:  # close the polyline
        R = np.vstack([R, R[:1]])
        S = np.append(S, length)
        V = np.vstack([V, V[:1]])
    A, B = R[:-1], R[1:]
    AB = B - A
    L2 = np.maximum((AB * AB).sum(1), 1e-12)
    seg_view = V[:-1]
    npos = np.array([nd["position"] for nd in nodes])
    out_node = np.full(len(poses), -1)
    out_dist = np.full(len(poses), np.nan)
    view = _ground(poses[:, :3, 2], up)
    for k, T in enumerate(poses):
        p = T[:3, 3]
        t = np.clip(((p - A) * AB).sum(1) / L2, 0, 1)
        q = A + t[:, None] * AB
        d = np.linalg.norm(q - p, axis=1)
        d = np.where(seg_view @ view[k] > 0.0, d, np.inf)  # heading must agree
        j = int(np.argmin(d))
        if not np.isfinite(d[j]) or d[j] > max_offset:
            continue
        sk = S[j] + t[j] * (S[j + 1] - S[j])
        i = int(np.round(sk / step))
        i = i % n if topo["closed"] else min(max(i, 0), n - 1)
        out_node[k] = i
        out_dist[k] = float(np.linalg.norm(npos[i] - p))
    return out_node, out_dist


def build_topomap(map_path, runs, out, spacing: float = 1.5, max_offset: float = 2.0,
                  force: bool = False) -> dict:
    from vslam.fileio import atomic_dir, write_json, write_text
    from vslam.io.mapfile import load_map
    md = load_map(map_path)
    map_dir = Path(map_path).parent
    run_dirs = [Path(r) for r in runs]
    if map_dir not in run_dirs and (map_dir / "trajectory.tum").is_file():
        run_dirs = [map_dir] + run_dirs
    all_runs = [read_run(r) for r in run_dirs]
    for r in all_runs:
        if r.map_id is not None and r.map_id != md.map_id:
            raise TopomapError(f"run {r.name}: in the frame of map {r.map_id}, not of "
                               f"{Path(map_path).name} ({md.map_id})")
        if r.map_id is None:
            raise TopomapError(f"run {r.name}: no map id recorded (not from this toolkit's "
                               f"vslam map/relocalize)")
    mapping = next((r for r in all_runs if Path(run_dirs[all_runs.index(r)]) == map_dir), None)
    if mapping is not None:
        poses = np.array([P for _, _, P in mapping.frames if P is not None])
    else:  # only the map: its keyframes are the route
        poses = md.arrays["kf_pose"]
    if len(poses) == 0:
        raise TopomapError("the mapping run's trajectory is empty")
    topo = build_nodes(poses, spacing)
    rows, per_node = [], np.zeros(len(topo["nodes"]), int)
    run_stats = {}
    for r in all_runs:
        have = [(f, t, P) for f, t, P in r.frames if P is not None]
        node = np.full(len(r.frames), -1)
        dist = np.full(len(r.frames), np.nan)
        if have:
            nn, dd = label(topo, np.array([P for _, _, P in have]), max_offset)
            where = {f: k for k, (f, _, _) in enumerate(have)}
            for i, (f, _, _) in enumerate(r.frames):
                if f in where:
                    node[i], dist[i] = nn[where[f]], dd[where[f]]
        for (f, t, P), nd, ds in zip(r.frames, node, dist):
            rows.append(f"{r.name},{f},{t:.6f},{'' if nd < 0 else nd},"
                        f"{'' if nd < 0 else f'{ds:.4f}'}\n")
            if nd >= 0:
                per_node[nd] += 1
        run_stats[r.name] = dict(frames=len(r.frames), labelled=int((node >= 0).sum()),
                                 lost=sum(P is None for _, _, P in r.frames))
    doc = dict(format=FORMAT, version=VERSION, map_id=md.map_id, map=str(map_path),
               spacing_m=spacing, step_m=topo["step_m"], closed=topo["closed"],
               route_length_m=topo["route_length_m"], labelling=RULE,
               max_offset_m=max_offset, nodes=topo["nodes"],
               frames_per_node=per_node.tolist(), runs=run_stats,
               route=dict(positions=topo["route"], distance=topo["route_s"],
                          view=topo["route_view"], up=topo["up"]))
    with atomic_dir(Path(out), force) as tmp:
        write_json(tmp / "topomap.json", doc)
        write_text(tmp / "labels.csv", "run,frame,timestamp,node,distance_m\n" + "".join(rows))
        _plot(tmp / "topomap.png", topo, all_runs)
    return doc


def load_topomap(path) -> dict:
    p = Path(path)
    p = p / "topomap.json" if p.is_dir() else p
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise TopomapError(f"{p}: cannot read a topomap ({e})") from None
    if doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise TopomapError(f"{p}: not a {FORMAT} v{VERSION} file")
    return doc


def topo_from_doc(doc: dict) -> dict:
    """The labelling inputs of a saved topomap (to label new poses with ``label``)."""
    r = doc["route"]
    return dict(nodes=doc["nodes"], closed=doc["closed"], step_m=doc["step_m"],
                route_length_m=doc["route_length_m"], route=r["positions"],
                route_s=r["distance"], route_view=r["view"], up=r["up"])


def _plot(path, topo, runs):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vslam.fileio import save_figure
    from vslam.plotting import top_view_axes
    R = np.asarray(topo["route"])
    a, b = top_view_axes(R)
    fig, ax = plt.subplots(figsize=(8, 7))
    for r in runs:
        P = np.array([T[:3, 3] for _, _, T in r.frames if T is not None])
        if len(P):
            ax.plot(P[:, a], P[:, b], "-", color="tab:red", lw=0.8, alpha=0.6)
    npos = np.array([n["position"] for n in topo["nodes"]])
    ax.scatter(npos[:, a], npos[:, b], s=60, color="tab:green", zorder=3, edgecolor="k")
    for n in topo["nodes"]:
        ax.annotate(str(n["id"]), (n["position"][a], n["position"][b]), fontsize=7,
                    xytext=(4, 4), textcoords="offset points")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"topological map: {len(topo['nodes'])} nodes every {topo['step_m']:.2f} m "
                 f"({'closed' if topo['closed'] else 'open'} route); metric paths in red")
    ax.set_xlabel("xyz"[a] + " [m]")
    ax.set_ylabel("xyz"[b] + " [m]")
    save_figure(fig, path)
    plt.close(fig)
