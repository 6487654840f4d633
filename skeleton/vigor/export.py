"""Training data for learned pruning-weight predictors (paper §IV-D, §VI future work).

`vine data export-pw` writes, per vine, its cane and cordon clouds, a resampled cloud of
fixed size, the five features of `skeleton.vigor.features` (the numbers `vine vigor
evaluate` uses) and optionally its skeleton. `skeleton.vigor.dataset.PruningWeightDataset`
serves the file. Names of the layout are in `vinedata.format` (pruning-weight export):

    /                        attrs: format="vinedata", version=1, kind="pruning-weight",
                                    dataset, dataset_sha256, clouds, skeletons, params (JSON),
                                    feature_names (JSON list, = FEATURES), n_points
    /scans/<scan_id>         attrs: pruning_weight_kg (NaN if unknown), pole_distance_m
                             (measured from the cloud, or with --pole truth the dataset's)
        cane_points          float32 (Nc, 3) world metres: the vine's full cane cloud
        cordon_points        float32 (Nk, 3): the full cordon (older wood) cloud
        points               float32 (P, 3): cane + cordon resampled to exactly P points
        point_classes        uint8 (P,): CANE or CORDON per resampled point
        features             float64 (5,): FEATURES, NaN where not measurable
        views                float16 (14, h, w): share of cane pixels per view_block^2 block
                             of each image (side 0-6, down 0-6; predicted masks with --masks),
                             the 2-D predictors' input; attr cane_surface_area_m2 (Kicherer)
        skeleton/            only with --skeletons: nodes (N,3) f64, edges (M,2) i64,
                             radius (M,) f64, cluster (M,) i64
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from vinedata import format as F
from vinedata.atomic import sha256_file
from vinedata.errors import VineError
from vinedata.geometry import polyline_length
from vinedata.store import VineFile, atomic_h5, ensure_room

from skeleton.vigor.features import (FEATURES, POLE_SOURCES, VOXEL_M, cane_surface_area_m2,
                                     pole_distance_of, scan_disparity, scan_masks,
                                     vine_features)

VIEW_BLOCK = 8  # pixels per side of one views cell: 204x171 test images give 26x22 cells


def cane_views(masks: dict[str, np.ndarray], block: int) -> np.ndarray:
    """(14, ceil(H/block), ceil(W/block)) float16: the share of cane pixels in each block."""
    out = []
    for pair in F.PAIRS:
        m = np.asarray(masks[pair]) == F.CANE
        n, h, w = m.shape
        hb, wb = -(-h // block), -(-w // block)
        pad = np.zeros((n, hb * block, wb * block), np.float32)
        pad[:, :h, :w] = m
        out.append(pad.reshape(n, hb, block, wb, block).mean(axis=(2, 4)))
    return np.concatenate(out).astype(np.float16)


def resample_points(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of exactly `n` points: a random subset, or every point plus random repeats."""
    m = len(points)
    if m == 0:
        raise VineError("cannot resample an empty cloud")
    if m >= n:
        return np.sort(rng.choice(m, n, replace=False))
    return np.concatenate([np.arange(m), rng.choice(m, n - m, replace=True)])


