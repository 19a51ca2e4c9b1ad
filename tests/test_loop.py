"""Place recognition and loop closing: a revisit is found and corrects drift; a hall of
identical bays driven one way gets no loop (and would, without the guards)."""
import json
from pathlib import Path

import numpy as np

from vslam.geometry import inv_pose, rotation_angle
from vslam.io import open_sequence

DATA = Path(__file__).parent / "data"


def test_place_index_prefers_the_same_place():
    """Descriptors of a keyframe seen again (with some features lost and noise) score highest
    among 30 random keyframes; the vocabulary round-trips through plain arrays."""
    from vslam.place import PlaceIndex, Vocabulary
    rng = np.random.default_rng(0)
    kfs = [rng.integers(0, 256, (400, 32), dtype=np.uint8) for _ in range(30)]
    idx = PlaceIndex(min_train=8)
    for i, d in enumerate(kfs):
        idx.add(i, d)
    again = kfs[17][rng.permutation(400)[:250]].copy()
    flip = rng.integers(0, 32, (250, 2))  # a few bits changed per descriptor
    again[np.arange(250), flip[:, 0]] ^= np.uint8(1 << 3)
    s = idx.score_all(again)
    assert max(s, key=s.get) == 17 and s[17] > 2 * sorted(s.values())[-2]
    voc = Vocabulary.from_arrays(idx.voc.to_arrays())
    assert (voc.words(again) == idx.voc.words(again)).all()


def test_vocabulary_kernels_match_numpy():
    """The numba k-majority step and tree descent give what numpy's unpack/argmin/majority
    and a per-level argmin give (first of equal distances in both)."""
    from vslam.features import hamming
    from vslam.place import Vocabulary, _k_majority
    rng = np.random.default_rng(2)
    base = rng.integers(0, 256, (12, 32), dtype=np.uint8)
    d = base[rng.integers(0, 12, 900)] ^ (rng.random((900, 32)) < 0.15).astype(np.uint8)
    d[::7] = d[3]  # exact duplicates: ties in the assignment
    seeds = d[rng.choice(900, 8, replace=False)]
    C = seeds.copy()
    bits = np.unpackbits(d, axis=1).astype(int)
    for _ in range(3):
        a = hamming(d[:, None], C[None]).argmin(1)
        count = np.bincount(a, minlength=8)
        ones = np.stack([bits[a == c].sum(0) for c in range(8)])
        C = np.where(count[:, None] > 0, np.packbits(2 * ones > count[:, None], axis=1), C)
    C_nb, a_nb = _k_majority(d, seeds, 3)
    assert (C_nb == C).all() and (a_nb == hamming(d[:, None], C[None]).argmin(1)).all()
    voc = Vocabulary.train(d, k=6, levels=3)
    node = np.zeros(len(d), int)
    for _ in range(voc.levels + 1):
        ch = voc.children[node]
        dist = np.where(ch >= 0, hamming(d[:, None], voc.centres[np.maximum(ch, 0)]), 1 << 20)
        node = np.where((ch >= 0).any(1), ch[np.arange(len(d)), dist.argmin(1)], node)
    assert (voc.words(d) == voc.word_of[node]).all() and voc.n_words > 36


def _gt_error(seq, loop):
    G = seq.ground_truth().poses
    T_gt = inv_pose(G[loop["match_frame"]]) @ G[loop["query_frame"]]
    E = inv_pose(T_gt) @ np.array(loop["T_match_query"])
    return np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle(E[:3, :3]))


def test_loop_closed_on_the_second_lap(two_laps, tmp_path):
    """Two laps of the living room (the second 0.5 m to the side, other light, moved chairs):
    loops are found on lap 2 against lap 1, none is false (each measured relative pose within
    0.3 m and 5° of ground truth — bench_loops' definition; the worst measured here is 0.12 m /
    2.6°, at 320×240 and 10 cm per frame), and the trajectory's ATE after closing is well below
    the no-loop drift (0.200 m measured on this sequence without loop closing; 0.044 m with).
    Results do not depend on thread timing (background vocabulary training, verification and
    pose graphs land at fixed keyframes and frames)."""
    from vslam.slam import run_map
    seq = open_sequence(two_laps)
    s = run_map(seq, tmp_path / "m", progress=False)
    loops = json.loads((tmp_path / "m" / "stats.json").read_text())["loops"]
    laps = seq.laps
    assert len(loops) >= 1
    for lp in loops:
        assert laps[lp["query_frame"]] == 1 and laps[lp["match_frame"]] == 0
        dm, ddeg = _gt_error(seq, lp)
        assert dm < 0.3 and ddeg < 5.0
    assert s["metrics"]["ate_se3"]["rmse"] < 0.10


