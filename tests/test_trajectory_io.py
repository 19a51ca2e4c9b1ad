import numpy as np
import pytest

from vslam.errors import TrajectoryError
from vslam.geometry import make_pose
from vslam.io.trajectory import Trajectory, read_trajectory, write_trajectory
from scipy.spatial.transform import Rotation


def _traj(n=30, seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = rng.normal(size=(n, 3))
    return Trajectory(1.4e9 + np.arange(n) * 0.05, np.stack([make_pose(R[i], t[i]) for i in range(n)]))


@pytest.mark.parametrize("fmt,name", [("tum", "t.txt"), ("kitti", "t.kitti"), ("euroc", "t.csv")])
def test_round_trip(tmp_path, fmt, name):
    tr = _traj()
    write_trajectory(tr, tmp_path / name, fmt)
    back = read_trajectory(tmp_path / name)  # format guessed from the file
    assert len(back) == len(tr)
    assert np.allclose(back.poses, tr.poses, atol=1e-8)
    if fmt != "kitti":
        assert np.allclose(back.timestamps, tr.timestamps, atol=1e-6)


def test_malformed_line_names_file_and_line(tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("# header\n0 0 0 0 0 0 0 1\n1 0 0 x 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match=r"bad.txt:3"):
        read_trajectory(p, "tum")
    p.write_text("1 2 3\n")
    with pytest.raises(TrajectoryError, match="at least 8"):
        read_trajectory(p, "tum")
    (tmp_path / "empty.txt").write_text("# nothing\n")
    with pytest.raises(TrajectoryError, match="no poses"):
        read_trajectory(tmp_path / "empty.txt")
    with pytest.raises(TrajectoryError, match="cannot read"):
        read_trajectory(tmp_path / "missing.txt", "tum")
