"""Sparse LU for linear systems on a pixel grid (3×3 stencils), compiled with numba.

Geometric nested dissection orders the pixels: a box of pixels is cut along its longer side by one
row (or column) of pixels near its middle, where fewest pixels lie, down to boxes of ``leaf``
pixels. A 3×3 stencil couples pixels at most one row apart, so the cut row separates the two
halves, and eliminating halves before their separator keeps the fill to the boxes' perimeters.
The factorisation is multifrontal: each node of the dissection tree assembles a small dense
matrix over its own pixels and the ancestors' pixels it touches, adds its children's Schur
complements, inverts its own block and passes its Schur complement up — dense BLAS work in
place of scalar sparse updates (about 3× faster than SuperLU here). The two halves under the
root are independent and are factorised (and solved) in two threads when asked.

No pivoting: for matrices whose elimination is stable without it, such as the row diagonally
dominant M-matrices of hole filling (:mod:`vslam.holefill`).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.linalg  # noqa: F401  (loads the BLAS that numba's kernels call)
import scipy.sparse as sp
from numba import njit
from numba.typed import List
from threadpoolctl import ThreadpoolController

__all__ = ["GridLU", "dissect", "one_blas_thread"]

_controller = None


def one_blas_thread():
    """A context with one BLAS thread. The dense kernels are small: BLAS threads would only
    fight ours (on 2 cores, OpenBLAS threads spinning beside the two factorisation threads made
    it ~1.5× slower). Nested use is fine."""
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")


@njit(cache=True, nogil=True, inline="always")
def _grow(box, r, c):
    """Grow the bounding box (rmin, rmax, cmin, cmax) to hold pixel (r, c)."""
    box[0] = min(box[0], r)
    box[1] = max(box[1], r)
    box[2] = min(box[2], c)
    box[3] = max(box[3], c)


@njit(cache=True, nogil=True)
def dissect(r, c, leaf=32, window=0.15):
    """Nested dissection of pixels (r, c): (node of each pixel, parent of each node).

    Node ids grow from the root down (a child's id is larger than its parent's), so decreasing
    id is an elimination order; ids are given depth first, so it is a postorder too. A box with
    more than ``leaf`` pixels spanning at least 3 lines is cut at the line with the fewest
    pixels within ``window`` of its middle."""
    n = len(r)
    idx = np.arange(n)
    node_of = np.zeros(n, np.int64)
    parent = np.empty(n + 1, np.int64)
    # the stack of boxes to cut: pixel range in idx, parent, bounding box
    sa = np.empty(n + 1, np.int64)
    sb = np.empty(n + 1, np.int64)
    spar = np.empty(n + 1, np.int64)
    box = np.empty((n + 1, 4), np.int64)
    low = np.empty(n, np.int64)
    high = np.empty(n, np.int64)
    top = 0
    nn = 0
    if n > 0:
        sa[0] = 0
        sb[0] = n
        spar[0] = -1
        box[0, 0] = r.min()
        box[0, 1] = r.max()
        box[0, 2] = c.min()
        box[0, 3] = c.max()
        top = 1
    while top > 0:
        top -= 1
        a = sa[top]
        b = sb[top]
        v = nn
        nn += 1
        parent[v] = spar[top]
        r0, r1, c0, c1 = box[top, 0], box[top, 1], box[top, 2], box[top, 3]
        use_r = (r1 - r0) >= (c1 - c0)
        lo = r0 if use_r else c0
        hi = r1 if use_r else c1
        if b - a <= leaf or hi - lo < 2:
            for t in range(a, b):
                node_of[idx[t]] = v
            continue
        hist = np.zeros(hi - lo + 1, np.int64)
        for t in range(a, b):
            i = idx[t]
            hist[(r[i] if use_r else c[i]) - lo] += 1
        span = hi - lo
        q0 = lo + max(1, int(span * (0.5 - window)))
        q1 = lo + min(span - 1, int(span * (0.5 + window)))
        s = (lo + hi) // 2
        for q in range(q0, q1 + 1):
            if hist[q - lo] < hist[s - lo]:
                s = q
        # one pass: below the cut to `low`, above to `high`, the cut line stays at this node;
        # the halves' bounding boxes on the way
        nl = 0
        nh = 0
        lb = np.array([r1, r0, c1, c0])
        hb = np.array([r1, r0, c1, c0])
        for t in range(a, b):
            i = idx[t]
            key = r[i] if use_r else c[i]
            if key < s:
                low[nl] = i
                nl += 1
                _grow(lb, r[i], c[i])
            elif key > s:
                high[nh] = i
                nh += 1
                _grow(hb, r[i], c[i])
            else:
                node_of[i] = v
        idx[a:a + nl] = low[:nl]
        idx[a + nl:a + nl + nh] = high[:nh]
        if nl > 0:
            sa[top] = a
            sb[top] = a + nl
            spar[top] = v
            box[top] = lb
            top += 1
        if nh > 0:
            sa[top] = a + nl
            sb[top] = a + nl + nh
            spar[top] = v
            box[top] = hb
            top += 1
    return node_of, parent[:nn]


@njit(cache=True, nogil=True)
def _symbolic(ip, ix, node_of, parent):
    """Positions (elimination order by decreasing node id), each node's own position range
    ``s[t]:s[t+1]`` (t = rank = K-1-id), its children, and its boundary: the later positions its
    subtree touches (``bl[bstart[t]:bstart[t+1]]``), its parent's own ones first."""
    n = len(node_of)
    K = len(parent)
    cnt = np.zeros(K, np.int64)
    for i in range(n):
        cnt[node_of[i]] += 1
    s = np.zeros(K + 1, np.int64)
    for t in range(K):
        s[t + 1] = s[t] + cnt[K - 1 - t]
    fill = s[:K].copy()
    order = np.empty(n, np.int64)
    pos = np.empty(n, np.int64)
    for i in range(n):
        t = K - 1 - node_of[i]
        order[fill[t]] = i
        pos[i] = fill[t]
        fill[t] += 1
    nch = np.zeros(K, np.int64)
    for v in range(K):
        if parent[v] >= 0:
            nch[K - 1 - parent[v]] += 1
    chs = np.zeros(K + 1, np.int64)
    for t in range(K):
        chs[t + 1] = chs[t] + nch[t]
    chl = np.empty(max(chs[K], 1), np.int64)
    cf = chs[:K].copy()
    for t in range(K):
        v = K - 1 - t
        if parent[v] >= 0:
            pt = K - 1 - parent[v]
            chl[cf[pt]] = t
            cf[pt] += 1
    mark = np.full(n, -1, np.int64)
    bstart = np.zeros(K + 1, np.int64)
    bl = np.empty(8 * n + 16, np.int64)
    tmp = np.empty(n, np.int64)
    for t in range(K):
        e = s[t + 1]
        k = 0
        for p in range(s[t], e):
            i = order[p]
            for jj in range(ip[i], ip[i + 1]):
                q = pos[ix[jj]]
                if q >= e and mark[q] != t:
                    mark[q] = t
                    tmp[k] = q
                    k += 1
        for u in range(chs[t], chs[t + 1]):
            ct = chl[u]
            for w in range(bstart[ct], bstart[ct + 1]):
                q = bl[w]
                if q >= e and mark[q] != t:
                    mark[q] = t
                    tmp[k] = q
                    k += 1
        if bstart[t] + k > len(bl):
            grown = np.empty(2 * len(bl) + k, np.int64)
            grown[:len(bl)] = bl
            bl = grown
        # the parent's own pixels first (its extend-add relies on it), then the ancestors'
        v = K - 1 - t
        pe = s[K - parent[v]] if parent[v] >= 0 else 0
        w = bstart[t]
        for u in range(k):
            if tmp[u] < pe:
                bl[w] = tmp[u]
                w += 1
        for u in range(k):
            if tmp[u] >= pe:
                bl[w] = tmp[u]
                w += 1
        bstart[t + 1] = bstart[t] + k
    return s, order, pos, chs, chl, bstart, bl[:bstart[K]]


