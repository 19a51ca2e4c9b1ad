#!/usr/bin/env python
"""Hole-filling speed and accuracy on the 7 real Kinect frames of ../shared/data/holefill.

Side by side in one run: the straight port (scipy ``spsolve``, the reference ~4.5 s/frame), the
exact mode (one SuperLU factorisation, minimum-degree ordering on A+Aᵀ, no pivoting) and the
default fast mode (block Gauss–Seidel between holes and known pixels with an exact LU of the hole
block, cheap Jacobi sweeps of the known pixels between hole solves, proven max error 0.5 mm).
Reports seconds per frame, the speed-up ratio and the max absolute difference to the NYU toolbox
output (Octave).
Targets (issue: dense depth): default ≤ 0.3 s/frame (≥ 15× spsolve) within 1 mm; an exact mode
within 1e-5 m.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data" / "holefill" / "cases"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", default=str(DATA))
    p.add_argument("--out", default="bench_out")
    p.add_argument("--methods", default="spsolve,exact,fast")
    args = p.parse_args(argv)
    from vslam.fileio import write_json
    from vslam.holefill import fill_depth
    methods = args.methods.split(",")
    rows = []
    for case in sorted(Path(args.data).iterdir()):
        meta = json.loads((case / "meta.json").read_text())
        rgb = cv2.cvtColor(cv2.imread(str(case / "rgb.png")), cv2.COLOR_BGR2RGB)
        raw = cv2.imread(str(case / "depth_in_u16.png"), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float64) / meta["depth_scale_raw_units_per_metre"]
        ref = np.load(case / "depth_filled_ref.npy").astype(np.float64)
        row = dict(case=case.name, holes=meta["hole_fraction_input"])
        for m in methods:
            t0 = time.perf_counter()
            out, info = fill_depth(rgb, depth, method=m, return_info=True)
            row[m] = dict(seconds=time.perf_counter() - t0, build_seconds=info["build_seconds"],
                          max_abs_diff_m=float(np.abs(out - ref).max()))
        rows.append(row)
        print(case.name, {m: round(row[m]["seconds"], 3) for m in methods}, flush=True)
    summary = {m: dict(mean_seconds=float(np.mean([r[m]["seconds"] for r in rows])),
                       max_abs_diff_m=float(max(r[m]["max_abs_diff_m"] for r in rows)))
               for m in methods}
    base = summary[methods[0]]["mean_seconds"]
    print(f"\n{'solver':<10} {'s/frame':>8} {'speed-up':>9} {'max |diff| m':>13}  targets")
    for m in methods:
        s = summary[m]
        s["speedup_vs_" + methods[0]] = base / s["mean_seconds"]
        verdict = ""
        if m == "fast":
            verdict = ("<= 0.3 s: " + ("met" if s["mean_seconds"] <= 0.3 else "MISSED")
                       + "; <= 1 mm: " + ("met" if s["max_abs_diff_m"] <= 1e-3 else "MISSED"))
        elif m == "exact":
            verdict = "<= 1e-5 m: " + ("met" if s["max_abs_diff_m"] <= 1e-5 else "MISSED")
        print(f"{m:<10} {s['mean_seconds']:>8.3f} {s['speedup_vs_' + methods[0]]:>8.2f}x "
              f"{s['max_abs_diff_m']:>13.2e}  {verdict}")
    out = Path(args.out)
    write_json(out / "bench_holefill.json", dict(benchmark="bench_holefill", summary=summary,
                                                 frames=rows))
    print(f"wrote {out / 'bench_holefill.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
