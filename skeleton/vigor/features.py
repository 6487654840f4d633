"""The five vigor features of paper §IV-D, measured per vine, and the true-feature ceiling.

cane voxels and cordon voxels (filled 2 cm voxels of the cane and cordon clouds), pole
distance (a scan attribute, measured from the post points), skeleton length (sum of the
graph-and-refine skeleton's segment lengths) and cane pixels (pixels segmented as cane over
the scan's 14 images). Also the Kicherer 2017 baseline's feature, visible cane surface area.
The evaluation (`skeleton.vigor.report`) and the training export (`skeleton.vigor.export`)
both measure through `vine_features`, so they hold the same numbers.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.geometry import polyline_length, voxel_count

# Paper §IV-D: "voxel downsampling the cane cloud at a voxel size of 2cm".
VOXEL_M = 0.02

FEATURES: tuple[str, ...] = ("cane_voxels", "cordon_voxels", "pole_distance_m",
                             "skeleton_length_m", "cane_pixels")
FEATURE_LABELS = {"cane_voxels": "cane voxels", "cordon_voxels": "cordon voxels",
                  "pole_distance_m": "pole distance", "skeleton_length_m": "skeleton length",
                  "cane_pixels": "cane pixels"}
# The ceiling (synthetic only): the same five slots filled from the ground truth.
TRUE_FEATURES: tuple[str, ...] = ("true_cane_volume_m3", "true_old_wood_volume_m3",
                                  "pole_distance_m", "true_skeleton_length_m",
                                  "true_cane_pixels")
# Table I's rows: ours and the two prior-work baselines, each a linear fit.
OURS = "ours"
MILLAN = "cane pixel count (Millan 2019)"
KICHERER = "cane surface area (Kicherer 2017)"


# ---- per-vine measurements -----------------------------------------------------------------
def cane_pixel_count(masks: Mapping[str, np.ndarray]) -> int:
    """Pixels segmented as cane over all images of a scan (`masks`: pair -> (7,H,W) ids)."""
    return int(sum(int(np.count_nonzero(np.asarray(m) == F.CANE)) for m in masks.values()))


def cane_surface_area_m2(masks: Mapping[str, np.ndarray], disparity: Mapping[str, np.ndarray],
                         cameras: Mapping[str, F.Camera]) -> float:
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


def vine_features(cane: np.ndarray, cordon: np.ndarray, pole_distance_m: float,
                  skeleton_length_m: float, masks: Mapping[str, np.ndarray] | None
                  ) -> np.ndarray:
    """The five features of paper §IV-D, in FEATURES order (cane pixels NaN without masks)."""
    pixels = cane_pixel_count(masks) if masks else math.nan
    return np.array([voxel_count(cane, VOXEL_M), voxel_count(cordon, VOXEL_M),
                     pole_distance_m, skeleton_length_m, pixels], np.float64)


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


POLE_SOURCES = ("measured", "truth")


def pole_distance_of(scan, cloud, source: str = "measured", clouds_path=None,
                     unmeasured: str = "raise") -> float:
    """A vine's pole distance: measured from the post points of its cloud (the clouds file's
    `pole` record, `vinedata.clouds.pole`), or the dataset's `pole_distance_m` attribute
    (`truth`: the generator's true value, an oracle ablation on synthetic data).

    `unmeasured="nan"`: a cloud whose post could not be measured gives NaN instead of the
    error (the export keeps such a vine; its feature is not measurable)."""
    where = f"scan {scan.scan_id}"
    if source == "truth":
        pole = scan.pole_distance_m
        if not np.isfinite(pole):
            raise VineError(f"{scan.vf.path}: {where}: no {F.A_POLE_DISTANCE} attribute (a "
                            "converted release has none); use --pole measured")
        return float(pole)
    if source != "measured":
        raise VineError(f"unknown pole source {source!r}; choose from {', '.join(POLE_SOURCES)}")
    rec = cloud.pole
    if not rec:
        raise VineError(f"{clouds_path or 'clouds file'}: {where}: no measured pole distance "
                        "(built before vine data clouds measured it); rebuild the clouds")
    pole = rec.get(F.A_POLE_DISTANCE)
    if (pole is None or not np.isfinite(pole)) and unmeasured == "nan":
        return math.nan
    if pole is None or not np.isfinite(pole):
        raise VineError(f"{clouds_path or 'clouds file'}: {where}: pole distance not measured: "
                        f"{rec.get('reason', 'no post points')}; check the post's masks")
    return float(pole)


def skeleton_length_of(points: np.ndarray, scan_id: str, skeletons: str | os.PathLike | None,
                       method: str = "graph", params: dict | None = None) -> float:
    """Sum of segment lengths of the vine's skeleton: from a skeletons file, or computed."""
    if skeletons is not None:
        from skeleton.io import load_batch_skeleton

        return load_batch_skeleton(skeletons, scan_id, method).length_m
    if len(points) == 0:
        return 0.0
    from skeleton.graph import GraphSkeletonizer

    return GraphSkeletonizer(**(params or {})).run(points).length_m


# ---- the feature table ---------------------------------------------------------------------
@dataclass
class FeatureTable:
    """Features of the vines with a known pruning weight, one row per vine."""

    scan_ids: list[str]
    X: np.ndarray  # (n, 5) FEATURES
    y: np.ndarray  # (n,) pruning weight, kg
    cane_area_m2: np.ndarray  # (n,) Kicherer's visible cane area
    inputs: dict[str, Any] = field(default_factory=dict)  # which files fed it
    names: tuple[str, ...] = FEATURES

    def column(self, name: str) -> np.ndarray:
        return self.X[:, self.names.index(name)]

    def models(self) -> dict[str, np.ndarray]:
        """Feature matrices of Table I's three rows."""
        return {OURS: self.X, MILLAN: self.column("cane_pixels")[:, None],
                KICHERER: self.cane_area_m2[:, None]}

    def subset(self, ids: Sequence[str]) -> "FeatureTable":
        """The rows of the given scans, in that order."""
        keep = [self.scan_ids.index(s) for s in ids]
        return FeatureTable(list(ids), self.X[keep], self.y[keep], self.cane_area_m2[keep],
                            self.inputs, self.names)


def feature_table(dataset: str | os.PathLike, clouds: str | os.PathLike,
                  skeletons: str | os.PathLike | None = None,
                  masks: str | os.PathLike | None = None, method: str = "graph",
                  skeleton_params: dict | None = None,
                  progress: Callable | None = None, scans: str | Sequence[str] | None = None,
                  workers: int = 1, pole: str = "measured",
                  scheduler: str | None = None) -> FeatureTable:
    """Features of every vine with a known pruning weight and a cloud.

    `masks` None: cane pixels (and Kicherer's area) from the true masks; else from that
    predicted masks file. Cane and cordon voxels come from `clouds` as given. `scans`
    selects among the clouds file's scans (`vinedata.scans.select_scans`); vines are
    measured in `workers` processes (`vinedata.parallel.map_jobs`). `pole`: "measured"
    (from the clouds file) or "truth" (the dataset attribute; `pole_distance_of`).
    `scheduler` ("local" or a Dask scheduler's address): one Dask task per vine instead
    (`vinedata.distributed.map_dask`), the same rows in the same order.
    """
    from vinedata.clouds.file import cloud_scan_ids
    from vinedata.parallel import map_jobs
    from vinedata.scans import select_scans
    from vinedata.store import VineFile

    clouds = Path(clouds)
    if pole not in POLE_SOURCES:
        raise VineError(f"unknown pole source {pole!r}; choose from {', '.join(POLE_SOURCES)}")
    if masks is not None:
        from vinedata.masks import masks_scan_ids

        masks = Path(masks)
        masked = set(masks_scan_ids(masks))  # also checks that it is a masks file
    with VineFile(dataset) as ds:
        dataset_path = str(ds.path)
        chosen = set(select_scans(cloud_scan_ids(clouds), scans, where=str(clouds)))
        ids = [s for s in ds.scan_ids
               if s in chosen and np.isfinite(ds.scan(s).pruning_weight_kg)]
    if not ids:
        raise VineError(f"{clouds}: no scan of {dataset_path} has both a cloud and a "
                        "pruning weight")
    if masks is not None:
        lacking = [s for s in ids if s not in masked]
        if lacking:
            raise VineError(f"{masks}: no masks for scan {lacking[0]!r}")
    def path(p):  # a Dask worker elsewhere finds only absolute paths
        return None if p is None else str(Path(p).absolute() if scheduler else p)
    jobs = [(path(dataset_path), path(clouds), sid, path(skeletons), path(masks), method,
             skeleton_params, pole) for sid in ids]
    if scheduler:
        from vinedata.distributed import map_dask

        results = map_dask(vine_row, jobs, scheduler, workers, name="vine", ordered=True,
                           describe=lambda j: f"scan {j[2]}")
    else:
        results = map_jobs(vine_row, jobs, workers)
    it = progress(results, total=len(jobs), desc="vigor features", unit="vine") if progress \
        else results
    rows, ys, areas = [], [], []
    for feats, area, y in it:
        rows.append(feats)
        areas.append(area)
        ys.append(y)
    inputs = {"dataset": dataset_path, "clouds": str(clouds),
              "skeletons": str(skeletons) if skeletons else f"computed ({method})",
              "masks": str(masks) if masks else "true", "pole": pole}
    return FeatureTable(ids, np.array(rows), np.array(ys), np.array(areas), inputs)


def vine_row(job) -> tuple[np.ndarray, float, float]:
    """One vine's features, visible cane area and pruning weight (a worker's job)."""
    from vinedata.clouds.file import load_scan_cloud
    from vinedata.store import VineFile

    dataset, clouds, sid, skeletons, masks, method, skeleton_params, pole_source = job
    with VineFile(dataset) as ds:
        scan = ds.scan(sid)
        cloud = load_scan_cloud(clouds, sid)
        cane, cordon = cloud.select(F.CANE), cloud.select(F.CORDON)
        m = scan_masks(scan, masks)
        if not m:
            raise VineError(f"{dataset}: scan {sid}: no true masks (truth or labels); "
                            "give --masks")
        pole = pole_distance_of(scan, cloud, pole_source, clouds)
        length = skeleton_length_of(np.concatenate([cane, cordon]), sid, skeletons,
                                    method, skeleton_params)
        disp, cams = {}, {}
        for pair in m:
            disp[pair], cams[pair] = scan_disparity(scan, pair), scan.camera(pair)
        return (vine_features(cane, cordon, pole, length, m), cane_surface_area_m2(m, disp, cams),
                float(scan.pruning_weight_kg))


# ---- the ceiling: features from the ground truth -------------------------------------------
def true_features(scan) -> np.ndarray:
    """The ceiling's features (TRUE_FEATURES) of one synthetic scan, from its ground truth.

    true_cane_volume_m3: sum of pi r^2 L over this vine's one-year cane edges (what the
    synthetic pruning weight is made from); true_old_wood_volume_m3: the same over its
    cordon, trunk and older canes; pole_distance_m as measured; true_skeleton_length_m:
    length of this vine's true skeleton (neighbour vines' canes left out);
    true_cane_pixels: pixels whose true class is cane over all images.
    """
    if not scan.has_truth:
        raise VineError(f"scan {scan.scan_id}: no ground truth (the ceiling needs synthetic data)")
    sk = scan.truth_skeleton()
    nodes, edges = sk["nodes"], sk["edges"].reshape(-1, 2)
    length = np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1)
    volume = math.pi * sk["radius"] ** 2 * length
    own = sk["vine_offset"] == 0
    young = own & (sk["edge_class"] == F.CANE) & (sk["cane_age"] == 1)
    pixels = sum(int(np.count_nonzero(scan.truth_classes(p) == F.CANE)) for p in scan.pairs)
    return np.array([volume[young].sum(), volume[own & ~young].sum(), scan.pole_distance_m,
                     polyline_length(nodes, edges[own]), pixels], np.float64)


def true_feature_table(dataset: str | os.PathLike, scan_ids: Sequence[str]) -> np.ndarray:
    """(n, 5) TRUE_FEATURES of the given scans."""
    from vinedata.store import VineFile

    with VineFile(dataset) as ds:
        return np.stack([true_features(ds.scan(s)) for s in scan_ids])


__all__ = ["FEATURES", "FEATURE_LABELS", "KICHERER", "MILLAN", "OURS", "TRUE_FEATURES",
           "VOXEL_M", "FeatureTable", "cane_pixel_count", "cane_surface_area_m2",
           "POLE_SOURCES", "feature_table", "pole_distance_of", "scan_disparity", "scan_masks", "skeleton_length_of",
           "true_feature_table", "true_features", "vine_features", "vine_row"]