@njit(cache=True, nogil=True)
def _factor_nodes(ranks, ip, ix, dt, dtT, s, order, pos, chs, chl, bstart, bl,
                  offI, offX, offU, Finv, Xp, F21p, Up, loc):
    """Factorise the nodes ``ranks`` (increasing: children first). The pattern (ip, ix) is
    symmetric: ``dtT[jj]`` is the value of the transpose of entry jj, A[ix[jj], i] for row i.
    ``loc`` is scratch (n,)."""
    for t in ranks:
        st = s[t]
        e = s[t + 1]
        m = e - st
        b0 = bstart[t]
        k = bstart[t + 1] - b0
        F11 = np.zeros((m, m))
        F12 = np.zeros((m, k))
        F21 = F21p[offX[t]:offX[t + 1]].reshape(k, m)
        F21[:] = 0.0
        F22 = np.zeros((k, k))
        for w in range(k):
            loc[bl[b0 + w]] = w
        for p in range(st, e):  # the original entries in own rows and own columns
            i = order[p]
            li = p - st
            for jj in range(ip[i], ip[i + 1]):
                q = pos[ix[jj]]
                if q >= e:  # a later pixel j: entries (i, j) and, by symmetry, (j, i)
                    F12[li, loc[q]] += dt[jj]
                    F21[loc[q], li] += dtT[jj]
                elif q >= st:
                    F11[li, q - st] += dt[jj]
        for u in range(chs[t], chs[t + 1]):  # extend-add the children's Schur complements
            ct = chl[u]
            cb0 = bstart[ct]
            kc = bstart[ct + 1] - cb0
            o = offU[ct]
            own = 0  # a child's boundary lists this node's own pixels first, then later ones
            while own < kc and bl[cb0 + own] < e:
                own += 1
            for a in range(kc):
                row = o + a * kc
                if a < own:
                    la = bl[cb0 + a] - st
                    for b in range(own):
                        F11[la, bl[cb0 + b] - st] += Up[row + b]
                    for b in range(own, kc):
                        F12[la, loc[bl[cb0 + b]]] += Up[row + b]
                else:
                    la = loc[bl[cb0 + a]]
                    for b in range(own):
                        F21[la, bl[cb0 + b] - st] += Up[row + b]
                    for b in range(own, kc):
                        F22[la, loc[bl[cb0 + b]]] += Up[row + b]
        if m > 0:  # (m = 0: an empty cut line, the halves were apart: pass theirs up)
            Fi = np.linalg.inv(F11)
            Finv[offI[t]:offI[t + 1]] = Fi.ravel()
            if k > 0:
                X = Fi @ F12
                Xp[offX[t]:offX[t + 1]] = X.ravel()
                F22 -= F21 @ X  # this node's Schur complement
        # pushed where its children's were: they are consumed (see _stack_offsets)
        Up[offU[t]:offU[t] + k * k] = F22.ravel()


