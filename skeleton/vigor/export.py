"""Training data for learned pruning-weight predictors (paper §IV-D, §VI future work).

`vine data export-pw` writes, per vine, its cane and cordon clouds, a resampled cloud of
fixed size, the five features of `skeleton.vigor.features` (the numbers `vine vigor
evaluate` uses) and optionally its skeleton. `skeleton.vigor.dataset.PruningWeightDataset`
serves the file. Names of the layout are in `vinedata.format` (pruning-weight export):

    /                        attrs: format="vinedata", version=1, kind="pruning-weight",
                                    dataset, dataset_sha256, clouds, skeletons, params (JSON),
                                    feature_names (JSON list, = FEATURES), n_points
    /scans/<scan_id>         attrs: pruning_weight_kg (NaN if unknown), pole_distance_m
        cane_points          float32 (Nc, 3) world metres: the vine's full cane cloud
        cordon_points        float32 (Nk, 3): the full cordon (older wood) cloud
        points               float32 (P, 3): cane + cordon resampled to exactly P points
        point_classes        uint8 (P,): CANE or CORDON per resampled point
        features             float64 (5,): FEATURES, NaN where not measurable
        skeleton/            only with --skeletons: nodes (N,3) f64, edges (M,2) i64,
                             radius (M,) f64, cluster (M,) i64
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from vinedata import format as F
from vinedata.atomic import sha256_file
from vinedata.errors import VineError
from vinedata.geometry import polyline_length
from vinedata.store import VineFile, atomic_h5, ensure_room

from skeleton.vigor.features import FEATURES, VOXEL_M, scan_masks, vine_features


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
                          progress: Callable | None = None) -> dict[str, Any]:
    """Write the export file; returns a summary (scans written, how many with a weight)."""
    if n_points < 1:
        raise VineError(f"--points must be at least 1 (got {n_points})")
    from vinedata.clouds.file import cloud_scan_ids, open_clouds, read_scan_cloud

    from skeleton.io import open_skeletons, read_skeleton_arrays

    ds = VineFile(dataset_path, kind=F.KIND_DATASET)
    clouds_path = Path(clouds_path)
    # each file opened once for all scans (the readers take the open file)
    cf = open_clouds(clouds_path)
    digest = sha256_file(ds.path)
    # Clouds of another dataset with the same scan ids would silently pair wrong weights.
    cdig = str(cf.attrs.get(F.A_DATASET_SHA256, ""))
    if cdig and cdig != digest:
        src = cf.attrs.get(F.A_DATASET, "?")
        cf.close()
        raise VineError(f"{clouds_path}: clouds were built from a different dataset "
                        f"({src}), not {ds.path}")
    sf = None
    try:
        if skeletons is not None:
            skeletons = Path(skeletons)
            sf = open_skeletons(skeletons)
        if masks is not None:
            from vinedata.masks import masks_scan_ids

            masks = Path(masks)
            masked = set(masks_scan_ids(masks))  # also checks that it is a masks file
        cloud_ids = set(cloud_scan_ids(clouds_path))
        ids = [s for s in ds.scan_ids if s in cloud_ids]
        if masks is not None:
            missing = [s for s in ids if s not in masked]
            if missing:
                raise VineError(f"{masks}: no masks for scan {missing[0]!r} "
                                f"({len(missing)} scans with clouds lack masks)")
        if not ids:
            raise VineError(f"{clouds_path}: holds no cloud of any scan of {ds.path}")
        params = {"n_points": n_points, "seed": seed, "method": method,
                  "voxel_m": VOXEL_M, "masks": str(masks) if masks else None}
        n_weight = 0
        with atomic_h5(out_path, overwrite) as out:
            out.attrs[F.A_FORMAT] = F.FORMAT
            out.attrs[F.A_VERSION] = F.VERSION
            out.attrs[F.A_KIND] = F.KIND_PRUNING_WEIGHT
            out.attrs[F.A_SOURCE] = ds.source
            out.attrs[F.A_CLASSES] = json.dumps(list(F.CLASSES))
            out.attrs[F.A_DATASET] = str(ds.path)
            out.attrs[F.A_DATASET_SHA256] = digest
            out.attrs[F.A_CLOUDS] = str(clouds_path)
            out.attrs[F.A_SKELETONS] = str(skeletons) if skeletons else ""
            out.attrs[F.A_PARAMS] = F.encode_json(params)
            out.attrs[F.A_FEATURE_NAMES] = json.dumps(list(FEATURES))
            out.attrs[F.A_N_POINTS] = int(n_points)
            it = progress(ids, desc="export-pw", unit="vine") if progress else ids
            for i, sid in enumerate(it):
                scan = ds.scan(sid)
                cloud = read_scan_cloud(cf, sid, clouds_path)
                cane, cordon = cloud.select(F.CANE), cloud.select(F.CORDON)
                vine = np.concatenate([cane, cordon])
                vine_cls = np.concatenate([np.full(len(cane), F.CANE, np.uint8),
                                           np.full(len(cordon), F.CORDON, np.uint8)])
                if len(vine) == 0:
                    raise VineError(f"{clouds_path}: scan {sid}: no cane or cordon points")
                # one generator per vine, so a vine's sample does not depend on the others
                rng = np.random.default_rng([seed, i])
                idx = resample_points(vine, n_points, rng)
                skel = read_skeleton_arrays(sf, sid, method, skeletons) if sf is not None else None
                length = polyline_length(skel["nodes"], skel["edges"]) if skel else math.nan
                feats = vine_features(cane, cordon, scan.pole_distance_m, length,
                                      scan_masks(scan, masks))
                g = out.create_group(F.scan_path(sid))
                g.attrs[F.A_PRUNING_WEIGHT] = scan.pruning_weight_kg
                g.attrs[F.A_POLE_DISTANCE] = scan.pole_distance_m
                ensure_room(out, cane.nbytes + cordon.nbytes + vine[idx].nbytes * 2 + feats.nbytes)
                g.create_dataset(F.E_CANE_POINTS, data=cane, compression=F.COMPRESSION)
                g.create_dataset(F.E_CORDON_POINTS, data=cordon, compression=F.COMPRESSION)
                g.create_dataset(F.E_POINTS, data=vine[idx])
                g.create_dataset(F.E_POINT_CLASSES, data=vine_cls[idx])
                g.create_dataset(F.E_FEATURES, data=feats)
                if skel is not None:
                    sg = g.create_group(F.E_SKELETON)
                    for name in F.SKELETON_ARRAYS:
                        sg.create_dataset(name, data=skel[name])
                n_weight += int(np.isfinite(scan.pruning_weight_kg))
    finally:
        cf.close()
        if sf is not None:
            sf.close()
        ds.close()
    return {"out": str(out_path), "scans": len(ids), "with_weight": n_weight,
            "n_points": n_points, "skeletons": bool(skeletons),
            "skipped_without_cloud": len(ds.scan_ids) - len(ids)}


__all__ = ["export_pruning_weight", "resample_points"]
