"""ORB features spread over the image, and stereo matching along rectified rows.

Extraction follows ORB-SLAM's idea (not its code): FAST corners over a scale pyramid (OpenCV's ORB
with a low threshold), then a spatial grid keeps the strongest corners of every cell, so there are
no empty regions and no clumps. Stereo matching takes, for each left feature, the best descriptor
match among right features in the same row band with a plausible disparity, then refines the
disparity to sub-pixel by SAD block matching of an 11×11 window and a parabola fit, and drops
matches whose half windows disagree (occlusion boundaries).
Everything is vectorised over features.
"""
from __future__ import annotations

from dataclasses import dataclass
from operator import attrgetter

import cv2
import numpy as np
from numba import njit

from .runs import rank_in_runs

def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamming distances between descriptor arrays broadcast against each other (…×32 uint8)."""
    a = np.ascontiguousarray(a).view(np.uint64)  # 4 words per descriptor
    b = np.ascontiguousarray(b).view(np.uint64)
    return np.bitwise_count(np.bitwise_xor(a, b)).sum(-1, dtype=np.int32)


@dataclass
class Features:
    xy: np.ndarray  # (N, 2) float32 pixel positions (level-0 coordinates)
    octave: np.ndarray  # (N,) pyramid level
    desc: np.ndarray  # (N, 32) uint8

    def __len__(self) -> int:
        return len(self.xy)

    @staticmethod
    def empty() -> "Features":
        return Features(np.zeros((0, 2), np.float32), np.zeros(0, np.int32),
                        np.zeros((0, 32), np.uint8))


@dataclass
class ORBParams:
    n_features: int = 2000
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 12
    cell: int = 32  # grid cell size, pixels
    oversample: float = 2.0  # corners detected per corner kept (the grid picks among them)
    fast_threshold_high: int = 0  # > 0: try this threshold first; the low one unless it
    # finds every corner the extractor keeps (n_features · oversample, before the grid)
    fast_threshold_min: int = 0  # > 0: a bare frame (under min_corners corners) is searched again
    min_corners: int = 400  # ... at this lower threshold (faint texture: a grey cabinet, tiles);
    # corners per 640×480 image, scaled with the image area


_RESPONSE, _OCTAVE = attrgetter("response"), attrgetter("octave")  # (faster than a lambda)


class ORBExtractor:
    ONE_PASS_UP_TO = 1.3  # corners found per corner kept (see __call__)
    HIGH_FILL = 1.0  # the high threshold is taken where it finds this fraction of all the
    # corners the extractor keeps (n_features · oversample, before the grid picks). 0.75
    # takes 17-30 % of the rendered rooms' images at 20, the rest at 7: lap-1 ATE without
    # loop closing 1.0 / 0.75, living room 0.0199 / 0.0203 m, seed 31 0.0265 / 0.028, seed 71
    # 0.0150 / 0.0156, corridor seed 51 0.078 / 0.096, corridor seed 9 0.248 / 0.245
    HIGH_RETRY = 30  # an image with too few corners at the high threshold: the next this many
    # go straight to the low one (rooms of faint texture would pay for two passes every image)

    def __init__(self, p: ORBParams | None = None):
        self.p = p or ORBParams()
        p = self.p
        self._last_found = 0  # corners the last image gave (one extractor per camera)
        self._skip_high = 0  # images left before the high threshold is tried again

        def orb(threshold):  # one OpenCV ORB per FAST threshold, otherwise alike
            return cv2.ORB_create(nfeatures=int(p.n_features * p.oversample),
                                  scaleFactor=p.scale_factor, nlevels=p.n_levels,
                                  fastThreshold=threshold, edgeThreshold=19, patchSize=31)

        self.orb = orb(p.fast_threshold)
        self.orb_high = orb(p.fast_threshold_high) if p.fast_threshold_high > 0 else None
        self.orb_min = orb(p.fast_threshold_min) if p.fast_threshold_min > 0 else None
        self.scales = (p.scale_factor ** np.arange(p.n_levels)).astype(np.float32)
        self.sigma2 = self.scales ** 2  # measurement variance per level (pixels²)

    def __call__(self, gray: np.ndarray) -> Features:
        p = self.p
        # Descriptors: of every corner found, in the same pass (one pyramid), where the last
        # image gave few more corners than the grid keeps; else of the grid's pick only,
        # by a second pass that builds and blurs the pyramid again. The same descriptors
        # either way. One thread, per image: living room 640×480 (~2000 corners found) 6.4
        # -> 5.4 ms in one pass, office 4.4 -> 3.4; KITTI 1241×376 (4000 found) 18.3 -> 19.4
        # ms in one pass: two passes there
        one_pass = self._last_found <= self.ONE_PASS_UP_TO * p.n_features
        detect = ((lambda orb: orb.detectAndCompute(gray, None)) if one_pass
                  else (lambda orb: (orb.detect(gray, None), None)))
        kps, desc = ((), None)
        if self.orb_high is not None and self._skip_high == 0:
            kps, desc = detect(self.orb_high)
        if len(kps) < int(self.HIGH_FILL * p.n_features * p.oversample):
            if self.orb_high is not None:  # too few at the high threshold: not tried again
                self._skip_high = self.HIGH_RETRY if self._skip_high == 0 else self._skip_high - 1
            kps, desc = detect(self.orb)
        if self.orb_min is not None and len(kps) < p.min_corners * gray.size / (640 * 480):
            kps, desc = detect(self.orb_min)
        self._last_found = len(kps)
        if not kps:
            return Features.empty()
        xy = cv2.KeyPoint_convert(kps)
        resp = np.fromiter(map(_RESPONSE, kps), np.float32, len(kps))
        H, W = gray.shape
        gx, gy = max(1, W // p.cell), max(1, H // p.cell)
        cell = (np.minimum((xy[:, 1] * gy / H).astype(int), gy - 1) * gx
                + np.minimum((xy[:, 0] * gx / W).astype(int), gx - 1))
        # rank of each corner inside its cell by response; keep a fair share per cell first
        order = np.lexsort((-resp, cell))
        rank = np.empty(len(order), int)
        rank[order] = rank_in_runs(cell[order])[0]
        # round robin over cells: every cell's best corner, then every cell's second best, ...
        key = rank * 1e9 - resp
        pick = np.sort(np.argsort(key)[:p.n_features])
        kps = [kps[i] for i in pick.tolist()]
        if desc is not None:
            desc = desc[pick]
        else:
            kps, desc = self.orb.compute(gray, kps)
            if desc is None or not kps:
                return Features.empty()
        return Features(cv2.KeyPoint_convert(kps).astype(np.float32),
                        np.fromiter(map(_OCTAVE, kps), np.int32, len(kps)), desc)


@njit(cache=True, nogil=True)
def popcount64(x):
    """Set bits of a uint64 (numba; SWAR)."""
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@njit(cache=True, nogil=True)
def hamming256(a, i, b, j):
    """Hamming distance between descriptor rows a[i] and b[j] (numba; 4 uint64 words each)."""
    h = 0
    for w in range(4):
        h += popcount64(a[i, w] ^ b[j, w])
    return h


@njit(cache=True, nogil=True)
def _two_nearest_kernel(a, b, best, d1, d2):
    for i in range(a.shape[0]):
        b1, b2, bi = 1 << 30, 1 << 30, -1
        for j in range(b.shape[0]):
            h = hamming256(a, i, b, j)
            if h < b1:
                b1, b2, bi = h, b1, j
            elif h < b2:
                b2 = h
        best[i], d1[i], d2[i] = bi, b1, b2


def two_nearest(a: np.ndarray, b: np.ndarray):
    """Brute-force descriptor matching (OpenCV's BFMatcher.knnMatch with k=2, Hamming), in
    one thread without the GIL: for each row of ``a`` (N×32 uint8), the index of the nearest
    row of ``b`` and the two smallest distances (the second 2**30 where ``b`` has one row).
    Of rows at one distance it names the first; a ratio test rejects such a tie whichever it
    names. ~3x faster than OpenCV's (1900 × 2000 descriptors: 6 against 20 ms a thread)."""
    a = np.ascontiguousarray(a).view(np.uint64)
    b = np.ascontiguousarray(b).view(np.uint64)
    best = np.empty(len(a), np.int64)
    d1 = np.empty(len(a), np.int64)
    d2 = np.empty(len(a), np.int64)
    _two_nearest_kernel(a, b, best, d1, d2)
    return best, d1, d2


@njit(cache=True, nogil=True)
def _row_candidates(lxy, loct, ldesc, rxy, roct, rdesc, order, lo, hi, max_cands, max_disp):
    """Stereo matching's search along the row: for each left feature, the right features
    ``order[lo:hi]`` (at most ``max_cands``; those sorted by y inside its band) with a
    disparity in [0, max_disp) and a pyramid level at most one apart; the nearest descriptor
    (the first of equals) and the nearest among the others more than 3 px away from it.
    Returns (best right index or -1, its distance, that second distance); 999 = none."""
    n = lxy.shape[0]
    best = np.full(n, -1, np.int64)
    d_best = np.full(n, 999, np.int32)
    second = np.full(n, 999, np.int32)
    md = np.float32(max_disp)
    dist = np.empty(max_cands, np.int32)
    for i in range(n):
        end = min(hi[i], lo[i] + max_cands)
        m = end - lo[i]
        b, bj = 999, -1
        for s in range(m):
            c = order[lo[i] + s]
            d = lxy[i, 0] - rxy[c, 0]
            dist[s] = 999
            if d >= 0 and d < md and abs(roct[c] - loct[i]) <= 1:
                h = hamming256(ldesc, i, rdesc, c)
                dist[s] = h
                if h < b:
                    b, bj = h, c
        if bj < 0:
            continue
        sec = 999
        xb = rxy[bj, 0]
        for s in range(m):
            if dist[s] < sec and abs(rxy[order[lo[i] + s], 0] - xb) > np.float32(3.0):
                sec = dist[s]
        best[i], d_best[i], second[i] = bj, b, sec
    return best, d_best, second


@njit(cache=True, nogil=True)
def _window_ref(img, sums, x, y, w, zmean):
    """What a window's pixels are taken relative to, and their scale: the window's sum with
    every pixel counted (2w+1)² times (zero-mean windows, from the integral image ``sums``),
    or its centre pixel (ORB-SLAM's illumination rule) with every pixel counted once."""
    if zmean:
        return (np.int32(sums[y + w + 1, x + w + 1] - sums[y - w, x + w + 1]
                         - sums[y + w + 1, x - w] + sums[y - w, x - w]),
                np.int32((2 * w + 1) * (2 * w + 1)))
    return np.int32(img[y, x]), np.int32(1)


@njit(cache=True, nogil=True)
def _sad_profile(left_img, right_img, left_sums, right_sums, xi, yi, xr, w, L, zmean):
    """Stereo refinement's SAD profile: for each match (left pixel xi, yi; right column xr),
    the SAD between the left (2w+1)² window and the right one centred at xr + k - L, each less
    its own mean (``zmean``; in units of 1/(2w+1)² grey level) or its centre pixel, for
    k = 0 … 2L; and the same for the four half windows (left, right, top and bottom, each with
    the centre row or column). Returns (sad (n, 2L+1), halves (4, n, 2L+1))."""
    n = xi.shape[0]
    K = 2 * L + 1
    S = 2 * w + 1
    sad = np.zeros((n, K), np.int32)
    halves = np.zeros((4, n, K), np.int32)
    lp = np.empty((S, S), np.int32)
    col = np.empty(S, np.int32)
    for i in range(n):
        x, y, r = xi[i], yi[i], xr[i]
        cl, m = _window_ref(left_img, left_sums, x, y, w, zmean)
        for a in range(S):
            for b in range(S):
                lp[a, b] = m * np.int32(left_img[y - w + a, x - w + b]) - cl
        for k in range(K):
            c0 = r + k - L - w
            cr, _ = _window_ref(right_img, right_sums, r + k - L, y, w, zmean)
            col[:] = 0
            th = 0
            bh = 0
            for a in range(S):
                row = 0
                for b in range(S):
                    d = lp[a, b] - m * np.int32(right_img[y - w + a, c0 + b]) + cr
                    d = abs(d)
                    row += d
                    col[b] += d
                if a <= w:
                    th += row
                if a >= w:
                    bh += row
            lh = 0
            for b in range(w + 1):
                lh += col[b]
            rh = 0
            for b in range(w, S):
                rh += col[b]
            halves[0, i, k] = lh
            halves[1, i, k] = rh
            halves[2, i, k] = th
            halves[3, i, k] = bh
            tot = 0
            for b in range(S):
                tot += col[b]
            sad[i, k] = tot
    return sad, halves


@njit(cache=True, nogil=True)
def _fits_elsewhere(left_img, right_img, left_sums, right_sums, xi, yi, dmatch, cost, dmax,
                    gap, w, zmean):
    """For each match (left pixel xi, yi; integer disparity dmatch; SAD ``cost`` as
    :func:`_sad_profile` computes it), whether some disparity 0 … dmax more than ``gap`` pixels
    from dmatch has a lower SAD: the match is one copy of a repeated texture, and another
    copy fits the left window better."""
    n = xi.shape[0]
    S = 2 * w + 1
    out = np.zeros(n, np.bool_)
    lp = np.empty((S, S), np.int32)
    for i in range(n):
        x, y = xi[i], yi[i]
        cl, m = _window_ref(left_img, left_sums, x, y, w, zmean)
        for a in range(S):
            for b in range(S):
                lp[a, b] = m * np.int32(left_img[y - w + a, x - w + b]) - cl
        for D in range(0, min(dmax[i], x - w) + 1):
            if abs(D - dmatch[i]) <= gap:
                continue
            c0 = x - D - w
            cr, _ = _window_ref(right_img, right_sums, x - D, y, w, zmean)
            tot = 0
            for a in range(S):
                for b in range(S):
                    tot += abs(lp[a, b] - m * np.int32(right_img[y - w + a, c0 + b]) + cr)
                if tot >= cost[i]:
                    break
            if tot < cost[i]:
                out[i] = True
                break
    return out


GRID_CELL = 16.0  # pixels: the cell of FeatureGrid


@njit(cache=True, nogil=True)
def _grid_build(xy, cell):
    """Features bucketed by cell (a counting sort): per cell the start of its run in
    ``members`` (features in index order), the grid's size and origin."""
    n = xy.shape[0]
    x0, y0 = xy[:, 0].min(), xy[:, 1].min()
    gx = int((xy[:, 0].max() - x0) / cell) + 1
    gy = int((xy[:, 1].max() - y0) / cell) + 1
    cid = np.empty(n, np.int64)
    start = np.zeros(gx * gy + 1, np.int64)
    for j in range(n):
        cid[j] = int((xy[j, 1] - y0) / cell) * gx + int((xy[j, 0] - x0) / cell)
        start[cid[j] + 1] += 1
    for c in range(gx * gy):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    members = np.empty(n, np.int64)
    for j in range(n):
        members[fill[cid[j]]] = j
        fill[cid[j]] += 1
    return start, members, gx, gy, x0, y0


@njit(cache=True, nogil=True)
def _grid_nearest(start, members, gx, gy, x0, y0, cell, xy, q, qr, k):
    """For each query point q[i], its k nearest features within qr[i] pixels (inclusive),
    nearest first (the lower index first among equals): indices (n pads a short row) and
    distances (inf pads), as a k-d tree's bounded k-nearest query gives them."""
    n, m = xy.shape[0], q.shape[0]
    nb = np.full((m, k), n, np.int64)
    nd = np.full((m, k), np.inf)
    for i in range(m):
        qx, qy, r = q[i, 0], q[i, 1], qr[i]
        c0 = max(int(np.floor((qx - r - x0) / cell)), 0)
        c1 = min(int(np.floor((qx + r - x0) / cell)), gx - 1)
        r0 = max(int(np.floor((qy - r - y0) / cell)), 0)
        r1 = min(int(np.floor((qy + r - y0) / cell)), gy - 1)
        r2, cnt = r * r, 0
        for row in range(r0, r1 + 1):
            for col in range(c0, c1 + 1):
                c = row * gx + col
                for a in range(start[c], start[c + 1]):
                    j = members[a]
                    dx, dy = xy[j, 0] - qx, xy[j, 1] - qy
                    d2 = dx * dx + dy * dy
                    if d2 > r2:
                        continue
                    if cnt == k:  # the row is full: only a nearer one gets in
                        if d2 > nd[i, k - 1] or (d2 == nd[i, k - 1] and j > nb[i, k - 1]):
                            continue
                    else:
                        cnt += 1
                    # insertion into the sorted row (squared distances for now)
                    pos = cnt - 1
                    while pos > 0 and (nd[i, pos - 1] > d2
                                       or (nd[i, pos - 1] == d2 and nb[i, pos - 1] > j)):
                        nd[i, pos], nb[i, pos] = nd[i, pos - 1], nb[i, pos - 1]
                        pos -= 1
                    nd[i, pos], nb[i, pos] = d2, j
        for a in range(cnt):
            nd[i, a] = np.sqrt(nd[i, a])
    return nb, nd


class FeatureGrid:
    """A frame's features indexed by a grid of ``GRID_CELL`` pixel cells, for the bounded
    k-nearest queries of projection search (ORB-SLAM's GetFeaturesInArea, nearest first).
    The neighbours a k-d tree gives (scipy's cKDTree, used before), but where ORB found one
    corner at two pyramid levels (the same place, the same distance) the lower index comes
    first, where the tree's order was its own. A query searches only the cells its radius
    reaches: projection search over the rendered living room seed 31 (607 frames, 1216
    searches) 2.8-2.9 -> 1.85-2.25 s; a 640×480 frame of 2000 features, 740 points within
    15 px: 0.88 -> 0.10 ms (within 54 px, the widest motion window: 1.6 -> 1.2 ms)."""

    def __init__(self, xy: np.ndarray):
        self.xy = np.ascontiguousarray(xy, dtype=np.float64)
        self.n = len(self.xy)
        if self.n:
            self._grid = _grid_build(self.xy, GRID_CELL)

    def nearest(self, q: np.ndarray, radius: np.ndarray, k: int):
        """(indices, distances), each (len(q), k): the k nearest features within ``radius``
        (per query) of each query point, nearest first; index ``n`` and distance inf pad."""
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 2)
        r = np.broadcast_to(np.asarray(radius, np.float64), (len(q),)).copy()
        if self.n == 0:
            return np.full((len(q), k), 0, np.int64), np.full((len(q), k), np.inf)
        return _grid_nearest(*self._grid, GRID_CELL, self.xy, q, r, k)


