"""Loop closing: place-recognition candidates, geometric verification, consistency over
consecutive keyframes, a plausibility test against odometry drift, then a GTSAM pose graph of
all keyframes, whose result moves every keyframe, and every map point with its reference
keyframe.

Tracking is held only for the bookkeeping: the tracking thread picks a new keyframe's
candidates and copies what verifying them will read (:class:`_MapView`); verification runs in
a background thread and its outcome is taken a fixed number of frames later
(``LoopParams.verify_after_frames``); an accepted loop's pose graph is solved in a helper
process (:mod:`vslam.worker`: GTSAM holds the GIL, so in a thread it would stop tracking for
the whole solve) and applied a fixed number of frames after that (``apply_after_frames``).
Fixed frames, not "when the thread is done", so that runs repeat exactly; only a pose graph
still unsolved at its frame lands later, at the first frame it is done (``apply_wait_frames``),
rather than stop tracking for the rest of its solve; so does a verification still running at
its frame (``verify_wait_frames``).

Verification of a candidate keyframe C for the new keyframe Q: Q's features are matched by
descriptor (ratio test) to the map points of C and its covisible keyframes, PnP-RANSAC gives Q's
pose in the old map, robust stereo pose optimisation refines it, a projection search from that
pose adds the group's other points, and a second optimisation must keep ``min_inliers`` spread
over the image; Q's pose relative to C is then taken against C refitted to its own observations
of those points (they may have moved since C saw them). A loop is accepted only when
``consistency`` consecutive keyframes verify with corrections that agree, and the correction is
no larger than the drift odometry could have accumulated over the path between C and Q (repeated
rooms and identical furniture give verifiable but impossible corrections).
"""
from __future__ import annotations

import copy
import heapq
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from .features import Features
from .geometry import inv_pose, rigid, rotation_angle
from .optimize import solve_pose_graph
from .place import PlaceIndex, warm_up
from .pose import optimize_pose
from .tracking import pnp_from_descriptors
from .worker import SolverProcess


