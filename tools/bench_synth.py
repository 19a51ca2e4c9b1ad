#!/usr/bin/env python
"""Renderer speed: stereo frames with depth per second at 640×480 on ONE core.

Runs the renderer pinned to one CPU (os.sched_setaffinity) with one ray-casting thread, for each
world, and reports frames/s for rendering alone and with writing the native files (PNG). Target
(issue: foundation): ≥ 10 stereo frames with depth per second. Writes a table and JSON.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGET_FPS = 10.0


def bench_world(world: str, frames: int, width: int, height: int) -> dict:
    from vslam.io.native import NativeWriter
    from vslam.synth.sequence import SynthOptions, render_frames
    opts = SynthOptions(world=world, laps=2, width=width, height=height, max_frames=frames,
                        nthreads=1)
    warm = SynthOptions(**{**opts.__dict__, "max_frames": 2})
    list(render_frames(warm))  # textures, imports, caches
    t0 = time.perf_counter()
    setup_t = time.perf_counter()
    gen = render_frames(opts)
    next(gen)  # the first frame pays for set-up
    setup = time.perf_counter() - setup_t  # includes the first frame
    t1 = time.perf_counter()
    n = 1 + sum(1 for _ in gen)
    render_s = time.perf_counter() - t1
    # with writing PNGs (left, right, depth)
    tmp = Path(tempfile.mkdtemp())
    try:
        writer = NativeWriter(tmp, opts.camera())
        t2 = time.perf_counter()
        m = 0
        for i, lap, T, left, right, depth, ts in render_frames(opts):
            writer.write_frame(i, left, right, depth)
            m += 1
        write_s = time.perf_counter() - t2
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dict(world=world, frames=n, width=width, height=height,
                render_fps=(n - 1) / render_s, render_ms_per_frame=1000 * render_s / (n - 1),
                with_write_fps=m / write_s, setup_and_first_frame_s=setup,
                total_s=time.perf_counter() - t0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", default="bench_out", help="folder for bench_synth.json")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--worlds", default="living_room,office,corridor")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    os.environ["OMP_NUM_THREADS"] = "1"
    cv2 = __import__("cv2")
    cv2.setNumThreads(1)
    rows = [bench_world(w, args.frames, args.width, args.height)
            for w in args.worlds.split(",")]
    print(f"renderer, one core, {args.width}x{args.height}, stereo RGB + depth; "
          f"target >= {TARGET_FPS:g} frames/s")
    print(f"{'world':<12} {'frames':>6} {'render fps':>10} {'ms/frame':>9} {'+write fps':>10} "
          f"{'target':>7}")
    for r in rows:
        ok = "met" if r["render_fps"] >= TARGET_FPS else "MISSED"
        print(f"{r['world']:<12} {r['frames']:>6} {r['render_fps']:>10.2f} "
              f"{r['render_ms_per_frame']:>9.1f} {r['with_write_fps']:>10.2f} {ok:>7}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = dict(benchmark="bench_synth", target_fps=TARGET_FPS, cores=1,
               machine=platform.platform(), processor=platform.processor(), results=rows)
    from vslam.fileio import write_json
    write_json(out / "bench_synth.json", doc)
    print(f"wrote {out / 'bench_synth.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
