"""Procedural, tileable textures for the renderer (numpy + OpenCV, deterministic per seed).

Every generator returns an S×S×3 float32 albedo in [0, 1] (linear light). Noise comes from
FFT-filtered white noise, so it tiles seamlessly; regular patterns use integer periods.
A material in a world file names a generator, its parameters and a seed, so two materials of the
same kind still look different (ORB matching must stay unambiguous), while objects that share one
material (identical chairs) look identical on purpose.
"""
from __future__ import annotations

import cv2
import numpy as np

WORDS = ("EXIT", "ROOM", "LAB", "CAFE", "NORTH", "MAP", "SALE", "OPEN", "DATA", "ROBOT", "ZONE",
         "PARK", "HOME", "STOP", "SLAM", "DEPTH", "ATLAS", "GREEN", "DELTA", "OMEGA", "WAY",
         "ART", "JAZZ", "TOUR", "LOFT", "NOTE", "FIG", "PLAN", "AREA", "PORT", "HALL", "BOOK")


def fractal_noise(rng, size: int, beta: float = 2.0, lo: int = 2, octaves_hi: int | None = None,
                  channels: int = 1) -> np.ndarray:
    """Tileable 1/f^beta noise, zero mean, unit std (S×S×channels)."""
    f = np.fft.fftfreq(size) * size
    fx, fy = np.meshgrid(f, f)
    r = np.sqrt(fx * fx + fy * fy)
    amp = np.where(r >= lo, 1.0 / np.maximum(r, 1e-6) ** (beta / 2.0), 0.0)
    if octaves_hi:
        amp[r > octaves_hi] = 0.0
    out = np.empty((size, size, channels), np.float32)
    for c in range(channels):
        spec = (rng.standard_normal((size, size)) + 1j * rng.standard_normal((size, size))) * amp
        n = np.real(np.fft.ifft2(spec))
        out[..., c] = (n - n.mean()) / (n.std() + 1e-9)
    return out


def _col(c) -> np.ndarray:
    return np.asarray(c, np.float32).reshape(1, 1, 3)


def _srgb_to_linear(c):
    return np.asarray(c, np.float32) ** 2.2


