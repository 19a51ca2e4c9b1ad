"""``vslam map``: run stereo tracking + local mapping over a sequence and write the results."""
from __future__ import annotations

import resource
import time
from collections import deque
from pathlib import Path

import numpy as np

from .errors import SequenceError, require_at_least
from .fileio import atomic_dir, atomic_path, write_json, write_text
from .geometry import inv_pose
from .io.trajectory import Trajectory, format_kitti, format_tum
from .io.mapfile import save_map
from .runtime import collector_paused
from .tracking import Tracker, TrackerParams

FEATURES_AHEAD = 3  # frames whose features are made ahead of the one being tracked: while
# tracking waits for a local BA, the other core makes the features of the frames after it.
# Frame loop, ms a frame, 1 / 3 ahead (three alternating runs each, 2 cores): u1 lap 1
# 31.6-32.7 / 28.8-29.8 (cores busy 1.55 / 1.67), lr1 28.4-29.5 / 26.3-27.0, KITTI seq1_51
# 59.9-61.5 / 57.6-61.3; 5 or 8 ahead as 3. The same features, in the same order: the same run.
# 3 / 8 ahead, whole run (alternating): corridor seed 51 58.0, 53.4 / 54.5, 47.9 ms a frame
# but 64-65 / 60 loops (ATE 0.007-0.011 / 0.012-0.014 m), corridor seed 9 61.3 / 55.9, living
# room seed 31 40.2, 41.2 / 43.0, 41.8: the local BA the next frame waits for gets less CPU


def write_ply(path: Path, xyz: np.ndarray) -> None:
    import open3d as o3d
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pc, write_ascii=False):
            raise OSError(f"{path}: could not write point cloud")


def run_map(seq, out, params: TrackerParams | None = None, max_frames: int | None = None,
            force: bool = False, progress: bool = True) -> dict:
    require_at_least(max_frames, "max_frames", 1)
    if not seq.has_right or not seq.camera.is_stereo:
        raise SequenceError(f"{seq.path}: vslam map needs a stereo sequence (left and right "
                            f"images and a baseline)")
    t_setup = time.perf_counter()
    tracker = Tracker(seq.camera, params)  # (its helper process and compiled kernels)
    startup = time.perf_counter() - t_setup
    with collector_paused():  # (everything imported and loaded by now)
        return _run(seq, tracker, startup, out, max_frames, force, progress)


