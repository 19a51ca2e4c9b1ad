"""CPU ray casting of a world (open3d's RaycastingScene), textured and Lambert-shaded.

The room shell (floor, ceiling, four walls) is intersected analytically; furniture goes into
Embree's BVH and only the pixels inside the projected bounding rectangles of its boxes are cast
against it. Textures are sampled from a mip-mapped atlas with ``cv2.remap``. Imaging effects
(auto exposure with jitter, vignetting, gamma, read and shot noise, slight optical blur) are
applied per camera, so left and right images differ the way two real sensors do.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import open3d as o3d

from ..camera import StereoCamera
from .textures import make_texture
from .world import Box

PAD = 2
BUILTIN_MATERIALS = {
    "default": dict(kind="paint", color=[0.6, 0.6, 0.6], tile=1.0),
    "doorway": dict(kind="paint", color=[0.08, 0.07, 0.07], tile=1.0, variation=0.2),
}


def _face_axes(n: np.ndarray, x_axis: np.ndarray):
    """Texture axes of a face with normal ``n``: on a vertical face u runs to the right of a
    viewer facing it and v downwards (text reads the right way); on a horizontal face u is
    ``x_axis``."""
    z = np.array([0.0, 0.0, 1.0])
    if abs(n[2]) < 0.5:
        u = np.cross(z, n)
        return u / np.linalg.norm(u), -z
    u = np.array(x_axis, float)
    return u, np.cross(n, u)


def _face_frames(center, R, half):
    """Six faces of an oriented box: (normal, origin, u, v, extent_u, extent_v) in world."""
    faces = []
    for axis in range(3):
        for sgn in (1.0, -1.0):
            n = R[:, axis] * sgn
            u, v = _face_axes(n, R[:, 0])
            hu = float(np.abs(R.T @ u) @ half)
            hv = float(np.abs(R.T @ v) @ half)
            hn = float(half[axis])
            origin = center + n * hn - u * hu - v * hv
            faces.append((n, origin, u, v, 2 * hu, 2 * hv))
    return faces


def _sample(img: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Bilinear lookups at scattered points (remap wants 2-D maps below 32767 rows)."""
    n = len(mx)
    cols = 1024
    rows = -(-n // cols)
    pad = rows * cols - n
    mx = np.pad(mx, (0, pad)).reshape(rows, cols)
    my = np.pad(my, (0, pad)).reshape(rows, cols)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR).reshape(-1, 3)[:n]


