"""Depth hole filling by Levin et al.'s colorization ("Colorization using Optimization", 2004),
as the NYU Depth V2 toolbox's ``fill_depth_colorization.m`` does it.

The system, exactly as in the toolbox:
- holes are ``depth == 0 | depth == 10``; depth is divided by the largest valid depth (values above
  1 clamped) and multiplied back after the solve;
- grey image with Octave's ``rgb2gray`` weights; 3×3 windows (cut at the border); for each pixel,
  weights ``exp(-(g_n - g_c)² / csig)`` over its neighbours, normalised to sum 1, with
  ``csig = max(0.6 · var(window incl. centre), -min_n (g_n - g_c)² / ln 0.01, 2e-6)``;
- ``A = I - W``, ``G = diag(known · alpha)``; solve ``(A + G) x = G d`` (pixels column-major).

Solvers: see :func:`solve_system`.
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

OCTAVE_GRAY = (0.298936, 0.587043, 0.114021)  # Octave 7 rgb2gray weights
# Neighbour offsets in the order the .m visits them (rows outer, columns inner), centre skipped.
OFFSETS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


def rgb_to_gray(rgb: np.ndarray) -> np.ndarray:
    """Octave's rgb2gray on an RGB image scaled to [0, 1] (uint8 input is divided by 255)."""
    img = rgb.astype(np.float64)
    if rgb.dtype == np.uint8:
        img /= 255.0
    if img.ndim == 2:
        return img
    w = OCTAVE_GRAY
    return w[0] * img[..., 0] + w[1] * img[..., 1] + w[2] * img[..., 2]


def _shift(a: np.ndarray, di: int, dj: int, fill=0.0):
    """b[i, j] = a[i + di, j + dj] where inside, ``fill`` outside."""
    H, W = a.shape
    b = np.full_like(a, fill)
    i0, i1 = max(0, -di), min(H, H - di)
    j0, j1 = max(0, -dj), min(W, W - dj)
    b[i0:i1, j0:j1] = a[i0 + di:i1 + di, j0 + dj:j1 + dj]
    return b


def affinity_weights(gray: np.ndarray):
    """The toolbox's normalised window weights: (8, H, W) weights and (8, H, W) validity."""
    H, W = gray.shape
    inside = np.ones((H, W), bool)
    valid = np.stack([_shift(inside, di, dj, False) for di, dj in OFFSETS])
    gn = np.stack([_shift(gray, di, dj, 0.0) for di, dj in OFFSETS])
    count = 1 + valid.sum(0)
    mean = (gray + np.where(valid, gn, 0.0).sum(0)) / count
    var = ((gray - mean) ** 2 + np.where(valid, (gn - mean) ** 2, 0.0).sum(0)) / count
    diff2 = np.where(valid, (gn - gray) ** 2, np.inf)
    mgv = diff2.min(0)
    csig = np.maximum(var * 0.6, -mgv / math.log(0.01))
    csig = np.maximum(csig, 2e-6)
    w = np.where(valid, np.exp(-np.where(valid, diff2, 0.0) / csig), 0.0)
    w /= w.sum(0)
    return w, valid


def colorization_system(gray: np.ndarray, known: np.ndarray, alpha: float = 1.0):
    """Sparse (A + G) in column-major pixel order, and the diagonal of G."""
    H, W = gray.shape
    n = H * W
    w, valid = affinity_weights(gray)
    idx = np.arange(n).reshape(W, H).T  # column-major numbering, as in the .m
    rows, cols, vals = [idx.ravel()], [idx.ravel()], [np.ones(n) + alpha * known.ravel()]
    for k, (di, dj) in enumerate(OFFSETS):
        m = valid[k]
        rows.append(idx[m])
        cols.append(_shift(idx, di, dj, -1)[m])
        vals.append(-w[k][m])
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, n))
    return A


def _to_colmajor(a):
    return a.T.ravel()


def _from_colmajor(x, H, W):
    return x.reshape(W, H).T


# ---------------------------------------------------------------------------------------------
def solve_system(A: sp.csr_matrix, b: np.ndarray, method: str = "lu"):
    """Solve (A + G) x = G d.

    - 'lu' (default): SuperLU with a minimum-degree ordering of A + Aᵀ and no pivoting. The
      matrix is a diagonally dominant M-matrix, so LU without pivoting is stable, and the
      symmetric-pattern ordering fills far less than the general one (≈2× fewer non-zeros).
    - 'spsolve': scipy's plain ``spsolve`` (COLAMD, partial pivoting) — the straight port.
    """
    info = {}
    if method == "spsolve":
        x = spla.spsolve(A.tocsc(), b)
    elif method == "lu":
        lu = spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True))
        x = lu.solve(b)
        info["lu_nnz"] = int(lu.nnz)
    else:
        raise ValueError(f"unknown solver {method!r} (lu or spsolve)")
    info["residual"] = float(np.linalg.norm(A @ x - b) / max(np.linalg.norm(b), 1e-300))
    return x, info


# ---------------------------------------------------------------------------------------------
def fill_depth(rgb: np.ndarray, depth: np.ndarray, alpha: float = 1.0, method: str = "lu",
               return_info: bool = False):
    """Fill the holes of ``depth`` (metres, 0 = hole) guided by ``rgb`` (H×W×3 uint8 or [0, 1]).

    Both solvers are direct and reproduce the toolbox to float32 precision (see
    :func:`solve_system`). Never returns NaN or inf; an all-hole map comes back as all holes.
    """
    t0 = time.perf_counter()
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be H×W, got shape {d.shape}")
    if rgb.shape[:2] != d.shape:
        raise ValueError(f"rgb {rgb.shape[:2]} and depth {d.shape} differ in size")
    d = np.where(np.isfinite(d), d, 0.0)
    hole = (d == 0) | (d == 10)
    known = ~hole
    info = dict(method=method, holes_in=float(hole.mean()))
    if not known.any():
        out = np.zeros(d.shape, np.float32)
        info.update(seconds=time.perf_counter() - t0, note="no valid depth: all holes")
        return (out, info) if return_info else out
    dmax = d[known].max()
    dn = np.minimum(d / dmax, 1.0)
    H, W = d.shape
    gray = rgb_to_gray(rgb)
    A = colorization_system(gray, known.astype(np.float64), alpha)
    b = _to_colmajor(known * alpha * dn)
    t_build = time.perf_counter() - t0
    x, sinfo = solve_system(A, b, method)
    out = _from_colmajor(x, H, W) * dmax
    out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
    info.update(sinfo, build_seconds=t_build, seconds=time.perf_counter() - t0)
    out = out.astype(np.float32)
    return (out, info) if return_info else out