@njit(cache=True, nogil=True)
def window_matches(nb, nd, qur, qoct, qdesc, xy, octave, ur, taken, desc, scales, radius,
                   max_hamming, ratio):
    """For each projected point, the feature it matches in its window, or -1.

    ``nb``/``nd``: each point's candidate features and their distances (pixels) to it,
    nearest first, as :meth:`FeatureGrid.nearest` gives them (an index >= the number of
    features pads a short row). A candidate is in the window when within ``radius`` · scale
    of the point's pyramid level ``qoct`` (of the feature's where that is -1), within one
    level of it, with a right-image x that agrees with the point's predicted ``qur`` (or
    none), and not ``taken``. The match is the candidate of smallest Hamming distance (the
    first of equals) if that is at most ``max_hamming`` and under ``ratio`` × the smallest
    among the candidates more than 3 px from it (999 for candidates out of the window).
    Returns (feature per point, its Hamming distance)."""
    m, k = nb.shape
    n = xy.shape[0]
    out = np.full(m, -1, np.int64)
    out_d = np.full(m, 999, np.int32)
    hd = np.empty(k, np.int32)
    for q in range(m):
        po = qoct[q]
        best, arg = 1 << 20, 0
        for a in range(k):
            j = nb[q, a]
            hd[a] = 999
            if j >= n:
                continue
            if po >= 0:
                if abs(octave[j] - po) > 1:
                    continue
                r = radius * scales[po]
            else:
                r = radius * scales[octave[j]]
            if nd[q, a] > r or taken[j]:
                continue
            if ur[j] >= 0 and abs(qur[q] - ur[j]) > r:
                continue
            hd[a] = hamming256(qdesc, q, desc, j)
        for a in range(k):
            if hd[a] < best:
                best, arg = hd[a], a
        jb = nb[q, arg]
        if jb >= n:  # (no candidate at all)
            continue
        second = 999
        for a in range(k):
            j = nb[q, a]
            if j >= n:
                continue
            dx, dy = xy[j, 0] - xy[jb, 0], xy[j, 1] - xy[jb, 1]
            if dx * dx + dy * dy > 9.0 and hd[a] < second:
                second = hd[a]
        if best <= max_hamming and best < ratio * second:
            out[q], out_d[q] = jb, best
    return out, out_d


