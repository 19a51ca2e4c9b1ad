#!/usr/bin/env python
"""`vslam map` accuracy, speed and memory, side by side with ORB-SLAM3 stereo (../shared/peers).

For each sequence (a KITTI-layout folder; rendered ones are made with `vslam synth --kitti`):
our mapper via the library, then, when ``--orb3-python`` and ``--vocab`` are given, ORB-SLAM3
through ../shared/peers/run_orbslam3_kitti.py on the very same frames. Ours runs twice: as
`vslam map` does by default (loop closing on, like ORB-SLAM3's full system) and as odometry
(loop closing off). All trajectories are
scored with vslam.metrics: ATE (SE3 alignment) and the KITTI devkit t_err / r_err over the
given segment lengths. Speed is whole-run wall time per frame for us (loading, tracking, the
final global BA and refits) against ORB-SLAM3's median per-frame ``vo_ms`` (its tracking call;
its mapping threads run beside it) — quoted as a ratio; also against ORB-SLAM3's frame loop
(mean image reading + tracking call per frame; its shutdown not counted), and both systems'
median and mean tracking calls. Every run is a process of its own, so each one's peak RSS is its
own: ours (and its GTSAM helper's) and ORB-SLAM3's. Ours is also given for the frame loop alone
(before the final global BA, whose whole-map problem is a passing peak of its own), with its
growth from the loop's start (libraries and compiled kernels loaded) scaled to 1000 frames.

``--repeat N`` runs every system N times and reports the spread (min / mean / max) of ATE and
t_err beside the first run's table. ORB-SLAM3 varies from run to run by itself (its threads);
our runs without loops are deterministic, so ours' runs 2 … N each drop a random 1.2 % of the
stereo matches (seeded by the run's number): on sequences this short, any perturbation that
small moves a trajectory's error by up to ±20 %, and one run is one draw of that.
``--later-starts 1,2,4`` also runs each sequence started that many frames later: where a run
starts is another such draw (a young map's stereo self-calibration reads from it).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PEER = ROOT.parent / "shared" / "peers" / "run_orbslam3_kitti.py"


# --modes: our row name and whether loop closing is on. full: `vslam map` as it runs by
# default (as ORB-SLAM3's full system does); odometry: the drift of tracking and local BA alone
OURS = {"full": ("ours", True), "odometry": ("ours_odometry", False)}
SYSTEMS = ("ours", "ours_odometry", "orbslam3")
MIN_FRAMES_TO_SCALE = 300  # memory growth is scaled to 1000 frames from runs this long or longer


def score(est, gt, lengths, n_frames=None):
    """ATE / KITTI metrics, over the first ``n_frames`` only when given (lap 1)."""
    from vslam import metrics as M
    if n_frames is not None:
        from vslam.io.trajectory import Trajectory
        keep = est.timestamps <= gt.timestamps[n_frames - 1] + 1e-6
        est = Trajectory(est.timestamps[keep], est.poses[keep])
        gt = Trajectory(gt.timestamps[:n_frames], gt.poses[:n_frames])
    ate, _, _ = M.ate(est, gt, "se3")
    k = M.kitti_odometry(est, gt, lengths=lengths, step=M.default_segment_step(len(gt)))
    return dict(ate_m=ate.stats["rmse"], t_err_percent=k["t_err_percent"],
                r_err_deg_per_m=k["r_err_deg_per_m"], poses=ate.stats["n"])


def label(sequence) -> str:
    """A sequence's name in the table: its folder's, with the parent's for a rendered
    sequence's kitti/ layout (else every render reads "kitti")."""
    p = Path(sequence)
    return f"{p.parent.name}/{p.name}" if p.name == "kitti" and p.parent.name else p.name