def test_no_loop_in_a_hall_of_identical_bays(tmp_path):
    """Four identical bays driven one way: every loop would be false. With the defaults none is
    accepted; with consistency and the drift test switched off (and a map built so that the
    candidate reaches verification) the run does close a false loop, one bay off — so the world
    really tempts, and the guards are what stop it."""
    from vslam.loop import LoopParams
    from vslam.slam import run_map
    from vslam.synth import SynthOptions, render_sequence
    from vslam.tracking import TrackerParams
    seq_dir = tmp_path / "bays"
    render_sequence(seq_dir, SynthOptions(world=str(DATA / "identical_bays.yaml"), width=320,
                                          height=240, laps=1, fps=10, speed=1.0, max_frames=100,
                                          seed=3), progress=False)
    seq = open_sequence(seq_dir)
    eager = dict(min_age_s=2.0, min_kf_gap=5)  # give the detector every chance
    s = run_map(seq, tmp_path / "a", TrackerParams(loop=LoopParams(**eager)), progress=False)
    assert s["loops"] == 0
    # the control pair: one map-building recipe that lets the false loop through to
    # verification (no low-threshold pass for bare frames, no two-view points, the loose
    # stereo ratio of earlier versions, every point in local BA, and looser geometric
    # checks), guarded then unguarded
    pinned = dict(fast_threshold_min=0, triangulate=False, stereo_ratio=1.0,
                  ba_min_parallax_deg=0.0)
    loose = dict(eager, min_matches=20, min_inliers=30, min_cells=4)
    s = run_map(seq, tmp_path / "b", TrackerParams(**pinned, loop=LoopParams(**loose)),
                progress=False)
    assert s["loops"] == 0
    unguarded = LoopParams(**loose, consistency=1, drift_m=100.0, drift_per_m=1.0,
                           drift_deg=180.0)
    s = run_map(seq, tmp_path / "c", TrackerParams(**pinned, loop=unguarded), progress=False)
    loops = json.loads((tmp_path / "c" / "stats.json").read_text())["loops"]
    assert len(loops) >= 1 and max(_gt_error(seq, lp)[0] for lp in loops) > 1.0


def test_drift_test_measures_a_correction_where_the_keyframe_is():
    """The drift test and the agreement of corrections look at how a correction moves and
    turns the query keyframe, not at the translation of the world-frame transform, which
    depends on where the origin is: a 2° turn about a keyframe 15 m from the origin read
    0.52 m (the drift test then refused every loop of a corridor's second lap after its
    first turn: 2 laps, ATE 0.52 m with 21 loops; 0.058 m with 67 once measured here)."""
    from scipy.spatial.transform import Rotation

    from vslam.geometry import make_pose
    from vslam.loop import LoopParams, _agrees, _correction_at
    kf = make_pose(Rotation.from_euler("y", 30, degrees=True).as_matrix(), [15.0, 0.0, 2.0])
    R = Rotation.from_euler("y", 2, degrees=True).as_matrix()
    c = kf[:3, 3]
    turn_here = make_pose(R, c - R @ c)  # a 2° turn about the keyframe itself
    assert np.linalg.norm(turn_here[:3, 3]) > 0.5
    m, deg = _correction_at(turn_here, kf)
    assert m < 1e-9 and abs(deg - 2.0) < 1e-9
    shift = make_pose(np.eye(3), [0.0, 0.1, 0.0])  # a plain 0.1 m shift reads 0.1 m
    assert np.allclose(_correction_at(shift, kf), (0.1, 0.0))
    # two corrections that put the keyframe 5 cm and 1° apart agree (0.15 m, 3°), though
    # their world-frame transforms differ by more than 0.15 m
    other = make_pose(Rotation.from_euler("y", 3, degrees=True).as_matrix(), np.zeros(3))
    other[:3, 3] = c + [0.05, 0, 0] - other[:3, :3] @ c
    assert np.linalg.norm((inv_pose(turn_here) @ other)[:3, 3]) > 0.15
    assert _agrees(LoopParams(), turn_here @ kf, other @ kf)


