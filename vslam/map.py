"""The map as plain data: keyframes, map points and their covisibility (no algorithms here)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class KeyFrame:
    id: int
    frame: int  # index in the sequence
    timestamp: float
    T_wc: np.ndarray  # 4×4 camera-to-world
    xy: np.ndarray  # (N, 2) keypoints
    octave: np.ndarray  # (N,)
    desc: np.ndarray  # (N, 32) uint8
    ur: np.ndarray  # (N,) right x, -1 = no stereo match
    depth: np.ndarray  # (N,) stereo depth, 0 = none
    point_ids: np.ndarray  # (N,) map point index per keypoint, -1 = none
    covisible: dict = field(default_factory=dict)  # other keyframe id -> shared points


class Map:
    """Map points in growable arrays; keyframes in a list (ids = positions)."""

    def __init__(self, capacity: int = 4096):
        self.xyz = np.zeros((capacity, 3))
        self.desc = np.zeros((capacity, 32), np.uint8)
        self.alive = np.zeros(capacity, bool)
        self.n_obs = np.zeros(capacity, np.int32)
        self.visible = np.zeros(capacity, np.int32)
        self.found = np.zeros(capacity, np.int32)
        self.first_kf = np.zeros(capacity, np.int32)
        self.replaced = np.full(capacity, -1, np.int64)  # merged duplicate -> the point kept
        self.n_points = 0
        self.keyframes: list[KeyFrame] = []

    def _grow(self, need: int):
        cap = len(self.xyz)
        if need <= cap:
            return
        new = max(need, 2 * cap)
        for name in ("xyz", "desc", "alive", "n_obs", "visible", "found", "first_kf",
                     "replaced"):
            a = getattr(self, name)
            b = np.full((new,) + a.shape[1:], -1 if name == "replaced" else 0, a.dtype)
            b[:cap] = a
            setattr(self, name, b)

    def add_points(self, xyz: np.ndarray, desc: np.ndarray, kf_id: int) -> np.ndarray:
        n = len(xyz)
        self._grow(self.n_points + n)
        ids = np.arange(self.n_points, self.n_points + n)
        self.xyz[ids] = xyz
        self.desc[ids] = desc
        self.alive[ids] = True
        self.n_obs[ids] = 0
        self.visible[ids] = 1
        self.found[ids] = 1
        self.first_kf[ids] = kf_id
        self.n_points += n
        return ids

    def resolve(self, ids: np.ndarray) -> np.ndarray:
        """Point ids with merged duplicates replaced by the point they were merged into
        (negative ids stay as they are)."""
        ids = np.array(ids, dtype=np.int64, copy=True)
        while True:
            m = np.flatnonzero(ids >= 0)
            r = self.replaced[ids[m]]
            go = r >= 0
            if not go.any():
                return ids
            ids[m[go]] = r[go]

    def merge(self, drop, keep) -> None:
        """Point(s) ``drop`` merged into ``keep``: dead, resolved to it, their counts added
        (keyframes still refer to ``drop`` until :meth:`apply_merges`).

        Pairs are taken as chains: where a point is kept by one pair and dropped by another,
        the first goes to where the second leads, and a pair that would close a cycle (a into
        b and b into a: a query fused with an old place it already shares points with) is
        skipped, so :meth:`resolve` always ends."""
        drop = np.atleast_1d(np.asarray(drop, np.int64))
        keep = np.atleast_1d(np.asarray(keep, np.int64))
        _, first = np.unique(drop, return_index=True)  # a point is dropped once
        drop, keep = drop[np.sort(first)], keep[np.sort(first)]
        while drop.size:
            keep = self.resolve(keep)
            ok = drop != keep
            drop, keep = drop[ok], keep[ok]
            final = ~np.isin(keep, drop)  # kept by a pair, dropped by none
            if not final.any():
                break  # what is left are cycles
            d, k = drop[final], keep[final]
            self.replaced[d] = k
            self.alive[d] = False
            for a in (self.n_obs, self.visible, self.found):
                np.add.at(a, k, a[d])
            drop, keep = drop[~final], keep[~final]

    def apply_merges(self) -> None:
        """Every keyframe's features refer to the kept point of a merge; a keyframe that then
        sees one point twice keeps its first feature for it."""
        if not self.keyframes:
            return
        ids = np.concatenate([k.point_ids for k in self.keyframes])
        hit = np.flatnonzero(ids >= 0)
        hit = hit[self.replaced[ids[hit]] >= 0]
        if hit.size == 0:
            return
        ends = np.cumsum([len(k.point_ids) for k in self.keyframes])
        for i in np.unique(np.searchsorted(ends, hit, side="right")).tolist():
            k = self.keyframes[i]  # (the keyframes that see a merged point)
            m = np.flatnonzero(k.point_ids >= 0)
            k.point_ids[m] = ids = self.resolve(k.point_ids[m])
            _, first = np.unique(ids, return_index=True)
            dup = np.ones(m.size, bool)
            dup[first] = False
            if dup.any():
                np.subtract.at(self.n_obs, ids[dup], 1)
                k.point_ids[m[dup]] = -1

    def add_keyframe(self, kf: KeyFrame) -> None:
        self.keyframes.append(kf)
        ids = kf.point_ids[kf.point_ids >= 0]
        np.add.at(self.n_obs, ids, 1)

    def remove_points(self, ids: np.ndarray) -> None:
        self.alive[ids] = False

    def update_covisibility(self, kf: KeyFrame, candidates: list[KeyFrame]) -> None:
        mine = np.zeros(self.n_points, bool)
        mine[kf.point_ids[kf.point_ids >= 0]] = True
        for other in candidates:
            if other.id == kf.id:
                continue
            theirs = other.point_ids[other.point_ids >= 0]
            n = int(mine[theirs].sum())
            if n > 0:
                kf.covisible[other.id] = n
                other.covisible[kf.id] = n

    def points_of(self, kfs) -> np.ndarray:
        """The live points the keyframes ``kfs`` observe, each once, in id order."""
        # (a mask over the points, not np.unique of the keyframes' ids: no sort of ~24k ids
        # for the local map's twelve keyframes every frame)
        seen = np.zeros(self.n_points, bool)
        for k in kfs:
            seen[k.point_ids[k.point_ids >= 0]] = True
        return np.flatnonzero(seen & self.alive[:self.n_points])

    @property
    def live_points(self) -> np.ndarray:
        return np.flatnonzero(self.alive[:self.n_points])
