"""Points of one image (paper §IV-A): calibration, disparity and classes in, camera-frame points out.

    read_camera       a pair's checked calibration
    image_disparity   the stored disparity, SGBM on the rectified pair, or (oracle) the truth
    ClassSource       per-pixel classes: a masks file, the dataset's labels or synthetic truth
    camera_points     disparity -> camera-frame points with colour, class and provenance
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinedata import format as F
from vinedata.clouds.params import CloudParams
from vinedata.clouds.stereo import depth_to_disparity, disparity_to_points, match_disparity
from vinedata.errors import VineError


@dataclass
class ImagePoints:
    """Camera-frame points of one image with per-point attributes."""

    points: np.ndarray  # (N, 3) float32, camera frame
    colors: np.ndarray  # (N, 3) uint8
    classes: np.ndarray  # (N,) uint8
    provenance: np.ndarray  # (N, 4) int32: pair index, position, row, column


def _where(path, sid, pair, pos=None) -> str:
    img = f"image {pair}/{pos}" if pos is not None else f"pair {pair}"
    return f"{path}: scan {sid} {img}"


def read_camera(scan, pair: str) -> F.Camera:
    """A pair's calibration, or a VineError naming the scan and the images that lack it."""
    if not scan.has_camera(pair):
        raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair)}: no calibration "
                        f"(cameras/{pair}) for its {F.N_POSITIONS} images; clouds need "
                        f"intrinsics, baseline and poses")
    try:
        cam = scan.camera(pair)
    except KeyError as e:
        raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair)}: incomplete calibration "
                        f"(missing {e})") from None
    K = np.asarray(cam.K, float)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 \
            or not np.isfinite(cam.baseline_m) or cam.baseline_m <= 0:
        raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair)}: bad calibration "
                        f"(K {K.tolist()}, baseline {cam.baseline_m} m)")
    poses = np.asarray(cam.poses, float)
    if poses.shape != (F.N_POSITIONS, 4, 4) or not np.isfinite(poses).all():
        raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair)}: camera poses have shape "
                        f"{poses.shape} or non-finite values, expected ({F.N_POSITIONS}, 4, 4)")
    return cam


def image_disparity(scan, pair: str, pos: int, cam: F.Camera, p: CloudParams) -> np.ndarray:
    """One image's disparity: stored, or computed by SGBM from the rectified pair."""
    stored = scan.has_disparity(pair)
    if p.disparity == "stored" and not stored:
        raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair, pos)}: no stored disparity "
                        f"(use --disparity sgbm or auto)")
    use_stored = stored and p.disparity in ("stored", "auto")
    if p.disparity == "truth":
        if not scan.has_truth:
            raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair, pos)}: no truth/depth "
                            f"(not a synthetic scan); --disparity truth is an oracle ablation "
                            f"of synthetic data")
        d = depth_to_disparity(scan.truth_depth(pair, pos), cam.fx, cam.baseline_m)
        how = "true disparity"
    elif use_stored:
        d = scan.disparity(pair, pos)
        how = "stored disparity"
    else:
        left, right = scan.image(pair, "left", pos), scan.image(pair, "right", pos)
        if left.shape != right.shape:
            raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair, pos)}: left image is "
                            f"{left.shape[1]}x{left.shape[0]}, right {right.shape[1]}x"
                            f"{right.shape[0]}: a stereo pair must be the same size")
        d = match_disparity(left, right, cam.fx, cam.baseline_m, p.sgbm)
        how = "matched disparity"
    h, w = scan.image_shape(pair)
    if d.shape != (h, w):
        raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair, pos)}: {how} is "
                        f"{d.shape[1]}x{d.shape[0]}, the image is {w}x{h}")
    if not np.isfinite(d).any():
        raise VineError(f"{_where(scan.vf.path, scan.scan_id, pair, pos)}: {how} is all NaN "
                        f"(no valid pixel to build points from)")
    return d


class ClassSource:
    """Where per-pixel classes come from: a masks file, dataset labels or truth classes."""

    def __init__(self, labels: str = "labels", masks_path: str | os.PathLike | None = None):
        self.labels = labels
        self.masks_path = Path(masks_path) if masks_path is not None else None
        self._f = None

    def _masks(self):
        if self._f is None:
            from vinedata.masks import open_masks

            self._f = open_masks(self.masks_path)
        return self._f

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def image(self, scan, pair: str, pos: int) -> np.ndarray:
        """(H, W) uint8 classes of one image (255 = unknown), checked against its size."""
        h, w = scan.image_shape(pair)
        where = _where(scan.vf.path, scan.scan_id, pair, pos)
        if self.masks_path is not None:
            f = self._masks()
            path = F.mask_path(scan.scan_id, pair)
            where = f"{self.masks_path}: scan {scan.scan_id} image {pair}/{pos}"
            if path not in f:
                raise VineError(f"{self.masks_path}: no masks for scan {scan.scan_id} pair {pair}")
            ds = f[path]
            if ds.ndim != 3 or ds.shape[0] != F.N_POSITIONS:
                raise VineError(f"{where}: masks have shape {ds.shape}, expected "
                                f"({F.N_POSITIONS}, {h}, {w})")
            m, what = ds[pos], "mask"
        elif self.labels == "truth":
            if not scan.has_truth:
                raise VineError(f"{where}: no truth/classes (not a synthetic scan); use "
                                f"--labels labels or --masks")
            m, what = scan.truth_classes(pair, pos), "truth class map"
        else:
            if not scan.has_labels(pair):
                return np.full((h, w), F.UNLABELLED, np.uint8)
            m, what = scan.labels(pair, pos), "label mask"
        if m.shape != (h, w):
            raise VineError(f"{where}: {what} is {m.shape[-1]}x{m.shape[0]}, the image is {w}x{h}")
        return np.asarray(m, np.uint8)


def camera_points(disparity: np.ndarray, left: np.ndarray, classes: np.ndarray,
                  cam: F.Camera, pair_index: int, pos: int, p: CloudParams) -> ImagePoints:
    """Points of one image in its camera frame, with colour, class and provenance."""
    lo = cam.fx * cam.baseline_m / p.max_depth_m
    hi = cam.fx * cam.baseline_m / p.min_depth_m
    valid = disparity <= hi  # nearer than min depth: out of the slider's working range
    pts, rows, cols = disparity_to_points(disparity, cam.K, cam.baseline_m, min_disparity=lo,
                                          step=p.pixel_step, valid=valid)
    prov = np.empty((len(pts), 4), np.int32)
    prov[:, 0], prov[:, 1], prov[:, 2], prov[:, 3] = pair_index, pos, rows, cols
    return ImagePoints(points=pts, colors=left[rows, cols].astype(np.uint8),
                       classes=classes[rows, cols].astype(np.uint8), provenance=prov)


__all__ = ["ClassSource", "ImagePoints", "camera_points", "image_disparity", "read_camera"]