@dataclass
class LoopParams:
    min_kf_gap: int = 15  # candidates are at least this many keyframes older
    min_age_s: float = 10.0  # ... and this many seconds older. Every keyframe is looked at,
    # also right after a loop closed. Measured (S35): ORB-SLAM2's 10 keyframes' wait after
    # each loop, with loops, whole run: corridor seed 9 73 -> 15 loops, ATE 0.0142 -> 0.0128 m,
    # 59.2 -> 55.5 ms a frame (pose graphs 8.8 -> 1.6 s, but the final global BA 19.9 -> 24.2
    # s); corridor seed 51 0.009 -> 0.0084; living room 3 laps 0.011 -> 0.022 (ORB-SLAM3
    # 0.022), seeds 31 / 71 and office seed 41 0.010 / 0.009 / 0.052 -> 0.011 / 0.010 / 0.057
    n_candidates: int = 3
    min_matches: int = 30
    min_inliers: int = 50
    min_cells: int = 6  # inliers must cover this many cells of a 4×4 image grid
    consistency: int = 2  # consecutive keyframes that verify with agreeing corrections
    neighbour_checks: int = 2  # ... counting the query's previous covisible keyframes,
    # verified against the same place when the loop is found
    agree_m: float = 0.15  # two corrections agree when they put the query this close
    agree_deg: float = 3.0
    drift_m: float = 0.3  # allowed correction (how far it moves and turns the query keyframe,
    # see _correction_at): drift_m + drift_per_m · the path odometry has run between C and
    # Q, each loop closed so far a tie (path_between). It was the path since C or since the
    # last loop's query, whichever was shorter: that refused a loop 12° off 13 keyframes
    # after a loop closed on the living room's 3 laps, but also a one-lap corridor's return
    # to its start (0.82 m, 6°) 3 m after a tie made half way round: ATE 0.239 -> 0.020 m
    drift_per_m: float = 0.05
    drift_deg: float = 5.0  # (2.0 stopped a loop 5.7 deg off the truth, 1.9 m after the
    drift_deg_per_m: float = 0.5  # last tie, on the living room's 3 laps (a bookshelf wall
    # at one depth seen without stereo: a turn and a sideways shift barely apart), but on the
    # demo's 2 laps it refused 16 true loops, one correcting 4.1 deg 0.9 m after a tie:
    # ATE 0.011 -> 0.024 m. No threshold on the turn parts true from false there)
    odom_sigma_m: float = 0.02
    odom_sigma_deg: float = 0.5
    self_m: float = 0.15  # C's pose refitted to its own observations of the map points must
    self_deg: float = 2.0  # agree this well with its stored pose (measured on the corridor:
    # up to 0.06 m / 1.1° where the refit makes the loop 10× more accurate; 3.5° where neither
    # pose gives a loop within 3° of the truth)
    fuse_neighbours: int = 0  # the old place's points also fused into this many of the
    # query's recent neighbours (ORB-SLAM's search and fuse; 0 = the query's matched features
    # only). 3 laps with loops, 0 / 10: living room 0.0131 / 0.0124 m, corridor 0.0229 /
    # 0.0304 (pose graphs 164 / 227 s): off
    covis_edges: int = 100  # covisibility edges between keyframes sharing this many points
    apply_after_frames: int = 3  # an accepted loop's pose graph is solved in the background
    # and applied (then the query fused with the old place) just before this many more frames
    # are tracked: the same frame in every run, whatever the solve's speed, so runs repeat.
    # No new loop is looked for meanwhile. 0 = solved and applied at once (tracking waits)
    # (corridor, 3 laps: 3 frames, plus 2 per 100 keyframes in the graph so that a long solve
    # has finished when it is due: longest correction hold 1.13 -> 0.54 s, but ATE 0.0201 ->
    # 0.0223 m with 104 loops instead of 178; not taken)
    apply_wait_frames: int = 30  # a pose graph not yet solved at its frame: tracking goes
    # on, and the correction lands at the first frame it is done, waiting at most this many
    # more frames before it holds tracking (0 = hold at once: runs repeat exactly whatever the
    # machine's speed). Corridor, 3 laps: 13 of 83 solves were not done at their frame, the
    # longest holding tracking 0.195 s (3 frames' time)
    verify_after_frames: int = 4  # a keyframe's loop candidates are verified in the
    # background on a copy of the points they need, and the outcome is taken (a loop accepted
    # or not) just before this many more frames are tracked, waiting if it is not ready: the
    # same frame in every run. 0 = verified at once in the tracking thread
    verify_wait_frames: int = 30  # a verification not done by its frame: tracking goes on
    # and its outcome is taken at the first frame it is done, at most this many frames later
    # (0 = wait for it then: runs repeat exactly whatever the machine's speed). Corridor, 3
    # laps: the longest detection hold was 0.076 s, a verification still running at its frame
    verify_while_pending: bool = False  # keyframes made while a correction is pending are
    # verified too (taken once it has landed; a loop is a relative measurement). False:
    # ORB-SLAM's rule, none are. True, 3 laps: living room 0.0170 -> 0.0148 m, but corridor
    # 0.0191 -> 0.0265 m with 247 loops instead of 119, one of them false (0.31 m): off


@dataclass
class Loop:
    query: int  # keyframe ids
    match: int
    T_match_query: np.ndarray  # relative pose measured by verification
    inliers: int
    correction_m: float
    correction_deg: float
    time_s: float


def grid_cells(xy, w, h, n=4):
    """How many cells of an n×n image grid the points ``xy`` fall in (spread of inliers)."""
    c = np.minimum((xy[:, 0] * n / w).astype(int), n - 1) + n * np.minimum(
        (xy[:, 1] * n / h).astype(int), n - 1)
    return len(np.unique(c))


class _MapView:
    """The map as verification reads it (positions, descriptors, liveness, indexed by point
    id), copied for the points it may touch so that it can run in another thread while
    tracking changes the map. Rows of other points are never read (they are left
    uninitialised: no copy of the whole map). ``visible`` collects what verification counts,
    added to the map's when the outcome is taken."""

    def __init__(self, mp, ids):
        n = mp.n_points
        self.ids = ids
        self.xyz = np.empty((n, 3))
        self.desc = np.empty((n, mp.desc.shape[1]), np.uint8)
        self.alive = np.zeros(n, bool)
        self.visible = np.zeros(n, np.int32)
        self.xyz[ids] = mp.xyz[ids]
        self.desc[ids] = mp.desc[ids]
        self.alive[ids] = mp.alive[ids]


