"""Pose-only optimisation: robust Gauss–Newton on one camera pose against fixed map points
(tracking, relocalization, loop verification), in numba. The GTSAM solves (bundle adjustment,
pose graphs) are in :mod:`vslam.optimize`."""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .geometry import inv_pose, rigid
from .optimize import CHI2_MONO, CHI2_STEREO


def optimize_pose(T_wc: np.ndarray, pts_w: np.ndarray, uv: np.ndarray, ur: np.ndarray,
                  inv_sigma2: np.ndarray, cam, rounds: int = 4, iters: int = 10):
    """Robust (Huber) Gauss–Newton on the camera pose with ORB-SLAM's outlier rounds: after
    each round the observations over the 95 % chi² bound are left out of the next (and
    taken back if they fit again). Returns (T_wc, inlier mask)."""
    n = len(pts_w)
    if n < 3:
        return T_wc, np.zeros(n, bool)
    uv = np.asarray(uv, np.float64)
    T_cw, inlier = _pose_gauss_newton(
        inv_pose(rigid(T_wc)), np.ascontiguousarray(pts_w, np.float64),
        np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1]),
        np.ascontiguousarray(ur, np.float64), np.ascontiguousarray(inv_sigma2, np.float64),
        cam.fx, cam.fy, cam.cx, cam.cy, cam.bf if cam.bf is not None else -1.0,
        rounds, iters)
    return inv_pose(rigid(T_cw)), inlier


def warm_up() -> None:
    """Load (or compile) :func:`optimize_pose`'s numba kernel now (see features.warm_up)."""
    z = np.zeros
    _pose_gauss_newton(np.eye(4), z((0, 3)), z(0), z(0), z(0), z(0), 1.0, 1.0, 0.0, 0.0, 1.0,
                       1, 1)


@njit(cache=True, nogil=True)
def se3_exp(xi):
    """exp of a twist (ρ, φ) as a 4×4 matrix (numba: it runs once per Gauss–Newton step)."""
    T = np.eye(4)
    p0, p1, p2 = xi[3], xi[4], xi[5]
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -p2, p1, p2, -p0, -p1, p0
    th = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    rho = xi[:3].copy()
    if th < 1e-10:
        T[:3, :3] += K
        T[:3, 3] = rho + 0.5 * (K @ rho)
        return T
    a = math.sin(th) / th
    b = (1.0 - math.cos(th)) / (th * th)
    c = (1.0 - a) / (th * th)
    K2 = K @ K
    T[:3, :3] += a * K + b * K2
    T[:3, 3] = rho + (b * K + c * K2) @ rho
    return T