def test_drift_allowance_counts_the_path_between_the_two_places_through_ties():
    """The drift a loop may correct grows with the odometry path between C and Q, where a loop
    closed earlier joins its two keyframes. A loop tied half way round a lap does not tie the
    lap's end to its start (a one-lap corridor: its end-of-lap loop, 0.82 m and 6° to put
    right, was refused as drift because only 3 m had run since that tie; ATE 0.239 m with it
    refused, 0.020 m with it closed); a tie next to C does."""
    from vslam.loop import LoopParams, path_between
    path = [0.25 * k for k in range(170)]  # keyframes 0.25 m apart: a 42 m lap
    assert path_between(path, [], 0, 166) == path[166]
    mid = [(156, 115)]  # a place passed twice within the lap (28.75 m and 39 m along it)
    d = path_between(path, mid, 0, 166)
    assert d == path[115] + path[166] - path[156]  # 28.75 + 2.5 m: back through the tie
    p = LoopParams()
    assert 0.82 < p.drift_m + p.drift_per_m * d and 6.0 < p.drift_deg + p.drift_deg_per_m * d
    # what the old rule allowed (only the path since the tie's query): too little
    old = path[166] - path[156]
    assert 0.82 > p.drift_m + p.drift_per_m * old
    # a tie next to C does shorten it: Q is then as good as 3 m from C
    assert path_between(path, [(160, 2)], 0, 166) == path[2] + path[166] - path[160]
    # ties chain: C -> 10 ~ 100 -> 120 ~ 150 -> Q
    assert np.isclose(path_between(path, [(100, 10), (150, 120)], 8, 160),
                      0.5 + 5.0 + 2.5)
    assert path_between(path, mid, 20, 20) == 0.0


def test_loop_candidate_is_refitted_to_its_own_points():
    """Verification places the query on the old place's points, and measures the loop against
    the candidate keyframe refitted to its own observations of those points (they may have
    moved since it saw them: an earlier correction moves points with their reference keyframes).
    The refit recovers the pose the observations say whatever the stored pose; a stored pose
    within the tolerance (1° off here) is measured against, one 3° off is refused."""
    from scipy.spatial.transform import Rotation

    from vslam.camera import StereoCamera
    from vslam.geometry import make_pose
    from vslam.loop import LoopCloser, _refit
    from vslam.map import KeyFrame, Map
    from vslam.tracking import Tracker, TrackerParams
    rng = np.random.default_rng(4)
    cam = StereoCamera(400, 400, 320, 240, 640, 480, baseline=0.12)
    Pw = rng.uniform([-3, -1.5, 2], [3, 1.5, 9], (300, 3))
    T_true = make_pose(Rotation.from_rotvec([0.02, 0.1, 0.0]).as_matrix(), [0.3, 0.0, 0.5])
    Pc = Pw @ inv_pose(T_true)[:3, :3].T + inv_pose(T_true)[:3, 3]
    u, v = cam.fx * Pc[:, 0] / Pc[:, 2] + cam.cx, cam.fy * Pc[:, 1] / Pc[:, 2] + cam.cy
    ur = u - cam.bf / Pc[:, 2]
    noise = rng.normal(0, 0.5, (300, 3))
    t = Tracker(cam, TrackerParams(loop_closing=False))
    t.map = mp = Map()
    ids = mp.add_points(Pw, np.zeros((300, 32), np.uint8), 0)
    lc = LoopCloser(t, background=False)
    for deg, usable in ((0.0, True), (1.0, True), (3.0, False)):
        turned = make_pose(Rotation.from_rotvec([0, np.radians(deg), 0]).as_matrix(), [0, 0, 0])
        kf = KeyFrame(0, 0, 0.0, T_true @ turned, np.c_[u, v].astype(np.float32) + noise[:, :2],
                      np.zeros(300, np.int32), np.zeros((300, 32), np.uint8),
                      (ur + noise[:, 2]).astype(np.float32), (cam.bf / Pc[:, 2]).astype(np.float32),
                      ids.copy())
        T_c = _refit(lc.t, lc.p, kf)
        E = inv_pose(T_true) @ T_c
        assert np.linalg.norm(E[:3, 3]) < 0.02 and np.degrees(rotation_angle(E[:3, :3])) < 0.2
        assert lc._agrees(kf.T_wc, T_c, lc.p.self_m, lc.p.self_deg) == usable


