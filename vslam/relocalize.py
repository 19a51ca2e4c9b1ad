"""``vslam relocalize``: localization only, in a saved map (stereo, or one camera with --mono).

The map file is read once and never written. Per frame: while tracking, the map's points near
the reference keyframe are projected with the constant-velocity prediction and matched
(projection search with a ratio test), then the pose is optimised (stereo or mono
reprojection errors, robust); when that fails, relocalization: place-recognition candidates,
descriptor matches to their map points, PnP-RANSAC, robust refinement, a projection search
from the refined pose and a final optimisation that must keep enough inliers spread over the
image. Poses are in the map's frame; a frame that cannot be localized is reported lost, never
guessed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import CalibrationError, SequenceError, VslamError, require_at_least
from .geometry import inv_pose, rigid
from .loop import grid_cells
from .pose import optimize_pose
from .tracking import pnp_from_descriptors

TRACKING, RELOCALIZED, LOST = "tracking", "relocalized", "lost"


@dataclass
class RelocParams:
    n_features: int = 2000
    candidates: int = 5
    min_inliers_track: int = 30
    min_inliers_reloc: int = 40
    min_inliers_reloc_mono: int = 30
    min_cells: int = 5  # relocalization inliers must cover this many cells of a 4×4 grid
    local_keyframes: int = 12
    motion_radius: float = 15.0
    local_radius: float = 4.0
    stereo_tracking: bool = False  # stereo mode: also match the right image while tracking
    # (not only to relocalize)


def same_camera(a, b, tol: float = 1e-3, stereo: bool = True) -> bool:
    keys = ["fx", "fy", "cx", "cy", "width", "height"] + (["baseline"] if stereo else [])
    for k in keys:
        x, y = getattr(a, k), getattr(b, k)
        if x is None or y is None:
            if stereo and k == "baseline":
                return False
            continue
        if abs(x - y) > tol * max(abs(x), abs(y), 1.0):
            return False
    return True


class Localizer:
    def __init__(self, camera, mp, place, params: RelocParams | None = None, mono: bool = False,
                 disparity_offset: float = 0.0):
        from .tracking import Tracker, TrackerParams
        self.p = params or RelocParams()
        self.mono = mono
        self.cam = camera
        # the tracker's matching machinery, pointed at the loaded map (never at a file); its
        # stereo disparities offset as the mapper's were (the map's self-calibration)
        self.t = Tracker(camera, TrackerParams(n_features=self.p.n_features, loop_closing=False,
                                               local_radius=self.p.local_radius,
                                               mapping_after_frames=0,  # (no helper: no BA)
                                               disparity_offset=disparity_offset))
        self.t.map = mp
        self.mp, self.place = mp, place
        if place is not None:
            from .place import warm_up
            warm_up()  # (numba kernels loaded before the first frame)
        self.T_last = None
        self.velocity = np.eye(4)
        self.ref_kf = None
        self.last_pts = None  # map points matched in the last localized frame
        self._local_cache = {}  # reference keyframe -> its local map's point ids
        self._pair = None  # (left, right) images of the frame until its stereo is matched

    def _features(self, left, right):
        """Left features, and the right image's x per feature (-1: none) where this frame needs
        stereo: always with ``stereo_tracking``, otherwise only once tracking has failed (see
        :meth:`_stereo`)."""
        self._pair = None if self.mono or right is None else (left, right)
        if self._pair is not None and self.p.stereo_tracking:
            fl, ur, depth = self.t._frame_features(left, right() if callable(right) else right)
            self._pair = None
            return fl, self.t.calibrated_stereo(fl, ur, depth)[0]
        fl = self.t.extract(left)
        return fl, np.full(len(fl), -1.0, np.float32)

    def _stereo(self, fl, ur):
        """The right image's x per left feature, matched now if it was left for later."""
        if self._pair is None or not len(fl):
            return ur
        left, right = self._pair
        self._pair = None
        _, ur, depth = self.t._frame_features(left, right() if callable(right) else right, fl=fl)
        return self.t.calibrated_stereo(fl, ur, depth)[0]

    def _local_points(self):
        """The points of the reference keyframe, its best covisible keyframes and its
        neighbours in time (the map never changes here: kept per reference keyframe)."""
        pts = self._local_cache.get(self.ref_kf)
        if pts is None:
            kfs = self.mp.keyframes
            ref = kfs[self.ref_kf]
            ids = sorted(ref.covisible, key=lambda k: -ref.covisible[k])[:self.p.local_keyframes]
            near = range(max(0, ref.id - 2), min(len(kfs), ref.id + 3))
            pts = self.mp.points_of([kfs[i] for i in {ref.id, *ids, *near}])
            if len(self._local_cache) >= 16:
                self._local_cache.pop(next(iter(self._local_cache)))
            self._local_cache[self.ref_kf] = pts
        return pts

    def _set_ref(self, assoc):
        pts = assoc[assoc >= 0]
        if pts.size:
            self.ref_kf = int(np.bincount(self.mp.first_kf[pts]).argmax())

    def _track(self, fl, ur):
        t = self.t
        T_pred = rigid(self.T_last @ self.velocity)
        pts = self._local_points()
        # the motion-model search needs only the points the last frame matched (as ORB-SLAM's
        # TrackWithMotionModel); the local-map search below looks at all of them
        first = self.last_pts if self.last_pts is not None and self.last_pts.size >= 50 else pts
        assoc = t._search_projection(T_pred, fl, ur, first, self.mp.desc[first],
                                     self.p.motion_radius)
        T, inl, assoc = t._pose_from_assoc(T_pred, fl, ur, assoc)
        if inl.size < 15:
            return None
        # the local-map search from the refined pose: the points matched so far keep their
        # features, the others look for one among the features still free
        taken = np.zeros(len(fl), bool)
        taken[inl] = True
        rest = pts[~np.isin(pts, assoc[inl])]
        more = t._search_projection(T, fl, ur, rest, self.mp.desc[rest], self.p.local_radius,
                                    taken=taken)
        more[inl] = assoc[inl]
        T, inl, assoc = t._pose_from_assoc(T, fl, ur, more)
        if inl.size < self.p.min_inliers_track:
            return None
        return T, inl, assoc

    def _relocalize(self, fl, ur):
        t, mp, cam = self.t, self.mp, self.cam
        if self.place is None:
            return None
        scores = self.place.score_all(fl.desc)
        need = self.p.min_inliers_reloc_mono if (self.mono or (ur < 0).all()) \
            else self.p.min_inliers_reloc
        for k, _ in sorted(scores.items(), key=lambda x: -x[1])[:self.p.candidates]:
            cand = mp.keyframes[k]
            group = [cand] + [mp.keyframes[o] for o in sorted(
                cand.covisible, key=lambda o: -cand.covisible[o])[:5]]
            pts = mp.points_of(group)
            if pts.size < 20:
                continue
            res = pnp_from_descriptors(fl, mp, pts, cam.K, ratio=0.8, min_matches=15)
            if res is None:
                continue
            T0, qi, ti = res
            T, m = optimize_pose(T0, mp.xyz[ti], fl.xy[qi].astype(float), ur[qi].astype(float),
                                 t.inv_sigma2[fl.octave[qi]], cam)
            if m.sum() < 15:
                continue
            self.ref_kf = k
            wide = self._local_points()
            t._grid = None
            assoc = t._search_projection(T, fl, ur, wide, mp.desc[wide], 2 * self.p.local_radius)
            T, inl2, assoc = t._pose_from_assoc(T, fl, ur, assoc)
            if inl2.size < need:
                continue
            cells = grid_cells(fl.xy[inl2], cam.width, cam.height)
            if cells < self.p.min_cells:
                continue
            return T, inl2, assoc
        return None

    def localize(self, left, right=None) -> dict:
        """Localize one frame: ``left`` grey image; ``right`` the right grey image, or a
        function returning it (read only if this frame needs stereo), or None (one camera)."""
        t0 = time.perf_counter()
        fl, ur = self._features(left, right)
        self.t._grid = None
        res, state = None, LOST
        if self.T_last is not None and len(fl):
            res = self._track(fl, ur)
            state = TRACKING if res is not None else LOST
        if res is None and len(fl):
            ur = self._stereo(fl, ur)
            res = self._relocalize(fl, ur)
            state = RELOCALIZED if res is not None else LOST
        if res is None:
            self.T_last, self.velocity, self.last_pts = None, np.eye(4), None
            return dict(state=LOST, pose=None, inliers=0, time_s=time.perf_counter() - t0)
        T, inl, assoc = res
        self.velocity = (rigid(inv_pose(self.T_last) @ T) if state == TRACKING
                         else np.eye(4))
        self.T_last = T
        self.last_pts = assoc[inl]
        self._set_ref(assoc)
        return dict(state=state, pose=T, inliers=int(inl.size), time_s=time.perf_counter() - t0)


