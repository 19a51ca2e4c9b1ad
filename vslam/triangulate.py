"""New map points from two keyframes (ORB-SLAM's CreateNewMapPoints, in the same spirit).

Stereo alone gives reliable depth only for close points (under ~40 baselines). Texture further
away — a corridor's far end, a road's horizon — stays out of the map, though it is what pins
rotation. Two keyframes a metre apart triangulate it with a far wider baseline. For a pair of
keyframes, features neither has as a map point are matched by descriptor under the epipolar
constraint, triangulated (linear, then checked: in front of both cameras, small reprojection
error in both, consistent pyramid scale, enough parallax), and returned as new points. Where a
feature's own stereo pair has more parallax than the two views, its stereo depth is used.
Everything is vectorised over the pair's candidate features.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from .features import hamming256
from .geometry import inv_pose
from .optimize import _hat, reprojection_inliers


@dataclass
class TriangulationParams:
    neighbours: int = 6  # best covisible keyframes paired with a new keyframe
    max_hamming: int = 50  # ORB-SLAM's TH_LOW
    ratio: float = 0.8  # best < ratio · second best on the epipolar band
    min_parallax_deg: float = 1.0  # two-view rays at least this far apart (ORB-SLAM: ~1.15)
    min_parallax_px: float = 8.0  # ... and at least this many pixels at the focal length
    # (1° is 4.4 px at 320×240, 8.7 at 640×480, 12 on KITTI: only small images are held to
    # more than 1°). Two laps at 320×240: with 1° a corner of low texture and a close plant
    # turned lap 1 by 3.1° over its first 100 frames (a loop into it measured 5.2° off the
    # truth); with 8 px (1.8° there) by 0.6°
    max_octave_gap: int = 2
    stereo_fallback: bool = True  # too little two-view parallax: a feature's stereo depth


@njit(cache=True, nogil=True)
def _band_search(lines, band_sq, x2, oct1, oct2, max_gap, d1, d2):
    """For each row i of ``lines`` (a normalised epipolar line a·x + b·y + c = 0 in image 2),
    the nearest descriptor among the image-2 features within its band (squared distance to
    the line under ``band_sq``) and pyramid-level gap: (best, second best, index of best)."""
    n1, n2 = lines.shape[0], x2.shape[0]
    best = np.full(n1, 1 << 20, np.int32)
    second = np.full(n1, 1 << 20, np.int32)
    arg = np.full(n1, -1, np.int64)
    xs, ys = x2[:, 0].copy(), x2[:, 1].copy()
    # the band test's outcome per feature as bytes, read back 8 at a time: a line's band
    # holds a few percent of the features, and a zero word skips eight of them at once
    # (tried: the image-2 features in 16 px cells, each line visiting only the cells its
    # band reaches: the same matches, but KITTI pairs 1.8 -> 3.9 ms, corridor seed 51's
    # 0.6 -> 1.3: this loop vectorises, the walk over cells does not)
    n_words = (n2 + 7) // 8
    near = np.zeros(8 * n_words, np.uint8)  # (the padding stays 0: never in a band)
    words = near.view(np.uint64)
    for i in range(n1):
        a, b, c = lines[i, 0], lines[i, 1], lines[i, 2]
        for j in range(n2):  # the band test first, in a loop the compiler vectorises
            e = a * xs[j] + b * ys[j] + c
            near[j] = e * e < band_sq[j]
        o = oct1[i]
        b1, b2, j1 = 1 << 20, 1 << 20, -1
        for w in range(n_words):
            if words[w] == 0:
                continue
            for j in range(8 * w, 8 * w + 8):
                if near[j] == 0 or abs(oct2[j] - o) > max_gap:
                    continue
                h = hamming256(d1, i, d2, j)
                if h < b1:
                    b2, b1, j1 = b1, h, j
                elif h < b2:
                    b2 = h
        best[i], second[i], arg[i] = b1, b2, j1
    return best, second, arg


def warm_up() -> None:
    """Load (or compile) :func:`triangulate_pair`'s numba kernel now (see features.warm_up)."""
    z, i8, d4 = np.zeros, np.zeros(0, np.int64), np.zeros((0, 4), np.uint64)
    _band_search(z((0, 3)), z(0), z((0, 2)), i8, i8, 2, d4, d4)


