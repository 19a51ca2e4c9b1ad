"""Trajectory metrics: ATE with Umeyama alignment, RPE, and the KITTI odometry devkit metric.

Conventions follow evo (1.38) so that figures agree with it: timestamps are associated by nearest
time within ``max_diff`` starting from the shorter trajectory; ATE is the translation error after
aligning the estimate onto the reference; RPE compares relative motions between pose pairs picked
every ``delta`` frames or metres of the estimate's path. The KITTI metric follows the devkit's
``evaluate_odometry.cpp`` (segments starting every ``step`` frames, lengths in metres of GT path).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import TrajectoryError
from .geometry import inv_pose, rotation_angle
from .io.trajectory import Trajectory

KITTI_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)
SHORT_LENGTHS = (10, 20, 30, 40, 50)  # paths up to 800 m (rooms, buildings, seq1_51)
MIN_SEGMENT_PATH_M = 1.0  # a ground-truth path shorter than this gets no default segment errors


def too_short_for_segments(path_m: float) -> dict | None:
    """:func:`kitti_odometry`'s result for a ground-truth path under ``MIN_SEGMENT_PATH_M``
    (a hovering camera: errors in percent of a few millimetres say nothing), else None."""
    if path_m >= MIN_SEGMENT_PATH_M:
        return None
    return dict(t_err_percent=None, r_err_deg_per_m=None, segments=0, lengths=[],
                note=f"ground-truth path {path_m:.3f} m, under {MIN_SEGMENT_PATH_M:g} m: "
                     f"too short for segment errors")


def default_segment_lengths(path_m: float) -> list:
    """:func:`kitti_odometry`'s segment lengths where none are asked for, the same for ``vslam
    map``, ``vslam eval`` and the benchmarks: KITTI's 100 … 800 m on paths over 800 m, else
    those of 10 … 50 m the path is longer than (half the path on one under 10 m)."""
    if path_m > 800:
        return list(KITTI_LENGTHS)
    return [L for L in SHORT_LENGTHS if L < path_m] or [round(path_m / 2, 3)]


def default_segment_step(n_poses: int) -> int:
    """Segment starts: every pose on trajectories under 500 poses, else every 10th (the
    devkit's)."""
    return 1 if n_poses < 500 else 10


def stats(errors: np.ndarray) -> dict:
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        return dict(rmse=float("nan"), mean=float("nan"), median=float("nan"), std=float("nan"),
                    min=float("nan"), max=float("nan"), sse=float("nan"), n=0)
    return dict(rmse=float(np.sqrt(np.mean(e * e))), mean=float(e.mean()),
                median=float(np.median(e)), std=float(e.std()), min=float(e.min()),
                max=float(e.max()), sse=float(np.sum(e * e)), n=int(e.size))


# ---------------------------------------------------------------------------------------------
def associate(stamps_a: np.ndarray, stamps_b: np.ndarray, max_diff: float = 0.01):
    """Indices (ia, ib) of pairs of nearest timestamps within ``max_diff``, evo's rule: every
    stamp of the shorter list looks up its nearest neighbour in the longer one."""
    a = np.asarray(stamps_a, dtype=np.float64)
    b = np.asarray(stamps_b, dtype=np.float64)
    swap = len(b) < len(a)
    short, long_ = (b, a) if swap else (a, b)
    order = np.argsort(long_, kind="stable")
    ls = long_[order]
    if len(ls) == 0 or len(short) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    pos = np.searchsorted(ls, short, side="right")
    pos_c = np.clip(pos, 0, len(ls) - 1)
    diff_ub = ls[pos_c] - short
    prev = np.clip(pos_c - 1, 0, len(ls) - 1)
    diff_lb = np.where(pos_c > 0, short - ls[prev], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    inside = (short >= ls[0] - max_diff) & (short <= ls[-1] + max_diff)
    ok = (take_ub | take_lb) & inside
    idx_long = np.where(take_ub, pos_c, prev)[ok]
    idx_short = np.nonzero(ok)[0]
    idx_long = order[idx_long]
    return (idx_long, idx_short) if swap else (idx_short, idx_long)


def associated_pair(est: Trajectory, ref: Trajectory, max_diff: float = 0.01):
    ie, ir = associate(est.timestamps, ref.timestamps, max_diff)
    if len(ie) == 0:
        raise TrajectoryError(f"no matching timestamps between estimate and reference "
                              f"(max difference {max_diff} s)")
    return est.subset(ie), ref.subset(ir)


# ---------------------------------------------------------------------------------------------
def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False):
    """Least-squares similarity (R, t, s) with dst ≈ s·R·src + t (Umeyama 1991)."""
    x = np.asarray(src, dtype=np.float64).T
    y = np.asarray(dst, dtype=np.float64).T
    m, n = x.shape
    if n < 3:
        raise TrajectoryError(f"alignment needs at least 3 poses, got {n}")
    mx, my = x.mean(axis=1), y.mean(axis=1)
    xc, yc = x - mx[:, None], y - my[:, None]
    sigma_x = np.sum(xc * xc) / n
    cov = yc @ xc.T / n
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise TrajectoryError("degenerate point set: Umeyama alignment is not possible")
    S = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        S[m - 1, m - 1] = -1
    R = u @ S @ vt
    s = float(np.trace(np.diag(d) @ S) / sigma_x) if with_scale else 1.0
    t = my - s * R @ mx
    return R, t, s


def align(est: Trajectory, ref: Trajectory, mode: str = "se3"):
    """Return (aligned estimate, 4×4 [R|t], scale) for mode 'se3', 'sim3' or 'none'."""
    if mode == "none":
        return est, np.eye(4), 1.0
    if mode not in ("se3", "sim3"):
        raise TrajectoryError(f"unknown alignment {mode!r} (se3, sim3 or none)")
    R, t, s = umeyama(est.positions, ref.positions, with_scale=(mode == "sim3"))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return est.transformed(T, s), T, s


# ---------------------------------------------------------------------------------------------
@dataclass
class ErrorResult:
    name: str
    stats: dict
    errors: np.ndarray
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"metric": self.name, **self.stats, **self.info}


