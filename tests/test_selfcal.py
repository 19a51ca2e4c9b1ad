"""Stereo self-calibration (vslam.selfcal): the disparity offset read from the map."""
import json

import numpy as np
import pytest

from vslam.camera import StereoCamera
from vslam.map import KeyFrame, Map
from vslam.selfcal import apply_offset, disparity_residuals, estimate_offset

from conftest import shared_path


def _synthetic_map(offset, n_points=600, n_kf=8, step=1.0, noise=0.1, seed=0, depth=(10, 60)):
    """Keyframes along a straight road (x right, z forward), every ``step`` m; far points
    (``depth`` metres beyond the last keyframe) seen by all of them, at their true place in
    the map; each keyframe's stereo disparities measured ``offset`` px short, with Gaussian
    noise."""
    rng = np.random.default_rng(seed)
    cam = StereoCamera(700.0, 700.0, 600.0, 180.0, 1200, 360, 0.5)
    mp = Map()
    P = np.c_[rng.uniform(-15, 15, n_points), rng.uniform(-3, 1, n_points),
              rng.uniform(*depth, n_points) + n_kf * step]
    ids = mp.add_points(P, np.zeros((n_points, 32), np.uint8), 0)
    for k in range(n_kf):
        T = np.eye(4)
        T[2, 3] = k * step
        Pc = P - T[:3, 3]
        u = cam.fx * Pc[:, 0] / Pc[:, 2] + cam.cx
        v = cam.fy * Pc[:, 1] / Pc[:, 2] + cam.cy
        d = cam.bf / Pc[:, 2] - offset + rng.normal(0, noise, n_points)
        kf = KeyFrame(k, k, float(k), T, np.c_[u, v].astype(np.float32),
                      np.zeros(n_points, np.int32), np.zeros((n_points, 32), np.uint8),
                      (u - d).astype(np.float32), (cam.bf / d).astype(np.float32), ids.copy())
        mp.add_keyframe(kf)
    return mp, cam


@pytest.mark.parametrize("offset", [0.0, 0.15, -0.1])
def test_offset_read_from_a_map_of_true_points(offset):
    """Where the map's far points are where they truly are, the estimate (the median over
    points of their clipped mean residuals) is the offset (600 points × 8 keyframes, 0.1 px
    of noise: within 0.01 px)."""
    mp, cam = _synthetic_map(offset)
    res, pts = disparity_residuals(mp.keyframes, mp, cam, cam.fx / 40 * 10, 2.0)
    assert len(res) > 2000
    est = estimate_offset(res, pts, 1000)
    assert est == pytest.approx(offset, abs=0.01)


@pytest.mark.parametrize("offset", [0.0, 0.15])
def test_a_few_points_with_a_wrong_depth_do_not_read_as_an_offset(offset):
    """A young map's error sits in a few points whose depth is off. 15 % of the far points
    off by as much as 0.8 px of disparity in every keyframe that sees them (each point's
    observations share its error): the mean of all observations reads that as +0.12 px of
    offset (past the mapper's threshold), the median over points of each point's mean
    residual still reads the true offset."""
    mp, cam = _synthetic_map(offset)
    rng = np.random.default_rng(1)
    bad = rng.choice(mp.n_points, int(0.15 * mp.n_points), replace=False)
    for kf in mp.keyframes:  # feature i is point i in every keyframe
        kf.ur[bad] += 0.8  # 0.8 px less disparity measured: the point predicts more
    res, pts = disparity_residuals(mp.keyframes, mp, cam, cam.fx / 40 * 10, 2.0)
    assert len(res) == len(pts) > 2000
    assert set(np.unique(pts)) <= set(range(mp.n_points))
    assert np.mean(np.clip(res, -1, 1)) - offset > 0.09  # the mean of observations
    assert estimate_offset(res, pts, 1000) == pytest.approx(offset, abs=0.02)
    assert estimate_offset(res, pts, len(res) + 1) is None