def triangulate_pair(kf1, kf2, cam, scales: np.ndarray, free1: np.ndarray, free2: np.ndarray,
                     p: TriangulationParams | None = None):
    """Match features ``free1`` of ``kf1`` to ``free2`` of ``kf2`` and triangulate them.

    Returns (i1, i2, xyz_world): feature indices in each keyframe and the new points."""
    p = p or TriangulationParams()
    none = (np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)))
    if free1.size == 0 or free2.size == 0:
        return none
    T1, T2 = kf1.T_wc, kf2.T_wc
    C1, C2 = T1[:3, 3], T2[:3, 3]
    if np.linalg.norm(C2 - C1) < cam.baseline:  # no wider than the stereo pair: nothing gained
        return none
    K = cam.K
    Kinv = np.linalg.inv(K)
    T21 = inv_pose(T2) @ T1  # camera 1 -> camera 2
    R21, t21 = T21[:3, :3], T21[:3, 3]
    F = Kinv.T @ _hat(t21) @ R21 @ Kinv  # x2ᵀ F x1 = 0
    x1 = kf1.xy[free1].astype(np.float64)
    x2 = kf2.xy[free2].astype(np.float64)
    h1 = np.c_[x1, np.ones(len(x1))]
    h2 = np.c_[x2, np.ones(len(x2))]
    lines = h1 @ F.T  # epipolar line in image 2 of each x1
    lines /= np.linalg.norm(lines[:, :2], axis=1, keepdims=True) + 1e-12
    # for each feature, every feature of kf2 on its epipolar band (95 %, at kf2's pyramid
    # level) and near its level: the nearest descriptor there and the second nearest
    sig = scales[kf2.octave[free2]].astype(np.float64)
    best, second, j = _band_search(
        lines, 3.84 * sig ** 2, x2, kf1.octave[free1].astype(np.int64),
        kf2.octave[free2].astype(np.int64), p.max_octave_gap,
        np.ascontiguousarray(kf1.desc[free1]).view(np.uint64),
        np.ascontiguousarray(kf2.desc[free2]).view(np.uint64))
    rows = np.arange(len(free1))
    keep = (best <= p.max_hamming) & (best < p.ratio * second)
    a, b, best = rows[keep], j[keep], best[keep]
    # one partner per feature of kf2: the closest descriptor
    order = np.argsort(best, kind="stable")
    _, first = np.unique(b[order], return_index=True)
    a, b = a[order[first]], b[order[first]]
    if a.size == 0:
        return none
    P1 = K @ inv_pose(T1)[:3]
    P2 = K @ inv_pose(T2)[:3]
    Xh = cv2.triangulatePoints(P1, P2, x1[a].T, x2[b].T)
    w = Xh[3]
    ok = np.abs(w) > 1e-12
    X = (Xh[:3] / np.where(ok, w, 1.0)).T
    # parallax: the two rays against each feature's own stereo parallax
    r1 = (h1[a] @ Kinv.T) @ T1[:3, :3].T
    r2 = (h2[b] @ Kinv.T) @ T2[:3, :3].T
    cos_rays = np.sum(r1 * r2, 1) / (np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1))
    i1, i2 = free1[a], free2[b]
    d1, d2 = kf1.depth[i1].astype(np.float64), kf2.depth[i2].astype(np.float64)
    cos_st1 = np.where(d1 > 0, np.cos(2 * np.arctan2(cam.baseline / 2, np.maximum(d1, 1e-9))), 2.0)
    cos_st2 = np.where(d2 > 0, np.cos(2 * np.arctan2(cam.baseline / 2, np.maximum(d2, 1e-9))), 2.0)
    cos_st = np.minimum(cos_st1, cos_st2)
    min_parallax = max(np.radians(p.min_parallax_deg), p.min_parallax_px / cam.fx)
    tri = ok & (cos_rays < cos_st) & (cos_rays > 0) & (cos_rays < np.cos(min_parallax))
    use1 = ~tri & (d1 > 0) & (cos_st1 < cos_st2) & p.stereo_fallback
    use2 = ~tri & ~use1 & (d2 > 0) & p.stereo_fallback
    if use1.any():
        X[use1] = _unproject(kf1, i1[use1], cam)
    if use2.any():
        X[use2] = _unproject(kf2, i2[use2], cam)
    good = tri | use1 | use2
    good &= _reprojects(kf1, i1, X, cam, scales) & _reprojects(kf2, i2, X, cam, scales)
    # scale consistency: distance ratio against the pyramid levels' ratio
    dist1 = np.linalg.norm(X - C1, axis=1)
    dist2 = np.linalg.norm(X - C2, axis=1)
    ratio_dist = dist2 / np.maximum(dist1, 1e-9)
    ratio_oct = scales[kf1.octave[i1]] / scales[kf2.octave[i2]]
    factor = 1.5 * float(scales[1] if len(scales) > 1 else 1.2)
    good &= (ratio_dist * factor >= ratio_oct) & (ratio_dist <= ratio_oct * factor)
    good &= (dist1 > 0) & np.isfinite(X).all(1)
    return i1[good], i2[good], X[good]


def _unproject(kf, idx, cam):
    return cam.backproject(kf.xy[idx], kf.depth[idx]) @ kf.T_wc[:3, :3].T + kf.T_wc[:3, 3]


def _reprojects(kf, idx, X, cam, scales):
    """In front of the camera and within the 95 % chi² bound of its level (stereo where the
    feature has a right-image match)."""
    inv_s2 = 1.0 / scales[kf.octave[idx]].astype(np.float64) ** 2
    return reprojection_inliers(inv_pose(kf.T_wc), X, kf.xy[idx].astype(np.float64),
                                kf.ur[idx].astype(np.float64), inv_s2, cam)
