"""Sequence readers on the shared real data, and the one-line errors on bad input."""
import shutil

import cv2
import numpy as np
import pytest

from vslam.errors import CalibrationError, SequenceError
from vslam.io import open_sequence
from vslam.io.sequence import detect_kind
from conftest import shared_path


def row_offsets(left, right, n=2000):
    """|Δy| of ORB matches between the two images (cross-checked, plausible disparity)."""
    orb = cv2.ORB_create(n)
    k1, d1 = orb.detectAndCompute(left, None)
    k2, d2 = orb.detectAndCompute(right, None)
    m = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d1, d2)
    m = [x for x in m if x.distance < 40]
    p1 = np.array([k1[x.queryIdx].pt for x in m])
    p2 = np.array([k2[x.trainIdx].pt for x in m])
    dx = p1[:, 0] - p2[:, 0]
    keep = (dx > -1) & (dx < 200)
    return np.abs(p1[keep, 1] - p2[keep, 1])


def test_kitti_reader():
    seq = open_sequence(shared_path("kitti", "seq1_51"))
    assert seq.kind == "kitti" and len(seq) == 51
    cam = seq.camera
    assert cam.fx == pytest.approx(707.0912) and cam.baseline == pytest.approx(0.537, abs=1e-3)
    assert cam.size == (1226, 370)
    f = seq[10]
    assert f.left.shape == (370, 1226) and f.right.shape == (370, 1226)
    assert f.timestamp == pytest.approx(1.0)
    assert np.allclose(seq[0].pose, np.eye(4), atol=1e-6)
    assert seq.ground_truth() is not None and len(seq.ground_truth()) == 51
    dy = row_offsets(f.left, f.right)
    assert len(dy) > 200 and np.median(dy) < 1.0


def test_euroc_reader_rectifies():
    root = shared_path("euroc", "V1_01_micro")
    seq = open_sequence(root)
    assert seq.kind == "euroc" and len(seq) == 60 and seq.has_right
    cam = seq.camera
    assert 0.10 < cam.baseline < 0.12  # the VI-sensor's ~11 cm
    f = seq[30]
    dy = row_offsets(f.left, f.right)
    assert len(dy) > 100 and np.median(dy) < 1.0
    # a frame read without its right image, the right image read on its own: the same pixels
    g = seq.frame(30, depth=False, right=False)
    assert g.right is None and np.array_equal(g.left, f.left)
    assert np.array_equal(seq.right_gray(30), f.right_gray)
    # the raw images are not row-aligned (distortion, rotation between the cameras)
    raw_l = cv2.imread(str(seq.left_files[30]), cv2.IMREAD_GRAYSCALE)
    raw_r = cv2.imread(str(seq.right_files[30]), cv2.IMREAD_GRAYSCALE)
    assert np.median(row_offsets(raw_l, raw_r)) > np.median(dy)
    # ground truth starts about 1 s after the first frame
    gt = seq.ground_truth()
    assert gt is not None and 20 < len(gt) < 60
    assert seq[0].pose is None and seq[59].pose is not None


def test_tum_rgbd_reader(tmp_path):
    src = shared_path("rgbd", "slambook2_ch7")
    root = tmp_path / "rgbd_dataset_freiburg2_desk"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in (1, 2):
        shutil.copy(src / f"{i}.png", root / "rgb" / f"{i}.png")
        shutil.copy(src / f"{i}_depth.png", root / "depth" / f"{i}.png")
    (root / "rgb.txt").write_text("# rgb\n100.000 rgb/1.png\n100.033 rgb/2.png\n")
    (root / "depth.txt").write_text("# depth\n100.005 depth/1.png\n100.040 depth/2.png\n")
    (root / "groundtruth.txt").write_text("99.9 0 0 0 0 0 0 1\n100.1 1 0 0 0 0 0 1\n")
    seq = open_sequence(root)
    assert seq.kind == "tum" and len(seq) == 2 and not seq.has_right
    assert seq.camera.fx == pytest.approx(520.9)
    f = seq[0]
    raw = cv2.imread(str(src / "1_depth.png"), cv2.IMREAD_UNCHANGED)
    assert f.left.ndim == 3 and f.depth.dtype == np.float32
    assert np.allclose(f.depth, raw / 5000.0)
    assert 0.2 < (f.depth == 0).mean() < 0.5  # real Kinect holes
    assert f.pose[0, 3] == pytest.approx(0.5, abs=1e-6)  # interpolated GT


@pytest.fixture
def kitti_copy(tmp_path):
    src = shared_path("kitti", "seq1_51")
    dst = tmp_path / "seq"
    for d in ("image_0", "image_1"):
        (dst / d).mkdir(parents=True)
        for i in range(4):
            shutil.copy(src / d / f"{i:06d}.png", dst / d / f"{i:06d}.png")
    shutil.copy(src / "calib.txt", dst / "calib.txt")
    (dst / "times.txt").write_text("0.0\n0.1\n0.2\n0.3\n")
    return dst


def test_bad_input_errors(kitti_copy, tmp_path):
    seq = kitti_copy
    assert len(open_sequence(seq)) == 4
    with pytest.raises(SequenceError, match="no such folder"):
        open_sequence(tmp_path / "nope")
    with pytest.raises(SequenceError, match="not a recognised"):
        open_sequence(tmp_path)
    # non-monotonic timestamps
    (seq / "times.txt").write_text("0.0\n0.2\n0.1\n0.3\n")
    with pytest.raises(SequenceError, match="not increasing"):
        open_sequence(seq)
    (seq / "times.txt").write_text("0.0\n0.1\n0.2\n0.3\n")
    # unreadable image: detected when the frame is loaded, naming the file
    (seq / "image_0" / "000002.png").write_bytes(b"not a png")
    with pytest.raises(SequenceError, match="000002.png: unreadable"):
        open_sequence(seq)[2]
    shutil.copy(seq / "image_0" / "000001.png", seq / "image_0" / "000002.png")
    # left/right count mismatch
    (seq / "image_1" / "000003.png").unlink()
    with pytest.raises(SequenceError, match="4 left images but 3 right"):
        open_sequence(seq)
    shutil.copy(seq / "image_0" / "000003.png", seq / "image_1" / "000003.png")
    # left/right size mismatch
    img = cv2.imread(str(seq / "image_1" / "000000.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(seq / "image_1" / "000000.png"), img[:, :600])
    with pytest.raises(SequenceError, match="right image is 600x370"):
        open_sequence(seq)
    cv2.imwrite(str(seq / "image_1" / "000000.png"), img)
    # calibration missing or degenerate
    calib = (seq / "calib.txt").read_text()
    (seq / "calib.txt").unlink()
    with pytest.raises(CalibrationError, match="calibration missing"):
        open_sequence(seq)
    (seq / "calib.txt").write_text(calib.replace("7.070912000000e+02", "0.0", 1))
    with pytest.raises(CalibrationError, match="degenerate"):
        open_sequence(seq)
    (seq / "calib.txt").write_text(calib)
    # empty image folder
    for p in (seq / "image_0").iterdir():
        p.unlink()
    with pytest.raises(SequenceError, match="no images"):
        open_sequence(seq)


def test_detect_kind(tmp_path):
    (tmp_path / "mav0" / "cam0").mkdir(parents=True)
    assert detect_kind(tmp_path) == "euroc"
    with pytest.raises(SequenceError, match="missing"):
        open_sequence(tmp_path)