def _run(seq, tracker, startup, out, max_frames, force, progress) -> dict:
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    rows, refs = [], []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n, desc="map", unit="frame", mininterval=0.5, disable=None)
    t_start = time.perf_counter()
    # peak RSS so far: libraries, compiled kernels, the helper started (memory growth is
    # measured from here)
    rss_start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    frames = seq.prefetch(range(n), depth=False, ahead=FEATURES_AHEAD + 2)
    # the next frames' features are made while this one is tracked (in order, one at a time)
    ahead = deque()

    def top_up():
        while len(ahead) < FEATURES_AHEAD:
            nxt = next(frames, None)
            if nxt is None:
                return
            ahead.append((nxt, tracker.features_ahead(nxt.left_gray, nxt.right_gray)))
    top_up()
    for i in range(n):
        f, features = ahead.popleft()
        top_up()
        info = tracker.track(i, f.timestamp, f.left_gray, f.right_gray, features)
        kfs = tracker.map.keyframes
        if info["pose"] is not None and kfs:
            ref = kfs[-1]
            # (reference keyframe, pose relative to it, inliers to refit a non-keyframe with)
            refs.append((ref.id, inv_pose(ref.T_wc) @ info["pose"],
                         None if info["keyframe"] else tracker.last_observations))
        else:
            refs.append(None)
        rows.append({k: v for k, v in info.items() if k != "pose"})
        if bar is not None:
            bar.update(1)
            bar.set_postfix(state=info["state"], kf=len(kfs), pts=int(tracker.map.alive.sum()))
    # peak RSS of the frame loop itself, before the final global BA (its GTSAM problem over
    # the whole map is a passing peak of its own)
    rss_loop = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tracker.finish()
    if bar is not None:
        bar.close()
    kfs = tracker.map.keyframes
    # final poses: every frame follows its reference keyframe after local (and global) BA,
    # then is refitted to its own observations of the final map
    poses, stamps, lost = [], [], []
    last = np.eye(4)
    n_refit = 0
    for i, r in enumerate(refs):
        if r is None:
            lost.append(True)
            poses.append(last)
        else:
            lost.append(False)
            ref_id, rel, obs = r
            last = kfs[ref_id].T_wc @ rel
            if obs is not None and tracker.p.refit_frames:
                T = tracker.refit_frame(last, obs)
                if T is not None:
                    last = T
                    n_refit += 1
            poses.append(last)
        stamps.append(rows[i]["timestamp"])
    wall = time.perf_counter() - t_start  # the whole run: tracking, final BA, refits
    poses = np.stack(poses)
    stamps = np.array(stamps)
    lost = np.array(lost)
    tracked = Trajectory(stamps[~lost], poses[~lost])
    loops = []
    if tracker.loop is not None:
        for lp in tracker.loop.loops:
            loops.append(dict(query_keyframe=lp.query, match_keyframe=lp.match,
                              query_frame=kfs[lp.query].frame, match_frame=kfs[lp.match].frame,
                              inliers=lp.inliers, correction_m=lp.correction_m,
                              correction_deg=lp.correction_deg,
                              T_match_query=lp.T_match_query.tolist()))
    summary = dict(frames=n, keyframes=len(kfs), map_points=int(tracker.map.alive.sum()),
                   two_view_points=tracker.n_triangulated, ba_held=tracker.n_ba_held,
                   ba_dropped=tracker.n_ba_dropped, ba_skipped=tracker.n_ba_skipped,
                   fused_observations=tracker.n_fused_obs, merged_points=tracker.n_merged,
                   loop_fused_observations=tracker.loop.fused if tracker.loop else 0,
                   loop_merged_points=tracker.loop.merged if tracker.loop else 0,
                   global_ba=tracker.global_ba_info, frames_refitted=n_refit,
                   loops=len(loops),
                   loop_rejections=dict(tracker.loop.rejected) if tracker.loop else None,
                   pose_graph_s=tracker.loop.pgo_seconds if tracker.loop else None,
                   loop_max_block_s=tracker.loop.max_block_s if tracker.loop else None,
                   loop_max_detect_s=tracker.loop.max_detect_s if tracker.loop else None,
                   loop_max_correct_s=tracker.loop.max_correct_s if tracker.loop else None,
                   disparity_offset=tracker.offset_info
                   or dict(px=0.0, estimated=False, keyframes=len(kfs)),
                   lost_frames=int(lost.sum()), resets=tracker.resets, startup_s=startup,
                   wall_s=wall,
                   ms_per_frame=1000 * wall / max(n, 1),
                   peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                   rss_at_start_mb=rss_start, rss_frame_loop_peak_mb=rss_loop,
                   # the helper processes' (GTSAM solves), once they have exited: the largest
                   helper_peak_rss_mb=resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
                   / 1024)
    with atomic_dir(out, force) as tmp:
        write_text(tmp / "trajectory.tum", format_tum(tracked))
        write_text(tmp / "trajectory.kitti", format_kitti(Trajectory(stamps, poses)))
        kft = Trajectory(np.array([k.timestamp for k in kfs]),
                         np.stack([k.T_wc for k in kfs])) if kfs else Trajectory([], [])
        write_text(tmp / "keyframes.tum", format_tum(kft))
        origin = _map_in_world(seq, kfs)
        header = save_map(tmp / "saved.map", tracker, seq.camera, dict(
            source=dict(sequence=str(seq.path), kind=getattr(seq, "kind", None), frames=n),
            T_world_map=origin, disparity_offset_px=tracker.disparity_offset))
        summary["map_id"] = header["map_id"]
        write_ply(tmp / "points.ply", tracker.map.xyz[tracker.map.live_points])
        for r, l in zip(rows, lost):
            r["lost"] = bool(l)
        write_json(tmp / "stats.json", dict(sequence=str(seq.path), summary=summary,
                                            loops=loops, frames=rows))
        gt = seq.ground_truth()
        metrics = None
        if gt is not None and len(tracked) >= 3:
            metrics = evaluate_against(tracked, gt, tmp)
            summary["metrics"] = metrics
        write_json(tmp / "metrics.json", dict(summary=summary, metrics=metrics))
    return summary


def _map_in_world(seq, kfs):
    """The map frame in the sequence's world frame, when ground truth exists: the SE3 that best
    aligns the keyframes to their ground truth (so later runs are compared with the map as
    built, its drift spread rather than piled up at the end). None without ground truth."""
    from .metrics import associate, umeyama
    gt = seq.ground_truth()
    if gt is None or len(kfs) < 3:
        return None
    # by timestamp: ground truth need not have a pose for every frame (EuRoC's starts later)
    ik, ig = associate(np.array([k.timestamp for k in kfs]), gt.timestamps, 0.01)
    if len(ik) < 3:
        return None
    G = gt.poses[ig]
    P = np.stack([kfs[i].T_wc[:3, 3] for i in ik])
    try:
        R, t, _ = umeyama(P, G[:, :3, 3])
    except Exception:  # noqa: BLE001 - degenerate (all keyframes in one spot)
        return None
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, t
    return (seq.T_world_gt @ A).tolist()


def evaluate_against(est: Trajectory, gt: Trajectory, outdir: Path) -> dict:
    from . import metrics as M
    from .plotting import plot_trajectory_errors
    ate, aligned, ref = M.ate(est, gt, "se3")
    ate_none, _, _ = M.ate(est, gt, "none")
    total = ref.path_length()
    kit = M.too_short_for_segments(total)
    if kit is None:
        kit = M.kitti_odometry(est, gt, lengths=M.default_segment_lengths(total),
                               step=M.default_segment_step(len(gt)))
    rpe = M.rpe(est, gt, 1, "frames", "trans")
    plot_trajectory_errors(outdir / "trajectory.png", ref.positions, aligned.positions,
                           ate.errors, ref.distances(),
                           f"vslam map: ATE {ate.stats['rmse']:.3f} m (SE3-aligned)")
    return dict(ate_se3=ate.to_dict(), ate_unaligned=ate_none.to_dict(), kitti=kit,
                rpe_1_frame=rpe.to_dict())
