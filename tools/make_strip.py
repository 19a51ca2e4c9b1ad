#!/usr/bin/env python
"""A PNG strip of rendered frames (left image of a few frames per world, plus a depth map),
for the README and the demo."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def depth_vis(depth: np.ndarray, dmax: float = 6.0) -> np.ndarray:
    d = np.clip(depth / dmax, 0, 1)
    v = cv2.applyColorMap((255 * (1 - d)).astype(np.uint8), cv2.COLORMAP_TURBO)
    v[depth <= 0] = 0
    return cv2.cvtColor(v, cv2.COLOR_BGR2RGB)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", required=True)
    p.add_argument("--sequence", default=None, help="take frames from this rendered sequence")
    p.add_argument("--worlds", default="living_room,office,corridor")
    p.add_argument("--tile", type=int, default=240, help="tile width in pixels")
    args = p.parse_args(argv)
    from vslam.fileio import write_image
    tw = args.tile
    th = tw * 3 // 4
    rows = []
    if args.sequence:
        from vslam.io import open_sequence
        seq = open_sequence(args.sequence)
        picks = np.linspace(0, len(seq) - 1, 4).astype(int)
        fr = [seq[int(i)] for i in picks]
        tiles = [f.left_rgb for f in fr[:3]] + [depth_vis(fr[0].depth)]
        rows.append(np.hstack([cv2.resize(t, (tw, th), interpolation=cv2.INTER_AREA) for t in tiles]))
    else:
        from vslam.synth.sequence import SynthOptions, render_frames
        for w in args.worlds.split(","):
            o = SynthOptions(world=w, laps=2, fps=1.0)
            frames = list(render_frames(o))
            picks = np.linspace(0, len(frames) - 1, 4).astype(int)[:3]
            tiles = [frames[i][3] for i in picks] + [depth_vis(frames[picks[0]][5])]
            rows.append(np.hstack([cv2.resize(t, (tw, th), interpolation=cv2.INTER_AREA)
                                   for t in tiles]))
    write_image(args.out, np.vstack(rows), png_compression=9)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
