"""Camera motion along a world's closed route: several laps, each offset sideways, with smooth
noise, robot-like speeds and turn rates, and the camera's small height and pitch wobble."""
from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline

from .world import WorldError

LAP_PATTERN = (0.0, 1.0, -1.0, 0.5, -0.5, 0.75, -0.75, 0.25, -0.25)


class Route:
    """A periodic C² curve through the world's waypoints, parametrised by arc length."""

    def __init__(self, waypoints, samples_per_m: int = 50):
        pts = np.asarray(waypoints, float)
        closed = np.vstack([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        u = np.concatenate([[0], np.cumsum(seg)])
        spl = CubicSpline(u, closed, bc_type="periodic")
        uu = np.linspace(0, u[-1], int(u[-1] * samples_per_m) + 1)
        xy = spl(uu)
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        self.length = float(s[-1])
        self._s, self._xy = s, xy

    def point(self, s):
        s = np.mod(s, self.length)
        return np.stack([np.interp(s, self._s, self._xy[:, 0]),
                         np.interp(s, self._s, self._xy[:, 1])], axis=-1)

    def tangent(self, s, h: float = 0.05):
        d = self.point(np.asarray(s) + h) - self.point(np.asarray(s) - h)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def curvature(self, s, h: float = 0.1):
        """Signed curvature (1/m, positive turning left)."""
        t1, t0 = self.tangent(np.asarray(s) + h), self.tangent(np.asarray(s) - h)
        ang = np.arctan2(t0[..., 0] * t1[..., 1] - t0[..., 1] * t1[..., 0],
                         (t0 * t1).sum(-1))
        return ang / (2 * h)


def _smooth_noise(rng, amp: float, wavelengths=(1.3, 2.9, 6.1)):
    """A sum of sinusoids in distance: smooth and reproducible."""
    comps = [(amp * rng.uniform(0.3, 1.0) / len(wavelengths), lam * rng.uniform(0.8, 1.25),
              rng.uniform(0, 2 * math.pi)) for lam in wavelengths]
    return lambda s: sum(a * np.sin(2 * math.pi * s / lam + ph) for a, lam, ph in comps)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def camera_rotation(yaw, pitch, roll) -> np.ndarray:
    """R_world_cam for a camera looking along heading ``yaw`` (z-up world), then pitched (nose up
    positive) and rolled."""
    f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    r = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    d = np.array([0.0, 0.0, -1.0])
    R = np.stack([r, d, f], axis=1)
    cp, sp = math.cos(pitch), math.sin(pitch)
    Rx = np.array([[1, 0, 0], [0, cp, sp], [0, -sp, cp]])  # about camera x: nose up for pitch > 0
    cr, sr = math.cos(roll), math.sin(roll)
    Rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return R @ Rx @ Rz


SWERVE_STEP = 0.02  # m: the grid along a lap (and across it) that swerves are planned on
SWERVE_MAX = 1.2  # m: the furthest a lap's path leaves its lane to get round something
SWERVE_RAMP = 5.0  # a swerve of d metres eases in and out over max(1, 5 d) metres either side
SWERVE_SMOOTH = 0.3  # m: the Gaussian that rounds the swerves off
SWERVE_MARGIN = 0.02  # m beyond the clearance that a swerve aims for (smoothing eats some)


def _swerve(centre, normal, lateral, height, lap_of, boxes, clearance, distance):
    """Sideways shifts (m, along ``normal``) of the whole run's path, sampled every
    SWERVE_STEP metres, that keep the camera ``clearance`` from every box of the lap each
    sample belongs to (``boxes[lap_of[i]]``, by ``distance(boxes, points)``). Each stretch
    of path that comes too close passes on one side: the side that needs the smaller
    shift (the route's centre line's side at equal size); at each of its samples, the
    smallest shift to that side that clears by a small margin, eased in and out so that
    the robot swerves smoothly instead of jumping; then all is checked again with the
    swerves in. None where no shift up to SWERVE_MAX gets past."""
    n = len(lateral)
    grid = np.arange(n) * SWERVE_STEP

    def dist(idx, off):  # camera clearance at samples idx with sideways offsets off
        xy = centre[idx] + normal[idx] * off[:, None]
        pts = np.c_[xy, height[idx]]
        out = np.empty(len(idx))
        for k in np.unique(lap_of[idx]):
            m = lap_of[idx] == k
            out[m] = distance(boxes[k], pts[m])
        return out

    steps = np.arange(1, int(round(SWERVE_MAX / SWERVE_STEP)) + 1) * SWERVE_STEP
    every = np.arange(n)
    shift = np.zeros(n)
    for _ in range(6):
        off = lateral + shift
        bad = every[dist(every, off) < clearance]
        if bad.size == 0:
            return shift
        bump = np.zeros(n)
        for run in np.split(bad, np.flatnonzero(np.diff(bad) > 1) + 1):
            inward = -1.0 if off[run].mean() > 0 else 1.0
            best = None
            for side in (inward, -inward):
                need = np.empty(len(run))
                for i, j in enumerate(run):
                    ok = np.flatnonzero(dist(np.full(len(steps), j), off[j] + side * steps)
                                        >= clearance + SWERVE_MARGIN)
                    need[i] = steps[ok[0]] if ok.size else np.inf
                if np.isfinite(need).all() and (best is None or need.max() < best[1].max()):
                    best = (side, need)
            if best is None:
                return None
            side, need = best
            env = np.zeros(n)
            for j, d in zip(run, need):
                ramp = max(1.0, SWERVE_RAMP * d)
                np.maximum(env, d * (1.0 - _smoothstep(np.abs(grid - grid[j]) / ramp)), out=env)
            bump += side * env
        # the envelope of the bumps has corners where two cross: smoothed, a steady swerve
        shift = shift + _smooth(bump, SWERVE_SMOOTH / SWERVE_STEP)
    return None


def _smooth(x, sigma):
    """``x`` convolved with a Gaussian of ``sigma`` samples (edges held)."""
    r = int(math.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return np.convolve(np.pad(x, r, mode="edge"), k / k.sum(), mode="valid")


def drive(world: dict, laps: int, fps: float, speed: float, lap_offset: float, seed: int,
          max_turn_deg_s: float = 50.0, obstacles=None, clearance: float = 0.0,
          distance=None):
    """Times (s), 4×4 world poses of the left camera, and the lap index of every frame.

    ``obstacles(k)``, if given, lists the boxes of lap ``k`` (``vslam.synth.world.Box``) and
    ``distance(boxes, points)`` the distance from points to them: where a lap's sideways
    offset (or its noise) would bring the camera within ``clearance`` metres of one, the path
    swerves round it (see :func:`_swerve`), as a robot steers round a chair in its lane
    instead of driving through it. A lap that cannot get past raises WorldError."""
    rc = world["route"]
    route = Route(rc["waypoints"])
    rng = np.random.default_rng([seed, 3])
    max_off = float(rc.get("max_offset", 0.5))
    height = float(rc.get("height", 0.55))
    offsets = [float(np.clip(lap_offset * LAP_PATTERN[k % len(LAP_PATTERN)], -max_off, max_off))
               for k in range(laps)]
    # long wavelengths: a robot drifts sideways slowly, it does not weave
    lat = [_smooth_noise(rng, float(rc.get("lateral_noise", 0.06)), (3.7, 6.1, 9.7))
           for _ in range(laps)]
    hgt = _smooth_noise(rng, 0.012, (0.7, 1.9))
    pit = _smooth_noise(rng, math.radians(1.5), (0.9, 2.3, 4.1))
    rol = _smooth_noise(rng, math.radians(0.6), (0.8, 2.1))
    yaw_j = _smooth_noise(rng, math.radians(2.0), (1.1, 3.3))
    spd = _smooth_noise(rng, 0.15, (3.0, 7.0))
    w_max = math.radians(max_turn_deg_s)
    # a world may ask for a hard limit on the camera's own yaw rate (jitter included)
    hard_w = rc.get("max_turn_deg_s")
    hard_w = math.radians(float(hard_w)) if hard_w is not None else None
    blend = 4.0  # metres over which the sideways offset moves from one lap's to the next

    def lateral(k, s_in_lap):
        here = offsets[k] + lat[k](s_in_lap)
        if k == 0:
            return here
        # the previous lap's offset, continued past its end, blends smoothly into this one's
        before = offsets[k - 1] + lat[k - 1](s_in_lap + route.length)
        return before + (here - before) * _smoothstep(s_in_lap / blend)

    swerve = None  # (global grid, sideways shift) over the whole run: laps follow on
    if obstacles is not None and clearance > 0:  # one another, and so do swerves
        grid = np.arange(0.0, laps * route.length, SWERVE_STEP)
        lap_of_grid = np.minimum((grid // route.length).astype(int), laps - 1)
        s_in = grid - lap_of_grid * route.length
        t = route.tangent(s_in)
        normal = np.stack([-t[:, 1], t[:, 0]], -1)
        lat_all = np.empty(len(grid))
        for k in range(laps):
            m = lap_of_grid == k
            lat_all[m] = lateral(k, s_in[m])
        sh = _swerve(route.point(s_in), normal, lat_all, height + hgt(grid), lap_of_grid,
                     [obstacles(k) for k in range(laps)], clearance, distance)
        if sh is None:
            raise WorldError(f"world {world['name']!r}: the route cannot keep {clearance} m "
                             "from the world's objects (move them or the waypoints)")
        if sh.any():
            swerve = (grid, sh)

    def offset(k, s_in_lap):
        off = lateral(k, s_in_lap)
        if swerve is not None:
            off = off + np.interp(np.asarray(s_in_lap) + k * route.length, *swerve)
        return off

    def position(k, s_in_lap):
        t = route.tangent(s_in_lap)
        n = np.stack([-t[..., 1], t[..., 0]], -1)
        return route.point(s_in_lap) + n * np.asarray(offset(k, s_in_lap))[..., None]

    def path_curvature(k, s_in_lap, h=0.1):
        """|curvature| (1/m) of lap k's path as driven, swerves included."""
        d0 = position(k, s_in_lap) - position(k, s_in_lap - 2 * h)
        d1 = position(k, s_in_lap + 2 * h) - position(k, s_in_lap)
        return abs(math.atan2(d0[0] * d1[1] - d0[1] * d1[0], float(d0 @ d1))) / (2 * h)

    def heading(k, s_in_lap):
        d = position(k, s_in_lap + 0.05) - position(k, s_in_lap - 0.05)
        return math.atan2(d[1], d[0]) + yaw_j(s_in_lap + k * route.length)

    times, poses, lap_of = [], [], []
    dt = 1.0 / fps
    s = 0.0
    for k in range(laps):
        s -= route.length if k > 0 else 0.0  # carry the remainder of the last step over
        while s < route.length:
            p = position(k, s)
            yaw = heading(k, s)
            g = s + k * route.length
            R = camera_rotation(yaw, pit(g), rol(g))
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = [p[0], p[1], height + hgt(g)]
            times.append(len(times) * dt)
            poses.append(T)
            lap_of.append(k)
            # the offset path turns tighter on the inside of a bend: limit the turn rate there
            kappa = float(route.curvature(s))
            kappa_eff = abs(kappa) / max(1.0 - kappa * float(offset(k, s)), 0.2)
            if swerve is not None and np.interp(s + k * route.length, *swerve) != 0:
                kappa_eff = max(kappa_eff, path_curvature(k, s))  # slower round a swerve
            v = min(speed * (1 + spd(g)), w_max / max(kappa_eff, 1e-6))
            step = max(v, 0.1) * dt
            if hard_w is not None:
                for _ in range(12):  # shorten the step until the heading turns slowly enough
                    dyaw = (heading(k, s + step) - yaw + math.pi) % (2 * math.pi) - math.pi
                    if abs(dyaw) <= hard_w * dt or step < 1e-3:
                        break
                    step *= 0.8
            s += step
    return np.array(times), np.stack(poses), np.array(lap_of, int), route