def test_background_correction_lands_later_and_moves_newer_keyframes():
    """A loop's pose graph is solved in the background and applied ``apply_after_frames``
    frames later (the same frame in every run), with the query's fusion. Keyframes and points
    made after the graph was snapshotted move with its last keyframe, and the last tracked
    pose with the newest keyframe, so nothing is left in the drifted frame."""
    from concurrent.futures import Future

    from vslam.camera import StereoCamera
    from vslam.geometry import make_pose
    from vslam.loop import LoopCloser, LoopParams
    from vslam.map import KeyFrame, Map
    from vslam.tracking import Tracker, TrackerParams
    cam = StereoCamera(400, 400, 320, 240, 640, 480, baseline=0.12)
    t = Tracker(cam, TrackerParams(loop_closing=False))
    t.map = mp = Map()
    for k in range(3):
        T = make_pose(np.eye(3), [k * 1.0, 0, 0])
        ids = mp.add_points(np.array([[k * 1.0, 0.0, 3.0]]), np.zeros((1, 32), np.uint8), k)
        mp.add_keyframe(KeyFrame(k, 10 * k, float(k), T, np.zeros((1, 2), np.float32),
                                 np.zeros(1, np.int32), np.zeros((1, 32), np.uint8),
                                 np.full(1, -1, np.float32), np.zeros(1, np.float32), ids))
    t.T_last = make_pose(np.eye(3), [2.5, 0, 0])  # a frame tracked after keyframe 2
    lc = LoopCloser(t, LoopParams(apply_after_frames=3), background=False)
    # the graph was snapshotted with keyframes 0-1 only; its solution moves keyframe 1 by +y
    snap = dict(poses=np.stack([mp.keyframes[k].T_wc.copy() for k in range(2)]))
    new = snap["poses"].copy()
    new[1, 1, 3] += 0.5
    fut = Future()
    fut.set_result(dict(poses=new, seconds=np.array(0.01)))
    lc._pending = dict(snap=snap, kf=mp.keyframes[1], cand=mp.keyframes[0],
                       assoc=np.full(1, -1), frames=3, future=fut)
    lc.poll()
    lc.poll()
    assert lc._pending is not None and mp.keyframes[2].T_wc[1, 3] == 0.0  # not yet
    lc.poll()
    assert lc._pending is None
    assert [mp.keyframes[k].T_wc[1, 3] for k in range(3)] == [0.0, 0.5, 0.5]
    assert np.allclose(mp.xyz[:3, 1], [0.0, 0.5, 0.5])  # points follow their keyframes
    assert np.allclose(t.T_last[:3, 3], [2.5, 0.5, 0.0])
    assert lc.pgo_seconds == 0.01
    # a solve not done at its frame: tracking goes on, and it lands at the first frame done
    snap2 = dict(poses=np.stack([mp.keyframes[k].T_wc.copy() for k in range(2)]))
    lc._pending = dict(snap=snap2, kf=mp.keyframes[1], cand=mp.keyframes[0],
                       assoc=np.full(1, -1), frames=1, future=Future())
    for _ in range(3):
        lc.poll()
        assert lc._pending is not None and mp.keyframes[2].T_wc[1, 3] == 0.5
    new2 = snap2["poses"].copy()
    new2[1, 1, 3] += 0.25
    lc._pending["future"].set_result(dict(poses=new2, seconds=np.array(0.5)))
    lc.poll()
    assert lc._pending is None and np.isclose(mp.keyframes[2].T_wc[1, 3], 0.75)


