"""Pinhole stereo camera model and ORB-SLAM2-style settings files.

The camera is rectified: left and right images share fx, fy, cx, cy and differ by a translation of
``baseline`` metres along the left camera's x axis. ``baseline`` is None for a single camera or an
RGB-D sensor.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from .errors import CalibrationError
from .fileio import write_text


@dataclass(frozen=True)
class StereoCamera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    baseline: float | None = None  # metres; None = monocular / RGB-D
    fps: float = 10.0
    depth_scale: float | None = None  # RGB-D depth image units per metre (e.g. 5000 for TUM)
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        self.validate()

    # -- derived quantities -------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def bf(self) -> float | None:
        """fx · baseline (ORB-SLAM2's ``Camera.bf``); disparity = bf / depth."""
        return None if self.baseline is None else self.fx * self.baseline

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    @property
    def is_stereo(self) -> bool:
        return self.baseline is not None

    def validate(self, source: str = "camera") -> None:
        vals = dict(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy)
        for k, v in vals.items():
            if v is None or not math.isfinite(float(v)):
                raise CalibrationError(f"{source}: {k} is missing or not finite")
        if self.fx <= 0 or self.fy <= 0:
            raise CalibrationError(f"{source}: degenerate focal length fx={self.fx} fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(f"{source}: degenerate image size {self.width}x{self.height}")
        if self.baseline is not None and not (math.isfinite(self.baseline) and self.baseline > 0):
            raise CalibrationError(f"{source}: degenerate stereo baseline {self.baseline}")

    def scaled(self, factor: float) -> "StereoCamera":
        """The camera for images resized by ``factor``."""
        return replace(self, fx=self.fx * factor, fy=self.fy * factor,
                       cx=(self.cx + 0.5) * factor - 0.5, cy=(self.cy + 0.5) * factor - 0.5,
                       width=int(round(self.width * factor)), height=int(round(self.height * factor)))

    # -- geometry ----------------------------------------------------------------------------
    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """Project N×3 camera-frame points to N×2 pixels (no check of z > 0)."""
        p = np.asarray(pts_cam, dtype=np.float64)
        z = p[:, 2]
        return np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """N×2 pixels and N depths (metres) to N×3 camera-frame points."""
        uv = np.asarray(uv, dtype=np.float64)
        d = np.asarray(depth, dtype=np.float64)
        x = (uv[:, 0] - self.cx) / self.fx * d
        y = (uv[:, 1] - self.cy) / self.fy * d
        return np.stack([x, y, d], axis=1)

    def depth_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        if self.bf is None:
            raise CalibrationError("depth from disparity needs a stereo camera (baseline)")
        disp = np.asarray(disparity, dtype=np.float32)
        out = np.zeros_like(disp)
        ok = disp > 0
        out[ok] = self.bf / disp[ok]
        return out

    # -- dict / yaml -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = dict(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy, width=self.width,
                 height=self.height, baseline=self.baseline, fps=self.fps)
        if self.depth_scale is not None:
            d["depth_scale"] = self.depth_scale
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "camera") -> "StereoCamera":
        try:
            return cls(fx=float(d["fx"]), fy=float(d["fy"]), cx=float(d["cx"]), cy=float(d["cy"]),
                       width=int(d["width"]), height=int(d["height"]),
                       baseline=None if d.get("baseline") is None else float(d["baseline"]),
                       fps=float(d.get("fps", 10.0)),
                       depth_scale=None if d.get("depth_scale") is None else float(d["depth_scale"]))
        except KeyError as e:
            raise CalibrationError(f"{source}: camera entry {e.args[0]!r} missing") from None
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{source}: bad camera value ({e})") from None


# ---------------------------------------------------------------------------------------------
# ORB-SLAM2 / ORB-SLAM3 settings YAML (OpenCV FileStorage flavour)
# ---------------------------------------------------------------------------------------------

class _OpenCVLoader(yaml.SafeLoader):
    pass


def _opencv_matrix(loader, node):
    m = loader.construct_mapping(node, deep=True)
    return np.array(m["data"], dtype=np.float64).reshape(int(m["rows"]), int(m["cols"]))


_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)
_OpenCVLoader.add_constructor("!opencv-matrix", _opencv_matrix)