def run_relocalize(map_path, seq, out, mono: bool = False, allow_other_camera: bool = False,
                   reverse: bool = False, max_frames: int | None = None, start: int = 0,
                   force: bool = False,
                   progress: bool = True, params: RelocParams | None = None) -> dict:
    from .fileio import atomic_dir, write_json, write_text
    from .io.mapfile import load_map, unpack_map
    from .io.trajectory import Trajectory, format_kitti, format_tum
    from .runtime import collector_paused
    require_at_least(max_frames, "max_frames", 1)
    md = load_map(map_path)
    from .camera import StereoCamera
    map_cam = StereoCamera.from_dict(md.header["camera"], str(map_path))
    if not mono and not seq.has_right:
        raise SequenceError(f"{seq.path}: no right images; use --mono for one camera")
    if not allow_other_camera and not same_camera(map_cam, seq.camera, stereo=not mono):
        raise CalibrationError(
            f"{seq.path}: camera differs from the map's (map fx={map_cam.fx:g} cx={map_cam.cx:g} "
            f"{map_cam.width}x{map_cam.height}, sequence fx={seq.camera.fx:g} "
            f"cx={seq.camera.cx:g} {seq.camera.width}x{seq.camera.height}); "
            f"--allow-other-camera to use it anyway")
    mp, place = unpack_map(md)
    if not mp.keyframes:
        raise VslamError(f"{map_path}: the map has no keyframes")
    if place is None:  # (the first frame has no pose to track from: it must be recognised)
        raise VslamError(f"{map_path}: the map has no place-recognition index (it was made "
                         f"with --no-loops), which relocalization needs to find its first "
                         f"pose; map again without --no-loops")
    # the mapper's disparity offset belongs to its rig: not carried to another camera
    offset = (float(md.header.get("disparity_offset_px", 0.0))
              if same_camera(map_cam, seq.camera) else 0.0)
    loc = Localizer(seq.camera if allow_other_camera else map_cam, mp, place, params, mono,
                    offset)
    if not 0 <= start < len(seq):
        raise VslamError(f"--start {start}: the sequence has {len(seq)} frames")
    stop = len(seq) if max_frames is None else min(len(seq), start + max_frames)
    order = list(range(start, stop))
    order = order[::-1] if reverse else order
    n = len(order)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n, desc="relocalize", unit="frame", mininterval=0.5, disable=None)
    rows, poses, stamps = [], [], []
    t_start = time.perf_counter()
    # the right image is read only for the frames that relocalize (or all, stereo_tracking)
    with collector_paused():  # (see vslam.runtime)
        for f in seq.prefetch(order, depth=False, right=False):
            r = loc.localize(f.left_gray, None if mono else (lambda i=f.index: seq.right_gray(i)))
            rows.append(dict(frame=f.index, timestamp=f.timestamp, state=r["state"],
                             inliers=r["inliers"], time_ms=1000 * r["time_s"]))
            if r["pose"] is not None:
                poses.append(r["pose"])
                stamps.append(f.timestamp)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(state=r["state"], inl=r["inliers"])
    wall = time.perf_counter() - t_start
    if bar is not None:
        bar.close()
    states = [r["state"] for r in rows]
    times = np.array([r["time_ms"] for r in rows])
    first = next((r["time_ms"] for r in rows if r["state"] != LOST), None)
    summary = dict(map=str(map_path), map_id=md.map_id, sequence=str(seq.path), mono=mono,
                   reverse=reverse, frames=n, localized=int(sum(s != LOST for s in states)),
                   tracking=states.count(TRACKING), relocalized=states.count(RELOCALIZED),
                   lost=states.count(LOST), localized_fraction=sum(s != LOST for s in states) / n,
                   median_ms=float(np.median(times)) if n else 0.0,
                   first_localized_ms=first, wall_s=wall)
    order_idx = np.argsort(stamps)
    traj = Trajectory(np.array(stamps)[order_idx], np.array(poses)[order_idx]) if poses \
        else Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
    metrics = None
    gt = seq.ground_truth()
    origin = md.header.get("T_world_map")
    with atomic_dir(Path(out), force) as tmp:
        write_text(tmp / "trajectory.tum", format_tum(traj))
        write_text(tmp / "trajectory.kitti", format_kitti(traj))
        write_text(tmp / "status.csv", "frame,timestamp,state,inliers,time_ms\n" + "".join(
            f"{r['frame']},{r['timestamp']:.6f},{r['state']},{r['inliers']},{r['time_ms']:.2f}\n"
            for r in sorted(rows, key=lambda r: r["frame"])))
        if gt is not None and origin is not None and len(traj):
            metrics = _errors_in_map_frame(traj, gt, seq.T_world_gt, np.array(origin), rows, tmp)
            summary["errors"] = metrics
        write_json(tmp / "status.json", dict(summary=summary, frames=rows))
        write_json(tmp / "metrics.json", dict(summary=summary, metrics=metrics))
    return summary


