"""Metrics reproduce evo 1.38.1 and the KITTI devkit (reference_metrics.json) and agree with evo."""
import json
import math

import numpy as np
import pytest

from vslam import metrics
from vslam.errors import TrajectoryError
from vslam.geometry import make_pose
from vslam.io.trajectory import Trajectory, read_trajectory
from conftest import shared_path


def close(ours, ref, rel=1e-3):
    """Within 1e-3 relative, or within half a unit of the last digit the reference prints
    (the JSON gives some values to three significant figures only)."""
    s = repr(float(ref))
    decimals = len(s.split(".")[1]) if "." in s and "e" not in s else 6
    return abs(ours - ref) <= max(rel * abs(ref), 0.5 * 10 ** -decimals)


def _load(fmt, path):
    return read_trajectory(path, fmt)


def reference():
    d = shared_path("trajectories")
    return d, json.loads((d / "reference_metrics.json").read_text())


def test_ape_reproduces_reference():
    d, ref = reference()
    assert len(ref["evo_ape"]) >= 6
    for r in ref["evo_ape"]:
        _, fmt, gt, est, flags = r["cmd"].split()[:5]
        gt_t = _load(fmt, d / gt)
        est_t = _load("tum" if fmt == "euroc" else fmt, d / est)
        res, _, _ = metrics.ate(est_t, gt_t, "sim3" if "s" in flags[1:] else "se3")
        for k in ("rmse", "mean", "max", "sse"):
            if k in r:
                assert close(res.stats[k], r[k]), (r["cmd"], k, res.stats[k], r[k])


def test_rpe_reproduces_reference():
    d, ref = reference()
    for r in ref["evo_rpe"]:
        parts = r["cmd"].split()
        fmt, gt, est = parts[1:4]
        delta = float(parts[parts.index("--delta") + 1])
        unit = parts[parts.index("--delta_unit") + 1]
        res = metrics.rpe(_load(fmt, d / est), _load(fmt, d / gt), delta,
                          "m" if unit == "m" else "frames", align_mode="se3")
        for k in ("rmse", "mean", "max"):
            assert close(res.stats[k], r[k]), (k, res.stats[k], r[k])


def test_kitti_devkit_reproduces_reference():
    d, ref = reference()
    for r in ref["kitti_devkit"]:
        est, gt = _load("kitti", d / r["est"]), _load("kitti", d / r["gt"])
        k = metrics.kitti_odometry(est, gt)
        assert close(k["t_err_percent"], r["t_err_percent"]), (k["t_err_percent"], r)
        assert close(k["r_err_deg_per_m"], r["r_err_deg_per_m"]), (k["r_err_deg_per_m"], r)
        ate, _, _ = metrics.ate(est, gt, "se3")
        assert close(ate.stats["rmse"], r["ate_rmse_se3_m"])


def _random_traj(rng, n=200, stamps=None):
    from scipy.spatial.transform import Rotation
    t = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    R = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)).as_matrix()
    P = np.stack([make_pose(R[i], t[i]) for i in range(n)])
    return Trajectory(np.arange(n) * 0.1 if stamps is None else stamps, P)


def test_cross_check_with_evo():
    evo_traj = pytest.importorskip("evo.core.trajectory")
    from evo.core import metrics as em
    from evo.core import sync
    rng = np.random.default_rng(0)
    ref = _random_traj(rng)
    noisy = ref.poses.copy()
    noisy[:, :3, 3] = noisy[:, :3, 3] * 1.3 + rng.normal(0, 0.05, (len(ref), 3))
    from scipy.spatial.transform import Rotation
    noisy[:, :3, :3] = noisy[:, :3, :3] @ Rotation.from_rotvec(
        rng.normal(0, 0.01, (len(ref), 3))).as_matrix()
    # the estimate is in another frame and has jittered, partly missing timestamps
    T = make_pose(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]), [1, 2, 3])
    keep = np.sort(rng.choice(len(ref), 150, replace=False))
    est = Trajectory(ref.timestamps[keep] + rng.uniform(-0.004, 0.004, 150),
                     np.einsum("ij,njk->nik", T, noisy[keep]))

    def to_evo(tr):
        return evo_traj.PoseTrajectory3D(poses_se3=list(tr.poses), timestamps=tr.timestamps)

    r_e, e_e = sync.associate_trajectories(to_evo(ref), to_evo(est))
    e_e.align(r_e, correct_scale=True)
    ape = em.APE(em.PoseRelation.translation_part)
    ape.process_data((r_e, e_e))
    ours, _, _ = metrics.ate(est, ref, "sim3")
    assert ours.stats["n"] == 150
    assert ours.stats["rmse"] == pytest.approx(ape.get_statistic(em.StatisticsType.rmse), rel=1e-9)

    r_e, e_e = sync.associate_trajectories(to_evo(ref), to_evo(est))
    for rel, ours_rel in ((em.PoseRelation.translation_part, "trans"),
                          (em.PoseRelation.rotation_angle_deg, "rot")):
        rpe = em.RPE(rel, delta=3, delta_unit=em.Unit.frames)
        rpe.process_data((r_e, e_e))
        mine = metrics.rpe(est, ref, 3, "frames", ours_rel)
        assert mine.stats["rmse"] == pytest.approx(rpe.get_statistic(em.StatisticsType.rmse),
                                                   rel=1e-7)


def test_alignment_recovers_similarity():
    rng = np.random.default_rng(1)
    ref = _random_traj(rng, 100)
    T = make_pose(np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]), [5, -2, 1])
    est = ref.transformed(T, 0.5)
    res, _, _ = metrics.ate(est, ref, "sim3")
    assert res.stats["rmse"] < 1e-9
    assert res.info["scale"] == pytest.approx(2.0)
    res_se3, _, _ = metrics.ate(est, ref, "se3")
    assert res_se3.stats["rmse"] > 0.05  # scale is not corrected by SE(3)
    res_none, _, _ = metrics.ate(est, ref, "none")
    assert res_none.stats["rmse"] > res_se3.stats["rmse"]


def test_kitti_metric_detects_scale_drift():
    n = 400
    t = np.stack([np.zeros(n), np.zeros(n), np.arange(n) * 1.0], 1)
    ref = Trajectory(np.arange(n), np.stack([make_pose(np.eye(3), p) for p in t]))
    est = Trajectory(np.arange(n), np.stack([make_pose(np.eye(3), p * 1.01) for p in t]))
    k = metrics.kitti_odometry(est, ref, lengths=(100, 200))
    # segments end at the first frame *beyond* the length (devkit rule): L + 1 m for 1 m steps
    assert 1.005 < k["t_err_percent"] < 1.01
    assert k["r_err_deg_per_m"] == pytest.approx(0.0, abs=1e-9)
    assert math.isnan(metrics.kitti_odometry(est, ref, lengths=(1000,))["t_err_percent"])


def test_no_common_timestamps_is_an_error():
    rng = np.random.default_rng(3)
    a = _random_traj(rng, 10)
    b = Trajectory(a.timestamps + 100, a.poses)
    with pytest.raises(TrajectoryError, match="no matching timestamps"):
        metrics.ate(a, b)