def export_pruning_weight(dataset_path: str | os.PathLike, clouds_path: str | os.PathLike,
                          out_path: str | os.PathLike, skeletons: str | os.PathLike | None = None,
                          n_points: int = 4096, seed: int = 0, method: str = "graph",
                          masks: str | os.PathLike | None = None, overwrite: bool = False,
                          progress: Callable | None = None,
                          scans: str | Sequence[str] | None = None,
                          workers: int = 1, pole: str = "measured",
                          view_block: int = VIEW_BLOCK) -> dict[str, Any]:
    """Write the export file; returns a summary (scans written, how many with a weight).

    `scans` selects among the clouds file's scans (`vinedata.scans.select_scans`); vines are
    measured in `workers` processes (`vinedata.parallel.map_jobs`), written by this one.
    `pole`: the pole-distance source (`skeleton.vigor.features.pole_distance_of`).
    """
    from vinedata.parallel import check_workers

    check_workers(workers)
    if n_points < 1:
        raise VineError(f"--points must be at least 1 (got {n_points})")
    if not 1 <= view_block <= 256:
        raise VineError(f"--view-block must be 1-256 pixels (got {view_block})")
    if pole not in POLE_SOURCES:
        raise VineError(f"unknown pole source {pole!r}; choose from {', '.join(POLE_SOURCES)}")
    from vinedata.atomic import check_writable
    from vinedata.clouds.file import cloud_scan_ids
    from vinedata.parallel import map_jobs
    from vinedata.provenance import check_derived_of
    from vinedata.scans import select_scans

    from skeleton.io import check_skeletons_of, open_skeletons

    check_writable(out_path, overwrite)  # refused before any work
    clouds_path = Path(clouds_path)
    with VineFile(dataset_path, kind=F.KIND_DATASET) as ds:
        dataset_path, source, all_ids = ds.path, ds.source, ds.scan_ids
    cloud_ids = cloud_scan_ids(clouds_path)
    # files of another dataset share its scan ids: they would pair the wrong weights
    digest = sha256_file(dataset_path)
    check_derived_of(clouds_path, dataset_path, dataset_sha256=digest)
    if skeletons is not None:
        skeletons = Path(skeletons)
        open_skeletons(skeletons).close()
        check_skeletons_of(skeletons, dataset_path, clouds_path)
    if masks is not None:
        from vinedata.masks import masks_scan_ids

        masks = Path(masks)
        masked = set(masks_scan_ids(masks))  # also checks that it is a masks file
        check_derived_of(masks, dataset_path, dataset_sha256=digest)
    chosen = set(select_scans(cloud_ids, scans, where=str(clouds_path)))
    ids = [s for s in all_ids if s in chosen]
    if masks is not None:
        missing = [s for s in ids if s not in masked]
        if missing:
            raise VineError(f"{masks}: no masks for scan {missing[0]!r} "
                            f"({len(missing)} scans with clouds lack masks)")
    if not ids:
        raise VineError(f"{clouds_path}: holds no cloud of any scan of {dataset_path}")
    params = {"n_points": n_points, "seed": seed, "method": method,
              "voxel_m": VOXEL_M, "masks": str(masks) if masks else None, "pole": pole,
              "view_block": view_block,
              "scans": scans if scans is None or isinstance(scans, str) else list(scans)}
    jobs = [(str(dataset_path), str(clouds_path), sid, i, seed, n_points,
             None if skeletons is None else str(skeletons), method,
             None if masks is None else str(masks), pole, view_block)
            for i, sid in enumerate(ids)]
    n_weight = 0
    incomplete: list[str] = []
    with atomic_h5(out_path, overwrite) as out:
        out.attrs[F.A_FORMAT] = F.FORMAT
        out.attrs[F.A_VERSION] = F.VERSION
        out.attrs[F.A_KIND] = F.KIND_PRUNING_WEIGHT
        out.attrs[F.A_SOURCE] = source
        out.attrs[F.A_CLASSES] = json.dumps(list(F.CLASSES))
        out.attrs[F.A_DATASET] = str(dataset_path)
        out.attrs[F.A_DATASET_SHA256] = digest
        out.attrs[F.A_CLOUDS] = str(clouds_path)
        out.attrs[F.A_SKELETONS] = str(skeletons) if skeletons else ""
        out.attrs[F.A_PARAMS] = F.encode_json(params)
        out.attrs[F.A_FEATURE_NAMES] = json.dumps(list(FEATURES))
        out.attrs[F.A_N_POINTS] = int(n_points)
        out.attrs[F.A_VIEW_BLOCK] = int(view_block)
        results = map_jobs(export_vine, jobs, workers)
        it = progress(results, total=len(jobs), desc="export-pw", unit="vine") if progress \
            else results
        for sid, arrays, attrs in it:
            g = out.create_group(F.scan_path(sid))
            for k, v in attrs.items():
                g.attrs[k] = v
            ensure_room(out, sum(np.asarray(a).nbytes for a in arrays.values()))
            for name, a in arrays.items():
                if name == F.E_SKELETON:
                    sg = g.create_group(F.E_SKELETON)
                    for k in F.SKELETON_ARRAYS:
                        sg.create_dataset(k, data=a[k])
                elif name in (F.E_CANE_POINTS, F.E_CORDON_POINTS, F.E_VIEWS):
                    g.create_dataset(name, data=a, **F.compressed(np.shape(a), per_image=name == F.E_VIEWS))
                else:
                    g.create_dataset(name, data=a)
            n_weight += int(np.isfinite(attrs[F.A_PRUNING_WEIGHT]))
            if not np.isfinite(arrays[F.E_FEATURES]).all():
                incomplete.append(sid)
    return {"out": str(out_path), "scans": len(ids), "with_weight": n_weight,
            "n_points": n_points, "skeletons": bool(skeletons),
            "incomplete_features": incomplete,
            "skipped_without_cloud": len([s for s in all_ids if s not in set(cloud_ids)])}


