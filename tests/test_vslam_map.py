"""Front end and back end pieces of `vslam map`, and a short tracked stretch."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.features import ORBExtractor, ORBParams, hamming, stereo_match
from vslam.geometry import inv_pose, make_pose
from vslam.io import open_sequence
from vslam.optimize import local_bundle_adjustment
from vslam.pose import optimize_pose


@pytest.fixture(scope="module")
def stretch(tmp_path_factory):
    """100 frames of the living room at 320×240, 15 fps (about 4 m of route with a turn)."""
    from vslam.synth import SynthOptions, render_sequence
    out = tmp_path_factory.mktemp("stretch") / "seq"
    render_sequence(out, SynthOptions(width=320, height=240, laps=1, fps=15, max_frames=100,
                                      seed=1), progress=False)
    return out


def _cell_counts(xy, shape, cell=32):
    H, W = shape
    cells = np.zeros((H // cell, W // cell), int)
    np.add.at(cells, (np.minimum(xy[:, 1] // cell, H // cell - 1).astype(int),
                      np.minimum(xy[:, 0] // cell, W // cell - 1).astype(int)), 1)
    return cells


def test_orb_features_cover_the_image():
    """The grid spreads corners: more cells covered and smaller clumps than plain OpenCV ORB
    with the same budget."""
    import cv2
    from conftest import shared_path
    seq = open_sequence(shared_path("kitti", "seq1_51"))
    f = seq[0].left_gray
    feats = ORBExtractor(ORBParams(n_features=2000, cell=32))(f)
    assert 1900 <= len(feats) <= 2000 and feats.desc.shape == (len(feats), 32)
    plain = cv2.KeyPoint_convert(cv2.ORB_create(2000).detect(f, None))
    ours, theirs = _cell_counts(feats.xy, f.shape), _cell_counts(plain, f.shape)
    assert (ours > 0).mean() > (theirs > 0).mean() + 0.05
    assert ours.max() < 0.6 * theirs.max()
    assert hamming(feats.desc[0], feats.desc[0]) == 0


def test_stereo_matching_against_rendered_depth(stretch):
    """Sub-pixel disparities, few gross errors, with either SAD window rule; zero-mean windows
    are the more precise (their centre pixel is no reference that moves with the window)."""
    import cv2
    seq = open_sequence(stretch)
    ex = ORBExtractor(ORBParams(n_features=1000))
    median = {}
    for window_mean in (False, True):
        errs = []
        for i in (0, 40, 80):
            f = seq[i]
            L, R = ex(f.left_gray), ex(f.right_gray)
            ur, d = stereo_match(L, R, f.left_gray, f.right_gray, seq.camera.bf, ex.scales,
                                 window_mean=window_mean)
            m = np.flatnonzero(d > 0)
            assert len(m) > 0.3 * len(L)
            D = f.depth
            smooth = (cv2.dilate(D, np.ones((5, 5))) / cv2.erode(D, np.ones((5, 5))) < 1.03)
            xy = np.round(L.xy[m]).astype(int)
            keep = smooth[xy[:, 1], xy[:, 0]]
            gt_disp = seq.camera.bf / D[xy[keep, 1], xy[keep, 0]]
            errs.append(np.abs((L.xy[m[keep], 0] - ur[m[keep]]) - gt_disp))
        e = np.concatenate(errs)
        assert np.median(e) < 0.5 and (e > 2).mean() < 0.1  # sub-pixel, few gross errors
        median[window_mean] = np.median(e)
    assert median[True] < 0.8 * median[False]


def test_stereo_matching_refuses_repeated_texture():
    """Book spines: stripes repeating every 24 px, the right image 8 px over. A match must beat
    every other candidate on its row by the ratio; without that (ratio 1), a third of the
    matches land a period off (the check for a copy further away is off here, to test the
    ratio alone)."""
    import cv2
    rng = np.random.default_rng(0)
    H, W, period, d = 240, 320, 24, 8
    spine = rng.uniform(40, 220, period)
    base = np.tile(spine[np.arange(W + 40) % period], (H, 1)).astype(np.float32)
    base += rng.normal(0, 2, base.shape)
    for y in range(30, H, 60):  # shelf boards
        base[y:y + 6] = rng.uniform(60, 120)
    base = cv2.GaussianBlur(base, (3, 3), 0.8)
    left = np.clip(base[:, 20:20 + W], 0, 255).astype(np.uint8)
    right = np.clip(base[:, 20 + d:20 + d + W], 0, 255).astype(np.uint8)
    ex = ORBExtractor(ORBParams(n_features=1000, fast_threshold=7))
    L, R = ex(left), ex(right)

    def gross(ratio):
        ur, _ = stereo_match(L, R, left, right, 100.0, ex.scales, ratio=ratio, repeat_gap=None)
        m = ur >= 0
        return m.sum(), (np.abs(L.xy[m, 0] - ur[m] - d) > 2).mean()

    n, bad = gross(0.8)  # the default
    assert n > 100 and bad < 0.02
    assert gross(1.0)[1] > 0.15


def test_orb_high_threshold_only_where_it_fills_the_extractor():
    """A crisp texture fills the extractor at FAST threshold 20 and is taken there (the
    features a threshold-20 extractor gives); a faint one is not (the threshold-7 features),
    and the next images skip the threshold-20 pass until ``HIGH_RETRY`` have gone by."""
    import cv2
    rng = np.random.default_rng(5)
    crisp = cv2.GaussianBlur(rng.integers(0, 256, (480, 640)).astype(np.uint8), (5, 5), 1.5)
    faint = (128 + (crisp.astype(int) - 128) // 3).astype(np.uint8)  # (no corner at 20)
    both = ORBExtractor(ORBParams(n_features=300, fast_threshold=7, fast_threshold_high=20))
    at = {t: ORBExtractor(ORBParams(n_features=300, fast_threshold=t)) for t in (7, 20)}
    for img, t in ((crisp, 20), (faint, 7)):
        got, want = both(img), at[t](img)
        assert len(got) == 300
        assert np.array_equal(got.xy, want.xy) and np.array_equal(got.desc, want.desc), t
    calls = []

    class Counted:  # the threshold-20 ORB, its calls counted
        def __init__(self, orb):
            self.orb = orb

        def __getattr__(self, name):
            calls.append(name)
            return getattr(self.orb, name)
    both.orb_high = Counted(both.orb_high)
    for _ in range(ORBExtractor.HIGH_RETRY - 1):
        both(faint)
    assert calls == []  # (skipped since the first faint image)
    assert np.array_equal(both(crisp).xy, at[7](crisp).xy)  # the last one skipped
    assert calls == []
    assert np.array_equal(both(crisp).xy, at[20](crisp).xy) and len(calls) == 1


def test_stereo_matching_refuses_occlusion_boundaries():
    """A textured box (disparity 8) in front of a textured wall (disparity 5), noise 3 grey
    levels. Corners on the box's right edge see the box in one half of the SAD window and the
    wall in the other: no single disparity fits them, and most are refused; inside the box and
    on the wall the disparities come out right. Without the half-window check every edge
    corner is kept, at the box's disparity."""
    import cv2
    from vslam.features import Features
    rng = np.random.default_rng(3)
    H, W, d_bg, d_fg = 160, 240, 5, 8

    def texture():
        return cv2.GaussianBlur(rng.uniform(0, 255, (H, W + 20)).astype(np.float32), (0, 0), 1.2)
    bg, fg = texture(), texture()
    x0, x1, y0, y1 = 90, 150, 40, 120  # the box in the left image
    left, right = bg[:, :W].copy(), bg[:, d_bg:W + d_bg].copy()
    left[y0:y1, x0:x1] = fg[y0:y1, x0:x1]
    right[y0:y1, x0 - d_fg:x1 - d_fg] = fg[y0:y1, x0:x1]
    left, right = (np.clip(im + rng.normal(0, 3, im.shape), 0, 255).astype(np.uint8)
                   for im in (left, right))
    ys = np.arange(y0 + 10, y1 - 10, 8, dtype=np.float32)
    groups = dict(wall=(40.0, d_bg), box=(120.0, d_fg), edge=(float(x1 - 1), d_fg))
    xy = np.concatenate([np.stack([np.full_like(ys, x), ys], 1) for x, _ in groups.values()])
    disp = np.repeat(np.array([dd for _, dd in groups.values()], np.float32), len(ys))
    desc = rng.integers(0, 256, (len(xy), 32), dtype=np.uint8)
    oct0 = np.zeros(len(xy), np.int32)
    L = Features(xy, oct0, desc)
    R = Features(xy - np.stack([disp, 0 * disp], 1), oct0, desc)
    scales = np.ones(8, np.float32)
    part = {k: slice(i * len(ys), (i + 1) * len(ys)) for i, k in enumerate(groups)}
    ur, _ = stereo_match(L, R, left, right, 100.0, scales)
    for k in ("wall", "box"):
        m = ur[part[k]] >= 0
        assert m.mean() > 0.8
        err = np.abs(xy[part[k], 0][m] - ur[part[k]][m] - groups[k][1])
        assert np.median(err) < 0.2 and err.max() < 0.6
    assert (ur[part["edge"]] >= 0).mean() < 0.3
    ur, _ = stereo_match(L, R, left, right, 100.0, scales, window_mean=True)  # the same check
    assert (ur[part["edge"]] >= 0).mean() < 0.3 and (ur[part["box"]] >= 0).mean() > 0.8
    ur_all, _ = stereo_match(L, R, left, right, 100.0, scales, max_half_spread=None)
    assert (ur_all[part["edge"]] >= 0).mean() > 0.8


