"""Depth hole filling by Levin et al.'s colorization ("Colorization using Optimization", 2004),
as the NYU Depth V2 toolbox's ``fill_depth_colorization.m`` does it.

The system, exactly as in the toolbox:
- holes are ``depth == 0 | depth == 10``; depth is divided by the largest valid depth (values above
  1 clamped) and multiplied back after the solve;
- grey image with Octave's ``rgb2gray`` weights; 3×3 windows (cut at the border); for each pixel,
  weights ``exp(-(g_n - g_c)² / csig)`` over its neighbours, normalised to sum 1, with
  ``csig = max(0.6 · var(window incl. centre), -min_n (g_n - g_c)² / ln 0.01, 2e-6)``;
- ``A = I - W``, ``G = diag(known · alpha)``; solve ``(A + G) x = G d`` (pixels column-major).

Solvers: 'fast' (default, :func:`_schur_gmres`: a nested-dissection LU of the holes and their
neighbours, :mod:`vslam.gridlu`, and GMRES on the other pixels to a proven max-error bound),
'exact' and 'spsolve' (:func:`solve_system`). The system is built by numba kernels.
"""
from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit

from .gridlu import GridLU, one_blas_thread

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


# The 3×3 window as nine slots (da, db) = (column, row) offsets in increasing column-major index:
# slot o = 3 (da + 1) + (db + 1); slot 4 is the pixel itself.
_CENTRE = 4


@njit(cache=True, nogil=True)
def _stencil_columns(gt, known, alpha, S, a0, a1):
    """Rows of A + G for image columns a0..a1-1 into S (n, 9): S[p, o] couples pixel p to its
    neighbour in slot o (0 where that neighbour is outside the image). ``gt``/``known`` are the
    grey image and mask transposed, so p = column · H + row is the .m's column-major index."""
    Wd, Hd = gt.shape
    gn = np.empty(9)
    w = np.empty(9)
    ok = np.empty(9, np.bool_)
    floor = -1.0 / math.log(0.01)
    for a in range(a0, a1):
        for b in range(Hd):
            p = a * Hd + b
            g = gt[a, b]
            k = 0
            total = g
            for o in range(9):
                aa = a + o // 3 - 1
                bb = b + o % 3 - 1
                ok[o] = o != _CENTRE and 0 <= aa < Wd and 0 <= bb < Hd
                if ok[o]:
                    gn[o] = gt[aa, bb]
                    total += gn[o]
                    k += 1
            mean = total / (k + 1)
            var = (g - mean) ** 2
            mgv = np.inf
            for o in range(9):
                if ok[o]:
                    var += (gn[o] - mean) ** 2
                    mgv = min(mgv, (gn[o] - g) ** 2)
            var /= k + 1
            csig = max(max(var * 0.6, mgv * floor), 2e-6)
            wsum = 0.0
            for o in range(9):
                w[o] = math.exp(-((gn[o] - g) ** 2) / csig) if ok[o] else 0.0
                wsum += w[o]
            for o in range(9):
                S[p, o] = -w[o] / wsum
            S[p, _CENTRE] = 1.0 + alpha * known[a, b]