@njit(cache=True, nogil=True)
def _forward(ranks, z, shared, delta, s, bstart, bl, offI, offX, Finv, F21p):
    """z ← L⁻¹ z over ``ranks``; updates to positions ≥ ``shared`` go to ``delta`` instead
    (positions another thread's nodes also update)."""
    for t in ranks:
        st = s[t]
        m = s[t + 1] - st
        b0 = bstart[t]
        k = bstart[t + 1] - b0
        if m == 0:
            continue
        zo = Finv[offI[t]:offI[t + 1]].reshape(m, m) @ z[st:st + m]
        z[st:st + m] = zo
        if k > 0:
            upd = F21p[offX[t]:offX[t + 1]].reshape(k, m) @ zo
            for w in range(k):
                q = bl[b0 + w]
                if q >= shared:
                    delta[q - shared] -= upd[w]
                else:
                    z[q] -= upd[w]


@njit(cache=True, nogil=True)
def _backward(ranks, z, s, bstart, bl, offX, Xp):
    """z ← U⁻¹ z over ``ranks`` (decreasing: parents first)."""
    for t in ranks:
        st = s[t]
        m = s[t + 1] - st
        b0 = bstart[t]
        k = bstart[t + 1] - b0
        if k > 0:
            xb = np.empty(k)
            for w in range(k):
                xb[w] = z[bl[b0 + w]]
            z[st:st + m] -= Xp[offX[t]:offX[t + 1]].reshape(m, k) @ xb


