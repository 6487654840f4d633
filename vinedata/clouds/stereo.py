"""Stereo geometry: rectified disparity to 3-D points in the camera frame, and SGBM matching.

Images in a dataset file are already rectified (DESIGN.md), so matching runs on them as
they are; no `stereoRectify` is needed. Conventions (`vinedata.format`): OpenCV camera
axes (x right, y down, z forward), pixel (row v, column u) centred on integer coordinates,
disparity d = fx * baseline / z, and the right camera at +baseline along the left's x, so a
point at column u in the left image sits at column u - d in the right one.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace

import numpy as np

from vinedata.errors import VineError


@dataclass(frozen=True)
class SGBMParams:
    """Parameters of OpenCV's semi-global block matcher (`cv2.StereoSGBM_create`).

    The disparity search range comes from the depth range the vine can be in:
    `min_depth_m` and `max_depth_m` give minDisparity = floor(fx*B/max_depth) and
    numDisparities = the span up to fx*B/min_depth, rounded up to a multiple of 16.
    """

    min_depth_m: float = 0.4  # nearest surface searched for (the slider is ~1 m from the vine)
    max_depth_m: float = 6.0  # farthest surface searched for: past the next row, so its
    # texture matches at its own disparity instead of aliasing into the vine's range
    block_size: int = 5  # odd matching window; small windows keep thin canes
    p1_per_px: int = 8  # smoothness penalty P1 = p1_per_px * channels * block_size^2 ...
    p2_per_px: int = 32  # ... and P2 (P2 > P1: larger jumps cost more)
    uniqueness_ratio: int = 10  # percent margin the best match must win by
    speckle_window_size: int = 100  # blobs smaller than this (px) are removed as speckle ...
    speckle_range: int = 2  # ... when their disparity varies by at most this (px)
    disp12_max_diff: int = 1  # left-right consistency check tolerance (px)
    pre_filter_cap: int = 63
    pad_left: bool = True  # match the left border too (`_sgbm`): OpenCV leaves the first
    # minDisparity + numDisparities columns of the left image invalid (24 % of a `small`
    # image's width at 0.4 m); both images padded on the left by that many replicated
    # columns, and cut back, give every pixel whose match lies inside the right image a
    # disparity. On 12 `small` images the cane pixels within 0.5 px of the truth rose from
    # 48.5 % to 58.1 % with the same error share among valid ones (docs/clouds.md)
    mode: str = "sgbm_3way"  # "sgbm", "hh" (full 8-path, slower) or "sgbm_3way"
    grey: bool = False  # match the pair's luma (cv2 RGB2GRAY) instead of its three colour
    # channels: a fifth less time, the same cane-pixel errors on 28 `small` images, GT F1 of
    # the realistic path unchanged but 0.008 lower with true labels (docs/clouds.md,
    # docs/realistic.md): an option, not the default
    upsample: int = 2  # images narrower than `upsample_below_px` are matched at this many
    upsample_below_px: int = 1000  # times their width (bilinear), the disparity brought back
    # as the mean of each block's valid values: at `small` (612 px, canes 2-4 px wide) the
    # cane pixels' errors over 1 px fell from 13.2 % to 9.0 % and the realistic path's GT F1
    # rose from 0.796 to 0.850 (docs/clouds.md); 1 turns it off. At `full` canes are wide
    # enough and the search already long (2448 px: not upsampled)
    upsample_rows: int = 1  # ... and this many times their height: disparity is a shift
    # along the rows, so enlarging the columns alone gives the same half-pixel steps at half
    # the cost (2, the images enlarged both ways, was the default until 2026-12-23)
    upsampled_block_size: int = 3  # the matching window on the enlarged pair (3 x 3 there
    upsampled_p1_per_px: int = 4  # is 1.5 x 3 of the original pixels), and its smoothness
    upsampled_p2_per_px: int = 16  # penalties: on 12 `small` scans the realistic path's GT F1
    # is 0.830 and 0.826 (seeds 4242, 5151) against 0.827 and 0.819 for 5 x 5, P1 8, P2 32 on
    # the pair enlarged both ways, with half the matcher's time (docs/clouds.md)
    max_disparities: int = 576  # a wider search runs on images halved until it fits: SGBM's
    # time grows as H*W*numDisparities. A full 2448x2048 image needs 576 levels (~20 s on 2
    # cores); halving it (320) took a third of the time but doubled the cane pixels' depth
    # error (median 1.0 -> 0.6 mm, p90 6.0 -> 2.9 mm at full resolution: issue 13)

    def to_dict(self) -> dict:
        return asdict(self)


@contextmanager
def opencv_threads(n: int):
    """OpenCV's thread count set to `n` inside the block, restored after it (process-wide)."""
    import cv2

    old = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(old)