def _kf_snapshot(kf):
    """What verification reads of a keyframe: features (never changed) and copies of the pose
    and point ids (local mapping and fusion change them)."""
    return SimpleNamespace(id=kf.id, T_wc=kf.T_wc.copy(), xy=kf.xy, octave=kf.octave,
                           desc=kf.desc, ur=kf.ur, point_ids=kf.point_ids.copy())


class LoopCloser:
    def __init__(self, tracker, params: LoopParams | None = None, background: bool = True):
        self.t = tracker
        self.p = params or LoopParams()
        self._pool = ThreadPoolExecutor(1, "loop-vocabulary") if background else None
        self.index = PlaceIndex(pool=self._pool)  # vocabulary (re)training in the background
        warm_up()  # its numba kernels loaded now, not at the first training
        # pose graphs: in a helper process (GTSAM holds the GIL while it solves)
        self._solver = SolverProcess() if background and self.p.apply_after_frames > 0 else None
        self._verify_pool = (ThreadPoolExecutor(1, "loop-verify") if background  # verification
                             else None)
        self._queue = deque()  # keyframes' verifications, in order, not taken yet
        self._pending = None  # an accepted loop whose correction is not applied yet
        self.max_detect_s = 0.0  # longest the tracking thread spent at once looking for,
        self.max_correct_s = 0.0  # ... and applying (waiting for the solve included), a loop
        self.loops: list[Loop] = []
        self.rejected = dict(consistency=0, drift=0, geometry=0, inconsistent=0)
        self._streak = []  # recent verified (query, match, correction)
        self.fused = 0  # observations added by loop fusion
        self.merged = 0  # points merged by it
        self.pgo_seconds = 0.0  # time spent solving and applying pose graphs
        self._path = [0.0]  # cumulative keyframe path length
        self._ties = []  # (query, match) keyframe ids of the loops closed

    # ------------------------------------------------------------------------------------
    def on_keyframe(self, kf) -> None:
        """A new keyframe: indexed, and its loop candidates picked and (in the background,
        see ``LoopParams.verify_after_frames``) verified."""
        t0 = time.perf_counter()
        try:
            self._on_keyframe(kf)
        finally:
            self.max_detect_s = max(self.max_detect_s, time.perf_counter() - t0)

    @property
    def max_block_s(self) -> float:
        """The longest the tracking thread was held by loop closing at once."""
        return max(self.max_detect_s, self.max_correct_s)

    def _on_keyframe(self, kf) -> None:
        kfs = self.t.map.keyframes
        if kf.id > 0:
            self._path.append(self._path[-1] + float(np.linalg.norm(
                kf.T_wc[:3, 3] - kfs[kf.id - 1].T_wc[:3, 3])))
        self.index.add(kf.id, kf.desc)
        if self._verify_pool is None or self.p.verify_after_frames <= 0:
            if self._pending is None:  # one correction at a time (ORB-SLAM's rule too)
                job = self._prepare(kf)
                self._take(job, _detect(job) if job["cands"] else None)
            return
        # verified in the background whatever is pending: a loop is a relative measurement,
        # taken once the correction pending has landed (see poll)
        if self._pending is not None and not self.p.verify_while_pending:
            return
        job = self._prepare(kf)
        self._queue.append(dict(job=job, frames=self.p.verify_after_frames, future=(
            self._verify_pool.submit(_detect, job) if job["cands"] else None)))

    def _prepare(self, kf):
        """The tracking thread's share of looking for a loop at ``kf``: its candidates, the
        old-place groups to verify it (and, for ORB-SLAM3's consistency shortcut, its best
        recent neighbours) against, and copies of everything verification will read."""
        cands = self._candidates(kf)
        job = dict(kf=_kf_snapshot(kf), cands=[], p=self.p)
        if not cands:
            return job
        mp = self.t.map
        done = {s[0] for s in self._streak}
        nbs = sorted((k for k in kf.covisible if kf.id - 3 <= k < kf.id and k not in done),
                     key=lambda k: -kf.covisible[k])[:self.p.neighbour_checks]
        queries = [kf] + [mp.keyframes[k] for k in nbs]
        groups, ids = {}, []
        for cand in cands:
            for q in queries:
                # the old place only: neighbours of C that are not recent (not Q's own map)
                old = [k for k in sorted(cand.covisible, key=lambda k: -cand.covisible[k])
                       if k <= q.id - self.p.min_kf_gap and k not in q.covisible][:5]
                pts = mp.points_of([cand] + [mp.keyframes[k] for k in old])
                groups[q.id, cand.id] = pts
                ids.append(pts)
        ids = np.unique(np.concatenate(ids))
        view = copy.copy(self.t)  # the tracker's matching and pose code, on the copied points
        view.map = _MapView(mp, ids)
        job.update(cands=[_kf_snapshot(c) for c in cands], groups=groups, view=view,
                   neighbours=[_kf_snapshot(q) for q in queries[1:]])
        return job

    def _take(self, job, out) -> None:
        """The outcome of a keyframe's verification, in the tracking thread: counted, checked
        for consistency with the recent ones, and closed as a loop when it holds."""
        kfid = job["kf"].id
        if out is not None:
            seen = job["view"].map
            self.t.map.visible[seen.ids] += seen.visible[seen.ids]
            for k, v in out["rejected"].items():
                self.rejected[k] += v
        if out is None or out["found"] is None:
            self._streak = [s for s in self._streak if kfid - s[0] <= 2]
            return
        # the correction, in the map as it is now (a correction may have landed since the
        # loop was verified: its measurement, relative, still holds)
        mp = self.t.map
        cand_id, T_mq, assoc, n_inl = out["found"]
        kf, cand = mp.keyframes[kfid], mp.keyframes[cand_id]
        C = rigid(cand.T_wc @ T_mq @ inv_pose(kf.T_wc))
        cm, cdeg = _correction_at(C, kf.T_wc)
        dist = path_between(self._path, self._ties, cand_id, kfid)
        if (cm > self.p.drift_m + self.p.drift_per_m * dist
                or cdeg > self.p.drift_deg + self.p.drift_deg_per_m * dist):
            self.rejected["drift"] += 1
            return
        # corrections compared by where they put this keyframe (see _correction_at)
        at = kf.T_wc
        agree = [s for s in self._streak if kfid - s[0] <= 2 and self._agrees(s[2] @ at, C @ at)]
        self._streak = agree + [(kfid, cand_id, C)]
        need = self.p.consistency - len(self._streak)
        if need > 0:
            self._streak += [(k, cand_id, C) for k, T_mk in out["neighbours"] if self._agrees(
                rigid(cand.T_wc @ T_mk @ inv_pose(mp.keyframes[k].T_wc)) @ at, C @ at)][:need]
        if len(self._streak) < self.p.consistency:
            self.rejected["consistency"] += 1
            return
        self._streak = []
        self._close(kf, cand, T_mq, assoc, n_inl, cm, cdeg)

    def _agrees(self, C1, C2, m=None, deg=None):
        return _agrees(self.p, C1, C2, m, deg)

    def _candidates(self, kf):
        kfs = self.t.map.keyframes
        scores = self.index.score_all(kf.desc)
        if not scores:
            return []
        near = set(kf.covisible) | {kf.id}
        # the least similar of the well-connected neighbours sets the bar (ORB-SLAM's rule)
        best_nb = sorted(kf.covisible, key=lambda k: -kf.covisible[k])[:10]
        s_min = min((scores.get(k, 0.0) for k in best_nb), default=0.0)
        out = []
        for k, s in sorted(scores.items(), key=lambda x: -x[1]):
            if k in near or k > kf.id - self.p.min_kf_gap:
                continue
            if kf.timestamp - kfs[k].timestamp < self.p.min_age_s:
                continue
            if s < s_min:
                break
            out.append(kfs[k])
            if len(out) >= self.p.n_candidates:
                break
        return out

    # ------------------------------------------------------------------------------------
    def _close(self, kf, cand, T_mq, assoc, n_inl, cm, cdeg):
        """Correct the map with the loop, then link the two places.

        The pose graph is solved in the background while tracking goes on in the drifted
        frame, on Q's own points; the correction, then the fusion of Q with the old place,
        land together between two frames (:meth:`poll`). Keyframes and points made meanwhile
        move with the last keyframe of the solved graph. Fusing any earlier is wrong twice
        over: a covisibility edge between Q and the old place, measured from the drifted
        poses, would enter the pose graph and fight the loop edge; and the frames in between
        would be placed on the old points (the old place's frame) while their reference
        keyframe is still in the drifted one, so the correction would move them a second time
        (living room: blocks of frames 0.14 m off after each loop)."""
        loop = Loop(kf.id, cand.id, T_mq, n_inl, cm, cdeg, time.time())
        self.loops.append(loop)
        self._ties.append((kf.id, cand.id))
        if not self.p.verify_while_pending:
            self._queue.clear()  # (their threads' results are dropped)
        snap = self._pose_graph_problem()
        if self.p.apply_after_frames <= 0 or self._solver is None:
            res = solve_pose_graph(snap)
            self.pgo_seconds += float(res["seconds"])
            self._correct(snap, res["poses"], kf, cand, assoc)
            return
        self._pending = dict(snap=snap, kf=kf, cand=cand, assoc=assoc,
                             frames=self.p.apply_after_frames,
                             future=self._solver.submit("pose_graph", snap))

    def poll(self, wait: bool = False) -> None:
        """Call before each frame is tracked: applies a pending loop correction, and takes
        the verifications, whose frame has come, or (solved or verified late) the first frame
        after it that they are done (``wait``: all of them now, e.g. at the end of the run)."""
        pend = self._pending
        if pend is not None:
            pend["frames"] -= 1
            if wait or (pend["frames"] <= 0 and not _running_late(pend, self.p.apply_wait_frames)):
                t0 = time.perf_counter()
                res = pend["future"].result()
                self.pgo_seconds += float(res["seconds"])
                self._pending = None
                self._correct(pend["snap"], res["poses"], pend["kf"], pend["cand"], pend["assoc"])
                if not wait:  # (the end of the run holds no tracking)
                    self.max_correct_s = max(self.max_correct_s, time.perf_counter() - t0)
        for e in self._queue:
            e["frames"] -= 1
        # in order, each at its frame, or (one correction at a time) once the pending one
        # has landed
        while self._queue and self._pending is None and (wait or self._queue[0]["frames"] <= 0):
            e = self._queue[0]
            if not wait and _running_late(e, self.p.verify_wait_frames):
                break  # still verifying: taken at the first frame it is done
            self._queue.popleft()
            t0 = time.perf_counter()
            self._take(e["job"], e["future"].result() if e["future"] is not None else None)
            if not wait:
                self.max_detect_s = max(self.max_detect_s, time.perf_counter() - t0)

    def _correct(self, snap, new_poses, kf, cand, assoc):
        """Apply a solved pose graph, then fuse the query with the old place: its matched
        features now see the old points (in the old place's frame, where the correction has
        just moved the query too). Nothing is done when the solve failed."""
        if len(new_poses) == 0:
            return
        self._apply(snap, new_poses)
        mp = self.t.map
        m = np.flatnonzero(assoc >= 0)
        old_pts = mp.resolve(assoc[m])  # local mapping may have merged or culled some
        live = mp.alive[old_pts]        # since the loop was verified
        m, old_pts = m[live], old_pts[live]
        mine = kf.point_ids[m]
        had = (mine >= 0) & mp.alive[np.maximum(mine, 0)]
        dup = had & (mine != old_pts)  # Q's own point for an old one: merged into it (its
        mp.merge(mine[dup], old_pts[dup])  # observations, Q's included, move with it)
        np.add.at(mp.n_obs, old_pts[~had], 1)
        kf.point_ids[m] = old_pts
        if dup.any():
            self.t._apply_merges()
        old_group = [mp.keyframes[k] for k in {cand.id, *cand.covisible}]
        if self.p.fuse_neighbours > 0:
            # ORB-SLAM's search and fuse: the old place's points replace their duplicates in
            # the query's recent neighbours too (both places' points now sit in one frame)
            old_ids = {g.id for g in old_group}
            recent = [mp.keyframes[k] for k in sorted(kf.covisible, key=lambda k: -kf.covisible[k])
                      if k not in old_ids and k > kf.id - self.p.min_kf_gap]
            targets = [kf] + recent[:self.p.fuse_neighbours]
            a, n = self.t.fuse_points(targets, mp.points_of(old_group), keep_given=True)
            self.fused += a
            self.merged += n
            for k in targets[1:]:
                mp.update_covisibility(k, old_group)
        mp.update_covisibility(kf, old_group)

    def _pose_graph_problem(self):
        """The pose graph as arrays (see :func:`solve_pose_graph`): odometry between
        consecutive keyframes and covisibility edges measured from the current poses, and
        every loop closed so far."""
        kfs = self.t.map.keyframes
        edges = [(k - 1, k) for k in range(1, len(kfs))]
        n_odom = len(edges)
        for kf in kfs:
            for o, w in kf.covisible.items():
                if o < kf.id - 1 and w >= self.p.covis_edges:
                    edges.append((o, kf.id))
        return dict(poses=np.stack([k.T_wc for k in kfs]),
                    edges=np.array(edges, np.int64).reshape(-1, 2),
                    odom=np.arange(len(edges)) < n_odom,
                    loops_ij=np.array([(lp.match, lp.query) for lp in self.loops],
                                      np.int64).reshape(-1, 2),
                    loops_Z=np.array([lp.T_match_query for lp in self.loops]).reshape(-1, 4, 4),
                    sigmas=np.array([self.p.odom_sigma_m, self.p.odom_sigma_deg]))

    def _apply(self, snap, new_poses):
        mp, kfs = self.t.map, self.t.map.keyframes
        self.t.n_corrections += 1
        old = snap["poses"]
        delta = rigid(new_poses @ inv_pose(old))
        T_last_kf_before = kfs[-1].T_wc.copy()
        # keyframes made while it was solved move as the last one solved
        moved = rigid(delta[np.minimum(np.arange(len(kfs)), len(old) - 1)]
                      @ np.stack([kf.T_wc for kf in kfs]))
        for kf, T in zip(kfs, moved):
            kf.T_wc = T
        # map points move with their reference (first) keyframe
        live = mp.live_points
        ref = np.minimum(mp.first_kf[live], len(old) - 1)
        D = delta[ref]
        mp.xyz[live] = np.einsum("nij,nj->ni", D[:, :3, :3], mp.xyz[live]) + D[:, :3, 3]
        if self.t.T_last is not None:
            self.t.T_last = rigid(kfs[-1].T_wc @ inv_pose(T_last_kf_before) @ self.t.T_last)
            self.t.last_good = self.t.T_last

    def finish(self):
        while self._queue or self._pending is not None:
            self.poll(wait=True)
        self.index.poll(wait=True)
        if self._solver is not None:
            self._solver.close()
            self._solver = None