@njit(cache=True, nogil=True)
def _stack_offsets(runs, chs, chl, kk):
    """Where each node's Schur complement (kk[t] = k² values) lives on a stack per run of ranks
    (runs: list of rank arrays, each run in its own region, in order): a node's children are
    processed just before it (ranks are a postorder), so their complements are the top of the
    stack when it needs them, and its own replaces them. Returns (offsets, total size), or
    total -1 if some run is not such an order."""
    K = len(kk)
    off = np.full(K, -1, np.int64)
    base = 0
    for ranks in runs:
        sp_ = base
        peak = base
        for t in ranks:
            need = 0
            low = sp_
            for u in range(chs[t], chs[t + 1]):
                ct = chl[u]
                if off[ct] >= base:  # a child in this run: its complement must be on top
                    need += kk[ct]
                    low = min(low, off[ct])
            if need and low != sp_ - need:
                return off, -1
            sp_ -= need
            off[t] = sp_
            sp_ += kk[t]
            peak = max(peak, sp_)
        base = peak
    return off, base


@njit(cache=True, nogil=True)
def _branches(parent):
    """Ranks of the nodes under the root's first child, under its second, and the root."""
    K = len(parent)
    br = np.full(K, -1, np.int64)
    kids = np.full(2, -1, np.int64)
    nk = 0
    for v in range(1, K):
        if parent[v] == 0 and nk < 2:
            kids[nk] = v
            nk += 1
    for v in range(1, K):  # parents have smaller ids: one pass in increasing id
        if v == kids[0]:
            br[v] = 0
        elif v == kids[1]:
            br[v] = 1
        else:
            br[v] = br[parent[v]]
    ranks = np.arange(K)
    b = br[K - 1 - ranks]
    return ranks[b == 0], ranks[b == 1], ranks[b == -1]


@njit(cache=True, nogil=True)
def _transpose_map(ip, ix):
    """For a CSR pattern that is symmetric: the position of entry (j, i) for each entry (i, j)."""
    n = len(ip) - 1
    tp = np.empty(ip[n], np.int64)
    for i in range(n):
        for jj in range(ip[i], ip[i + 1]):
            j = ix[jj]
            tp[jj] = -1
            for kk in range(ip[j], ip[j + 1]):
                if ix[kk] == i:
                    tp[jj] = kk
                    break
    return tp