def test_stereo_matching_refuses_a_copy_of_repeated_texture():
    """A poster hung in a row, every 100 px (the copies differ a little, as printed ones do),
    the right image 12 px over, and the right-image corner of each left corner's true partner
    not detected: only the next copy's corner (112 px) lies on the row, so it passes the
    descriptor ratio test and the local SAD refinement. Some disparity far from the match fits
    the left window better, and the match is refused; without that check every one lands a
    period off. With the true partners detected, the matches are kept and right."""
    import cv2
    from vslam.features import Features
    rng = np.random.default_rng(5)
    H, W, P, d = 120, 360, 100, 12
    tile = cv2.GaussianBlur(rng.uniform(0, 255, (H, P)).astype(np.float32), (0, 0), 1.2)
    base = np.concatenate([tile + cv2.GaussianBlur(rng.normal(0, 30, (H, P)).astype(np.float32),
                                                   (0, 0), 1.2) for _ in range(4)], 1)
    left, right = base[:, 20:20 + W], base[:, 20 + d:20 + d + W]
    left, right = (np.clip(im + rng.normal(0, 2, im.shape), 0, 255).astype(np.uint8)
                   for im in (left, right))
    xs, ys = np.meshgrid(np.arange(140, 340, 10, dtype=np.float32),
                         np.arange(20, 100, 10, dtype=np.float32))
    xy = np.stack([xs.ravel(), ys.ravel()], 1)
    desc = rng.integers(0, 256, (len(xy), 32), dtype=np.uint8)
    oct0 = np.zeros(len(xy), np.int32)
    L = Features(xy, oct0, desc)
    copy = Features(xy - np.array([d + P, 0], np.float32), oct0, desc)
    scales = np.ones(8, np.float32)
    ur, _ = stereo_match(L, copy, left, right, 100.0, scales)
    assert (ur >= 0).mean() < 0.1
    ur, _ = stereo_match(L, copy, left, right, 100.0, scales, repeat_gap=None)
    m = ur >= 0
    assert m.mean() > 0.8 and np.all(np.abs(xy[m, 0] - ur[m] - (d + P)) < 3)
    true = Features(xy - np.array([d, 0], np.float32), oct0, desc)
    ur, _ = stereo_match(L, true, left, right, 100.0, scales)
    assert (ur >= 0).mean() > 0.9 and np.abs(xy[ur >= 0, 0] - ur[ur >= 0] - d).max() < 0.5


def _scene(rng, n=400):
    from vslam.camera import StereoCamera
    cam = StereoCamera(400, 400, 320, 240, 640, 480, baseline=0.12)
    Pw = rng.uniform([-3, -1.5, 2], [3, 1.5, 9], (n, 3))
    return cam, Pw


def _observe(cam, T_wc, Pw, rng, noise=0.5):
    Tcw = inv_pose(T_wc)
    Pc = Pw @ Tcw[:3, :3].T + Tcw[:3, 3]
    u = cam.fx * Pc[:, 0] / Pc[:, 2] + cam.cx
    v = cam.fy * Pc[:, 1] / Pc[:, 2] + cam.cy
    ur = u - cam.bf / Pc[:, 2]
    k = rng.normal(0, noise, (len(Pw), 3))
    return np.stack([u + k[:, 0], v + k[:, 1]], 1), ur + k[:, 2]


def _keyframe(mp, k, T_guess, uv, ur, point_ids):
    """Keyframe ``k`` (frame k, time k) at ``T_guess`` seeing ``point_ids`` at ``uv`` / ``ur``
    on pyramid level 0, added to ``mp``."""
    from vslam.map import KeyFrame
    n = len(uv)
    kf = KeyFrame(k, k, float(k), T_guess, uv.astype(np.float32), np.zeros(n, np.int32),
                  np.zeros((n, 32), np.uint8), ur.astype(np.float32), np.ones(n, np.float32),
                  point_ids)
    mp.add_keyframe(kf)
    return kf


def _arc(n, turn, dx, dz):
    """``n`` poses, each turned ``turn`` radians further about y and moved (dx, 0, dz)."""
    return [make_pose(Rotation.from_rotvec([0, turn * k, 0]).as_matrix(), [dx * k, 0, dz * k])
            for k in range(n)]


def _drifted_keyframes(mp, cam, Pw, truth, rng):
    """``Pw`` added to ``mp`` about 5 cm off, and a keyframe per pose of ``truth`` observing all
    of them (0.3 px noise), every pose but the first guessed about 5 cm off: (point ids, kfs)."""
    ids = mp.add_points(Pw + rng.normal(0, 0.05, Pw.shape), np.zeros((len(Pw), 32), np.uint8), 0)
    kfs = []
    for k, T in enumerate(truth):
        uv, ur = _observe(cam, T, Pw, rng, noise=0.3)
        guess = T.copy()
        if k > 0:
            guess[:3, 3] += rng.normal(0, 0.05, 3)
        kfs.append(_keyframe(mp, k, guess, uv, ur, ids.copy()))
    return ids, kfs


def test_pose_optimisation_rejects_outliers():
    rng = np.random.default_rng(0)
    cam, Pw = _scene(rng)
    T_true = make_pose(Rotation.from_rotvec([0.04, -0.08, 0.02]).as_matrix(), [0.2, -0.1, 0.4])
    uv, ur = _observe(cam, T_true, Pw, rng)
    ur[::4] = -1  # some monocular observations
    uv[:40] += rng.uniform(15, 40, (40, 2))  # gross outliers
    T, inl = optimize_pose(np.eye(4), Pw, uv, ur, np.ones(len(Pw)), cam)
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.01
    assert not inl[:40].any() and inl[40:].mean() > 0.9


