"""The benchmark scripts' own helpers (tools/): the sequences they derive from a given one."""
import sys
from pathlib import Path

import numpy as np

from conftest import shared_path
from vslam.io import open_sequence

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import bench_vslam  # noqa: E402


def test_a_later_start_is_the_same_frames_renumbered(tmp_path):
    """``--later-starts K``: the sequence from frame K on, as a sequence of its own, with the
    same images, timestamps and ground-truth poses; the source is not touched."""
    src = shared_path("kitti", "seq1_51")
    before = sorted(p.name for p in (src / "image_0").iterdir())
    out = bench_vslam.later_start_folder(src, tmp_path, 4)
    assert out == tmp_path / "seq1_51_from4"
    a, b = open_sequence(src), open_sequence(out)
    assert len(b) == len(a) - 4
    for i in (0, len(b) - 1):
        assert np.array_equal(a[i + 4].left, b[i].left)
        assert np.array_equal(a[i + 4].right, b[i].right)
    assert np.allclose(a.timestamps[4:], b.timestamps)
    assert np.allclose(a.ground_truth().poses[4:], b.ground_truth().poses)
    assert sorted(p.name for p in (src / "image_0").iterdir()) == before


def test_a_later_start_past_the_end_is_a_one_line_error(tmp_path, capsys):
    """``--later-starts`` that would leave a sequence under 3 frames, or a folder with no
    images, stops before anything runs: exit status 2, one line saying why, nothing written."""
    import pytest
    src = shared_path("kitti", "seq1_51")
    for seq, starts, says in ((src, "2,49", "has 51 frames"),
                              (tmp_path / "missing", "1", "(no image_0/)")):
        with pytest.raises(SystemExit) as e:
            bench_vslam.main([str(seq), "--later-starts", starts, "--out", str(tmp_path / "o")])
        assert e.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert ": error: --later-starts: " in err and says in err  # (argparse's own line)
        assert not (tmp_path / "o").exists()
