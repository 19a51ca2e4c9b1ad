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
rendered rooms, whose true offset is ~0). The estimate is the median, over points, of each
point's mean residual (each clipped to ±1 px). A point's observations share its depth error,
so the points are the independent samples, not the observations; and a young map's error sits
in a few points whose depth is off, which move the mean of all observations (the estimate
until December 2026) much more than a median over points.

It is not unbiased. A point's depth still leans on the stereo depth it started from, so the
estimate follows about 60-70 % of an offset (KITTI seq1_51 read +0.10 px as is, +0.045 once
+0.1 is applied). And the map's own errors read as an offset. As the mean of observations, the
rendered corridors read +0.08…+0.16 at their tenth keyframe, where rendered depth says
+0.03…+0.06 would be right (their young maps' far points sit 0.07-0.08 px too near), and one
that passed the threshold quadrupled its loop-closed error. As the median over points, the
seven rendered rigs of ``tools/bench_vslam.py`` read +0.018…+0.051 where it is read (corridor
seed 9 +0.051 against the mean's +0.080-0.122; corridor seed 51 +0.043 against +0.114-0.130),
KITTI seq1_51 +0.109 (the mean +0.128). So it is read once, early (KITTI needs it from frame
12 on), and applied only from ``TrackerParams.disparity_offset_min`` (0.075 px) up.
A known limit: KITTI seq1_51 started 1-4 frames later reads +0.00…+0.07 at its eighth keyframe
(the mean +0.04…+0.09) and is left as it is, ATE without loop closing 0.08-0.10 m where a fixed
+0.13 px gives 0.023-0.034: how much of the offset a young map shows depends on where it
started, and the readings of a maturing map (+0.05…+0.08 there) overlap the rendered corridors'
(+0.02…+0.09). The same run perturbed (``tools/bench_vslam.py --repeat``: 1.2 % of stereo
matches dropped) reads +0.074, +0.065 and +0.081: two of three are not applied (ATE 0.085 m).
Applying every reading, however small, gives KITTI 0.025-0.053 m over the four runs, but makes
six of nine rendered runs worse and two better: they read +0.02…+0.05, and rendered depth,
where it is smooth around the corner, puts our matcher's own disparity bias at -0.02…+0.02 px,
so those readings are the map's error. Variants that were measured and did not separate the
corridors from KITTI (all with the mean of observations): points made from two keyframes only,
only points beyond 80 baselines, a wider observer span or ray parallax, a second reading at
twice the keyframes that must agree, and re-reading the loop-closed map before the final global
BA (which then follows whatever offset it is given: the reading goes to 0 wherever it starts).
Nor (December 2026, as the median over points) did: points whose observers spread 8 baselines
across the viewing ray; depths triangulated from the left images alone (KITTI from every start
+0.05…+0.29, corridors −0.07…+0.14); and the offset that minimises a full BA's robust cost over
all stereo observations (KITTI +0.14…+0.20 from every start, but corridors +0.04…+0.23, rooms
and offices −0.22…+0.07). Nor (S34) did more samples before the reading, 2000 / 3000 / 5000
(``TrackerParams.disparity_offset_samples``; read at frames 15-21 / 21-26 / 32-38): KITTI
started 1-6 frames later reads +0.045…+0.069 / +0.066…+0.077 / +0.051…+0.074, seq1_51 itself
+0.103 / +0.101 / +0.075, whose ATE without loop closing, 0.0245 m read at frame 12, becomes
0.039 / 0.046 / 0.059: an offset applied later helps less.
Why a young map reads ~0 from those starts (S35): forward motion gives many far points too
little parallax for the BA to move their depth off the stereo depth they started at, so their
residuals are ~0 and the median sits among them. Reading only points whose observers' rays are
at least 2° apart (1000 samples, read at frames 11-16) lifts every KITTI start over the
threshold, +0.12…+0.19 (seq1_51 +0.195), ATE without loop closing from 1-6 frames later
0.071-0.088 → 0.022-0.037 m, but seq1_51 itself 0.0245 → 0.044, and the renders' map errors
read as offsets just as before: corridor seed 51 +0.148 (applied; loop-closed ATE 0.009 →
0.028 m), living room seed 31 −0.089 (applied; 0.010 → 0.014), corridor seed 9 +0.075 (at the
threshold). With 2000 samples (frames 21-26) KITTI's starts read +0.13…+0.15 and give
0.040-0.057 m. Neither separates them; measured and left out.
"""
from __future__ import annotations

import numpy as np

from .runs import run_starts


def disparity_residuals(keyframes, mp, cam, max_disparity: float, min_span_baselines: float,
                        max_reprojection_px: float = 1.5):
    """Predicted minus measured disparity (pixels) of stereo observations of live map points
    whose predicted disparity is between 1 px and ``max_disparity``, whose observing
    keyframes' centres span at least ``min_span_baselines`` baselines, and which reproject
    within ``max_reprojection_px`` of their keypoint: (residuals, the map point of each)."""
    if not keyframes:
        return np.zeros(0), np.zeros(0, np.int64)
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
        starts = run_starts(pid_all)
        box = np.maximum.reduceat(C_all, starts) - np.minimum.reduceat(C_all, starts)
        span[pid_all[starts]] = np.linalg.norm(box, axis=1) / cam.baseline
    out, out_pid = [], []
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
        out_pid.append(pid[front][band])
    if not out:
        return np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(out), np.concatenate(out_pid)


def estimate_offset(residuals: np.ndarray, points: np.ndarray, min_samples: int,
                    clip_px: float = 1.0):
    """The offset (pixels to add to every measured disparity), or None with fewer than
    ``min_samples`` residuals: the median over points (``points``: the map point of each
    residual) of each point's mean residual, each residual clipped to ±``clip_px`` (gross
    mismatches count, but no more than that). A point's observations share its depth error,
    so the points, not the observations, are the independent samples, and a few points whose
    depth is off (in a young map) move a median of them little where they move the mean of
    all their observations much."""
    if len(residuals) < min_samples:
        return None
    r = np.clip(residuals, -clip_px, clip_px)
    _, inv, count = np.unique(points, return_inverse=True, return_counts=True)
    return float(np.median(np.bincount(inv, r) / count))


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
