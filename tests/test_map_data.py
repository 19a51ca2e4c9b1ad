"""The map's plain data (vslam.map)."""
import numpy as np

from vslam.map import KeyFrame, Map


def _keyframe(i, point_ids):
    n = len(point_ids)
    return KeyFrame(i, i, float(i), np.eye(4), np.zeros((n, 2), np.float32), np.zeros(n, np.int32),
                    np.zeros((n, 32), np.uint8), np.full(n, -1.0, np.float32),
                    np.zeros(n, np.float32), np.asarray(point_ids, np.int64))


def test_points_of_lists_the_live_points_seen_once_each_in_id_order():
    rng = np.random.default_rng(3)
    mp = Map(capacity=16)  # (grown while adding)
    mp.add_points(rng.normal(size=(300, 3)), np.zeros((300, 32), np.uint8), 0)
    dead = rng.choice(300, 40, replace=False)
    mp.remove_points(dead)
    kfs = [_keyframe(i, np.where(rng.random(200) < 0.3, -1, rng.integers(0, 300, 200)))
           for i in range(5)]  # shared points, repeats and features without a point
    got = mp.points_of(kfs[1:4])
    seen = np.concatenate([k.point_ids for k in kfs[1:4]])
    want = np.array(sorted(set(seen[seen >= 0].tolist()) - set(dead.tolist())))
    assert got.dtype.kind == "i" and np.array_equal(got, want)
    assert not np.isin(got, dead).any() and len(want) > 100
    assert mp.points_of([]).size == 0


def test_thin_observations_keeps_an_even_spread_per_point():
    """Points with more observations than the cap keep exactly the cap, spread over their
    observers in keyframe order (the last of them among them); the others keep all."""
    from vslam.optimize import BAProblem, thin_observations
    rng = np.random.default_rng(3)
    counts = {10: 3, 11: 30, 12: 31, 13: 112}  # point id -> observations
    pid = np.concatenate([np.full(n, p) for p, n in counts.items()])
    kf = np.concatenate([rng.permutation(200)[:n] for n in counts.values()])
    shuffle = rng.permutation(pid.size)
    pid, kf = pid[shuffle], kf[shuffle]
    z = np.zeros(pid.size)
    prob = BAProblem(poses={k: np.eye(4) for k in np.unique(kf).tolist()}, fixed={int(kf.min())},
                     points=np.array(sorted(counts)), xyz=np.zeros((len(counts), 3)), kf=kf,
                     feat=np.arange(pid.size), pid=pid, u=z, v=z, ur=z - 1, level=z.astype(int))
    out = thin_observations(prob, 30)
    for p, n in counts.items():
        seen = np.sort(prob.kf[prob.pid == p])
        kept = np.sort(out.kf[out.pid == p])
        assert kept.size == min(n, 30), p
        assert set(kept) <= set(seen)
        if n > 30:  # even: no gap between kept observers much over n / 30
            assert kept[-1] == seen[-1]
            gaps = np.diff(np.searchsorted(seen, kept))
            assert gaps.max() <= -(-n // 30) + 1
    assert thin_observations(prob, 200) is prob  # nothing over the cap: the problem itself
