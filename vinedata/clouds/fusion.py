"""Fused, class-labelled point clouds from a scan's stereo images (paper §IV-A, §IV-B).

The steps, in the paper's order, each one function:

    camera_points      disparity (stored, or SGBM) -> camera-frame points per image, with
                       colour, class and provenance (pair, position, row, column)
                       (`vinedata.clouds.points`; the §IV-B2 dilation for precision of the
                       cane class, when asked, in `vinedata.clouds.dilation`)
    register_scan      initial poses refined by ICP, horizontally then vertically
                       (`vinedata.clouds.registration`)
    consistency_filter drop plant points the other images see on background or see through
                       (block matching's smeared cane pixels), and move the rest to the mean
                       of the other images' agreeing views (`vinedata.clouds.consistency`)
    overlap_filter     where several cameras see a region, drop the points of cameras
                       significantly farther away than the nearest one
    voxel_downsample   one point per voxel and class
    pole_distance      the robot-to-post distance from the post points (`vinedata.clouds.pole`)
    scan_cloud         the above for one scan; `build_clouds` for a dataset, in parallel,
                       into a clouds file (`vinedata.clouds.file`)
"""

from __future__ import annotations

import os
from contextlib import closing
from pathlib import Path
from typing import Sequence

import numpy as np

from vinedata import format as F
from vinedata.clouds.consistency import consistency_filter, fragment_filter, outlier_filter
from vinedata.clouds.dilation import apply_dilation
from vinedata.clouds.file import KIND, write_scan_cloud
from vinedata.clouds.params import CloudParams
from vinedata.clouds.pole import pole_distance, post_relabelling
from vinedata.clouds.points import ClassSource, ImagePoints, camera_points, image_disparity, read_camera
from vinedata.clouds.registration import register_scan
from vinedata.clouds.stereo import transform
from vinedata.errors import VineError
from vinedata.geometry import voxel_keys
from vinedata.parallel import check_stop, check_workers, map_jobs
from vinedata.scans import select_scans


def class_counts(classes: np.ndarray) -> dict[str, int]:
    """Class name -> number of points, for the build report."""
    return {F.CLASSES[c] if c < len(F.CLASSES) else "unknown": int(n)
            for c, n in zip(*np.unique(classes, return_counts=True))}


# --- voxels -------------------------------------------------------------------------------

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


# --- one scan# --- one scan -----------------------------------------------------------------------------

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
        class_maps: dict[str, list[np.ndarray]] = {}
        disparities: dict[str, list[np.ndarray]] = {}
        for pair in pairs:
            cam = cams[pair]
            per_image[pair], class_maps[pair], disparities[pair] = [], [], []
            for pos in range(F.N_POSITIONS):
                d = image_disparity(scan, pair, pos, cam, p)
                cls = source.image(scan, pair, pos)
                class_maps[pair].append(cls)
                disparities[pair].append(d)
                if p.dilate_px is not None:
                    cls = apply_dilation(cls, p.dilate_px)
                ip = camera_points(d, scan.image(pair, "left", pos), cls, cam,
                                   F.PAIRS.index(pair), pos, p)
                if p.voxel_m > 0:  # thin each image early: full-size scans have ~5 M px each
                    keep, _ = voxel_downsample(ip.points, ip.classes, p.voxel_m)
                    ip = ImagePoints(*_subset(keep, ip.points, ip.colors, ip.classes,
                                              ip.provenance))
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
    out = fuse(per_image, poses, p, report, cameras=cams, class_maps=class_maps,
               disparities=disparities)
    pole = pole_distance(out["points"], out["classes"], out["poses"],
                         {k: c.baseline_m for k, c in cams.items()})
    if p.relabel_post:
        fixed = post_relabelling(out["points"], out["classes"], pole)
        pole["relabelled_points"] = int((fixed != out["classes"]).sum())
        out["classes"] = fixed
        out["info"]["class_counts"] = class_counts(out["classes"])
    out["info"]["pole"] = pole
    out["info"]["seconds"] = {"points": round(t1 - t0, 3), "registration": round(t2 - t1, 3),
                              "fusion": round(time.perf_counter() - t2, 3)}
    return out