def _running_late(entry, wait_frames: int) -> bool:
    """Whether background work past its frame (``entry["frames"]`` ≤ 0) is still running and
    may be waited for, without holding tracking, for more frames (at most ``wait_frames``)."""
    fut = entry["future"]
    return fut is not None and not fut.done() and entry["frames"] > -wait_frames


def path_between(path, ties, a: int, b: int) -> float:
    """How far odometry ran between keyframes ``a`` and ``b``: the shortest way along the
    keyframe chain (``path``: cumulative path length per keyframe), where each loop closed,
    a (query, match) pair in ``ties``, joins its two keyframes at no cost (the correction put
    the query where its old place is). The drift between two keyframes is bounded by the
    drift over that distance. A loop tied since C does not tie Q to C unless its match lies
    near C: a corridor tied half way round its lap is still a whole lap from its start."""
    nodes = sorted({a, b, *(k for t in ties for k in t)}, key=lambda k: path[k])
    index = {k: i for i, k in enumerate(nodes)}
    links = [[] for _ in nodes]
    for i in range(len(nodes) - 1):  # along the chain, to the nearest node either way
        w = path[nodes[i + 1]] - path[nodes[i]]
        links[i].append((i + 1, w))
        links[i + 1].append((i, w))
    for q, m in ties:
        links[index[q]].append((index[m], 0.0))
        links[index[m]].append((index[q], 0.0))
    dist = [np.inf] * len(nodes)
    dist[index[a]] = 0.0
    heap = [(0.0, index[a])]
    while heap:
        d, i = heapq.heappop(heap)
        if i == index[b]:
            return d
        if d > dist[i]:
            continue
        for j, w in links[i]:
            if d + w < dist[j]:
                dist[j] = d + w
                heapq.heappush(heap, (d + w, j))
    return dist[index[b]]  # (reached above: the chain joins every node)


