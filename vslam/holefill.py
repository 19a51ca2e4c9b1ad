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


def rgb_to_gray(rgb: np.ndarray) -> np.ndarray:
    """Octave's rgb2gray on an RGB image scaled to [0, 1] (uint8 input is divided by 255)."""
    img = rgb.astype(np.float64)
    if rgb.dtype == np.uint8:
        img /= 255.0
    if img.ndim == 2:
        return img
    w = OCTAVE_GRAY
    return w[0] * img[..., 0] + w[1] * img[..., 1] + w[2] * img[..., 2]


def _window_weights(g: np.ndarray, gn: np.ndarray, valid: np.ndarray | None):
    """The toolbox's rule for one set of pixels: ``g`` (m,) centre values, ``gn`` (K, m) their
    neighbours, ``valid`` (K, m) which neighbours exist (None: all)."""
    if valid is None:
        count = gn.shape[0] + 1
        mean = (g + gn.sum(0)) / count
        var = ((g - mean) ** 2 + ((gn - mean) ** 2).sum(0)) / count
        diff2 = (gn - g) ** 2
        mgv = diff2.min(0)
    else:
        count = 1 + valid.sum(0)
        mean = (g + np.where(valid, gn, 0.0).sum(0)) / count
        var = ((g - mean) ** 2 + np.where(valid, (gn - mean) ** 2, 0.0).sum(0)) / count
        diff2 = np.where(valid, (gn - g) ** 2, np.inf)
        mgv = diff2.min(0)
        diff2 = np.where(valid, diff2, 0.0)
    csig = np.maximum(var * 0.6, -mgv / math.log(0.01))
    csig = np.maximum(csig, 2e-6)
    w = np.exp(-diff2 / csig)
    if valid is not None:
        w = np.where(valid, w, 0.0)
    w /= w.sum(0)
    return w


def affinity_weights(gray: np.ndarray, offsets):
    """The toolbox's normalised window weights for the given neighbour offsets:
    (K, H, W) weights and (K, H, W) validity (neighbour inside the image).

    Interior pixels (every neighbour inside) are computed on views of a padded image; only the
    one-pixel border needs the masked form."""
    H, W = gray.shape
    r = max(max(abs(di), abs(dj)) for di, dj in offsets)
    gp = np.pad(gray, r)
    inside = np.pad(np.ones((H, W), bool), r)
    gn = np.stack([gp[r + di:r + di + H, r + dj:r + dj + W] for di, dj in offsets])
    valid = np.stack([inside[r + di:r + di + H, r + dj:r + dj + W] for di, dj in offsets])
    w = np.empty_like(gn)
    if H > 2 * r and W > 2 * r:
        c = (slice(r, H - r), slice(r, W - r))
        w[:, c[0], c[1]] = _window_weights(gray[c], gn[:, c[0], c[1]], None)
    border = np.ones((H, W), bool)
    border[r:H - r, r:W - r] = False
    w[:, border] = _window_weights(gray[border], gn[:, border], valid[:, border])
    return w, valid


def colorization_system(gray: np.ndarray, known: np.ndarray, alpha: float = 1.0):
    """Sparse A + G in column-major pixel order (the .m's), built row by row as CSR.

    Working on the transposed image makes its row-major order the column-major one; the nine
    window slots are visited in increasing column index, so rows come out sorted."""
    gt = np.ascontiguousarray(gray.T)  # (W, H)
    Wd, Hd = gt.shape
    n = Wd * Hd
    slots = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)]  # (dj, di), ascending columns
    neigh = [s_ for s_ in slots if s_ != (0, 0)]
    w, valid = affinity_weights(gt, neigh)
    vals = np.empty((9, n))
    cols = np.empty((9, n), np.int64)
    mask = np.empty((9, n), bool)
    ids = np.arange(n)
    k = 0
    for slot, (a, b) in enumerate(slots):
        if (a, b) == (0, 0):
            vals[slot] = 1.0 + alpha * np.ascontiguousarray(known.T).ravel()
            cols[slot] = ids
            mask[slot] = True
        else:
            np.negative(w[k].ravel(), out=vals[slot])
            np.add(ids, a * Hd + b, out=cols[slot])
            mask[slot] = valid[k].ravel()
            k += 1
    # row-major (pixel, slot) order: transpose once, then drop the slots outside the image
    vals, cols, mask = vals.T.ravel(), cols.T.ravel(), mask.T.ravel()
    indptr = np.concatenate([[0], np.cumsum(mask.reshape(n, 9).sum(1))])
    return sp.csr_matrix((vals[mask], cols[mask], indptr), shape=(n, n))


def _to_colmajor(a):
    return a.T.ravel()


def _from_colmajor(x, H, W):
    return x.reshape(W, H).T


