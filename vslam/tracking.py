"""Stereo tracking and local mapping (ORB-SLAM2 style, synchronous): motion model + projection
search into the local map, robust pose optimisation, PnP-RANSAC when that fails, keyframe
decisions, new stereo map points, local bundle adjustment, map-point culling, and recovery from
tracking loss by a new local map joined to the last good pose."""
from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import cv2
import numpy as np

from . import features, pose, triangulate
from .features import Features, ORBExtractor, ORBParams, stereo_match, two_nearest
from .geometry import inv_pose, rigid, rotation_angle
from .map import KeyFrame, Map
from .optimize import (apply_ba, ba_problem, ba_result, ba_task, drop_gross_outliers,
                       drop_weak_points, reprojection_inliers, solve_ba, thin_observations)
from .pose import optimize_pose
from .runtime import lower_thread_priority
from .selfcal import apply_offset, disparity_residuals, estimate_offset
from .triangulate import TriangulationParams, triangulate_pair

OK, LOST, INIT = "tracking", "lost", "initialised"
FEATURE_THREADS_NICER = 5  # the feature threads' niceness above the process's (Tracker)


def pnp_from_descriptors(fl, mp, pts, K, ratio: float = 0.8, max_dist: int = 64,
                         min_matches: int = 15, iterations: int = 200):
    """A frame's pose from map points ``pts`` alone: descriptor matches (ratio test) then
    EPnP-RANSAC (3 px). Returns (T_wc, feature indices, point ids) of the RANSAC inliers, or
    None with fewer than ``min_matches``. Shared by tracking recovery, loop verification and
    relocalization."""
    if len(pts) < min_matches or len(fl) < min_matches:
        return None
    best, d1, d2 = two_nearest(fl.desc, mp.desc[pts])
    qi = np.flatnonzero((d1 < max_dist) & (d1 < ratio * d2))
    if len(qi) < min_matches:
        return None
    ti = pts[best[qi]]
    ok, rvec, tvec, inl = cv2.solvePnPRansac(mp.xyz[ti], fl.xy[qi].astype(np.float64), K, None,
                                             iterationsCount=iterations, reprojectionError=3.0,
                                             confidence=0.999, flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < min_matches:
        return None
    R, _ = cv2.Rodrigues(rvec)
    T_cw = np.eye(4)
    T_cw[:3, :3], T_cw[:3, 3] = R, tvec.ravel()
    inl = inl.ravel()
    return inv_pose(T_cw), qi[inl], ti[inl]


@dataclass
class TrackerParams:
    n_features: int = 2000
    fast_threshold: int = 7  # low: the grid keeps each cell's strongest corners anyway
    fast_threshold_high: int = 20  # an image this threshold alone fills (it finds every
    # corner the extractor keeps before the grid picks: 2 x n_features) is taken at it, as
    # ORB-SLAM takes its cells at 20 (vslam.features.ORBExtractor; 0 = never). KITTI seq1_51
    # fills it in every image, the rendered rooms in none (they stay at fast_threshold).
    # KITTI, 7 / 20: ATE 0.025 / 0.026 m as is, 0.025-0.085 (mean 0.058) / 0.026 (all four)
    # over bench_vslam's four perturbed runs, and started 1, 2, 3, 4 or 6 frames later (where
    # the self-calibration reads under its threshold) 0.102, 0.082, 0.097, 0.093, 0.088 /
    # 0.087, 0.079, 0.074, 0.067, 0.070 m (t_err 0.76-0.85 / 0.70-0.77 %); its features
    # cost ~15 ms less CPU a frame (the frame loop, bound by tracking and the local BA, no
    # faster)
    fast_threshold_min: int = 4  # bare frames (under 400 corners per 640×480 at fast_threshold)
    oversample: float = 2.0
    stereo_ratio: float = 0.8  # a stereo match must beat any other on its row by this ratio
    # (repeated texture: 1.0 let book spines match their neighbours; lap-1 ATE 0.23 -> 0.10 m)
    stereo_half_spread: int | None = 1  # occlusion-boundary check (features.stereo_match).
    # Lap-1 ATE off / 1 / 0 px: living room 0.041 / 0.043 / 0.017 m, office 0.175 / 0.098 /
    # 0.216, KITTI seq1_51 0.085 / 0.069 / 0.122
    stereo_repeat_gap: int | None = 44  # a copy of repeated texture (features.stereo_match).
    # ATE without loop closing, off / 44, mean of four runs (as is, and three with a random
    # 1.2 % of stereo matches dropped: one run moves by ±20 % under any such perturbation):
    # corridor (unseen, seed 9) lap 1 0.300 / 0.225 m (t_err 2.19 / 1.48 %, 226 / 169
    # keyframes), office 0.134 / 0.106, living room 3 laps 0.081 / 0.076, KITTI seq1_51
    # 0.0791 / 0.0796
    stereo_window_mean: bool = False  # SAD of zero-mean windows (features.stereo_match):
    # half the disparity error against rendered depth, no bias by pyramid level. ATE without
    # loop closing, off / on, mean of four runs (as is and three with a random 1.2 % of stereo
    # matches dropped): corridor seed 9 lap 1 0.209 / 0.105 m (t_err 1.40 / 0.81 %), office
    # 0.122 / 0.111, but living room 3 laps 0.072 / 0.081 and KITTI seq1_51 0.077 / 0.081
    # (t_err 0.751 / 0.752 %): worse on the two sequences the issue names, so off. (With the
    # occlusion check on zero-mean halves too, which passes most T-junctions: KITTI 0.097,
    # living room 0.095.) Eight sequences, the same way: two corridors 0.50 / 0.67 of the
    # centre rule's ATE, three living rooms 1.18-1.40, KITTI and two offices 0.91-1.09
    disparity_offset: float | None = None  # pixels added to every stereo disparity (a rig
    # calibrated a little off; vslam.selfcal). None: read once from the map (below), and
    # applied only if it is at least disparity_offset_min; a number: that, from the first
    # frame (0 = none). KITTI seq1_51 reads +0.11 px at frame 12 and applies it: ATE without
    # loop closing 0.074 -> 0.024-0.027 m (t_err 0.73 -> 0.61-0.63 %). The rendered rigs read
    # +0.02-0.05 (not applied) or never gather enough. A corridor that applies what its
    # young map reads (+0.10-0.16 as the mean of observations, the estimate before) moves
    # its ATE without loop closing less than its run-to-run spread, but with loops, where
    # the rest of the error is small, doubles to quadruples it (seed 9: 0.017 -> 0.036 m,
    # seed 51: 0.010 -> 0.028-0.045). --disparity-offset 0 turns it off
    disparity_offset_min: float = 0.075  # an estimate smaller than this is not applied. The
    # readings (median over points, vslam.selfcal), at the keyframe where each is read: the
    # seven rendered rigs of bench_vslam, which need none, +0.018-0.051 (corridors seed 9
    # +0.051, seed 51 +0.043; rooms +0.018-0.031; office +0.032); KITTI seq1_51 +0.109
    disparity_offset_samples: int = 1000  # it is read at the first keyframe whose map has
    # this many far stereo observations of well-triangulated points ...
    disparity_offset_span: float = 10.0  # ... (observers at least this many baselines apart)
    disparity_offset_keyframes: int = 60  # ... and given up after this many keyframes
    th_depth_baselines: float = 40.0  # "close" points: depth below this many baselines
    stereo_factor_baselines: float = 40.0  # local BA: observations further than this many
    # baselines are monocular factors: a fraction of a pixel of disparity error is a large
    # depth error there; 0 = stereo for all. Lap ATE measured for 0 / 40 / 20: KITTI seq1_51
    # 0.144 / 0.088 / 0.046 m, corridor 0.67 / 0.22 / 0.20, living room 0.044 / 0.043 / 0.038,
    # office 0.063 / 0.129 / 0.105, 320×240 two laps with loops 0.098 / 0.075 / 0.130.
    # Again (S35, without loop closing), 40 / 30 / 25 / 20 / 12: KITTI seq1_51 0.0245 / 0.044
    # / 0.022 / 0.031 / 0.059 m, started 1-6 frames later 0.071-0.088 / 0.074-0.098 /
    # 0.077-0.099 / 0.046-0.070 / 0.021-0.089 (trajectory length 0.44 % / - / - / 0.32 % /
    # -0.25 % off, from 6 frames later; ORB-SLAM3 0.20 %); living room 3 laps 0.063 / - / - /
    # 0.174, office 0.087 / - / - / 0.165
    ba_max_turn_deg: float = 1.0  # local BA turning a free keyframe further: solved again ...
    ba_pose_prior_deg: float = 1.0  # ... with a weak prior on the free poses (0 = never) ...
    ba_pose_prior_m: float = 0.1  # ... sigmas in degrees and metres. Lap-1 ATE without / with
    # (max turn 2° / 1°): corridor 0.91 / 0.24 / 0.10 m, KITTI seq1_51 0.085 (no BA re-solved),
    # living room 0.039 / 0.042 / 0.043, office 0.097 / 0.095 / 0.095
    init_agree: float = 0.8  # the frame after (re)initialisation: descriptor PnP's pose
    # replaces the zero-motion search's unless that explains this fraction of PnP's inliers
    motion_radius: float = 15.0  # frame-to-frame search radius, pixels at level 0
    local_radius: float = 4.0  # local-map search radius from the tracked pose, pixels at level 0
    max_hamming: int = 80  # max Hamming distance of a projection match
    ratio: float = 0.85  # best < ratio · best elsewhere in the window (repeated texture)
    min_inliers: int = 20
    local_keyframes: int = 12  # keyframes whose points form the local map
    ba_window: int = 7  # keyframes optimised in local BA (their other observers are held fixed)
    # Measured (S35, KITTI without loop closing), 5 / 7 / 10: seq1_51 ATE 0.0275 / 0.0245 /
    # 0.0238 m, started 1-6 frames later 0.075-0.084 / 0.071-0.088 / 0.071-0.087; 5 took
    # 51-64 ms a frame against 7's 56-74 (three alternating pairs): no clear gain, and
    # ORB-SLAM3's frame loop there is ~46 ms; the renders were not measured
    ba_lambda_min: float = 0.0  # the smallest damping local BA's LM may use (0 = GTSAM's
    # 1e-5 floor). 0.1 cuts the rejected tries far mono points of little parallax cause: lap 1
    # without loops, 0 / 0.1: corridor ATE 0.309 / 0.191 m and 418 / 350 ms a frame, living
    # room 0.0625 / 0.0616 m, KITTI seq1_51 0.0685 / 0.0736 m and 474 / 431 ms; but with loops
    # on the living room it let in a loop 5.8 deg off (bench_loops, 3 laps): off
    ba_relative_tol: float = 1e-3  # local BA stops when an LM iteration gains less than this
    # fraction of the error (GTSAM's default 1e-5 ran all 8 iterations for the last 0.1 %):
    # KITTI seq1_51 6.3 -> 3.8 iterations, 223 -> 164 ms/frame, ATE 0.0855 -> 0.085 m;
    # living room lap-1 ATE 0.047 -> 0.041 m
    ba_fixed: int = 10  # at most this many fixed observer keyframes
    ba_skip_consecutive: bool = True  # a keyframe made on the frame right after one whose
    # local BA ran gets none of its own; the next keyframe's BA (its window holds both)
    # adjusts it. ORB-SLAM's local mapping, still busy with one keyframe when the next
    # comes, likewise skips a BA. KITTI seq1_51 makes 32 keyframes in 51 frames and skips
    # 9 BAs: ATE 0.0258 -> 0.0245 m, t_err 0.614 -> 0.605 %, 76.8-90.1 (median 81.9) ->
    # 65.8-74.9 (71.2) ms a frame over five alternating runs each; started 1, 2, 3, 4, 6
    # frames later 0.087, 0.079, 0.074, 0.067, 0.070 -> 0.088, 0.077, 0.074, 0.073, 0.071 m.
    # The renders make a keyframe every 7-9 frames on average and skip few. Without loop
    # closing (deterministic), ATE: office seed 41 0.265 -> 0.304 m (its lap 1 0.069 ->
    # 0.088), corridor seed 9 0.241 -> 0.314, living room seed 31 0.066 -> 0.057, corridor
    # seed 51 0.250 -> 0.188 (its lap 1 0.078 -> 0.064), seed 9's lap 1 0.248 -> 0.242;
    # living room 3 laps, office 1 lap, seed 71 and seed 31's lap 1 the same. With loop
    # closing: 0.007-0.018 m (office seed 41 0.051), as run-to-run noise moves them anyway
    # Tried: skipping a keyframe's BA within 2 / 3 frames of the last one given a BA (14-15
    # skipped): KITTI seq1_51 0.0245 -> 0.085 / 0.088 m, 59 -> 68 / 48 ms a frame (one run
    # each); started 1, 2, 3, 4, 6 frames later 0.088, 0.077, 0.078, 0.073, 0.071 -> (2)
    # 0.088, 0.082, 0.089, 0.069, 0.067 m; faster, but worse than ORB-SLAM3 on seq1_51
    ba_min_parallax_deg: float = 1.0  # local BA leaves out points seen only monocularly
    # whose rays are under this many degrees apart (0 = keep all): their depth is all but
    # free, LM rejects try after try on them, and they tell the poses little. Lap 1 without
    # loops, 0 / 1: corridor ATE 0.309 / 0.040 m and 245 / 124 ms a frame, living room
    # 0.043 / 0.032 m, office 0.098 / 0.112 m, KITTI seq1_51 0.0685 / 0.0744 m and
    # 347 / 262 ms; 20-30 % of a local BA's points are such
    ba_ordering: str = "points_first"  # GTSAM elimination ordering: points, then poses
    # (the Schur complement), or one of GTSAM's ("METIS", "COLAMD"). Measured on KITTI
    # seq1_51: 262 -> 228 ms a frame against METIS, same poses; corridor: the same time
    max_new_points: int = 800
    min_new_points: int = 100  # fewer close ones: the nearest far ones make up this many ...
    min_kf_points: int = 0  # > 0: a keyframe tracking under a third of this many
    # points takes far stereo points until it sees this many (scaled down for images under
    # 640×480). Off by default: 600 cut one corridor lap's drift 1.46 -> 0.20 m but raised
    # KITTI seq1_51's ATE 0.095 -> 0.119 m and the living room's 3-lap drift 0.17 -> 0.38 m
    keyframe_max_gap_s: float = 1.0
    keyframe_track_fraction: float = 0.67  # a keyframe also when a frame tracks under this
    # fraction of the most points any frame has tracked since the last keyframe (0 = never).
    # ORB-SLAM's rule compares with the reference keyframe's points seen twice; a keyframe
    # made where tracking was already thin (a bare wall) sets that bar low, and the frames
    # after it can lose most of the points they started with and never reach it. A rendered
    # living room (u1, lap 1) went 14 frames with no keyframe while its tracked points fell
    # 336 -> 143 and gained 1.9 degrees of yaw error. Measured (geometric means of the ATE
    # ratio to the rule's absence; drift is a chaotic function of when keyframes come, so
    # single runs swing 3x either way): tools/bench_vslam.py's seven rendered lap-1 runs,
    # 0.73 without loop closing and 0.66 with it (u1 0.066 -> 0.015 m, office 0.086 -> 0.112);
    # twelve other renders (three worlds, seeds 101-209), 0.93 without and 0.79 with loop
    # closing (seven better by over 3 %, one within 3 %, four worse: the worst a corridor
    # 0.080 -> 0.244 m, two by about 1 mm); KITTI seq1_51 unchanged (it makes keyframes often
    # anyway). On the twelve, 0.5 gave 1.18 and 0.8 0.90 without loop closing; 0.75 made two
    # more keyframes early on KITTI, whose disparity offset, read at the eighth keyframe,
    # then read +0.04, under ``disparity_offset_min``
    triangulate: bool = True  # also points from pairs of keyframes (far texture); False =
    triangulation: object = None  # stereo points only. TriangulationParams (None = defaults)
    fuse_neighbours: int = 0  # local mapping fuses the new keyframe with this many covisible
    # ones (ORB-SLAM's search in neighbours; 0 = off). Measured lap-1 ATE off / 10: living
    # room 0.043 / 0.027 m, corridor 0.309 / 0.272 (162 -> 298 keyframes), office 0.098 /
    # 0.153, KITTI seq1_51 0.069 / 0.109 (merges alone 0.133 / 0.093, added observations
    # alone 0.154 / 0.108): no consistent gain, so off; loops fuse their two places anyway
    fuse_radius: float = 3.0  # pixels at the feature's level
    fuse_max_hamming: int = 50
    covis_local: bool = False  # a new keyframe's covisibility also looked up among the
    # previous keyframe's covisible ones (old places it tracked), not only the last 30. 3 laps
    # with loops, off / on: living room 0.0131 / 0.0161 m (69 / 13 loops), corridor 0.0229 /
    # 0.0255 (270 / 16 loops, pose graphs 164 / 11 s): off
    loop_closing: bool = True
    refit_frames: bool = True  # after the run, every frame's pose refitted to the final map
    global_ba_iterations: int = 10  # after a run that closed loops: global BA (0 = none)
    global_ba_relative_tol: float = 1e-3  # a round stops when an iteration gains less than
    # this fraction of the error
    global_ba_rounds: int = 3  # global BA again after its outliers are removed (the
    # observations left out as gross outliers are looked at again too). Corridor 3 laps,
    # keyframe ATE after round 1 / 2 / 3: 0.0254 / 0.0208 / 0.0194 m (10, 8, 5 iterations);
    # all frames, 2 rounds: 0.0201 m, 3 rounds: 0.0175 m (one run each; ~8 s more at the end)
    global_ba_more_outliers: float = 0.001  # a round after the second only when the one
    # before removed at least this fraction of its observations as outliers: a third round
    # re-solved from a map where almost nothing was removed gains nothing. Keyframe ATE after
    # round 2 / 3, with the outliers round 2 removed (tools/bench_vslam.py's loop-closed
    # renders): corridor seed 9 0.0152 / 0.0148 m (415 of 315k observations, 0.13 %: kept),
    # office seed 41 0.0512 / 0.0508 (25 of 67k: skipped, 1.0 s saved), corridor seed 51
    # 0.0077 / 0.0077 (107 of 189k: 3.1 s saved), living room seed 31 0.0096 / 0.0096 (1 of
    # 55k: 1.25 s saved); the others stop after round 2 anyway
    global_ba_max_observations: int = 30  # a point seen more often takes part in it with
    # this many observations, spread evenly over its observers (optimize.thin_observations;
    # 0 = all). The global BA of one tracked map each, with all / 40 / 30 / 20 / 12:
    # corridor seed 9 (points seen up to 112 times): keyframe ATE 0.0127 / - / 0.0103 /
    # 0.0096 / 0.0090 m in 30.7 / - / 27.4 / 26.7 / 21.6 s; its lap 1 alone 0.0150 / - /
    # 0.0136 m in 8.9 / - / 8.5 s; corridor seed 51 0.0141 / 0.0141 / 0.0142 m (another of
    # its maps: 0.0087 / - / - / 0.0102 / 0.0124, hence not lower); office seed 41 0.0512 /
    # 0.0512 / 0.0513 (another: 0.0471 / - / - / 0.0471 / 0.0506); living room seeds 31, 71
    # and 3 laps: no point seen more than 30 times. Tried (S35): points seen twice left out
    # of it (moved with their first observer): living room seed 31 13.5 % of the
    # observations, 1.85 -> 1.53 s, corridor seed 9 4.6 %: too little to keep
    global_ba_max_depth_baselines: float = 1000.0  # points further away are left out of it
    global_ba_lambda_min: float = 1e-6  # its LM damping never goes lower. Marquardt's
    # damping scales with the Hessian's diagonal, so a floor of 1e-4 held back the map's
    # slow bends (long chains of keyframes) that loops put right. Keyframe ATE after the
    # global BA, one tracked map each, floor 1e-4 / 1e-6 (10 iterations): corridor seed 9
    # 0.0219 / 0.0144 m (25 / 27 s), corridor seed 51 0.047 / 0.037, office seed 41 0.053 /
    # 0.045, n3 0.028 / 0.019 (79 / 63 s), living room 0.0206 / 0.0209; 1e-8: as 1e-6.
    # The 1e-4 came from a 3-lap corridor (540k observations) whose LM rejected steps at
    # 1e-5-1e-6 again and again (floor 0: 158 s against 132 s). Corridor seed 9 rendered
    # for 3 laps now (497 keyframes, 155 loops): 1e-4 / 1e-6 0.0165 / 0.0135 m, 66 / 77 s
    loop: object = None  # LoopParams (None = defaults)
    mapping_after_frames: int = 1  # local BA solved in the helper process (vslam.worker),
    # beside tracking, and applied just before this many more frames are tracked (once
    # their features are extracted), waiting if it is not done (the same frame in every
    # run); a keyframe made meanwhile gets the next BA. 0 = solved here and now (tracking
    # waits). Not a thread: GTSAM holds the GIL. KITTI seq1_51, 0 / 1 / 2: ATE 0.0744 /
    # 0.0744 / 0.0904 m, median frame 149 / 118 / 124 ms (1 lands before the next frame is
    # tracked, so tracking sees what 0 gives it; the BA solves while the next frame's
    # features are extracted). Tried: 4 with a new keyframe waiting for the BA in flight
    # (so that none is built on the map before it): living room 3 laps 37.5-42.5 ->
    # 37.0-37.5 ms a frame, KITTI 91-98 -> 84-88 ms, but KITTI's ATE 0.073 -> 0.081-0.087 m.
    # Again with FAST threshold 20 on KITTI, 1 / 2 / 3: ATE 0.026 / 0.096 / 0.112 m. Also
    # tried: the BA due one frame before the next keyframe would be (gap to the keyframe
    # before, less one; at most 5): KITTI as 1 (0.0265 m), corridor seed 51 after-keyframe
    # frames 31-43 -> 6-7 s, but the frames the BAs then land on 22-29 -> 43-50 s: the two
    # cores are busy either way (frame loop 69.8, 90.4 / 79.0, 67.9 s, alternating runs)
    # Tried too: the frame the BA lands on matched against the map while the BA solves, the
    # BA landed after, the pose refitted to the moved points: KITTI ATE 0.0245 -> 0.0964 m
    # (a search after landing finds ~5 % more matches, points the BA moved into their
    # windows, and the refit without them lands 1-5 mm off), frame loop 69.2, 78.1 / 70.1,
    # 75.1 ms a frame with / without: no faster, the cores being busy


class Tracker:
    def __init__(self, camera, params: TrackerParams | None = None):
        if not camera.is_stereo:
            raise ValueError("stereo tracking needs a stereo camera")
        self.cam = camera
        self.p = params or TrackerParams()
        orb = ORBParams(n_features=self.p.n_features, fast_threshold=self.p.fast_threshold,
                        oversample=self.p.oversample, fast_threshold_high=self.p.fast_threshold_high,
                        fast_threshold_min=self.p.fast_threshold_min)
        self.extract = ORBExtractor(orb)
        self._extract_right = ORBExtractor(orb)  # its own OpenCV object: runs in a thread
        features.warm_up()  # the numba kernels loaded before the first frame, not in it
        triangulate.warm_up()
        pose.warm_up()
        # Both threads run nicer than tracking and the GTSAM helper process (vslam.worker).
        # At a keyframe the next frame waits for the local BA, not for the features of the
        # frame after it; with two cores and three busy, an equal share stretched the BA.
        # KITTI seq1_51 without loop closing, nice 0 / 5 / 10 (two runs each): 64.2-62.4 /
        # 58.4-53.4 / 59.4-56.1 ms a frame (the wait for the BA 31-32 -> 20-23 ms a frame);
        # rendered rigs at 640×480 and 752×480 (whose BAs are shorter): within ±10 % either
        # way, run to run. Results are unchanged (the BA lands at the same frame whatever
        # the timing)
        nicer = partial(lower_thread_priority, FEATURE_THREADS_NICER)
        self._pool = ThreadPoolExecutor(1, "orb-right", initializer=nicer)  # the right image
        # (OpenCV releases the GIL)
        self._ahead = ThreadPoolExecutor(1, "features-ahead", initializer=nicer)  # the next
        # frame's (features_ahead)
        self._solver = None  # the helper process, for mapping_after_frames > 0
        if self.p.mapping_after_frames > 0:
            from .worker import SolverProcess
            self._solver = SolverProcess()
        self._ba = None  # the BA in flight: problem, future (None: solved here), keyframe
        # id, frames left before it is applied, loop corrections applied when it started
        self._ba_pending = None
        self._ba_kf_frame = None  # the frame of the last keyframe given a local BA
        self.n_ba_skipped = 0  # keyframes left to the next one's BA (ba_skip_consecutive)
        self.n_corrections = 0  # loop corrections applied to the map (see _finish_ba)
        self.n_ba_dropped = 0  # BAs solved across a loop correction, not applied
        self.loop = None
        if self.p.loop_closing:
            from .loop import LoopCloser
            self.loop = LoopCloser(self, self.p.loop)
        self.inv_sigma2 = 1.0 / self.extract.sigma2
        self.map = Map()
        self.state = None
        self.T_last = None  # last tracked pose
        self.velocity = np.eye(4)
        self.last_good = np.eye(4)
        self.last_kf_time = -1e9
        self._tracked_peak = (self.last_kf_time, 0)  # (since which keyframe, most tracked)
        self.n_lost = 0
        self.resets = 0
        self._grid = None  # the current frame's keypoints indexed (features.FeatureGrid)
        self.last_frame = None  # (features, point id per feature) of the last tracked frame
        self.n_triangulated = 0  # map points made from two keyframes
        self.n_ba_held = 0  # local BAs solved again with the weak pose prior
        self.n_fused_obs = 0  # observations added by fusion with neighbour keyframes
        self.n_merged = 0  # duplicate points merged by it
        self.global_ba_info = None  # what the final global BA did (see finish)
        self.last_observations = None  # the last tracked frame's inliers (see refit_frame)
        fixed = self.p.disparity_offset
        self.disparity_offset = float(fixed) if fixed is not None else 0.0  # applied, pixels
        self.offset_info = (dict(px=self.disparity_offset, estimated=False) if fixed is not None
                            else None)  # what the self-calibration did (see _calibrate)

    # -----------------------------------------------------------------------------------------
    def _frame_features(self, left, right, fl=None):
        """Left features (``fl`` where already extracted; else extracted while the right
        image's are, in a thread), the right image's x per feature and the stereo depth."""
        if fl is not None:
            fr = self._extract_right(right)
        else:
            job = self._pool.submit(self._extract_right, right)
            fl = self.extract(left)
            fr = job.result()
        ur, depth = stereo_match(fl, fr, left, right, self.cam.bf, self.extract.scales,
                                 ratio=self.p.stereo_ratio,
                                 max_half_spread=self.p.stereo_half_spread,
                                 repeat_gap=self.p.stereo_repeat_gap,
                                 window_mean=self.p.stereo_window_mean)
        return fl, ur, depth

    def calibrated_stereo(self, fl, ur, depth):
        """A frame's right-image x and stereo depth with the disparity offset applied (as
        they are while it is 0)."""
        if self.disparity_offset == 0.0:
            return ur, depth
        return apply_offset(fl.xy[:, 0], ur, depth, self.disparity_offset, self.cam.bf)

    def _calibrate(self, frame_idx):
        """Self-calibration (vslam.selfcal), once: at the first keyframe whose map gives
        enough far observations, the disparity offset is read; if it is large enough it is
        applied to every keyframe so far and every frame from now on."""
        p, kfs = self.p, self.map.keyframes
        res, pts = disparity_residuals(kfs, self.map, self.cam,
                                       self.cam.fx / p.th_depth_baselines,
                                       p.disparity_offset_span)
        est = estimate_offset(res, pts, p.disparity_offset_samples)
        if est is None:
            if len(kfs) >= p.disparity_offset_keyframes:
                self.offset_info = dict(px=0.0, estimated=False, samples=int(len(res)),
                                        keyframes=len(kfs))
            return
        apply = abs(est) >= p.disparity_offset_min
        self.offset_info = dict(px=est if apply else 0.0, estimated=True, estimate=est,
                                samples=int(len(res)), points=int(np.unique(pts).size),
                                frame=int(frame_idx), keyframes=len(kfs))
        if apply:
            self.disparity_offset = est
            for kf in kfs:  # in place: whoever holds these arrays sees the calibrated ones
                kf.ur[:], kf.depth[:] = apply_offset(kf.xy[:, 0], kf.ur, kf.depth, est,
                                                     self.cam.bf)

    def features_ahead(self, left, right) -> Future:
        """Start a frame's features (both images' ORB, stereo matching) in a background
        thread and return the future to pass to :meth:`track`. They never read the map, so
        the next frame's are made while this one is tracked (OpenCV and the numba kernels
        release the GIL); the result is the one :meth:`track` makes itself. Hand every
        future to :meth:`track`, in order, and do not call it without one meanwhile: the
        extractors are used by one thread at a time."""
        return self._ahead.submit(self._frame_features, left, right)

    def _new_keyframe(self, frame_idx, ts, T_wc, fl, ur, depth, point_ids, all_close=False):
        mp = self.map
        kf = KeyFrame(len(mp.keyframes), frame_idx, ts, T_wc.copy(), fl.xy, fl.octave, fl.desc,
                      ur, depth, point_ids.copy())
        seen = np.flatnonzero(point_ids >= 0)
        mp.desc[point_ids[seen]] = fl.desc[seen]  # tracked points take their newest look
        # new points: stereo features without a map point, closest first
        cand = np.flatnonzero((point_ids < 0) & (depth > 0))
        close = depth[cand] < self.p.th_depth_baselines * self.cam.baseline
        cand = cand[np.argsort(depth[cand])]
        if not all_close:
            n_close = int(close.sum())
            # a keyframe starved of map points (a corridor: bare walls near, texture far)
            # takes far stereo points until it sees min_kf_points (fewer in a small image);
            # ORB-SLAM fills to 100 whatever the frame
            want = self.p.min_kf_points * min(1.0, self.cam.width * self.cam.height / (640 * 480))
            starved = seen.size < want / 3
            fill = int(want) - int(seen.size) if starved else 0
            cand = cand[:max(n_close, self.p.min_new_points, fill)]
        cand = cand[:self.p.max_new_points]
        if cand.size:
            Pc = self.cam.backproject(fl.xy[cand], depth[cand])
            Pw = Pc @ T_wc[:3, :3].T + T_wc[:3, 3]
            ids = mp.add_points(Pw, fl.desc[cand], kf.id)
            kf.point_ids[cand] = ids
        mp.add_keyframe(kf)
        cands = {k.id for k in mp.keyframes[-30:]}
        if self.p.covis_local and len(mp.keyframes) > 1:
            cands |= set(mp.keyframes[-2].covisible)  # the local map it tracked, old or new
        mp.update_covisibility(kf, [mp.keyframes[k] for k in sorted(cands)])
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

    def _search_projection(self, T_wc, fl, ur, pt_ids, pt_desc, radius, taken=None,
                           pt_octave=None, max_hamming=None, ratio=None, count_visible=True):
        """Match map points to the frame's features by projection from a pose guess.

        A point may take a feature within ``radius`` · scale pixels (the scale of the feature's
        pyramid level, or of ``pt_octave`` where the point's last octave is known, then also
        within one level of it) whose right-image x agrees, with the smallest Hamming distance
        to ``pt_desc`` if it is under ``max_hamming`` and clearly better (``ratio``) than the best
        feature elsewhere in the window. One point per feature; ``taken`` features are skipped.
        Returns the point id per feature (-1 = none)."""
        p = self.p
        n = len(fl)
        assoc = np.full(n, -1)
        if len(pt_ids) == 0 or n == 0:
            return assoc
        T_cw = inv_pose(T_wc)
        P = self.map.xyz[pt_ids] @ T_cw[:3, :3].T + T_cw[:3, 3]
        z = P[:, 2]
        ok = z > 0.05
        zs = np.where(ok, z, 1.0)
        u = self.cam.fx * P[:, 0] / zs + self.cam.cx
        v = self.cam.fy * P[:, 1] / zs + self.cam.cy
        ok &= (u >= 0) & (u < self.cam.width) & (v >= 0) & (v < self.cam.height)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return assoc
        if count_visible:
            self.map.visible[pt_ids[idx]] += 1
        scales = self.extract.scales
        # each point's 12 nearest features within its window: at its level's radius, or,
        # where its level is not known, the widest one (the window rules then narrow it to
        # each feature's level)
        reach = radius * (scales[pt_octave[idx]] if pt_octave is not None else scales[-1])
        if self._grid is None:
            self._grid = features.FeatureGrid(fl.xy)
        nb, dist = self._grid.nearest(np.stack([u[idx], v[idx]], 1), reach, 12)
        po = (pt_octave[idx].astype(np.int64) if pt_octave is not None
              else np.full(idx.size, -1, np.int64))
        # the window rules, descriptor distances and ratio test over those 12 (numba)
        feat, hd = features.window_matches(
            nb, dist, u[idx] - self.cam.bf / zs[idx], po,
            np.ascontiguousarray(pt_desc[idx]).view(np.uint64), fl.xy, fl.octave, ur,
            taken if taken is not None else np.zeros(n, bool),
            np.ascontiguousarray(fl.desc).view(np.uint64), scales.astype(np.float64),
            float(radius), p.max_hamming if max_hamming is None else max_hamming,
            p.ratio if ratio is None else ratio)
        keep = feat >= 0
        cand_kp = feat[keep]
        cand_pt = pt_ids[idx][keep]
        cand_d = hd[keep]
        # one map point per feature: the closest descriptor wins
        order = np.argsort(cand_d, kind="stable")
        _, first = np.unique(cand_kp[order], return_index=True)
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

    def _explains(self, T, fl, ur, assoc, inl):
        """The fraction of the associations ``inl`` (features; ``assoc`` their points) that
        are inliers under the pose ``T`` (95 % chi², stereo where matched)."""
        if inl.size == 0:
            return 0.0
        return float(np.mean(reprojection_inliers(
            inv_pose(T), self.map.xyz[assoc[inl]], fl.xy[inl].astype(np.float64),
            ur[inl].astype(np.float64), self.inv_sigma2[fl.octave[inl]], self.cam)))

    def _track_pnp(self, fl, ur):
        """Pose by descriptor matching + PnP-RANSAC against the local map, then the local
        map searched from it: (pose, inlier features, assoc), or (None, no inliers, None)."""
        none = (None, np.zeros(0, int), None)
        res = pnp_from_descriptors(fl, self.map, self.map.points_of(self._local_keyframes()),
                                   self.cam.K, ratio=0.8, min_matches=15)
        if res is None:
            return none
        T, qi, pi = res
        assoc = np.full(len(fl), -1)
        assoc[qi] = pi
        T, inl, assoc = self._pose_from_assoc(T, fl, ur, assoc)
        if inl.size < 10:
            return none
        return self._track_local_map(T, fl, ur, assoc)

    # -----------------------------------------------------------------------------------------
    def _initialise(self, frame_idx, ts, fl, ur, depth, T_wc):
        if int((depth > 0).sum()) < 50:
            return False
        kf = self._new_keyframe(frame_idx, ts, T_wc, fl, ur, depth, np.full(len(fl), -1),
                                all_close=True)
        self.last_frame = (fl, kf.point_ids.copy())
        self.T_last = T_wc.copy()
        self.last_kf_time = ts
        if self.loop is not None:
            self.loop.on_keyframe(kf)
        return True

    def track(self, frame_idx: int, ts: float, left: np.ndarray, right: np.ndarray,
              features: Future | None = None) -> dict:
        """Track one stereo frame. ``features``: this frame's features, started by
        :meth:`features_ahead` (else they are made here)."""
        t0 = time.perf_counter()
        # the features first: a BA or a pose graph solving in the helper process meanwhile
        # has that much longer before it is due (they never read the map)
        fl, ur, depth = (features.result() if features is not None
                         else self._frame_features(left, right))
        ur, depth = self.calibrated_stereo(fl, ur, depth)
        self._poll_mapping()
        n_loops = len(self.loop.loops) if self.loop is not None else 0
        if self.loop is not None:
            self.loop.poll()  # loops verified, and corrections solved, in the background land here
        self._grid = None
        info = dict(frame=frame_idx, timestamp=ts, features=len(fl),
                    stereo=int((depth > 0).sum()), keyframe=False)
        if self.loop is not None and len(self.loop.loops) > n_loops:
            info["loop"] = True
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
        T, assoc = self._track_motion(fl, ur)
        info["stage"] = "motion" if T is not None else "pnp"
        if T is not None:
            info["n_motion"] = int((assoc >= 0).sum())
        inl = np.zeros(0, int)
        if T is not None:
            T, inl, assoc = self._track_local_map(T, fl, ur, assoc)
        if T is None or self.state == INIT:
            # no motion guess, or none to trust: the first frame after (re)initialisation
            # has no velocity, and a turn then (tens of pixels) is as well explained by a
            # sideways step in the wide window it searches (a living room at 1.5 m/s: 2.1°
            # and 11 cm off, 231 inliers, against 591 at the true pose). Descriptor matching
            # does not depend on the guess. Its pose replaces the guess's where it has more
            # local-map inliers and the guess's pose is in another basin: it explains under
            # ``init_agree`` of them (0.24 and 0.41 in the two wrong starts seen; 0.99 or
            # more wherever the two agreed, where the guess's pose stays)
            visible = self.map.visible.copy() if T is not None else None
            T_p, inl_p, assoc_p = self._track_pnp(fl, ur)
            if T_p is not None and inl_p.size > inl.size and (
                    T is None or self._explains(T, fl, ur, assoc_p, inl_p) < self.p.init_agree):
                T, inl, assoc = T_p, inl_p, assoc_p
                info["stage"] = "pnp"
            elif visible is not None:  # the search not taken leaves no trace
                self.map.visible = visible
        if T is not None:
            info["n_local"] = int(inl.size)
        if inl.size < self.p.min_inliers:
            self.state = LOST
            self.n_lost += 1
            self.velocity = np.eye(4)
            self.last_frame = None
            info.update(state=LOST, pose=None, tracked=int(inl.size))
            info["time_s"] = time.perf_counter() - t0
            return info
        self.map.found[assoc[inl]] += 1
        self.last_observations = (assoc[inl].astype(np.int32), fl.xy[inl].astype(np.float32),
                                  ur[inl].astype(np.float32), fl.octave[inl].astype(np.int8))
        self.velocity = rigid(inv_pose(self.T_last) @ T)
        self.T_last = T
        self.last_good = T
        self.state = OK
        info.update(state=OK, pose=T.copy(), tracked=int(inl.size))
        if self._need_keyframe(ts, inl.size, assoc, depth):
            kf = self._new_keyframe(frame_idx, ts, T, fl, ur, depth, assoc)
            self.last_kf_time = ts
            self._local_mapping(kf)  # may move the keyframe now (synchronous) or later
            if self.offset_info is None:
                self._calibrate(frame_idx)
            self.T_last = kf.T_wc.copy()
            info["pose"] = kf.T_wc.copy()
            if self.loop is not None:
                self.loop.on_keyframe(kf)
                info["loop"] = len(self.loop.loops) > n_loops  # at poll or just now
                info["pose"] = kf.T_wc.copy()  # a correction may have moved it
            info["keyframe"] = True
            assoc = kf.point_ids
        self.last_frame = (fl, assoc.copy())
        info["time_s"] = time.perf_counter() - t0
        return info

    def _track_motion(self, fl, ur):
        """Frame to frame: the last frame's tracked points, projected with the constant-velocity
        prediction, matched against that frame's own descriptors. Returns (pose, assoc) or
        (None, None) with fewer than 10 inliers."""
        if self.last_frame is None:
            return None, None
        last_fl, last_assoc = self.last_frame
        m = np.flatnonzero(last_assoc >= 0)
        m = m[self.map.alive[last_assoc[m]]]
        if m.size < 10:
            return None, None
        T_pred = rigid(self.T_last @ self.velocity)
        r0 = self.p.motion_radius * (1.0 if self.state == OK else 2.0)  # no velocity yet: wider
        best = (T_pred, np.zeros(0, int), None)
        for radius in (r0, 2 * r0):
            # the last frame's own descriptors: they look most alike
            assoc = self._search_projection(T_pred, fl, ur, last_assoc[m], last_fl.desc[m],
                                            radius, pt_octave=last_fl.octave[m])
            T, inl, assoc = self._pose_from_assoc(T_pred, fl, ur, assoc)
            if inl.size > best[1].size:
                best = (T, inl, assoc)
            if inl.size >= max(20, 0.3 * m.size):
                break
        T, inl, assoc = best
        if inl.size < 20:  # weak agreement: let descriptor matching + RANSAC decide
            return None, None
        return T, assoc

    def _track_local_map(self, T, fl, ur, assoc):
        """With a pose, find the local map's other points in a tight window, then optimise."""
        local_pts = self.map.points_of(self._local_keyframes())
        have = np.zeros(self.map.n_points, bool)
        have[assoc[assoc >= 0]] = True
        todo = local_pts[~have[local_pts]]
        extra = self._search_projection(T, fl, ur, todo, self.map.desc[todo],
                                        self.p.local_radius, taken=assoc >= 0)
        merged = np.where(assoc >= 0, assoc, extra)
        return self._pose_from_assoc(T, fl, ur, merged)


    def _need_keyframe(self, ts, n_inl, assoc, depth):
        """ORB-SLAM2's stereo rule (local mapping here is never busy): a keyframe when the frame
        tracks under 75 % of the reference keyframe's well-observed points, or when too few
        close points are tracked while many close ones could be added; also when it tracks
        under ``keyframe_track_fraction`` of the most points a frame has tracked since the last
        keyframe, and after a time gap."""
        ref = self.map.keyframes[-1]
        ids = ref.point_ids[ref.point_ids >= 0]
        min_obs = 2 if len(self.map.keyframes) > 1 else 1  # seen from two keyframes
        ref_tracked = int((self.map.alive[ids] & (self.map.n_obs[ids] >= min_obs)).sum())
        close = (depth > 0) & (depth < self.p.th_depth_baselines * self.cam.baseline)
        tracked_close = int((close & (assoc >= 0)).sum())
        untracked_close = int((close & (assoc < 0)).sum())
        need_close = tracked_close < 100 and untracked_close > 70
        weak = n_inl < 0.75 * ref_tracked or need_close
        since, peak = self._tracked_peak
        peak = max(peak if since == self.last_kf_time else 0, n_inl)
        self._tracked_peak = (self.last_kf_time, peak)
        weak |= n_inl < self.p.keyframe_track_fraction * peak
        return n_inl > 15 and (weak or ts - self.last_kf_time >= self.p.keyframe_max_gap_s)

    def _local_mapping(self, kf):
        """Local BA over the new keyframe and its best covisible ones; keyframes outside the
        window that see the same points hold them in place (fixed). In the helper process when
        ``mapping_after_frames`` > 0, else here and now; one BA at a time, and a keyframe that
        arrives meanwhile gets the next one."""
        if self._ba is not None:
            self._ba_pending = kf
            return
        if self.p.triangulate:
            self._create_points(kf)
        if self.p.fuse_neighbours > 0:
            a, m = self._fuse(kf)
            self.n_fused_obs += a
            self.n_merged += m
        if (self.p.ba_skip_consecutive and self._ba_kf_frame is not None
                and kf.frame - self._ba_kf_frame == 1):
            self._ba_kf_frame = None  # (so the next keyframe gets one, even right after)
            self.n_ba_skipped += 1
            return
        mp = self.map
        kfs = mp.keyframes
        window_ids = sorted(kf.covisible, key=lambda k: -kf.covisible[k])[:self.p.ba_window - 1]
        window_set = {kf.id, *window_ids}
        pts = mp.points_of([kfs[i] for i in window_set])
        # observers outside the window: by shared points with the window
        inside = np.zeros(mp.n_points, bool)
        inside[pts] = True
        others = []
        for k in {j for i in window_set for j in kfs[i].covisible} - window_set:
            o = kfs[k]
            pid = o.point_ids[o.point_ids >= 0]
            others.append((int(inside[pid].sum()), k))
        fixed = {k for c, k in sorted(others, reverse=True)[:self.p.ba_fixed] if c > 0}
        if not fixed:  # gauge: the oldest window keyframe stays put
            fixed = {min(window_set)} if len(window_set) > 1 else {kf.id}
        if 0 in window_set:
            fixed.add(0)
        prob = ba_problem([kfs[i] for i in sorted(window_set | fixed)], fixed, mp, points=pts,
                          min_disparity=self._min_stereo_disparity())
        if prob is None:
            return
        if self.p.ba_min_parallax_deg > 0:
            prob = drop_weak_points(prob, self.p.ba_min_parallax_deg)
            if prob is None:  # nothing the window sees is held well enough to solve for
                return
        self._ba_kf_frame = kf.frame  # (a keyframe whose window gave no problem had no BA)
        args = (prob, self.cam, self.inv_sigma2, 8,
                (self.p.ba_pose_prior_deg, self.p.ba_pose_prior_m, self.p.ba_max_turn_deg)
                if self.p.ba_pose_prior_deg > 0 else None, self.p.ba_relative_tol,
                self.p.ba_lambda_min, self.p.ba_ordering)
        if self._solver is None:
            self._ba = dict(prob=prob, future=None, kf_id=kf.id, frames=0,
                            epoch=self.n_corrections)
            self._finish_ba(solve_ba(*args))
            return
        self._ba = dict(prob=prob, future=self._solver.submit("bundle_adjustment", ba_task(*args)),
                        kf_id=kf.id, frames=self.p.mapping_after_frames, epoch=self.n_corrections)

    def _min_stereo_disparity(self) -> float:
        """Disparity (pixels) under which a BA observation is a monocular factor."""
        return (self.cam.fx / self.p.stereo_factor_baselines
                if self.p.stereo_factor_baselines > 0 else 0.0)

    def _create_points(self, kf):
        """Two-view points between the new keyframe and its best covisible ones, from the
        features that neither has as a live map point (mostly far texture)."""
        tp = self.p.triangulation or TriangulationParams()
        mp = self.map
        kfs = mp.keyframes
        n_new = 0
        for k in sorted(kf.covisible, key=lambda k: -kf.covisible[k])[:tp.neighbours]:
            other = kfs[k]
            free = [np.flatnonzero((f.point_ids < 0) | ~mp.alive[np.maximum(f.point_ids, 0)])
                    for f in (kf, other)]
            i1, i2, xyz = triangulate_pair(kf, other, self.cam, self.extract.scales, *free, tp)
            if i1.size == 0:
                continue
            ids = mp.add_points(xyz, kf.desc[i1], kf.id)
            kf.point_ids[i1] = ids
            other.point_ids[i2] = ids
            mp.n_obs[ids] = 2
            kf.covisible[k] = kf.covisible.get(k, 0) + ids.size
            other.covisible[kf.id] = other.covisible.get(kf.id, 0) + ids.size
            n_new += ids.size
        self.n_triangulated += n_new
        return n_new

    def _fuse(self, kf):
        """ORB-SLAM's search in neighbours: the new keyframe's points are projected into its
        best covisible keyframes and theirs into it (see :meth:`fuse_points`). Returns
        (observations added, points merged)."""
        mp = self.map
        nbs = [mp.keyframes[k] for k in sorted(kf.covisible, key=lambda k: -kf.covisible[k])
               [:self.p.fuse_neighbours]]
        if not nbs:
            return 0, 0
        a1, m1 = self.fuse_points(nbs, mp.points_of([kf]))
        a2, m2 = self.fuse_points([kf], mp.points_of(nbs))
        mp.update_covisibility(kf, nbs)
        return a1 + a2, m1 + m2

    def fuse_points(self, targets, pts, keep_given: bool = False):
        """Project the map points ``pts`` into each target keyframe. A match on a feature
        without a live point adds an observation (a longer baseline for the point in BA); a
        match on a feature that has another point merges the two (duplicates of the same
        landmark, made where tracking missed it): the given point is kept when
        ``keep_given`` (a loop: the old place's points), else the one seen by more keyframes.
        Every keyframe then refers to the kept points. Returns (added, merged)."""
        p, mp = self.p, self.map
        added = merged = 0
        saved_grid = self._grid
        for target in targets:
            cur = mp.resolve(target.point_ids)
            live = (cur >= 0) & mp.alive[np.maximum(cur, 0)]
            mine = mp.resolve(pts)
            mine = np.unique(mine[mp.alive[mine]])
            mine = mine[~np.isin(mine, cur[live])]  # what the target sees already stays
            if mine.size == 0:
                continue
            self._grid = None
            assoc = self._search_projection(target.T_wc, Features(target.xy, target.octave,
                                                                  target.desc),
                                            target.ur, mine, mp.desc[mine], p.fuse_radius,
                                            max_hamming=p.fuse_max_hamming, ratio=1.0,
                                            count_visible=False)
            for f in np.flatnonzero(assoc >= 0):
                q = int(mp.resolve(assoc[f:f + 1])[0])
                c = int(mp.resolve(cur[f:f + 1])[0]) if live[f] else -1
                if not mp.alive[q] or c == q:
                    continue
                if c < 0 or not mp.alive[c]:
                    target.point_ids[f] = q
                    mp.n_obs[q] += 1
                    added += 1
                    continue
                keep, drop = (q, c) if keep_given or mp.n_obs[q] > mp.n_obs[c] else (c, q)
                mp.merge(drop, keep)
                merged += 1
        self._grid = saved_grid
        if merged:
            self._apply_merges()
        return added, merged

    def _apply_merges(self):
        """The map's keyframes, and the last frame, refer to the kept points of merges."""
        self.map.apply_merges()
        if self.last_frame is not None:
            fl, assoc = self.last_frame
            self.last_frame = (fl, self.map.resolve(assoc))

    def _poll_mapping(self, wait: bool = False):
        """Call before each frame is tracked: applies the BA in the helper process when its
        frame has come (and starts the pending one); ``wait``: all of them now."""
        if self._ba is None:
            return
        self._ba["frames"] -= 1
        while self._ba is not None and (wait or self._ba["frames"] <= 0):
            self._finish_ba(ba_result(self._ba["prob"], self._ba["future"].result()))

    def _finish_ba(self, res):
        ba, self._ba = self._ba, None
        prob, kf_id = ba["prob"], ba["kf_id"]
        mp = self.map
        if res is not None and ba["epoch"] != self.n_corrections:
            # a loop correction landed while it was solved: its poses and points are in the
            # frame before the correction, and writing them back would undo it there
            res = None
            self.n_ba_dropped += 1
        if res is not None:
            self.n_ba_held += prob.held
            last_kf = mp.keyframes[-1]
            T_old = last_kf.T_wc.copy()
            apply_ba(prob, res, mp, mp.keyframes)
            if self.T_last is not None:  # the last frame follows its reference keyframe
                self.T_last = rigid(last_kf.T_wc @ inv_pose(T_old) @ self.T_last)
        # cull points that do not get re-observed
        recent = np.flatnonzero(mp.alive[:mp.n_points] & (mp.first_kf[:mp.n_points] <= kf_id - 2)
                                & (mp.first_kf[:mp.n_points] >= kf_id - 4))
        ratio = mp.found[recent] / np.maximum(mp.visible[recent], 1)
        bad = recent[(ratio < 0.25) | (mp.n_obs[recent] < 2)]
        mp.remove_points(bad)
        pending, self._ba_pending = self._ba_pending, None
        if pending is not None:
            self._local_mapping(pending)

    def finish(self):
        """Wait for background mapping and loop correction and apply them (call once after
        the last frame); after a run that closed loops, a global bundle adjustment."""
        self._poll_mapping(wait=True)
        self._ahead.shutdown(wait=True)
        if self._solver is not None:
            self._solver.close()
            self._solver = None
        if self.loop is not None:
            self.loop.finish()
            if self.loop.loops and self.p.global_ba_iterations > 0:
                rounds = []
                for _ in range(max(1, self.p.global_ba_rounds)):
                    rounds.append(self._global_ba())
                    last = rounds[-1]
                    if not last["done"] or last["iterations"] < 3:
                        break  # nothing more to gain
                    if len(rounds) >= 2 and (last["outliers_removed"]
                                             < self.p.global_ba_more_outliers
                                             * last["observations"]):
                        break  # (nor from a map that lost next to no outliers)
                self.global_ba_info = dict(rounds[-1], rounds=len(rounds),
                                           seconds=sum(r.get("seconds", 0.0) for r in rounds),
                                           per_round=rounds)

    def refit_frame(self, T_guess, observations, min_inliers: int = 30, max_move_m: float = 0.2,
                    max_move_deg: float = 3.0):
        """A tracked frame's pose refitted to its inlier observations (``last_observations``
        as it was after that frame) of the map as it is now, or None when too few of those
        points survive or the refit moves the frame implausibly far from ``T_guess``.

        After a run the frames that are not keyframes only follow their reference keyframe
        with the relative pose measured when they were tracked; local and global BA have
        moved the points since. Refitting makes every frame agree with the final map."""
        ids, xy, ur, octave = observations
        ids = self.map.resolve(ids)
        ok = self.map.alive[ids]
        if ok.sum() < min_inliers:
            return None
        T, inl = optimize_pose(T_guess, self.map.xyz[ids[ok]], xy[ok].astype(np.float64),
                               ur[ok].astype(np.float64), self.inv_sigma2[octave[ok]], self.cam)
        D = inv_pose(T_guess) @ T
        if (inl.sum() < min_inliers or np.linalg.norm(D[:3, 3]) > max_move_m
                or np.degrees(rotation_angle(D[:3, :3])) > max_move_deg):
            return None
        return T

    def _global_ba(self) -> dict:
        """Every keyframe and map point together (keyframe 0 fixed): the pose graph moved
        keyframes and points with their reference keyframes, this makes them agree again."""
        t0 = time.perf_counter()
        mp = self.map
        prob = ba_problem(mp.keyframes, {0}, mp, min_disparity=self._min_stereo_disparity())
        if prob is None:
            return dict(done=False, reason="no observations")
        n_obs = int(prob.kf.size)
        max_depth = self.p.global_ba_max_depth_baselines * self.cam.baseline
        prob = drop_gross_outliers(prob, self.cam, self.inv_sigma2, max_depth=max_depth)
        if prob is not None and self.p.global_ba_max_observations > 0:
            prob = thin_observations(prob, self.p.global_ba_max_observations)
        if prob is None:
            return dict(done=False, reason="no observations left after gross outliers",
                        seconds=time.perf_counter() - t0)
        # Marquardt's scaled damping: with λ·I, LM rejected step after step on corridor 3 laps
        # (λ up to 1e3-1e4; 2 iterations, 97 s, error 6.8e5 -> 4.6e5); scaled, every
        # iteration's first or second try is taken (3 iterations, 38 s, -> 2.4e5)
        res = solve_ba(prob, self.cam, self.inv_sigma2, self.p.global_ba_iterations,
                       relative_tol=self.p.global_ba_relative_tol,
                       # a long chain of poses with loops: points first, then the poses in
                       # COLAMD's order. Same solution as METIS (to 1e-14), measured on the
                       # final global BAs: living room 3 laps 4.09 -> 2.25 s, corridor 3 laps
                       # (497 keyframes, 540k observations) 36.3 -> 29.3 s; that order found
                       # on the poses' own graph (optimize._pose_colamd), round 1 of corridor
                       # seed 9 / corridor seed 51 / living room 3 laps 14.6-16.2 / 5.6-6.2 /
                       # 2.0-3.1 -> 12.4-13.0 / 5.0-5.3 / 1.8 s (three alternating runs each)
                       ordering="points_first_colamd",
                       diagonal_damping=True, lambda_initial=1e-3,
                       lambda_min=self.p.global_ba_lambda_min)
        if res is None or prob.iterations == 0:  # no step taken: leave the map as it is
            return dict(done=False, reason="no Levenberg-Marquardt step",
                        seconds=time.perf_counter() - t0)
        removed = apply_ba(prob, res, mp, mp.keyframes)
        return dict(done=True, keyframes=len(prob.poses), points=int(prob.points.size),
                    observations=int(prob.kf.size),
                    gross_outliers_left_out=n_obs - int(prob.kf.size),
                    iterations=prob.iterations, outliers_removed=removed,
                    seconds=time.perf_counter() - t0)