def test_pose_optimisation_reaches_the_robust_minimum():
    """The returned pose is a minimum of the Huber cost over its inliers (written here in
    numpy): no small twist along any of the six axes lowers it."""
    from vslam.optimize import CHI2_MONO, CHI2_STEREO, reprojection_chi2
    from vslam.pose import se3_exp
    rng = np.random.default_rng(3)
    cam, Pw = _scene(rng, 300)
    T_true = make_pose(Rotation.from_rotvec([0.02, 0.05, -0.03]).as_matrix(), [0.1, 0.05, -0.2])
    uv, ur = _observe(cam, T_true, Pw, rng, noise=1.0)
    ur[::3] = -1
    uv[:30] += rng.uniform(6, 20, (30, 2))  # outliers, some near the bound
    w = 1.2 ** (-2.0 * rng.integers(0, 4, len(Pw)))  # mixed pyramid levels
    T, inl = optimize_pose(np.eye(4), Pw, uv, ur, w, cam)
    thr = np.where(ur[inl] >= 0, CHI2_STEREO, CHI2_MONO)

    def cost(T_wc):
        chi2, _ = reprojection_chi2(inv_pose(T_wc), Pw[inl], uv[inl], ur[inl], w[inl], cam)
        return np.where(chi2 <= thr, chi2, 2 * np.sqrt(thr * chi2) - thr).sum()

    c0 = cost(T)
    for axis in range(6):
        for step in (1e-4, -1e-4):
            xi = np.zeros(6)
            xi[axis] = step
            assert cost(inv_pose(se3_exp(xi) @ inv_pose(T))) >= c0 - 1e-9 * c0
    assert inl.sum() > 240 and np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.02


def test_local_bundle_adjustment_converges_to_truth():
    from vslam.map import Map
    rng = np.random.default_rng(1)
    cam, Pw = _scene(rng, 300)
    mp = Map()
    truth = _arc(4, 0.03, 0.3, 0.2)
    ids, kfs = _drifted_keyframes(mp, cam, Pw, truth, rng)
    err_before = np.mean([np.linalg.norm(k.T_wc[:3, 3] - t[:3, 3]) for k, t in zip(kfs, truth)])
    pts_before = np.linalg.norm(mp.xyz[ids] - Pw, axis=1).mean()
    local_bundle_adjustment(kfs, {0}, mp, cam, np.ones(8), iterations=20)
    err_after = np.mean([np.linalg.norm(k.T_wc[:3, 3] - t[:3, 3]) for k, t in zip(kfs, truth)])
    pts_after = np.linalg.norm(mp.xyz[ids] - Pw, axis=1).mean()
    assert err_after < 0.2 * err_before and err_after < 0.01
    assert pts_after < 0.5 * pts_before


def test_bundle_adjustment_with_stereo_observations_only():
    """A problem without a single monocular observation (no batch of projection factors to
    add) solves as any other: the poses come back to the truth."""
    from vslam.map import Map
    from vslam.optimize import _keep_observations, apply_ba, ba_problem, solve_ba
    rng = np.random.default_rng(1)
    cam, Pw = _scene(rng, 300)
    mp = Map()
    truth = _arc(4, 0.03, 0.3, 0.2)
    _, kfs = _drifted_keyframes(mp, cam, Pw, truth, rng)
    prob = ba_problem(kfs, {0}, mp)
    prob = _keep_observations(prob, prob.ur >= 0)
    assert prob.kf.size > 0 and (prob.ur >= 0).all()
    res = solve_ba(prob, cam, np.ones(8), 20)
    assert res is not None
    apply_ba(prob, res, mp, kfs)
    err = np.mean([np.linalg.norm(k.T_wc[:3, 3] - t[:3, 3]) for k, t in zip(kfs, truth)])
    assert err < 0.01


def test_bundle_adjustment_orderings_reach_the_same_optimum():
    """Points eliminated first (the Schur complement, local BA's default; with the poses in
    COLAMD's order, global BA's) and GTSAM's METIS and COLAMD orderings solve the same
    problem: the same poses and points, at the truth."""
    from vslam.map import Map
    from vslam.optimize import _pose_colamd, ba_problem, solve_ba
    rng = np.random.default_rng(2)
    cam, Pw = _scene(rng, 200)
    mp = Map()
    truth = _arc(5, 0.02, 0.25, 0.1)
    ids, kfs = _drifted_keyframes(mp, cam, Pw, truth, rng)
    out = {}
    for order in ("points_first", "points_first_colamd", "METIS", "COLAMD"):
        res = solve_ba(ba_problem(kfs, {0}, mp), cam, np.ones(8), iterations=20, ordering=order)
        out[order] = res
        err = max(np.linalg.norm(T[:3, 3] - truth[k][:3, 3]) for k, (_, T) in res.poses.items())
        assert err < 0.01, (order, err)
    prob = ba_problem(kfs, {0}, mp)
    assert sorted(_pose_colamd(prob)) == sorted(prob.poses)  # each keyframe once
    for order in ("points_first_colamd", "METIS", "COLAMD"):
        for k, (_, T) in out[order].poses.items():
            assert np.abs(T - out["points_first"].poses[k][1]).max() < 1e-6
        assert np.abs(out[order].xyz - out["points_first"].xyz).max() < 1e-5


def test_global_bundle_adjustment_after_loops():
    """After a run that closed loops, ``Tracker.finish`` adjusts every keyframe and point
    together (keyframe 0 fixed): keyframes a pose graph left 5 cm off and points moved with
    them come back to what the observations say; without a loop nothing is touched."""
    from vslam.map import Map
    from vslam.tracking import Tracker, TrackerParams
    rng = np.random.default_rng(5)
    cam, Pw = _scene(rng, 300)
    truth = _arc(5, 0.03, 0.3, 0.2)
    for closed in (True, False):
        t = Tracker(cam, TrackerParams(stereo_factor_baselines=0))
        t.map = mp = Map()
        _, kfs = _drifted_keyframes(mp, cam, Pw, truth, rng)
        t.loop.loops = ["a closed loop"] if closed else []
        before = [k.T_wc.copy() for k in kfs]
        t.finish()
        err = np.mean([np.linalg.norm(k.T_wc[:3, 3] - T[:3, 3]) for k, T in zip(kfs, truth)])
        if closed:
            assert t.global_ba_info["done"] and t.global_ba_info["keyframes"] == 5
            assert err < 0.01
        else:
            assert t.global_ba_info is None
            assert all((k.T_wc == b).all() for k, b in zip(kfs, before))


def _bent_corridor(rng, n_kf=40, step=0.3, turn_deg=0.1):
    """A corridor walked straight (keyframes ``step`` m apart along z, points on walls at
    x = ±1.2 m, each keyframe seeing those 0.8-5 m ahead), mapped bent: every keyframe guessed
    ``turn_deg`` further turned than the one before, every point where its first observer's
    guess puts it (what odometry drift leaves before a loop's correction is spread).
    Returns (camera, map, keyframes, true poses)."""
    from vslam.camera import StereoCamera
    from vslam.map import Map
    cam = StereoCamera(400, 400, 320, 240, 640, 480, baseline=0.12)
    n = 60 * n_kf
    Pw = np.c_[rng.choice([-1.2, 1.2], n) + rng.normal(0, 0.05, n), rng.uniform(-1, 1, n),
               rng.uniform(1.0, step * n_kf + 6, n)]
    truth = [make_pose(np.eye(3), [0, 0, step * k]) for k in range(n_kf)]
    turn = make_pose(Rotation.from_rotvec([0, np.radians(turn_deg), 0]).as_matrix(), [0, 0, 0])
    guess = [np.eye(4)]
    for _ in range(1, n_kf):
        guess.append(guess[-1] @ turn @ make_pose(np.eye(3), [0, 0, step]))
    seen, first = [], np.full(n, -1)
    for k, T in enumerate(truth):
        Tcw = inv_pose(T)
        Pc = Pw @ Tcw[:3, :3].T + Tcw[:3, 3]
        u, v = cam.fx * Pc[:, 0] / Pc[:, 2] + cam.cx, cam.fy * Pc[:, 1] / Pc[:, 2] + cam.cy
        vis = np.flatnonzero((Pc[:, 2] > 0.8) & (Pc[:, 2] < 5) & (u > 0) & (u < 640)
                             & (v > 0) & (v < 480))
        first[vis[first[vis] < 0]] = k
        seen.append(vis)
    P_guess = Pw.copy()
    for i in np.flatnonzero(first >= 0):
        k = first[i]
        P_guess[i] = (guess[k] @ inv_pose(truth[k]) @ np.r_[Pw[i], 1.0])[:3]
    mp = Map()
    ids = mp.add_points(P_guess, np.zeros((n, 32), np.uint8), 0)
    kfs = []
    for k, T in enumerate(truth):
        uv, ur = _observe(cam, T, Pw[seen[k]], rng, noise=0.3)
        kfs.append(_keyframe(mp, k, guess[k].copy(), uv, ur, ids[seen[k]].copy()))
    return cam, mp, kfs, truth


