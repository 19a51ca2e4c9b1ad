import numpy as np
from scipy.spatial.transform import Rotation

from vslam.geometry import inv_pose, rigid


def test_rigid_projects_a_stack_onto_se3_as_one_by_one():
    rng = np.random.default_rng(1)
    T = np.tile(np.eye(4), (20, 1, 1))
    T[:, :3, :3] = Rotation.random(20, random_state=1).as_matrix() + rng.normal(0, 1e-3, (20, 3, 3))
    T[:, :3, 3] = rng.normal(size=(20, 3))
    T[:, 3] = rng.normal(size=(20, 4))  # a bottom row off too
    R = rigid(T)
    assert np.allclose(R[:, :3, :3] @ np.swapaxes(R[:, :3, :3], 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R[:, :3, :3]), 1.0)
    assert np.array_equal(R[:, 3], np.tile([0.0, 0, 0, 1], (20, 1)))
    assert np.array_equal(R[:, :3, 3], T[:, :3, 3])
    assert np.abs(R[:, :3, :3] - T[:, :3, :3]).max() < 1e-2  # the nearest rotation
    assert all(np.array_equal(rigid(T[k]), R[k]) for k in range(20))
    assert np.allclose(rigid(inv_pose(R)) @ R, np.eye(4), atol=1e-12)
