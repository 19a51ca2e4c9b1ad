"""The GTSAM solves: local and global bundle adjustment with stereo (and monocular) factors,
pose graphs. Arrays in, arrays out where a solve runs in the helper process
(:mod:`vslam.worker`, which imports only this module, numpy and GTSAM: it starts in a
fraction of a second). The pose-only optimiser is :mod:`vslam.pose`."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .geometry import inv_pose, rigid, rotation_angle
from .runs import rank_in_runs, run_starts

CHI2_STEREO = 7.815  # 95 % of chi² with 3 degrees of freedom
CHI2_MONO = 5.991  # 2 degrees of freedom


def _hat(v):
    z = np.zeros(v.shape[:-1] + (3, 3))
    z[..., 0, 1], z[..., 0, 2] = -v[..., 2], v[..., 1]
    z[..., 1, 0], z[..., 1, 2] = v[..., 2], -v[..., 0]
    z[..., 2, 0], z[..., 2, 1] = -v[..., 1], v[..., 0]
    return z


def reprojection_chi2(T_cw, pts_w, uv, ur, inv_sigma2, cam):
    """Squared whitened reprojection errors; stereo rows use (u, v, u_right)."""
    Pc = pts_w @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Pc[:, 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    u = cam.fx * Pc[:, 0] / zs + cam.cx
    v = cam.fy * Pc[:, 1] / zs + cam.cy
    e2 = (u - uv[:, 0]) ** 2 + (v - uv[:, 1]) ** 2
    st = ur >= 0
    if cam.bf is not None:
        urp = u - cam.bf / zs
        e2 = e2 + np.where(st, (urp - ur) ** 2, 0.0)
    chi2 = e2 * inv_sigma2
    chi2[z <= 1e-6] = 1e9
    return chi2, st


def reprojection_inliers(T_cw, pts_w, uv, ur, inv_sigma2, cam) -> np.ndarray:
    """Per observation: in front of the camera and within the 95 % chi² bound (stereo rows,
    ur >= 0, with 3 degrees of freedom, the others with 2)."""
    chi2, st = reprojection_chi2(T_cw, pts_w, uv, ur, inv_sigma2, cam)
    return chi2 < np.where(st, CHI2_STEREO, CHI2_MONO)


@dataclass
class BAProblem:
    """A snapshot of one local BA: plain arrays, so it can be solved in another thread while
    tracking goes on. Observation arrays are aligned: keyframe id, feature index, point id,
    u, v, u_right (-1 = mono), pyramid level."""
    poses: dict  # keyframe id -> 4×4 T_wc
    fixed: set
    points: np.ndarray  # point ids
    xyz: np.ndarray  # their positions
    kf: np.ndarray
    feat: np.ndarray
    pid: np.ndarray
    u: np.ndarray
    v: np.ndarray
    ur: np.ndarray
    level: np.ndarray
    # points seen by one keyframe of the problem only: left out (a lone observation has zero
    # residual at the optimum and tells the poses nothing); they follow that keyframe
    single_kf: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    single_pid: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    iterations: int = 0  # set by solve_ba: LM iterations
    held: bool = False  # set by solve_ba: solved again with the weak pose prior


@dataclass
class BAResult:
    poses: dict  # moved keyframes: id -> (old T_wc, new T_wc)
    points: np.ndarray
    xyz: np.ndarray
    outliers: np.ndarray  # indices into the problem's observation arrays


def ba_problem(kfs, fixed_ids: set, mp, points: np.ndarray | None = None,
               min_disparity: float = 0.0) -> BAProblem | None:
    """Observations of ``points`` (default: every live point the keyframes see) in ``kfs``.
    An observation whose stereo disparity is under ``min_disparity`` pixels counts as
    monocular (its right-image x is dropped). Points only one keyframe sees are left out of
    the problem and listed with it (``single_*``): solving for them changes nothing else."""
    use = np.zeros(mp.n_points, bool)
    if points is None:
        for kf in kfs:
            use[kf.point_ids[kf.point_ids >= 0]] = True
    else:
        use[points] = True
    use &= mp.alive[:mp.n_points]
    seen = [(kf, np.flatnonzero(kf.point_ids >= 0)) for kf in kfs]
    seen = [(kf, j[use[kf.point_ids[j]]]) for kf, j in seen]
    count = np.zeros(mp.n_points, np.int32)
    for kf, j in seen:
        count[kf.point_ids[j]] += 1
    cat = np.concatenate
    parts, single = [], []
    for kf, j in seen:
        lone = count[kf.point_ids[j]] < 2
        if lone.any() and kf.id not in fixed_ids:
            single.append((kf.id, kf.point_ids[j[lone]]))
        if (~lone).any():
            parts.append((kf, j[~lone]))
    if not parts:
        return None
    pid = cat([kf.point_ids[j] for kf, j in parts])
    pts = np.unique(pid)
    fixed = {kf.id for kf, _ in parts if kf.id in fixed_ids}
    if not fixed:  # gauge: at least one pose fixed
        fixed = {parts[0][0].id}
    return BAProblem(
        poses={kf.id: kf.T_wc.copy() for kf, _ in parts}, fixed=fixed, points=pts,
        xyz=mp.xyz[pts].copy(), kf=cat([np.full(j.size, kf.id) for kf, j in parts]),
        feat=cat([j for _, j in parts]), pid=pid,
        u=cat([kf.xy[j, 0] for kf, j in parts]).astype(np.float64),
        v=cat([kf.xy[j, 1] for kf, j in parts]).astype(np.float64),
        ur=cat([np.where(kf.xy[j, 0] - kf.ur[j] >= min_disparity, kf.ur[j], -1.0)
                for kf, j in parts]).astype(np.float64),
        level=cat([kf.octave[j] for kf, j in parts]),
        single_kf=cat([np.full(p.size, k) for k, p in single]) if single else np.zeros(0, int),
        single_pid=cat([p for _, p in single]) if single else np.zeros(0, int))


def drop_gross_outliers(prob: BAProblem, cam, inv_sigma2_levels: np.ndarray,
                        factor: float = 20.0, max_depth: float = np.inf,
                        min_parallax_deg: float = 1.0) -> BAProblem | None:
    """``prob`` without the observations whose reprojection error is over ``factor`` times the
    outlier threshold, whose point is behind the camera or further than ``max_depth``, and then
    those of the weak points left (see :func:`drop_weak_points`). A large problem assembled
    from a whole map after pose-graph corrections has some, and a few of them can stop
    Levenberg–Marquardt from taking any step. Keyframes left without observations go too;
    None when no observation is left."""
    keep = np.ones(len(prob.kf), bool)
    where = np.searchsorted(prob.points, prob.pid)
    for k, T in prob.poses.items():
        o = np.flatnonzero(prob.kf == k)
        Tcw, P = inv_pose(T), prob.xyz[where[o]]
        chi2, st = reprojection_chi2(Tcw, P, np.stack([prob.u[o], prob.v[o]], 1), prob.ur[o],
                                     inv_sigma2_levels[prob.level[o]], cam)
        keep[o] = ((chi2 <= factor * np.where(st, CHI2_STEREO, CHI2_MONO))
                   & (P @ Tcw[2, :3] + Tcw[2, 3] <= max_depth))
    return _keep_observations(prob, keep & _held_points(prob, keep, min_parallax_deg))


def drop_weak_points(prob: BAProblem, min_parallax_deg: float = 1.0) -> BAProblem | None:
    """``prob`` without the points that one observation, or monocular rays under
    ``min_parallax_deg`` apart, are all that fix (two-view points of almost no parallax drift
    out to kilometres and leave the system indeterminate; LM rejects try after try on them).
    Keyframes left without observations go too; None when no point is held."""
    keep = np.ones(len(prob.kf), bool)
    return _keep_observations(prob, _held_points(prob, keep, min_parallax_deg))


def thin_observations(prob: BAProblem, max_per_point: int) -> BAProblem | None:
    """``prob`` with at most ``max_per_point`` observations of each point, evenly spread over
    its observers in keyframe order (every one kept where it has no more). The cost of
    eliminating a point grows with the square of its observations: a corridor's much-fused
    points reach a hundred and more."""
    order = np.lexsort((prob.kf, prob.pid))
    rank, n = rank_in_runs(prob.pid[order])
    m = max_per_point
    keep = np.zeros(order.size, bool)
    keep[order] = (n <= m) | ((rank + 1) * m // n > rank * m // n)
    return _keep_observations(prob, keep)


def _held_points(prob: BAProblem, keep: np.ndarray, min_parallax_deg: float) -> np.ndarray:
    """Per observation: whether the ``keep`` observations fix its point (two or more, and a
    stereo one or monocular rays at least ``min_parallax_deg`` apart)."""
    # arrays per point of the problem, not per map point id (ids run to hundreds of thousands)
    n = len(prob.points)
    where = np.searchsorted(prob.points, prob.pid)
    ids = np.array(sorted(prob.poses))
    centres = np.stack([prob.poses[k][:3, 3] for k in ids.tolist()])
    ray = prob.xyz[where] - centres[np.searchsorted(ids, prob.kf)]
    ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
    w = where[keep]
    mean = np.zeros((n, 3))
    np.add.at(mean, w, ray[keep])
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
    spread = np.zeros(n)
    np.maximum.at(spread, w, np.arccos(np.clip((ray[keep] * mean[w]).sum(1), -1.0, 1.0)))
    stereo = np.zeros(n, bool)
    stereo[where[keep & (prob.ur >= 0)]] = True
    count = np.bincount(w, minlength=n)
    return ((count >= 2) & (stereo | (2 * spread >= np.radians(min_parallax_deg))))[where]


def _keep_observations(prob: BAProblem, keep: np.ndarray) -> BAProblem:
    """``prob`` with only the ``keep`` observations (itself when all are kept, None when
    none is)."""
    if keep.all():
        return prob
    if not keep.any():
        return None
    pts = np.unique(prob.pid[keep])
    seen = set(np.unique(prob.kf[keep]).tolist())
    fixed = {k for k in prob.fixed if k in seen} or {min(seen)}
    return BAProblem(
        poses={k: T for k, T in prob.poses.items() if k in seen}, fixed=fixed, points=pts,
        xyz=prob.xyz[np.searchsorted(prob.points, pts)], kf=prob.kf[keep], feat=prob.feat[keep],
        pid=prob.pid[keep], u=prob.u[keep], v=prob.v[keep], ur=prob.ur[keep],
        level=prob.level[keep], single_kf=prob.single_kf, single_pid=prob.single_pid)


def solve_ba(prob: BAProblem, cam, inv_sigma2_levels: np.ndarray,
             iterations: int = 8, pose_prior: tuple | None = None,
             relative_tol: float = 1e-5, lambda_min: float = 0.0,
             ordering: str = "points_first", diagonal_damping: bool = False,
             lambda_initial: float = 1e-5) -> BAResult | None:
    """GTSAM Levenberg–Marquardt on stereo (and mono) reprojection factors under a Huber kernel;
    afterwards observations with chi² over the 95 % threshold are reported as outliers.
    ``pose_prior`` (degrees, metres, max turn degrees): a solve that turns a free keyframe by
    more than max turn is done again with a weak prior of those sigmas on the free poses.
    ``relative_tol``: LM stops when an iteration lowers the error by less than this fraction.
    ``lambda_min``: the smallest damping LM may use (0 = GTSAM's default).
    ``ordering``: "points_first" (points eliminated first, then poses: the Schur complement),
    "points_first_colamd" (the same, the poses in a fill-reducing COLAMD order: for a long
    chain of keyframes with loops) or a GTSAM ordering type ("METIS", "COLAMD").
    ``diagonal_damping``: LM damps with λ·diag(JᵀJ) (Marquardt's scaling) instead of λ·I;
    ``lambda_initial``: its first λ (GTSAM's default 1e-5).
    Touches nothing but ``prob`` (GTSAM holds the GIL while it optimises: in a thread it
    runs no faster, see :mod:`vslam.worker`)."""
    import gtsam
    from gtsam.symbol_shorthand import X
    if np.any(np.diff(prob.points) <= 0):
        raise ValueError("solve_ba: the problem's point ids must be sorted and unique")
    K = gtsam.Cal3_S2Stereo(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, cam.baseline)
    Km = gtsam.Cal3_S2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    hub_s = gtsam.noiseModel.mEstimator.Huber.Create(np.sqrt(CHI2_STEREO))
    hub_m = gtsam.noiseModel.mEstimator.Huber.Create(np.sqrt(CHI2_MONO))
    noise_s = [gtsam.noiseModel.Robust.Create(hub_s, gtsam.noiseModel.Isotropic.Sigma(3, 1 / np.sqrt(s)))
               for s in inv_sigma2_levels]
    noise_m = [gtsam.noiseModel.Robust.Create(hub_m, gtsam.noiseModel.Isotropic.Sigma(2, 1 / np.sqrt(s)))
               for s in inv_sigma2_levels]
    # keys: a point's is its id (a plain integer, as gtsam.utilities' batch inserts want),
    # a pose's the symbol X(keyframe id); the graph is built from arrays, not factor by factor
    # in Python where that can be helped (~5 µs a factor)
    x0 = X(0)
    # fixed poses: a very tight prior (a hard NonlinearEquality forces slow QR elimination).
    # Fixed keyframes as constant cameras instead (TriangulationFactorCal3_S2 on the point;
    # a stereo observation as the left and the right camera's): the same poses to 0.1 mm,
    # but those factors are built one by one in Python. Whole solves, 12 BAs each: corridor
    # seed 51 1331 -> 1388 ms (1021 of them in optimize()), KITTI seq1_51 711 -> 710 (538)
    tight = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
    for k, T in prob.poses.items():
        values.insert(x0 + k, gtsam.Pose3(T))
        if k in prob.fixed:
            graph.add(gtsam.PriorFactorPose3(x0 + k, gtsam.Pose3(T), tight))
    insert = values.insert
    for p, xyz in zip(prob.points.tolist(), prob.xyz):
        insert(p, xyz)
    stereo = prob.ur >= 0
    mono = np.flatnonzero(~stereo)
    # monocular factors in one batch per (keyframe, pyramid level)
    group = prob.kf[mono] * len(inv_sigma2_levels) + prob.level[mono]
    by_group = np.argsort(group, kind="stable")
    mono, group = mono[by_group], group[by_group]
    cuts = np.r_[run_starts(group), mono.size]
    pid_f = prob.pid.astype(np.float64)
    for a, b in zip(cuts[:-1], cuts[1:]):
        o = mono[a:b]
        k, lvl = divmod(int(group[a]), len(inv_sigma2_levels))
        gtsam.utilities.insertProjectionFactors(
            graph, x0 + k, pid_f[o], np.ascontiguousarray(np.stack([prob.u[o], prob.v[o]])),
            noise_m[lvl], Km)
    st = np.flatnonzero(stereo)
    add, factor, meas = graph.add, gtsam.GenericStereoFactor3D, gtsam.StereoPoint2
    for x, p, u, v, r, lvl in zip((prob.kf[st] + x0).tolist(), prob.pid[st].tolist(),
                                  prob.u[st].tolist(), prob.v[st].tolist(),
                                  prob.ur[st].tolist(), prob.level[st].tolist()):
        add(factor(meas(u, r, v), noise_s[lvl], x, p, K))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    params.setRelativeErrorTol(relative_tol)
    if lambda_min > 0:
        params.setlambdaLowerBound(lambda_min)
    params.setDiagonalDamping(diagonal_damping)
    params.setlambdaInitial(lambda_initial)
    if ordering == "points_first":  # the Schur complement: points, then poses
        order = gtsam.Ordering()
        for p in prob.points.tolist():
            order.push_back(p)
        for k in sorted(prob.poses):
            order.push_back(x0 + k)
    elif ordering == "points_first_colamd":  # points, then the poses in COLAMD's order
        order = gtsam.Ordering()
        for p in prob.points.tolist():
            order.push_back(p)
        for k in _pose_colamd(prob):
            order.push_back(x0 + k)
    if ordering in ("points_first", "points_first_colamd"):
        params.setOrdering(order)
        # sequential elimination: with these orderings (a clique per point, then the poses)
        # it is ~12 % faster than multifrontal, same result (KITTI seq1_51's local BAs)
        params.setLinearSolverType("SEQUENTIAL_CHOLESKY")
        # (tried on 11 KITTI local BAs, 683-747 ms in all here: Gauss-Newton 726 ms, Dogleg
        # 2121, the EIGEN solvers not in this GTSAM's LM; tcmalloc or jemalloc preloaded: the
        # same; the points eliminated inside GTSAM's smart factors, the stereo pair as a
        # two-camera SmartProjectionRigFactor as the wrapper has no stereo one: 493 ms to
        # build them in Python, 781 to optimise, poses 6-11 mm away with no robust kernel)
    else:
        params.setOrderingType(ordering)
    try:
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        result = optimizer.optimize()
        if pose_prior is not None and _turned(prob, result) > pose_prior[2]:
            # a free keyframe turned further than a local correction does: the window is
            # weakly held along some direction (few points shared with fixed keyframes, far
            # monocular points). Solved again with a weak prior on the free poses at their
            # tracked values, negligible against the observations where they do fix the pose
            r, t = np.radians(pose_prior[0]), pose_prior[1]
            weak = gtsam.noiseModel.Diagonal.Sigmas(np.array([r, r, r, t, t, t]))
            for k, T in prob.poses.items():
                if k not in prob.fixed:
                    graph.add(gtsam.PriorFactorPose3(x0 + k, gtsam.Pose3(T), weak))
            optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
            result = optimizer.optimize()
            prob.held = True
    except RuntimeError:
        return None
    poses = {k: (T, result.atPose3(x0 + k).matrix()) for k, T in prob.poses.items()
             if k not in prob.fixed}
    prob.iterations = optimizer.iterations()
    xyz = gtsam.utilities.extractPoint3(result)  # in key order: prob.points is sorted
    # outlier observations, with the optimised values
    Pi = np.searchsorted(prob.points, prob.pid)
    outliers = []
    for k in prob.poses:
        o = np.flatnonzero(prob.kf == k)
        T = poses[k][1] if k in poses else prob.poses[k]
        chi2, st = reprojection_chi2(inv_pose(T), xyz[Pi[o]], np.stack([prob.u[o], prob.v[o]], 1),
                                     prob.ur[o], inv_sigma2_levels[prob.level[o]], cam)
        outliers.append(o[chi2 > np.where(st, CHI2_STEREO, CHI2_MONO)])
    return BAResult(poses, prob.points, xyz, np.concatenate(outliers))


def _pose_colamd(prob: BAProblem) -> list:
    """The problem's keyframe ids in a fill-reducing (COLAMD) order for the reduced camera
    system, the poses' system once the points are eliminated, where two poses are linked
    when they see a common point. GTSAM's constrained COLAMD (points first, the poses last)
    works that out from every factor of the whole graph, hundreds of thousands in a global
    BA. Corridor seed 9's (298 keyframes, 315k observations): its ordering took 0.9-1.1 s a
    round against 0.09 s here, and the whole solve 14.6-16.2 s against 12.4-13.0 (the same
    solution to 1e-7 m)."""
    import gtsam
    import scipy.sparse as sp
    from gtsam.symbol_shorthand import X
    ids = np.array(sorted(prob.poses))
    A = sp.csr_matrix((np.ones(prob.kf.size, np.float32),
                       (np.searchsorted(prob.points, prob.pid), np.searchsorted(ids, prob.kf))),
                      shape=(prob.points.size, ids.size))
    linked = sp.triu(A.T @ A, 1).tocoo()
    g = gtsam.SymbolicFactorGraph()
    for k in ids.tolist():
        g.push_factor(X(k))
    for i, j in zip(ids[linked.row].tolist(), ids[linked.col].tolist()):
        g.push_factor(X(i), X(j))
    order = gtsam.Ordering.Colamd(gtsam.VariableIndex(g))
    return [gtsam.Symbol(order.at(i)).index() for i in range(order.size())]


def ba_task(prob: BAProblem, cam, inv_sigma2_levels: np.ndarray, iterations: int = 8,
            pose_prior: tuple | None = None, relative_tol: float = 1e-5,
            lambda_min: float = 0.0, ordering: str = "points_first") -> dict:
    """:func:`solve_ba`'s arguments as arrays, for the helper process (:mod:`vslam.worker`)."""
    ids = sorted(prob.poses)
    return dict(pose_ids=np.array(ids, np.int64), pose_T=np.stack([prob.poses[k] for k in ids]),
                fixed=np.array(sorted(prob.fixed), np.int64), points=prob.points, xyz=prob.xyz,
                kf=prob.kf, pid=prob.pid, u=prob.u, v=prob.v, ur=prob.ur, level=prob.level,
                cam=np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height,
                              np.nan if cam.baseline is None else cam.baseline]),
                inv_sigma2=np.asarray(inv_sigma2_levels, np.float64),
                iterations=np.array(iterations), relative_tol=np.array(relative_tol),
                lambda_min=np.array(lambda_min), ordering=np.array(ordering),
                pose_prior=np.array(pose_prior if pose_prior is not None else [], np.float64))


def solve_ba_arrays(a: dict) -> dict:
    """:func:`solve_ba` on :func:`ba_task`'s arrays; the result as arrays (read back with
    :func:`ba_result`)."""
    from .camera import StereoCamera
    fx, fy, cx, cy, w, h, baseline = a["cam"].tolist()
    cam = StereoCamera(fx, fy, cx, cy, int(w), int(h),
                       None if np.isnan(baseline) else baseline)
    n = len(a["kf"])
    prob = BAProblem(poses={int(k): T for k, T in zip(a["pose_ids"], a["pose_T"])},
                     fixed=set(a["fixed"].tolist()), points=a["points"], xyz=a["xyz"],
                     kf=a["kf"], feat=np.zeros(n, np.int64), pid=a["pid"], u=a["u"], v=a["v"],
                     ur=a["ur"], level=a["level"])
    pp = a["pose_prior"]
    res = solve_ba(prob, cam, a["inv_sigma2"], int(a["iterations"]),
                   tuple(pp.tolist()) if len(pp) else None, float(a["relative_tol"]),
                   float(a["lambda_min"]), str(a["ordering"]))
    if res is None:
        return dict(ok=np.array(False))
    ids = sorted(res.poses)
    return dict(ok=np.array(True), moved=np.array(ids, np.int64),
                T_old=np.array([res.poses[k][0] for k in ids]).reshape(-1, 4, 4),
                T_new=np.array([res.poses[k][1] for k in ids]).reshape(-1, 4, 4),
                points=res.points, xyz=res.xyz, outliers=res.outliers.astype(np.int64),
                iterations=np.array(prob.iterations), held=np.array(prob.held))


def ba_result(prob: BAProblem, a: dict) -> BAResult | None:
    """:func:`solve_ba_arrays`'s reply as the :class:`BAResult` of ``prob`` (whose
    ``iterations`` and ``held`` it sets, as :func:`solve_ba` does)."""
    if not bool(a["ok"]):
        return None
    prob.iterations, prob.held = int(a["iterations"]), bool(a["held"])
    poses = {int(k): (T0, T1) for k, T0, T1 in zip(a["moved"], a["T_old"], a["T_new"])}
    return BAResult(poses, a["points"], a["xyz"], a["outliers"])


def _turned(prob: BAProblem, result) -> float:
    """The largest rotation (degrees) of a free keyframe between ``prob`` and a GTSAM result."""
    from gtsam.symbol_shorthand import X
    R = [T[:3, :3].T @ result.atPose3(X(k)).rotation().matrix()
         for k, T in prob.poses.items() if k not in prob.fixed]
    return float(np.degrees(rotation_angle(np.stack(R))).max()) if R else 0.0


def apply_ba(prob: BAProblem, res: BAResult, mp, keyframes) -> int:
    """Write a solved BA back into the map. Points culled meanwhile stay culled; observations
    changed meanwhile are left alone. Returns the number of outlier observations removed."""
    for k, (_, T) in res.poses.items():
        keyframes[k].T_wc = T
    alive = mp.alive[res.points]
    mp.xyz[res.points[alive]] = res.xyz[alive]
    for k, (T_old, T_new) in res.poses.items():  # lone points move with their keyframe
        p = prob.single_pid[prob.single_kf == k]
        if p.size:
            D = T_new @ inv_pose(T_old)
            mp.xyz[p] = mp.xyz[p] @ D[:3, :3].T + D[:3, 3]
    removed = 0
    for i in res.outliers.tolist():
        kf, j, p = keyframes[int(prob.kf[i])], int(prob.feat[i]), int(prob.pid[i])
        if kf.point_ids[j] == p:
            kf.point_ids[j] = -1
            mp.n_obs[p] -= 1
            removed += 1
    return removed


def local_bundle_adjustment(kfs, fixed_ids: set, mp, cam, inv_sigma2_levels: np.ndarray,
                            iterations: int = 8, points: np.ndarray | None = None) -> int:
    """Jointly refine the poses of ``kfs`` (those in ``fixed_ids`` held fixed) and the map points
    they observe (or only ``points``), synchronously. Returns the number of outlier observations
    removed."""
    prob = ba_problem(kfs, fixed_ids, mp, points)
    if prob is None:
        return 0
    res = solve_ba(prob, cam, inv_sigma2_levels, iterations)
    if res is None:
        return 0
    return apply_ba(prob, res, mp, {kf.id: kf for kf in kfs})


# ---------------------------------------------------------------------------------------------
# pose graphs
_SWAP = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])


