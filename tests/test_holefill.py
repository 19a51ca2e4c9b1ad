"""Levin colorization hole filling: the NYU toolbox's numbers, its matrix, and safe edge cases."""
import json
import math

import cv2
import numpy as np
import pytest

from vslam.holefill import FAST_TOLERANCE_M, colorization_system, fill_depth, rgb_to_gray
from conftest import shared_path


def literal_port(gray, known, alpha=1.0):
    """fill_depth_colorization.m's matrix, transcribed loop for loop (1-based → 0-based)."""
    H, W = gray.shape
    n = H * W
    A = np.zeros((n, n))
    ind = lambda i, j: j * H + i  # column-major
    for j in range(W):
        for i in range(H):
            p = ind(i, j)
            gv, cols = [], []
            for ii in range(max(0, i - 1), min(i + 1, H - 1) + 1):
                for jj in range(max(0, j - 1), min(j + 1, W - 1) + 1):
                    if ii == i and jj == j:
                        continue
                    cols.append(ind(ii, jj))
                    gv.append(gray[ii, jj])
            cur = gray[i, j]
            allv = np.array(gv + [cur])
            c_var = np.mean((allv - allv.mean()) ** 2)
            csig = c_var * 0.6
            mgv = np.min((np.array(gv) - cur) ** 2)
            if csig < -mgv / math.log(0.01):
                csig = -mgv / math.log(0.01)
            if csig < 0.000002:
                csig = 0.000002
            w = np.exp(-(np.array(gv) - cur) ** 2 / csig)
            w /= w.sum()
            A[p, cols] = -w
            A[p, p] = 1.0
    A[np.arange(n), np.arange(n)] += alpha * known.T.ravel()
    return A


def test_matrix_matches_literal_port():
    rng = np.random.default_rng(0)
    gray = rng.random((7, 9))
    gray[2:5, 3:6] = 0.5  # a flat patch exercises the csig floors
    known = (rng.random((7, 9)) > 0.3).astype(float)
    A = colorization_system(gray, known, 1.0).toarray()
    assert np.allclose(A, literal_port(gray, known), atol=1e-15, rtol=0)


def _case(name):
    d = shared_path("holefill", "cases", name)
    meta = json.loads((d / "meta.json").read_text())
    rgb = cv2.cvtColor(cv2.imread(str(d / "rgb.png")), cv2.COLOR_BGR2RGB)
    raw = cv2.imread(str(d / "depth_in_u16.png"), cv2.IMREAD_UNCHANGED)
    depth = raw.astype(np.float64) / meta["depth_scale_raw_units_per_metre"]
    return rgb, depth, np.load(d / "depth_filled_ref.npy"), meta


CASES = ["ch5_rgbd_1", "ch5_rgbd_2", "ch5_rgbd_3", "ch5_rgbd_4", "ch5_rgbd_5", "ch7_1", "ch7_2"]


@pytest.mark.parametrize("name", CASES)
def test_matches_nyu_toolbox(name):
    rgb, depth, ref, meta = _case(name)
    exact = fill_depth(rgb, depth, method="exact")
    assert exact.dtype == np.float32 and exact.shape == ref.shape
    assert np.abs(exact.astype(np.float64) - ref).max() <= 1e-5
    valid = depth[(depth > 0) & (depth != 10)]
    assert exact.min() >= valid.min() - 1e-6 and exact.max() <= valid.max() + 1e-6
    # the default solver stays inside its proven bound (FAST_TOLERANCE_M), below the 1 mm target
    fast, info = fill_depth(rgb, depth, return_info=True)
    assert np.abs(fast.astype(np.float64) - ref).max() <= FAST_TOLERANCE_M + 1e-6
    assert info["iterations"] >= 1 and info["hole_residual"] < 1e-10
    # the reported bound is a bound: the distance to the exact solve never exceeds it
    dmax = valid.max()
    bound_m = info["error_bound"] * dmax
    assert bound_m <= FAST_TOLERANCE_M
    assert np.abs(fast.astype(np.float64) - exact).max() <= bound_m + 2e-6  # + float32 rounding


def test_fast_solver_one_thread_and_no_holes():
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    d = 1.0 + rng.random((48, 64))
    full = fill_depth(rgb, d)  # nothing to fill: the soft constraint still smooths a little
    assert np.abs(full - fill_depth(rgb, d, method="exact")).max() <= FAST_TOLERANCE_M
    d[10:30, 5:40] = 0
    d[:, :6] = 0
    one = fill_depth(rgb, d, threads=1)
    two = fill_depth(rgb, d, threads=2)
    exact = fill_depth(rgb, d, method="exact")
    assert np.abs(one - exact).max() <= FAST_TOLERANCE_M and np.abs(two - exact).max() <= FAST_TOLERANCE_M
    with pytest.raises(ValueError, match="unknown solver"):
        fill_depth(rgb, d, method="multigrid")


def test_edge_cases():
    rgb = np.random.default_rng(1).integers(0, 255, (20, 30, 3), dtype=np.uint8)
    zero = np.zeros((20, 30))
    out = fill_depth(rgb, zero)
    assert (out == 0).all() and np.isfinite(out).all()
    d = np.full((20, 30), 2.0)
    d[5:9, 5:12] = 0
    d[0, 0] = np.nan
    d[1, 1] = np.inf
    d[3, 3] = 10.0  # exactly 10 m is a hole in the toolbox
    out = fill_depth(rgb, d)
    assert np.isfinite(out).all() and np.allclose(out, 2.0, atol=1e-6)
    with pytest.raises(ValueError, match="differ in size"):
        fill_depth(rgb[:10], d)
    assert rgb_to_gray(np.ones((2, 2, 3), np.uint8) * 255).max() == pytest.approx(1.0, abs=1e-6)