def _stencil(gray: np.ndarray, known: np.ndarray, alpha: float, threads: int = 1):
    """A + G as an (H·W, 9) stencil (see :func:`_stencil_columns`), two threads if asked."""
    gt = np.ascontiguousarray(np.asarray(gray, np.float64).T)
    kt = np.ascontiguousarray(np.asarray(known, np.float64).T)
    W = gt.shape[0]
    S = np.empty((gt.size, 9))
    if threads > 1 and W > 1:
        with ThreadPoolExecutor(2) as ex:
            jobs = [ex.submit(_stencil_columns, gt, kt, float(alpha), S, a0, a1)
                    for a0, a1 in ((0, W // 2), (W // 2, W))]
            [j.result() for j in jobs]
    else:
        _stencil_columns(gt, kt, float(alpha), S, 0, W)
    return S


@njit(cache=True, nogil=True)
def _pattern(inside, H, W):
    """CSR pattern of the pixels where ``inside`` (column-major, n) over their 3×3 neighbours
    that are also inside, indexed over those pixels; each entry's row pixel and slot; and the
    position of its transpose (entry (q, p) for entry (p, q): the pattern is symmetric)."""
    n = H * W
    idx = np.full(n, -1, np.int32)
    m = 0
    for p in range(n):
        if inside[p]:
            idx[p] = m
            m += 1
    ip = np.zeros(m + 1, np.int64)
    ix = np.empty(9 * m, np.int32)
    rowpix = np.empty(9 * m, np.int32)
    slot = np.empty(9 * m, np.int8)
    spos = np.empty((m, 9), np.int32)  # row, slot -> entry position
    pos = 0
    for a in range(W):
        for b in range(H):
            p = a * H + b
            if not inside[p]:
                continue
            i = idx[p]
            for o in range(9):
                aa = a + o // 3 - 1
                bb = b + o % 3 - 1
                if 0 <= aa < W and 0 <= bb < H and inside[aa * H + bb]:
                    ix[pos] = idx[aa * H + bb]
                    rowpix[pos] = p
                    slot[pos] = o
                    spos[i, o] = pos
                    pos += 1
            ip[i + 1] = pos
    tp = np.empty(pos, np.int64)
    for e in range(pos):
        tp[e] = spos[ix[e], 8 - slot[e]]
    return ip, ix[:pos], rowpix[:pos], slot[:pos], tp


@njit(cache=True, nogil=True)
def _gather(S, rowpix, slot):
    out = np.empty(len(rowpix))
    for t in range(len(rowpix)):
        out[t] = S[rowpix[t], slot[t]]
    return out


# Products with the stencil pad x by one column and one pixel of zeros on both sides: the
# out-of-image slots of S hold 0, so every pixel then takes the same nine products (a loop the
# compiler vectorises; guarding the border instead was 3× slower).
@njit(cache=True, nogil=True)
def _padded(x, H, x2=None):
    pad = H + 1
    xp = np.zeros(len(x) + 2 * pad)
    xp[pad:pad + len(x)] = x
    if x2 is not None:
        xp[pad:pad + len(x)] += x2
    return xp


@njit(cache=True, nogil=True, inline="always")
def _row(S, xp, p, H):
    """Row p of (A + G) times x, from x padded (see _padded)."""
    c = p + H + 1
    return (S[p, 0] * xp[c - H - 1] + S[p, 1] * xp[c - H] + S[p, 2] * xp[c - H + 1]
            + S[p, 3] * xp[c - 1] + S[p, 4] * xp[c] + S[p, 5] * xp[c + 1]
            + S[p, 6] * xp[c + H - 1] + S[p, 7] * xp[c + H] + S[p, 8] * xp[c + H + 1])


@njit(cache=True, nogil=True)
def _times(S, x, H, rowmask, x2=None):
    """((A + G)(x + x2)) · rowmask (x2 optional) for the stencil S (pixels column-major,
    columns of height H)."""
    xp = _padded(x, H, x2)
    y = np.empty(len(x))
    for p in range(len(x)):
        y[p] = _row(S, xp, p, H) * rowmask[p]
    return y


@njit(cache=True, nogil=True)
def _jacobi_from_zero(S, v, H, rowmask, diag):
    """One Jacobi sweep on the rows in rowmask from zero: (2v - ((A + G) v) / diag) / diag."""
    xp = _padded(v, H)
    y = np.empty(len(v))
    for p in range(len(v)):
        y[p] = (2.0 * v[p] - _row(S, xp, p, H) / diag) / diag * rowmask[p]
    return y


@njit(cache=True, nogil=True)
def _rhs_at(S, u, H, rows, rhs):
    """rhs - ((A + G) u)[rows]."""
    xp = _padded(u, H)
    y = np.empty(len(rows))
    for t in range(len(rows)):
        y[t] = rhs[t] - _row(S, xp, rows[t], H)
    return y


def _csr(S: np.ndarray, H: int, W: int) -> sp.csr_matrix:
    """The stencil as a CSR matrix (every neighbour inside the image is an entry)."""
    ip, ix, rowpix, slot, _ = _pattern(np.ones(H * W, np.bool_), H, W)
    return sp.csr_matrix((_gather(S, rowpix, slot), ix, ip), shape=(H * W, H * W))


def colorization_system(gray: np.ndarray, known: np.ndarray, alpha: float = 1.0):
    """Sparse A + G in column-major pixel order (the .m's), rows sorted by column index.

    For each pixel: weights exp(-(g_n - g_c)² / csig) over its 3×3 window cut at the border,
    csig = max(0.6 · var(window incl. centre), -min_n (g_n - g_c)² / ln 0.01, 2e-6), normalised
    to sum 1; the row is e_p - w, plus alpha on the diagonal of known pixels."""
    H, W = np.shape(gray)
    return _csr(_stencil(gray, known, alpha), H, W)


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


class _HoleBlock:
    """The direct block D of A + G — the holes and the known pixels touching them: pattern and
    dissection from the mask alone (so this runs while the stencil is built), then values and
    the LU (:class:`GridLU`). ``known`` marks the other pixels, R."""

    def __init__(self, known, H, W, threads):
        holes = ~known
        ip, ix, self.rowpix, self.slot, tp = _pattern(holes, H, W)
        h = np.flatnonzero(holes)
        self.lu = GridLU(ip, ix, h % H, h // H, threads=threads, transpose=tp) if len(h) else None

    def factor(self, S):
        if self.lu is not None:
            self.lu.factor(_gather(S, self.rowpix, self.slot))
        return self


def _schur_gmres(S, b, known, alpha, tol, shape, holes: _HoleBlock, max_iter=20):
    """Solve (A + G) x = G d through the Schur complement S_R = A_RR - A_RD A_DD⁻¹ A_DR onto
    the known pixels R = ``known`` away from the holes; D (the rest: holes and the known pixels
    around them) is factorised once (``holes``), so S_R costs one D solve.

    GMRES on S_R, right-preconditioned by one Jacobi sweep of A_RR, runs until the max norm of
    its residual r is below ``alpha · tol``. That is a bound on the error: A + G is an M-matrix
    whose rows sum to alpha (known pixels) or 0 (holes), and then S_R is an M-matrix with
    S_R·1 ≥ alpha·1, so ‖S_R⁻¹‖∞ ≤ 1/alpha and R's error is at most ‖r‖∞ / alpha; D's error,
    -A_DD⁻¹ A_DR e_R with nonnegative rows summing to at most 1, is no larger. Moving the known
    pixels next to the holes into D (their residuals are the largest: depth edges meet holes)
    saves about one of five iterations for ~5 % more factorisation. The bound is taken again
    on the final residual of the whole system."""
    H = shape[0]
    n = len(b)
    h = np.flatnonzero(~known)
    nk = int(known.sum())
    kmask = known.astype(np.float64)  # vectors live on all pixels, zero on D
    hmask = 1.0 - kmask
    ones = np.ones(n)
    zeros_h = np.zeros(len(h))
    diag = 1.0 + alpha
    solves = 0

    def holes_given(u, rhs=zeros_h):  # A_DD⁻¹ (rhs - A_DR u), on all pixels (zero on R)
        nonlocal solves
        out = np.zeros(n)
        if holes.lu is not None:
            solves += 1
            out[h] = holes.lu.solve(_rhs_at(S, u, H, h, rhs))
        return out

    def schur(u, zh):  # A_RR u + A_RD zh
        return _times(S, u, H, kmask, zh)

    def precondition(v):  # one Jacobi sweep on A_RR from zero, (2v - A_RR v / d) / d: linear
        return _jacobi_from_zero(S, v, H, kmask, diag)

    xk = b * kmask / alpha  # the known depths themselves
    xh = holes_given(xk, b[h])
    iterations = 0
    for _restart in range(5):
        r0 = b * kmask - schur(xk, xh)
        if np.abs(r0).max() / alpha < tol:
            break
        beta = float(np.linalg.norm(r0))
        V = np.empty((max_iter + 1, n))
        Z = np.empty((max_iter, n))  # preconditioned directions (known pixels) + hole responses
        V[0] = r0 / beta
        Hm = np.zeros((max_iter + 1, max_iter))
        for j in range(max_iter):
            z = precondition(V[j])
            zh = holes_given(z)
            w = schur(z, zh)
            np.add(z, zh, out=Z[j])
            norm0 = np.linalg.norm(w)
            for _ in range(2):  # classical Gram–Schmidt, again if it lost much (DGKS)
                hj = V[:j + 1] @ w
                w -= hj @ V[:j + 1]
                Hm[:j + 1, j] += hj
                if np.linalg.norm(w) > 0.7 * norm0:
                    break
            Hm[j + 1, j] = np.linalg.norm(w)
            V[j + 1] = w / Hm[j + 1, j] if Hm[j + 1, j] > 0 else 0.0
            e1 = np.zeros(j + 2)
            e1[0] = beta
            y = np.linalg.lstsq(Hm[:j + 2, :j + 1], e1, rcond=None)[0]
            iterations += 1
            c = e1 - Hm[:j + 2, :j + 1] @ y  # the residual is V c: ‖·‖∞ ≤ ‖c‖₂ ≤ √nk ‖·‖∞
            res2 = float(np.linalg.norm(c))
            if res2 / alpha < tol or Hm[j + 1, j] <= 0:
                break
            if res2 / alpha < tol * math.sqrt(nk) and np.abs(c @ V[:j + 2]).max() / alpha < tol:
                break
        x = xk + xh + y @ Z[:len(y)]
        xk, xh = x * kmask, x * hmask
    x = xk + xh
    r = b - _times(S, x, H, ones)
    bound = float(np.abs(r * kmask).max() / alpha) if nk else 0.0
    return x, dict(iterations=iterations, hole_solves=solves,
                   lu_nnz=holes.lu.nnz if holes.lu else 0, error_bound=bound,
                   hole_residual=float(np.abs(r * hmask).max()))


def solve_system(A: sp.csr_matrix, b: np.ndarray, method: str = "exact"):
    """Solve (A + G) x = G d with a general sparse solver: 'exact', one sparse LU of the whole
    system (the toolbox's numbers to float32 precision), or 'spsolve', scipy's plain
    ``spsolve`` (COLAMD, partial pivoting) — the straight port. (The default 'fast' solver is
    :func:`_schur_gmres`, on the stencil.)"""
    info = {}
    if method == "spsolve":
        x = spla.spsolve(A.tocsc(), b)
    elif method == "exact":
        lu = _lu(A)
        x = lu.solve(b)
        info["lu_nnz"] = int(lu.nnz)
    else:
        raise ValueError(f"unknown solver {method!r} (exact or spsolve; 'fast' works on the "
                         f"stencil: fill_depth)")
    info["residual"] = float(np.linalg.norm(A @ x - b) / max(np.linalg.norm(b), 1e-300))
    return x, info


# ---------------------------------------------------------------------------------------------
def keep_freed_memory(limit_bytes: int = 1 << 30) -> bool:
    """Ask glibc's malloc to keep freed memory for reuse rather than hand it back to the system
    (M_MMAP_THRESHOLD / M_TRIM_THRESHOLD up to ``limit_bytes``).

    A fill allocates ~150 MB of short-lived arrays (the stencil, the dense fronts, the Krylov
    basis). By default glibc returns such blocks at ``free`` and the next fill faults them in
    again, page by page; on virtual machines where a fresh page costs microseconds that was
    ~20 % of the fast solver's time (0.30 → 0.25 s per frame here). Process-wide, so an
    application's choice: ``vslam depth`` and tools/bench_holefill.py make it; the process then
    keeps its peak memory. Returns False where it does not apply (not glibc)."""
    import ctypes
    import ctypes.util
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
    limit = int(min(limit_bytes, 2 ** 31 - 1))
    return bool(mallopt(M_MMAP_THRESHOLD, limit)) and bool(mallopt(M_TRIM_THRESHOLD, limit))


# the fast solver's proven max error, metres: inside the 1 mm target with room for the float32
# output's rounding (~1e-6 m at 10 m). At 0.5 mm the 7 Kinect frames took 4 GMRES iterations
# each; at 0.8 mm six take 3 (~30 ms less), their errors then 0.3-0.5 mm.
FAST_TOLERANCE_M = 8e-4


def fill_depth(rgb: np.ndarray, depth: np.ndarray, alpha: float = 1.0, method: str = "fast",
               return_info: bool = False, tol_m: float = FAST_TOLERANCE_M, threads: int = 2):
    """Fill the holes of ``depth`` (metres, 0 = hole) guided by ``rgb`` (H×W×3 uint8 or [0, 1]).

    ``method`` 'fast' (default) is within ``tol_m`` of the exact solution everywhere (a bound,
    not an estimate: ``info["error_bound"]`` × the largest depth); 'exact' reproduces the
    toolbox to float32 precision (see :func:`solve_system`). ``threads`` = 2 builds and
    factorises in two threads (one is about as fast: the work is memory-bound). Never returns
    NaN or inf; an all-hole map comes back as all holes.
    """
    t0 = time.perf_counter()
    if method not in ("fast", "exact", "spsolve"):
        raise ValueError(f"unknown solver {method!r} (fast, exact or spsolve)")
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
    b = _to_colmajor(known * alpha * dn)
    if method == "fast" and alpha > 0:
        # the direct block: the holes and the known pixels touching them (see _schur_gmres)
        near = cv2.dilate(hole.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        kc = _to_colmajor(~near)
        with one_blas_thread(), ThreadPoolExecutor(1) as ex:
            pending = ex.submit(_HoleBlock, kc, H, W, threads)  # needs only the mask
            S = _stencil(gray, known, alpha, threads)
            holes = pending.result()
            t_build = time.perf_counter() - t0
            holes.factor(S)
            t_factor = time.perf_counter() - t0 - t_build
            x, sinfo = _schur_gmres(S, b, kc, alpha, tol_m / dmax, (H, W), holes)
        sinfo["factor_seconds"] = t_factor
    else:
        A = _csr(_stencil(gray, known, alpha, threads), H, W)
        t_build = time.perf_counter() - t0
        x, sinfo = solve_system(A, b, "exact" if method == "fast" else method)
    out = _from_colmajor(x, H, W) * dmax
    out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
    info.update(sinfo, build_seconds=t_build, seconds=time.perf_counter() - t0)
    out = out.astype(np.float32)
    return (out, info) if return_info else out