def plot_bench(rows, path) -> None:
    """bench_vslam.png: ATE and t_err per sequence and system (log scale: a lost run reads
    metres), and our whole run's time per frame against ORB-SLAM3's (median tracking call,
    and its frame loop), with the target ratio 1 marked."""
    from vslam.fileio import save_figure
    from vslam.plotting import plt
    names = [label(r["sequence"]) for r in rows]
    x = np.arange(len(rows))
    fig, axes = plt.subplots(3, 1, figsize=(max(7.0, 1.3 * len(rows) + 2), 10), sharex=True)
    width = 0.8 / len(SYSTEMS)
    for ax, key, unit in ((axes[0], "ate_m", "ATE (m)"), (axes[1], "t_err_percent", "t_err (%)")):
        for n, name in enumerate(SYSTEMS):
            vals = [(r.get(name) or {}).get(key) for r in rows]
            pos = x + (n - (len(SYSTEMS) - 1) / 2) * width
            ok = [v is not None and v > 0 for v in vals]
            ax.bar(pos[ok], [v for v, g in zip(vals, ok) if g], width, label=name)
            for xp, g, r in zip(pos, ok, rows):
                if not g and name in r:  # ran, but gave no figure: failed
                    ax.text(xp, 0.03, "failed", rotation=90, ha="center", va="bottom",
                            transform=ax.get_xaxis_transform(), fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel(unit)
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    ax = axes[2]
    for n, (key, text) in enumerate((("speed_ratio_ours_over_orb3", "÷ its median call"),
                                      ("speed_ratio_ours_over_orb3_loop", "÷ its frame loop"),
                                      ("speed_ratio_ours_odometry_over_orb3_loop",
                                       "no loop closing ÷ its frame loop"))):
        vals = np.array([r.get(key, np.nan) for r in rows], float)
        ax.bar(x + (n - 1) * 0.27, vals, 0.27, label=f"our whole run {text}")
    for xp, r in zip(x, rows):
        if "speed_ratio_ours_over_orb3" not in r:
            ax.text(xp, 0.03, "no ORB-SLAM3 figure", rotation=90, ha="center", va="bottom",
                    transform=ax.get_xaxis_transform(), fontsize=8)
    ax.axhline(1.0, color="k", ls="--", lw=1)
    ax.set_ylabel("time per frame, ours ÷ ORB-SLAM3")
    ax.legend(fontsize=8)
    ax.set_xticks(x, names, rotation=20, ha="right")
    fig.suptitle("vslam map vs ORB-SLAM3 (tools/bench_vslam.py)")
    save_figure(fig, path)
    plt.close(fig)


def lap1_frames(seq_dir: Path):
    """Frames of lap 1 when the folder is the kitti/ layout of a rendered multi-lap sequence."""
    laps = seq_dir.parent / "laps.txt"
    if seq_dir.name == "kitti" and laps.is_file():
        lap = np.loadtxt(laps, dtype=int, ndmin=1)
        if lap.max() > 0:
            return int((lap == 0).sum())
    return None


def _frames_folder(seq_dir: Path, out: Path, start: int, stop=None) -> Path:
    """OUT as a KITTI-layout sequence of ``seq_dir``'s frames start … stop-1: links to their
    images, renumbered from 0, those lines of poses.txt and times.txt, and calib.txt."""
    for d in ("image_0", "image_1"):
        (out / d).mkdir(parents=True)
        for i, f in enumerate(sorted((seq_dir / d).iterdir())[start:stop]):
            (out / d / f"{i:06d}{f.suffix}").symlink_to(f.resolve())
    for name in ("poses.txt", "times.txt"):
        if (seq_dir / name).is_file():
            lines = (seq_dir / name).read_text().splitlines()[start:stop]
            (out / name).write_text("\n".join(lines) + "\n")
    (out / "calib.txt").write_text((seq_dir / "calib.txt").read_text())
    return out


def first_lap_folder(seq_dir: Path, parent: Path):
    """A rendered multi-lap sequence's first lap as a sequence of its own (PARENT/NAME_lap1/
    kitti: links to its first lap's images, that many lines of poses.txt and times.txt), or
    None for any other folder. A one-lap route has no later lap whose loops correct its drift."""
    n = lap1_frames(seq_dir)
    if n is None:
        return None
    return _frames_folder(seq_dir, parent / f"{seq_dir.parent.name}_lap1" / "kitti", 0, n)


def later_start_folder(seq_dir: Path, parent: Path, k: int):
    """``seq_dir`` (a KITTI-layout folder) started ``k`` frames later, as a sequence of its own
    (PARENT/NAME_fromK, or PARENT/NAME_fromK/kitti for a render's kitti/ folder: links to its
    images from frame k on, renumbered from 0, and poses.txt and times.txt from line k on).
    A young map's errors depend on where it starts (the stereo self-calibration reads its
    offset from it), so one start frame is one draw."""
    name = seq_dir.parent.name if seq_dir.name == "kitti" else seq_dir.name
    out = parent / f"{name}_from{k}"
    return _frames_folder(seq_dir, out / "kitti" if seq_dir.name == "kitti" else out, k)


def run_ours(seq_dir: Path, lengths, loops: bool, max_frames=None, perturb=None):
    """Our mapper on ``seq_dir`` in a process of its own (see :func:`_run_ours_here`)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ours.json"
        rc, _ = _wait([sys.executable, str(Path(__file__).resolve()), str(seq_dir), "--one",
                       "--one-json", str(out), "--lengths", ",".join(map(str, lengths)),
                       *(["--one-loops"] if loops else []),
                       *(["--one-max-frames", str(max_frames)] if max_frames else []),
                       *(["--one-perturb", str(perturb)] if perturb else [])])
        if rc != 0 or not out.is_file():
            raise RuntimeError(f"our run on {seq_dir} failed (exit status {rc})")
        return json.loads(out.read_text())


def _drop_stereo_matches(seed: int, fraction: float = 0.012):
    """Perturbation for --repeat: tracking's stereo matching forgets a random ``fraction`` of
    its matches (reproducible from ``seed`` and the frame's features)."""
    from vslam import tracking
    match = tracking.stereo_match

    def perturbed(left, *args, **kw):
        ur, depth = match(left, *args, **kw)
        rng = np.random.default_rng([seed, len(left), int(left.xy[:, 0].sum())])
        drop = rng.random(len(depth)) < fraction
        ur, depth = ur.copy(), depth.copy()
        ur[drop], depth[drop] = -1.0, 0.0
        return ur, depth
    tracking.stereo_match = perturbed


def _run_ours_here(seq_dir: Path, lengths, loops: bool, max_frames=None, perturb=None):
    if perturb:
        _drop_stereo_matches(perturb)
    from vslam.io import open_sequence
    from vslam.io.trajectory import read_tum
    from vslam.slam import run_map
    from vslam.tracking import TrackerParams
    seq = open_sequence(seq_dir)
    with tempfile.TemporaryDirectory() as tmp:
        s = run_map(seq, Path(tmp) / "out", TrackerParams(loop_closing=loops),
                    max_frames=max_frames, progress=False)
        est = read_tum(Path(tmp) / "out" / "trajectory.tum")
        frames = json.loads((Path(tmp) / "out" / "stats.json").read_text())["frames"]
    gt = seq.ground_truth()
    res = score(est, gt, lengths)
    n1 = lap1_frames(seq_dir)
    if n1:
        res["lap1"] = score(est, gt, lengths, n1)
    track = np.array([f["time_s"] for f in frames]) * 1000
    res.update(ms_per_frame=s["ms_per_frame"], track_ms_median=float(np.median(track)),
               track_ms_mean=float(track.mean()), lost=s["lost_frames"], keyframes=s["keyframes"],
               frames=s["frames"], peak_rss_mb=s["peak_rss_mb"],
               helper_peak_rss_mb=s.get("helper_peak_rss_mb"),
               frame_loop_peak_rss_mb=s["rss_frame_loop_peak_mb"],
               rss_growth_mb_per_1000_frames=max(
                   s["rss_frame_loop_peak_mb"] - s["rss_at_start_mb"], 0.0)
               * 1000 / max(s["frames"], 1))
    return res


def _add_spread(res: dict, runs: list) -> None:
    """``res["spread"]``: min, mean and max of ATE and t_err over ``runs`` (when more than one;
    lap 1's too where the runs have it)."""
    if len(runs) < 2:
        return

    def mmm(key, part=None):
        v = np.array([(x[part] if part else x)[key] for x in runs], float)
        return [float(v.min()), float(v.mean()), float(v.max())]
    res["spread"] = dict(runs=len(runs), ate_m=mmm("ate_m"), t_err_percent=mmm("t_err_percent"),
                         ms_per_frame=mmm("ms_per_frame"))
    if all("lap1" in x for x in runs):
        res["spread"]["lap1"] = dict(ate_m=mmm("ate_m", "lap1"),
                                     t_err_percent=mmm("t_err_percent", "lap1"))


def _wait(cmd, timeout=3600):
    """Run ``cmd`` (its output to a scratch file, shown only on failure); returns (exit
    status, the process's own peak RSS in MB, from its rusage)."""
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        t_end = time.monotonic() + timeout
        while True:
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > t_end:
                proc.kill()
                os.wait4(proc.pid, 0)
                proc.returncode = -9
                raise subprocess.TimeoutExpired(cmd, timeout)
            time.sleep(0.05)
        proc.returncode = rc = os.waitstatus_to_exitcode(status)
        if rc != 0:
            log.seek(0)
            sys.stderr.write(log.read()[-3000:].decode(errors="replace"))
    return rc, ru.ru_maxrss / 1024


def run_orb3(seq_dir: Path, py: str, vocab: str, lengths):
    from vslam.io import open_sequence
    from vslam.io.trajectory import read_kitti
    seq = open_sequence(seq_dir)
    with tempfile.TemporaryDirectory() as tmp:
        out, times = Path(tmp) / "orb3.txt", Path(tmp) / "orb3_times.csv"
        t0 = time.perf_counter()
        rc, peak = _wait([py, str(PEER), str(seq_dir), str(out), str(times), "--vocab", vocab])
        wall = time.perf_counter() - t0
        if rc != 0:
            raise subprocess.CalledProcessError(rc, PEER.name)
        est = read_kitti(out, timestamps=seq.timestamps[:sum(1 for _ in open(out))])
        with open(times) as f:
            rows = list(csv.DictReader(f))
        vo = np.array([float(r["vo_ms"]) for r in rows])
        io = np.array([float(r["io_ms"]) for r in rows])
    res = score(est, seq.ground_truth(), lengths)
    n1 = lap1_frames(seq_dir)
    if n1:
        res["lap1"] = score(est, seq.ground_truth(), lengths, n1)
    # ms_per_frame: the median tracking call (the figure the ratio is quoted against);
    # loop_ms_per_frame: its frame loop's wall time per frame (image reading + tracking calls;
    # shutdown and the vocabulary load not counted), the closest to our whole-run figure
    res.update(ms_per_frame=float(np.median(vo)), track_ms_mean=float(vo.mean()),
               loop_ms_per_frame=float((vo + io).mean()), wall_s=wall, frames=len(vo),
               peak_rss_mb=peak)
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("sequences", nargs="*", help="KITTI-layout folders (image_0, image_1, calib.txt)")
    from vslam.metrics import SHORT_LENGTHS
    p.add_argument("--lengths", default=",".join(map(str, SHORT_LENGTHS)),
                   help="KITTI segment lengths, m (default: vslam map's for paths up to 800 m)")
    p.add_argument("--orb3-python", default=None, help="python of the ORB-SLAM3 venv (../orb3)")
    p.add_argument("--vocab", default=None, help="ORB vocabulary trained on OTHER sequences")
    p.add_argument("--out", default="bench_out")
    p.add_argument("--modes", default="full,odometry",
                   help="ours as `vslam map` runs it (full: loop closing on) and/or with loop "
                        "closing off (odometry)")
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # (one run of ours,
    p.add_argument("--one-json", help=argparse.SUPPRESS)  # in a process of its own: run_ours)
    p.add_argument("--one-loops", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--one-max-frames", type=int, help=argparse.SUPPRESS)
    p.add_argument("--one-perturb", type=int, help=argparse.SUPPRESS)
    p.add_argument("--repeat", type=int, default=1,
                   help="runs of every system; the spread of their errors is reported (ours' "
                        "runs after the first drop a random 1.2 %% of stereo matches)")
    p.add_argument("--first-lap-alone", action="store_true",
                   help="also run each rendered multi-lap sequence's first lap by itself (a "
                        "one-lap route: no later lap's loops correct its drift)")
    p.add_argument("--later-starts", metavar="K,K,...", default="",
                   help="also run each sequence started K frames later, for each K (how much "
                        "its figures depend on the start frame)")
    p.add_argument("--replot", metavar="JSON",
                   help="only draw OUT/bench_vslam.png again from an earlier bench_vslam.json")
    args = p.parse_args(argv)
    if args.replot:
        try:
            rows = json.loads(Path(args.replot).read_text())["results"]
            if not all(isinstance(r, dict) and "sequence" in r for r in rows):
                raise ValueError("results are not the rows bench_vslam writes")
        except (OSError, ValueError, KeyError, TypeError) as e:
            p.error(f"--replot: {args.replot}: not a bench_vslam.json ({e})")
        plot_bench(rows, Path(args.out) / "bench_vslam.png")
        print(f"wrote {Path(args.out) / 'bench_vslam.png'}")
        return 0
    if not args.sequences:
        p.error("give at least one sequence folder (or --replot JSON)")
    if args.one:
        from vslam.fileio import write_json
        write_json(Path(args.one_json), _run_ours_here(
            Path(args.sequences[0]), [float(x) for x in args.lengths.split(",")], args.one_loops,
            args.one_max_frames, args.one_perturb))
        return 0
    modes = args.modes.split(",")
    if not set(modes) <= set(OURS):
        p.error(f"--modes: choose from {', '.join(OURS)}")
    if args.repeat < 1:
        p.error("--repeat must be at least 1")
    from vslam.fileio import write_json
    lengths = [float(x) for x in args.lengths.split(",")]
    rows = []
    laps_dir = tempfile.TemporaryDirectory(prefix="bench_more_")  # first laps, later starts
    sequences = []  # each given one, followed by its first lap alone where asked and rendered
    try:
        later = [int(k) for k in args.later_starts.split(",") if k.strip()]
    except ValueError:
        p.error(f"--later-starts: give frame counts, e.g. 1,2,4 (not {args.later_starts!r})")
    if any(k < 1 for k in later):
        p.error("--later-starts: each start must be at least 1 frame later")
    for s in args.sequences:
        sequences.append(s)
        one = first_lap_folder(Path(s), Path(laps_dir.name)) if args.first_lap_alone else None
        if one is not None:
            sequences.append(str(one))
        if later:
            images = Path(s) / "image_0"
            n = sum(1 for _ in images.iterdir()) if images.is_dir() else 0
            if max(later) > n - 3:  # (trajectory alignment needs 3 poses)
                p.error(f"--later-starts: {s} has {n} frames{'' if n else ' (no image_0/)'}; "
                        f"a start {max(later)} frames later leaves under 3")
        sequences += [str(later_start_folder(Path(s), Path(laps_dir.name), k)) for k in later]
    for s in sequences:
        sd = Path(s)
        row = dict(sequence=str(sd))
        ours = [OURS[m][0] for m in modes]
        for m in modes:
            name, loops = OURS[m]
            row[name] = run_ours(sd, lengths, loops=loops)
            _add_spread(row[name], [row[name]] + [run_ours(sd, lengths, loops=loops, perturb=r)
                                                  for r in range(1, args.repeat)])
        if args.orb3_python and args.vocab:
            try:
                row["orbslam3"] = run_orb3(sd, args.orb3_python, args.vocab, lengths)
                more = []
                for _ in range(1, args.repeat):
                    try:  # (ORB-SLAM3 crashes now and then; the runs that finish count)
                        more.append(run_orb3(sd, args.orb3_python, args.vocab, lengths))
                    except (subprocess.SubprocessError, OSError, ValueError) as e:
                        row["orbslam3"].setdefault("repeat_errors", []).append(str(e)[:300])
                _add_spread(row["orbslam3"], [row["orbslam3"]] + more)
                for name in ours:
                    row[f"speed_ratio_{name}_over_orb3"] = (
                        row[name]["ms_per_frame"] / row["orbslam3"]["ms_per_frame"])
                    row[f"speed_ratio_{name}_over_orb3_loop"] = (
                        row[name]["ms_per_frame"] / row["orbslam3"]["loop_ms_per_frame"])
            except (subprocess.SubprocessError, OSError, ValueError) as e:
                row["orbslam3"] = dict(error=str(e)[:300])
        rows.append(row)
    laps_dir.cleanup()
    print(f"{'sequence':<32} {'system':<13} {'ATE m':>7} {'t_err %':>8} {'r_err d/m':>10} "
          f"{'ms/frame':>9} {'lost':>5}")
    for r in rows:
        for name in SYSTEMS:
            m = r.get(name)
            if not m or "error" in m:
                if m:
                    print(f"{label(r['sequence']):<32} {name:<13} error: {m['error'][:60]}")
                continue
            print(f"{label(r['sequence']):<32} {name:<13} {m['ate_m']:>7.3f} "
                  f"{m['t_err_percent']:>8.3f} {m['r_err_deg_per_m']:>10.4f} "
                  f"{m['ms_per_frame']:>9.1f} {m.get('lost', 0):>5}")
        for name in SYSTEMS:
            m = r.get(name) or {}
            if "lap1" in m:
                x = m["lap1"]
                print(f"{'  lap 1':<32} {name:<13} {x['ate_m']:>7.3f} {x['t_err_percent']:>8.3f} "
                      f"{x['r_err_deg_per_m']:>10.4f}")
        for name in SYSTEMS:
            m = r.get(name) or {}
            if "spread" in m:
                x = m["spread"]
                print(f"{'':<32} {x['runs']} runs of {name}: ATE min / mean / max "
                      + " / ".join(f"{v:.3f}" for v in x["ate_m"]) + " m, t_err "
                      + " / ".join(f"{v:.3f}" for v in x["t_err_percent"]) + " %")
        for name in SYSTEMS:
            m = r.get(name) or {}
            if "peak_rss_mb" in m:
                helper = m.get("helper_peak_rss_mb")
                growth = m.get("rss_growth_mb_per_1000_frames")
                loop = m.get("frame_loop_peak_rss_mb")
                print(f"{'':<32} memory {name}: peak RSS {m['peak_rss_mb']:.0f} MB"
                      + (f" (+ helper process {helper:.0f} MB)" if helper else "")
                      + (f"; frame loop {loop:.0f} MB" if loop is not None else "")
                      + ((f", growing {growth:.0f} MB per 1000 frames over its {m['frames']} "
                          f"frames (the rest: the final global BA)"
                          if m["frames"] >= MIN_FRAMES_TO_SCALE else
                          f" ({m['frames']} frames: too few to scale to 1000)")
                         if growth is not None and loop is not None else ""))
        for name in SYSTEMS:
            m = r.get(name) or {}
            if "track_ms_median" in m or "loop_ms_per_frame" in m:
                print(f"{'':<32} per frame {name}: tracking call median "
                      f"{m.get('track_ms_median', m['ms_per_frame']):.1f} / mean "
                      f"{m['track_ms_mean']:.1f} ms"
                      + (f", frame loop {m['loop_ms_per_frame']:.1f} ms"
                         if "loop_ms_per_frame" in m else ""))
        for name in SYSTEMS:
            if f"speed_ratio_{name}_over_orb3" in r:
                print(f"{'':<32} ratio {name}/ORB-SLAM3 per frame: "
                      f"{r[f'speed_ratio_{name}_over_orb3']:.2f} (our whole run against its "
                      f"median tracking call), "
                      f"{r[f'speed_ratio_{name}_over_orb3_loop']:.2f} (against its frame loop)")
    write_json(Path(args.out) / "bench_vslam.json", dict(benchmark="bench_vslam", lengths=lengths,
                                                         results=rows))
    plot_bench(rows, Path(args.out) / "bench_vslam.png")
    print(f"wrote {Path(args.out) / 'bench_vslam.json'} and bench_vslam.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
