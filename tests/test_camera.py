import pytest

from vslam.camera import StereoCamera, read_orbslam_settings, write_orbslam_settings
from vslam.errors import CalibrationError


def test_orbslam2_settings_round_trip(tmp_path):
    cam = StereoCamera(718.856, 718.856, 607.1928, 185.2157, 1241, 376, baseline=0.5372, fps=10)
    write_orbslam_settings(cam, tmp_path / "s.yaml")
    text = (tmp_path / "s.yaml").read_text()
    assert text.startswith("%YAML:1.0") and "Camera.bf:" in text
    back = read_orbslam_settings(tmp_path / "s.yaml")
    assert back.fx == pytest.approx(cam.fx) and back.cx == pytest.approx(cam.cx)
    assert back.baseline == pytest.approx(cam.baseline, rel=1e-6)
    assert back.bf == pytest.approx(cam.fx * cam.baseline, rel=1e-6)
    assert back.size == (1241, 376)


def test_reads_orbslam_style_files(tmp_path):
    # An ORB-SLAM2 KITTI settings file as shipped (opencv-matrix tags, comments) ...
    (tmp_path / "kitti.yaml").write_text("""%YAML:1.0
# Camera calibration
Camera.fx: 707.0912
Camera.fy: 707.0912
Camera.cx: 601.8873
Camera.cy: 183.1104
Camera.k1: 0.0
Camera.width: 1241
Camera.height: 376
Camera.fps: 10.0
Camera.bf: 379.8145
Camera.RGB: 1
ThDepth: 35
LEFT.R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
ORBextractor.nFeatures: 2000
""")
    cam = read_orbslam_settings(tmp_path / "kitti.yaml")
    assert cam.baseline == pytest.approx(379.8145 / 707.0912)
    assert cam.extra["ThDepth"] == 35
    # ... and an ORB-SLAM3 one.
    (tmp_path / "o3.yaml").write_text("""%YAML:1.0
File.version: "1.0"
Camera.type: "PinHole"
Camera1.fx: 458.0
Camera1.fy: 457.0
Camera1.cx: 367.0
Camera1.cy: 248.0
Camera.width: 752
Camera.height: 480
Stereo.b: 0.11
""")
    cam3 = read_orbslam_settings(tmp_path / "o3.yaml")
    assert cam3.baseline == pytest.approx(0.11) and cam3.width == 752


def test_bad_calibration(tmp_path):
    with pytest.raises(CalibrationError, match="degenerate focal"):
        StereoCamera(0.0, 500, 320, 240, 640, 480)
    with pytest.raises(CalibrationError, match="baseline"):
        StereoCamera(500, 500, 320, 240, 640, 480, baseline=-0.1)
    (tmp_path / "no.yaml").write_text("%YAML:1.0\nfoo: 1\n")
    with pytest.raises(CalibrationError, match="Camera.fx"):
        read_orbslam_settings(tmp_path / "no.yaml")
    (tmp_path / "broken.yaml").write_text("%YAML:1.0\nCamera.fx: [1,\n")
    with pytest.raises(CalibrationError, match="not valid YAML"):
        read_orbslam_settings(tmp_path / "broken.yaml")
    with pytest.raises(CalibrationError, match="cannot read"):
        read_orbslam_settings(tmp_path / "missing.yaml")