def test_global_ba_straightens_a_bent_chain_within_its_iterations():
    """The final global BA's damping (Marquardt's, scaled by the Hessian's diagonal) may go
    down to ``global_ba_lambda_min``: a 12 m corridor mapped with 4° of bend (40 cm off at its
    end) converges, inside one round's 10 iterations, to what the observations' noise leaves
    (4-9 mm at the far end over three seeds; as much after 40 iterations). The floor it had
    before, 1e-4, held back such slow bends: 5.4-5.8 cm left after the 10 (in the benchmark,
    a corridor's loop-closed ATE 0.022 -> 0.014 m)."""
    from vslam.tracking import Tracker, TrackerParams
    err = {}
    for floor in (1e-6, 1e-4):
        cam, mp, kfs, truth = _bent_corridor(np.random.default_rng(3))
        kw = dict(global_ba_lambda_min=floor) if floor == 1e-4 else {}
        t = Tracker(cam, TrackerParams(stereo_factor_baselines=0, global_ba_rounds=1, **kw))
        t.map = mp
        t.loop.loops = ["a closed loop"]
        t.finish()
        assert t.global_ba_info["done"]
        if floor == 1e-6:
            assert t.global_ba_info["iterations"] < 10  # converged, not stopped
        err[floor] = max(np.linalg.norm(k.T_wc[:3, 3] - T[:3, 3]) for k, T in zip(kfs, truth))
    assert TrackerParams().global_ba_lambda_min == 1e-6
    assert err[1e-6] < 0.015 and err[1e-4] > 0.03, err


def test_global_ba_rounds_stop_when_nothing_is_left_to_gain():
    """The final global BA goes round after round (up to ``global_ba_rounds``) while a round
    still took three or more iterations, and, from the second on, removed at least
    ``global_ba_more_outliers`` of its observations as outliers."""
    from vslam.tracking import Tracker, TrackerParams
    cam, mp, _, _ = _bent_corridor(np.random.default_rng(3))

    def rounds_run(script, n_rounds):
        t = Tracker(cam, TrackerParams(global_ba_rounds=n_rounds))
        t.map = mp
        t.loop.loops = ["a closed loop"]
        run = iter(script)
        t._global_ba = lambda: dict(done=True, seconds=1.0, observations=10000,
                                    **dict(zip(("iterations", "outliers_removed"), next(run))))
        t.finish()
        return t.global_ba_info["rounds"], t.global_ba_info["seconds"]

    assert TrackerParams().global_ba_more_outliers == 0.001  # 10 of these 10000
    assert rounds_run([(5, 0), (5, 10), (5, 10), (5, 0)], 4) == (4, 4.0)
    assert rounds_run([(5, 0), (5, 9), (5, 10)], 3) == (2, 2.0)  # too few removed in round 2
    assert rounds_run([(5, 0), (2, 50), (5, 10)], 3) == (2, 2.0)  # round 2 converged
    assert rounds_run([(2, 50), (5, 10)], 3) == (1, 1.0)
    assert rounds_run([(5, 50), (5, 50), (5, 50)], 2) == (2, 2.0)


def test_frames_are_refitted_to_the_final_map():
    """A frame's inlier observations, kept from tracking, place it on the map as it ends: a
    guess 5 cm / 1 deg off comes back to the truth; too few surviving points, or a refit that
    would move it implausibly far, leave it to its reference keyframe (None)."""
    from vslam.map import Map
    from vslam.tracking import Tracker, TrackerParams
    rng = np.random.default_rng(7)
    cam, Pw = _scene(rng, 200)
    t = Tracker(cam, TrackerParams(loop_closing=False))
    t.map = mp = Map()
    ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
    T_true = make_pose(Rotation.from_rotvec([0.02, 0.1, 0]).as_matrix(), [0.4, 0.05, 0.3])
    uv, ur = _observe(cam, T_true, Pw, rng, noise=0.3)
    obs = (ids.astype(np.int32), uv.astype(np.float32), ur.astype(np.float32),
           np.zeros(len(ids), np.int8))
    guess = make_pose(Rotation.from_rotvec([0, np.radians(1.0), 0]).as_matrix(),
                      [0.05, 0, 0]) @ T_true
    T = t.refit_frame(guess, obs)
    assert T is not None and np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.005
    far = T_true.copy()
    far[:3, 3] += [0.5, 0, 0]
    assert t.refit_frame(far, obs) is None  # would move it 0.5 m
    mp.remove_points(ids[25:])
    assert t.refit_frame(guess, obs) is None  # 25 of 200 points left


def test_a_keyframe_when_tracking_loses_a_third_of_its_points():
    """The reference keyframe holds 120 points seen twice, so ORB-SLAM's rule (under 75 % of
    them: 90) never fires while the frames after it track 300, 250, then 190 points; the
    second rule does at 190, under two thirds of the 300 tracked since that keyframe. A new
    keyframe starts the count again, and with the rule off no keyframe comes at all."""
    from vslam.map import KeyFrame, Map
    from vslam.tracking import Tracker, TrackerParams
    cam, _ = _scene(np.random.default_rng(0), 1)

    def tracker(fraction):
        t = Tracker(cam, TrackerParams(loop_closing=False, keyframe_track_fraction=fraction))
        t.map = mp = Map()
        ids = mp.add_points(np.zeros((120, 3)), np.zeros((120, 32), np.uint8), 0)
        mp.n_obs[ids] = 2
        for k in range(2):
            n = 120
            mp.keyframes.append(KeyFrame(k, k, 0.0, np.eye(4), np.zeros((n, 2), np.float32),
                                         np.zeros(n, np.int32), np.zeros((n, 32), np.uint8),
                                         np.full(n, -1.0), np.zeros(n), ids.copy()))
        t.last_kf_time = 0.0
        return t

    def decisions(t, counts, t0=0.1):
        none = np.full(400, -1)
        return [t._need_keyframe(t0 + 0.05 * i, n, none, np.zeros(400))
                for i, n in enumerate(counts)]

    t = tracker(0.67)
    assert decisions(t, [300, 250, 190]) == [False, False, True]
    t.last_kf_time = 0.3  # the keyframe made at 190: the most tracked since then is new
    assert decisions(t, [190, 160, 120], t0=0.35) == [False, False, True]
    assert decisions(tracker(0.0), [300, 250, 190, 150, 120]) == [False] * 5