def warm_up() -> None:
    """Load (or compile, the first time) the numba kernels of :func:`stereo_match` and
    :func:`two_nearest` now, with the argument types they pass, so that the first frame does
    not pay for it (~0.5 s)."""
    z, u8 = np.zeros, np.uint8
    im, sums, i8 = z((1, 1), u8), z((2, 2), np.int32), z(0, np.int64)
    for zmean in (True, False):
        _sad_profile(im, im, sums, sums, i8, i8, i8, 5, 5, zmean)
        _fits_elsewhere(im, im, sums, sums, i8, i8, i8, z(0, np.int32), i8, 44, 5, zmean)
    f2, i4, d4 = z((0, 2), np.float32), z(0, np.int32), z((0, 4), np.uint64)
    _row_candidates(f2, i4, d4, f2, i4, d4, i8, i8, i8, 48, 1.0)
    window_matches(z((0, 12), np.int64), z((0, 12)), z(0), i8, d4, f2, i4, z(0, np.float32),
                   z(0, bool), d4, z(8), 15.0, 80, 0.85)
    two_nearest(z((1, 32), u8), z((1, 32), u8))
    FeatureGrid(z((1, 2), np.float32)).nearest(z((1, 2)), z(1), 12)


def stereo_match(left: Features, right: Features, left_img: np.ndarray, right_img: np.ndarray,
                 bf: float, scales: np.ndarray, max_dist: int = 64, min_depth: float = 0.1,
                 max_cands: int = 48, ratio: float = 0.8,
                 max_half_spread: int | None = 1,
                 repeat_gap: int | None = 44,
                 window_mean: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Right-image x (``ur``) and depth for each left feature; -1 and 0 where unmatched.

    ``max_half_spread``: the four half windows (left, right, top and bottom 11×6 halves of the
    SAD window) must put their own best offsets within this many pixels of each other (None:
    no check). Where a window straddles an occlusion boundary the halves see different
    depths: such corners (T-junctions of a foreground edge over a background one) are no
    fixed 3D point; tracked as one, they slide and shrink the estimated motion (lap-1 scale
    measured on rendered worlds: 1.2 % short in the living room, 2.1 % in the office).

    ``repeat_gap``: a match is dropped where some disparity more than this many pixels away
    (within 0 … twice the match's plus the refinement's reach: from about half its depth to
    infinity) gives the left window a lower SAD than the match itself (None: no check). On a
    repeated texture (tiles, a poster hung in a grid, shelving) whose copy's corner is the only
    one on the row, because the true partner's corner was not detected in the right image, the
    copy passes the descriptor ratio test and the local refinement, one period off: on a
    rendered corridor, 18 % of one frame's stereo matches, all at +120 or +240 px (the tile
    period). The default, four window widths, is well above the distances where a window
    resembles nearby texture (KITTI seq1_51, four frames: 1 % of the matches have a
    better-fitting disparity, all 5-38 px away; they are kept) and below the periods that
    fool the matcher.

    ``window_mean``: the SAD compares windows less their own mean (True) or less their centre
    pixel (False, ORB-SLAM's rule). Both are blind to a brightness offset between the
    cameras; the centre pixel of a corner's window is the least stable pixel in it, and it
    moves as the right window slides, tilting the SAD curve: against rendered depth (living
    room) the centre rule's disparities are 0.03-0.06 px short for corners from pyramid levels
    1-5 and its median error is 0.14-0.17 px, against 0.00-0.01 px and 0.08 px with the mean.
    On KITTI seq1_51 the mean gives disparities 0.05-0.10 px larger at levels 2-4. The
    occlusion check's half windows keep the centre rule either way. Off by default: the
    trajectories are better on some sequences, worse on others (see ``TrackerParams``).

    The windows are compared at level 0 whatever the corner's pyramid level. Measured and left
    out (S35): ORB-SLAM's way, at the corner's own level (disparity = scale × the level's):
    3-5 % more matches, but a median error against rendered depth of 0.20-0.25 px instead of
    0.15-0.17, and odometry worse on six of seven renders (ATE without loop closing: living
    room 3 laps 0.063 → 0.084 m, office 0.087 → 0.141, corridor seed 9 0.338 → 0.426, seed 51
    0.223 → 0.302, office seed 41 0.304 → 0.383, living room seed 71 0.036 → 0.044; seed 31
    as before); KITTI seq1_51 0.0245 → 0.037 m, started 1-6 frames later 0.071-0.088 →
    0.039-0.075."""
    n = len(left)
    ur = np.full(n, -1.0, np.float32)
    depth = np.zeros(n, np.float32)
    if n == 0 or len(right) == 0:
        return ur, depth
    H, W = left_img.shape
    max_disp = bf / min_depth
    order = np.argsort(right.xy[:, 1], kind="stable")
    ry = right.xy[order, 1]
    band = 2.0 * scales[left.octave]
    lo = np.searchsorted(ry, left.xy[:, 1] - band, "left")
    hi = np.searchsorted(ry, left.xy[:, 1] + band, "right")
    best, d_best, second = _row_candidates(
        left.xy, left.octave, np.ascontiguousarray(left.desc).view(np.uint64), right.xy,
        right.octave, np.ascontiguousarray(right.desc).view(np.uint64), order, lo, hi,
        max_cands, max_disp)
    # ambiguity (repeated texture along the row): the best match must be clearly better than
    # any candidate elsewhere on the row (the same corner at another pyramid level is no rival)
    good = np.flatnonzero((d_best <= max_dist) & (d_best < ratio * second))
    if good.size == 0:
        return ur, depth
    # sub-pixel refinement: SAD of an 11×11 window at 11 offsets around the match, parabola fit
    w, L = 5, 5
    xi = np.round(left.xy[good, 0]).astype(int)
    yi = np.round(left.xy[good, 1]).astype(int)
    xr = np.round(right.xy[best[good], 0]).astype(int)
    inside = (yi - w >= 0) & (yi + w < H) & (xi - w >= 0) & (xi + w < W) & \
        (xr - w - L >= 0) & (xr + w + L < W)
    good, xi, yi, xr = good[inside], xi[inside], yi[inside], xr[inside]
    if good.size == 0:
        return ur, depth
    if window_mean:  # integral images: every window's sum in four look-ups
        left_sums, right_sums = cv2.integral(left_img), cv2.integral(right_img)
    else:
        left_sums = right_sums = np.zeros((1, 1), np.int32)
    sad, halves = _sad_profile(left_img, right_img, left_sums, right_sums, xi, yi, xr, w, L,
                               window_mean)
    if window_mean and max_half_spread is not None:
        # the occlusion check keeps the centre rule: halves less the whole window's mean pass
        # most T-junctions (living room, 12 frames: 1444 matches at depth edges kept against
        # 1274 by the centre rule, 1472 with no check)
        _, halves = _sad_profile(left_img, right_img, left_sums, right_sums, xi, yi, xr, w, L,
                                 False)
    kbest = sad.argmin(1)
    interior = (kbest > 0) & (kbest < 2 * L)
    kb = np.clip(kbest, 1, 2 * L - 1)
    r = np.arange(len(good))
    d1, d2, d3 = sad[r, kb - 1], sad[r, kb], sad[r, kb + 1]
    den = 2.0 * (d1 + d3 - 2.0 * d2)
    delta = np.where(den > 0, (d1 - d3) / np.where(den > 0, den, 1), 0.0)
    # the window was centred on the rounded left x: the disparity is from there, and the
    # right x follows the left keypoint's sub-pixel position
    dsp = xi - (xr + (kb - L) + delta)
    x_right = left.xy[good, 0] - dsp
    valid = interior & (np.abs(delta) <= 1) & (dsp > 0.01) & (dsp < max_disp)
    # photometric outliers (ORB-SLAM's rule): SAD cost above 1.5 · 1.4 · median is dropped
    cost = sad[r, kbest]
    if valid.any():
        valid &= cost <= 2.1 * np.median(cost[valid])
    if repeat_gap is not None and valid.any():  # repeated texture (see the docstring)
        v = np.flatnonzero(valid)
        dm = xi[v] - (xr[v] + kbest[v] - L)
        valid[v[_fits_elsewhere(left_img, right_img, left_sums, right_sums, xi[v], yi[v], dm,
                                cost[v], 2 * dm + 2 * L, repeat_gap, w, window_mean)]] = False
    if max_half_spread is not None:  # occlusion boundaries
        hb = halves.argmin(2)
        valid &= np.maximum(np.abs(hb[0] - hb[1]), np.abs(hb[2] - hb[3])) <= max_half_spread
    g = good[valid]
    ur[g] = x_right[valid]
    depth[g] = bf / dsp[valid]
    return ur, depth
