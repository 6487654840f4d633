"""Rig calibration in our own documented YAML/JSON format (the release's format is unknown).

A calibration file describes the two rectified stereo pairs on the slider:

    format: vineskel-calibration
    version: 1
    pairs:
      side:                        # one entry per pair in vinedata.format.PAIRS
        cameras: [0, 1]            # raw camera numbers (left, right): rectified_cam0/1_images
        K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   # rectified intrinsics, pixels
        baseline_m: 0.1            # metres; the right camera sits at +baseline along left x
        width: 2448                # image size in pixels
        height: 2048
        poses: [...]               # 7 4x4 camera-to-world matrices of the LEFT camera,
                                   # one per slider position (world frame of format.py)
      down: {...}
    scans:                         # optional: per-scan values overriding the pair's
      2021-12-01-15-50-59:         # (any of K, baseline_m, width, height, poses)
        side: {poses: [...]}

JSON files hold the same document. `rig_poses` makes initial poses from a simple slider
model for when only intrinsics and baselines are known (ICP refines them, paper §IV-A).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vinedata import format as F
from vinedata.atomic import atomic_path
from vinedata.errors import VineError

CALIBRATION_FORMAT = "vineskel-calibration"
CALIBRATION_VERSION = 1
DEFAULT_PAIR_CAMERAS: dict[str, tuple[int, int]] = {"side": (0, 1), "down": (2, 3)}


@dataclass
class Calibration:
    """Per pair a Camera, raw camera numbers, and optional per-scan cameras."""

    cameras: dict[str, F.Camera]
    pair_cameras: dict[str, tuple[int, int]] = field(
        default_factory=lambda: dict(DEFAULT_PAIR_CAMERAS))
    scan_cameras: dict[str, dict[str, F.Camera]] = field(default_factory=dict)

    def camera_for(self, scan_id: str, pair: str) -> F.Camera:
        """The pair's camera, or this scan's own where the file gives one."""
        return self.scan_cameras.get(scan_id, {}).get(pair, self.cameras[pair])


def _matrix(value, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise VineError(f"{where}: not a numeric array") from None
    if arr.shape != shape:
        raise VineError(f"{where}: shape {arr.shape}, expected {shape}")
    if not np.isfinite(arr).all():
        raise VineError(f"{where}: non-finite values")
    return arr


def _check_poses(poses: np.ndarray, where: str) -> np.ndarray:
    R = poses[:, :3, :3]
    if not np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-4):
        raise VineError(f"{where}: rotation part is not orthonormal")
    if not np.allclose(poses[:, 3], [0, 0, 0, 1], atol=1e-9):
        raise VineError(f"{where}: last row is not [0 0 0 1]")
    return poses


def parse_calibration(doc: dict, where: str) -> Calibration:
    """A Calibration from the parsed document; every defect names the file and key."""
    if not isinstance(doc, dict) or doc.get("format") != CALIBRATION_FORMAT:
        raise VineError(f"{where}: not a calibration file (expected format: {CALIBRATION_FORMAT})")
    if doc.get("version") != CALIBRATION_VERSION:
        raise VineError(f"{where}: unsupported calibration version {doc.get('version')!r}")
    pairs = doc.get("pairs")
    if not isinstance(pairs, dict) or not pairs:
        raise VineError(f"{where}: 'pairs' missing or empty")
    cameras, pair_cameras = {}, {}
    for pair, p in pairs.items():
        w = f"{where}: pairs.{pair}"
        if pair not in F.PAIRS:
            raise VineError(f"{w}: unknown pair (expected one of {', '.join(F.PAIRS)})")
        cameras[pair] = _parse_camera(p, None, w)
        cams = p.get("cameras", DEFAULT_PAIR_CAMERAS.get(pair))
        try:
            left, right = (int(c) for c in cams)
        except (TypeError, ValueError):
            raise VineError(f"{w}.cameras: expected two camera numbers [left, right]") from None
        pair_cameras[pair] = (left, right)
    scan_cameras: dict[str, dict[str, F.Camera]] = {}
    for sid, per in (doc.get("scans") or {}).items():
        if not isinstance(per, dict):
            raise VineError(f"{where}: scans.{sid}: expected a mapping of pairs")
        for pair, entry in per.items():
            if pair not in cameras:
                raise VineError(f"{where}: scans.{sid}: pair {pair!r} not in 'pairs'")
            scan_cameras.setdefault(str(sid), {})[pair] = _parse_camera(
                entry, cameras[pair], f"{where}: scans.{sid}.{pair}")
    return Calibration(cameras=cameras, pair_cameras=pair_cameras, scan_cameras=scan_cameras)


def _parse_camera(p, base: F.Camera | None, w: str) -> F.Camera:
    """One pair's entry; keys missing from a per-scan entry come from the pair's `base`."""
    if not isinstance(p, dict):
        raise VineError(f"{w}: expected a mapping")
    if base is not None:
        p = {"K": base.K, "baseline_m": base.baseline_m, "width": base.width,
             "height": base.height, "poses": base.poses, **p}
    for key in ("K", "baseline_m", "width", "height", "poses"):
        if key not in p:
            raise VineError(f"{w}: '{key}' missing")
    K = _matrix(p["K"], (3, 3), f"{w}.K")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1):
        raise VineError(f"{w}.K: not a valid intrinsics matrix")
    try:
        baseline, width, height = float(p["baseline_m"]), int(p["width"]), int(p["height"])
    except (TypeError, ValueError):
        raise VineError(f"{w}: baseline_m, width and height must be numbers") from None
    if not baseline > 0 or width <= 0 or height <= 0:
        raise VineError(f"{w}: baseline_m, width and height must be positive")
    poses = _check_poses(_matrix(p["poses"], (F.N_POSITIONS, 4, 4), f"{w}.poses"), f"{w}.poses")
    return F.Camera(K=K, baseline_m=baseline, width=width, height=height, poses=poses)


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read a calibration file (.yaml, .yml or .json)."""
    path = Path(path)
    if not path.is_file():
        raise VineError(f"{path}: no such calibration file")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
        else:
            import yaml

            doc = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except Exception as e:  # yaml and json raise several types; all mean a malformed file
        raise VineError(f"{path}: malformed calibration file: {str(e).splitlines()[0]}") from None
    return parse_calibration(doc, str(path))


