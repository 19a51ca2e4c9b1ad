"""Command-line smoke tests: outputs written, errors one line and non-zero, nothing half-written."""
import json

import numpy as np
import pytest

from vslam.cli import main as vslam_main
from topomap.cli import main as topomap_main
from learned.cli import main as learned_main


def test_help(capsys):
    with pytest.raises(SystemExit) as e:
        vslam_main(["--help"])
    assert e.value.code == 0
    for cmd in ("synth", "eval", "info"):
        with pytest.raises(SystemExit) as e:
            vslam_main([cmd, "--help"])
        assert e.value.code == 0
    assert "synth" in capsys.readouterr().out


def test_eval_and_info(tiny_render, tmp_path, capsys):
    out = tmp_path / "ev"
    rc = vslam_main(["eval", str(tiny_render / "poses.txt"), str(tiny_render / "poses.txt"),
                     "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["ate"]["rmse"] < 1e-6 and (out / "trajectory_error.png").stat().st_size > 1000
    assert "ATE rmse" in capsys.readouterr().out
    assert vslam_main(["info", str(tiny_render), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "native" and info["laps"] == 2
    assert vslam_main(["info", str(tiny_render), "--write-settings", str(tmp_path / "s.yaml")]) == 0
    assert "Camera.bf" in (tmp_path / "s.yaml").read_text()


def test_errors_are_one_line(tmp_path, capsys):
    rc = vslam_main(["eval", str(tmp_path / "missing.txt"), str(tmp_path / "gt.txt"),
                     "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "missing.txt" in err
    assert not (tmp_path / "o").exists()
    rc = vslam_main(["info", str(tmp_path / "nothing")])
    assert rc == 2 and "no such folder" in capsys.readouterr().err
    rc = vslam_main(["synth", "--out", str(tmp_path / "s"), "--world", "atlantis"])
    assert rc == 2 and "unknown world" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("x")
    rc = vslam_main(["synth", "--out", str(tmp_path / "full"), "--max-frames", "1"])
    assert rc == 2 and "not empty" in capsys.readouterr().err
    assert (tmp_path / "full" / "keep.txt").read_text() == "x"
    rc = vslam_main(["synth", "--out", str(tmp_path / "s"), "--clearance", "-1"])
    assert rc == 2 and "--clearance" in capsys.readouterr().err
    # a wardrobe across the whole room in the route's way: no swerve gets past it
    import yaml
    from vslam.synth.world import WORLD_DIR
    world = yaml.safe_load((WORLD_DIR / "living_room.yaml").read_text())
    world["objects"].append({"type": "box", "at": [4.0, 1.7], "size": [0.6, 3.3, 1.0],
                             "material": "walnut"})
    (tmp_path / "blocked.yaml").write_text(yaml.safe_dump(world))
    rc = vslam_main(["synth", "--out", str(tmp_path / "s"), "--world",
                     str(tmp_path / "blocked.yaml"), "--max-frames", "1", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "cannot keep 0.25 m" in err
    assert not (tmp_path / "s").exists()


def test_counts_under_their_minimum_are_one_line_errors(tiny_render, tmp_path, capsys):
    """``--max-frames 0`` and the like: a one-line error and exit status 2 before any work (they
    used to end in a traceback once the frame loop had produced nothing), and no output."""
    seq, poses, out = str(tiny_render), str(tiny_render / "poses.txt"), str(tmp_path / "o")
    for argv, option in ((["synth", "--out", out, "--max-frames", "0"], "--max-frames"),
                         (["map", seq, "--out", out, "--max-frames", "0"], "--max-frames"),
                         (["depth", seq, "--out", out, "--max-frames", "0"], "--max-frames"),
                         (["depth", seq, "--out", out, "--every", "0"], "--every"),
                         (["relocalize", seq, "--map", out, "--out", out, "--start", "-1"],
                          "--start"),
                         (["eval", poses, poses, "--out", out, "--kitti-step", "0"],
                          "--kitti-step")):
        rc = vslam_main(argv)
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and f"{option} must be at least" in err, argv
        assert not (tmp_path / "o").exists()


def test_map_disparity_offset_option(tiny_render, tmp_path, capsys):
    """``vslam map --disparity-offset``: pixels or 'auto'; anything else (a word, nan, more
    than 5 px) is a one-line error, exit status 2, nothing written."""
    seq, out = str(tiny_render), str(tmp_path / "o")
    for bad in ("x", "nan", "12"):
        rc = vslam_main(["map", seq, "--out", out, "--disparity-offset", bad])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and "--disparity-offset" in err, bad
        assert not (tmp_path / "o").exists()
    assert vslam_main(["map", seq, "--out", out, "--disparity-offset", "0.2", "--quiet",
                       "--no-loops", "--max-frames", "12"]) == 0
    assert "disparity offset +0.200 px (given)" in capsys.readouterr().out
    stats = json.loads((tmp_path / "o" / "stats.json").read_text())
    assert stats["summary"]["disparity_offset"] == dict(px=0.2, estimated=False)


def test_relocalizing_in_a_map_without_place_index_is_a_one_line_error(tiny_render, tmp_path,
                                                                        capsys):
    """A map made with --no-loops has no place index; relocalization cannot find its first
    pose there. It used to run and report every frame lost; now it says why, exit status 2,
    nothing written."""
    seq = str(tiny_render)
    assert vslam_main(["map", seq, "--out", str(tmp_path / "m"), "--no-loops", "--quiet",
                       "--max-frames", "12"]) == 0
    capsys.readouterr()
    rc = vslam_main(["relocalize", seq, "--map", str(tmp_path / "m" / "saved.map"),
                     "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "no place-recognition index" in err
    assert not (tmp_path / "r").exists()


def test_library_counts_under_their_minimum_raise(tiny_render, tmp_path):
    """The library refuses them too, before any work or output (not numpy's error on an empty
    frame list)."""
    from vslam.dense import run_depth
    from vslam.errors import VslamError
    from vslam.io.sequence import open_sequence
    from vslam.relocalize import run_relocalize
    from vslam.slam import run_map
    from vslam.synth import SynthOptions, render_sequence
    seq, out = open_sequence(tiny_render), tmp_path / "o"
    for call in (lambda: run_map(seq, out, max_frames=0, progress=False),
                 lambda: run_depth(seq, out, max_frames=0, progress=False),
                 lambda: run_depth(seq, out, every=0, progress=False),
                 lambda: run_relocalize(tmp_path / "no.map", seq, out, max_frames=0,
                                        progress=False),
                 lambda: render_sequence(out, SynthOptions(max_frames=0), progress=False),
                 lambda: render_sequence(out, SynthOptions(laps=0), progress=False)):
        with pytest.raises(VslamError, match="must be at least 1"):
            call()
        assert not out.exists()


def test_eval_gives_no_segment_errors_for_a_hovering_camera(tmp_path, capsys):
    """``vslam eval`` follows ``vslam map``'s rule: a ground-truth path under 1 m (here 6 mm)
    gets ATE and RPE but no KITTI t_err unless segment lengths are asked for."""
    t = np.arange(50) * 0.05
    xyz = np.stack([0.006 * np.sin(t), 0.003 * np.cos(2 * t), 0.001 * t], 1)
    for name, noise in (("gt", 0.0), ("est", 0.0005)):
        rows = [f"{ti:.3f} {x + noise * np.cos(9 * ti):.6f} {y:.6f} {z:.6f} 0 0 0 1"
                for ti, (x, y, z) in zip(t, xyz)]
        (tmp_path / f"{name}.tum").write_text("\n".join(rows) + "\n")
    est, gt = str(tmp_path / "est.tum"), str(tmp_path / "gt.tum")
    assert vslam_main(["eval", est, gt, "--out", str(tmp_path / "a")]) == 0
    assert "no KITTI t_err" in capsys.readouterr().out
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert m["kitti"]["t_err_percent"] is None and "too short" in m["kitti"]["note"]
    assert m["ate"]["rmse"] > 0
    assert vslam_main(["eval", est, gt, "--out", str(tmp_path / "b"),
                       "--kitti-lengths", "0.002"]) == 0
    m = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert m["kitti"]["t_err_percent"] > 0 and m["kitti"]["segments"] > 0


def test_synth_command_writes_a_sequence(tmp_path, capsys):
    out = tmp_path / "seq"
    rc = vslam_main(["synth", "--out", str(out), "--world", "corridor", "--width", "64",
                     "--height", "48", "--max-frames", "3", "--laps", "1", "--quiet"])
    assert rc == 0
    assert sorted(p.name for p in (out / "left").iterdir()) == ["000000.png", "000001.png",
                                                                 "000002.png"]
    assert (out / "sequence.yaml").is_file() and (out / "poses.txt").is_file()
    assert not list(tmp_path.glob(".seq.*"))  # no temporary folder left behind


def test_planned_tools(capsys):
    assert topomap_main([]) == 0 and "build" in capsys.readouterr().out
    assert learned_main([]) == 0 and "train" in capsys.readouterr().out
    assert learned_main(["train"]) == 2
