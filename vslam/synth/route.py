"""Camera motion along a world's closed route: several laps, each offset sideways, with smooth
noise, robot-like speeds and turn rates, and the camera's small height and pitch wobble."""
from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline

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


def drive(world: dict, laps: int, fps: float, speed: float, lap_offset: float, seed: int,
          max_turn_deg_s: float = 50.0):
    """Times (s), 4×4 world poses of the left camera, and the lap index of every frame."""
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

    def position(k, s_in_lap):
        t = route.tangent(s_in_lap)
        n = np.stack([-t[..., 1], t[..., 0]], -1)
        return route.point(s_in_lap) + n * lateral(k, s_in_lap)[..., None]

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
            kappa_eff = abs(kappa) / max(1.0 - kappa * float(lateral(k, s)), 0.2)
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