def _errors_in_map_frame(traj, gt, T_world_gt, T_world_map, rows, outdir):
    """Position/rotation errors with the ground truth expressed in the map's frame (no
    alignment: the map frame is the reference)."""
    from .geometry import rotation_angle
    from .plotting import plot_trajectory_errors
    G = inv_pose(T_world_map) @ T_world_gt @ gt.poses
    idx = np.searchsorted(gt.timestamps, traj.timestamps)
    idx = np.clip(idx, 0, len(gt) - 1)
    ok = np.abs(gt.timestamps[idx] - traj.timestamps) < 1e-3
    E = inv_pose(G[idx[ok]]) @ traj.poses[ok]
    pos = np.linalg.norm(traj.poses[ok][:, :3, 3] - G[idx[ok]][:, :3, 3], axis=1)
    rot = np.degrees(rotation_angle(E[:, :3, :3]))
    P = G[idx[ok]][:, :3, 3]
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    plot_trajectory_errors(outdir / "trajectory.png", G[:, :3, 3], traj.poses[ok][:, :3, 3],
                           pos, dist, f"relocalized in the map frame: median error "
                           f"{np.median(pos):.3f} m")
    return dict(frames=int(ok.sum()), median_m=float(np.median(pos)), mean_m=float(pos.mean()),
                p95_m=float(np.percentile(pos, 95)), max_m=float(pos.max()),
                over_0_5m_fraction_of_all=float((pos > 0.5).sum() / len(rows)),
                median_deg=float(np.median(rot)))