def test_global_ba_leaves_out_what_would_make_it_indeterminate():
    """``drop_gross_outliers``: observations 20× over the outlier threshold, and monocular-only
    points whose rays barely diverge (a two-view point drifted out to 90 m), leave the problem;
    well-observed points stay, and so do far points a stereo observation fixes.
    ``drop_weak_points`` (local BA's filter) leaves out the second kind only."""
    from vslam.map import Map
    from vslam.optimize import ba_problem, drop_gross_outliers, drop_weak_points
    rng = np.random.default_rng(6)
    cam, Pw = _scene(rng, 100)
    Pw = np.vstack([Pw, [[0.5, 0.2, 90.0], [-0.5, 0.1, 95.0]]])  # 100: mono-only, 101: stereo
    mp = Map()
    ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
    kfs = []
    for k in range(3):  # 0.2 m apart: under 0.3° of parallax at 90 m
        T = make_pose(np.eye(3), [0.1 * k, 0, 0])
        uv, ur = _observe(cam, T, Pw, rng, noise=0.3)
        ur[100] = -1
        if k == 1:
            uv[5] += 60.0  # a gross outlier
        kfs.append(_keyframe(mp, k, T, uv, ur, ids.copy()))
    prob = ba_problem(kfs, {0}, mp)
    out = drop_gross_outliers(prob, cam, np.ones(8))
    gone = {(int(k), int(p)) for k, p in zip(prob.kf, prob.pid)} - \
        {(int(k), int(p)) for k, p in zip(out.kf, out.pid)}
    assert (1, ids[5]) in gone
    assert {(k, ids[100]) for k in range(3)} <= gone
    assert ids[101] in out.points and len(gone) == 4
    assert np.allclose(out.xyz[np.searchsorted(out.points, ids[101])], Pw[101])
    # local BA's filter: the weak point only (the gross outlier is BA's own to reject)
    weak = drop_weak_points(prob)
    assert set(prob.points.tolist()) - set(weak.points.tolist()) == {ids[100]}
    assert len(weak.kf) == len(prob.kf) - 3



def test_a_window_with_nothing_held_gives_no_problem_rather_than_a_crash():
    """A local BA window whose points are all monocular rays of almost no parallax (a
    5 cm-baseline office once made one): the filters leave nothing, and say so with None
    (they used to raise on an empty problem and end the run)."""
    from vslam.map import Map
    from vslam.optimize import ba_problem, drop_gross_outliers, drop_weak_points
    rng = np.random.default_rng(7)
    cam, _ = _scene(rng, 1)
    Pw = np.c_[rng.uniform(-5, 5, 30), rng.uniform(-2, 2, 30), rng.uniform(80, 100, 30)]
    mp = Map()
    ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
    kfs = []
    for k in range(2):
        T = make_pose(np.eye(3), [0.05 * k, 0, 0])
        uv, ur = _observe(cam, T, Pw, rng, noise=0.3)
        kfs.append(_keyframe(mp, k, T, uv, np.full_like(ur, -1.0), ids.copy()))
    prob = ba_problem(kfs, {0}, mp)
    assert prob is not None and len(prob.kf) == 60
    assert drop_weak_points(prob) is None
    assert drop_gross_outliers(prob, cam, np.ones(8)) is None

def test_far_observations_become_monocular_factors():
    """``min_disparity``: an observation under it keeps only its left-image position."""
    from vslam.map import Map
    from vslam.optimize import ba_problem
    rng = np.random.default_rng(2)
    cam, Pw = _scene(rng, 200)
    mp = Map()
    ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
    kfs = []
    for k in range(2):  # two keyframes 0.1 m apart see every point
        T = make_pose(np.eye(3), [0.1 * k, 0, 0])
        uv, ur = _observe(cam, T, Pw, rng, noise=0.0)
        kfs.append(_keyframe(mp, k, T, uv, ur, ids.copy()))
    prob = ba_problem(kfs, {0}, mp, min_disparity=10.0)
    last = prob.kf == 1
    disp = cam.bf / Pw[prob.pid[last], 2]  # 5-24 px: points 2-9 m away, 48 px·m
    st = ur[prob.pid[last]] >= 0  # (a right x left of the image reads as no stereo match)
    mono = prob.ur[last][st] < 0
    assert (mono == (disp[st] < 10.0)).all() and 0.2 < mono.mean() < 0.8
    assert ((ba_problem(kfs, {0}, mp).ur[last] >= 0) == st).all()


def test_points_one_keyframe_sees_stay_out_of_ba_and_follow_it():
    """A point only one keyframe of the window sees tells the poses nothing: it is left out
    of the problem, and after the solve it moves with its keyframe."""
    from vslam.map import Map
    from vslam.optimize import ba_problem, solve_ba, apply_ba
    rng = np.random.default_rng(3)
    cam, Pw = _scene(rng, 300)
    mp = Map()
    ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
    truth = [make_pose(np.eye(3), [0.3 * k, 0, 0.1 * k]) for k in range(3)]
    kfs = []
    for k, T in enumerate(truth):
        uv, ur = _observe(cam, T, Pw, rng, noise=0.3)
        pid = ids.copy()
        if k < 2:
            pid[:50] = -1  # the first 50 points: only the last keyframe sees them
        guess = T.copy()
        guess[:3, 3] += [0.03, -0.02, 0.02] if k == 2 else 0
        kfs.append(_keyframe(mp, k, guess, uv, ur, pid))
    prob = ba_problem(kfs, {0, 1}, mp)
    assert not np.isin(ids[:50], prob.points).any() and len(prob.points) == 250
    assert (np.sort(prob.single_pid) == ids[:50]).all() and (prob.single_kf == 2).all()
    rel = inv_pose(kfs[2].T_wc) @ np.c_[mp.xyz[ids[:50]], np.ones(50)].T  # in the camera
    apply_ba(prob, solve_ba(prob, cam, np.ones(8)), mp, kfs)
    assert np.linalg.norm(kfs[2].T_wc[:3, 3] - truth[2][:3, 3]) < 0.01
    assert np.allclose(inv_pose(kfs[2].T_wc) @ np.c_[mp.xyz[ids[:50]], np.ones(50)].T, rel)


def test_ba_turning_a_keyframe_far_is_solved_again_with_a_weak_prior():
    """A local BA that turns a free keyframe further than ``max turn`` is solved again with a
    weak prior on the free poses; against hundreds of observations the prior changes nothing
    that matters: a keyframe tracked 5° off still comes back to the truth."""
    from vslam.map import Map
    from vslam.optimize import ba_problem, solve_ba, _turned
    rng = np.random.default_rng(4)
    cam, Pw = _scene(rng, 300)
    mp = Map()
    ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
    truth = [make_pose(np.eye(3), [0.3 * k, 0, 0.1 * k]) for k in range(3)]
    kfs = []
    for k, T in enumerate(truth):
        uv, ur = _observe(cam, T, Pw, rng, noise=0.3)
        guess = T.copy()
        if k == 2:
            guess[:3, :3] = Rotation.from_rotvec([0, np.radians(5), 0]).as_matrix()
        kfs.append(_keyframe(mp, k, guess, uv, ur, ids.copy()))
    results = {}
    for name, prior in (("plain", None), ("held", (1.0, 0.1, 2.0))):
        prob = ba_problem(kfs, {0, 1}, mp)
        res = solve_ba(prob, cam, np.ones(8), iterations=20, pose_prior=prior)
        results[name] = (prob.held, res.poses[2][1])
    assert not results["plain"][0] and results["held"][0]
    for _, T in results.values():
        R = T[:3, :3] @ truth[2][:3, :3].T
        assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 0.05
        assert np.linalg.norm(T[:3, 3] - truth[2][:3, 3]) < 0.01
    import gtsam
    from gtsam.symbol_shorthand import X
    v = gtsam.Values()
    v.insert(X(2), gtsam.Pose3(truth[2]))
    assert _turned(ba_problem(kfs, {0, 1}, mp), v) == pytest.approx(5.0, abs=1e-6)


