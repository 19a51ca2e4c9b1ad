#!/usr/bin/env python
"""`vslam posegraph` against plain GTSAM Levenberg–Marquardt from each file's initial guess, on
every g2o file in ../shared/data/posegraphs: SE-Sync objective F (and F / F* where the certified
optimum is known), GTSAM error, iterations and wall time, in the same run."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data" / "posegraphs"
# SE-Sync (Rosen et al., IJRR 2019) certified optima, from ../shared/data/README.md
F_STAR = {"sphere2500": 1.687e3, "torus3D": 2.423e4, "parking-garage": 1.263e0,
          "manhattan": 6.432e3}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("files", nargs="*", help="g2o files (default: all in ../shared/data/posegraphs)")
    ap.add_argument("--out", default=str(ROOT / "bench_out"))
    ap.add_argument("--max-iterations", type=int, default=100)
    args = ap.parse_args(argv)
    from vslam.io.g2o import read_g2o
    from vslam.posegraph import solve
    files = [Path(f) for f in args.files] or sorted(DATA.glob("*.g2o"))
    rows = []
    for f in files:
        g = read_g2o(f)
        row = dict(file=f.name, poses=len(g.ids), edges=g.n_edges, dim=g.dim)
        for name, init in (("ours", "chordal"), ("plain_lm", "file")):
            _, r = solve(g, init, args.max_iterations)
            row[name] = dict(F=r["F"], gtsam_error=r["gtsam_error"], iterations=r["iterations"],
                             wall_s=r["wall_s"])
        star = F_STAR.get(f.stem)
        if star:
            row["F_star"] = star
            for name in ("ours", "plain_lm"):
                row[name]["F_over_F_star"] = row[name]["F"] / star
        rows.append(row)
    hdr = f"{'graph':<16} {'system':<9} {'F':>11} {'F/F*':>7} {'GTSAM err':>11} {'iters':>5} {'time s':>7}"
    print(hdr)
    for r in rows:
        for name in ("ours", "plain_lm"):
            x = r[name]
            ratio = f"{x['F_over_F_star']:.4f}" if "F_over_F_star" in x else "-"
            print(f"{r['file'][:-4]:<16} {name:<9} {x['F']:>11.5g} {ratio:>7} "
                  f"{x['gtsam_error']:>11.5g} {x['iterations']:>5} {x['wall_s']:>7.2f}")
    ok = all(r["ours"]["F_over_F_star"] <= 1.03 for r in rows if "F_star" in r)
    print(f"target F <= 1.03 F* on every graph with a certified optimum: {'met' if ok else 'MISSED'}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from vslam.fileio import write_json
    write_json(out / "bench_posegraph.json", dict(benchmark="bench_posegraph", results=rows,
                                                  target_met=ok))
    print(f"wrote {out / 'bench_posegraph.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