class Renderer:
    def __init__(self, world: dict, camera: StereoCamera, tex_size: int = 256, levels: int = 5,
                 seed: int = 0, nthreads: int = 0):
        self.world = world
        self.camera = camera
        self.nthreads = nthreads
        self.room = np.array(world["room"]["size"], float)
        mats = {**BUILTIN_MATERIALS, **world["materials"]}
        self.mat_names = list(mats)
        self.mat_index = {n: i for i, n in enumerate(self.mat_names)}
        self.mat_tile = np.array([float(mats[n].get("tile", 1.0)) for n in self.mat_names])
        self._build_atlas(mats, tex_size, levels, seed)
        W, H = camera.width, camera.height
        u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
        self._X = ((u - camera.cx) / camera.fx).reshape(-1).astype(np.float32)
        self._Y = ((v - camera.cy) / camera.fy).reshape(-1).astype(np.float32)
        self._k3 = np.ones((3, 3), np.uint8)
        grid = np.arange(W * H).reshape(H, W)
        self._sub = np.ascontiguousarray(grid[::2, ::2]).reshape(-1)
        self._sub_shape = grid[::2, ::2].shape
        self._dd = self._X * self._X + self._Y * self._Y + 1.0  # |ray|², the same in any pose
        r2 = ((u - W / 2) ** 2 + (v - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
        self.vignette = (1.0 - 0.35 * r2 - 0.1 * r2 * r2).astype(np.float32)
        self._shell_faces = self._shell(world["room"])
        self.set_state([], [], 0.3)

    # -- textures --------------------------------------------------------------------------
    def _build_atlas(self, mats, S, levels, seed):
        n = len(self.mat_names)
        cols = int(math.ceil(math.sqrt(n)))
        rows = int(math.ceil(n / cols))
        levels_img, levels_geom = [], []
        base = []
        for i, name in enumerate(self.mat_names):
            m = dict(mats[name])
            kind = m.pop("kind")
            m.pop("tile", None)
            mseed = int(m.pop("seed", i)) + 1000 * seed
            base.append(make_texture(kind, S, mseed, **m))
        for lv in range(levels):
            s = max(4, S >> lv)
            cell = s + 2 * PAD
            A = np.zeros((rows * cell, cols * cell, 3), np.float32)
            for i, tex in enumerate(base):
                t = tex if s == S else cv2.resize(tex, (s, s), interpolation=cv2.INTER_AREA)
                r, c = divmod(i, cols)
                A[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell] = np.pad(
                    t, ((PAD, PAD), (PAD, PAD), (0, 0)), mode="wrap")
            levels_img.append(A)
            levels_geom.append((s, cell, cols))
        self.tex_size = S
        self.n_levels = levels
        width = levels_img[0].shape[1]
        y0, stack = 0, []
        kx, ky, ks = [], [], []
        for A, (s, cell, cols_) in zip(levels_img, levels_geom):
            stack.append(np.pad(A, ((0, 0), (0, width - A.shape[1]), (0, 0))))
            for i in range(n):
                r, c = divmod(i, cols_)
                kx.append(c * cell + PAD - 0.5)
                ky.append(y0 + r * cell + PAD - 0.5)
                ks.append(s)
            y0 += A.shape[0]
        self.atlas_all = np.ascontiguousarray(np.vstack(stack))
        self.key_x = np.array(kx, np.float32)
        self.key_y = np.array(ky, np.float32)
        self.key_size = np.array(ks, np.float32)

    # -- geometry --------------------------------------------------------------------------
    def _shell(self, shell):
        sx, sy, sz = self.room
        m = shell.get("materials", {})
        def mi(key):
            return self.mat_index.get(m.get(key, m.get("walls", "default")), 0)
        # (normal, origin, u, v, extent_u, extent_v, material) for the inside faces
        faces = []
        spec = [("west", [1, 0, 0], [0, 0, 0]), ("east", [-1, 0, 0], [sx, 0, 0]),
                ("south", [0, 1, 0], [0, 0, 0]), ("north", [0, -1, 0], [0, sy, 0]),
                ("floor", [0, 0, 1], [0, 0, 0]), ("ceiling", [0, 0, -1], [0, 0, sz])]
        for name, n, o in spec:
            n = np.array(n, float)
            u, v = _face_axes(n, [1.0, 0.0, 0.0])
            # texture origin at the top of the walls (v runs down), at the corner on floor/ceiling
            origin = np.array(o, float) + (np.array([0, 0, sz]) if abs(n[2]) < 0.5 else 0.0)
            faces.append((n, origin, u, v, 1.0, 1.0, mi(name)))
        return faces

    def set_state(self, boxes: list[Box], lights: list[dict], ambient: float):
        """Build the BVH and per-face tables for one lap's world state."""
        normals, origins, us, vs, tiles_u, tiles_v, mats, clamp = [], [], [], [], [], [], [], []
        for n, o, u, v, eu, ev, m in self._shell_faces:
            t = self.mat_tile[m]
            normals.append(n); origins.append(o); us.append(u); vs.append(v)
            tiles_u.append(t); tiles_v.append(t); mats.append(m); clamp.append(False)
        verts, tris = [], []
        corner_sets = []
        for b in boxes:
            m = self.mat_index.get(b.material)
            if m is None:
                raise ValueError(f"world uses undefined material {b.material!r}")
            R = b.R
            for n, o, u, v, eu, ev in _face_frames(b.center, R, b.half):
                fi = len(normals)
                if b.mapping == "stretch":
                    tu, tv, cl = max(eu, 1e-6), max(ev, 1e-6), True
                else:
                    tu = tv = self.mat_tile[m]
                    cl = False
                normals.append(n); origins.append(o); us.append(u); vs.append(v)
                tiles_u.append(tu); tiles_v.append(tv); mats.append(m); clamp.append(cl)
                quad = [o, o + u * eu, o + u * eu + v * ev, o + v * ev]
                base = len(verts)
                verts += quad
                tris += [(base, base + 1, base + 2, fi), (base, base + 2, base + 3, fi)]
            corner_sets.append(b.corners())
        self.face_normal = np.array(normals, np.float32)
        self.face_origin = np.array(origins, np.float32)
        self.face_u = (np.array(us) / np.array(tiles_u)[:, None]).astype(np.float32)
        self.face_v = (np.array(vs) / np.array(tiles_v)[:, None]).astype(np.float32)
        self.face_tpm = (self.tex_size / np.minimum(tiles_u, tiles_v)).astype(np.float32)
        self.face_mat = np.array(mats, np.int32)
        self.face_clamp = np.array(clamp, bool)
        self.scene = o3d.t.geometry.RaycastingScene()
        if tris:
            t = np.array(tris, np.int64)
            self.tri_face = t[:, 3].astype(np.int32)
            mesh = o3d.t.geometry.TriangleMesh()
            mesh.vertex.positions = o3d.core.Tensor(np.array(verts, np.float32))
            mesh.triangle.indices = o3d.core.Tensor(t[:, :3].astype(np.int32))
            self.scene.add_triangles(mesh)
            self.box_corners = np.stack(corner_sets)
        else:
            self.tri_face = np.zeros(0, np.int32)
            self.box_corners = np.zeros((0, 8, 3))
        self.lights = lights
        self.ambient = ambient

    # -- casting ---------------------------------------------------------------------------
    def _furniture_mask(self, T_wc: np.ndarray) -> np.ndarray:
        cam = self.camera
        W, H = cam.width, cam.height
        mask = np.zeros((H, W), np.uint8)
        if len(self.box_corners) == 0:
            return mask.astype(bool)
        R, c = T_wc[:3, :3], T_wc[:3, 3]
        pc = (self.box_corners - c) @ R  # (B, 8, 3) camera frame
        z = pc[..., 2]
        near = 0.02
        for b in range(len(pc)):
            zb = z[b]
            if zb.max() <= near:
                continue
            pts = pc[b]
            if zb.min() < near:  # straddles the image plane: clip box edges at z = near
                front = pts[zb >= near]
                back = pts[zb < near]
                f_ = front[:, None, :]
                b_ = back[None, :, :]
                w = (near - b_[..., 2]) / (f_[..., 2] - b_[..., 2])
                cut = b_ + (f_ - b_) * w[..., None]
                pts = np.concatenate([front, cut.reshape(-1, 3)])
            uv = np.stack([cam.fx * pts[:, 0] / pts[:, 2] + cam.cx,
                           cam.fy * pts[:, 1] / pts[:, 2] + cam.cy], axis=1)
            if (uv.max(0) < -2).any() or uv[:, 0].min() > W + 2 or uv[:, 1].min() > H + 2:
                continue
            # A convex box projects to the convex hull of its (clipped) corners.
            hull = cv2.convexHull(np.clip(np.round(uv), -1e5, 1e5).astype(np.int32))
            cv2.fillConvexPoly(mask, hull, 1)
        # one pixel of margin: pixels the hull's rasterisation only grazes are cast too
        return cv2.dilate(mask, self._k3).astype(bool)

    def cast(self, T_wc: np.ndarray):
        """Per pixel: depth along the optical axis (m), the face hit, and the ray directions
        (three 1-D arrays, world frame, camera-frame z component 1)."""
        R = T_wc[:3, :3].astype(np.float32)
        c = T_wc[:3, 3].astype(np.float32)
        X, Y = self._X, self._Y
        d = [R[k, 0] * X + R[k, 1] * Y + R[k, 2] for k in range(3)]
        # Room shell from inside: the nearest exit over the three axes.
        t = np.full(X.shape, np.inf, np.float32)
        face = np.zeros(X.shape, np.int32)
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(3):
                pos = d[k] > 0
                tk = np.where(pos, np.float32(self.room[k]) - c[k], -c[k]) / d[k]
                tk[~(tk >= 0)] = np.inf
                closer = tk < t
                t[closer] = tk[closer]
                face[closer] = 2 * k + pos[closer]
        mask = self._furniture_mask(T_wc).reshape(-1)
        idx = np.flatnonzero(mask)
        if idx.size:
            rays = np.empty((idx.size, 6), np.float32)
            rays[:, :3] = c
            for k in range(3):
                rays[:, 3 + k] = d[k][idx]
            hit = self.scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.nthreads)
            th = hit["t_hit"].numpy()
            closer = th < t[idx]  # inf (a miss) is never closer
            j = idx[closer]
            t[j] = th[closer]
            face[j] = self.tri_face[hit["primitive_ids"].numpy()[closer].astype(np.int64)]
        return t, face, d, c

    # -- shading ---------------------------------------------------------------------------
    def shade(self, t, face, d, c) -> np.ndarray:
        """Linear radiance (H×W×3) of the surfaces hit.

        Texture coordinates are written per pixel as t·(ray · face vector) + a per-face
        constant, so the heavy arrays stay one-dimensional float32."""
        dx, dy, dz = d
        fu, fv, fo, fn = self.face_u, self.face_v, self.face_origin, self.face_normal

        take = np.take

        def along(vec):  # ray direction · per-face vector, per pixel
            v0, v1, v2 = (np.ascontiguousarray(vec[:, k]) for k in range(3))
            return dx * take(v0, face) + dy * take(v1, face) + dz * take(v2, face)

        ku = ((c - fo) * fu).sum(1).astype(np.float32)  # (c - o) · u per face
        kv = ((c - fo) * fv).sum(1).astype(np.float32)
        u = t * along(fu) + take(ku, face)
        v = t * along(fv) + take(kv, face)
        cl = take(self.face_clamp, face)
        u = np.where(cl, np.clip(u, 0.0, 1.0), u - np.floor(u))
        v = np.where(cl, np.clip(v, 0.0, 1.0), v - np.floor(v))
        # Mip level from the footprint of one pixel in texels, then one lookup in the atlas.
        tpp = t * take(self.face_tpm / np.float32(self.camera.fx), face)
        level = np.clip(np.log2(np.maximum(tpp, 1e-6)) + 0.5, 0, self.n_levels - 1).astype(np.int32)
        key = level * len(self.mat_names) + take(self.face_mat, face)
        size = take(self.key_size, key)
        mx = take(self.key_x, key) + u * size
        my = take(self.key_y, key) + v * size
        albedo = _sample(self.atlas_all, mx, my)
        # Lambert lighting varies slowly: evaluate it on every other pixel and interpolate.
        H, W = self.camera.height, self.camera.width
        sub = self._sub
        fs, ts = face[sub], t[sub]
        sx, sy, sz = dx[sub], dy[sub], dz[sub]
        n0, n1, n2 = (take(np.ascontiguousarray(fn[:, k]), fs) for k in range(3))
        sign = np.where(sx * n0 + sy * n1 + sz * n2 > 0, np.float32(-1), np.float32(1))
        px, py, pz = c[0] + ts * sx, c[1] + ts * sy, c[2] + ts * sz
        light = np.full((len(ts), 3), self.ambient, np.float32)
        for L in self.lights:
            lx, ly, lz = (np.float32(v) - q for v, q in zip(L["at"], (px, py, pz)))
            r2 = lx * lx + ly * ly + lz * lz
            ndl = np.maximum((n0 * lx + n1 * ly + n2 * lz) * sign, 0)
            w = ndl / np.sqrt(r2 + np.float32(1e-9)) * (
                np.float32(L["intensity"]) / (1 + r2 * np.float32(1.0 / L["falloff"] ** 2)))
            light += w[:, None] * L["color"].astype(np.float32)[None, :]
        hs, ws = self._sub_shape
        light = cv2.resize(light.reshape(hs, ws, 3), (W, H), interpolation=cv2.INTER_LINEAR)
        return albedo.reshape(H, W, 3) * light




class Imager:
    """Turns linear radiance into 8-bit camera images: exposure, vignetting, gamma, noise, blur."""

    def __init__(self, width: int, height: int, seed: int, noise: float = 1.0, blur: float = 0.6):
        self.rng = np.random.default_rng([seed, 5])
        self.noise = noise
        self.blur = blur
        self.exposure = 1.0
        self.bank = [self.rng.standard_normal((height + 16, width + 16, 3)).astype(np.float32)
                     for _ in range(4)]
        self.shape = (height, width)

    def next_exposure(self, mean_radiance: float, target: float = 0.18) -> float:
        want = target / max(mean_radiance, 1e-4)
        self.exposure = 0.75 * self.exposure + 0.25 * want  # auto exposure lags like a real one
        return self.exposure * float(1.0 + self.rng.uniform(-0.04, 0.04))

    def develop(self, radiance: np.ndarray, vignette: np.ndarray, exposure: float,
                gain: float = 1.0) -> np.ndarray:
        """H×W×3 linear radiance to an 8-bit image."""
        H, W = self.shape
        x = radiance * (vignette[..., None] * np.float32(exposure * gain))
        np.minimum(x, 1.0, out=x)
        np.maximum(x, 0.0, out=x)
        cv2.pow(x, 1 / 2.2, x)
        x *= 255.0
        if self.noise > 0:
            b = self.bank[int(self.rng.integers(len(self.bank)))]
            oy, ox = (int(v) for v in self.rng.integers(0, 16, 2))
            sigma = cv2.sqrt(x) * np.float32(0.12 * self.noise) + np.float32(1.2 * self.noise)
            x += sigma * b[oy:oy + H, ox:ox + W]  # read + shot noise, in DN
        img = np.clip(x + 0.5, 0, 255).astype(np.uint8)
        if self.blur > 0:
            img = cv2.GaussianBlur(img, (3, 3), self.blur)
        return img
