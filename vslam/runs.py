"""Runs of equal values in a sorted array: where each starts, and each element's rank in its
run. The grouping idiom that the ORB extractor's cell grid (corners per cell), the BA code
(observations per point when thinned, monocular factors per keyframe and level) and the
self-calibration (observers per point) share (not ``features.FeatureGrid``, the projection
search's index, which buckets by a counting sort of its own in numba)."""
from __future__ import annotations

import numpy as np


def run_starts(sorted_values: np.ndarray) -> np.ndarray:
    """Index of the first element of each run of equal values (``sorted_values`` grouped, as
    sorting leaves it); empty for an empty array."""
    v = np.asarray(sorted_values)
    if v.size == 0:
        return np.zeros(0, np.int64)
    return np.r_[0, np.flatnonzero(v[1:] != v[:-1]) + 1]


def rank_in_runs(sorted_values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rank, run length) of each element: its place in its run of equal values (0 first)
    and how many that run holds."""
    n_all = len(sorted_values)
    starts = run_starts(sorted_values)
    n = np.diff(np.r_[starts, n_all])
    return np.arange(n_all) - np.repeat(starts, n), np.repeat(n, n)