# ---------------------------------------------------------------------------------------------
def _lu(M):
    """SuperLU with a minimum-degree ordering of M + Mᵀ and no pivoting: the matrices here are
    diagonally dominant M-matrices, for which LU without pivoting is stable, and the symmetric
    pattern ordering fills about half as much as the general one."""
    return spla.splu(M.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                     options=dict(SymmetricMode=True))


def _block_gauss_seidel(A, b, known, alpha, tol, sweeps: int = 3):
    """Alternate an exact solve of the hole pixels (given the known ones) with a Jacobi step of
    the known pixels (given the holes). A known row has diagonal 1 + alpha and off-diagonal
    weights summing to 1, so in the max norm each round shrinks the error by q = 1 / (1 + alpha)
    and hole values never have more error than known ones: stopping when the last update times
    q / (1 - q) is below ``tol`` bounds the final error by ``tol`` (normalised units).

    Between hole solves, ``sweeps`` Jacobi sweeps of the known pixels with the holes held (a
    sparse product each, ~1/10 of a hole solve) remove the known pixels' own smoothing error,
    which halves per sweep: 8-9 hole solves instead of 11. The bound is always taken on a true
    block step, so it stays a bound."""
    h = np.flatnonzero(~known)
    k = np.flatnonzero(known)
    Ah, Ak = A[h], A[k]
    Ahh, Ahk = Ah[:, h], Ah[:, k]
    Akk, Akh = Ak[:, k], Ak[:, h]
    dk = Akk.diagonal()
    Rkk = (Akk - sp.diags(dk)).tocsr()
    lu = _lu(Ahh)
    q = 1.0 / (1.0 + alpha)
    bk = b[k]
    xk = bk / alpha  # the known depths themselves
    its = 0
    while True:
        xh = lu.solve(-(Ahk @ xk))
        rhs = bk - Akh @ xh
        new = (rhs - Rkk @ xk) / dk  # Φ(x): the step the bound is about
        step = float(np.abs(new - xk).max())
        xk = new
        its += 1
        if step * q / (1 - q) < tol or its >= 200:
            break
        for _ in range(sweeps):  # cheap Jacobi sweeps of the known pixels, holes held
            xk = (rhs - Rkk @ xk) / dk
    x = np.empty(len(b))
    x[k] = xk
    x[h] = lu.solve(-(Ahk @ xk))
    return x, dict(iterations=its, lu_nnz=int(lu.nnz), error_bound=step * q / (1 - q))


def solve_system(A: sp.csr_matrix, b: np.ndarray, method: str = "fast", known=None,
                 alpha: float = 1.0, tol: float = 1e-4):
    """Solve (A + G) x = G d.

    - 'fast' (default): block Gauss–Seidel between holes (exact sparse LU of the hole block)
      and known pixels, to a proven max-norm error below ``tol`` (normalised depth units);
    - 'exact': one sparse LU of the whole system (the toolbox's numbers to float32 precision);
    - 'spsolve': scipy's plain ``spsolve`` (COLAMD, partial pivoting) — the straight port.
    """
    info = {}
    if method == "spsolve":
        x = spla.spsolve(A.tocsc(), b)
    elif method == "exact" or (method == "fast" and (known is None or known.all()
                                                      or alpha <= 0)):
        lu = _lu(A)
        x = lu.solve(b)
        info["lu_nnz"] = int(lu.nnz)
    elif method == "fast":
        x, info = _block_gauss_seidel(A, b, known, alpha, tol)
    else:
        raise ValueError(f"unknown solver {method!r} (fast, exact or spsolve)")
    info["residual"] = float(np.linalg.norm(A @ x - b) / max(np.linalg.norm(b), 1e-300))
    return x, info


# ---------------------------------------------------------------------------------------------
FAST_TOLERANCE_M = 5e-4  # the fast solver's proven max error, metres (half the 1 mm target)


def fill_depth(rgb: np.ndarray, depth: np.ndarray, alpha: float = 1.0, method: str = "fast",
               return_info: bool = False, tol_m: float = FAST_TOLERANCE_M):
    """Fill the holes of ``depth`` (metres, 0 = hole) guided by ``rgb`` (H×W×3 uint8 or [0, 1]).

    ``method`` 'fast' (default) is within ``tol_m`` of the exact solution everywhere (a bound,
    not an estimate); 'exact' reproduces the toolbox to float32 precision (see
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
    x, sinfo = solve_system(A, b, method, known=_to_colmajor(known), alpha=alpha,
                            tol=tol_m / dmax)
    out = _from_colmajor(x, H, W) * dmax
    out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
    info.update(sinfo, build_seconds=t_build, seconds=time.perf_counter() - t0)
    out = out.astype(np.float32)
    return (out, info) if return_info else out
