#!/usr/bin/env python
"""Hole-filling speed and accuracy on the 7 real Kinect frames of ../shared/data/holefill.

Side by side in one run: the straight port (scipy ``spsolve``, the reference ~4.5 s/frame), the
exact mode (one SuperLU factorisation, minimum-degree ordering on A+Aᵀ, no pivoting) and the
default fast mode (GMRES on the known pixels' Schur complement, the hole block factorised by
nested dissection with dense fronts (vslam.gridlu), proven max error 0.8 mm; 2 threads unless
--threads 1). Like ``vslam depth``, the run asks malloc to keep freed memory for reuse
(holefill.keep_freed_memory; --default-malloc to leave it). Each frame runs --repeats times per method, interleaved; the median counts (this
machine's timings vary by ±20 % from run to run). The first call compiles the numba kernels
(cached on disk afterwards); that one-off time is reported apart.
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
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--default-malloc", action="store_true",
                   help="leave glibc's malloc as it is (vslam depth keeps freed memory)")
    args = p.parse_args(argv)
    from vslam.fileio import write_json
    from vslam.holefill import fill_depth, keep_freed_memory
    kept = False if args.default_malloc else keep_freed_memory()
    print("malloc keeps freed memory (as vslam depth does)" if kept else "default malloc")
    methods = args.methods.split(",")
    t0 = time.perf_counter()  # compile (or load from the cache) the numba kernels
    fill_depth(np.zeros((24, 32, 3), np.uint8), np.pad(np.ones((16, 24)), 4), threads=args.threads)
    warmup = time.perf_counter() - t0
    print(f"numba kernels ready in {warmup:.2f} s (first run compiles, later runs load the cache)")
    rows = []
    for case in sorted(Path(args.data).iterdir()):
        meta = json.loads((case / "meta.json").read_text())
        rgb = cv2.cvtColor(cv2.imread(str(case / "rgb.png")), cv2.COLOR_BGR2RGB)
        raw = cv2.imread(str(case / "depth_in_u16.png"), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float64) / meta["depth_scale_raw_units_per_metre"]
        ref = np.load(case / "depth_filled_ref.npy").astype(np.float64)
        row = dict(case=case.name, holes=meta["hole_fraction_input"])
        runs = {m: [] for m in methods}
        for _ in range(args.repeats):
            for m in methods:
                t0 = time.perf_counter()
                out, info = fill_depth(rgb, depth, method=m, return_info=True,
                                       threads=args.threads)
                runs[m].append(time.perf_counter() - t0)
                row[m] = dict(build_seconds=info["build_seconds"],
                              max_abs_diff_m=float(np.abs(out - ref).max()),
                              iterations=info.get("iterations"),
                              error_bound_m=info.get("error_bound", 0.0) * float(
                                  depth[(depth > 0) & (depth != 10)].max()))
        for m in methods:
            row[m].update(seconds=float(np.median(runs[m])), runs_seconds=runs[m])
        rows.append(row)
        print(case.name, {m: round(row[m]["seconds"], 3) for m in methods}, flush=True)
    summary = {m: dict(mean_seconds=float(np.mean([r[m]["seconds"] for r in rows])),
                       mean_of_all_runs_seconds=float(np.mean([t for r in rows
                                                               for t in r[m]["runs_seconds"]])),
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
                                                 frames=rows, repeats=args.repeats,
                                                 threads=args.threads,
                                                 malloc_keeps_freed_memory=kept,
                                                 numba_warmup_seconds=warmup))
    print(f"wrote {out / 'bench_holefill.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
