"""Command-line smoke tests: outputs written, errors one line and non-zero, nothing half-written."""
import json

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


def test_counts_under_their_minimum_are_one_line_errors(tiny_render, tmp_path, capsys):
    """``--max-frames 0`` and the like: a one-line error and exit status 2 before any work (they
    used to end in a traceback once the frame loop had produced nothing), and no output."""
    seq, poses, out = str(tiny_render), str(tiny_render / "poses.txt"), str(tmp_path / "o")
    for argv, option in ((["synth", "--out", out, "--max-frames", "0"], "--max-frames"),
                         (["map", seq, "--out", out, "--max-frames", "0"], "--max-frames"),
                         (["depth", seq, "--out", out, "--max-frames", "0"], "--max-frames"),
                         (["relocalize", seq, "--map", out, "--out", out, "--start", "-1"],
                          "--start"),
                         (["eval", poses, poses, "--out", out, "--kitti-step", "0"],
                          "--kitti-step")):
        rc = vslam_main(argv)
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and f"{option} must be at least" in err, argv
        assert not (tmp_path / "o").exists()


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