def paint(rng, size, color=(0.8, 0.78, 0.72), variation=0.03, **_):
    n = fractal_noise(rng, size, beta=2.6, lo=1)
    fine = fractal_noise(rng, size, beta=0.5, lo=size // 8)
    base = _col(_srgb_to_linear(color))
    return base * (1.0 + variation * n + 0.5 * variation * fine)


def wood(rng, size, color=(0.55, 0.36, 0.2), planks=4, ring=18.0, **_):
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    warp = fractal_noise(rng, size, beta=3.0, lo=1)[..., 0]
    out = np.zeros((size, size, 3), np.float32)
    plank = np.floor(y * planks).astype(int)
    offs = rng.random(planks + 1) * 10
    shade = 0.8 + 0.4 * rng.random(planks + 1)
    rings = np.sin(2 * np.pi * (ring * (x * 0.15 + (y * planks - plank) * 0.9)
                                + offs[plank] + 0.8 * warp))
    grain = fractal_noise(rng, size, beta=1.0, lo=size // 16)[..., 0]
    v = (0.75 + 0.15 * rings + 0.06 * grain) * shade[plank]
    seam = np.abs((y * planks) - np.round(y * planks)) * size / planks < 1.2
    v[seam] *= 0.45
    out[:] = _col(_srgb_to_linear(color)) * v[..., None]
    return out


def tiles(rng, size, color=(0.75, 0.73, 0.7), n=4, grout=(0.35, 0.33, 0.3), jitter=0.12, **_):
    y, x = np.mgrid[0:size, 0:size]
    tx, ty = x * n // size, y * n // size
    tint = 1.0 + jitter * (rng.random((n, n, 3)) - 0.5) * 2
    base = _col(_srgb_to_linear(color)) * tint[ty, tx]
    speck = fractal_noise(rng, size, beta=0.8, lo=size // 16, channels=1)
    out = base * (1.0 + 0.06 * speck)
    g = size // n
    line = ((x % g) < 2) | ((y % g) < 2)
    out[line] = _srgb_to_linear(grout)
    return out.astype(np.float32)


def brick(rng, size, color=(0.6, 0.3, 0.22), rows=8, cols=4, **_):
    """Bricks of irregular length and colour, each with its own surface noise, chips and
    mortar of varying width, so that no two bricks look alike (stereo and ORB matching on a
    brick wall stay unambiguous, as on a real one)."""
    y, x = np.mgrid[0:size, 0:size]
    h = size // rows
    r = y // h
    out = np.zeros((size, size, 3), np.float32)
    base = _srgb_to_linear(color)
    grain = fractal_noise(rng, size, beta=1.0, lo=size // 32, channels=1)[..., 0]
    blotch = fractal_noise(rng, size, beta=2.2, lo=2, channels=1)[..., 0]
    mortar_c = _srgb_to_linear((0.72, 0.69, 0.63)) * (1 + 0.08 * blotch[..., None])
    mortar = (y % h) < 2 + (rng.random() < 0.5)
    brick_id = np.zeros((size, size), int)
    for row in range(rows):
        # random brick lengths that sum to the tile width (tileable across the row)
        lengths = rng.integers(size // (cols + 2), size // (cols - 1), cols + 2)
        edges = np.cumsum(lengths)
        edges = (edges * size / edges[-1]).astype(int)
        shift = int(rng.integers(0, size))
        sel = r == row
        xs = (x[sel] + shift) % size
        bid = np.searchsorted(edges, xs, side="right")
        brick_id[sel] = row * 100 + bid
        mortar[sel] |= np.isin(xs, np.concatenate([edges - 1, edges - 2, [0, 1]]))
    uniq, inv = np.unique(brick_id, return_inverse=True)
    tint = rng.uniform(0.6, 1.35, (len(uniq), 3)) * rng.uniform(0.8, 1.2, (len(uniq), 1))
    out = base * tint[inv.reshape(size, size)] * (1 + 0.22 * grain[..., None]
                                                     + 0.12 * blotch[..., None])
    chips = fractal_noise(rng, size, beta=0.6, lo=size // 8)[..., 0] > 2.2
    out[chips] *= 0.55
    out[mortar] = mortar_c[mortar]
    return out.astype(np.float32)


def fabric(rng, size, color=(0.3, 0.35, 0.55), weave=64, **_):
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    k = 2 * np.pi * weave / size
    w = 0.5 + 0.25 * (np.sin(k * x) * np.sign(np.sin(k * y / 2 + 0.3)) + 1) * 0.5
    mott = fractal_noise(rng, size, beta=2.2, lo=1)[..., 0]
    hue = fractal_noise(rng, size, beta=2.0, lo=2, channels=3)
    out = _col(_srgb_to_linear(color)) * (0.75 + 0.25 * w + 0.12 * mott)[..., None]
    return (out * (1 + 0.05 * hue)).astype(np.float32)


def carpet(rng, size, color=(0.45, 0.2, 0.18), pattern=True, **_):
    speck = fractal_noise(rng, size, beta=0.3, lo=size // 6, channels=3)
    blot = fractal_noise(rng, size, beta=2.4, lo=2)
    out = _col(_srgb_to_linear(color)) * (1 + 0.25 * speck * 0.5 + 0.15 * blot)
    if pattern:  # a woven border motif with medallions
        y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
        m = (np.sin(2 * np.pi * 3 * x) * np.sin(2 * np.pi * 3 * y) > 0.55)
        out[m] *= _col(rng.uniform(0.5, 1.6, 3))[0]
    return out.astype(np.float32)


def stone(rng, size, color=(0.7, 0.7, 0.68), **_):
    turb = np.abs(fractal_noise(rng, size, beta=2.0, lo=1)[..., 0])
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    veins = np.sin(2 * np.pi * (2 * x + 3 * turb))
    v = 0.8 + 0.15 * veins + 0.1 * fractal_noise(rng, size, beta=1.0, lo=size // 16)[..., 0]
    return (_col(_srgb_to_linear(color)) * v[..., None]).astype(np.float32)


def metal(rng, size, color=(0.55, 0.56, 0.58), **_):
    n = fractal_noise(rng, size, beta=1.0, lo=4)[..., 0]
    k = size // 4 | 1  # brushed along x: a wrap-around box filter keeps it tileable
    padded = np.concatenate([n[:, -(k // 2):], n, n[:, :k // 2]], axis=1)
    brushed = cv2.blur(padded, (k, 1))[:, k // 2:k // 2 + size]
    v = 0.85 + 0.25 * brushed / (brushed.std() + 1e-6) * 0.3
    return (_col(_srgb_to_linear(color)) * v[..., None]).astype(np.float32)


def _rand_color(rng, sat=0.8):
    c = rng.random(3)
    c = c / (c.max() + 1e-6)
    grey = c.mean()
    return np.clip(grey + (c - grey) * sat * 1.5, 0.03, 1.0)


def poster(rng, size, background=None, shapes=28, text=True, **_):
    """Posters and pictures: shapes, stripes, gradients and words, different for every seed."""
    bg = _rand_color(rng, 0.5) if background is None else np.asarray(background, float)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    g = rng.random(3) * 0.4
    base = np.ones((size, size, 3), np.float32) * bg.astype(np.float32) * (1 - g * x[..., None])
    img = np.ascontiguousarray(np.clip(base * 255, 0, 255).astype(np.uint8))  # OpenCV draws on 8 bit

    def c255(col):
        return tuple(float(v) * 255.0 for v in col)

    for _ in range(shapes):
        c = c255(_rand_color(rng))
        kind = rng.integers(0, 4)
        p = (int(rng.integers(0, size)), int(rng.integers(0, size)))
        s = int(rng.integers(size // 24, size // 5))
        if kind == 0:
            cv2.circle(img, p, s, c, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, p, (p[0] + s, p[1] + int(s * rng.uniform(0.4, 2))), c, -1)
        elif kind == 2:
            pts = rng.integers(-s, s, (3, 2)) + np.array(p)
            cv2.fillPoly(img, [pts.astype(np.int32)], c, cv2.LINE_AA)
        else:
            q = (int(rng.integers(0, size)), int(rng.integers(0, size)))
            cv2.line(img, p, q, c, int(rng.integers(2, 8)), cv2.LINE_AA)
    if text:
        for _ in range(int(rng.integers(2, 5))):
            word = " ".join(rng.choice(WORDS, int(rng.integers(1, 3))))
            scale = size / 256 * rng.uniform(0.8, 1.8)
            p = (int(rng.integers(0, size // 2)), int(rng.integers(size // 8, size)))
            cv2.putText(img, word, p, cv2.FONT_HERSHEY_DUPLEX, scale,
                        c255(_rand_color(rng, 0.2)), max(1, int(2 * scale)), cv2.LINE_AA)
    return ((img.astype(np.float32) / 255.0) ** 2.2).astype(np.float32)


def books(rng, size, **_):
    """A shelf's worth of book spines: strips of colour and height with titles."""
    img = np.zeros((size, size, 3), np.float32) + 0.08
    x = 0
    while x < size:
        w = int(rng.integers(size // 40, size // 12))
        top = int(rng.integers(0, size // 4))
        c = _rand_color(rng, 0.7) * rng.uniform(0.4, 1.0)
        img[top:, x:x + w] = c
        if rng.random() < 0.5:
            band = int(rng.integers(top, size - 8))
            img[band:band + max(2, size // 60), x:x + w] = _rand_color(rng, 0.2)
        x += w + int(rng.integers(0, 3))
    return (np.clip(img, 0, 1) ** 2.2).astype(np.float32)


def screen(rng, size, **_):
    img = np.zeros((size, size, 3), np.float32) + 0.03
    for r in range(6, size - 6, max(6, size // 24)):
        x0 = int(rng.integers(4, size // 3))
        x1 = int(rng.integers(size // 2, size - 4))
        img[r:r + max(2, size // 80), x0:x1] = _rand_color(rng, 0.3) * 0.8
    return (img ** 2.2).astype(np.float32)


GENERATORS = dict(paint=paint, wood=wood, tiles=tiles, brick=brick, fabric=fabric, carpet=carpet,
                  stone=stone, metal=metal, poster=poster, books=books, screen=screen)


def make_texture(kind: str, size: int, seed: int, **params) -> np.ndarray:
    if kind not in GENERATORS:
        raise ValueError(f"unknown texture kind {kind!r} (one of {', '.join(GENERATORS)})")
    rng = np.random.default_rng(seed)
    tex = GENERATORS[kind](rng, size, **params)
    return np.clip(tex, 0.0, 1.0).astype(np.float32)