class GridLU:
    """LU of a sparse n×n matrix whose unknowns are pixels at ``rows``/``cols`` and whose
    nonzeros couple only pixels at most one row and one column apart (a symmetric pattern).

    Made from the pattern (CSR ``indptr``/``indices``, and optionally the position of each
    entry's transpose): the dissection and the symbolic factorisation; :meth:`factor` then
    takes the values (in the pattern's order), and :meth:`solve` solves. ``threads=2``
    factorises and solves the two halves under the root separator in parallel."""

    def __init__(self, indptr, indices, rows, cols, leaf: int = 32, threads: int = 1,
                 transpose=None):
        ip = np.ascontiguousarray(indptr, np.int64)
        ix = np.ascontiguousarray(indices)
        if ix.dtype not in (np.int32, np.int64):
            ix = ix.astype(np.int64)
        n = len(ip) - 1
        self.n = n
        self._ip, self._ix = ip, ix
        # where entry (j, i) is, for each entry (i, j); given by callers who know it already
        self._tp = _transpose_map(ip, ix) if transpose is None else transpose
        if (self._tp < 0).any():
            raise ValueError("GridLU needs a structurally symmetric pattern")
        node_of, parent = dissect(np.ascontiguousarray(rows, np.int64),
                                  np.ascontiguousarray(cols, np.int64), leaf)
        self._s = _symbolic(ip, ix, node_of, parent)
        s, order, pos, chs, chl, bstart, bl = self._s
        K = len(s) - 1
        m = np.diff(s)
        k = np.diff(bstart)
        b0, b1, top = _branches(parent) if K > 1 else (np.arange(K), np.arange(0), np.arange(0))
        self.threads = threads if len(b1) else 1
        self._br = (b0, b1, top)
        runs = [b0, b1, top] if self.threads > 1 else [np.concatenate([b0, b1]), top]
        offU, total = _stack_offsets(List(runs), chs, chl, k * k)
        if total < 0:  # not a postorder (cannot happen with dissect's ids): one slot each
            offU, total = np.concatenate([[0], np.cumsum(k * k)])[:-1], int((k * k).sum())
        self._off = (np.concatenate([[0], np.cumsum(m * m)]),
                     np.concatenate([[0], np.cumsum(m * k)]),
                     np.append(offU, total))
        self.shared = int(s[top[0]]) if len(top) else n
        self.nnz = int(self._off[0][-1] + 2 * self._off[1][-1])
        self.stack_size = int(total)
        self.nodes = K

    @classmethod
    def from_matrix(cls, A, rows, cols, leaf: int = 32, threads: int = 1) -> "GridLU":
        A = sp.csr_matrix(A)
        A.sort_indices()
        return cls(A.indptr, A.indices, rows, cols, leaf, threads).factor(A.data)

    def factor(self, data) -> "GridLU":
        data = np.ascontiguousarray(data, np.float64)
        s, order, pos, chs, chl, bstart, bl = self._s
        offI, offX, offU = self._off
        Finv = np.empty(offI[-1])
        Xp = np.empty(offX[-1])
        F21p = np.empty(offX[-1])
        Up = np.empty(offU[-1])
        # the pattern is symmetric: the transpose's values are the same entries, permuted
        args = (self._ip, self._ix, data, data[self._tp],
                s, order, pos, chs, chl, bstart, bl, offI, offX, offU, Finv, Xp, F21p, Up)
        b0, b1, top = self._br
        with one_blas_thread():
            if self.threads > 1:
                with ThreadPoolExecutor(2) as ex:
                    jobs = [ex.submit(_factor_nodes, br, *args, np.empty(self.n, np.int64))
                            for br in (b0, b1)]
                    [j.result() for j in jobs]
            else:
                _factor_nodes(np.concatenate([b0, b1]), *args, np.empty(self.n, np.int64))
            _factor_nodes(top, *args, np.empty(self.n, np.int64))
        self._num = (s, order, bstart, bl, offI, offX, Finv, Xp, F21p)
        return self

    def solve(self, b: np.ndarray) -> np.ndarray:
        with one_blas_thread():
            return self._solve(b)

    def _solve(self, b: np.ndarray) -> np.ndarray:
        s, order, bstart, bl, offI, offX, Finv, Xp, F21p = self._num
        b0, b1, top = self._br
        z = np.asarray(b, dtype=np.float64)[order]
        sh = self.shared
        if self.threads > 1:
            deltas = [np.zeros(self.n - sh), np.zeros(self.n - sh)]
            with ThreadPoolExecutor(2) as ex:
                jobs = [ex.submit(_forward, br, z, sh, dl, s, bstart, bl, offI, offX, Finv, F21p)
                        for br, dl in zip((b0, b1), deltas)]
                [j.result() for j in jobs]
            z[sh:] += deltas[0] + deltas[1]
        else:
            _forward(np.concatenate([b0, b1]), z, self.n, np.zeros(0), s, bstart, bl, offI,
                     offX, Finv, F21p)
        _forward(top, z, self.n, np.zeros(0), s, bstart, bl, offI, offX, Finv, F21p)
        _backward(top[::-1].copy(), z, s, bstart, bl, offX, Xp)
        if self.threads > 1:
            with ThreadPoolExecutor(2) as ex:
                jobs = [ex.submit(_backward, br[::-1].copy(), z, s, bstart, bl, offX, Xp)
                        for br in (b0, b1)]
                [j.result() for j in jobs]
        else:
            _backward(np.concatenate([b0, b1])[::-1].copy(), z, s, bstart, bl, offX, Xp)
        x = np.empty(self.n)
        x[order] = z
        return x