def export_vine(job) -> tuple[str, dict[str, Any], dict[str, float]]:
    """One vine's arrays and attributes of the export (a worker's job)."""
    from vinedata.clouds.file import load_scan_cloud

    from skeleton.io import open_skeletons, read_skeleton_arrays

    dataset, clouds, sid, i, seed, n_points, skeletons, method, masks, pole_source, block = job
    with VineFile(dataset, kind=F.KIND_DATASET) as ds:
        scan = ds.scan(sid)
        cloud = load_scan_cloud(clouds, sid)
        cane, cordon = cloud.select(F.CANE), cloud.select(F.CORDON)
        vine = np.concatenate([cane, cordon])
        vine_cls = np.concatenate([np.full(len(cane), F.CANE, np.uint8),
                                   np.full(len(cordon), F.CORDON, np.uint8)])
        if len(vine) == 0:
            raise VineError(f"{clouds}: scan {sid}: no cane or cordon points")
        # one generator per vine, so a vine's sample does not depend on the others
        rng = np.random.default_rng([seed, i])
        idx = resample_points(vine, n_points, rng)
        skel = None
        if skeletons is not None:
            with open_skeletons(skeletons) as sf:
                skel = read_skeleton_arrays(sf, sid, method, skeletons)
        length = polyline_length(skel["nodes"], skel["edges"]) if skel else math.nan
        # one vine whose post was not seen must not stop a 500-vine export: its pole
        # feature is NaN (not measurable), counted in the summary
        pole = pole_distance_of(scan, cloud, pole_source, clouds, unmeasured="nan")
        m = scan_masks(scan, masks)
        feats = vine_features(cane, cordon, pole, length, m)
        views = None
        area = math.nan
        if all(p in m for p in F.PAIRS):  # real scans: masks only where labelled
            views = cane_views(m, block)
            area = cane_surface_area_m2(m, {p: scan_disparity(scan, p) for p in m},
                                        {p: scan.camera(p) for p in m})
        attrs = {F.A_PRUNING_WEIGHT: scan.pruning_weight_kg, F.A_POLE_DISTANCE: pole,
                 F.A_CANE_AREA: float(area)}
    arrays: dict[str, Any] = {F.E_CANE_POINTS: cane, F.E_CORDON_POINTS: cordon,
                              F.E_POINTS: vine[idx], F.E_POINT_CLASSES: vine_cls[idx],
                              F.E_FEATURES: feats}
    if views is not None:
        arrays[F.E_VIEWS] = views
    if skel is not None:
        arrays[F.E_SKELETON] = {k: skel[k] for k in F.SKELETON_ARRAYS}
    return sid, arrays, attrs


__all__ = ["VIEW_BLOCK", "cane_views", "export_pruning_weight", "export_vine", "resample_points"]