def test_observations_chosen_by_predicted_disparity_and_span():
    """Only predicted disparities in [1, max) count (not measured ones: those would keep the
    observations whose noise pushed them under the bound); points whose observers span fewer
    baselines than asked are left out; too few residuals give no estimate."""
    bound = 15.0
    # points whose disparity lies within 1 px of the bound (350 / 15 = 23 m), 0.5 px of noise
    mp, cam = _synthetic_map(0.0, n_points=3000, noise=0.5, n_kf=4,
                             depth=(350 / 16 - 4, 350 / 14 - 4))
    res, pts = disparity_residuals(mp.keyframes, mp, cam, bound, 2.0)
    n_pred = 0
    for kf in mp.keyframes:
        z = mp.xyz[kf.point_ids][:, 2] - kf.T_wc[2, 3]
        n_pred += int(((cam.bf / z >= 1) & (cam.bf / z < bound)).sum())
    assert len(res) == n_pred
    assert abs(estimate_offset(res, pts, 100)) < 0.03
    # the same observations picked by their measured disparity read far from 0
    meas = []
    for kf in mp.keyframes:
        z = mp.xyz[kf.point_ids][:, 2] - kf.T_wc[2, 3]
        d = kf.xy[:, 0] - kf.ur
        pick = (d >= 1) & (d < bound)
        meas.append(cam.bf / z[pick] - d[pick])
    assert np.mean(np.concatenate(meas)) > 0.1
    # 3 m of travel between the first and last keyframe: 6 baselines
    assert len(disparity_residuals(mp.keyframes, mp, cam, bound, 6.5)[0]) == 0
    assert estimate_offset(res, pts, len(res) + 1) is None


def test_apply_offset():
    x = np.array([100.0, 50.0, 20.0, 30.0], np.float32)
    ur = np.array([90.0, -1.0, 19.9, 25.0], np.float32)
    depth = np.array([7.0, 0.0, 350.0, 14.0], np.float32)
    before = ur.copy(), depth.copy()
    u2, d2 = apply_offset(x, ur, depth, -0.2, 70.0)
    assert np.array_equal(ur, before[0]) and np.array_equal(depth, before[1])  # untouched
    assert u2[0] == pytest.approx(90.2) and d2[0] == pytest.approx(70 / 9.8)
    assert u2[1] == -1 and d2[1] == 0  # unmatched stays so
    assert u2[2] == -1 and d2[2] == 0  # 0.1 px of disparity less 0.2: no match any more
    assert d2[3] == pytest.approx(70 / 4.8)


def test_kitti_disparity_offset_is_read_and_applied(tmp_path):
    """KITTI seq1_51's factory calibration reads disparities ~0.1 px short. The mapper reads
    the offset from its own map within the first 20 frames and applies it; the path is then
    a fraction of a percent shorter, and its error with it (ATE without loop closing, as it
    stood before: 0.074 m; ORB-SLAM3 0.046-0.059 m on this sequence)."""
    from vslam.io import open_sequence
    from vslam.slam import run_map
    from vslam.tracking import TrackerParams
    seq = open_sequence(shared_path("kitti", "seq1_51"))
    s = run_map(seq, tmp_path / "map", TrackerParams(loop_closing=False), progress=False)
    off = s["disparity_offset"]
    assert off["estimated"] and off["frame"] <= 20
    assert 100 < off["points"] < off["samples"]  # several observations a point
    assert 0.06 < off["px"] < 0.25
    assert s["metrics"]["ate_se3"]["rmse"] < 0.04
    # the map carries it, for relocalization in the same rig
    from vslam.io.mapfile import load_map
    assert load_map(tmp_path / "map" / "saved.map").header["disparity_offset_px"] == off["px"]
    stats = json.loads((tmp_path / "map" / "stats.json").read_text())
    assert stats["summary"]["disparity_offset"]["px"] == off["px"]
    # a fixed offset of 0 is the mapper as before
    s0 = run_map(seq, tmp_path / "map0", TrackerParams(loop_closing=False,
                                                        disparity_offset=0.0), progress=False)
    assert s0["disparity_offset"] == dict(px=0.0, estimated=False)
    assert s0["metrics"]["ate_se3"]["rmse"] > 0.06



def test_relocalization_applies_the_maps_offset(lap1_map, two_laps, tmp_path, monkeypatch):
    """Relocalization with the mapper's camera matches stereo as the mapper did: with the
    map's disparity offset (the rig's, not the map's: stored in its header)."""
    from vslam import relocalize
    from vslam.io import open_sequence
    from vslam.io.mapfile import read_map_file, write_map_file
    map_path, n1 = lap1_map
    md = read_map_file(map_path)
    assert md.header["disparity_offset_px"] == 0.0  # a render: none
    header = {k: v for k, v in md.header.items() if k not in ("arrays", "payload_bytes")}
    header["disparity_offset_px"] = 0.2
    write_map_file(tmp_path / "offset.map", header, md.arrays)
    seen = []

    class Spy(relocalize.Localizer):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            seen.append(self.t.disparity_offset)

    monkeypatch.setattr(relocalize, "Localizer", Spy)
    relocalize.run_relocalize(tmp_path / "offset.map", open_sequence(two_laps), tmp_path / "r",
                              start=n1, max_frames=3, progress=False)
    assert seen == [0.2]
