"""Place recognition without a vocabulary download: a bag of binary words learnt from the map's
own keyframe descriptors (hierarchical k-majority clustering, as DBoW2 builds its trees), TF-IDF
weights, an inverted index, and DBoW2's L1 score. The vocabulary is retrained as the map grows
(and every keyframe re-indexed: a few milliseconds per keyframe); it is plain arrays, so it is
saved in the map file.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit

from .features import hamming256

@dataclass
class Vocabulary:
    """A k-ary tree of binary centres. ``centres[node]`` for every node; ``children[node]`` the
    node ids of its children (-1 where none); leaves are words (``word_of[node]``, -1 inside)."""
    k: int
    levels: int
    centres: np.ndarray  # (n_nodes, 32) uint8
    children: np.ndarray  # (n_nodes, k) int32
    word_of: np.ndarray  # (n_nodes,) int32

    @property
    def n_words(self) -> int:
        return int(self.word_of.max()) + 1 if len(self.word_of) else 0

    @staticmethod
    def train(desc: np.ndarray, k: int = 16, levels: int = 3, iters: int = 5,
              seed: int = 0) -> "Vocabulary":
        rng = np.random.default_rng(seed)
        centres = [np.zeros(32, np.uint8)]
        children = [[-1] * k]
        word_of = [-1]
        stack = [(0, np.arange(len(desc)), 0)]
        while stack:
            node, idx, depth = stack.pop()
            if depth == levels or len(idx) <= k:
                continue
            d = desc[idx]
            # seeds: distinct random descriptors, then k-majority iterations
            C, a = _k_majority(np.ascontiguousarray(d), d[rng.choice(len(d), k, replace=False)],
                               iters)
            for j in range(len(C)):
                child = len(centres)
                centres.append(C[j])
                children.append([-1] * k)
                word_of.append(-1)
                children[node][j] = child
                stack.append((child, idx[a == j], depth + 1))
        children = np.array(children, np.int32)
        word_of = np.array(word_of, np.int32)
        leaves = np.flatnonzero((children < 0).all(1))
        leaves = leaves[leaves != 0] if len(leaves) > 1 else leaves
        word_of[leaves] = np.arange(len(leaves))
        return Vocabulary(k, levels, np.stack(centres), children, word_of)

    def words(self, desc: np.ndarray) -> np.ndarray:
        """Word id of each descriptor (the tree descended, numba)."""
        if len(desc) == 0:
            return np.zeros(0, np.int32)
        return _descend(_words64(np.ascontiguousarray(desc)), _words64(self.centres),
                        self.children, self.word_of, self.levels)

    def to_arrays(self, prefix: str = "voc_") -> dict:
        return {prefix + "centres": self.centres, prefix + "children": self.children,
                prefix + "word_of": self.word_of,
                prefix + "shape": np.array([self.k, self.levels], np.int64)}

    @staticmethod
    def from_arrays(a: dict, prefix: str = "voc_") -> "Vocabulary":
        k, levels = (int(x) for x in a[prefix + "shape"])
        return Vocabulary(k, levels, a[prefix + "centres"], a[prefix + "children"],
                          a[prefix + "word_of"])


@njit(cache=True, nogil=True)
def _words64(d8):
    """Descriptor rows (n×32 uint8) as n×4 uint64 words, for :func:`hamming256`."""
    out = np.zeros((d8.shape[0], 4), np.uint64)
    for i in range(d8.shape[0]):
        for b in range(32):
            out[i, b >> 3] |= np.uint64(d8[i, b]) << np.uint64(8 * (b & 7))
    return out


@njit(cache=True, nogil=True)
def _assign(d, C64):
    """Index of the nearest centre (Hamming; the first of equals) of each descriptor."""
    a = np.empty(d.shape[0], np.int64)
    for i in range(d.shape[0]):
        best, arg = 1 << 20, 0
        for c in range(C64.shape[0]):
            h = hamming256(d, i, C64, c)
            if h < best:
                best, arg = h, c
        a[i] = arg
    return a


@njit(cache=True, nogil=True)
def _k_majority(bytes_, seeds, iters):
    """k-majority clustering of descriptors (n×32 uint8) from the centres ``seeds`` (k×32
    uint8): each centre bit is the majority of its cluster's bits (a cluster left empty keeps
    its centre). Returns (centres k×32 uint8, final assignment)."""
    k = seeds.shape[0]
    C = seeds.copy()
    d = _words64(bytes_)
    for _ in range(iters):
        a = _assign(d, _words64(C))
        count = np.zeros(k, np.int64)
        ones = np.zeros((k, 256), np.int64)  # set bits per cluster, bit 7 of byte 0 first
        for i in range(d.shape[0]):
            c = a[i]
            count[c] += 1
            for b in range(32):
                v = bytes_[i, b]
                for t in range(8):
                    ones[c, b * 8 + t] += (v >> (7 - t)) & 1
        for c in range(k):
            if count[c] == 0:
                continue
            for b in range(32):
                v = 0
                for t in range(8):
                    if 2 * ones[c, b * 8 + t] > count[c]:
                        v |= 1 << (7 - t)
                C[c, b] = v
    return C, _assign(d, _words64(C))


@njit(cache=True, nogil=True)
def _descend(d, centres, children, word_of, levels):
    """Word of each descriptor: from the root, always to the nearest child centre (the first
    of equals) until a leaf."""
    out = np.empty(d.shape[0], np.int32)
    for i in range(d.shape[0]):
        node = 0
        for _ in range(levels + 1):
            best, nxt = 1 << 20, -1
            for m in range(children.shape[1]):
                c = children[node, m]
                if c < 0:
                    continue
                h = hamming256(d, i, centres, c)
                if h < best:
                    best, nxt = h, c
            if nxt < 0:
                break
            node = nxt
        out[i] = word_of[node]
    return out


def warm_up() -> None:
    """Load (or compile) the numba kernels now (see features.warm_up)."""
    Vocabulary.train(np.zeros((40, 32), np.uint8) + np.arange(40, dtype=np.uint8)[:, None],
                     k=4, levels=1, iters=1).words(np.zeros((1, 32), np.uint8))


class PlaceIndex:
    """Keyframe bag-of-words vectors (TF-IDF, L1-normalised) and DBoW2's L1 score
    s(a, b) = Σ min(a_i, b_i) (1 = same words, 0 = none shared). IDF weights are fixed when the
    vocabulary is trained (as in DBoW2); the vocabulary is retrained, and every keyframe
    re-indexed, when the keyframe count has grown ``regrow``× since the last training."""

    def __init__(self, min_train: int = 8, regrow: float = 2.0, max_train_desc: int = 20000,
                 k: int = 16, levels: int = 3, pool=None):
        self.min_train, self.regrow, self.max_train_desc = min_train, regrow, max_train_desc
        self.k, self.levels = k, levels
        self.voc: Vocabulary | None = None
        self.idf = np.zeros(0)
        self.kf_ids: list = []
        self.kf_desc: list = []
        self._vec: list = []  # per keyframe: (word ids, weights)
        self._matrix = None  # CSC, rows = keyframes with a vector
        self._trained_on = 0
        self.pool = pool  # an executor: (re)training runs there, adopted when done
        self._job = None
        self._job_due = 0  # keyframe count at which the running training is adopted
        self._ready = None  # its result once done, indexing the keyframes come since

    def __len__(self) -> int:
        return len(self.kf_ids)

    def add(self, kf_id: int, desc: np.ndarray) -> None:
        # a background training is adopted a fixed number of keyframes after it started
        # (a quarter of those it learns from, at least 8): the same vocabulary at the same
        # keyframe in every run, whatever the thread timing, and time enough for it to
        # finish (joined at the next keyframe, the tracking thread waited up to 1.8 s)
        if self._job is not None and len(self.kf_ids) >= self._job_due:
            self.poll(wait=True)
        self.kf_ids.append(kf_id)
        self.kf_desc.append(desc)
        due = (len(self.kf_ids) >= self.min_train if self.voc is None
               else len(self.kf_ids) >= self.regrow * self._trained_on)
        if self.voc is not None:
            self._vec.append(self.vector(desc))
            self._matrix = None
        if self._job is not None and self._job.done():
            # the next vocabulary is ready, adopted only at its keyframe: the keyframes come
            # since it was trained are indexed with it now, as they come, not all at adoption
            self._ready = self._ready or self._job.result()
            voc, idf, vecs, _ = self._ready
            vecs.extend(_vector(voc, idf, d) for d in self.kf_desc[len(vecs):])
        if due and self._job is None:
            if self.pool is None:
                self._adopt(*_train(list(self.kf_desc), self.max_train_desc, self.k,
                                    self.levels))
            else:
                # (the keyframes added while it trains are indexed there too, as many as
                # have come when it is done)
                self._job = self.pool.submit(_train, list(self.kf_desc), self.max_train_desc,
                                             self.k, self.levels, later=self.kf_desc)
                self._job_due = len(self.kf_ids) + max(8, len(self.kf_ids) // 4)

    def poll(self, wait: bool = False) -> None:
        """Adopt a vocabulary trained in the background, when it is ready."""
        if self._job is not None and (wait or self._job.done()):
            job, self._job = self._job, None
            ready, self._ready = self._ready, None
            self._adopt(*(ready or job.result()))

    def _adopt(self, voc, idf, vecs, n_trained):
        """Switch to a new vocabulary: its IDF and the vectors of the first keyframes (those
        it was trained on, and those training indexed after); the rest are indexed here."""
        self.voc, self.idf = voc, idf
        self._trained_on = n_trained
        self._vec = list(vecs) + [self.vector(d) for d in self.kf_desc[len(vecs):]]
        self._matrix = None

    def vector(self, desc: np.ndarray):
        """(word ids, weights) of a descriptor set: L1-normalised TF-IDF."""
        if self.voc is None:
            return np.zeros(0, np.int64), np.zeros(0)
        return _vector(self.voc, self.idf, desc)

    def _csc(self):
        if self._matrix is None:
            rows = np.concatenate([np.full(len(w), r) for r, (w, _) in enumerate(self._vec)])
            cols = np.concatenate([w for w, _ in self._vec])
            vals = np.concatenate([v for _, v in self._vec])
            self._matrix = sp.csc_matrix((vals, (rows, cols)),
                                         shape=(len(self._vec), self.voc.n_words))
        return self._matrix

    def score_all(self, desc: np.ndarray) -> dict:
        """{keyframe id: L1 score} for every indexed keyframe sharing a word with ``desc``."""
        if self.voc is None or not self._vec:
            return {}
        w, v = self.vector(desc)
        sub = self._csc()[:, w]
        vals = np.minimum(sub.data, np.repeat(v, np.diff(sub.indptr)))
        s = np.bincount(sub.indices, weights=vals, minlength=sub.shape[0])
        return {self.kf_ids[r]: float(s[r]) for r in np.flatnonzero(s > 0)}


def _vector(voc: Vocabulary, idf: np.ndarray, desc: np.ndarray):
    """(word ids, weights) of a descriptor set: L1-normalised TF-IDF."""
    if len(desc) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    return _weights(voc.words(desc), idf)


def _weights(words: np.ndarray, idf: np.ndarray):
    """(word ids, weights) of a keyframe's words: L1-normalised TF-IDF."""
    w, c = np.unique(words, return_counts=True)
    v = c * idf[w]
    return w, v / max(v.sum(), 1e-12)