@njit(cache=True, nogil=True)
def _solve_spd6(H, g):
    """x with H x = g for a symmetric positive definite 6×6 H (Cholesky); None-like
    (ok = False) when H is not positive definite."""
    L = np.zeros((6, 6))
    for i in range(6):
        for j in range(i + 1):
            acc = H[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                if acc <= 0.0:
                    return np.zeros(6), False
                L[i, i] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    y = np.zeros(6)
    for i in range(6):
        acc = g[i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc / L[i, i]
    x = np.zeros(6)
    for i in range(5, -1, -1):
        acc = y[i]
        for k in range(i + 1, 6):
            acc -= L[k, i] * x[k]
        x[i] = acc / L[i, i]
    return x, True


@njit(cache=True, nogil=True)
def _in_camera(T, Pw, i):
    """Point ``Pw[i]`` in the camera frame of camera-from-world ``T`` (X, Y, Z)."""
    p0, p1, p2 = Pw[i, 0], Pw[i, 1], Pw[i, 2]
    return (T[0, 0] * p0 + T[0, 1] * p1 + T[0, 2] * p2 + T[0, 3],
            T[1, 0] * p0 + T[1, 1] * p1 + T[1, 2] * p2 + T[1, 3],
            T[2, 0] * p0 + T[2, 1] * p1 + T[2, 2] * p2 + T[2, 3])


@njit(cache=True, nogil=True)
def _pose_gauss_newton(T_cw, Pw, ou, ov, ur, w, fx, fy, cx, cy, bf, rounds, iters):
    """:func:`optimize_pose`'s rounds on camera-from-world ``T_cw``; ``bf`` < 0: no right
    image. Observation i is stereo where ur[i] >= 0 (u, v, u_right), else (u, v)."""
    n = Pw.shape[0]
    has_r = bf >= 0.0
    thr = np.empty(n)
    for i in range(n):
        thr[i] = CHI2_STEREO if ur[i] >= 0.0 else CHI2_MONO
    inlier = np.ones(n, np.bool_)
    T = T_cw.copy()
    J = np.zeros((3, 6))
    for _ in range(rounds):
        m = inlier.copy()
        for _ in range(iters):
            H = np.zeros((6, 6))
            g = np.zeros(6)
            for i in range(n):
                if not m[i]:
                    continue
                X, Y, Z = _in_camera(T, Pw, i)
                iz = 1.0 / max(Z, 1e-6)
                xz, yz = X * iz, Y * iz
                pu = fx * xz + cx
                eu, ev = pu - ou[i], fy * yz + cy - ov[i]
                chi2 = eu * eu + ev * ev
                stereo = has_r and ur[i] >= 0.0
                er = pu - bf * iz - ur[i] if stereo else 0.0
                chi2 = (chi2 + er * er) * w[i]
                d2 = thr[i]
                hub = (1.0 if chi2 <= d2 else math.sqrt(d2 / max(chi2, 1e-12))) * w[i]
                sw = math.sqrt(hub)
                # whitened Jacobian rows (u, v, u_right) of a left perturbation exp(ξ)·T_cw,
                # ξ = (ρ, φ): d/dρ = dπ/dP, d/dφ = P × dπ/dP, written out
                a0 = fx * iz * sw
                J[0, 0], J[0, 1], J[0, 2] = a0, 0.0, -a0 * xz
                J[0, 3], J[0, 4], J[0, 5] = -a0 * X * yz, a0 * (Z + X * xz), -a0 * Y
                a1 = fy * iz * sw
                J[1, 0], J[1, 1], J[1, 2] = 0.0, a1, -a1 * yz
                J[1, 3], J[1, 4], J[1, 5] = -a1 * (Z + Y * yz), a1 * X * yz, a1 * X
                rows = 2
                if stereo:
                    xr = xz - bf / fx * iz  # (X - baseline) / Z
                    J[2, 0], J[2, 1], J[2, 2] = a0, 0.0, -a0 * xr
                    J[2, 3], J[2, 4], J[2, 5] = -a0 * Y * xr, a0 * (Z + X * xr), -a0 * Y
                    rows = 3
                for r in range(rows):
                    e = (eu if r == 0 else ev if r == 1 else er) * sw
                    for a in range(6):
                        g[a] += J[r, a] * e
                        for b in range(a + 1):
                            H[a, b] += J[r, a] * J[r, b]
            for a in range(6):
                H[a, a] += 1e-9
                for b in range(a):
                    H[b, a] = H[a, b]
            dx, ok = _solve_spd6(H, g)
            if not ok:
                break
            T = se3_exp(-dx) @ T
            if np.abs(dx).max() < 1e-5:
                break
        # every observation judged again with the new pose
        n_in = 0
        same = True
        for i in range(n):
            X, Y, Z = _in_camera(T, Pw, i)
            if Z <= 1e-6:
                chi2 = 1e9
            else:
                u = fx * X / Z + cx
                v = fy * Y / Z + cy
                e2 = (u - ou[i]) ** 2 + (v - ov[i]) ** 2
                if has_r and ur[i] >= 0.0:
                    e2 += (u - bf / Z - ur[i]) ** 2
                chi2 = e2 * w[i]
            inlier[i] = chi2 <= thr[i]
            n_in += inlier[i]
            same = same and inlier[i] == m[i]
        if n_in < 10 or same:  # same set: the next round is this one
            break
    return T, inlier
