"""Trajectories in memory (timestamps + 4×4 poses) and the TUM, KITTI and EuRoC file formats.

- TUM: ``t tx ty tz qx qy qz qw`` per line, ``#`` comments.
- KITTI: 12 numbers per line (row-major 3×4 [R|t]); no timestamps (frame index, or a times file).
- EuRoC: csv ``timestamp_ns, px, py, pz, qw, qx, qy, qz[, ...]`` (ground-truth estimate layout).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import TrajectoryError
from ..fileio import write_text
from ..geometry import matrix_to_quat_xyzw, orthonormalize, poses_from_tq

FORMATS = ("tum", "kitti", "euroc")


@dataclass
class Trajectory:
    timestamps: np.ndarray  # (N,) seconds
    poses: np.ndarray  # (N, 4, 4) T_world_cam

    def __post_init__(self):
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(self.timestamps) != len(self.poses):
            raise TrajectoryError(
                f"{len(self.timestamps)} timestamps for {len(self.poses)} poses")

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    def subset(self, idx) -> "Trajectory":
        idx = np.asarray(idx)
        return Trajectory(self.timestamps[idx], self.poses[idx])

    def transformed(self, T: np.ndarray, scale: float = 1.0) -> "Trajectory":
        """Apply a similarity x ↦ s·R·x + t (given as 4×4 [R|t] and s) to every pose."""
        P = self.poses.copy()
        P[:, :3, 3] *= scale
        return Trajectory(self.timestamps.copy(), np.einsum("ij,njk->nik", T, P))

    def path_length(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def distances(self) -> np.ndarray:
        """Accumulated path length at each pose."""
        if len(self) == 0:
            return np.zeros(0)
        d = np.linalg.norm(np.diff(self.positions, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(d)])


# ---------------------------------------------------------------------------------------------
def _load_rows(path: Path, delimiter=None, min_cols: int = 1) -> np.ndarray:
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise TrajectoryError(f"{path}: cannot read ({e.strerror})") from None
    rows = []
    for ln, line in enumerate(lines, start=1):
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("%"):
            continue
        parts = s.split(delimiter) if delimiter else s.replace(",", " ").split()
        try:
            vals = [float(p) for p in parts if p.strip() != ""]
        except ValueError:
            raise TrajectoryError(f"{path}:{ln}: not a number in {s[:60]!r}") from None
        if len(vals) < min_cols:
            raise TrajectoryError(f"{path}:{ln}: expected at least {min_cols} numbers, "
                                  f"got {len(vals)}")
        rows.append(vals[:max(min_cols, len(vals))])
    if not rows:
        raise TrajectoryError(f"{path}: no poses in file")
    width = min(len(r) for r in rows)
    return np.array([r[:width] for r in rows], dtype=np.float64)


def read_tum(path) -> Trajectory:
    path = Path(path)
    m = _load_rows(path, min_cols=8)
    return Trajectory(m[:, 0], poses_from_tq(m[:, 1:4], m[:, 4:8]))


def read_kitti(path, timestamps=None) -> Trajectory:
    """KITTI poses; timestamps from an array, a ``times.txt`` path, or the frame index."""
    path = Path(path)
    m = _load_rows(path, min_cols=12)
    if m.shape[1] != 12:
        raise TrajectoryError(f"{path}: KITTI poses have 12 numbers per line, found {m.shape[1]}")
    P = np.tile(np.eye(4), (len(m), 1, 1))
    P[:, :3, :4] = m.reshape(-1, 3, 4)
    # Files carry rotations rounded to a few digits; project them back onto SO(3) (as evo does by
    # storing quaternions) so that rotation errors measure the estimate, not the rounding.
    P[:, :3, :3] = orthonormalize(P[:, :3, :3])
    if timestamps is None:
        ts = np.arange(len(m), dtype=np.float64)
    elif isinstance(timestamps, (str, Path)):
        ts = _load_rows(Path(timestamps), min_cols=1)[:, 0]
    else:
        ts = np.asarray(timestamps, dtype=np.float64)
    if len(ts) != len(m):
        raise TrajectoryError(f"{path}: {len(m)} poses but {len(ts)} timestamps")
    return Trajectory(ts, P)


def read_euroc(path) -> Trajectory:
    path = Path(path)
    m = _load_rows(path, min_cols=8)
    q_wxyz = m[:, 4:8]
    return Trajectory(m[:, 0] / 1e9, poses_from_tq(m[:, 1:4], q_wxyz[:, [1, 2, 3, 0]]))


def guess_format(path) -> str:
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return "euroc"
    try:
        with open(path) as f:
            for line in f:
                s = line.strip()
                if s and not s.startswith("#"):
                    n = len(s.replace(",", " ").split())
                    return "kitti" if n == 12 else "tum"
    except OSError as e:
        raise TrajectoryError(f"{path}: cannot read ({e.strerror})") from None
    raise TrajectoryError(f"{path}: no poses in file")


def read_trajectory(path, fmt: str | None = None, **kw) -> Trajectory:
    fmt = fmt or guess_format(path)
    if fmt == "tum":
        return read_tum(path)
    if fmt == "kitti":
        return read_kitti(path, **kw)
    if fmt == "euroc":
        return read_euroc(path)
    raise TrajectoryError(f"unknown trajectory format {fmt!r} (one of {', '.join(FORMATS)})")


def format_tum(traj: Trajectory) -> str:
    q = matrix_to_quat_xyzw(traj.poses[:, :3, :3]) if len(traj) else np.zeros((0, 4))
    t = traj.positions
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for i in range(len(traj)):
        lines.append(f"{traj.timestamps[i]:.9f} " + " ".join(f"{v:.9f}" for v in t[i]) + " "
                     + " ".join(f"{v:.9f}" for v in q[i]))
    return "\n".join(lines) + "\n"


def format_kitti(traj: Trajectory) -> str:
    return "".join(" ".join(f"{v:.9e}" for v in P[:3, :4].reshape(-1)) + "\n" for P in traj.poses)


def format_euroc(traj: Trajectory) -> str:
    q = matrix_to_quat_xyzw(traj.poses[:, :3, :3]) if len(traj) else np.zeros((0, 4))
    lines = ["#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],"
             "q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"]
    for i in range(len(traj)):
        t = traj.positions[i]
        x, y, z, w = q[i]
        lines.append(f"{int(round(traj.timestamps[i] * 1e9))},{t[0]:.9f},{t[1]:.9f},{t[2]:.9f},"
                     f"{w:.9f},{x:.9f},{y:.9f},{z:.9f}")
    return "\n".join(lines) + "\n"


def write_trajectory(traj: Trajectory, path, fmt: str | None = None) -> None:
    path = Path(path)
    if fmt is None:
        fmt = {".csv": "euroc", ".kitti": "kitti"}.get(path.suffix.lower(), "tum")
    text = {"tum": format_tum, "kitti": format_kitti, "euroc": format_euroc}.get(fmt)
    if text is None:
        raise TrajectoryError(f"unknown trajectory format {fmt!r} (one of {', '.join(FORMATS)})")
    write_text(path, text(traj))
