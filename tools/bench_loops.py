#!/usr/bin/env python
"""Loop closing on rendered multi-lap worlds, side by side with ORB-SLAM3 on the same frames.

For each native sequence folder (made by `vslam synth --kitti`, ≥ 3 laps): `vslam map` with loop
closing and without, and ORB-SLAM3 (../shared/peers, run on SEQ/kitti). Reported: loops per
lap (every revisit lap should get ≥ 1), false loops (a loop whose measured relative pose is off
the ground truth by > 0.3 m or > 5°), ATE over all laps with and without closing (target:
with ≤ 1/3 of without, and ≤ ORB-SLAM3's), time per frame, and the longest the tracking thread
was held by loop closing at once (detection, verification, applying a correction) beside the
median frame time, and the longest and 99th-percentile frame times with and without loop
closing (a background thread that holds the GIL stops tracking without being counted as a
hold; these show it).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))


def run(seq, loops: bool):
    from vslam.geometry import inv_pose, rotation_angle
    from vslam.slam import run_map
    from vslam.tracking import TrackerParams
    with tempfile.TemporaryDirectory() as tmp:
        s = run_map(seq, Path(tmp) / "m", TrackerParams(loop_closing=loops), progress=False)
        st = json.loads((Path(tmp) / "m" / "stats.json").read_text())
    G = seq.ground_truth().poses
    laps = seq.laps
    per_lap = [0] * (int(laps.max()) + 1)
    false = []
    for lp in st["loops"]:
        per_lap[int(laps[lp["query_frame"]])] += 1
        T_gt = inv_pose(G[lp["match_frame"]]) @ G[lp["query_frame"]]
        E = inv_pose(T_gt) @ np.array(lp["T_match_query"])
        em, edeg = float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle(E[:3, :3])))
        if em > 0.3 or edeg > 5.0:
            false.append(dict(query_frame=lp["query_frame"], match_frame=lp["match_frame"],
                              error_m=em, error_deg=edeg))
    frame_s = [f["time_s"] for f in st["frames"] if "time_s" in f]
    return dict(ate_m=s["metrics"]["ate_se3"]["rmse"], loops=s["loops"], loops_per_lap=per_lap,
                false_loops=false, lost=s["lost_frames"], ms_per_frame=s["ms_per_frame"],
                keyframes=s["keyframes"], pose_graph_s=s["pose_graph_s"],
                loop_max_block_s=s["loop_max_block_s"],
                loop_max_detect_s=s["loop_max_detect_s"], loop_max_correct_s=s["loop_max_correct_s"],
                median_frame_s=float(np.median(frame_s)) if frame_s else None,
                max_frame_s=float(np.max(frame_s)) if frame_s else None,
                p99_frame_s=float(np.percentile(frame_s, 99)) if frame_s else None)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("sequences", nargs="+", help="native sequence folders with a kitti/ subfolder")
    ap.add_argument("--orb3-python", default=None)
    ap.add_argument("--vocab", default=None)
    ap.add_argument("--out", default=str(ROOT / "bench_out"))
    args = ap.parse_args(argv)
    from vslam.fileio import write_json
    from vslam.io import open_sequence
    rows = []
    for sd in map(Path, args.sequences):
        seq = open_sequence(sd)
        row = dict(sequence=str(sd), frames=len(seq), laps=int(seq.laps.max()) + 1,
                   with_loops=run(seq, True), without_loops=run(seq, False))
        row["ate_ratio_with_over_without"] = (row["with_loops"]["ate_m"]
                                              / row["without_loops"]["ate_m"])
        if args.orb3_python and args.vocab:
            from bench_vslam import run_orb3
            try:
                row["orbslam3"] = run_orb3(sd / "kitti", args.orb3_python, args.vocab, [10, 20])
            except Exception as e:  # noqa: BLE001 - a peer failure is reported, not fatal
                row["orbslam3"] = dict(error=str(e)[:300])
        rows.append(row)
    print(f"{'sequence':<14} {'system':<13} {'ATE m':>7} {'loops':>6} {'per lap':>14} "
          f"{'false':>6} {'ms/frame':>9}")
    for r in rows:
        name = Path(r["sequence"]).name
        for k in ("with_loops", "without_loops"):
            m = r[k]
            print(f"{name:<14} {'ours ' + k[:-6]:<13} {m['ate_m']:>7.3f} {m['loops']:>6} "
                  f"{str(m['loops_per_lap']):>14} {len(m['false_loops']):>6} "
                  f"{m['ms_per_frame']:>9.1f}")
        o = r.get("orbslam3")
        if o and "error" not in o:
            print(f"{name:<14} {'ORB-SLAM3':<13} {o['ate_m']:>7.3f} {'':>6} {'':>14} {'':>6} "
                  f"{o['ms_per_frame']:>9.1f}")
        elif o:
            print(f"{name:<14} ORB-SLAM3 error: {o['error'][:60]}")
        w = r["with_loops"]
        recall = all(n >= 1 for n in w["loops_per_lap"][1:])
        print(f"{'':<14} ATE with/without {r['ate_ratio_with_over_without']:.2f} (target <= 0.33); "
              f"every revisit lap closed: {recall}; false loops: {len(w['false_loops'])}")
        print(f"{'':<14} loop closing held tracking at most {w['loop_max_block_s']:.3f} s at once "
              f"(detection {w['loop_max_detect_s']:.3f}, correction {w['loop_max_correct_s']:.3f};"
              f" median frame {w['median_frame_s']:.3f} s; pose graphs "
              f"{w['pose_graph_s']:.1f} s in the background)")
        wo = r["without_loops"]
        print(f"{'':<14} longest frame {w['max_frame_s']:.3f} s, 99th percentile "
              f"{w['p99_frame_s']:.3f} s (without loop closing {wo['max_frame_s']:.3f}, "
              f"{wo['p99_frame_s']:.3f} s): what any thread holding the GIL adds shows here")
    write_json(Path(args.out) / "bench_loops.json", dict(benchmark="bench_loops", results=rows))
    print(f"wrote {Path(args.out) / 'bench_loops.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
