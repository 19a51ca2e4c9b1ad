"""``topomap`` command line: argument parsing only."""
from __future__ import annotations

import argparse
import json
import sys



def cmd_build(args) -> int:
    from .build import build_topomap
    doc = build_topomap(args.map, args.runs or [], args.out, args.spacing, args.max_offset,
                        args.force)
    print(f"{len(doc['nodes'])} nodes every {doc['step_m']:.3f} m along "
          f"{doc['route_length_m']:.1f} m of {'closed' if doc['closed'] else 'open'} route")
    for name, r in doc["runs"].items():
        print(f"  run {name}: {r['labelled']} of {r['frames']} frames labelled, {r['lost']} lost")
    print(f"wrote {args.out}/ (topomap.json, labels.csv, topomap.png)")
    return 0


def cmd_show(args) -> int:
    from .build import load_topomap
    doc = load_topomap(args.dir)
    per = doc["frames_per_node"]
    thin = [i for i, c in enumerate(per) if c < args.min_frames]
    summary = dict(nodes=len(per), closed=doc["closed"], spacing_m=doc["spacing_m"],
                   route_length_m=doc["route_length_m"], frames=int(sum(per)),
                   min_frames=int(min(per)) if per else 0, max_frames=int(max(per)) if per else 0,
                   thin_nodes=thin, min_frames_for_training=args.min_frames, runs=doc["runs"])
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{summary['nodes']} nodes ({'closed' if doc['closed'] else 'open'} route, "
          f"{doc['route_length_m']:.1f} m, every {doc['step_m']:.2f} m); {summary['frames']} "
          f"labelled frames; per node min {summary['min_frames']}, max {summary['max_frames']}")
    print("node  frames")
    for i, c in enumerate(per):
        print(f"{i:>4}  {c:>6}{'  <- too few for training' if c < args.min_frames else ''}")
    if thin:
        print(f"{len(thin)} node(s) with fewer than {args.min_frames} frames: {thin}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="topomap", description="Topological maps of mapped routes: "
                                "a node every 1.5 m, a node label for every frame.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    b = sub.add_parser("build", help="nodes along the mapped route; a node label per frame",
                       description="Nodes every SPACING metres of arc length along the mapping "
                       "run (the folder of --map), labels for every frame of it and of every "
                       "--runs folder (vslam relocalize outputs in the same map).")
    b.add_argument("--map", required=True, help="saved.map (its folder is the mapping run)")
    b.add_argument("--runs", nargs="*", help="vslam relocalize output folders")
    b.add_argument("--spacing", type=float, default=1.5, help="metres between nodes")
    b.add_argument("--max-offset", type=float, default=2.0,
                   help="frames farther than this from the route get no label, m")
    b.add_argument("--out", required=True)
    b.add_argument("--force", action="store_true")
    b.set_defaults(func=cmd_build)
    s = sub.add_parser("show", help="summary of a topomap: nodes, frames per node",
                       description="Nodes, frames per node (min/max), and nodes with too few "
                       "frames for training flagged.")
    s.add_argument("dir", help="topomap build output folder")
    s.add_argument("--min-frames", type=int, default=20,
                   help="flag nodes with fewer labelled frames")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_show)
    return p


def main(argv=None) -> int:
    from vslam.cli import dispatch
    return dispatch(build_parser(), argv, "topomap")


if __name__ == "__main__":
    sys.exit(main())