def _train(kf_desc: list, max_desc: int, k: int, levels: int, voc: Vocabulary | None = None,
           later: list | None = None):
    """(vocabulary, IDF, per-keyframe vectors, keyframes trained on) from keyframe
    descriptors; reads nothing else, so it can run in another thread. ``later``: a list that
    starts with ``kf_desc`` and grows meanwhile (appends only): the keyframes it holds past
    them when training is done get vectors too (with the same IDF)."""
    if voc is None:
        rng = np.random.default_rng(len(kf_desc))
        alld = np.concatenate(kf_desc)
        if len(alld) > max_desc:
            alld = alld[rng.choice(len(alld), max_desc, replace=False)]
        voc = Vocabulary.train(alld, k, levels)
    words = [voc.words(d) for d in kf_desc]
    uniq = [np.unique(w) for w in words]
    df = np.bincount(np.concatenate(uniq), minlength=voc.n_words) if uniq else \
        np.zeros(voc.n_words)
    idf = np.log(max(len(words), 1) / np.maximum(df, 1)) + 1e-3
    vecs = [_weights(w, idf) for w in words]
    if later is not None:
        vecs += [_vector(voc, idf, d) for d in later[len(kf_desc):]]  # (those come so far)
    return voc, idf, vecs, len(kf_desc)
