"""Every optimiser call in one place: pose-only Gauss–Newton (numpy) and local bundle
adjustment with GTSAM stereo factors. The rest of the code speaks numpy."""
from __future__ import annotations

import numpy as np

from .geometry import inv_pose, rigid

CHI2_STEREO = 7.815  # 95 % of chi² with 3 degrees of freedom
CHI2_MONO = 5.991  # 2 degrees of freedom


def _hat(v):
    z = np.zeros(v.shape[:-1] + (3, 3))
    z[..., 0, 1], z[..., 0, 2] = -v[..., 2], v[..., 1]
    z[..., 1, 0], z[..., 1, 2] = v[..., 2], -v[..., 0]
    z[..., 2, 0], z[..., 2, 1] = -v[..., 1], v[..., 0]
    return z


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """exp of a twist (ρ, φ) as a 4×4 matrix."""
    rho, phi = xi[:3], xi[3:]
    th = np.linalg.norm(phi)
    K = _hat(phi)
    if th < 1e-10:
        R = np.eye(3) + K
        V = np.eye(3) + 0.5 * K
    else:
        a = np.sin(th) / th
        b = (1 - np.cos(th)) / th ** 2
        c = (1 - a) / th ** 2
        R = np.eye(3) + a * K + b * K @ K
        V = np.eye(3) + b * K + c * K @ K
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = V @ rho
    return T


