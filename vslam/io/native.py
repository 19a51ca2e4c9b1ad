"""Writers for the native sequence format (and a KITTI odometry copy for peers)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

from ..camera import StereoCamera
from ..fileio import write_image, write_text
from .sequence import NATIVE_FORMAT, NATIVE_VERSION
from .trajectory import Trajectory, format_kitti, format_tum


def frame_name(i: int, ext: str = ".png") -> str:
    return f"{i:06d}{ext}"


def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """float32 metres (0 = unknown) to uint16 millimetres."""
    mm = np.round(np.nan_to_num(depth, nan=0.0, posinf=0.0) * 1000.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


class NativeWriter:
    def __init__(self, root: Path, camera: StereoCamera, kitti: bool = False):
        self.root = Path(root)
        self.camera = camera
        self.kitti = kitti
        for d in ("left", "right", "depth"):
            (self.root / d).mkdir(parents=True, exist_ok=True)
        if kitti:
            for d in ("image_0", "image_1"):
                (self.root / "kitti" / d).mkdir(parents=True, exist_ok=True)

    def write_frame(self, i: int, left: np.ndarray, right: np.ndarray | None,
                    depth: np.ndarray | None) -> None:
        write_image(self.root / "left" / frame_name(i), left)
        if right is not None:
            write_image(self.root / "right" / frame_name(i), right)
        if depth is not None:
            write_image(self.root / "depth" / frame_name(i), depth_to_png16(depth), rgb=False)
        if self.kitti:
            write_image(self.root / "kitti" / "image_0" / frame_name(i),
                        cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), rgb=False)
            if right is not None:
                write_image(self.root / "kitti" / "image_1" / frame_name(i),
                            cv2.cvtColor(right, cv2.COLOR_RGB2GRAY), rgb=False)

    def finish(self, gt: Trajectory, laps: np.ndarray | None, meta: dict) -> None:
        times = "".join(f"{t:.6f}\n" for t in gt.timestamps)
        write_text(self.root / "times.txt", times)
        write_text(self.root / "poses.txt", format_tum(gt))
        if laps is not None:
            write_text(self.root / "laps.txt", "".join(f"{int(k)}\n" for k in laps))
        if self.kitti:
            k = self.root / "kitti"
            c = self.camera
            P0 = [c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0]
            P1 = [c.fx, 0, c.cx, -c.fx * (c.baseline or 0), 0, c.fy, c.cy, 0, 0, 0, 1, 0]
            line = lambda name, P: f"{name}: " + " ".join(f"{v:.12e}" for v in P) + "\n"
            write_text(k / "calib.txt", line("P0", P0) + line("P1", P1) + line("P2", P0)
                       + line("P3", P1))
            write_text(k / "times.txt", "".join(f"{t:.6e}\n" for t in gt.timestamps))
            write_text(k / "poses.txt", format_kitti(gt))
        doc = dict(format=NATIVE_FORMAT, version=NATIVE_VERSION,
                   camera={k: (float(v) if isinstance(v, (float, np.floating)) else v)
                           for k, v in self.camera.to_dict().items()},
                   frames=len(gt), **meta)
        write_text(self.root / "sequence.yaml", yaml.safe_dump(doc, sort_keys=False))
