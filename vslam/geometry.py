"""Small SE(3) helpers on 4×4 numpy matrices (poses are T_world_cam, camera-to-world)."""
from __future__ import annotations

import numpy as np

# scipy.spatial.transform is imported where it is used: loading it takes ~0.4 s, and the
# GTSAM helper process (vslam.worker) needs none of it


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def inv_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of one 4×4 rigid transform or of a stack (N×4×4)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """N×4 quaternions (x, y, z, w) to N×3×3 rotations; quaternions are normalised first."""
    from scipy.spatial.transform import Rotation
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    return Rotation.from_quat(q).as_matrix()


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)).as_quat()


def poses_from_tq(t: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    n = len(t)
    T = np.tile(np.eye(4), (n, 1, 1))
    if n:
        T[:, :3, :3] = quat_xyzw_to_matrix(q_xyzw)
        T[:, :3, 3] = t
    return T


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrices (N×3×3) to possibly non-orthonormal 3×3 matrices."""
    from scipy.spatial.transform import Rotation
    R = np.asarray(R, dtype=np.float64)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_matrix().reshape(R.shape)


def rigid(T: np.ndarray) -> np.ndarray:
    """A 4×4 pose (or a stack, N×4×4) with its rotation projected back onto SO(3). Products of
    poses drift off it; ``inv_pose`` (a transpose) then stops being an inverse and the drift
    feeds on itself."""
    U, _, Vt = np.linalg.svd(T[..., :3, :3])
    D = np.ones(U.shape[:-1])
    D[..., 2] = np.linalg.det(U @ Vt)
    out = np.array(T, dtype=np.float64)
    out[..., :3, :3] = (U * D[..., None, :]) @ Vt
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of one rotation or a stack, robust near 0 and π."""
    R = np.asarray(R)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    s = 0.5 * np.linalg.norm(w, axis=-1)
    return np.arctan2(s, c)  # accurate for small angles too, unlike arccos


def interpolate_poses(times: np.ndarray, poses: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Linear / slerp interpolation of poses at query times (inside [times[0], times[-1]])."""
    from scipy.spatial.transform import Rotation, Slerp
    rots = Rotation.from_matrix(poses[:, :3, :3])
    slerp = Slerp(times, rots)
    out = np.tile(np.eye(4), (len(query), 1, 1))
    out[:, :3, :3] = slerp(query).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(query, times, poses[:, k, 3])
    return out
