"""``vslam depth``: dense depth for every N-th frame of a sequence — SGBM stereo depth (or the
sensor's depth for RGB-D), holes filled by colorization — with previews, stats and, where the
sequence has true depth, the error of raw and filled depth against it."""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from .errors import SequenceError, require_at_least
from .fileio import atomic_dir, atomic_path, write_image, write_json
from .holefill import fill_depth, keep_freed_memory
from .io.native import depth_to_png16, frame_name
from .stereo import StereoParams, depth_errors, stereo_depth


def colorize_depth(depth: np.ndarray, dmax: float) -> np.ndarray:
    d = np.clip(depth / max(dmax, 1e-6), 0, 1)
    v = cv2.cvtColor(cv2.applyColorMap((255 * (1 - d)).astype(np.uint8), cv2.COLORMAP_TURBO),
                     cv2.COLOR_BGR2RGB)
    v[depth <= 0] = 0
    return v


def _save_depth(folder: Path, i: int, depth: np.ndarray) -> None:
    write_image(folder / frame_name(i), depth_to_png16(depth), rgb=False)
    with atomic_path(folder / frame_name(i, ".npy")) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, depth.astype(np.float32), allow_pickle=False)


def _mean(rows, key):
    vals = [r[key] for r in rows if r.get(key) is not None and np.isfinite(r[key])]
    return float(np.mean(vals)) if vals else None


def run_depth(seq, out, fill: bool = True, every: int = 1, max_frames: int | None = None,
              params: StereoParams | None = None, previews: int = 4, force: bool = False,
              progress: bool = True) -> dict:
    params = params or StereoParams()
    require_at_least(every, "every", 1)
    require_at_least(max_frames, "max_frames", 1)
    has_right = seq.has_right
    first = seq[0]
    if not has_right and first.depth is None:
        raise SequenceError(f"{seq.path}: no right image and no depth: dense stereo needs a "
                            f"stereo pair (or an RGB-D sensor's depth to fill)")
    if has_right and seq.camera.bf is None:
        raise SequenceError(f"{seq.path}: stereo images but no baseline in the calibration")
    idx = list(range(0, len(seq), every))
    if max_frames is not None:
        idx = idx[:max_frames]
    preview_at = set(np.linspace(0, len(idx) - 1, min(previews, len(idx))).astype(int).tolist())
    if fill:
        keep_freed_memory()  # frame after frame reuses the solver's memory (see its doc)
    rows = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(idx), desc="depth", unit="frame", mininterval=0.5, disable=None)
    with atomic_dir(out, force) as tmp:
        for d in ("raw", "filled", "preview") if fill else ("raw", "preview"):
            (tmp / d).mkdir()
        for k, i in enumerate(idx):
            f = seq[i]
            t0 = time.perf_counter()
            if has_right:
                raw = stereo_depth(f.left, f.right, seq.camera.bf, params)
                truth = f.depth  # rendered / sensor depth, when the sequence has it
                source = "stereo"
            else:
                raw = np.where(np.isfinite(f.depth), f.depth, 0).astype(np.float32)
                truth = None
                source = "sensor"
            t_stereo = time.perf_counter() - t0
            row = dict(frame=i, timestamp=f.timestamp, source=source,
                       density_raw=float((raw > 0).mean()), stereo_s=t_stereo)
            _save_depth(tmp / "raw", i, raw)
            filled = None
            if fill:
                t1 = time.perf_counter()
                filled = fill_depth(f.left_rgb, raw)
                row["fill_s"] = time.perf_counter() - t1
                row["density_filled"] = float((filled > 0).mean())
                _save_depth(tmp / "filled", i, filled)
            if truth is not None:
                row["raw_vs_truth"] = depth_errors(raw, truth)
                if filled is not None:
                    row["filled_vs_truth"] = depth_errors(filled, truth)
            if k in preview_at:
                dmax = float(np.percentile(raw[raw > 0], 98)) if (raw > 0).any() else 1.0
                tiles = [f.left_rgb, colorize_depth(raw, dmax)]
                if filled is not None:
                    tiles.append(colorize_depth(filled, dmax))
                write_image(tmp / "preview" / frame_name(i), np.hstack(tiles))
            rows.append(row)
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
        summary = dict(frames=len(rows), every=every, fill=fill, source=rows[0]["source"],
                       density_raw=_mean(rows, "density_raw"),
                       density_filled=_mean(rows, "density_filled"),
                       stereo_s=_mean(rows, "stereo_s"), fill_s=_mean(rows, "fill_s"))
        for key in ("raw_vs_truth", "filled_vs_truth"):
            errs = [r[key] for r in rows if key in r]
            if errs:
                summary[key] = {m: _mean(errs, m) for m in errs[0]}
        write_json(tmp / "stats.json", dict(sequence=str(seq.path), params=vars(params),
                                            summary=summary, frames=rows))
    return summary