def disparity_range(fx: float, baseline_m: float, p: SGBMParams) -> tuple[int, int]:
    """(minDisparity, numDisparities) covering depths in [p.min_depth_m, p.max_depth_m]."""
    if not (0 < p.min_depth_m < p.max_depth_m):
        raise VineError(f"SGBM depth range must satisfy 0 < min < max, got "
                        f"{p.min_depth_m}..{p.max_depth_m} m")
    d_lo = int(math.floor(fx * baseline_m / p.max_depth_m))
    d_hi = int(math.ceil(fx * baseline_m / p.min_depth_m))
    n = max(16, int(math.ceil((d_hi - d_lo + 1) / 16.0)) * 16)
    return d_lo, n


def sgbm_disparity(left: np.ndarray, right: np.ndarray, fx: float, baseline_m: float,
                   params: SGBMParams | None = None) -> np.ndarray:
    """Disparity (H, W) float32 in pixels, NaN where invalid, of a rectified pair by SGBM."""
    import cv2

    p = params or SGBMParams()
    left, right = np.asarray(left), np.asarray(right)
    if left.shape != right.shape or left.ndim not in (2, 3):
        raise VineError(f"stereo pair shapes differ or are not images: {left.shape} vs {right.shape}")
    if p.mode not in ("sgbm", "hh", "sgbm_3way"):
        raise VineError(f"unknown SGBM mode {p.mode!r}; choose from hh, sgbm, sgbm_3way")
    if (int(p.upsample) != p.upsample or p.upsample < 1 or int(p.upsample_rows) != p.upsample_rows
            or p.upsample_rows < 1 or p.upsample_below_px < 0):
        raise VineError(f"SGBM upsample and upsample_rows must be whole factors >= 1 and "
                        f"upsample_below_px >= 0, got {p.upsample}, {p.upsample_rows} and "
                        f"{p.upsample_below_px}")
    if p.upsampled_block_size < 1 or p.upsampled_block_size % 2 == 0:
        raise VineError(f"SGBM upsampled_block_size must be odd and >= 1, got "
                        f"{p.upsampled_block_size}")
    if not 0 <= p.upsampled_p1_per_px < p.upsampled_p2_per_px:
        raise VineError(f"SGBM upsampled penalties must satisfy 0 <= P1 < P2, got "
                        f"{p.upsampled_p1_per_px} and {p.upsampled_p2_per_px}")
    d_min, n_disp = disparity_range(fx, baseline_m, p)
    _check_width(left.shape[1], d_min, n_disp, p)
    if p.grey and left.ndim == 3 and left.shape[2] == 3:
        left = cv2.cvtColor(np.ascontiguousarray(left, np.uint8), cv2.COLOR_RGB2GRAY)
        right = cv2.cvtColor(np.ascontiguousarray(right, np.uint8), cv2.COLOR_RGB2GRAY)
    up = int(p.upsample) if left.shape[1] < p.upsample_below_px else 1
    if up > 1 and n_disp * up <= p.max_disparities:
        return upsampled_disparity(left, right, fx, baseline_m, p)
    factor = 1
    while n_disp / factor > p.max_disparities:
        factor *= 2
    if factor > 1:
        h, w = left.shape[:2]
        small = (max(1, w // factor), max(1, h // factor))
        lo = cv2.resize(left, small, interpolation=cv2.INTER_AREA)
        ro = cv2.resize(right, small, interpolation=cv2.INTER_AREA)
        d = _sgbm(lo, ro, fx / factor, baseline_m, p)
        # Nearest keeps invalid (NaN) pixels from bleeding into valid ones.
        return (cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST) * factor).astype(np.float32)
    return _sgbm(left, right, fx, baseline_m, p)


def upsampled_disparity(left: np.ndarray, right: np.ndarray, fx: float, baseline_m: float,
                        p: SGBMParams) -> np.ndarray:
    """SGBM on the pair enlarged `p.upsample` times in width and `p.upsample_rows` times in
    height (bilinear), with the window and penalties `p.upsampled_*`, back on the original
    grid: each pixel the mean of its block's valid disparities (NaN where none is
    valid), divided by `p.upsample`. Half-pixel steps of the enlarged search are quarter-pixel
    steps here, and a 2-4 px wide cane spans a whole matching window."""
    import cv2

    h, w = left.shape[:2]
    factor = int(p.upsample)
    size = (w * factor, h * int(p.upsample_rows))
    big = _sgbm(cv2.resize(left, size, interpolation=cv2.INTER_LINEAR),
                cv2.resize(right, size, interpolation=cv2.INTER_LINEAR), fx * factor,
                baseline_m, replace(p, block_size=p.upsampled_block_size,
                                    p1_per_px=p.upsampled_p1_per_px,
                                    p2_per_px=p.upsampled_p2_per_px))
    # block means by area resampling (exact for a whole factor; 5x faster than numpy's
    # reshaped sums): the valid values' sum over the valid share of each block
    valid = np.isfinite(big)
    share = cv2.resize(valid.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    mean = cv2.resize(np.where(valid, big, np.float32(0)), (w, h), interpolation=cv2.INTER_AREA)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(share > 0, mean / (share * factor), np.float32(np.nan))
    return out.astype(np.float32)


def _check_width(width: int, d_min: int, n_disp: int, p: SGBMParams) -> None:
    """An image must be wider than the columns OpenCV leaves unmatched: minDisparity +
    numDisparities of them, or with `pad_left` only minDisparity (the pixels further right
    can match, at the disparities up to their column)."""
    if (d_min if p.pad_left else d_min + n_disp) >= width:
        raise VineError(f"SGBM: a {width}-px-wide image cannot search disparities "
                        f"{d_min}..{d_min + n_disp}{'' if p.pad_left else ' unpadded'}; narrow "
                        f"the depth range ({p.min_depth_m}..{p.max_depth_m} m)")


def match_disparity(left: np.ndarray, right: np.ndarray, fx: float, baseline_m: float,
                    params: SGBMParams | None = None) -> np.ndarray:
    """The project's stereo matcher: what `vine data synth` stores and `--disparity sgbm` runs.

    Semi-global matching with its left-right consistency check, uniqueness margin and
    speckle filter (`sgbm_disparity`), at full resolution where the search range allows,
    on images enlarged twice in width where they are narrower than 1000 px
    (`SGBMParams.upsample`, `upsample_rows`, `upsampled_block_size`), the left border
    matched as well (`SGBMParams.pad_left`).
    """
    return sgbm_disparity(left, right, fx, baseline_m, params)


def _sgbm(left: np.ndarray, right: np.ndarray, fx: float, baseline_m: float,
          p: SGBMParams) -> np.ndarray:
    """One OpenCV SGBM match at the images' own size. OpenCV computes no disparity for the
    first minDisparity + numDisparities columns (a match there could lie left of the right
    image); with `p.pad_left` both images get that many replicated columns on the left,
    cut off the result, so a pixel whose match does lie inside the right image is matched."""
    import cv2

    channels = 1 if left.ndim == 2 else left.shape[2]
    d_min, n_disp = disparity_range(fx, baseline_m, p)
    _check_width(left.shape[1], d_min, n_disp, p)
    modes = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "hh": cv2.STEREO_SGBM_MODE_HH,
             "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY}
    bs = int(p.block_size)
    pad = d_min + n_disp if p.pad_left else 0
    if pad:
        left = cv2.copyMakeBorder(np.ascontiguousarray(left), 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        right = cv2.copyMakeBorder(np.ascontiguousarray(right), 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    matcher = cv2.StereoSGBM_create(
        minDisparity=d_min, numDisparities=n_disp, blockSize=bs,
        P1=p.p1_per_px * channels * bs * bs, P2=p.p2_per_px * channels * bs * bs,
        disp12MaxDiff=p.disp12_max_diff, preFilterCap=p.pre_filter_cap,
        uniquenessRatio=p.uniqueness_ratio, speckleWindowSize=p.speckle_window_size,
        speckleRange=p.speckle_range, mode=modes[p.mode])
    raw = matcher.compute(np.ascontiguousarray(left), np.ascontiguousarray(right))[:, pad:]
    # OpenCV returns fixed point with 4 fractional bits; invalid pixels are below minDisparity.
    disp = raw.astype(np.float32) / 16.0
    disp[raw < d_min * 16] = np.nan
    disp[disp <= 0] = np.nan
    return disp


def disparity_to_points(disparity: np.ndarray, K: np.ndarray, baseline_m: float,
                        min_disparity: float = 0.0, step: int = 1,
                        valid: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Back-project a disparity image: camera-frame points (N, 3) float32, their rows and columns.

    Pixels with NaN, non-finite or disparity <= `min_disparity` are left out, as are those
    where `valid` (H, W) is False; `step` > 1 keeps every step-th row and column.
    """
    disparity = np.asarray(disparity, np.float32)
    if disparity.ndim != 2:
        raise VineError(f"disparity must be 2-D (H, W), got shape {disparity.shape}")
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    sub = disparity[::step, ::step]
    ok = np.isfinite(sub) & (sub > max(min_disparity, 0.0))
    if valid is not None:
        ok &= np.asarray(valid, bool)[::step, ::step]
    r, c = np.nonzero(ok)
    d = sub[r, c].astype(np.float64)
    rows, cols = r * step, c * step
    z = fx * baseline_m / d
    pts = np.empty((d.size, 3), np.float32)
    pts[:, 0] = (cols - cx) * z / fx
    pts[:, 1] = (rows - cy) * z / fy
    pts[:, 2] = z
    return pts, rows.astype(np.int32), cols.astype(np.int32)


def depth_to_disparity(depth: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """Disparity (pixels, NaN where no surface) of a z-depth map in metres."""
    depth = np.asarray(depth, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = fx * baseline_m / depth
    d[~np.isfinite(d) | (d <= 0)] = np.nan
    return d.astype(np.float32)


def transform(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Points (N, 3) mapped by a 4x4 rigid transform."""
    pose = np.asarray(pose)
    return (np.asarray(points) @ pose[:3, :3].T.astype(points.dtype)
            + pose[:3, 3].astype(points.dtype))


__all__ = ["SGBMParams", "disparity_range", "match_disparity", "sgbm_disparity", "disparity_to_points",
           "depth_to_disparity", "transform"]
