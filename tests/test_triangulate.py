"""Two-view points between keyframes: far texture that stereo alone leaves out of the map."""
import numpy as np
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.geometry import inv_pose, make_pose
from vslam.map import KeyFrame
from vslam.triangulate import TriangulationParams, triangulate_pair

SCALES = (1.2 ** np.arange(8)).astype(np.float32)


def _keyframe(k, cam, T_wc, Pw, desc, rng, noise=0.3, order=None):
    """A keyframe seeing ``Pw`` (features in ``order``), monocular observations only."""
    Tcw = inv_pose(T_wc)
    Pc = Pw @ Tcw[:3, :3].T + Tcw[:3, 3]
    uv = np.stack([cam.fx * Pc[:, 0] / Pc[:, 2] + cam.cx, cam.fy * Pc[:, 1] / Pc[:, 2] + cam.cy], 1)
    uv += rng.normal(0, noise, uv.shape)
    order = np.arange(len(Pw)) if order is None else order
    n = len(order)
    return KeyFrame(k, k, float(k), T_wc, uv[order].astype(np.float32), np.zeros(n, np.int32),
                    desc[order], np.full(n, -1, np.float32), np.zeros(n, np.float32),
                    np.full(n, -1))


def _far_scene(seed=0, n=300):
    rng = np.random.default_rng(seed)
    cam = StereoCamera(400, 400, 320, 240, 640, 480, baseline=0.12)
    # 15-40 m away: 125-330 baselines, far beyond what one stereo pair measures well
    Pw = np.c_[rng.uniform(-8, 8, n), rng.uniform(-4, 4, n), rng.uniform(15, 40, n)]
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    T1 = np.eye(4)
    T2 = make_pose(Rotation.from_rotvec([0, 0.02, 0]).as_matrix(), [1.5, 0.05, 0.8])
    return rng, cam, Pw, desc, T1, T2


def test_far_points_are_triangulated_from_two_keyframes():
    rng, cam, Pw, desc, T1, T2 = _far_scene()
    perm = rng.permutation(len(Pw))  # the second keyframe lists its features in another order
    kf1 = _keyframe(0, cam, T1, Pw, desc, rng)
    kf2 = _keyframe(1, cam, T2, Pw, desc, rng, order=perm)
    all1, all2 = np.arange(len(Pw)), np.arange(len(Pw))
    i1, i2, X = triangulate_pair(kf1, kf2, cam, SCALES, all1, all2)
    assert len(i1) > 0.6 * len(Pw)  # the rest: under a degree of parallax
    assert np.mean(perm[i2] == i1) > 0.99  # the right partners
    rel = np.linalg.norm(X - Pw[i1], axis=1) / Pw[i1, 2]
    # 0.3 px noise at 1-6 degrees of parallax: a few per cent of the range
    assert np.median(rel) < 0.03 and rel.max() < 0.3
    # only free features are used
    i1b, _, _ = triangulate_pair(kf1, kf2, cam, SCALES, all1[:100], all2)
    assert set(i1b) <= set(range(100))


def test_no_points_without_baseline_or_without_agreement():
    rng, cam, Pw, desc, T1, T2 = _far_scene(1)
    kf1 = _keyframe(0, cam, T1, Pw, desc, rng)
    idx = np.arange(len(Pw))
    # closer together than the stereo pair: nothing the stereo depth did not already give
    near = make_pose(np.eye(3), [0.05, 0, 0.05])
    assert len(triangulate_pair(kf1, _keyframe(1, cam, near, Pw, desc, rng), cam, SCALES,
                                idx, idx)[0]) == 0
    # other descriptors at the same places: no matches, no points
    other = rng.integers(0, 256, desc.shape, dtype=np.uint8)
    assert len(triangulate_pair(kf1, _keyframe(1, cam, T2, Pw, other, rng), cam, SCALES,
                                idx, idx)[0]) == 0
    # a wrong relative pose (the second keyframe 20 degrees off): the epipolar band or the
    # reprojection check turns the true matches away
    wrong = T2 @ make_pose(Rotation.from_rotvec([0, 0.35, 0]).as_matrix(), [0, 0, 0])
    kf2 = _keyframe(1, cam, T2, Pw, desc, rng)
    kf2.T_wc = wrong
    assert len(triangulate_pair(kf1, kf2, cam, SCALES, idx, idx)[0]) < 0.05 * len(Pw)


def test_parallax_threshold():
    rng, cam, Pw, desc, T1, T2 = _far_scene(2)
    kf1 = _keyframe(0, cam, T1, Pw, desc, rng)
    kf2 = _keyframe(1, cam, T2, Pw, desc, rng)
    idx = np.arange(len(Pw))
    n1 = len(triangulate_pair(kf1, kf2, cam, SCALES, idx, idx)[0])
    n3 = len(triangulate_pair(kf1, kf2, cam, SCALES, idx, idx,
                              TriangulationParams(min_parallax_deg=3.0))[0])
    assert 0 < n3 < n1


def test_band_search_matches_brute_force():
    """The numba epipolar-band search finds, for each line, the same nearest and second
    nearest descriptor among the in-band, near-level features as a numpy brute force."""
    from vslam.features import hamming
    from vslam.triangulate import _band_search
    rng = np.random.default_rng(4)
    n1, n2 = 150, 220
    ang = rng.uniform(0, np.pi, n1)
    lines = np.c_[np.cos(ang), np.sin(ang), -rng.uniform(100, 400, n1)]
    x2 = rng.uniform(0, 640, (n2, 2))
    band_sq = rng.uniform(1, 400, n2)
    o1, o2 = rng.integers(0, 8, n1), rng.integers(0, 8, n2)
    d1 = rng.integers(0, 256, (n1, 32), dtype=np.uint8)
    d2 = rng.integers(0, 256, (n2, 32), dtype=np.uint8)
    d2[:40] = d1[:40] ^ (rng.random((40, 32)) < 0.05).astype(np.uint8)  # some near twins
    best, second, arg = _band_search(lines, band_sq, x2, o1, o2, 2, d1.view(np.uint64),
                                     d2.view(np.uint64))
    e = lines[:, :2] @ x2.T + lines[:, 2:]
    ok = (e ** 2 < band_sq) & (np.abs(o1[:, None] - o2) <= 2)
    H = np.where(ok, hamming(d1[:, None], d2[None]), 1 << 20)
    srt = np.sort(H, axis=1)
    assert ok.any(1).sum() > 100
    assert (best == srt[:, 0]).all() and (second == srt[:, 1]).all()
    has = best < 1 << 20
    assert (H[np.flatnonzero(has), arg[has]] == best[has]).all() and (arg[~has] == -1).all()