def _pg_factors(g, prior_on, diagonal=False):
    """GTSAM between factors of a pose graph (g2o information → GTSAM tangent order) and a
    prior on the anchor vertices. ``diagonal``: keep only the information's diagonal (LAGO
    accepts nothing else)."""
    import gtsam
    graph = gtsam.NonlinearFactorGraph()
    if g.dim == 2:
        for i, j, Z, info in g.edges:
            noise = (gtsam.noiseModel.Diagonal.Precisions(np.diag(info)) if diagonal
                     else gtsam.noiseModel.Gaussian.Information(info))
            graph.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(Z[0, 2], Z[1, 2],
                                                                 np.arctan2(Z[1, 0], Z[0, 0])),
                                               noise))
        for k in prior_on:
            graph.add(gtsam.PriorFactorPose2(k, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    else:
        for i, j, Z, info in g.edges:  # g2o: (t, r); GTSAM Pose3 tangent: (r, t)
            graph.add(gtsam.BetweenFactorPose3(i, j, gtsam.Pose3(Z), gtsam.noiseModel.Gaussian
                                               .Information(_SWAP @ info @ _SWAP.T)))
        for k in prior_on:
            graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    return graph


def _to_values(g, poses):
    import gtsam
    v = gtsam.Values()
    for k in g.ids:
        T = poses[k]
        if g.dim == 2:
            v.insert(k, gtsam.Pose2(T[0, 2], T[1, 2], np.arctan2(T[1, 0], T[0, 0])))
        else:
            v.insert(k, gtsam.Pose3(T))
    return v


def _from_values(g, values):
    if g.dim == 2:
        return {k: values.atPose2(k).matrix() for k in g.ids}
    return {k: values.atPose3(k).matrix() for k in g.ids}


def chordal_initialization(g, anchor) -> dict:
    """Rotations by chordal relaxation then translations by linear least squares: GTSAM's
    InitializePose3 (3D) or LAGO (2D, on the information matrices' diagonals), anchored at
    ``anchor`` = identity."""
    import gtsam
    graph = _pg_factors(g, [anchor], diagonal=True)
    values = (gtsam.lago.initialize(graph) if g.dim == 2
              else gtsam.InitializePose3.initialize(graph))
    return _from_values(g, values)


def optimize_pose_graph(g, initial: dict, anchor, max_iterations: int = 100,
                        relative_tol: float = 1e-7) -> tuple[dict, dict]:
    """Levenberg–Marquardt on the pose graph from ``initial``; the anchor vertex is held at its
    initial pose. Returns (poses, info with the final GTSAM error and iterations)."""
    import gtsam
    graph = _pg_factors(g, [])
    T0 = initial[anchor]
    noise = gtsam.noiseModel.Isotropic.Sigma(3 if g.dim == 2 else 6, 1e-6)
    if g.dim == 2:
        graph.add(gtsam.PriorFactorPose2(anchor, gtsam.Pose2(T0[0, 2], T0[1, 2],
                                                             np.arctan2(T0[1, 0], T0[0, 0])), noise))
    else:
        graph.add(gtsam.PriorFactorPose3(anchor, gtsam.Pose3(T0), noise))
    values = _to_values(g, initial)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(relative_tol)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    err0 = graph.error(values)
    result = opt.optimize()
    return _from_values(g, result), dict(initial_error=float(err0),
                                         final_error=float(graph.error(result)),
                                         iterations=int(opt.iterations()))


def solve_pose_graph(a: dict) -> dict:
    """All keyframes (``poses``), the ``edges`` measured from them (odometry where ``odom``,
    else covisibility, twice the odometry sigmas), loop edges ``loops_ij`` measured
    (``loops_Z``); keyframe 0 fixed; Levenberg–Marquardt. Returns the optimised ``poses``
    (none when the solve failed) and the ``seconds`` it took. Arrays in, arrays out: it runs
    in the helper process (:mod:`vslam.worker`)."""
    import gtsam
    t0 = time.perf_counter()
    P = a["poses"]
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    for k, T in enumerate(P):
        v.insert(k, gtsam.Pose3(T))
    sigma_m, sigma_deg = (float(x) for x in a["sigmas"])
    sig = np.r_[[np.radians(sigma_deg)] * 3, [sigma_m] * 3]
    odom = gtsam.noiseModel.Diagonal.Sigmas(sig)
    covis = gtsam.noiseModel.Diagonal.Sigmas(sig * 2)
    loop = gtsam.noiseModel.Diagonal.Sigmas(sig)  # verified: no robust kernel (it would
    # down-weight exactly the large corrections a loop exists to make)
    E = a["edges"]
    rel = rigid(inv_pose(P[E[:, 0]]) @ P[E[:, 1]])  # measured from the poses given
    for (i, j), Z, is_odom in zip(E.tolist(), rel, a["odom"].tolist()):
        g.add(gtsam.BetweenFactorPose3(i, j, gtsam.Pose3(Z), odom if is_odom else covis))
    for (i, j), Z in zip(a["loops_ij"].tolist(), a["loops_Z"]):
        g.add(gtsam.BetweenFactorPose3(i, j, gtsam.Pose3(Z), loop))
    g.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(P[0]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    try:
        res = gtsam.LevenbergMarquardtOptimizer(g, v, params).optimize()
        out = np.stack([res.atPose3(k).matrix() for k in range(len(P))])
    except RuntimeError:
        out = np.zeros((0, 4, 4))
    return dict(poses=out, seconds=np.array(time.perf_counter() - t0))
