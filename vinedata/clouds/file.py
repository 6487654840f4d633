"""The clouds file (`vine data clouds`): writing one scan's cloud, and reading it back.

A clouds file (root attr `kind="clouds"`) holds per scan the arrays of `format.CLOUD_ARRAYS`
— `points` float32 (N, 3) world metres, `classes` uint8 (N,), `colors` uint8 (N, 3),
`provenance` int32 (N, 4) = pair index (into `format.PAIRS`), position, row, column — and
`poses/<pair>` (7, 4, 4) refined camera-to-world poses, with the build report as JSON in
the scan's `info` attribute. Read it with `load_scan_cloud` and `cloud_scan_ids` (many
scans: `open_clouds` once, then `read_scan_cloud` per scan); `vinedata.validate` checks it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from vinedata import format as F
from vinedata.errors import FormatError, VineError

KIND = F.KIND_CLOUDS


@dataclass
class ScanCloud:
    """One scan's fused cloud, as read from a clouds file."""

    scan_id: str
    points: np.ndarray  # (N, 3) float32 world metres
    classes: np.ndarray  # (N,) uint8
    colors: np.ndarray  # (N, 3) uint8
    provenance: np.ndarray  # (N, 4) int32
    poses: dict[str, np.ndarray]  # pair -> (7, 4, 4) refined camera-to-world
    info: dict = field(default_factory=dict)

    def select(self, *class_ids: int) -> np.ndarray:
        """Points (M, 3) of the given classes (all points when none given)."""
        if not class_ids:
            return self.points
        return self.points[np.isin(self.classes, np.asarray(class_ids, np.uint8))]

    def mask(self, *class_ids: int) -> np.ndarray:
        return np.isin(self.classes, np.asarray(class_ids, np.uint8))

    def __len__(self) -> int:
        return len(self.points)

    @property
    def pole(self) -> dict:
        """The measured pole record (`vinedata.clouds.pole.pole_distance`); {} in clouds files
        built before it was measured."""
        return dict(self.info.get("pole") or {})


# --- writing ------------------------------------------------------------------------------

def write_scan_cloud(f, scan_id: str, res: dict) -> None:
    """One scan's cloud arrays (`res[name]` for each of CLOUD_ARRAYS), refined poses and report
    into an open clouds file."""
    from vinedata.store import ensure_room

    n = len(res[F.POINTS])
    ensure_room(f, sum(np.asarray(res[name]).nbytes for name in F.CLOUD_ARRAYS))
    chunk = (min(max(n, 1), 1 << 16),)
    for name, (dtype, _) in F.CLOUD_ARRAYS.items():
        arr = np.ascontiguousarray(res[name], dtype)
        kw = dict(F.compressed(arr.shape, per_image=False), chunks=chunk + arr.shape[1:]) if n else {}
        f.create_dataset(F.cloud_path(scan_id, name), data=arr, **kw)
    for pair, poses in res["poses"].items():
        f.create_dataset(F.cloud_pose_path(scan_id, pair), data=np.asarray(poses, np.float64))
    f[F.scan_path(scan_id)].attrs[F.CLOUD_INFO] = F.encode_json(res.get("info", {}))


# --- reading ------------------------------------------------------------------------------

def open_clouds(path: str | os.PathLike):
    """Open a clouds file for reading (an h5py.File), checking its format and kind.

    For callers that read many scans: one open, then `read_scan_cloud` per scan.
    """
    from vinedata.store import open_derived

    return open_derived(path, KIND, "expected output of 'vine data clouds'")


def cloud_scan_ids(path: str | os.PathLike) -> list[str]:
    """Scan ids held by a clouds file."""
    with open_clouds(path) as f:
        return sorted(f[F.SCANS].keys()) if F.SCANS in f else []


def load_scan_cloud(clouds_path: str | os.PathLike, scan_id: str) -> ScanCloud:
    """One scan's fused cloud from a clouds file."""
    with open_clouds(clouds_path) as f:
        return read_scan_cloud(f, scan_id, clouds_path)


def read_scan_cloud(f, scan_id: str, clouds_path: str | os.PathLike | None = None) -> ScanCloud:
    """One scan's fused cloud from a clouds file already opened by `open_clouds`."""
    clouds_path = clouds_path if clouds_path is not None else f.filename
    if F.scan_path(scan_id) not in f:
        raise VineError(f"{clouds_path}: no scan {scan_id!r}")
    try:
        arrays = {name: f[F.cloud_path(scan_id, name)][()] for name in F.CLOUD_ARRAYS}
    except KeyError as e:
        raise FormatError(f"{clouds_path}: scan {scan_id}: missing {e}") from None
    poses_group = f.get(f"{F.scan_path(scan_id)}/{F.CLOUD_POSES}")
    poses = {k: poses_group[k][()] for k in poses_group} if poses_group is not None else {}
    raw = f[F.scan_path(scan_id)].attrs.get(F.CLOUD_INFO, "{}")
    pts = arrays[F.POINTS]
    n = len(pts)
    if pts.ndim != 2 or pts.shape[1] != 3 or any(len(arrays[k]) != n for k in arrays):
        raise FormatError(f"{clouds_path}: scan {scan_id}: cloud arrays have inconsistent shapes")
    # every consumer (skeletons, voxel features, evaluation) breaks on NaN, so say where here
    if not np.isfinite(pts).all():
        raise VineError(f"{clouds_path}: scan {scan_id}: cloud holds NaN or infinite coordinates")
    return ScanCloud(scan_id=scan_id, points=pts.astype(np.float32),
                     classes=arrays[F.POINT_CLASSES].astype(np.uint8),
                     colors=arrays[F.COLORS].astype(np.uint8),
                     provenance=arrays[F.PROVENANCE].astype(np.int32), poses=poses,
                     info=json.loads(raw) if raw else {})


__all__ = ["KIND", "ScanCloud", "cloud_scan_ids", "load_scan_cloud",
           "open_clouds", "read_scan_cloud", "write_scan_cloud"]
