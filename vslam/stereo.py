"""Dense stereo depth: OpenCV SGBM with a left-right consistency check (and optionally the
ximgproc WLS filter), converted to metric depth with fx·baseline; failed pixels become holes."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class StereoParams:
    num_disparities: int = 128  # multiple of 16
    block_size: int = 5
    lr_max_diff: float = 1.0  # px; pixels failing the left-right check become holes
    uniqueness: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    wls: bool = False  # edge-aware WLS filtering; low-confidence pixels stay holes
    wls_lambda: float = 8000.0
    wls_sigma: float = 1.5
    wls_min_confidence: float = 0.5  # of the filter's confidence map, 0..1
    min_depth: float = 0.1
    max_depth: float = 20.0


def _gray(img):
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def sgbm_matcher(p: StereoParams):
    bs = p.block_size
    return cv2.StereoSGBM_create(minDisparity=0, numDisparities=p.num_disparities, blockSize=bs,
                                 P1=8 * bs * bs, P2=32 * bs * bs, disp12MaxDiff=-1,
                                 uniquenessRatio=p.uniqueness,
                                 speckleWindowSize=p.speckle_window,
                                 speckleRange=p.speckle_range, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def disparity(left: np.ndarray, right: np.ndarray, p: StereoParams | None = None) -> np.ndarray:
    """Left disparity in pixels (float32), 0 where invalid."""
    p = p or StereoParams()
    L, R = _gray(left), _gray(right)
    m = sgbm_matcher(p)
    dl = m.compute(L, R)
    rm = cv2.ximgproc.createRightMatcher(m)
    dr = rm.compute(R, L)
    if p.wls:
        wls = cv2.ximgproc.createDisparityWLSFilter(m)
        wls.setLambda(p.wls_lambda)
        wls.setSigmaColor(p.wls_sigma)
        filt = wls.filter(dl, L, disparity_map_right=dr).astype(np.float32) / 16.0
        conf = wls.getConfidenceMap().astype(np.float32) / 255.0
        out = np.where((conf >= p.wls_min_confidence) & (filt > 0), filt, 0.0).astype(np.float32)
        return out
    d = dl.astype(np.float32) / 16.0
    d[dl <= 0] = 0.0
    # left-right consistency: the right view's disparity at x - d must agree
    H, W = d.shape
    x = np.arange(W, dtype=np.float32)[None, :]
    xr = np.round(x - d).astype(np.int32)
    inside = (xr >= 0) & (d > 0)
    drr = -dr.astype(np.float32) / 16.0  # the right matcher returns negative disparities
    dr_at = np.where(inside, drr[np.arange(H)[:, None], np.clip(xr, 0, W - 1)], -1e6)
    ok = inside & (np.abs(d - dr_at) <= p.lr_max_diff)
    d[~ok] = 0.0
    return d


def depth_from_disparity(disp: np.ndarray, bf: float, p: StereoParams | None = None) -> np.ndarray:
    p = p or StereoParams()
    depth = np.zeros_like(disp, dtype=np.float32)
    ok = disp > 0
    depth[ok] = bf / disp[ok]
    depth[(depth < p.min_depth) | (depth > p.max_depth)] = 0.0
    return depth


def stereo_depth(left, right, bf: float, p: StereoParams | None = None) -> np.ndarray:
    """Metric depth (float32 m, 0 = hole) of a rectified pair."""
    return depth_from_disparity(disparity(left, right, p), bf, p)


def disparity_errors(pred: np.ndarray, gt: np.ndarray) -> dict:
    """Bad-pixel rates (> 2 px, > 3 px) and mean absolute error over valid GT, on the pixels the
    method filled, plus density; ``*_all`` counts missing predictions as bad."""
    valid = gt > 0
    have = valid & (pred > 0)
    err = np.abs(pred - gt)
    n = max(int(valid.sum()), 1)
    m = max(int(have.sum()), 1)
    return dict(bad2=float((err[have] > 2).sum() / m), bad3=float((err[have] > 3).sum() / m),
                bad2_all=float(((err > 2) & have).sum() + (valid & ~have).sum()) / n,
                bad3_all=float(((err > 3) & have).sum() + (valid & ~have).sum()) / n,
                mae_px=float(err[have].mean()) if have.any() else float("nan"),
                density=float((pred > 0).mean()), density_on_gt=float(have.sum() / n))


def depth_errors(pred: np.ndarray, gt: np.ndarray) -> dict:
    """The paper's depth metrics over pixels with GT and a prediction (monodepth2's set)."""
    m = (gt > 0) & (pred > 0) & np.isfinite(pred)
    if not m.any():
        return dict(rmse=float("nan"), abs_rel=float("nan"), sq_rel=float("nan"),
                    rmse_log=float("nan"), a1=float("nan"), a2=float("nan"), a3=float("nan"),
                    coverage=0.0)
    g, p = gt[m].astype(np.float64), pred[m].astype(np.float64)
    thresh = np.maximum(g / p, p / g)
    return dict(rmse=float(np.sqrt(np.mean((g - p) ** 2))),
                abs_rel=float(np.mean(np.abs(g - p) / g)),
                sq_rel=float(np.mean((g - p) ** 2 / g)),
                rmse_log=float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
                a1=float((thresh < 1.25).mean()), a2=float((thresh < 1.25 ** 2).mean()),
                a3=float((thresh < 1.25 ** 3).mean()), coverage=float(m.sum() / (gt > 0).sum()))