def ate(est: Trajectory, ref: Trajectory, align_mode: str = "se3", max_diff: float = 0.01,
        associate_first: bool = True):
    """Absolute trajectory error (translation, metres). Returns (ErrorResult, aligned estimate,
    matched reference)."""
    if associate_first:
        est, ref = associated_pair(est, ref, max_diff)
    elif len(est) != len(ref):
        raise TrajectoryError(f"trajectories differ in length ({len(est)} vs {len(ref)})")
    aligned, T, s = align(est, ref, align_mode)
    err = np.linalg.norm(aligned.positions - ref.positions, axis=1)
    info = dict(align=align_mode, scale=s, pairs=len(err))
    return ErrorResult("ate", stats(err), err, info), aligned, ref


def _pairs_by_frames(n: int, delta: int):
    return [(i, i + delta) for i in range(0, n - delta, delta)]


def _pairs_by_path(positions: np.ndarray, delta: float):
    ids = [0]
    path = 0.0
    for i in range(1, len(positions)):
        path += float(np.linalg.norm(positions[i] - positions[i - 1]))
        if path >= delta:
            ids.append(i)
            path = 0.0
    return list(zip(ids, ids[1:]))


def rpe(est: Trajectory, ref: Trajectory, delta: float = 1, unit: str = "frames",
        relation: str = "trans", pairs_from: str = "est", max_diff: float = 0.01,
        align_mode: str = "none", associate_first: bool = True) -> ErrorResult:
    """Relative pose error between pose pairs ``delta`` frames or metres apart (evo's consecutive
    pairs). ``relation`` 'trans' gives metres, 'rot' degrees."""
    if associate_first:
        est, ref = associated_pair(est, ref, max_diff)
    if align_mode != "none":
        est, _, _ = align(est, ref, align_mode)
    if unit == "frames":
        pairs = _pairs_by_frames(len(est), int(delta))
    elif unit == "m":
        src = est if pairs_from == "est" else ref
        pairs = _pairs_by_path(src.positions, float(delta))
    else:
        raise TrajectoryError(f"unknown RPE unit {unit!r} (frames or m)")
    if not pairs:
        raise TrajectoryError(f"no pose pairs {delta} {unit} apart (trajectory too short)")
    i, j = np.array(pairs).T
    Q, P = ref.poses, est.poses
    dQ = inv_pose(Q[i]) @ Q[j]
    dP = inv_pose(P[i]) @ P[j]
    E = inv_pose(dQ) @ dP
    if relation == "trans":
        err = np.linalg.norm(E[:, :3, 3], axis=1)
    elif relation == "rot":
        err = np.degrees(rotation_angle(E[:, :3, :3]))
    else:
        raise TrajectoryError(f"unknown RPE relation {relation!r} (trans or rot)")
    info = dict(delta=delta, unit=unit, relation=relation, pairs=len(err))
    return ErrorResult("rpe", stats(err), err, info)


def kitti_odometry(est: Trajectory, ref: Trajectory, lengths=KITTI_LENGTHS, step: int = 10,
                   max_diff: float = 0.01, associate_first: bool = True) -> dict:
    """KITTI devkit metric: mean translation error (%) and rotation error (deg/m) over segments
    of the given GT path lengths (metres) starting every ``step`` frames."""
    if associate_first:
        est, ref = associated_pair(est, ref, max_diff)
    gt, res = ref.poses, est.poses
    dist = ref.distances()
    segs = []
    n = len(gt)
    for first in range(0, n, step):
        for length in lengths:
            above = np.nonzero(dist[first:] > dist[first] + length)[0]
            if above.size == 0:
                continue
            last = first + int(above[0])
            d_gt = inv_pose(gt[first]) @ gt[last]
            d_res = inv_pose(res[first]) @ res[last]
            E = inv_pose(d_res) @ d_gt
            r = float(rotation_angle(E[:3, :3]))
            t = float(np.linalg.norm(E[:3, 3]))
            segs.append((first, r / length, t / length, float(length)))
    if not segs:
        return dict(t_err_percent=float("nan"), r_err_deg_per_m=float("nan"), segments=0,
                    lengths=list(lengths), per_length={})
    a = np.array(segs)
    per_length = {}
    for length in lengths:
        m = a[:, 3] == length
        if m.any():
            per_length[str(length)] = dict(t_err_percent=float(a[m, 2].mean() * 100),
                                           r_err_deg_per_m=float(np.degrees(a[m, 1].mean())),
                                           segments=int(m.sum()))
    return dict(t_err_percent=float(a[:, 2].mean() * 100),
                r_err_deg_per_m=float(np.degrees(a[:, 1].mean())), segments=len(segs),
                lengths=list(lengths), step=step, per_length=per_length)
