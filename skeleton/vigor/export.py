"""Training data for learned pruning-weight predictors (paper §IV-D, §VI future work).

Also the per-vine measurements behind the paper's five vigor features that need no
skeletonizer (voxel counts, cane pixels, visible cane area), so that both this export and
`skeleton.vigor.model` compute them the same way (`vinedata` must not import `skeleton`).

Layout of an export file (HDF5; root attrs format="vinedata", version=1, kind="pruning-weight"):

    /                        attrs: dataset, dataset_sha256, clouds, skeletons, params (JSON),
                                    feature_names (JSON list, = FEATURE_NAMES), n_points
    /scans/<scan_id>         attrs: pruning_weight_kg (NaN if unknown), pole_distance_m
        cane_points          float32 (Nc, 3) world metres: the vine's full cane cloud
        cordon_points        float32 (Nk, 3): the full cordon (older wood) cloud
        points               float32 (P, 3): cane + cordon resampled to exactly P points
        point_classes        uint8 (P,): CANE or CORDON per resampled point
        features             float64 (5,): FEATURE_NAMES, NaN where not measurable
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
from vinedata.store import VineFile, atomic_h5, ensure_room

# ---- names of the export file (kept here: only this module writes or reads it) -----------
KIND = "pruning-weight"
FEATURE_NAMES: tuple[str, ...] = ("cane_voxels", "cordon_voxels", "pole_distance_m",
                                  "skeleton_length_m", "cane_pixels")
E_CANE_POINTS = "cane_points"
E_CORDON_POINTS = "cordon_points"
E_POINTS = "points"
E_POINT_CLASSES = "point_classes"
E_FEATURES = "features"
E_SKELETON = "skeleton"
A_CLOUDS = "clouds"
A_SKELETONS = "skeletons"
A_FEATURE_NAMES = "feature_names"
A_N_POINTS = "n_points"

# Paper §IV-D: "voxel downsampling the cane cloud at a voxel size of 2cm".
VOXEL_M = 0.02


def export_path(scan_id: str, name: str) -> str:
    """One array of one scan in an export file (`name` is one of the E_* names)."""
    return f"{F.scan_path(scan_id)}/{name}"


# ---- per-vine measurements -----------------------------------------------------------------
def voxel_count(points: np.ndarray, voxel_m: float = VOXEL_M) -> int:
    """Number of filled voxels of edge `voxel_m` (world-aligned grid) holding any point."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return 0
    if not np.isfinite(pts).all():
        raise VineError("cloud holds NaN or infinite coordinates")
    cells = np.floor(pts / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    # one int64 key per cell: a 1-D unique is far faster than unique over rows
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    return int(len(np.unique(keys)))


def cane_pixel_count(masks: dict[str, np.ndarray]) -> int:
    """Pixels segmented as cane over all images of a scan (`masks`: pair -> (7,H,W) ids)."""
    return int(sum(int(np.count_nonzero(np.asarray(m) == F.CANE)) for m in masks.values()))


def cane_surface_area_m2(masks: dict[str, np.ndarray], disparity: dict[str, np.ndarray],
                         cameras: dict[str, F.Camera]) -> float:
    """Visible cane area (Kicherer 2017): sum over cane pixels of the footprint (z/fx)(z/fy).

    z = fx * baseline / d from the disparity; cane pixels without a valid disparity are
    left out (they have no depth, so no measurable footprint).
    """
    total = 0.0
    for pair, m in masks.items():
        cam = cameras[pair]
        fx, fy = float(cam.K[0, 0]), float(cam.K[1, 1])
        d = np.asarray(disparity[pair], np.float64)
        if d.shape != np.asarray(m).shape:
            raise VineError(f"pair {pair}: disparity shape {d.shape} differs from mask "
                            f"shape {np.asarray(m).shape}")
        sel = (np.asarray(m) == F.CANE) & np.isfinite(d) & (d > 0)
        z = fx * cam.baseline_m / d[sel]
        total += float(np.sum((z / fx) * (z / fy)))
    return total


def resample_points(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of exactly `n` points: a random subset, or every point plus random repeats."""
    m = len(points)
    if m == 0:
        raise VineError("cannot resample an empty cloud")
    if m >= n:
        return np.sort(rng.choice(m, n, replace=False))
    return np.concatenate([np.arange(m), rng.choice(m, n - m, replace=True)])


def skeleton_length_m(nodes: np.ndarray, edges: np.ndarray) -> float:
    """Sum of the skeleton's segment lengths (paper §IV-D "skeleton length")."""
    nodes, edges = np.asarray(nodes, np.float64), np.asarray(edges, np.int64).reshape(-1, 2)
    if len(edges) == 0:
        return 0.0
    return float(np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1).sum())


def scan_masks(scan, masks_path: str | os.PathLike | None = None) -> dict[str, np.ndarray]:
    """Class masks of a scan's images: predicted (from a masks file) or true.

    True masks are the synthetic truth classes where present, else the labels (real data:
    labelled images only; unlabelled pixels count as no cane).
    """
    from vinedata.masks import read_masks

    out = {}
    for pair in scan.pairs:
        if masks_path is not None:
            m = read_masks(masks_path, scan.scan_id, pair)
            want = (F.N_POSITIONS, *scan.image_shape(pair))
            if m.shape != want:
                raise VineError(f"{masks_path}: scan {scan.scan_id} pair {pair}: masks shape "
                                f"{m.shape} differs from the images' {want} (masks of "
                                "another dataset?)")
            out[pair] = m
        elif scan.has_truth:
            out[pair] = scan.truth_classes(pair)
        elif scan.has_labels(pair):
            out[pair] = scan.labels(pair)
    return out


def scan_disparity(scan, pair: str) -> np.ndarray:
    """(7, H, W) disparity of one pair: as stored, else matched from the images by SGBM."""
    if scan.has_disparity(pair):
        return scan.disparity(pair)
    from vinedata.clouds.stereo import sgbm_disparity

    cam = scan.camera(pair)
    return np.stack([sgbm_disparity(scan.image(pair, "left", i), scan.image(pair, "right", i),
                                    cam.fx, cam.baseline_m) for i in range(F.N_POSITIONS)])


# ---- the export -----------------------------------------------------------------------------
def export_pruning_weight(dataset_path: str | os.PathLike, clouds_path: str | os.PathLike,
                          out_path: str | os.PathLike, skeletons: str | os.PathLike | None = None,
                          n_points: int = 4096, seed: int = 0, method: str = "graph",
                          masks: str | os.PathLike | None = None, overwrite: bool = False,
                          progress: Callable | None = None) -> dict[str, Any]:
    """Write the export file; returns a summary (scans written, how many with a weight)."""
    if n_points < 1:
        raise VineError(f"--points must be at least 1 (got {n_points})")
    from vinedata.clouds.fusion import cloud_scan_ids, open_clouds, read_scan_cloud
    from vinedata.skeleton_store import open_skeletons, read_skeleton_arrays

    ds = VineFile(dataset_path, kind="dataset")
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
            out.attrs[F.A_KIND] = KIND
            out.attrs[F.A_SOURCE] = ds.source
            out.attrs[F.A_CLASSES] = json.dumps(list(F.CLASSES))
            out.attrs[F.A_DATASET] = str(ds.path)
            out.attrs[F.A_DATASET_SHA256] = digest
            out.attrs[A_CLOUDS] = str(clouds_path)
            out.attrs[A_SKELETONS] = str(skeletons) if skeletons else ""
            out.attrs[F.A_PARAMS] = F.encode_json(params)
            out.attrs[A_FEATURE_NAMES] = json.dumps(list(FEATURE_NAMES))
            out.attrs[A_N_POINTS] = int(n_points)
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
                m = scan_masks(scan, masks)
                feats = np.array([
                    voxel_count(cane), voxel_count(cordon), scan.pole_distance_m,
                    skeleton_length_m(skel["nodes"], skel["edges"]) if skel else math.nan,
                    cane_pixel_count(m) if m else math.nan], np.float64)
                g = out.create_group(F.scan_path(sid))
                g.attrs[F.A_PRUNING_WEIGHT] = scan.pruning_weight_kg
                g.attrs[F.A_POLE_DISTANCE] = scan.pole_distance_m
                ensure_room(out, cane.nbytes + cordon.nbytes + vine[idx].nbytes * 2 + feats.nbytes)
                g.create_dataset(E_CANE_POINTS, data=cane, compression=F.COMPRESSION)
                g.create_dataset(E_CORDON_POINTS, data=cordon, compression=F.COMPRESSION)
                g.create_dataset(E_POINTS, data=vine[idx])
                g.create_dataset(E_POINT_CLASSES, data=vine_cls[idx])
                g.create_dataset(E_FEATURES, data=feats)
                if skel is not None:
                    sg = g.create_group(E_SKELETON)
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


# ---- serving it -----------------------------------------------------------------------------
class PruningWeightDataset:
    """A PyTorch `Dataset` over an export file: one item per vine.

    Each item is a dict: `points` float32 (P,3), `point_classes` int64 (P,), `features`
    float32 (5,), `pruning_weight` float32 scalar, `scan_id`; with `full=True` also the
    variable-size `cane_points` and `cordon_points`, and with `skeleton=True` the skeleton's
    `nodes`, `edges`, `radius` (variable-size items need a custom `collate_fn`).
    `with_weight_only` (default) serves only vines whose pruning weight is known. The file
    is opened lazily in each process, so the dataset works in `DataLoader` workers.
    """

    def __init__(self, path: str | os.PathLike, full: bool = False, skeleton: bool = False,
                 with_weight_only: bool = True, transform: Callable | None = None,
                 scan_ids: Sequence[str] | None = None):
        self.file = VineFile(path, kind=KIND)
        self.full, self.skeleton, self.transform = full, skeleton, transform
        self.feature_names = tuple(json.loads(self.file.h5.attrs[A_FEATURE_NAMES]))
        ids = list(scan_ids) if scan_ids is not None else self.file.scan_ids
        for sid in ids:
            if F.scan_path(sid) not in self.file.h5:
                raise VineError(f"{self.file.path}: no scan {sid!r}")
        if with_weight_only:
            ids = [s for s in ids if np.isfinite(
                float(self.file.h5[F.scan_path(s)].attrs.get(F.A_PRUNING_WEIGHT, math.nan)))]
        if skeleton and ids and export_path(ids[0], E_SKELETON) not in self.file.h5:
            raise VineError(f"{self.file.path}: exported without skeletons "
                            "(export again with --skeletons)")
        self.scan_ids = ids

    def __len__(self) -> int:
        return len(self.scan_ids)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import torch

        sid = self.scan_ids[i]
        g = self.file.h5[F.scan_path(sid)]
        item: dict[str, Any] = {
            "scan_id": sid,
            "points": torch.from_numpy(np.asarray(g[E_POINTS][()], np.float32)),
            "point_classes": torch.from_numpy(np.asarray(g[E_POINT_CLASSES][()], np.int64)),
            "features": torch.from_numpy(np.asarray(g[E_FEATURES][()], np.float32)),
            "pruning_weight": torch.tensor(float(g.attrs[F.A_PRUNING_WEIGHT]), dtype=torch.float32),
        }
        if self.full:
            item["cane_points"] = torch.from_numpy(np.asarray(g[E_CANE_POINTS][()], np.float32))
            item["cordon_points"] = torch.from_numpy(np.asarray(g[E_CORDON_POINTS][()], np.float32))
        if self.skeleton:
            sg = g[E_SKELETON]
            for name in ("nodes", "edges", "radius"):
                item[name] = torch.from_numpy(np.asarray(sg[name][()]))
        return self.transform(item) if self.transform else item


__all__ = ["FEATURE_NAMES", "KIND", "VOXEL_M", "PruningWeightDataset", "cane_pixel_count",
           "cane_surface_area_m2", "export_path", "export_pruning_weight", "resample_points",
           "scan_disparity", "scan_masks", "skeleton_length_m", "voxel_count"]