def calibration_document(cal: Calibration) -> dict:
    """The plain document (lists and numbers) of a Calibration."""
    doc: dict = {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, "pairs": {}}
    for pair, cam in cal.cameras.items():
        doc["pairs"][pair] = {
            "cameras": list(cal.pair_cameras.get(pair, DEFAULT_PAIR_CAMERAS[pair])),
            "K": np.asarray(cam.K, float).tolist(), "baseline_m": float(cam.baseline_m),
            "width": int(cam.width), "height": int(cam.height),
            "poses": np.asarray(cam.poses, float).tolist()}
    for sid, per in sorted(cal.scan_cameras.items()):
        for pair, cam in per.items():
            base, entry = cal.cameras[pair], {}
            if not np.array_equal(cam.K, base.K):
                entry["K"] = np.asarray(cam.K, float).tolist()
            if cam.baseline_m != base.baseline_m:
                entry["baseline_m"] = float(cam.baseline_m)
            if (cam.width, cam.height) != (base.width, base.height):
                entry["width"], entry["height"] = int(cam.width), int(cam.height)
            if not np.array_equal(cam.poses, base.poses):
                entry["poses"] = np.asarray(cam.poses, float).tolist()
            if entry:
                doc.setdefault("scans", {}).setdefault(sid, {})[pair] = entry
    return doc


def save_calibration(path: str | os.PathLike, cal: Calibration, overwrite: bool = False) -> Path:
    """Write a calibration file atomically; JSON for .json, YAML otherwise."""
    path = Path(path)
    doc = calibration_document(cal)
    with atomic_path(path, overwrite) as tmp:
        if path.suffix.lower() == ".json":
            tmp.write_text(json.dumps(doc, indent=1))
        else:
            import yaml

            # repr floats round-trip exactly through YAML, so poses come back bit-identical
            tmp.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return path


def rig_poses(pair: str, step_m: float, height_m: float, standoff_m: float,
              down_tilt_deg: float = 45.0) -> np.ndarray:
    """Initial left-camera poses of a pair on a slider along world x, centred on the post.

    The side pair looks horizontally at the vine (+y); the down pair looks at it from the
    same height tilted down by `down_tilt_deg`. Seven positions `step_m` apart.
    """
    from vinedata.testing import look_pose

    if pair == "side":
        forward = np.array([0.0, 1.0, 0.0])
    elif pair == "down":
        t = np.deg2rad(down_tilt_deg)
        forward = np.array([0.0, np.cos(t), -np.sin(t)])
    else:
        raise VineError(f"unknown pair {pair!r}")
    xs = (np.arange(F.N_POSITIONS) - (F.N_POSITIONS - 1) / 2) * step_m
    return np.stack([look_pose(np.array([x, -standoff_m, height_m]), forward) for x in xs])


def calibration_from_options(K: tuple[float, float, float, float], baseline_m: float,
                             width: int, height: int, step_m: float, height_m: float,
                             standoff_m: float, pair_cameras: dict | None = None) -> Calibration:
    """A Calibration from command-line numbers: the same intrinsics for both pairs."""
    fx, fy, cx, cy = K
    Km = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], float)
    cams = {pair: F.Camera(K=Km, baseline_m=baseline_m, width=width, height=height,
                           poses=rig_poses(pair, step_m, height_m, standoff_m))
            for pair in F.PAIRS}
    doc = calibration_document(Calibration(cams, dict(pair_cameras or DEFAULT_PAIR_CAMERAS)))
    return parse_calibration(doc, "command-line calibration")  # same checks as a file