def test_local_ba_in_the_helper_process_is_the_ba_solved_here():
    """``mapping_after_frames`` sends local BAs to the helper process (GTSAM holds the GIL:
    in a thread it would stop tracking): through its arrays, the same poses, points,
    outliers, iterations and weak-prior flag as solved here."""
    from vslam.map import Map
    from vslam.optimize import ba_problem, ba_result, ba_task, solve_ba
    from vslam.worker import SolverProcess
    rng = np.random.default_rng(5)
    cam, Pw = _scene(rng, 200)
    mp = Map()
    ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
    kfs = []
    for k in range(3):
        T = make_pose(np.eye(3), [0.3 * k, 0, 0.1 * k])
        uv, ur = _observe(cam, T, Pw, rng, noise=0.3)
        uv[:5] += 40.0  # a few outliers
        guess = T.copy()
        if k == 2:
            guess[:3, :3] = Rotation.from_rotvec([0, np.radians(5), 0]).as_matrix()
        kfs.append(_keyframe(mp, k, guess, uv, ur, ids.copy()))
    args = (cam, np.ones(8), 20, (1.0, 0.1, 2.0))
    here_prob = ba_problem(kfs, {0}, mp)
    here = solve_ba(here_prob, *args)
    proc = SolverProcess()
    try:
        there_prob = ba_problem(kfs, {0}, mp)
        there = ba_result(there_prob, proc.call("bundle_adjustment", ba_task(there_prob, *args)))
        assert proc.fallbacks == 0
    finally:
        proc.close()
    assert here_prob.held and there_prob.held and here_prob.iterations == there_prob.iterations
    assert sorted(here.poses) == sorted(there.poses) == [1, 2]
    for k in here.poses:
        assert np.array_equal(here.poses[k][1], there.poses[k][1])
    assert np.array_equal(here.xyz, there.xyz) and np.array_equal(here.points, there.points)
    assert np.array_equal(here.outliers, there.outliers) and len(here.outliers) >= 10


def test_helper_ba_lands_at_its_frame_and_never_across_a_loop_correction():
    """A BA in the helper process is applied just before the ``mapping_after_frames``-th frame
    after it started (the same frame in every run); one solved across a loop correction is
    dropped, since writing it back would undo the correction where it moved."""
    from concurrent.futures import Future

    from vslam.map import Map
    from vslam.optimize import ba_problem, ba_task, solve_ba_arrays
    from vslam.tracking import Tracker, TrackerParams
    rng = np.random.default_rng(6)
    cam, Pw = _scene(rng, 200)
    truth = make_pose(np.eye(3), [0.3, 0, 0.1])
    for correct in (False, True):
        t = Tracker(cam, TrackerParams(loop_closing=False, mapping_after_frames=2))
        t.map = mp = Map()
        ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
        kfs = [_keyframe(mp, 0, np.eye(4), *_observe(cam, np.eye(4), Pw, rng), ids.copy())]
        guess = truth.copy()
        guess[:3, 3] += [0.05, 0.0, 0.0]
        kfs.append(_keyframe(mp, 1, guess, *_observe(cam, truth, Pw, rng), ids.copy()))
        prob = ba_problem(kfs, {0}, mp)
        fut = Future()
        fut.set_result(solve_ba_arrays(ba_task(prob, cam, t.inv_sigma2, 10)))
        t._ba = dict(prob=prob, future=fut, kf_id=1, frames=2, epoch=t.n_corrections)
        t._poll_mapping()
        assert t._ba is not None and np.array_equal(kfs[1].T_wc, guess)  # not yet
        if correct:
            t.n_corrections += 1  # (what a loop correction landing now does)
        t._poll_mapping()
        assert t._ba is None
        moved = np.linalg.norm(kfs[1].T_wc[:3, 3] - truth[:3, 3])
        if correct:
            assert np.array_equal(kfs[1].T_wc, guess) and t.n_ba_dropped == 1
        else:
            assert moved < 0.01 and t.n_ba_dropped == 0
        t.finish()


def test_a_keyframe_right_after_one_with_a_ba_gets_none(monkeypatch):
    """``ba_skip_consecutive``: a keyframe made on the very next frame after a keyframe whose
    local BA ran leaves its BA to the keyframe after it, which gets one even when it follows
    at once; keyframes further apart all get theirs. A keyframe whose window gave no problem
    to solve had no BA: the next one gets its own."""
    from vslam import tracking
    from vslam.map import Map
    from vslam.tracking import Tracker, TrackerParams
    rng = np.random.default_rng(8)
    cam, Pw = _scene(rng, 50)
    frames = [0, 5, 6, 7, 8, 10, 11, 13]
    monkeypatch.setattr(tracking, "solve_ba", lambda *a, **k: None)  # (a BA that failed)
    for skip, empty, want in ((True, (), [0, 5, 7, 10, 13]), (False, (), frames),
                              (True, (5,), [0, 5, 6, 8, 10, 13])):
        solved = []

        def problem(kfs, fixed, mp, empty=empty, solved=solved, **kw):
            solved.append(kfs[-1].frame)
            return None if kfs[-1].frame in empty else object()  # (solve_ba never reads it)
        monkeypatch.setattr(tracking, "ba_problem", problem)
        t = Tracker(cam, TrackerParams(loop_closing=False, mapping_after_frames=0,
                                       triangulate=False, ba_skip_consecutive=skip,
                                       ba_min_parallax_deg=0.0))
        t.map = mp = Map()
        ids = mp.add_points(Pw, np.zeros((len(Pw), 32), np.uint8), 0)
        for k, f in enumerate(frames):
            kf = _keyframe(mp, k, np.eye(4), *_observe(cam, np.eye(4), Pw, rng), ids.copy())
            kf.frame = f
            t._local_mapping(kf)
        assert solved == want and t.n_ba_skipped == len(frames) - len(want)
        t.finish()


def test_maps_a_rendered_stretch(stretch, tmp_path):
    """The whole command on 100 frames (about 4 m with a turn): it keeps tracking, writes every
    output, and the trajectory's ATE stays under 1.5 % of the path length. Why that bound:
    ORB-SLAM-class stereo odometry drifts about 1 % of distance, and ATE over a stretch is
    roughly half the end drift; measured here 1.6-2.8 cm on seeds 1-3 (0.4-0.7 %), so the bound
    has a 2x margin and still fails on any real regression (the tracker before the rigid-pose
    fix drifted 0.3 m here)."""
    from vslam.slam import run_map
    seq = open_sequence(stretch)
    s = run_map(seq, tmp_path / "map", progress=False)
    assert s["lost_frames"] <= 2 and s["keyframes"] >= 5 and s["map_points"] > 500
    # a rendered rig has no disparity offset: an estimate, if the map gives one, is not applied
    off = s["disparity_offset"]
    assert off["px"] == 0.0 and (not off["estimated"] or abs(off["estimate"]) < 0.05)
    m = s["metrics"]
    assert m["ate_se3"]["n"] >= 98
    length = seq.ground_truth().path_length()
    assert 3.0 < length < 6.0
    assert m["ate_se3"]["rmse"] < 0.015 * length
    for name in ("trajectory.tum", "trajectory.kitti", "keyframes.tum", "saved.map", "points.ply",
                 "stats.json", "metrics.json", "trajectory.png"):
        assert (tmp_path / "map" / name).stat().st_size > 0


def test_features_made_ahead_track_as_features_made_in_track(stretch):
    """`vslam map` makes the next frames' features in a thread (several frames ahead) while
    this one is tracked; they never read the map, so tracking sees what it would have made
    itself: the same poses, bit for bit, and the same keyframes, however far ahead."""
    from collections import deque
    from vslam.tracking import Tracker, TrackerParams
    seq = open_sequence(stretch)
    frames = [seq.frame(i, depth=False) for i in range(40)]
    runs = []
    for ahead in (0, 1, 3):
        t = Tracker(seq.camera, TrackerParams(loop_closing=False, mapping_after_frames=0))
        poses, kfs = [], []
        queue = deque(t.features_ahead(f.left_gray, f.right_gray) for f in frames[:ahead])
        for i, f in enumerate(frames):
            cur = queue.popleft() if ahead else None
            if ahead and i + ahead < len(frames):
                queue.append(t.features_ahead(frames[i + ahead].left_gray,
                                              frames[i + ahead].right_gray))
            info = t.track(i, f.timestamp, f.left_gray, f.right_gray, cur)
            poses.append(info["pose"])
            kfs.append(info["keyframe"])
        t.finish()
        runs.append((poses, kfs))
    p0, k0 = runs[0]
    assert sum(k0) >= 3
    for p1, k1 in runs[1:]:
        assert k0 == k1
        assert all(a is not None and np.array_equal(a, b) for a, b in zip(p0, p1))