def test_vocabulary_trained_in_the_background_is_adopted_at_a_fixed_keyframe():
    """The first vocabulary starts training at keyframe 8 in the loop closer's thread and is
    adopted when the 17th keyframe arrives (8 keyframes later), not when the thread happens to
    finish: the same place index at the same keyframe in every run, and no wait at the next
    keyframe for a training still running."""
    import time
    from concurrent.futures import ThreadPoolExecutor

    from vslam.place import PlaceIndex
    rng = np.random.default_rng(1)
    with ThreadPoolExecutor(1) as pool:
        idx = PlaceIndex(min_train=8, pool=pool)
        for i in range(16):
            idx.add(i, rng.integers(0, 256, (300, 32), dtype=np.uint8))
            if i == 8:
                time.sleep(0.5)  # the training has long finished by now
            assert idx.voc is None, i
        idx.add(16, rng.integers(0, 256, (300, 32), dtype=np.uint8))
        assert idx.voc is not None and len(idx.score_all(idx.kf_desc[3])) > 0


def test_background_training_indexes_the_keyframes_that_came_meanwhile():
    """The keyframes added while the vocabulary trains are indexed by the training thread too
    (those that have come when it is done), not all at once by the tracking thread when it is
    adopted; every keyframe's vector is the one the adopted vocabulary gives it."""
    import time
    from concurrent.futures import ThreadPoolExecutor

    from vslam.place import PlaceIndex
    rng = np.random.default_rng(2)
    descs = [rng.integers(0, 256, (300, 32), dtype=np.uint8) for _ in range(20)]
    with ThreadPoolExecutor(1) as pool:
        idx = PlaceIndex(min_train=8, pool=pool)
        for i, d in enumerate(descs[:16]):
            idx.add(i, d)
        time.sleep(0.5)  # training is done, with keyframes 8-15 come meanwhile
        calls = []
        vector = idx.vector
        idx.vector = lambda d: calls.append(1) or vector(d)
        for i, d in enumerate(descs[16:], 16):
            idx.add(i, d)
        assert idx.voc is not None
        assert len(calls) == 4  # the four keyframes added after adoption, nothing more
        for (w, v), d in zip(idx._vec, descs):
            w2, v2 = vector(d)
            assert np.array_equal(w, w2) and np.allclose(v, v2, rtol=0, atol=1e-15)
        assert len(idx.score_all(descs[12])) > 0


def _revisit_scene():
    """A map of 300 points seen by keyframe 0 (the old place) and a later keyframe 1 that sees
    them again from 0.4 m and 6° away, its stored pose 0.1 m off (drift); each point's
    descriptor is its own, so matching by descriptor is unambiguous."""
    from scipy.spatial.transform import Rotation

    from vslam.camera import StereoCamera
    from vslam.geometry import make_pose
    from vslam.map import KeyFrame, Map
    from vslam.tracking import Tracker, TrackerParams
    rng = np.random.default_rng(7)
    cam = StereoCamera(400, 400, 320, 240, 640, 480, baseline=0.12)
    Pw = rng.uniform([-3, -1.5, 4], [3, 1.5, 9], (300, 3))
    desc = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    t = Tracker(cam, TrackerParams(loop_closing=False))
    t.map = mp = Map()
    ids = mp.add_points(Pw, desc, 0)
    poses = [np.eye(4), make_pose(Rotation.from_rotvec([0, np.radians(6), 0]).as_matrix(),
                                  [0.4, 0.0, 0.2])]
    for k, T in enumerate(poses):
        Tcw = inv_pose(T)
        Pc = Pw @ Tcw[:3, :3].T + Tcw[:3, 3]
        uv = cam.fx * Pc[:, :2] / Pc[:, 2:] + [cam.cx, cam.cy]
        ur = uv[:, 0] - cam.bf / Pc[:, 2]
        stored = T.copy()
        stored[0, 3] += 0.1 * k
        mp.add_keyframe(KeyFrame(k, 100 * k, 60.0 * k, stored,
                                 (uv + rng.normal(0, 0.3, uv.shape)).astype(np.float32),
                                 np.zeros(300, np.int32), desc.copy(), ur.astype(np.float32),
                                 Pc[:, 2].astype(np.float32),
                                 ids.copy() if k == 0 else np.full(300, -1)))
    return t, mp, poses