def load_opencv_yaml(path: str | Path) -> dict:
    """Read an OpenCV FileStorage YAML file (``%YAML:1.0`` header, ``!!opencv-matrix`` tags)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read ({e.strerror})") from None
    text = re.sub(r"^%YAML[: ]1\.0\s*\n", "", text)
    text = text.replace("!!opencv-matrix", "!opencv-matrix")
    try:
        data = yaml.load(text, Loader=_OpenCVLoader)  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as e:
        raise CalibrationError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{path}: not a YAML mapping")
    return data


def read_orbslam_settings(path: str | Path) -> StereoCamera:
    """Camera from an ORB-SLAM2 (``Camera.fx``) or ORB-SLAM3 (``Camera1.fx``) settings file."""
    path = Path(path)
    d = load_opencv_yaml(path)
    prefix = "Camera." if "Camera.fx" in d else "Camera1." if "Camera1.fx" in d else None
    if prefix is None:
        raise CalibrationError(f"{path}: no Camera.fx (ORB-SLAM2) or Camera1.fx (ORB-SLAM3) entry")

    def get(key, default=None, required=True):
        for k in (prefix + key, "Camera." + key):
            if k in d:
                return d[k]
        if required and default is None:
            raise CalibrationError(f"{path}: {prefix}{key} missing")
        return default

    fx, fy, cx, cy = (float(get(k)) for k in ("fx", "fy", "cx", "cy"))
    width = int(get("width", required=False) or d.get("Camera.width") or 0)
    height = int(get("height", required=False) or d.get("Camera.height") or 0)
    if width <= 0 or height <= 0:
        raise CalibrationError(f"{path}: Camera.width / Camera.height missing")
    baseline = None
    if "Camera.bf" in d:
        baseline = float(d["Camera.bf"]) / fx
    elif "Stereo.b" in d:
        baseline = float(d["Stereo.b"])
    extra = {k: v for k, v in d.items() if not k.startswith(("Camera.", "Camera1."))
             and isinstance(v, (int, float, str))}
    depth_scale = float(d["DepthMapFactor"]) if "DepthMapFactor" in d else None
    return StereoCamera(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height, baseline=baseline,
                        fps=float(get("fps", 10.0, required=False)), depth_scale=depth_scale,
                        extra=extra)


def write_orbslam_settings(camera: StereoCamera, path: str | Path, n_features: int = 2000,
                           th_depth: float = 40.0) -> None:
    """Write an ORB-SLAM2 stereo settings file that ORB-SLAM2/3's ``Stereo`` examples accept."""
    lines = ["%YAML:1.0", "", "# Camera calibration (rectified, no distortion)",
             f"Camera.fx: {camera.fx:.6f}", f"Camera.fy: {camera.fy:.6f}",
             f"Camera.cx: {camera.cx:.6f}", f"Camera.cy: {camera.cy:.6f}",
             "Camera.k1: 0.0", "Camera.k2: 0.0", "Camera.p1: 0.0", "Camera.p2: 0.0",
             f"Camera.width: {camera.width}", f"Camera.height: {camera.height}",
             f"Camera.fps: {camera.fps:g}"]
    if camera.bf is not None:
        lines.append(f"Camera.bf: {camera.bf:.6f}")
    lines += ["Camera.RGB: 1", f"ThDepth: {th_depth:g}", ""]
    if camera.depth_scale is not None:
        lines += [f"DepthMapFactor: {camera.depth_scale:g}", ""]
    lines += [f"ORBextractor.nFeatures: {n_features}", "ORBextractor.scaleFactor: 1.2",
              "ORBextractor.nLevels: 8", "ORBextractor.iniThFAST: 20", "ORBextractor.minThFAST: 7",
              "", "Viewer.KeyFrameSize: 0.6", "Viewer.KeyFrameLineWidth: 2",
              "Viewer.GraphLineWidth: 1", "Viewer.PointSize: 2", "Viewer.CameraSize: 0.7",
              "Viewer.CameraLineWidth: 3", "Viewer.ViewpointX: 0", "Viewer.ViewpointY: -100",
              "Viewer.ViewpointZ: -0.1", "Viewer.ViewpointF: 2000", ""]
    write_text(path, "\n".join(lines))
