#!/usr/bin/env python
"""Dense stereo accuracy on ../shared/data/stereo_gt (Middlebury 2003 cones/teddy, KITTI 2015 #46):
bad-pixel rates (> 2 px, > 3 px over valid GT, on the pixels we fill and counting holes as bad),
mean absolute disparity error and density, for SGBM + left-right check and with the WLS filter."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data" / "stereo_gt"


def cases(root: Path):
    m = root / "middlebury2003"
    for name in ("cones", "teddy"):
        yield name, m / name / "im2.png", m / name / "im6.png", m / name / "disp2.png", 4.0, 64
    k = root / "kitti2015_000046" / "training"
    yield ("kitti2015_000046", k / "image_2" / "000046_10.png", k / "image_3" / "000046_10.png",
           k / "disp_occ_0" / "000046_10.png", 256.0, 128)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--data", default=str(DATA))
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    from vslam.fileio import write_json
    from vslam.stereo import StereoParams, disparity, disparity_errors
    rows = []
    for name, l, r, g, scale, nd in cases(Path(args.data)):
        L = cv2.cvtColor(cv2.imread(str(l)), cv2.COLOR_BGR2RGB)
        R = cv2.cvtColor(cv2.imread(str(r)), cv2.COLOR_BGR2RGB)
        gt = cv2.imread(str(g), cv2.IMREAD_UNCHANGED).astype(np.float32) / scale
        for variant, wls in (("sgbm+lr", False), ("sgbm+wls", True)):
            t0 = time.perf_counter()
            d = disparity(L, R, StereoParams(num_disparities=nd, wls=wls))
            e = disparity_errors(d, gt)
            rows.append(dict(case=name, variant=variant, ms=1000 * (time.perf_counter() - t0), **e))
    print(f"{'case':<18} {'variant':<9} {'bad2':>6} {'bad3':>6} {'bad3 all':>8} {'MAE px':>7} "
          f"{'density':>7} {'ms':>6}")
    for r in rows:
        print(f"{r['case']:<18} {r['variant']:<9} {r['bad2']:>6.3f} {r['bad3']:>6.3f} "
              f"{r['bad3_all']:>8.3f} {r['mae_px']:>7.3f} {r['density']:>7.3f} {r['ms']:>6.0f}")
    write_json(Path(args.out) / "bench_stereo.json", dict(benchmark="bench_stereo", results=rows))
    print(f"wrote {Path(args.out) / 'bench_stereo.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