def reprojection_chi2(T_cw, pts_w, uv, ur, inv_sigma2, cam):
    """Squared whitened reprojection errors; stereo rows use (u, v, u_right)."""
    Pc = pts_w @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Pc[:, 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    u = cam.fx * Pc[:, 0] / zs + cam.cx
    v = cam.fy * Pc[:, 1] / zs + cam.cy
    e2 = (u - uv[:, 0]) ** 2 + (v - uv[:, 1]) ** 2
    st = ur >= 0
    if cam.bf is not None:
        urp = u - cam.bf / zs
        e2 = e2 + np.where(st, (urp - ur) ** 2, 0.0)
    chi2 = e2 * inv_sigma2
    chi2[z <= 1e-6] = 1e9
    return chi2, st


def optimize_pose(T_wc: np.ndarray, pts_w: np.ndarray, uv: np.ndarray, ur: np.ndarray,
                  inv_sigma2: np.ndarray, cam, rounds: int = 4, iters: int = 10):
    """Robust (Huber) Gauss–Newton on the camera pose with ORB-SLAM's outlier rounds.
    Returns (T_wc, inlier mask)."""
    T_cw = inv_pose(rigid(T_wc))
    n = len(pts_w)
    inlier = np.ones(n, bool)
    if n < 3:
        return T_wc, np.zeros(n, bool)
    st = ur >= 0
    thr = np.where(st, CHI2_STEREO, CHI2_MONO)
    has_r = cam.bf is not None
    for r in range(rounds):
        m = inlier
        Pw, obs, w = pts_w[m], uv[m], inv_sigma2[m]
        smask = st[m] if has_r else np.zeros(len(Pw), bool)
        obs_r = np.where(smask, ur[m], 0.0)
        delta2 = thr[m]
        for _ in range(iters):
            P = Pw @ T_cw[:3, :3].T + T_cw[:3, 3]
            X, Y = P[:, 0], P[:, 1]
            iz = 1.0 / np.maximum(P[:, 2], 1e-6)
            zero = np.zeros_like(iz)
            # rows (u, v, u_right): residuals and d/dP; then d/dξ = [d/dP | P × d/dP]
            E = np.stack([cam.fx * X * iz + cam.cx - obs[:, 0],
                          cam.fy * Y * iz + cam.cy - obs[:, 1],
                          np.where(smask, cam.fx * (X - (cam.baseline or 0.0)) * iz + cam.cx
                                   - obs_r, 0.0)], 1)
            JP = np.stack([np.stack([cam.fx * iz, zero, -cam.fx * X * iz * iz], 1),
                           np.stack([zero, cam.fy * iz, -cam.fy * Y * iz * iz], 1),
                           np.stack([cam.fx * iz, zero,
                                     -cam.fx * (X - (cam.baseline or 0.0)) * iz * iz], 1)
                           * smask[:, None]], 1)  # (k, 3, 3)
            J = np.concatenate([JP, np.cross(P[:, None, :], JP)], axis=2)  # (k, 3, 6)
            chi2 = (E * E).sum(1) * w
            hub = np.where(chi2 <= delta2, 1.0, np.sqrt(delta2 / np.maximum(chi2, 1e-12))) * w
            sw = np.sqrt(hub)
            A = (J * sw[:, None, None]).reshape(-1, 6)
            H = A.T @ A
            g = A.T @ (E * sw[:, None]).reshape(-1)
            try:
                dx = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
            except np.linalg.LinAlgError:
                break
            T_cw = se3_exp(dx) @ T_cw
            if np.abs(dx).max() < 1e-7:
                break
        chi2, _ = reprojection_chi2(T_cw, pts_w, uv, ur, inv_sigma2, cam)
        inlier = chi2 <= thr
        if inlier.sum() < 10:
            break
    return inv_pose(rigid(T_cw)), inlier


def local_bundle_adjustment(kfs, fixed_ids: set, mp, cam, inv_sigma2_levels: np.ndarray,
                            iterations: int = 8, points: np.ndarray | None = None):
    """Jointly refine the poses of ``kfs`` (those in ``fixed_ids`` held fixed) and the map points
    they observe (or only ``points``), with GTSAM stereo (and mono) factors under a Huber kernel.
    Afterwards observations with chi² over the 95 % threshold are dropped. Returns the number
    removed."""
    import gtsam
    from gtsam.symbol_shorthand import L, X
    K = gtsam.Cal3_S2Stereo(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, cam.baseline)
    Km = gtsam.Cal3_S2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    hub_s = gtsam.noiseModel.mEstimator.Huber.Create(np.sqrt(CHI2_STEREO))
    hub_m = gtsam.noiseModel.mEstimator.Huber.Create(np.sqrt(CHI2_MONO))
    noise_s = [gtsam.noiseModel.Robust.Create(hub_s, gtsam.noiseModel.Isotropic.Sigma(3, 1 / np.sqrt(s)))
               for s in inv_sigma2_levels]
    noise_m = [gtsam.noiseModel.Robust.Create(hub_m, gtsam.noiseModel.Isotropic.Sigma(2, 1 / np.sqrt(s)))
               for s in inv_sigma2_levels]
    use = np.zeros(mp.n_points, bool)
    if points is None:
        for kf in kfs:
            use[kf.point_ids[kf.point_ids >= 0]] = True
    else:
        use[points] = True
    use &= mp.alive[:mp.n_points]
    obs = []  # (keyframe, feature indices)
    for kf in kfs:
        j = np.flatnonzero(kf.point_ids >= 0)
        j = j[use[kf.point_ids[j]]]
        if j.size:
            obs.append((kf, j))
    if not obs:
        return 0
    seen = np.zeros(mp.n_points, bool)
    for kf, j in obs:
        values.insert(X(kf.id), gtsam.Pose3(kf.T_wc))
        if kf.id in fixed_ids:
            graph.add(gtsam.NonlinearEqualityPose3(X(kf.id), gtsam.Pose3(kf.T_wc)))
        seen[kf.point_ids[j]] = True
    pts = np.flatnonzero(seen)
    for p in pts.tolist():
        values.insert(L(p), mp.xyz[p])
    for kf, j in obs:
        xk = X(kf.id)
        xy, ur, lv, pid = kf.xy[j].tolist(), kf.ur[j].tolist(), kf.octave[j].tolist(), kf.point_ids[j].tolist()
        for (u, v), r, lvl, p in zip(xy, ur, lv, pid):
            if r >= 0:
                graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(u, r, v), noise_s[lvl],
                                                      xk, L(p), K))
            else:
                graph.add(gtsam.GenericProjectionFactorCal3_S2(np.array([u, v]), noise_m[lvl],
                                                               xk, L(p), Km))
    kfs = [kf for kf, _ in obs]
    # gauge: at least one pose fixed
    if not any(k.id in fixed_ids for k in kfs):
        graph.add(gtsam.NonlinearEqualityPose3(X(kfs[0].id), gtsam.Pose3(kfs[0].T_wc)))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    except RuntimeError:
        return 0
    for kf in kfs:
        if kf.id not in fixed_ids:
            kf.T_wc = result.atPose3(X(kf.id)).matrix()
    for p in pts.tolist():
        mp.xyz[p] = result.atPoint3(L(p))
    # drop outlier observations
    removed = 0
    for kf, j in obs:
        j = j[kf.point_ids[j] >= 0]
        ids = kf.point_ids[j]
        chi2, st = reprojection_chi2(inv_pose(kf.T_wc), mp.xyz[ids], kf.xy[j], kf.ur[j],
                                     inv_sigma2_levels[kf.octave[j]], cam)
        bad = chi2 > np.where(st, CHI2_STEREO, CHI2_MONO)
        bad |= ~mp.alive[ids]
        if bad.any():
            np.subtract.at(mp.n_obs, ids[bad], 1)
            kf.point_ids[j[bad]] = -1
            removed += int(bad.sum())
    return removed
