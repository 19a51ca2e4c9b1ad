"""`vslam posegraph`: g2o reading/writing, the optimum on small grids, SE-Sync's objective,
and malformed files."""
import json

import numpy as np
import pytest

from vslam.io.g2o import G2oError, format_g2o, read_g2o
from vslam.posegraph import sesync_objective, solve, spanning_tree_guess


def _grid(name):
    from conftest import shared_path
    return read_g2o(shared_path("posegraphs", f"{name}.g2o"))


@pytest.mark.parametrize("name", ["tinyGrid3D", "smallGrid3D"])
def test_grids_reach_the_optimum(name):
    """Chordal start + LM and LM from the file's guess land on the same minimum, which is a
    stationary point: a random small perturbation of it never has a lower objective."""
    g = _grid(name)
    poses, r = solve(g, "chordal")
    _, r_file = solve(g, "file")
    assert r["gtsam_error"] <= r_file["gtsam_error"] * (1 + 1e-6)
    assert r["gtsam_error"] < r_file["gtsam_initial_error"]
    from vslam.optimize import optimize_pose_graph
    rng = np.random.default_rng(0)
    anchor = g.ids[0]
    for _ in range(3):
        from scipy.spatial.transform import Rotation
        pert = {}
        for k, T in poses.items():
            D = np.eye(4)
            if k != anchor:
                D[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.01, 3)).as_matrix()
                D[:3, 3] = rng.normal(0, 0.01, 3)
            pert[k] = T @ D
        _, info = optimize_pose_graph(g, pert, anchor, max_iterations=0)
        assert info["initial_error"] >= r["gtsam_error"] * (1 - 1e-9)


def test_sesync_objective_of_a_consistent_graph_is_zero():
    """Edges made from the poses themselves: F = 0; moving one pose makes it positive."""
    g = _grid("tinyGrid3D")
    poses = spanning_tree_guess(g)
    from vslam.geometry import inv_pose
    g.edges = [(i, j, inv_pose(poses[i]) @ poses[j], M) for i, j, _, M in g.edges]
    assert sesync_objective(g, poses) == pytest.approx(0, abs=1e-12)
    moved = dict(poses)
    k = g.ids[-1]
    moved[k] = moved[k].copy()
    moved[k][0, 3] += 0.1
    assert sesync_objective(g, moved) > 0


def test_g2o_round_trip(tmp_path):
    g = _grid("smallGrid3D")
    p = tmp_path / "g.g2o"
    p.write_text(format_g2o(g))
    h = read_g2o(p)
    assert h.ids == g.ids and h.n_edges == g.n_edges and h.dim == 3
    for k in g.ids:
        np.testing.assert_allclose(h.poses[k], g.poses[k], atol=1e-8)
    for a, b in zip(g.edges, h.edges):
        assert a[:2] == b[:2]
        np.testing.assert_allclose(a[2], b[2], atol=1e-8)
        np.testing.assert_allclose(a[3], b[3], rtol=1e-8)


def test_2d_graph_without_vertices(tmp_path):
    """A 2D file with edges only (like kitti_00.g2o): odometry guess, then optimisation."""
    lines = []
    for i in range(20):  # a square loop of 20 poses, 4 turns
        th = np.pi / 2 if i % 5 == 4 else 0.0
        lines.append(f"EDGE_SE2 {i} {i + 1} 1.0 0.0 {th} 100 0 0 100 0 400")
    lines.append("EDGE_SE2 20 0 0.0 0.0 0.0 100 0 0 100 0 400")  # loop closure
    p = tmp_path / "square.g2o"
    p.write_text("\n".join(lines) + "\n\n")
    g = read_g2o(p)
    assert g.dim == 2 and not g.poses and len(g.ids) == 21
    poses, r = solve(g, "chordal")
    assert r["F"] < 1e-6
    np.testing.assert_allclose(poses[20][:2, 2], poses[0][:2, 2], atol=1e-3)


@pytest.mark.parametrize("bad, msg", [
    ("EDGE_SE2 0 1 1.0 0 0 1 0 0 1 0", ":2: EDGE_SE2 needs 11 fields, found 10"),
    ("EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1 1 0 0", ":2: EDGE_SE3:QUAT in a 2D graph"),
    ("EDGE_SE2 0 1 1.0 zero 0 1 0 0 1 0 1", ":2: EDGE_SE2: a field is not a number"),
    ("EDGE_SE2 0 1 1.0 0 0 1 0 0 -1 0 1", ":2: EDGE_SE2: information matrix is not positive"),
    ("VERTEX_XYZ 3 1 2 3", ":2: unsupported record 'VERTEX_XYZ'"),
    ("EDGE_SE2 0 1 nan 0 0 1 0 0 1 0 1", ":2: EDGE_SE2: non-finite value"),
])
def test_malformed_g2o_names_the_line(tmp_path, bad, msg):
    p = tmp_path / "bad.g2o"
    p.write_text("EDGE_SE2 0 1 1.0 0 0 1 0 0 1 0 1\n" + bad + "\n")
    with pytest.raises(G2oError) as e:
        read_g2o(p)
    assert msg in str(e.value)


def test_posegraph_command(tmp_path, capsys):
    from conftest import shared_path

    from vslam.cli import main
    out = tmp_path / "pg"
    assert main(["posegraph", str(shared_path("posegraphs", "smallGrid3D.g2o")), "--out",
                 str(out)]) == 0
    r = json.loads((out / "report.json").read_text())
    assert r["F"] < r["file_guess_F"] and r["iterations"] >= 1
    assert read_g2o(out / "optimized.g2o").n_edges == r["edges"]
    assert (out / "posegraph.png").stat().st_size > 0
    bad = tmp_path / "bad.g2o"
    bad.write_text("EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 x\n")
    assert main(["posegraph", str(bad), "--out", str(tmp_path / "o2")]) == 2
    assert "bad.g2o:2:" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()
