"""Stereo self-calibration: a constant disparity offset, read from the map.

A rectified stereo rig whose calibration is a little off measures every disparity a constant
fraction of a pixel off. KITTI's factory calibration does (Krešo & Šegvić, "Improving the
Egomotion Estimation by Correcting the Calibration Bias", VISAPP 2015): on seq1_51 our
disparities read ~0.1 px short. Near points hardly notice (0.1 px of 50); far points do (0.1 px
of 5 is 2 % of their depth), and a map point starts at its stereo depth, so the map — and the
path through it — comes out a fraction of a percent too long (seq1_51: 0.43 % against
ORB-SLAM3's 0.29 %).

The map itself measures the offset. A far point that keyframes many baselines apart have seen
has a depth from their parallax; the disparity that depth predicts in each keyframe, less the
disparity stereo matching measured there, is the offset plus noise. Observations are picked
by their *predicted* disparity (under ``max_disparity``): picking them by the measured one
keeps those whose noise made them look further than they are (a bias of +0.02…+0.05 px on
rendered rooms, whose true offset is ~0). Their trimmed mean is the estimate.

It is not unbiased. A point's depth still leans on the stereo depth it started from, so the
estimate follows about 60-70 % of an offset (KITTI seq1_51 reads +0.10 px as is, +0.045 once
+0.1 is applied). And the map's own errors read as an offset: the rendered rooms read
+0.01…+0.03 (true far-band offsets there −0.01…+0.01 px); the rendered corridors read
+0.10…+0.16 at their tenth keyframe, where rendered depth says +0.03…+0.06 would be right (their
young maps' far points sit 0.07-0.08 px too near), falling to +0.04 as the map matures. So it
is read once, early (KITTI needs it from frame 12 on), and applied only from
``TrackerParams.disparity_offset_min`` (0.1 px, about the largest reading a rendered rig that
needs none gives: corridors +0.09…+0.10; one corridor's +0.16 still passes) up. Variants that
were measured and did not separate the corridors from KITTI: points made from two keyframes
only, only points beyond 80 baselines, a wider observer span or ray parallax, a second reading
at twice the keyframes that must agree, and re-reading the loop-closed map before the final
global BA (which then follows whatever offset it is given: the reading goes to 0 wherever it
starts).
"""
from __future__ import annotations

import numpy as np


def disparity_residuals(keyframes, mp, cam, max_disparity: float, min_span_baselines: float,
                        max_reprojection_px: float = 1.5) -> np.ndarray:
    """Predicted minus measured disparity (pixels) of stereo observations of live map points
    whose predicted disparity is between 1 px and ``max_disparity``, whose observing
    keyframes' centres span at least ``min_span_baselines`` baselines, and which reproject
    within ``max_reprojection_px`` of their keypoint."""
    if not keyframes:
        return np.zeros(0)
    obs, pids, centres = [], [], []
    for kf in keyframes:
        j = np.flatnonzero(kf.point_ids >= 0)
        pid = kf.point_ids[j]
        live = mp.alive[pid]
        j, pid = j[live], pid[live]
        pids.append(pid)
        centres.append(np.broadcast_to(kf.T_wc[:3, 3], (pid.size, 3)))
        st = kf.ur[j] >= 0
        obs.append((kf, j[st], pid[st]))
    # the spread of each point's observers' centres (bounding box diagonal), in baselines
    pid_all = np.concatenate(pids)
    order = np.argsort(pid_all, kind="stable")
    pid_all = pid_all[order]
    C_all = np.concatenate(centres)[order]
    span = np.zeros(mp.n_points)
    if pid_all.size:
        starts = np.r_[0, np.flatnonzero(np.diff(pid_all)) + 1]
        box = np.maximum.reduceat(C_all, starts) - np.minimum.reduceat(C_all, starts)
        span[pid_all[starts]] = np.linalg.norm(box, axis=1) / cam.baseline
    out = []
    for kf, j, pid in obs:
        keep = span[pid] >= min_span_baselines
        j, pid = j[keep], pid[keep]
        if not j.size:
            continue
        R, t = kf.T_wc[:3, :3], kf.T_wc[:3, 3]
        Pc = (mp.xyz[pid] - t) @ R
        z = Pc[:, 2]
        front = z > 1e-6
        j, Pc, z = j[front], Pc[front], z[front]
        xy = kf.xy[j]
        near = np.linalg.norm(cam.project(Pc) - xy, axis=1) < max_reprojection_px
        predicted = cam.bf / z
        band = near & (predicted >= 1.0) & (predicted < max_disparity)
        out.append(predicted[band] - (xy[band, 0] - kf.ur[j[band]]))
    return np.concatenate(out) if out else np.zeros(0)


def estimate_offset(residuals: np.ndarray, min_samples: int, clip_px: float = 1.0):
    """The offset (pixels to add to every measured disparity) as the mean of the residuals
    clipped to ±``clip_px`` (gross mismatches count, but no more than that), or None with
    fewer than ``min_samples`` residuals."""
    if len(residuals) < min_samples:
        return None
    return float(np.mean(np.clip(residuals, -clip_px, clip_px)))


def apply_offset(x_left: np.ndarray, ur: np.ndarray, depth: np.ndarray, offset: float,
                 bf: float):
    """Right-image x and stereo depth with ``offset`` pixels added to every disparity
    (unmatched features, ur < 0, stay unmatched; a disparity the offset makes non-positive
    loses its match). New arrays; the inputs are not touched."""
    ur = np.array(ur, copy=True)
    depth = np.array(depth, copy=True)
    m = ur >= 0
    d = x_left[m] - ur[m] + offset
    ok = d > 0
    idx = np.flatnonzero(m)
    ur[idx[ok]] = (x_left[idx[ok]] - d[ok]).astype(ur.dtype)
    depth[idx[ok]] = (bf / d[ok]).astype(depth.dtype)
    ur[idx[~ok]] = -1
    depth[idx[~ok]] = 0
    return ur, depth