def test_first_frame_in_a_turn_is_not_taken_for_a_sideways_step(tmp_path):
    """The frame after initialisation has no velocity; the zero-motion search then looks in a
    wide window, and a 3° turn (about 30 px here) fits a sideways step nearly as well. This
    start (living room, 1.5 m/s, 15 fps) once put frame 1 7 cm and 0.5° off, and the whole run
    followed. Descriptor PnP's pose, independent of the guess, now wins there; with the check
    off (``init_agree=0``) the old start comes back, so the test can tell the two apart."""
    from vslam.geometry import rotation_angle
    from vslam.synth import SynthOptions, render_sequence
    from vslam.tracking import Tracker, TrackerParams
    out = tmp_path / "seq"
    render_sequence(out, SynthOptions(width=640, height=480, laps=1, fps=15, speed=1.5,
                                      seed=123, noise=1.5, max_frames=2), progress=False)
    seq = open_sequence(out)
    gt = seq.ground_truth()
    truth = inv_pose(gt.poses[0]) @ gt.poses[1]
    err = {}
    for agree in (0.8, 0.0):
        t = Tracker(seq.camera, TrackerParams(loop_closing=False, mapping_after_frames=0,
                                              init_agree=agree))
        for i in range(2):
            f = seq[i]
            info = t.track(i, f.timestamp, f.left_gray, f.right_gray)
        t.finish()
        E = inv_pose(truth) @ info["pose"]
        err[agree] = (np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle(E[:3, :3])), info["stage"])
    assert err[0.8][2] == "pnp" and err[0.8][0] < 0.01 and err[0.8][1] < 0.2
    assert err[0.0][0] > 0.04  # the guess's basin: what the check is there for


def test_black_frame_does_not_crash(stretch, tmp_path):
    """A dropped (black) frame in the middle: marked lost, tracking recovers afterwards."""
    import shutil

    import cv2
    seq_dir = tmp_path / "seq"
    shutil.copytree(stretch, seq_dir)
    for side in ("left", "right"):
        p = seq_dir / side / "000030.png"
        cv2.imwrite(str(p), np.zeros_like(cv2.imread(str(p))))
    from vslam.slam import run_map
    s = run_map(open_sequence(seq_dir), tmp_path / "map", max_frames=60, progress=False)
    import json
    frames = json.loads((tmp_path / "map" / "stats.json").read_text())["frames"]
    assert frames[30]["lost"] is True
    assert all(not f["lost"] for f in frames[33:])
    assert s["frames"] == 60


