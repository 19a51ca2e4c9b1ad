"""Render a whole multi-lap sequence of a world into the native format."""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..camera import StereoCamera
from ..errors import require_at_least
from ..fileio import atomic_dir
from ..geometry import inv_pose
from ..io.native import NativeWriter
from ..io.trajectory import Trajectory
from .render import Imager, Renderer
from .route import drive
from .world import (box_distance, build_boxes, lap_lights, lap_state, load_world,
                    wall_distance)


@dataclass
class SynthOptions:
    world: str = "living_room"
    laps: int = 3
    seed: int = 0
    world_seed: int | None = None  # textures; None = ``seed``. Same value = same-looking world
    fps: float = 15.0
    speed: float = 0.6  # m/s on straight stretches
    lap_offset: float = 0.5  # sideways offset amplitude between laps (m)
    width: int = 640
    height: int = 480
    fx: float = 500.0
    baseline: float = 0.12
    max_frames: int | None = None
    lighting_change: bool = True
    moved_objects: bool = True
    doors: bool = True
    clearance: float = 0.25  # m the camera keeps from every object: the path swerves round
    # what its lane (offset, noise) would run into, moved objects are not moved into it
    # (0 = neither: the path and the moves as drawn, even through furniture)
    noise: float = 1.0  # sensor noise scale (0 = none)
    blur: float = 0.6
    kitti: bool = False
    tex_size: int = 256
    nthreads: int = 0  # ray-casting threads (0 = all)

    def camera(self) -> StereoCamera:
        scale = self.width / 640.0
        return StereoCamera(fx=self.fx * scale, fy=self.fx * scale, cx=(self.width - 1) / 2.0,
                            cy=(self.height - 1) / 2.0, width=self.width, height=self.height,
                            baseline=self.baseline, fps=self.fps)


def plan(world: dict, opts: SynthOptions):
    """The run as driven: times, camera poses (4×4, world), lap of each frame, the route, and
    each lap's object states. Objects as written (with the lap's doors) are what the path
    keeps clear of; movable objects are then moved, but not into the lap's path."""
    def fixed(k):
        return build_boxes(world, lap_state(world, k, opts.seed, False, opts.doors))

    def distance(boxes, points):  # to the nearest object or wall
        return np.minimum(box_distance(boxes, points), wall_distance(world, points))

    times, poses, laps, route = drive(world, opts.laps, opts.fps, opts.speed, opts.lap_offset,
                                      opts.seed, obstacles=fixed, clearance=opts.clearance,
                                      distance=distance)
    states = [lap_state(world, k, opts.seed, opts.moved_objects, opts.doors,
                        path=poses[laps == k][:, :3, 3], clearance=opts.clearance)
              for k in range(opts.laps)]
    return times, poses, laps, route, states


def render_frames(opts: SynthOptions, progress=None, planned=None):
    """Yield (index, lap, T_world_cam, left RGB, right RGB, depth) for every frame
    (``planned``: what :func:`plan` gave for these options, if made already)."""
    world = load_world(opts.world)
    cam = opts.camera()
    times, poses, laps, _, states_of = planned if planned is not None else plan(world, opts)
    n = len(times) if opts.max_frames is None else min(len(times), opts.max_frames)
    renderer = Renderer(world, cam, tex_size=opts.tex_size,
                        seed=opts.seed if opts.world_seed is None else opts.world_seed, nthreads=opts.nthreads)
    imagers = (Imager(cam.width, cam.height, opts.seed * 2 + 1, opts.noise, opts.blur),
               Imager(cam.width, cam.height, opts.seed * 2 + 2, opts.noise, opts.blur))
    T_lr = np.eye(4)
    T_lr[0, 3] = cam.baseline
    current_lap = None
    for i in range(n):
        lap = int(laps[i])
        if lap != current_lap:
            lights, ambient = lap_lights(world, lap, opts.seed, opts.lighting_change)
            renderer.set_state(build_boxes(world, states_of[lap]), lights, ambient)
            current_lap = lap
        T = poses[i]
        t_l, f_l, d_l, c_l = renderer.cast(T)
        rad_l = renderer.shade(t_l, f_l, d_l, c_l)
        t_r, f_r, d_r, c_r = renderer.cast(T @ T_lr)
        rad_r = renderer.shade(t_r, f_r, d_r, c_r)
        e = imagers[0].next_exposure(float(rad_l.mean()))
        left = imagers[0].develop(rad_l, renderer.vignette, e)
        right = imagers[1].develop(rad_r, renderer.vignette, e, gain=0.97)
        depth = t_l.reshape(cam.height, cam.width).astype(np.float32)
        depth[~np.isfinite(depth)] = 0
        yield i, lap, T, left, right, depth, times[i]
        if progress is not None:
            progress.update(1)


def render_sequence(out: str | Path, opts: SynthOptions, force: bool = False,
                    progress: bool = True) -> dict:
    """Render into ``out`` atomically (a temporary folder renamed at the end)."""
    require_at_least(opts.laps, "laps", 1)
    require_at_least(opts.max_frames, "max_frames", 1)
    world = load_world(opts.world)  # fail early on an unknown world
    with atomic_dir(out, force) as tmp:
        cam = opts.camera()
        writer = NativeWriter(tmp, cam, kitti=opts.kitti)
        planned = plan(world, opts)
        _, poses_all, _, route, _ = planned
        n = len(poses_all) if opts.max_frames is None else min(len(poses_all), opts.max_frames)
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=n, desc=f"render {world['name']}", unit="frame", mininterval=0.5,
                       disable=None)
        t0 = time.perf_counter()
        ts, Ps, lap_idx = [], [], []
        for i, lap, T, left, right, depth, t in render_frames(opts, bar, planned):
            writer.write_frame(i, left, right, depth)
            ts.append(t)
            Ps.append(T)
            lap_idx.append(lap)
        elapsed = time.perf_counter() - t0
        if bar is not None:
            bar.close()
        Ps = np.stack(Ps)
        T_world_gt = Ps[0].copy()  # GT frame = first camera (frame 0 is the identity)
        gt = Trajectory(np.array(ts), inv_pose(T_world_gt) @ Ps)
        meta = dict(source="vslam synth", world=world["name"], seed=opts.seed,
                    laps=int(max(lap_idx)) + 1, fps=opts.fps, route_length_m=route.length,
                    T_world_gt=T_world_gt.tolist(), options=asdict(opts),
                    render_seconds=round(elapsed, 3))
        writer.finish(gt, np.array(lap_idx), meta)
    return dict(out=str(out), frames=len(ts), laps=int(max(lap_idx)) + 1,
                seconds=elapsed, fps=len(ts) / max(elapsed, 1e-9))
