"""Stereo tracking and local mapping (ORB-SLAM2 style, synchronous): motion model + projection
search into the local map, robust pose optimisation, PnP-RANSAC when that fails, keyframe
decisions, new stereo map points, local bundle adjustment, map-point culling, and recovery from
tracking loss by a new local map joined to the last good pose."""
from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .features import ORBExtractor, ORBParams, hamming, stereo_match
from .geometry import inv_pose
from .map import KeyFrame, Map
from .optimize import local_bundle_adjustment, optimize_pose

OK, LOST, INIT = "tracking", "lost", "initialised"


@dataclass
class TrackerParams:
    n_features: int = 2000
    th_depth_baselines: float = 40.0  # "close" points: depth below this many baselines
    search_radius: float = 12.0  # pixels at level 0 (scaled by the feature's octave)
    match_threshold: int = 70  # max Hamming distance for projection matches
    min_inliers: int = 25
    local_keyframes: int = 10  # keyframes whose points form the local map
    ba_window: int = 6  # keyframes optimised in local BA
    max_new_points: int = 600
    keyframe_max_gap_s: float = 1.0
    projection_ratio: float = 1.0  # best < ratio · second best (1.0 = off)


class Tracker:
    def __init__(self, camera, params: TrackerParams | None = None):
        if not camera.is_stereo:
            raise ValueError("stereo tracking needs a stereo camera")
        self.cam = camera
        self.p = params or TrackerParams()
        self.extract = ORBExtractor(ORBParams(n_features=self.p.n_features))
        self.inv_sigma2 = 1.0 / self.extract.sigma2
        self.map = Map()
        self.state = None
        self.T_last = None  # last tracked pose
        self.velocity = np.eye(4)
        self.last_good = np.eye(4)
        self.last_kf_time = -1e9
        self.last_matches = 0
        self.n_lost = 0
        self.resets = 0

    # -----------------------------------------------------------------------------------------
    def _frame_features(self, left, right):
        fl = self.extract(left)
        fr = self.extract(right)
        ur, depth = stereo_match(fl, fr, left, right, self.cam.bf, self.extract.scales)
        return fl, ur, depth

    def _new_keyframe(self, frame_idx, ts, T_wc, fl, ur, depth, point_ids, all_close=False):
        mp = self.map
        kf = KeyFrame(len(mp.keyframes), frame_idx, ts, T_wc.copy(), fl.xy, fl.octave, fl.desc,
                      ur, depth, point_ids.copy())
        # new points: stereo features without a map point, closest first
        cand = np.flatnonzero((point_ids < 0) & (depth > 0))
        close = depth[cand] < self.p.th_depth_baselines * self.cam.baseline
        cand = cand[np.argsort(depth[cand])]
        if not all_close:
            n_close = int(close.sum())
            cand = cand[:max(n_close, 100)]
        cand = cand[:self.p.max_new_points]
        if cand.size:
            uv = fl.xy[cand].astype(np.float64)
            z = depth[cand].astype(np.float64)
            Pc = np.stack([(uv[:, 0] - self.cam.cx) / self.cam.fx * z,
                           (uv[:, 1] - self.cam.cy) / self.cam.fy * z, z], 1)
            Pw = Pc @ T_wc[:3, :3].T + T_wc[:3, 3]
            ids = mp.add_points(Pw, fl.desc[cand], kf.id)
            kf.point_ids[cand] = ids
        mp.add_keyframe(kf)
        recent = mp.keyframes[-30:]
        mp.update_covisibility(kf, recent)
        return kf

    def _local_keyframes(self):
        kfs = self.map.keyframes
        if not kfs:
            return []
        last = kfs[-1]
        ids = sorted(last.covisible, key=lambda k: -last.covisible[k])[:self.p.local_keyframes]
        chosen = {last.id, *ids}
        chosen |= {k.id for k in kfs[-3:]}
        return [kfs[i] for i in sorted(chosen)]

    def _search_projection(self, T_wc, fl, ur, point_ids, radius_scale=1.0):
        """Match local map points to the frame's features by projection from the pose guess."""
        mp = self.map
        n = len(fl)
        assoc = np.full(n, -1)
        if point_ids.size == 0 or n == 0:
            return assoc
        T_cw = inv_pose(T_wc)
        P = mp.xyz[point_ids] @ T_cw[:3, :3].T + T_cw[:3, 3]
        z = P[:, 2]
        ok = z > 0.05
        u = self.cam.fx * P[:, 0] / np.where(ok, z, 1) + self.cam.cx
        v = self.cam.fy * P[:, 1] / np.where(ok, z, 1) + self.cam.cy
        ok &= (u >= 0) & (u < self.cam.width) & (v >= 0) & (v < self.cam.height)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return assoc
        mp.visible[point_ids[idx]] += 1
        tree = cKDTree(fl.xy)
        r = self.p.search_radius * radius_scale * 2.0
        dist, nb = tree.query(np.stack([u[idx], v[idx]], 1), k=8, distance_upper_bound=r)
        valid = nb < n
        nbc = np.where(valid, nb, 0)
        # per-candidate radius check with the candidate's octave scale
        scale = self.extract.scales[fl.octave[nbc]]
        valid &= dist <= self.p.search_radius * radius_scale * scale
        # stereo candidates must also agree in the right image
        urp = u[idx, None] - self.cam.bf / z[idx, None]
        st = ur[nbc] >= 0
        valid &= ~st | (np.abs(urp - ur[nbc]) <= self.p.search_radius * radius_scale * scale)
        hd = np.where(valid, hamming(mp.desc[point_ids[idx]][:, None, :], fl.desc[nbc]), 999)
        j = hd.argmin(1)
        best = hd[np.arange(len(idx)), j]
        keep = best <= self.p.match_threshold
        if self.p.projection_ratio < 1.0:  # a rival elsewhere (not the same corner) must lose
            bxy = fl.xy[nbc[np.arange(len(idx)), j]]
            far = np.linalg.norm(fl.xy[nbc] - bxy[:, None, :], axis=2) > 3.0
            second = np.where(far, hd, 999).min(1)
            keep &= best < self.p.projection_ratio * second
        cand_kp = nbc[np.arange(len(idx)), j][keep]
        cand_pt = point_ids[idx][keep]
        cand_d = best[keep]
        # one map point per feature: the closest descriptor wins
        order = np.argsort(cand_d, kind="stable")
        kp_sorted = cand_kp[order]
        _, first = np.unique(kp_sorted, return_index=True)
        winners = order[first]
        assoc[cand_kp[winners]] = cand_pt[winners]
        return assoc

    def _pose_from_assoc(self, T_guess, fl, ur, assoc):
        m = np.flatnonzero(assoc >= 0)
        if m.size < 6:
            return T_guess, m[:0], assoc
        T, inl = optimize_pose(T_guess, self.map.xyz[assoc[m]], fl.xy[m].astype(np.float64),
                               ur[m].astype(np.float64), self.inv_sigma2[fl.octave[m]], self.cam)
        out = assoc.copy()
        out[m[~inl]] = -1
        return T, m[inl], out

    def _pnp(self, fl, ur, depth, local_pts):
        """Relocalise against the local map by descriptor matching + PnP-RANSAC."""
        mp = self.map
        if local_pts.size < 10 or len(fl) < 10:
            return None
        bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        pairs = bf.knnMatch(fl.desc, mp.desc[local_pts], k=2)
        good = [(a.queryIdx, a.trainIdx) for a, *b in pairs
                if a.distance < 64 and (not b or a.distance < 0.8 * b[0].distance)]
        if len(good) < 15:
            return None
        qi = np.array([g[0] for g in good])
        ti = local_pts[np.array([g[1] for g in good])]
        ok, rvec, tvec, inl = cv2.solvePnPRansac(mp.xyz[ti], fl.xy[qi].astype(np.float64),
                                                 self.cam.K, None, iterationsCount=200,
                                                 reprojectionError=3.0, confidence=0.999,
                                                 flags=cv2.SOLVEPNP_EPNP)
        if not ok or inl is None or len(inl) < 15:
            return None
        R, _ = cv2.Rodrigues(rvec)
        T_cw = np.eye(4)
        T_cw[:3, :3], T_cw[:3, 3] = R, tvec.ravel()
        assoc = np.full(len(fl), -1)
        assoc[qi[inl.ravel()]] = ti[inl.ravel()]
        return inv_pose(T_cw), assoc

    # -----------------------------------------------------------------------------------------
    def _initialise(self, frame_idx, ts, fl, ur, depth, T_wc):
        if int((depth > 0).sum()) < 50:
            return False
        self._new_keyframe(frame_idx, ts, T_wc, fl, ur, depth, np.full(len(fl), -1),
                           all_close=True)
        self.T_last = T_wc.copy()
        self.last_kf_time = ts
        return True

    def track(self, frame_idx: int, ts: float, left: np.ndarray, right: np.ndarray) -> dict:
        t0 = time.perf_counter()
        fl, ur, depth = self._frame_features(left, right)
        info = dict(frame=frame_idx, timestamp=ts, features=len(fl),
                    stereo=int((depth > 0).sum()), keyframe=False)
        if self.state in (None, LOST):
            base = self.last_good if self.state == LOST else np.eye(4)
            if self._initialise(frame_idx, ts, fl, ur, depth, base):
                if self.state == LOST:
                    self.resets += 1
                self.state = INIT
                info.update(state=INIT, pose=self.T_last.copy(), tracked=0, keyframe=True)
            else:
                info.update(state=LOST, pose=None, tracked=0)
            info["time_s"] = time.perf_counter() - t0
            return info
        local_kfs = self._local_keyframes()
        local_pts = self.map.points_of(local_kfs)
        T_pred = self.T_last @ self.velocity
        # no velocity yet (just initialised): search wider
        scale0 = 1.0 if self.state == OK else 3.0
        assoc = self._search_projection(T_pred, fl, ur, local_pts, radius_scale=scale0)
        T, inl, assoc = self._pose_from_assoc(T_pred, fl, ur, assoc)
        if inl.size >= 10:  # refine the association from the optimised pose
            assoc = self._search_projection(T, fl, ur, local_pts)
            T, inl, assoc = self._pose_from_assoc(T, fl, ur, assoc)
        if inl.size < self.p.min_inliers:  # wider search around the prediction
            assoc = self._search_projection(T_pred, fl, ur, local_pts, radius_scale=3.0)
            T, inl, assoc = self._pose_from_assoc(T_pred, fl, ur, assoc)
        if inl.size < self.p.min_inliers:
            res = self._pnp(fl, ur, depth, local_pts)
            if res is not None:
                T, assoc = res
                T, inl, assoc = self._pose_from_assoc(T, fl, ur, assoc)
                # with a pose, a second projection search finds the rest
                if inl.size >= 10:
                    assoc = self._search_projection(T, fl, ur, local_pts)
                    T, inl, assoc = self._pose_from_assoc(T, fl, ur, assoc)
        if inl.size < self.p.min_inliers:
            self.state = LOST
            self.n_lost += 1
            self.velocity = np.eye(4)
            info.update(state=LOST, pose=None, tracked=int(inl.size))
            info["time_s"] = time.perf_counter() - t0
            return info
        self.map.found[assoc[inl]] += 1
        self.velocity = inv_pose(self.T_last) @ T
        self.T_last = T
        self.last_good = T
        self.state = OK
        info.update(state=OK, pose=T.copy(), tracked=int(inl.size))
        if self._need_keyframe(ts, inl.size, assoc, depth):
            kf = self._new_keyframe(frame_idx, ts, T, fl, ur, depth, assoc)
            self.last_kf_time = ts
            self.last_matches = int(inl.size)
            self._local_mapping(kf)
            self.T_last = kf.T_wc.copy()
            info["pose"] = kf.T_wc.copy()
            info["keyframe"] = True
        info["time_s"] = time.perf_counter() - t0
        return info

    def _need_keyframe(self, ts, n_inl, assoc, depth):
        ref = self.map.keyframes[-1]
        ids = ref.point_ids[ref.point_ids >= 0]
        min_obs = 3 if len(self.map.keyframes) > 2 else 2
        ref_tracked = int((self.map.alive[ids] & (self.map.n_obs[ids] >= min_obs)).sum())
        close = (depth > 0) & (depth < self.p.th_depth_baselines * self.cam.baseline)
        tracked_close = int((close & (assoc >= 0)).sum())
        untracked_close = int((close & (assoc < 0)).sum())
        need_close = tracked_close < 100 and untracked_close > 70
        return (ts - self.last_kf_time >= self.p.keyframe_max_gap_s
                or n_inl < 0.75 * ref_tracked or need_close or n_inl < 60)

    def _local_mapping(self, kf):
        mp = self.map
        kfs = mp.keyframes
        window_ids = sorted(kf.covisible, key=lambda k: -kf.covisible[k])[:self.p.ba_window - 1]
        window = [kfs[i] for i in sorted({kf.id, *window_ids})]
        fixed = {window[0].id} if len(window) > 1 else {kf.id}
        if kfs[0] in window:
            fixed.add(0)
        local_bundle_adjustment(window, fixed, mp, self.cam, self.inv_sigma2)
        # cull points that do not get re-observed
        recent = np.flatnonzero(mp.alive[:mp.n_points] & (mp.first_kf[:mp.n_points] <= kf.id - 2)
                                & (mp.first_kf[:mp.n_points] >= kf.id - 4))
        ratio = mp.found[recent] / np.maximum(mp.visible[recent], 1)
        bad = recent[(ratio < 0.25) | (mp.n_obs[recent] < 2)]
        mp.remove_points(bad)
