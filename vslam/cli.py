"""``vslam`` command line: argument parsing only; every command calls the library."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .errors import VslamError, require_at_least as _at_least


# ---------------------------------------------------------------------------------------------
def cmd_synth(args) -> int:
    from .synth import SynthOptions, render_sequence
    opts = SynthOptions(world=args.world, laps=args.laps, seed=args.seed,
                        world_seed=args.world_seed, fps=args.fps,
                        speed=args.speed, lap_offset=args.lap_offset, width=args.width,
                        height=args.height, baseline=args.baseline, max_frames=args.max_frames,
                        lighting_change=not args.no_lighting_change,
                        moved_objects=not args.no_moved_objects, doors=not args.no_doors,
                        clearance=args.clearance, noise=args.noise, kitti=args.kitti,
                        nthreads=args.threads)
    _at_least(args.laps, "--laps", 1)
    _at_least(args.max_frames, "--max-frames", 1)
    if args.fps <= 0 or args.speed <= 0:
        raise VslamError("--fps and --speed must be positive")
    if not args.clearance >= 0:
        raise VslamError("--clearance must be zero or more")
    res = render_sequence(args.out, opts, force=args.force, progress=not args.quiet)
    print(f"wrote {res['frames']} frames ({res['laps']} laps) to {res['out']} "
          f"at {res['fps']:.1f} frames/s")
    return 0


def cmd_eval(args) -> int:
    from . import metrics
    from .fileio import write_json
    from .io.trajectory import read_trajectory
    from .plotting import plot_trajectory_errors
    _at_least(args.kitti_step, "--kitti-step", 1)
    est = read_trajectory(args.est, args.format)
    ref = read_trajectory(args.gt, args.gt_format or args.format)
    res, aligned, ref_m = metrics.ate(est, ref, args.align, args.max_diff)
    out = dict(estimate=str(args.est), reference=str(args.gt), ate=res.to_dict())
    rows = [("ATE rmse [m]", res.stats["rmse"]), ("ATE mean [m]", res.stats["mean"]),
            ("ATE median [m]", res.stats["median"]), ("ATE max [m]", res.stats["max"])]
    try:
        rt = metrics.rpe(est, ref, args.rpe_delta, args.rpe_unit, "trans", max_diff=args.max_diff)
        rr = metrics.rpe(est, ref, args.rpe_delta, args.rpe_unit, "rot", max_diff=args.max_diff)
        out["rpe_trans"], out["rpe_rot"] = rt.to_dict(), rr.to_dict()
        rows += [(f"RPE trans rmse [m / {args.rpe_delta:g} {args.rpe_unit}]", rt.stats["rmse"]),
                 (f"RPE rot rmse [deg / {args.rpe_delta:g} {args.rpe_unit}]", rr.stats["rmse"])]
    except VslamError as e:
        out["rpe_trans"] = out["rpe_rot"] = dict(error=str(e))
    total = ref_m.path_length()
    if args.kitti_lengths:  # lengths given are used whatever the path
        lengths, kit = [float(x) for x in args.kitti_lengths.split(",")], None
    else:
        lengths, kit = metrics.default_segment_lengths(total), metrics.too_short_for_segments(total)
    step = args.kitti_step or metrics.default_segment_step(len(ref_m))
    if kit is None:
        kit = metrics.kitti_odometry(est, ref, lengths, step, args.max_diff)
        rows += [("KITTI t_err [%]", kit["t_err_percent"]), ("KITTI r_err [deg/m]",
                                                             kit["r_err_deg_per_m"])]
    out["kitti"] = kit
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    write_json(outdir / "metrics.json", out)
    plot_trajectory_errors(outdir / "trajectory_error.png", ref_m.positions, aligned.positions,
                           res.errors, ref_m.distances(),
                           f"ATE ({args.align}) rmse {res.stats['rmse']:.4f} m")
    w = max(len(r[0]) for r in rows)
    print(f"{'metric':<{w}}  value")
    for name, val in rows:
        print(f"{name:<{w}}  {val:.6g}")
    if kit.get("note"):
        print(f"no KITTI t_err: {kit['note']} (--kitti-lengths to ask for them)")
    print(f"pairs: {res.stats['n']}; wrote {outdir / 'metrics.json'} and "
          f"{outdir / 'trajectory_error.png'}")
    return 0


def cmd_map(args) -> int:
    from .io.sequence import open_sequence
    from .slam import run_map
    from .tracking import TrackerParams
    _at_least(args.features, "--features", 100)
    _at_least(args.max_frames, "--max-frames", 1)
    offset = None
    if args.disparity_offset != "auto":
        try:
            offset = float(args.disparity_offset)
        except ValueError:
            raise VslamError(f"--disparity-offset {args.disparity_offset}: give pixels "
                             f"(0 = none) or 'auto'") from None
        if not math.isfinite(offset) or abs(offset) > 5:
            raise VslamError(f"--disparity-offset {args.disparity_offset}: pixels between "
                             f"-5 and 5, or 'auto'")
    seq = open_sequence(args.seq, settings=args.settings)
    s = run_map(seq, args.out, TrackerParams(n_features=args.features,
                                             loop_closing=not args.no_loops,
                                             disparity_offset=offset),
                max_frames=args.max_frames, force=args.force, progress=not args.quiet)
    print(f"{s['frames']} frames, {s['keyframes']} keyframes, {s['map_points']} map points, "
          f"{s['lost_frames']} lost; {s['ms_per_frame']:.0f} ms/frame, "
          f"peak RSS {s['peak_rss_mb']:.0f} MB")
    off = s["disparity_offset"]
    if off.get("estimated"):
        print(f"disparity offset read at frame {off['frame']}: {off['estimate']:+.3f} px "
              f"(median over {off['points']} far points), "
              + ("applied" if off["px"] else "too small to apply"))
    elif off["px"]:
        print(f"disparity offset {off['px']:+.3f} px (given)")
    m = s.get("metrics")
    if m:
        k = m["kitti"]
        print(f"ATE (SE3) {m['ate_se3']['rmse']:.4f} m; "
              + (f"KITTI t_err {k['t_err_percent']:.3f} %, r_err {k['r_err_deg_per_m']:.5f} deg/m "
                 f"over {', '.join(f'{L:g}' for L in k['lengths'])} m segments"
                 if k["t_err_percent"] is not None else f"no KITTI t_err: {k['note']}"))
    print(f"wrote {args.out}/ (trajectory.tum, trajectory.kitti, keyframes.tum, saved.map, "
          f"points.ply, stats.json, metrics.json)")
    return 0


def cmd_depth(args) -> int:
    from .dense import run_depth
    from .io.sequence import open_sequence
    from .stereo import StereoParams
    if args.num_disparities % 16 or args.num_disparities <= 0:
        raise VslamError("--num-disparities must be a positive multiple of 16")
    _at_least(args.every, "--every", 1)
    _at_least(args.max_frames, "--max-frames", 1)
    seq = open_sequence(args.seq, settings=args.settings)
    p = StereoParams(num_disparities=args.num_disparities, block_size=args.block_size,
                     wls=args.wls, min_depth=args.min_depth, max_depth=args.max_depth)
    s = run_depth(seq, args.out, fill=args.fill, every=args.every, max_frames=args.max_frames,
                  params=p, force=args.force, progress=not args.quiet)
    print(f"{s['frames']} frames: density {s['density_raw']:.3f} raw"
          + (f" -> {s['density_filled']:.3f} filled" if s.get("density_filled") is not None else "")
          + f"; stereo {s['stereo_s'] * 1000:.0f} ms"
          + (f", fill {s['fill_s']:.2f} s per frame" if s.get("fill_s") else ""))
    for key in ("raw_vs_truth", "filled_vs_truth"):
        if key in s:
            e = s[key]
            print(f"{key.replace('_', ' ')}: rmse {e['rmse']:.4f} m, abs rel {e['abs_rel']:.4f}, "
                  f"delta<1.25 {e['a1']:.4f}, coverage {e['coverage']:.3f}")
    print(f"wrote {args.out}/stats.json")
    return 0


def cmd_posegraph(args) -> int:
    from .posegraph import run_posegraph
    _at_least(args.max_iterations, "--max-iterations", 1)
    r = run_posegraph(args.file, args.out, args.init, args.max_iterations, args.force)
    print(f"{r['poses']} poses, {r['edges']} edges ({r['dim']}D), init {r['init']}: "
          f"SE-Sync F {r['initial_F']:.6g} -> {r['F']:.6g}; GTSAM error "
          f"{r['gtsam_initial_error']:.6g} -> {r['gtsam_error']:.6g} in {r['iterations']} "
          f"iterations, {r['wall_s']:.2f} s")
    print(f"wrote {args.out}/ (optimized.g2o, report.json, posegraph.png)")
    return 0


def cmd_relocalize(args) -> int:
    from .io.sequence import open_sequence
    from .relocalize import RelocParams, run_relocalize
    _at_least(args.start, "--start", 0)
    _at_least(args.max_frames, "--max-frames", 1)
    seq = open_sequence(args.seq, settings=args.settings)
    s = run_relocalize(args.map, seq, args.out, mono=args.mono,
                       allow_other_camera=args.allow_other_camera, reverse=args.reverse,
                       max_frames=args.max_frames, start=args.start, force=args.force,
                       progress=not args.quiet, params=RelocParams(n_features=args.features))
    print(f"{s['frames']} frames: {s['localized']} localized ({100 * s['localized_fraction']:.1f} %:"
          f" {s['tracking']} tracking, {s['relocalized']} relocalized), {s['lost']} lost; "
          f"median {s['median_ms']:.1f} ms/frame")
    e = s.get("errors")
    if e:
        print(f"error vs ground truth in the map frame: median {e['median_m']:.3f} m, "
              f"p95 {e['p95_m']:.3f} m, {100 * e['over_0_5m_fraction_of_all']:.2f} % of frames "
              f"> 0.5 m")
    print(f"wrote {args.out}/ (trajectory.tum, trajectory.kitti, status.csv, status.json, "
          f"metrics.json{', trajectory.png' if e else ''})")
    return 0


def cmd_map_info(args) -> int:
    from .io.mapfile import load_map
    md = load_map(args.map)
    h = md.header
    if args.json:
        out = {k: v for k, v in h.items() if k != "arrays"}
        out["arrays"] = {a["name"]: dict(dtype=a["dtype"], shape=a["shape"]) for a in h["arrays"]}
        print(json.dumps(out, indent=2))
        return 0
    c = h["camera"]
    print(f"map {h['map_id']} ({h['format']} v{md.version}), created {h.get('created_iso')}")
    print(f"camera {c['width']}x{c['height']} fx={c['fx']:.3f} fy={c['fy']:.3f} "
          f"cx={c['cx']:.3f} cy={c['cy']:.3f} baseline={c.get('baseline')}"
          + (f", disparity offset {h['disparity_offset_px']:+.3f} px"
             if h.get("disparity_offset_px") else ""))
    print(f"{h['keyframes']} keyframes, {h['points']} map points, {h['observations']} "
          f"observations, {h['loops']} loops; place index: "
          f"{'yes' if 'voc_centres' in md.arrays else 'no'}")
    src = h.get("source") or {}
    if src:
        print(f"source: {src.get('sequence')} ({src.get('frames')} frames)")
    return 0


def cmd_export(args) -> int:
    from .io.mapfile import load_map
    from .slam import write_ply
    md = load_map(args.map)
    a = md.arrays
    xyz = a["pt_xyz"][a["pt_alive"]]
    if not args.ply:
        raise VslamError("nothing to export: give --ply FILE")
    write_ply(Path(args.ply), xyz)
    print(f"wrote {len(xyz)} points to {args.ply}")
    return 0


def cmd_info(args) -> int:
    from .io.sequence import open_sequence
    seq = open_sequence(args.seq, settings=args.settings)
    d = seq.describe()
    if args.json:
        print(json.dumps(d, indent=2, default=float))
    else:
        c = seq.camera
        print(f"{d['kind']} sequence {d['path']}: {d['frames']} frames, {d['duration_s']:.2f} s")
        print(f"camera {c.width}x{c.height} fx={c.fx:.3f} fy={c.fy:.3f} cx={c.cx:.3f} "
              f"cy={c.cy:.3f} baseline={'none' if c.baseline is None else f'{c.baseline:.4f} m'}")
        print(f"ground truth for {d['ground_truth_frames']} frames"
              + (f"; {d['laps']} laps" if d["laps"] else ""))
    if args.write_settings:
        from .camera import write_orbslam_settings
        write_orbslam_settings(seq.camera, args.write_settings)
        print(f"wrote ORB-SLAM2 settings {args.write_settings}")
    return 0


# ---------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vslam", description="Stereo visual SLAM toolkit "
                                "(GEN-SLAM): sequences, metrics, the built-in renderer.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("synth", help="render a multi-lap indoor sequence (native format)",
                       description="Render stereo RGB, metric depth and ground truth of a "
                       "built-in indoor world driven for several laps.")
    from .synth.world import available_worlds
    s.add_argument("--out", required=True, help="output sequence folder")
    s.add_argument("--world", default="living_room",
                   help=f"world name ({', '.join(available_worlds())}) or a world YAML file")
    s.add_argument("--laps", type=int, default=3)
    s.add_argument("--seed", type=int, default=0, help="route noise, light, moved objects, "
                   "sensor noise (and textures unless --world-seed)")
    s.add_argument("--world-seed", type=int, default=None,
                   help="texture seed: the same value renders the same-looking world (another "
                   "day in the same place with a different --seed)")
    s.add_argument("--fps", type=float, default=15.0)
    s.add_argument("--speed", type=float, default=0.6, help="speed on straights, m/s")
    s.add_argument("--lap-offset", type=float, default=0.5,
                   help="sideways offset amplitude between laps, m")
    s.add_argument("--width", type=int, default=640)
    s.add_argument("--height", type=int, default=480)
    s.add_argument("--baseline", type=float, default=0.12, help="stereo baseline, m")
    s.add_argument("--max-frames", type=int, default=None)
    s.add_argument("--noise", type=float, default=1.0, help="sensor noise scale (0 = none)")
    s.add_argument("--no-lighting-change", action="store_true")
    s.add_argument("--no-moved-objects", action="store_true")
    s.add_argument("--no-doors", action="store_true", help="keep doors as written")
    s.add_argument("--clearance", type=float, default=0.25,
                   help="metres the camera keeps from every object: the path swerves round "
                        "what its lane would run into, and moved objects stay out of it "
                        "(0 = the path and moves as drawn, even through furniture)")
    s.add_argument("--kitti", action="store_true",
                   help="also write the KITTI odometry layout in OUT/kitti")
    s.add_argument("--threads", type=int, default=0, help="ray-casting threads (0 = all)")
    s.add_argument("--force", action="store_true", help="replace OUT if it exists")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_synth)

    e = sub.add_parser("eval", help="compare a trajectory with ground truth (ATE, RPE, KITTI)",
                       description="ATE after Umeyama alignment, RPE and the KITTI odometry "
                       "metric; writes metrics.json and trajectory_error.png.")
    e.add_argument("est", help="estimated trajectory file")
    e.add_argument("gt", help="ground-truth trajectory file")
    e.add_argument("--format", choices=["tum", "kitti", "euroc"], default=None,
                   help="file format (default: guessed from the file)")
    e.add_argument("--gt-format", choices=["tum", "kitti", "euroc"], default=None)
    e.add_argument("--align", choices=["se3", "sim3", "none"], default="se3")
    e.add_argument("--max-diff", type=float, default=0.01,
                   help="max timestamp difference for association, s")
    e.add_argument("--rpe-delta", type=float, default=1.0)
    e.add_argument("--rpe-unit", choices=["frames", "m"], default="frames")
    e.add_argument("--kitti-lengths", default=None,
                   help="comma-separated segment lengths in m (default: 100..800 on a path "
                   "over 800 m, else 10..50 as vslam map uses)")
    e.add_argument("--kitti-step", type=int, default=None,
                   help="segment start every N-th pose (default: 1 under 500 poses, else 10)")
    e.add_argument("--out", required=True, help="output folder")
    e.set_defaults(func=cmd_eval)

    mp = sub.add_parser("map", help="stereo ORB SLAM: tracking, GTSAM local BA, loop closing",
                        description="Track a stereo sequence (ORB features, stereo matching, "
                        "motion model + projection search, PnP fallback, keyframes, local BA "
                        "with GTSAM stereo factors, loop closing) and write trajectories, a "
                        "saved map, a point cloud, stats and, with ground truth, metrics and a "
                        "plot.")
    mp.add_argument("seq")
    mp.add_argument("--out", required=True)
    mp.add_argument("--settings", default=None, help="ORB-SLAM2 settings YAML (camera)")
    mp.add_argument("--features", type=int, default=2000)
    mp.add_argument("--max-frames", type=int, default=None)
    mp.add_argument("--no-loops", action="store_true", help="no loop closing (odometry only; "
                    "the map gets no place index, so it cannot be relocalized in)")
    mp.add_argument("--disparity-offset", default="auto", metavar="PX|auto",
                    help="pixels added to every stereo disparity (a rig calibrated a little "
                    "off); 'auto' (default): read once from the map and applied if it is "
                    "0.075 px or more; 0: none")
    mp.add_argument("--force", action="store_true")
    mp.add_argument("--quiet", action="store_true")
    mp.set_defaults(func=cmd_map)

    dp = sub.add_parser("depth", help="dense stereo depth with Levin hole filling",
                        description="SGBM stereo depth (left-right checked), holes filled by "
                        "colorization as the NYU toolbox does; uint16 mm PNG + float32 npy per "
                        "frame, previews and stats.json.")
    dp.add_argument("seq")
    dp.add_argument("--out", required=True)
    dp.add_argument("--fill", action=argparse.BooleanOptionalAction, default=True,
                    help="fill holes (default) or keep the raw stereo depth only")
    dp.add_argument("--every", type=int, default=1, help="process every N-th frame")
    dp.add_argument("--max-frames", type=int, default=None)
    dp.add_argument("--num-disparities", type=int, default=128)
    dp.add_argument("--block-size", type=int, default=5)
    dp.add_argument("--wls", action="store_true", help="WLS-filter the disparity")
    dp.add_argument("--min-depth", type=float, default=0.1)
    dp.add_argument("--max-depth", type=float, default=20.0)
    dp.add_argument("--settings", default=None, help="ORB-SLAM2 settings YAML to use as camera")
    dp.add_argument("--force", action="store_true")
    dp.add_argument("--quiet", action="store_true")
    dp.set_defaults(func=cmd_depth)

    pg = sub.add_parser("posegraph", help="optimise a g2o pose graph (2D or 3D)",
                        description="Pose-graph optimisation of a g2o file (EDGE_SE2, "
                        "EDGE_SE3:QUAT) with the back end's GTSAM code: chordal initialisation "
                        "(InitializePose3 / LAGO), then Levenberg-Marquardt. Writes the "
                        "optimised graph, report.json (GTSAM error, SE-Sync objective F, "
                        "iterations, time) and a plot.")
    pg.add_argument("file", help="g2o file")
    pg.add_argument("--out", required=True)
    pg.add_argument("--init", choices=["chordal", "file"], default="chordal",
                    help="start from the chordal relaxation (default) or the file's own "
                    "vertices (odometry when it has none)")
    pg.add_argument("--max-iterations", type=int, default=100)
    pg.add_argument("--force", action="store_true")
    pg.set_defaults(func=cmd_posegraph)

    rl = sub.add_parser("relocalize", help="localize a sequence in a saved map (stereo or --mono)",
                        description="Localization only in a saved map (opened read-only): "
                        "tracking against the map's points, relocalization by place "
                        "recognition + PnP when tracking fails. Writes trajectories in the map "
                        "frame (lost frames left out), per-frame status and, with ground truth, "
                        "errors and a plot.")
    rl.add_argument("seq")
    rl.add_argument("--map", required=True, help="saved.map from vslam map")
    rl.add_argument("--out", required=True)
    rl.add_argument("--mono", action="store_true", help="use the left image only")
    rl.add_argument("--allow-other-camera", action="store_true",
                    help="accept a camera whose intrinsics differ from the map's")
    rl.add_argument("--reverse", action="store_true", help="process the frames last to first")
    rl.add_argument("--start", type=int, default=0, help="first frame")
    rl.add_argument("--max-frames", type=int, default=None)
    rl.add_argument("--features", type=int, default=2000)
    rl.add_argument("--settings", default=None, help="ORB-SLAM2 settings YAML (camera)")
    rl.add_argument("--force", action="store_true")
    rl.add_argument("--quiet", action="store_true")
    rl.set_defaults(func=cmd_relocalize)

    mi = sub.add_parser("map-info", help="print a saved map's header and counts",
                        description="Validate a saved map file (checksum included) and print "
                        "its id, camera and counts.")
    mi.add_argument("map")
    mi.add_argument("--json", action="store_true")
    mi.set_defaults(func=cmd_map_info)

    ex = sub.add_parser("export", help="export a saved map's points",
                        description="Write the live map points of a saved map as a PLY file.")
    ex.add_argument("map")
    ex.add_argument("--ply", required=True, help="output PLY file")
    ex.set_defaults(func=cmd_export)

    i = sub.add_parser("info", help="describe a sequence folder (any supported kind)")
    i.add_argument("seq")
    i.add_argument("--settings", default=None, help="ORB-SLAM2 settings YAML to use as camera")
    i.add_argument("--json", action="store_true")
    i.add_argument("--write-settings", default=None, metavar="YAML",
                   help="write the camera as an ORB-SLAM2 settings file")
    i.set_defaults(func=cmd_info)
    return p


def dispatch(parser: argparse.ArgumentParser, argv, prog: str) -> int:
    """Parse, run the chosen sub-command, and turn the toolkit's errors into one line on stderr
    and exit code 2 (shared by the vslam and topomap command lines)."""
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except VslamError as e:
        print(f"{prog} {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def main(argv=None) -> int:
    return dispatch(build_parser(), argv, "vslam")


if __name__ == "__main__":
    sys.exit(main())
