#!/usr/bin/env python
"""`vslam relocalize` targets: map lap 1 of a rendered world, relocalize laps 2..N (sideways
offsets, other light, moved objects) with stereo and with one camera; also any other sequence
mapped whole and relocalized in reverse order (``--reverse SEQ``, e.g. KITTI seq1_51 with
--mono). Reported: fraction localized, median position error in the map frame, fraction of
frames with error > 0.5 m, median time per frame, time to the first relocalization from a
cold start."""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def reloc_row(map_dir, seq, mono, start=0, reverse=False):
    from vslam.relocalize import run_relocalize
    with tempfile.TemporaryDirectory() as tmp:
        s = run_relocalize(map_dir / "saved.map", seq, Path(tmp) / "r", mono=mono, start=start,
                           reverse=reverse, progress=False)
    e = s.get("errors") or {}
    return dict(mode="mono" if mono else "stereo", frames=s["frames"],
                localized_fraction=s["localized_fraction"], median_error_m=e.get("median_m"),
                over_0_5m_fraction=e.get("over_0_5m_fraction_of_all"), p95_m=e.get("p95_m"),
                median_ms=s["median_ms"], first_localized_ms=s["first_localized_ms"],
                relocalized=s["relocalized"], lost=s["lost"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("laps", nargs="*", help="native multi-lap sequences (map lap 1, relocalize the rest)")
    ap.add_argument("--reverse", nargs="*", default=[], help="sequences mapped whole, relocalized reversed")
    ap.add_argument("--out", default=str(ROOT / "bench_out"))
    args = ap.parse_args(argv)
    from vslam.fileio import write_json
    from vslam.io import open_sequence
    from vslam.slam import run_map
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, sd in enumerate(args.laps + args.reverse):
            seq = open_sequence(sd)
            rev = sd in args.reverse
            n1 = len(seq) if rev else int((seq.laps == 0).sum())
            m = run_map(seq, Path(tmp) / f"map{k}", max_frames=n1, progress=False)
            for mono in ((True,) if rev else (False, True)):
                r = reloc_row(Path(tmp) / f"map{k}", seq, mono, start=0 if rev else n1,
                              reverse=rev)
                r.update(sequence=str(sd), map_frames=n1, map_ate_m=m["metrics"]["ate_se3"]["rmse"],
                         case="reverse" if rev else "laps 2..N in lap 1's map")
                rows.append(r)
    print(f"{'sequence':<12} {'case':<10} {'mode':<7} {'frames':>6} {'localized':>9} "
          f"{'median m':>9} {'>0.5 m':>7} {'ms/frame':>9} {'first ms':>9} {'map ATE':>8}")
    for r in rows:
        med = "-" if r["median_error_m"] is None else f"{r['median_error_m']:.3f}"
        over = "-" if r["over_0_5m_fraction"] is None else f"{100 * r['over_0_5m_fraction']:.2f}%"
        first = "-" if r["first_localized_ms"] is None else f"{r['first_localized_ms']:.0f}"
        print(f"{Path(r['sequence']).name:<12} {r['case'][:10]:<10} {r['mode']:<7} "
              f"{r['frames']:>6} {100 * r['localized_fraction']:>8.1f}% {med:>9} {over:>7} "
              f"{r['median_ms']:>9.1f} {first:>9} {r['map_ate_m']:>8.3f}")
    write_json(Path(args.out) / "bench_reloc.json", dict(benchmark="bench_reloc", results=rows))
    print(f"wrote {Path(args.out) / 'bench_reloc.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
