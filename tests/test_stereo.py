"""Dense stereo depth against rendered and real ground truth; the `vslam depth` command."""
import json

import cv2
import numpy as np

from vslam.cli import main as vslam_main
from vslam.io import open_sequence
from vslam.stereo import StereoParams, disparity, disparity_errors, stereo_depth
from conftest import shared_path


def test_stereo_depth_on_rendered_frames(tiny_render):
    """Disparity error in pixels (resolution-free): SGBM's sub-pixel accuracy is ~0.25 px."""
    seq = open_sequence(tiny_render)
    bf = seq.camera.bf
    err = []
    for i in (4, 20, 37):
        f = seq[i]
        d = stereo_depth(f.left, f.right, bf, StereoParams(num_disparities=32))
        ok = d > 0
        assert ok.mean() > 0.4
        err.append(np.median(np.abs(bf / d[ok] - bf / f.depth[ok])))
    assert np.median(err) < 0.5


def test_middlebury_cones():
    d = shared_path("stereo_gt", "middlebury2003", "cones")
    L = cv2.cvtColor(cv2.imread(str(d / "im2.png")), cv2.COLOR_BGR2RGB)
    R = cv2.cvtColor(cv2.imread(str(d / "im6.png")), cv2.COLOR_BGR2RGB)
    gt = cv2.imread(str(d / "disp2.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 4
    checked = disparity_errors(disparity(L, R, StereoParams(num_disparities=64)), gt)
    loose = disparity_errors(disparity(L, R, StereoParams(num_disparities=64, lr_max_diff=1e9)),
                             gt)
    assert checked["bad3"] < 0.05 and checked["density"] > 0.6
    assert checked["bad3"] < loose["bad3"]  # the left-right check removes wrong pixels


def test_depth_command(tiny_render, tmp_path, capsys):
    out = tmp_path / "depth"
    rc = vslam_main(["depth", str(tiny_render), "--out", str(out), "--every", "20",
                     "--num-disparities", "32", "--quiet"])
    assert rc == 0
    stats = json.loads((out / "stats.json").read_text())
    s = stats["summary"]
    assert s["frames"] >= 2 and s["density_filled"] == 1.0 and s["density_raw"] < 1.0
    assert s["raw_vs_truth"]["a1"] > 0.9 and s["filled_vs_truth"]["a1"] > 0.8
    png = cv2.imread(str(out / "filled" / "000000.png"), cv2.IMREAD_UNCHANGED)
    npy = np.load(out / "filled" / "000000.npy")
    assert png.dtype == np.uint16 and np.allclose(png / 1000.0, npy, atol=6e-4)
    assert list((out / "preview").iterdir())
    capsys.readouterr()
    # --no-fill writes raw depth only
    rc = vslam_main(["depth", str(tiny_render), "--out", str(tmp_path / "raw"), "--every", "30",
                     "--no-fill", "--num-disparities", "32", "--quiet"])
    assert rc == 0 and not (tmp_path / "raw" / "filled").exists()


def test_depth_refuses_a_single_camera(tmp_path, capsys):
    from vslam.synth import SynthOptions, render_sequence
    import shutil
    seq = tmp_path / "mono"
    render_sequence(seq, SynthOptions(width=64, height=48, laps=1, max_frames=2), progress=False)
    shutil.rmtree(seq / "right")
    shutil.rmtree(seq / "depth")
    rc = vslam_main(["depth", str(seq), "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2 and "no right image and no depth" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_sad_profile_matches_brute_force():
    """The numba SAD profile of stereo refinement against the plain definition: 11×11 windows
    less their centre pixel (or their mean, counted 121 times over) at 11 offsets, and the
    four half windows."""
    import cv2
    from vslam.features import _sad_profile
    rng = np.random.default_rng(2)
    L_img = rng.integers(0, 256, (60, 90), dtype=np.uint8)
    R_img = rng.integers(0, 256, (60, 90), dtype=np.uint8)
    w, L = 5, 5
    xi, yi = rng.integers(10, 80, 25), rng.integers(5, 55, 25)
    xr = rng.integers(w + L, 90 - w - L, 25)
    Li, Ri = L_img.astype(int), R_img.astype(int)
    for zmean in (False, True):
        sad, halves = _sad_profile(L_img, R_img, cv2.integral(L_img), cv2.integral(R_img),
                                   xi, yi, xr, w, L, zmean)
        for i in range(25):
            def window(img, x):
                W = img[yi[i] - w:yi[i] + w + 1, x - w:x + w + 1]
                return W.size * W - W.sum() if zmean else W - img[yi[i], x]
            P = window(Li, xi[i])
            for k in range(2 * L + 1):
                A = np.abs(P - window(Ri, xr[i] + k - L))
                assert sad[i, k] == A.sum()
                assert list(halves[:, i, k]) == [A[:, :w + 1].sum(), A[:, w:].sum(),
                                                 A[:w + 1].sum(), A[w:].sum()]