def _correction_at(C, T_wc):
    """A world-frame correction ``C`` (the keyframe's pose becomes C @ T_wc) as the keyframe
    sees it: how far it moves the camera centre (m) and how far it turns it (degrees). C's
    own translation depends on where the world's origin is: a turn of θ about a keyframe
    15 m from the origin reads 15·θ metres there (a corridor's far end: 2° read 0.5 m)."""
    c = T_wc[:3, 3]
    moved = C[:3, :3] @ c + C[:3, 3] - c
    return float(np.linalg.norm(moved)), float(np.degrees(rotation_angle(C[:3, :3])))


def _agrees(p, C1, C2, m=None, deg=None):
    D = inv_pose(C1) @ C2
    return (np.linalg.norm(D[:3, 3]) <= (p.agree_m if m is None else m)
            and np.degrees(rotation_angle(D[:3, :3])) <= (p.agree_deg if deg is None else deg))


def _detect(job):
    """Verify a keyframe's candidates, best first, on the job's copies alone (so it may run
    in another thread); for the first that verifies, also the query's recent neighbours
    against the same old place (ORB-SLAM3's shortcut to consistency: rather than waiting for
    the next keyframes, which may never come in a run that ends right at the revisit).
    Returns the loop found (candidate id, the query's pose relative to it, the query's
    associations to the old points, inliers), the neighbours' (id, pose relative to the
    candidate) and the rejections counted (the neighbours' failures are not counted)."""
    p, t, q = job["p"], job["view"], job["kf"]
    rejected = dict(geometry=0, inconsistent=0)
    out = dict(found=None, neighbours=[], rejected=rejected)
    for cand in job["cands"]:
        res = _verify(t, p, q, cand, job["groups"][q.id, cand.id], rejected)
        if res is not None:
            break
    else:
        return out
    T_mq, assoc, n_inl = res
    out["found"] = (cand.id, T_mq, assoc, n_inl)
    for nb in job["neighbours"]:
        r = _verify(t, p, nb, cand, job["groups"][nb.id, cand.id], {})
        if r is not None:
            out["neighbours"].append((nb.id, r[0]))
    return out


