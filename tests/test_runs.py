import numpy as np

from vslam.runs import rank_in_runs, run_starts


def test_runs_against_a_loop():
    rng = np.random.default_rng(3)
    for size in (0, 1, 2, 50):
        v = np.sort(rng.integers(0, 6, size))
        starts, ranks, lengths = [], [], []
        for i, x in enumerate(v):
            if i == 0 or x != v[i - 1]:
                starts.append(i)
            ranks.append(i - starts[-1])
        for i, x in enumerate(v):
            lengths.append(int((v == x).sum()))
        assert run_starts(v).tolist() == starts
        rank, n = rank_in_runs(v)
        assert rank.tolist() == ranks and n.tolist() == lengths
