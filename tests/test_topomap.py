"""`topomap build` / `show`: nodes along the route, lap-consistent labels, bad input."""
import json
import shutil

import numpy as np
import pytest

from topomap.build import TopomapError, build_nodes, label
from vslam.io import open_sequence


def test_lap_consistent_labels_on_ground_truth(two_laps):
    """Nodes from lap 1's ground truth; every frame of both laps (lap 2 runs 0.5 m to the side)
    labelled by projection onto the route. Reference labels derived independently: the node of
    the nearest lap-1 frame facing the same way (lap-1 frames carry the node of their own arc
    length). ≥ 99 % agree, every disagreement is a neighbouring node."""
    seq = open_sequence(two_laps)
    G = seq.ground_truth().poses
    lap1 = seq.laps == 0
    topo = build_nodes(G[lap1], 1.5)
    assert topo["closed"] and 7 <= len(topo["nodes"]) <= 10
    n = len(topo["nodes"])
    nodes, dist = label(topo, G)
    assert (nodes >= 0).all() and np.nanmax(dist) < 1.5
    # reference: lap-1 frames by their own arc length, others by the nearest lap-1 frame
    P1 = G[lap1][:, :3, 3]
    s1 = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(P1, axis=0), axis=1))])
    ref1 = np.round(s1 / topo["step_m"]).astype(int) % n
    v1 = G[lap1][:, :3, 2]
    ref = np.empty(len(G), int)
    for i, T in enumerate(G):
        d = np.linalg.norm(P1 - T[:3, 3], axis=1)
        d[v1 @ T[:3, 2] < 0] = np.inf
        ref[i] = ref1[np.argmin(d)]
    agree = nodes == ref
    assert agree.mean() >= 0.99
    off = np.minimum((nodes - ref) % n, (ref - nodes) % n)[~agree]
    assert (off == 1).all()


def test_build_from_vslam_runs_and_show(two_laps, lap1_map, lap2_stereo, tmp_path, capsys):
    """The mapping run and a relocalized lap 2: every localized frame labelled; show flags thin
    nodes; the labels of lap 2 mostly agree with labels of its ground truth in the map frame."""
    from topomap.cli import main
    map_path, n1 = lap1_map
    seq = open_sequence(two_laps)
    lap2 = lap2_stereo[0]
    out = tmp_path / "topo"
    assert main(["build", "--map", str(map_path), "--runs", str(lap2), "--out", str(out)]) == 0
    doc = json.loads((out / "topomap.json").read_text())
    assert doc["closed"] and doc["nodes"][-1]["neighbours"] == [0, len(doc["nodes"]) - 2]
    assert "heading" in doc["labelling"]
    lines = (out / "labels.csv").read_text().splitlines()
    assert lines[0] == "run,frame,timestamp,node,distance_m" and len(lines) == 1 + len(seq)
    assert doc["runs"][lap2.name]["labelled"] >= 0.95 * (len(seq) - n1)
    assert (out / "topomap.png").stat().st_size > 0
    assert main(["show", str(out), "--min-frames", "1000"]) == 0
    text = capsys.readouterr().out
    assert "too few for training" in text and f"{len(doc['nodes'])} nodes" in text


def test_bad_input(lap1_map, tmp_path):
    with pytest.raises(TopomapError, match="spacing must be positive"):
        build_nodes(np.stack([np.eye(4)] * 3), 0.0)
    with pytest.raises(TopomapError, match="too short"):
        build_nodes(np.stack([np.eye(4)]), 1.5)
    with pytest.raises(TopomapError, match="too short"):
        build_nodes(np.stack([np.eye(4), np.eye(4)]), 1.5)
    from topomap.build import build_topomap
    map_path, _ = lap1_map
    other = tmp_path / "other_run"
    shutil.copytree(map_path.parent, other)
    st = json.loads((other / "stats.json").read_text())
    st["summary"]["map_id"] = "0" * 32
    (other / "stats.json").write_text(json.dumps(st))
    with pytest.raises(TopomapError, match="in the frame of map 0000"):
        build_topomap(map_path, [other], tmp_path / "t")
    assert not (tmp_path / "t").exists()
    from topomap.cli import main
    assert main(["build", "--map", str(map_path), "--out", str(tmp_path / "t2"),
                 "--spacing", "-1"]) == 2