def _count(rejected, key):
    rejected[key] = rejected.get(key, 0) + 1


def _verify(t, p, kf, cand, pts, rejected):
    """Q's pose relative to C, from the points ``pts`` of C's neighbourhood: (pose, Q's
    associations, inliers) or None. ``t`` is a tracker whose map may be a
    :class:`_MapView`."""
    mp, cam = t.map, t.cam
    if pts.size < p.min_matches:
        return None
    fl = Features(kf.xy, kf.octave, kf.desc)
    res = pnp_from_descriptors(fl, mp, pts, cam.K, ratio=0.75,
                               min_matches=p.min_matches, iterations=300)
    if res is None:
        _count(rejected, "geometry")
        return None
    T0, qi, ti = res
    T, ok_mask = optimize_pose(T0, mp.xyz[ti], kf.xy[qi].astype(float),
                               kf.ur[qi].astype(float), t.inv_sigma2[kf.octave[qi]], cam)
    if ok_mask.sum() < p.min_matches:
        _count(rejected, "geometry")
        return None
    # more of the group's points, by projection from the verified pose
    t._grid = None  # the view's own: built for this keyframe's features
    assoc = t._search_projection(T, fl, kf.ur, pts, mp.desc[pts], t.p.local_radius * 2)
    T2, inl2, assoc = t._pose_from_assoc(T, fl, kf.ur, assoc)
    if inl2.size < p.min_inliers or grid_cells(kf.xy[inl2], cam.width,
                                               cam.height) < p.min_cells:
        _count(rejected, "geometry")
        return None
    # the loop is measured against C's stored pose, but Q was placed on the old place's
    # points, and those can disagree with C (moved by an earlier correction with other
    # reference keyframes): Q's pose relative to C is taken against C refitted to its own
    # observations of the same points. Where they disagree a lot, the old place's map is
    # too inconsistent to measure anything against
    T_c = _refit(t, p, cand)
    if T_c is None or not _agrees(p, cand.T_wc, T_c, p.self_m, p.self_deg):
        _count(rejected, "inconsistent")
        return None
    return rigid(inv_pose(T_c) @ T2), assoc, int(inl2.size)


def _refit(t, p, kf):
    """A keyframe's pose from its own observations of the current map points."""
    mp = t.map
    assoc = np.where(mp.alive[np.maximum(kf.point_ids, 0)], kf.point_ids, -1)
    if (assoc >= 0).sum() < p.min_matches:
        return None
    T, inl, _ = t._pose_from_assoc(kf.T_wc, Features(kf.xy, kf.octave, kf.desc), kf.ur, assoc)
    return T if inl.size >= p.min_matches else None