def _subset(keep: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """The same points (a mask or indices) of each per-point array."""
    return tuple(a[keep] for a in arrays)


def fuse(per_image: dict[str, list[ImagePoints]], poses: dict[str, np.ndarray], p: CloudParams,
         report: dict | None = None, cameras: dict[str, F.Camera] | None = None,
         class_maps: dict[str, list[np.ndarray]] | None = None,
         disparities: dict[str, list[np.ndarray]] | None = None) -> dict:
    """Image clouds into one world cloud: placement, the multi-view checks (with `cameras` and
    `class_maps`), overlap filter, voxel downsampling, outlier removal (when on), fragments."""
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
    n_silhouette = n_raw
    if class_maps is not None and cameras is not None and n_raw:
        keep, points = consistency_filter(points, classes, provenance, poses, cameras,
                                          class_maps, disparities, p.silhouette_share,
                                          p.free_space_violations, p.multiview_average,
                                          p.silhouette_dilate_px, p.free_space_tolerance)
        points, colors, classes, provenance, dist = _subset(keep, points, colors, classes,
                                                            provenance, dist)
        n_silhouette = len(points)
    if p.overlap_ratio is not None and n_raw:
        keep = overlap_filter(points, dist, p.overlap_ratio, p.overlap_voxel_m)
        points, colors, classes, provenance = _subset(keep, points, colors, classes, provenance)
    n_filtered = len(points)
    if p.voxel_m > 0 and len(points):
        keep, _ = voxel_downsample(points, classes, p.voxel_m)
        keep.sort()
        points, colors, classes, provenance = _subset(keep, points, colors, classes, provenance)
    if (p.statistical_neighbours > 0 or p.radius_min_points > 0) and len(points):
        keep = outlier_filter(points, classes, p.statistical_neighbours, p.statistical_std,
                              p.radius_min_points, p.radius_outlier_m)
        points, colors, classes, provenance = _subset(keep, points, colors, classes, provenance)
    if p.fragment_min_points > 1 and len(points):
        keep = fragment_filter(points, classes, p.fragment_min_points)
        points, colors, classes, provenance = _subset(keep, points, colors, classes, provenance)
    info = {"n_image_points": int(n_raw), "n_after_silhouette": int(n_silhouette),
            "n_after_overlap": int(n_filtered),
            "n_points": int(len(points)),
            "class_counts": class_counts(classes),
            "registration": report or {}}
    return {"points": points.astype(np.float32), "classes": classes.astype(np.uint8),
            "colors": colors.astype(np.uint8), "provenance": provenance.astype(np.int32),
            "poses": {k: np.asarray(v, np.float64) for k, v in poses.items()}, "info": info}


# --- a dataset# --- a dataset ----------------------------------------------------------------------------

def _worker(job):
    dataset_path, sid, p, masks_path = job
    return sid, scan_cloud(dataset_path, sid, p, masks_path)


def build_clouds(dataset_path: str | os.PathLike, out_path: str | os.PathLike,
                 masks: str | os.PathLike | None = None, *, scans: str | Sequence[str] | None = None,
                 workers: int = 1, overwrite: bool = False, progress: bool = True,
                 scheduler: str | None = None, shards: int | None = None,
                 keep_shards: bool = False, shard: dict | None = None, dataset_sha256: str | None = None,
                 masks_sha256: str | None = None, **params) -> Path:
    """`vine data clouds`: every (selected) scan's fused cloud into one clouds file, atomically.

    Scans are processed by a pool of `workers` processes; the main process alone writes.
    With `scheduler` ("local" or an address) they run as Dask tasks, `shards` of them, each
    writing a shard file (`_write_shard`), merged into the clouds file (and removed, unless
    `keep_shards`: `vinedata.distributed.run_sharded`); `shard` (a `vinedata.shards.shard_record`) makes
    `out_path` one such shard. Checksums the caller has spare hashing the inputs again.
    """
    from vinedata.atomic import check_writable, sha256_file
    from vinedata.progress import progress as bar
    from vinedata.store import VineFile, atomic_h5, write_root_attrs

    check_workers(workers)
    p = params.pop("params", None) or CloudParams.from_kwargs(**params)
    dataset_path, out_path = Path(dataset_path), Path(out_path)
    check_writable(out_path, overwrite)
    if out_path.resolve() == dataset_path.resolve():
        raise VineError(f"{out_path}: the output would replace the dataset file")
    with VineFile(dataset_path) as vf:
        all_ids, source = vf.scan_ids, vf.source
        if vf.attrs.get(F.A_KIND, F.KIND_DATASET) != F.KIND_DATASET:
            raise VineError(f"{dataset_path}: is a {vf.attrs[F.A_KIND]!r} file, expected a dataset")
    if not all_ids:
        raise VineError(f"{dataset_path}: no scans")
    ids = select_scans(all_ids, scans, where=str(dataset_path))
    digest = dataset_sha256 or sha256_file(dataset_path)
    masks_info = {}
    if masks is not None:
        from vinedata.masks import open_masks

        from vinedata.provenance import check_derived_of

        open_masks(masks).close()  # a readable masks file, or one line naming its kind
        check_derived_of(masks, dataset_path, dataset_sha256=digest)
        masks_info = {"masks": str(masks), "masks_sha256": masks_sha256 or sha256_file(masks)}
    if scheduler is not None:
        from functools import partial

        from vinedata.distributed import run_sharded

        # absolute: the workers may run in another folder, or on another machine
        fn = partial(_write_shard, dataset=str(dataset_path.absolute()),
                     masks=None if masks is None else str(Path(masks).absolute()), params=p,
                     dataset_sha256=digest, masks_sha256=masks_info.get("masks_sha256"))
        describe = {"kind": KIND, "dataset_sha256": digest, "params": p.to_dict(),
                    "masks_sha256": masks_info.get("masks_sha256")}
        run_sharded(fn, ids, out_path, scheduler=scheduler, describe=describe, shards=shards,
                    workers=workers, overwrite=overwrite, progress=progress, desc="clouds",
                    keep_shards=keep_shards)
        return out_path
    record = {**p.to_dict(), **masks_info, "scans": ids,
              "class_source": "masks" if masks is not None else p.labels}
    if shard is not None:
        from vinedata.shards import SHARD

        record[SHARD] = dict(shard)
    jobs = [(str(dataset_path), sid, p, str(masks) if masks is not None else None) for sid in ids]
    with atomic_h5(out_path, overwrite) as f:
        write_root_attrs(f, source=source, params=record, created_by="vine data clouds",
                         extra={F.A_KIND: KIND, F.A_DATASET: str(dataset_path),
                                F.A_DATASET_SHA256: digest})
        # workers (vinedata.parallel) ignore Ctrl-C: this process owns the file
        with closing(map_jobs(_worker, jobs, workers)) as results, \
                bar(total=len(jobs), desc="clouds", unit="scan", disable=not progress) as it:
            for sid, res in results:
                write_scan_cloud(f, sid, res)
                check_stop()  # an interrupt swallowed while the scan was written
                it.update()
    return out_path


def _write_shard(task, *, dataset: str, masks: str | None, params: CloudParams,
                 dataset_sha256: str, masks_sha256: str | None) -> None:
    """One shard of a Dask run (`vinedata.distributed.ShardTask`), on a worker."""
    build_clouds(dataset, task.path, masks, scans=list(task.scans), overwrite=True,
                 progress=False, shard=task.record(), dataset_sha256=dataset_sha256,
                 masks_sha256=masks_sha256, params=params)


__all__ = ["build_clouds", "fuse", "overlap_filter", "scan_cloud", "voxel_downsample"]
