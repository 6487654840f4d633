"""Fused, class-labelled point clouds from a scan's stereo images (paper §IV-A, §IV-B).

The steps, in the paper's order, each one function:

    camera_points      disparity (stored, or SGBM) -> camera-frame points per image, with
                       colour, class and provenance (pair, position, row, column)
    register_scan      initial poses refined by ICP, horizontally then vertically
                       (`vinedata.clouds.registration`)
    overlap_filter     where several cameras see a region, drop the points of cameras
                       significantly farther away than the nearest one
    voxel_downsample   one point per voxel and class
    scan_cloud         the above for one scan; `build_clouds` for a dataset, in parallel

A clouds file (root attr `kind="clouds"`) holds per scan `points` float32 (N, 3) world
metres, `classes` uint8 (N,), `colors` uint8 (N, 3), `provenance` int32 (N, 4) = pair
index (into `format.PAIRS`), position, row, column, and `poses/<pair>` (7, 4, 4) refined
camera-to-world poses. Read it with `load_scan_cloud` and `cloud_scan_ids` (many scans:
`open_clouds` once, then `read_scan_cloud` per scan).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from vinedata import format as F
from vinedata.errors import FormatError, VineError
from vinedata.parallel import map_jobs
from vinedata.clouds.registration import ICPParams, register_scan
from vinedata.clouds.stereo import SGBMParams, disparity_to_points, sgbm_disparity, transform

KIND = "clouds"
LABEL_SOURCES = ("labels", "truth")
DISPARITY_SOURCES = ("auto", "stored", "sgbm")
# Class colours for previews and class-coloured PLY files (background .. sign, unknown).
CLASS_COLORS = np.array([[70, 70, 70], [230, 160, 30], [150, 70, 20], [40, 110, 200],
                         [60, 170, 60], [200, 40, 160]], np.uint8)
UNKNOWN_COLOR = np.array([180, 180, 180], np.uint8)


@dataclass(frozen=True)
class CloudParams:
    """Parameters of `vine data clouds`; lengths in metres."""

    labels: str = "labels"  # class source without a masks file: dataset labels or truth/classes
    disparity: str = "auto"  # stored disparity, SGBM, or stored where present else SGBM
    dilate_px: float | None = None  # §IV-B2 dilation for precision of the cane class, pixels
    voxel_m: float = 0.002  # output voxel size (one point per voxel and class); 0 = keep all
    pixel_step: int = 1  # use every step-th pixel row and column
    min_depth_m: float = 0.3  # points nearer than this to their camera are dropped ...
    max_depth_m: float = 2.5  # ... and farther (stereo depth error grows as z^2)
    overlap_ratio: float | None = 1.1  # drop points this much farther than the nearest camera
    overlap_voxel_m: float = 0.02  # the cell size in which cameras' distances are compared
    register: bool = True  # ICP refinement of the initial poses
    icp: ICPParams = field(default_factory=ICPParams)
    sgbm: SGBMParams = field(default_factory=SGBMParams)

    def __post_init__(self):
        if self.labels not in LABEL_SOURCES:
            raise VineError(f"labels must be one of {LABEL_SOURCES}, got {self.labels!r}")
        if self.disparity not in DISPARITY_SOURCES:
            raise VineError(f"disparity must be one of {DISPARITY_SOURCES}, got {self.disparity!r}")
        if self.voxel_m < 0 or self.overlap_voxel_m <= 0 or self.pixel_step < 1:
            raise VineError("voxel sizes must be >= 0 (overlap cell > 0) and pixel_step >= 1")
        if self.overlap_ratio is not None and self.overlap_ratio < 1.0:
            raise VineError(f"overlap ratio must be >= 1 (or None to disable), got "
                            f"{self.overlap_ratio}")
        if self.dilate_px is not None and self.dilate_px < 0:
            raise VineError(f"dilation cutoff must be >= 0 pixels, got {self.dilate_px}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_kwargs(cls, **kw) -> "CloudParams":
        """Build from flat keyword arguments; `icp`/`sgbm` may be dicts or param objects."""
        icp = kw.pop("icp", None)
        sgbm = kw.pop("sgbm", None)
        unknown = set(kw) - set(cls.__dataclass_fields__)
        if unknown:
            raise VineError(f"unknown cloud parameter(s): {', '.join(sorted(unknown))}")
        p = cls(**kw)
        if icp is not None:
            p = replace(p, icp=icp if isinstance(icp, ICPParams) else ICPParams(**icp))
        if sgbm is not None:
            p = replace(p, sgbm=sgbm if isinstance(sgbm, SGBMParams) else SGBMParams(**sgbm))
        return p


@dataclass
class ImagePoints:
    """Camera-frame points of one image with per-point attributes."""

    points: np.ndarray  # (N, 3) float32, camera frame
    colors: np.ndarray  # (N, 3) uint8
    classes: np.ndarray  # (N,) uint8
    provenance: np.ndarray  # (N, 4) int32: pair index, position, row, column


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


# --- per image ----------------------------------------------------------------------------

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
    if use_stored:
        d = scan.disparity(pair, pos)
        how = "stored disparity"
    else:
        d = sgbm_disparity(scan.image(pair, "left", pos), scan.image(pair, "right", pos),
                           cam.fx, cam.baseline_m, p.sgbm)
        how = "SGBM disparity"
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
            from vinedata.masks import _open_masks

            self._f = _open_masks(self.masks_path)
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


# --- voxels -------------------------------------------------------------------------------

def voxel_keys(points: np.ndarray, voxel_m: float, classes: np.ndarray | None = None
               ) -> np.ndarray:
    """One int64 key per point naming its voxel (and class, when given)."""
    ijk = np.floor(np.asarray(points, np.float64) / voxel_m).astype(np.int64)
    ijk -= ijk.min(axis=0) if len(ijk) else 0
    span = ijk.max(axis=0) + 1 if len(ijk) else np.ones(3, np.int64)
    bits = [int(np.ceil(np.log2(max(int(s), 2)))) for s in span]
    if sum(bits) + (8 if classes is not None else 0) > 63:
        raise VineError(f"cloud spans {span.tolist()} voxels of {voxel_m} m: too large to hash "
                        f"(bad poses or depths?)")
    key = ijk[:, 0] << (bits[1] + bits[2]) | ijk[:, 1] << bits[2] | ijk[:, 2]
    if classes is not None:
        key = key << 8 | np.asarray(classes, np.int64)
    return key


def voxel_downsample(points: np.ndarray, classes: np.ndarray, voxel_m: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """One point per voxel and class: (index of each kept representative, group of every point).

    The representative is the member nearest the group's mean, so its class, colour and
    provenance stay those of a real pixel.
    """
    n = len(points)
    if voxel_m <= 0 or n == 0:
        return np.arange(n), np.arange(n)
    key = voxel_keys(points, voxel_m, classes)
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    g = len(counts)
    mean = np.zeros((g, 3))
    for a in range(3):
        mean[:, a] = np.bincount(inverse, weights=points[:, a], minlength=g) / counts
    d2 = ((points - mean[inverse]) ** 2).sum(1)
    order = np.lexsort((d2, inverse))  # by group, nearest to the mean first
    first = np.ones(n, bool)
    first[1:] = inverse[order][1:] != inverse[order][:-1]
    return order[first], inverse


def overlap_filter(points: np.ndarray, camera_distance: np.ndarray, ratio: float,
                   voxel_m: float) -> np.ndarray:
    """Keep mask: drop points from cameras `ratio` times farther than the nearest seeing camera.

    Stereo depth error grows with the square of distance (§IV-A), so where a region (a
    voxel and its 26 neighbours, so that a far camera's scattered points still meet the
    near camera's) is seen by several cameras, only the nearest cameras' points are kept.
    One camera's own points differ in range across a neighbourhood by about its size
    (3 cells, a few percent at working depths), far less than any useful ratio, so in
    practice a point is dropped only because another camera sees its region from nearer.
    """
    n = len(points)
    if n == 0 or ratio is None:
        return np.ones(n, bool)
    ijk = np.floor(np.asarray(points, np.float64) / voxel_m).astype(np.int64)
    ijk -= ijk.min(axis=0) - 1  # a margin of one voxel for the neighbour lookups
    span = ijk.max(axis=0) + 2
    vox = (ijk[:, 0] * span[1] + ijk[:, 1]) * span[2] + ijk[:, 2]
    # Nearest range per voxel over all cameras, then over the 27-voxel neighbourhood.
    order = np.argsort(vox, kind="stable")
    sorted_vox = vox[order]
    starts = np.flatnonzero(np.r_[True, sorted_vox[1:] != sorted_vox[:-1]])
    cells = sorted_vox[starts]
    near = np.minimum.reduceat(np.asarray(camera_distance, np.float64)[order], starts)
    hood = near.copy()
    offsets = [(a * span[1] + b) * span[2] + c for a in (-1, 0, 1) for b in (-1, 0, 1)
               for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)]
    for off in offsets:
        q = cells + off
        j = np.searchsorted(cells, q)
        j = np.minimum(j, len(cells) - 1)
        hit = cells[j] == q
        hood[hit] = np.minimum(hood[hit], near[j[hit]])
    point_cell = np.searchsorted(cells, vox)
    return camera_distance <= ratio * hood[point_cell]


# --- one scan -----------------------------------------------------------------------------

def scan_cloud(dataset_path: str | os.PathLike, scan_id: str, p: CloudParams,
               masks_path: str | os.PathLike | None = None) -> dict:
    """The fused, labelled cloud of one scan as plain arrays, refined poses and a report."""
    import time

    from vinedata.store import VineFile

    t0 = time.perf_counter()
    vf = VineFile(dataset_path)
    source = ClassSource(p.labels, masks_path)
    try:
        scan = vf.scan(scan_id)
        pairs = scan.pairs
        if not pairs:
            raise VineError(f"{dataset_path}: scan {scan_id} has no images")
        cams = {pair: read_camera(scan, pair) for pair in pairs}
        per_image: dict[str, list[ImagePoints]] = {}
        for pair in pairs:
            cam = cams[pair]
            per_image[pair] = []
            for pos in range(F.N_POSITIONS):
                d = image_disparity(scan, pair, pos, cam, p)
                cls = source.image(scan, pair, pos)
                if p.dilate_px is not None:
                    from vinedata.masks import apply_dilation

                    cls = apply_dilation(cls, p.dilate_px)
                ip = camera_points(d, scan.image(pair, "left", pos), cls, cam,
                                   F.PAIRS.index(pair), pos, p)
                if p.voxel_m > 0:  # thin each image early: full-size scans have ~5 M px each
                    keep, _ = voxel_downsample(ip.points, ip.classes, p.voxel_m)
                    ip = ImagePoints(ip.points[keep], ip.colors[keep], ip.classes[keep],
                                     ip.provenance[keep])
                per_image[pair].append(ip)
        initial = {pair: np.asarray(cams[pair].poses, float) for pair in pairs}
        t1 = time.perf_counter()
        if p.register:
            poses, report = register_scan({k: [ip.points for ip in v] for k, v in per_image.items()},
                                          initial, p.icp)
        else:
            poses, report = initial, {}
    finally:
        source.close()
        vf.close()
    t2 = time.perf_counter()
    out = fuse(per_image, poses, p, report)
    out["info"]["seconds"] = {"points": round(t1 - t0, 3), "registration": round(t2 - t1, 3),
                              "fusion": round(time.perf_counter() - t2, 3)}
    return out


def fuse(per_image: dict[str, list[ImagePoints]], poses: dict[str, np.ndarray], p: CloudParams,
         report: dict | None = None) -> dict:
    """Image clouds into one world cloud: placement, overlap filter, voxel downsampling."""
    pts, cols, cls, prov, dist = [], [], [], [], []
    for pair, images in per_image.items():
        for pos, ip in enumerate(images):
            T = poses[pair][pos]
            pts.append(transform(ip.points, T).astype(np.float32))
            # Range from the camera centre: distance in camera frame is pose-invariant.
            dist.append(np.linalg.norm(ip.points, axis=1))
            cols.append(ip.colors)
            cls.append(ip.classes)
            prov.append(ip.provenance)
    points = np.concatenate(pts) if pts else np.zeros((0, 3), np.float32)
    colors = np.concatenate(cols) if cols else np.zeros((0, 3), np.uint8)
    classes = np.concatenate(cls) if cls else np.zeros(0, np.uint8)
    provenance = np.concatenate(prov) if prov else np.zeros((0, 4), np.int32)
    dist = np.concatenate(dist) if dist else np.zeros(0)
    n_raw = len(points)
    if p.overlap_ratio is not None and n_raw:
        keep = overlap_filter(points, dist, p.overlap_ratio, p.overlap_voxel_m)
        points, colors, classes, provenance = points[keep], colors[keep], classes[keep], provenance[keep]
    n_filtered = len(points)
    if p.voxel_m > 0 and len(points):
        keep, _ = voxel_downsample(points, classes, p.voxel_m)
        keep.sort()
        points, colors, classes, provenance = points[keep], colors[keep], classes[keep], provenance[keep]
    info = {"n_image_points": int(n_raw), "n_after_overlap": int(n_filtered),
            "n_points": int(len(points)),
            "class_counts": {F.CLASSES[c] if c < len(F.CLASSES) else "unknown": int(n)
                             for c, n in zip(*np.unique(classes, return_counts=True))},
            "registration": report or {}}
    return {"points": points.astype(np.float32), "classes": classes.astype(np.uint8),
            "colors": colors.astype(np.uint8), "provenance": provenance.astype(np.int32),
            "poses": {k: np.asarray(v, np.float64) for k, v in poses.items()}, "info": info}


# --- a dataset ----------------------------------------------------------------------------

def select_scans(scan_ids: Sequence[str], spec: str | None) -> list[str]:
    """Scan ids picked by `A:B` (index range, Python slice), `ID[,ID...]`, or all for None."""
    ids = list(scan_ids)
    if not spec:
        return ids
    if ":" in spec:
        a, b = spec.split(":", 1)
        try:
            return ids[slice(int(a) if a else None, int(b) if b else None)]
        except ValueError:
            raise VineError(f"--scans {spec!r}: expected A:B with integer bounds") from None
    wanted = [s.strip() for s in spec.split(",") if s.strip()]
    missing = [s for s in wanted if s not in ids]
    if missing:
        raise VineError(f"--scans: no scan(s) {', '.join(missing)} in the dataset")
    return wanted


def _worker(job):
    dataset_path, sid, p, masks_path = job
    return sid, scan_cloud(dataset_path, sid, p, masks_path)


def build_clouds(dataset_path: str | os.PathLike, out_path: str | os.PathLike,
                 masks: str | os.PathLike | None = None, *, scans: str | Sequence[str] | None = None,
                 workers: int = 1, overwrite: bool = False, progress: bool = True,
                 **params) -> Path:
    """`vine data clouds`: every (selected) scan's fused cloud into one clouds file, atomically.

    Scans are processed by a pool of `workers` processes; the main process alone writes.
    """
    from vinedata.atomic import check_writable, sha256_file
    from vinedata.progress import progress as bar
    from vinedata.store import VineFile, atomic_h5, write_root_attrs

    p = params.pop("params", None) or CloudParams.from_kwargs(**params)
    dataset_path, out_path = Path(dataset_path), Path(out_path)
    check_writable(out_path, overwrite)
    if out_path.resolve() == dataset_path.resolve():
        raise VineError(f"{out_path}: the output would replace the dataset file")
    with VineFile(dataset_path) as vf:
        all_ids, source = vf.scan_ids, vf.source
        if vf.attrs.get(F.A_KIND, "dataset") != "dataset":
            raise VineError(f"{dataset_path}: is a {vf.attrs[F.A_KIND]!r} file, expected a dataset")
    ids = select_scans(all_ids, scans) if isinstance(scans, (str, type(None))) else \
        select_scans(all_ids, ",".join(scans))
    if not ids:
        raise VineError(f"{dataset_path}: no scans selected")
    digest = sha256_file(dataset_path)
    masks_info = {}
    if masks is not None:
        from vinedata.masks import _open_masks

        with _open_masks(masks) as mf:
            mdig = str(mf.attrs.get(F.A_DATASET_SHA256, ""))
            if mdig and mdig != digest:
                raise VineError(f"{masks}: masks were predicted for a different dataset "
                                f"({mf.attrs.get(F.A_DATASET, '?')}), not {dataset_path}")
        masks_info = {"masks": str(masks), "masks_sha256": sha256_file(masks)}
    record = {**p.to_dict(), **masks_info, "scans": ids,
              "class_source": "masks" if masks is not None else p.labels}
    jobs = [(str(dataset_path), sid, p, str(masks) if masks is not None else None) for sid in ids]
    with atomic_h5(out_path, overwrite) as f:
        write_root_attrs(f, source=source, params=record, created_by="vine data clouds",
                         extra={F.A_KIND: KIND, F.A_DATASET: str(dataset_path),
                                F.A_DATASET_SHA256: digest})
        results = map_jobs(_worker, jobs, workers)
        for sid, res in bar(results, total=len(jobs), desc="clouds", unit="scan",
                            disable=not progress):
            write_scan_cloud(f, sid, res)
    return out_path


def write_scan_cloud(f, scan_id: str, res: dict) -> None:
    """One scan's cloud arrays and refined poses into an open clouds file."""
    from vinedata.store import ensure_room

    n = len(res["points"])
    ensure_room(f, sum(np.asarray(res[k]).nbytes for k in ("points", "classes", "colors", "provenance")))
    chunk = (min(max(n, 1), 1 << 16),)
    for name, key, dtype in ((F.POINTS, "points", np.float32),
                             (F.POINT_CLASSES, "classes", np.uint8),
                             (F.COLORS, "colors", np.uint8),
                             (F.PROVENANCE, "provenance", np.int32)):
        arr = np.ascontiguousarray(res[key], dtype)
        kw = dict(chunks=chunk + arr.shape[1:], compression=F.COMPRESSION) if n else {}
        f.create_dataset(F.cloud_path(scan_id, name), data=arr, **kw)
    for pair, poses in res["poses"].items():
        f.create_dataset(F.cloud_pose_path(scan_id, pair), data=np.asarray(poses, np.float64))
    f[F.scan_path(scan_id)].attrs["info"] = F.encode_json(res.get("info", {}))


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
        arrays = {name: f[F.cloud_path(scan_id, name)][()]
                  for name in (F.POINTS, F.POINT_CLASSES, F.COLORS, F.PROVENANCE)}
    except KeyError as e:
        raise FormatError(f"{clouds_path}: scan {scan_id}: missing {e}") from None
    poses_group = f.get(f"{F.scan_path(scan_id)}/{F.CLOUD_POSES}")
    poses = {k: poses_group[k][()] for k in poses_group} if poses_group is not None else {}
    raw = f[F.scan_path(scan_id)].attrs.get("info", "{}")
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


def validate_clouds(path: str | os.PathLike) -> list[str]:
    """Problems found in a clouds file (empty when it follows the layout in the module doc)."""
    problems: list[str] = []
    try:
        f = open_clouds(path)
    except VineError as e:
        return [str(e)]
    with f:
        for k in (F.A_DATASET, F.A_DATASET_SHA256, F.A_PARAMS):
            if k not in f.attrs:
                problems.append(f"{path}: root attribute {k} missing")
        for sid in (sorted(f[F.SCANS]) if F.SCANS in f else []):
            where = f"{path}: scan {sid}"
            arrays = {}
            for name, dtype, tail in ((F.POINTS, np.float32, (3,)),
                                      (F.POINT_CLASSES, np.uint8, ()),
                                      (F.COLORS, np.uint8, (3,)),
                                      (F.PROVENANCE, np.int32, (4,))):
                p = F.cloud_path(sid, name)
                if p not in f:
                    problems.append(f"{where}: {name} missing")
                    continue
                ds = f[p]
                if ds.dtype != dtype or ds.shape[1:] != tail:
                    problems.append(f"{where}: {name} is {ds.dtype} {ds.shape}, expected "
                                    f"{np.dtype(dtype)} (N{', ' + str(tail[0]) if tail else ''})")
                arrays[name] = ds
            if len({len(ds) for ds in arrays.values()}) > 1:
                problems.append(f"{where}: cloud arrays differ in length "
                                f"({', '.join(f'{k} {len(v)}' for k, v in arrays.items())})")
            if F.POINTS in arrays and len(arrays[F.POINTS]) and \
                    not np.isfinite(arrays[F.POINTS][()]).all():
                problems.append(f"{where}: points hold NaN or infinite values")
            if F.PROVENANCE in arrays and len(arrays[F.PROVENANCE]):
                prov = arrays[F.PROVENANCE][()]
                if prov[:, 0].min() < 0 or prov[:, 0].max() >= len(F.PAIRS) or \
                        prov[:, 1].min() < 0 or prov[:, 1].max() >= F.N_POSITIONS:
                    problems.append(f"{where}: provenance pair/position out of range")
            g = f.get(f"{F.scan_path(sid)}/{F.CLOUD_POSES}")
            for pair in (list(g) if g is not None else []):
                if g[pair].shape != (F.N_POSITIONS, 4, 4):
                    problems.append(f"{where}: poses/{pair} has shape {g[pair].shape}")
            if g is None:
                problems.append(f"{where}: poses missing")
    return problems


# --- export -------------------------------------------------------------------------------

SUBSETS = {"all": (), "cane": (F.CANE,), "cordon": (F.CORDON,), "vine": (F.CANE, F.CORDON)}


def class_colors(classes: np.ndarray) -> np.ndarray:
    """A display colour (N, 3) uint8 per class id (grey for unknown)."""
    out = np.tile(UNKNOWN_COLOR, (len(classes), 1))
    ok = classes < len(CLASS_COLORS)
    out[ok] = CLASS_COLORS[classes[ok]]
    return out


def export_ply(cloud: ScanCloud, out: str | os.PathLike, subset: str = "all",
               color_by: str = "image", overwrite: bool = False) -> Path:
    """Write one subset (all, cane, cordon, vine) of a scan's cloud as a PLY file, atomically."""
    import open3d as o3d

    from vinedata.atomic import atomic_path

    if subset not in SUBSETS:
        raise VineError(f"unknown subset {subset!r}; choose from {sorted(SUBSETS)}")
    keep = cloud.mask(*SUBSETS[subset]) if SUBSETS[subset] else np.ones(len(cloud), bool)
    rgb = cloud.colors if color_by == "image" else class_colors(cloud.classes)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(cloud.points[keep].astype(np.float64))
    pc.colors = o3d.utility.Vector3dVector(rgb[keep].astype(np.float64) / 255.0)
    out = Path(out)
    with atomic_path(out, overwrite) as tmp:
        # open3d picks the writer by extension, so the temporary name must end in .ply.
        tmp_ply = tmp.with_suffix(".ply")
        if not o3d.io.write_point_cloud(str(tmp_ply), pc, write_ascii=False):
            raise VineError(f"{out}: open3d could not write the PLY file")
        os.replace(tmp_ply, tmp)
    return out


def preview_png(cloud: ScanCloud, out: str | os.PathLike, max_points: int = 150_000,
                overwrite: bool = False) -> Path:
    """A PNG of a scan's cloud coloured by class: front (x-z) and top (x-y) views."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from vinedata.atomic import atomic_path

    rng = np.random.default_rng(0)
    idx = np.arange(len(cloud))
    if len(idx) > max_points:
        idx = np.sort(rng.choice(idx, max_points, replace=False))
    pts, cls = cloud.points[idx], cloud.classes[idx]
    rgb = class_colors(cls) / 255.0
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    for ax, (a, b, name) in zip(axes, ((0, 2, "front (x along row, z up)"),
                                       (0, 1, "top (x along row, y towards vine)"))):
        ax.scatter(pts[:, a], pts[:, b], c=rgb, s=0.3, linewidths=0, rasterized=True)
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
    present = sorted(set(np.unique(cls).tolist()))
    handles = [Patch(color=(class_colors(np.array([c], np.uint8))[0] / 255.0),
                     label=F.CLASSES[c] if c < len(F.CLASSES) else "unknown") for c in present]
    axes[1].legend(handles=handles, loc="upper right", fontsize=8)
    fig.suptitle(f"scan {cloud.scan_id}: {len(cloud)} points")
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out, overwrite) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return out


# --- evaluation against synthetic truth ---------------------------------------------------

def skeleton_samples(skeleton: dict, edge_classes: Sequence[int] = (F.CANE,),
                     spacing_m: float = 0.0005) -> tuple[np.ndarray, np.ndarray]:
    """Points every `spacing_m` along the truth skeleton's edges of the given classes, and radii."""
    nodes = np.asarray(skeleton["nodes"], float)
    edges = np.asarray(skeleton["edges"], int)
    radius = np.asarray(skeleton["radius"], float)
    keep = np.isin(np.asarray(skeleton["edge_class"]), edge_classes)
    a, b, r = nodes[edges[keep, 0]], nodes[edges[keep, 1]], radius[keep]
    if not len(a):
        return np.zeros((0, 3)), np.zeros(0)
    length = np.linalg.norm(b - a, axis=1)
    n = np.maximum(1, np.ceil(length / spacing_m).astype(int)) + 1
    seg = np.repeat(np.arange(len(a)), n)
    t = np.concatenate([np.linspace(0, 1, k) for k in n])
    return a[seg] + t[:, None] * (b - a)[seg], r[seg]


def surface_distance(points: np.ndarray, skeleton: dict,
                     edge_classes: Sequence[int] = (F.CANE,)) -> np.ndarray:
    """Per point |distance to the nearest truth skeleton segment - its radius| (metres)."""
    from scipy.spatial import cKDTree

    samples, radii = skeleton_samples(skeleton, edge_classes)
    if not len(samples) or not len(points):
        return np.full(len(points), np.nan)
    d, i = cKDTree(samples).query(np.asarray(points, float), workers=1)
    return np.abs(d - radii[i])


__all__ = ["KIND", "CloudParams", "ImagePoints", "ScanCloud", "ClassSource", "read_camera",
           "image_disparity", "camera_points", "voxel_keys", "voxel_downsample",
           "overlap_filter", "scan_cloud", "fuse", "select_scans", "build_clouds",
           "write_scan_cloud", "cloud_scan_ids", "load_scan_cloud", "open_clouds",
           "read_scan_cloud", "validate_clouds", "class_colors",
           "export_ply", "preview_png", "skeleton_samples", "surface_distance", "SUBSETS"]


def check_clouds_of(clouds_path: str | os.PathLike, dataset_path: str | os.PathLike) -> None:
    """Refuse a clouds file built from another dataset (same scan ids, wrong scans).

    The clouds file records its dataset's path and sha256; the file is hashed only when
    the recorded path is not the one given (the common case costs nothing).
    """
    from vinedata.atomic import sha256_file

    f = open_clouds(clouds_path)
    try:
        src, dig = str(f.attrs.get(F.A_DATASET, "")), str(f.attrs.get(F.A_DATASET_SHA256, ""))
    finally:
        f.close()
    if not dig or (src and Path(src).resolve() == Path(dataset_path).resolve()):
        return
    if sha256_file(dataset_path) != dig:
        raise VineError(f"{clouds_path}: clouds were built from a different dataset "
                        f"({src or '?'}), not {dataset_path}")
