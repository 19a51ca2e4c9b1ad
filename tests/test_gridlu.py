"""Nested-dissection multifrontal LU on pixel grids (vslam.gridlu) against scipy's sparse solver."""
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from vslam.gridlu import GridLU, dissect


def grid_mmatrix(mask, rng, weak=0.0):
    """A row diagonally dominant M-matrix on the pixels of ``mask`` (row-major numbering), 3×3
    couplings with random, non-symmetric weights; ``weak`` is the diagonal margin."""
    H, W = mask.shape
    rows, cols = np.nonzero(mask)
    idx = -np.ones(mask.shape, int)
    idx[rows, cols] = np.arange(len(rows))
    I, J, V = [], [], []
    for t, (r, c) in enumerate(zip(rows, cols)):
        total = 0.0
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < H and 0 <= cc < W and mask[rr, cc]:
                    w = rng.random() + 1e-3
                    I.append(t)
                    J.append(idx[rr, cc])
                    V.append(-w)
                    total += w
        I.append(t)
        J.append(t)
        V.append(total + weak + (1.0 if rng.random() < 0.05 else 0.0))
    A = sp.csr_matrix((V, (I, J)), shape=(len(rows),) * 2)
    A.sort_indices()
    return A, rows, cols


@pytest.mark.parametrize("threads", [1, 2])
def test_solves_like_scipy_on_irregular_regions(threads):
    rng = np.random.default_rng(0)
    mask = rng.random((70, 90)) < 0.75
    mask[30:33, :] = False  # a gap: separate regions, and cut lines with no pixels
    A, r, c = grid_mmatrix(mask, rng, weak=0.02)  # (isolated pixels need a diagonal)
    lu = GridLU.from_matrix(A, r, c, leaf=16, threads=threads)
    for _ in range(3):
        b = rng.standard_normal(A.shape[0])
        x = lu.solve(b)
        ref = spla.spsolve(A.tocsc(), b)
        assert np.abs(x - ref).max() <= 1e-9 * max(1.0, np.abs(ref).max())
    assert lu.nodes > 10  # it did dissect


def test_threads_give_the_same_numbers():
    rng = np.random.default_rng(1)
    mask = np.ones((60, 80), bool)
    A, r, c = grid_mmatrix(mask, rng, weak=0.1)
    b = rng.standard_normal(A.shape[0])
    x1 = GridLU.from_matrix(A, r, c, threads=1).solve(b)
    x2 = GridLU.from_matrix(A, r, c, threads=2).solve(b)
    assert np.allclose(x1, x2, rtol=0, atol=1e-12)
    assert np.abs(A @ x1 - b).max() < 1e-10


def test_dissection_covers_every_pixel_once_and_cuts_separate():
    rng = np.random.default_rng(2)
    mask = rng.random((40, 50)) < 0.8
    r, c = np.nonzero(mask)
    node_of, parent = dissect(r.astype(np.int64), c.astype(np.int64), 8)
    assert node_of.shape == r.shape and node_of.min() >= 0 and node_of.max() < len(parent)
    assert parent[0] == -1 and (parent[1:] < np.arange(1, len(parent))).all()
    # neighbouring pixels in different nodes: one node is an ancestor of the other
    anc = [set() for _ in parent]
    for v in range(1, len(parent)):
        anc[v] = anc[parent[v]] | {parent[v]}
    where = {(a, b): node_of[t] for t, (a, b) in enumerate(zip(r, c))}
    for (a, b), v in where.items():
        for da in (-1, 0, 1):
            for db in (-1, 0, 1):
                u = where.get((a + da, b + db))
                if u is not None and u != v:
                    assert u in anc[v] or v in anc[u]


def test_small_and_bad_inputs():
    A = sp.csr_matrix(np.array([[2.0]]))
    assert GridLU.from_matrix(A, [0], [0]).solve(np.array([4.0]))[0] == pytest.approx(2.0)
    B = sp.csr_matrix(np.array([[2.0, -1.0], [0.0, 2.0]]))  # pattern not symmetric
    B.eliminate_zeros()
    with pytest.raises(ValueError, match="symmetric"):
        GridLU.from_matrix(B, [0, 0], [0, 1])
