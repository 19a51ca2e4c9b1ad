#!/usr/bin/env python
"""Saved-map load/save speed, size and peak memory for a 1000-keyframe map.

The map is a real one: ``vslam map`` of a rendered sequence (``--sequence``, default a short
render made here), whose keyframes, points and place index are then tiled until the map holds
``--keyframes`` keyframes (each copy shifted in space, point ids offset) — the same content per
keyframe as a long run, built in seconds instead of an hour of rendering. Reported: save and
load time (median of 3), file size in MB per 1000 keyframes, peak RSS growth while loading
(measured in a fresh subprocess)."""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LOAD_PROBE = """
import sys, time
sys.path.insert(0, {root!r})
def hwm():  # this process's own peak RSS (VmHWM; ru_maxrss survives exec on Linux)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM"):
            return float(line.split()[1]) / 1024
from vslam.io.mapfile import load_map, unpack_map
r0 = hwm()
t = time.perf_counter(); md = load_map({path!r}); mp, place = unpack_map(md); dt = time.perf_counter() - t
r1 = hwm()
print(dt, r1 - r0, r0, r1)
"""


def tile(md, n_kf):
    a, h = md.arrays, dict(md.header)
    k0, p0 = len(a["kf_pose"]), len(a["pt_xyz"])
    reps = int(np.ceil(n_kf / k0))
    out = {}
    shift = lambda r: np.array([0.0, 0.0, 20.0 * r])  # noqa: E731 - copies side by side
    for name, x in a.items():
        if name.startswith("voc_") or name == "bow_idf":
            out[name] = x
            continue
        parts = []
        for r in range(reps):
            y = x.copy()
            if name == "kf_pose":
                y[:, :3, 3] += shift(r)
            elif name == "pt_xyz":
                y += shift(r)
            elif name == "kp_point":
                y = np.where(y >= 0, y + r * p0, -1)
            elif name in ("covis", "loop_kf"):
                y[:, :2] += r * k0
            elif name in ("pt_first_kf", "bow_kf"):
                y = y + r * k0
            elif name in ("kf_offsets", "bow_offsets"):
                y = (y + r * x[-1])[:-1] if r < reps - 1 else y + r * x[-1]
            parts.append(y)
        out[name] = np.concatenate(parts)
    h["keyframes"] = k0 * reps
    h["points"] = int(out["pt_alive"].sum())
    h.pop("arrays", None)
    h.pop("payload_bytes", None)
    return h, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sequence", default=None, help="native sequence to map (default: render one)")
    ap.add_argument("--keyframes", type=int, default=1000)
    ap.add_argument("--out", default=str(ROOT / "bench_out"))
    args = ap.parse_args(argv)
    from vslam.fileio import write_json
    from vslam.io import open_sequence
    from vslam.io.mapfile import load_map, write_map_file
    from vslam.slam import run_map
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        seq_dir = Path(args.sequence) if args.sequence else tmp / "seq"
        if not args.sequence:
            from vslam.synth import SynthOptions, render_sequence
            render_sequence(seq_dir, SynthOptions(laps=1, max_frames=150, seed=4), progress=False)
        run_map(open_sequence(seq_dir), tmp / "m", progress=False)
        base = load_map(tmp / "m" / "saved.map")
        h, arrays = tile(base, args.keyframes)
        big = tmp / "big.map"
        saves, loads, rss = [], [], []
        for _ in range(3):
            t = time.perf_counter()
            write_map_file(big, h, arrays)
            saves.append(time.perf_counter() - t)
            out = subprocess.run([sys.executable, "-c", LOAD_PROBE.format(root=str(ROOT),
                                                                         path=str(big))],
                                 capture_output=True, text=True, check=True).stdout.split()
            loads.append(float(out[0]))
            rss.append(float(out[1]))
            peak = float(out[3])
        md = load_map(big)
        size_mb = big.stat().st_size / 2 ** 20
    n = md.header["keyframes"]
    res = dict(keyframes=n, points=md.header["points"], base_keyframes=base.header["keyframes"],
               file_mb=size_mb, mb_per_1000_keyframes=size_mb * 1000 / n,
               save_s=float(np.median(saves)), load_s=float(np.median(loads)),
               load_peak_rss_growth_mb=float(np.median(rss)), load_peak_rss_mb=peak,
               targets=dict(load_under_1s=float(np.median(loads)) < 1.0,
                            save_under_2s=float(np.median(saves)) < 2.0))
    print(f"{'keyframes':>9} {'points':>9} {'MB':>7} {'MB/1000kf':>9} {'save s':>7} {'load s':>7} "
          f"{'load RSS MB':>11}")
    print(f"{n:>9} {res['points']:>9} {size_mb:>7.1f} {res['mb_per_1000_keyframes']:>9.1f} "
          f"{res['save_s']:>7.3f} {res['load_s']:>7.3f} {res['load_peak_rss_growth_mb']:>11.0f}")
    print(f"targets: load < 1 s {'met' if res['targets']['load_under_1s'] else 'MISSED'}, "
          f"save < 2 s {'met' if res['targets']['save_under_2s'] else 'MISSED'}")
    write_json(Path(args.out) / "bench_mapfile.json", dict(benchmark="bench_mapfile", result=res))
    print(f"wrote {Path(args.out) / 'bench_mapfile.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