def test_map_command_refuses_a_single_camera(tmp_path, capsys):
    import shutil

    from vslam.cli import main
    from vslam.synth import SynthOptions, render_sequence
    seq = tmp_path / "mono"
    render_sequence(seq, SynthOptions(width=64, height=48, laps=1, max_frames=2), progress=False)
    shutil.rmtree(seq / "right")
    rc = main(["map", str(seq), "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2 and "needs a stereo sequence" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_map_frame_from_ground_truth_that_starts_late():
    """The map's frame in the world is fitted by timestamp: ground truth that covers only some
    frames (EuRoC's starts after the images do) neither crashes nor pairs the wrong poses."""
    from types import SimpleNamespace

    from vslam.io.trajectory import Trajectory
    from vslam.slam import _map_in_world
    rng = np.random.default_rng(0)
    A = make_pose(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [1.0, 2.0, -0.5])
    stamps = np.arange(40) * 0.05
    truth = [make_pose(Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix(),
                       rng.normal(0, 2.0, 3)) for _ in stamps]
    kfs = [SimpleNamespace(frame=i, timestamp=stamps[i], T_wc=inv_pose(A) @ truth[i])
           for i in range(0, 40, 3)]
    gt = Trajectory(stamps[10:], np.stack(truth[10:]))  # nothing for the first 10 frames
    seq = SimpleNamespace(ground_truth=lambda: gt, T_world_gt=np.eye(4))
    assert np.allclose(np.array(_map_in_world(seq, kfs)), A, atol=1e-9)


def test_a_path_too_short_gets_no_segment_errors(tmp_path):
    """A camera that hardly moves (EuRoC V1_01's first seconds: 6 mm) gets ATE but no KITTI
    t_err, which would be a percentage of millimetres; a path of a few metres gets both.
    ``vslam eval`` follows the same rules."""
    import json
    from vslam.cli import main as vslam_main
    from vslam.io.trajectory import Trajectory, write_trajectory
    from vslam.slam import evaluate_against
    stamps = np.arange(60) * 0.05

    def path(step):  # a quarter circle of 60 steps (Umeyama wants points off a line)
        r, a = step * 60 / (np.pi / 2), np.linspace(0, np.pi / 2, 60)
        return Trajectory(stamps, np.stack([make_pose(np.eye(3), [r * np.sin(t), r * np.cos(t), 0])
                                            for t in a]))
    for step, segments in ((1e-4, False), (0.1, True)):
        gt = path(step)
        est = Trajectory(stamps, gt.poses.copy())
        est.poses[:, 2, 3] += 0.002 * np.arange(60) * step / 0.1  # drifting upwards
        m = evaluate_against(est, gt, tmp_path)
        assert m["ate_se3"]["rmse"] >= 0
        if segments:
            assert m["kitti"]["t_err_percent"] > 0 and m["kitti"]["lengths"]
        else:
            assert m["kitti"]["t_err_percent"] is None and "too short" in m["kitti"]["note"]
        # `vslam eval` on the same two trajectories picks the same segments: the same t_err
        write_trajectory(est, tmp_path / "est.tum")
        write_trajectory(gt, tmp_path / "gt.tum")
        assert vslam_main(["eval", str(tmp_path / "est.tum"), str(tmp_path / "gt.tum"),
                           "--out", str(tmp_path / f"eval{step}")]) == 0
        e = json.loads((tmp_path / f"eval{step}" / "metrics.json").read_text())["kitti"]
        for key in ("t_err_percent", "lengths", "segments"):
            assert e[key] == pytest.approx(m["kitti"][key]), key


def test_fusion_merges_duplicates_and_adds_observations():
    """``Tracker.fuse_points`` (ORB-SLAM's fuse, used when a loop joins two places): projected
    into a keyframe, a point takes a free feature that shows it (one more observation) and
    replaces the keyframe's own duplicate of it everywhere (a third keyframe that saw the
    duplicate follows); a feature whose descriptor differs is left alone."""
    from vslam.map import Map
    from vslam.tracking import Tracker, TrackerParams
    rng = np.random.default_rng(11)
    cam, Pw = _scene(rng, 200)
    t = Tracker(cam, TrackerParams(loop_closing=False))
    t.map = mp = Map()
    desc = rng.integers(0, 256, (len(Pw), 32), dtype=np.uint8)
    a = mp.add_points(Pw, desc, 0)
    dup = mp.add_points(Pw[:60] + rng.normal(0, 0.01, (60, 3)), desc[:60], 1)
    poses = [np.eye(4), make_pose(np.eye(3), [0.2, 0, 0.1]), make_pose(np.eye(3), [0.4, 0, 0])]
    kfs = []
    for k, T in enumerate(poses):
        uv, ur = _observe(cam, T, Pw, rng, noise=0.3)
        ids = a.copy()
        if k > 0:
            ids[:60] = dup
        if k == 1:
            ids[60:120] = -1
        kf = _keyframe(mp, k, T, uv, ur, ids)
        kf.desc = desc.copy()
        kfs.append(kf)
    kfs[1].desc[100:120] = rng.integers(0, 256, (20, 32), dtype=np.uint8)  # other corners
    added, merged = t.fuse_points([kfs[1]], a, keep_given=True)
    ids = kfs[1].point_ids
    took = ids[:60] == a[:60]  # a few corners lie outside the image or crowd each other
    assert merged == took.sum() >= 54 and (took | (ids[:60] == dup)).all()
    got = ids[60:100] == a[60:100]
    assert added == got.sum() >= 36 and (got | (ids[60:100] == -1)).all()
    assert (ids[100:120] == -1).all()
    assert (kfs[2].point_ids[:60][took] == a[:60][took]).all()  # followed the merge
    assert not mp.alive[dup[took]].any() and (mp.resolve(dup[took]) == a[:60][took]).all()
    assert (mp.n_obs[a[:60][took]] == 3).all()


def test_merges_chain_and_never_cycle():
    """Merging in one call a into b and b into c sends a to c with both counts; a into b and
    b into a (a query fused with an old place it already shares points with) is skipped, so
    resolving ends (it looped for ever on the corridor once loops were taken late)."""
    from vslam.map import Map
    m = Map()
    m.add_points(np.zeros((6, 3)), np.zeros((6, 32), np.uint8), 0)
    m.n_obs[:6] = [1, 2, 3, 4, 5, 6]
    m.merge([0, 1, 3, 4], [1, 2, 4, 3])
    assert list(m.resolve(np.arange(6))) == [2, 2, 2, 3, 4, 5]
    assert m.n_obs[2] == 6 and list(m.alive[:6]) == [False, False, True, True, True, True]


def test_feature_grid_gives_the_nearest_within_each_radius():
    """FeatureGrid's bounded k-nearest query: per query point, the k nearest features within
    its own radius (inclusive), nearest first and the lower index first among features at
    the same place (ORB finds a corner at two pyramid levels), as a brute force gives."""
    from vslam.features import FeatureGrid
    rng = np.random.default_rng(11)
    for trial in range(12):
        n = int(rng.integers(1, 2500))
        xy = rng.uniform(0, [1241, 376], (n, 2)).astype(np.float32)
        if trial % 2:  # on a coarse lattice: many features at one place, many equal distances
            xy = (xy / 4).round() * 4
        q = rng.uniform(-30, [1270, 400], (200, 2)).round(1)
        radius = rng.uniform(0, 60, len(q))
        nb, nd = FeatureGrid(xy).nearest(q, radius, 12)
        d = np.hypot(*(xy.astype(np.float64)[None] - q[:, None]).transpose(2, 0, 1))
        for i in range(len(q)):
            inside = np.flatnonzero(d[i] <= radius[i])
            want = inside[np.lexsort((inside, d[i][inside]))][:12]
            k = want.size
            assert list(nb[i, :k]) == list(want) and np.allclose(nd[i, :k], d[i][want])
            assert (nb[i, k:] == n).all() and np.isinf(nd[i, k:]).all()
    assert FeatureGrid(np.zeros((0, 2))).nearest(q[:3], 5.0, 12)[1].shape == (3, 12)


def test_window_matches_against_brute_force():
    """The numba window rules and ratio test over the grid's 12 nearest candidates pick, for
    each projected point, what a numpy brute force over all features picks; searched within
    each point's own window or all within the widest one, the same."""
    from vslam.features import FeatureGrid, hamming, window_matches
    rng = np.random.default_rng(5)
    n, m, radius = 900, 400, 6.0
    xy = rng.uniform(0, [640, 480], (n, 2)).astype(np.float32)
    octave = rng.integers(0, 8, n).astype(np.int32)
    ur = np.where(rng.random(n) < 0.6, xy[:, 0] - rng.uniform(2, 40, n), -1).astype(np.float32)
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    taken = rng.random(n) < 0.1
    src = rng.integers(0, n, m)  # points seen near a feature, with a similar descriptor
    qu = xy[src, 0] + rng.normal(0, 3, m)
    qv = xy[src, 1] + rng.normal(0, 3, m)
    qur = qu - (xy[src, 0] - ur[src]) + rng.normal(0, 2, m)
    qoct = np.where(rng.random(m) < 0.5, octave[src], -1).astype(np.int64)
    qdesc = desc[src] ^ (rng.random((m, 32)) < 0.04).astype(np.uint8)
    qu[:5] = -500.0  # nothing near these
    scales = 1.2 ** np.arange(8)
    rmax = radius * scales[-1]
    grid = FeatureGrid(xy)
    reach = radius * np.where(qoct >= 0, scales[np.maximum(qoct, 0)], scales[-1])
    found = []
    for r_query in (reach, rmax):
        nb, nd = grid.nearest(np.c_[qu, qv], r_query, 12)
        found.append(window_matches(nb, nd, qur, qoct, qdesc.view(np.uint64), xy, octave, ur,
                                    taken, desc.view(np.uint64), scales, radius, 80, 0.85))
    feat, dist = found[0]
    assert (found[1][0] == feat).all() and (found[1][1] == dist).all()
    for q in range(m):
        d = np.hypot(xy[:, 0] - qu[q], xy[:, 1] - qv[q])
        near = np.argsort(d, kind="stable")[:12]
        near = near[d[near] <= rmax]
        if near.size == 0:
            assert feat[q] == -1
            continue
        r = radius * (scales[qoct[q]] if qoct[q] >= 0 else scales[octave[near]])
        ok = ((d[near] <= r) & ~taken[near] & ((ur[near] < 0) | (np.abs(qur[q] - ur[near]) <= r))
              & ((qoct[q] < 0) | (np.abs(octave[near] - qoct[q]) <= 1)))
        hd = np.where(ok, hamming(qdesc[q][None], desc[near]), 999)
        b = int(hd.argmin())
        far = ((xy[near] - xy[near[b]]) ** 2).sum(1) > 9.0
        second = np.where(far, hd, 999).min()
        want = near[b] if hd[b] <= 80 and hd[b] < 0.85 * second else -1
        assert feat[q] == want and (want < 0 or dist[q] == hd[b])
    assert 0.3 * m < (feat >= 0).sum() < m and (feat[:5] == -1).all()


def test_two_nearest_is_opencvs_brute_force_knn():
    """The numba descriptor matcher (PnP recovery, loop verification, relocalization) gives
    OpenCV's BFMatcher.knnMatch(k=2) distances, and its nearest row wherever the two nearest
    differ (a tie fails the ratio test whichever row is named); with one row, no second."""
    import cv2
    from vslam.features import two_nearest
    rng = np.random.default_rng(7)
    b = rng.integers(0, 256, (400, 32), dtype=np.uint8)
    b[6] = b[5]  # a tie for whatever is nearest to them
    src = rng.integers(0, 400, 300)
    a = b[src] ^ (rng.random((300, 32)) < 0.15).astype(np.uint8)  # near a row, not on it
    a[:50] = rng.integers(0, 256, (50, 32), dtype=np.uint8)  # near nothing
    a[50] = b[5]
    best, d1, d2 = two_nearest(a, b)
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(a, b, k=2)
    assert np.array_equal(d1, [p[0].distance for p in pairs])
    assert np.array_equal(d2, [p[1].distance for p in pairs])
    differ = d1 < d2
    assert differ.sum() > 250 and d1[50] == d2[50] == 0
    assert np.array_equal(best[differ], [p[0].trainIdx for p, k in zip(pairs, differ) if k])
    # a row made from another finds it (or its twin)
    assert np.all((best[51:] == src[51:]) | np.isin(src[51:], [5, 6]))
    one, e1, e2 = two_nearest(a[:3], b[:1])
    assert np.array_equal(one, [0, 0, 0]) and np.all(e2 == 2 ** 30)
    assert np.array_equal(e1, [p[0].distance for p in
                               cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(a[:3], b[:1], k=2)])