def test_loop_verified_on_a_copy_and_taken_at_a_fixed_frame():
    """Verification runs in the background on copies of what it reads, so tracking may move
    the map meanwhile: a loop found after the points were moved by 1 m still measures the true
    relative pose. Its outcome is taken ``verify_after_frames`` frames later (not when the
    thread finishes), and only then is the loop accepted and its correction started."""
    from vslam.loop import LoopCloser, LoopParams, _detect
    t, mp, poses = _revisit_scene()
    p = LoopParams(min_kf_gap=1, min_age_s=0.0, consistency=1, verify_after_frames=3)
    lc = LoopCloser(t, p, background=False)
    lc._candidates = lambda kf: [mp.keyframes[0]] if kf.id == 1 else []
    lc._path = [0.0, 0.4]
    job = lc._prepare(mp.keyframes[1])
    xyz = mp.xyz[:300].copy()
    mp.xyz[:300] += 1.0  # tracking moves the map while the copy is verified
    out = _detect(job)
    mp.xyz[:300] = xyz
    E = inv_pose(inv_pose(poses[0]) @ poses[1]) @ out["found"][1]
    assert np.linalg.norm(E[:3, 3]) < 0.02 and np.degrees(rotation_angle(E[:3, :3])) < 0.3

    lc = LoopCloser(t, p)  # background threads
    lc._candidates = lambda kf: [mp.keyframes[0]] if kf.id == 1 else []
    lc.on_keyframe(mp.keyframes[0])
    lc.on_keyframe(mp.keyframes[1])
    lc._queue[-1]["future"].result()  # long finished...
    for _ in range(2):
        lc.poll()
        assert not lc.loops  # ... but not taken before its frame
    lc.poll()
    assert len(lc.loops) == 1 and lc._pending is not None
    assert abs(lc.loops[0].correction_m - 0.1) < 0.02  # it undoes the 0.1 m drift
    lc.finish()
    assert lc._pending is None and not lc._queue
    # a verification still running at its frame: tracking goes on, it is taken once done
    from concurrent.futures import Future
    lc._queue.append(dict(job=lc._prepare(mp.keyframes[1]), future=Future(), frames=1))
    for _ in range(3):
        lc.poll()
        assert len(lc._queue) == 1 and len(lc.loops) == 1
    lc._queue[0]["future"].set_result(_detect(lc._queue[0]["job"]))
    lc.poll()
    assert not lc._queue and len(lc.loops) == 2
    lc.finish()


def test_pose_graph_solved_in_a_helper_process_as_here():
    """GTSAM holds the GIL while it solves, so a loop's pose graph goes to a helper process:
    the main thread runs on meanwhile (its longest gap well under the solve's time), and the
    answer is the one solved here."""
    import time

    from vslam.geometry import make_pose
    from vslam.optimize import solve_pose_graph
    from vslam.worker import SolverProcess
    rng = np.random.default_rng(0)
    n = 5000  # a drifted circle of keyframes, closed by one loop edge
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    from scipy.spatial.transform import Rotation
    poses = np.stack([make_pose(Rotation.from_euler("zx", [a, 0.0004 * k]).as_matrix(),
                                [10 * np.cos(a), 10 * np.sin(a) + 0.002 * k, 0])
                      for k, a in enumerate(th)])
    edges = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    truth_last = make_pose(Rotation.from_euler("z", th[-1]).as_matrix(),
                           [10 * np.cos(th[-1]), 10 * np.sin(th[-1]), 0])
    Z = np.linalg.inv(truth_last) @ poses[0]  # the loop: from n-1 to 0, without the drift
    Z[:3, 3] += rng.normal(0, 0.001, 3)
    a = dict(poses=poses, edges=edges, odom=np.ones(n - 1, bool), loops_ij=np.array([[n - 1, 0]]),
             loops_Z=Z[None], sigmas=np.array([0.02, 0.5]))
    here = solve_pose_graph(a)
    proc = SolverProcess()
    try:
        gaps, last = [], time.perf_counter()
        fut = proc.submit("pose_graph", a)
        while not fut.done():  # the main thread is never stopped for long
            time.sleep(0.002)
            now = time.perf_counter()
            gaps.append(now - last)
            last = now
        there = fut.result()
        assert proc.fallbacks == 0
    finally:
        proc.close()
    # in a thread, the main thread's longest gap would be the whole solve
    assert float(there["seconds"]) > 0.15  # (a solve long enough to tell)
    assert max(gaps) < 0.5 * float(there["seconds"])
    assert np.array_equal(here["poses"], there["poses"])
    assert np.linalg.norm(there["poses"][-1][:3, 3] - poses[-1][:3, 3]) > 1.0  # it moved
