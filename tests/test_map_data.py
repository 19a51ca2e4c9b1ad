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
