"""Pruning-weight (vigor) model of paper §IV-D and its evaluation (§V-B, Table I, Fig. 8).

Five features per vine, z-scored on the training split only, then a linear regression:
cane voxels, cordon voxels (filled 2 cm voxels of the cane and cordon clouds), pole
distance, skeleton length (sum of the graph-and-refine skeleton's segment lengths) and
cane pixels (pixels segmented as cane over the scan's 14 images). Baselines of Table I,
each a linear fit on one feature with the same splits: cane pixel count (Millan 2019) and
visible cane surface area from depth (Kicherer 2017).

The measurements that need no skeletonizer live in `skeleton.vigor.export`, so the training
data exported for learned predictors holds exactly the same numbers.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.linear_model import LinearRegression
from sklearn.metrics import mean_squared_error, r2_score
from sklearn.model_selection import ShuffleSplit
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from vinedata import format as F
from vinedata.errors import VineError
from skeleton.vigor.export import (FEATURE_NAMES, VOXEL_M, cane_pixel_count, cane_surface_area_m2,
                                scan_disparity, scan_masks, skeleton_length_m, voxel_count)

FEATURES = FEATURE_NAMES
FEATURE_LABELS = {"cane_voxels": "cane voxels", "cordon_voxels": "cordon voxels",
                  "pole_distance_m": "pole distance", "skeleton_length_m": "skeleton length",
                  "cane_pixels": "cane pixels"}
# The ceiling (synthetic only): the same five slots filled from the ground truth.
TRUE_FEATURES: tuple[str, ...] = ("true_cane_volume_m3", "true_old_wood_volume_m3",
                                  "pole_distance_m", "true_skeleton_length_m",
                                  "true_cane_pixels")
OURS = "ours"
MILLAN = "cane pixel count (Millan 2019)"
KICHERER = "cane surface area (Kicherer 2017)"
CEILING = "ceiling: true features"


# ---- the model ------------------------------------------------------------------------------
class VigorModel(RegressorMixin, BaseEstimator):
    """Z-score normalisation (fitted on the rows given to `fit` only) + linear regression."""

    def __init__(self, fit_intercept: bool = True):
        self.fit_intercept = fit_intercept

    def fit(self, X, y) -> "VigorModel":
        X, y = _as_2d(X), np.asarray(y, np.float64).ravel()
        self.pipeline_ = Pipeline([("scale", StandardScaler()),
                                   ("linear", LinearRegression(fit_intercept=self.fit_intercept))])
        self.pipeline_.fit(X, y)
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X) -> np.ndarray:
        return self.pipeline_.predict(_as_2d(X))

    @property
    def scaler_(self) -> StandardScaler:
        return self.pipeline_.named_steps["scale"]

    @property
    def coef_(self) -> np.ndarray:
        """Weights on the z-scored features (kg per standard deviation)."""
        return self.pipeline_.named_steps["linear"].coef_

    @property
    def intercept_(self) -> float:
        return float(self.pipeline_.named_steps["linear"].intercept_)


def _as_2d(X) -> np.ndarray:
    X = np.asarray(X, np.float64)
    return X.reshape(-1, 1) if X.ndim == 1 else X


# ---- repeated random splits (Table I: 100 folds of 70/30) -----------------------------------
def split_indices(n: int, folds: int = 100, test_size: float = 0.3,
                  seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (train, test) index pairs of `folds` random splits; the same for a given seed."""
    if n < 4:
        raise VineError(f"need at least 4 vines with a pruning weight to split (got {n})")
    if folds < 1:
        raise VineError(f"--folds must be at least 1 (got {folds})")
    ss = ShuffleSplit(n_splits=folds, test_size=test_size, random_state=seed)
    out = list(ss.split(np.zeros((n, 1))))
    if min(len(te) for _, te in out) < 2:
        raise VineError(f"test split of {n} vines at {test_size:.0%} holds fewer than 2 vines")
    return out


@dataclass
class SplitScores:
    """Test R² and RMSE (kg) per split, and each vine's mean prediction while in a test split."""

    r2: np.ndarray
    rmse: np.ndarray
    oof_mean: np.ndarray  # (n,) mean test-split prediction per vine, NaN if never tested
    models: list = field(default_factory=list, repr=False)

    def summary(self) -> dict[str, float]:
        return {"r2_mean": float(np.mean(self.r2)), "r2_std": float(np.std(self.r2)),
                "rmse_mean": float(np.mean(self.rmse)), "rmse_std": float(np.std(self.rmse))}


def evaluate_splits(X: np.ndarray | Mapping[str, np.ndarray], y: np.ndarray, folds: int = 100,
                    test_size: float = 0.3, seed: int = 0, model: BaseEstimator | None = None,
                    keep_models: bool = False) -> SplitScores | dict[str, SplitScores]:
    """Fit on each training split, score on its test split; every model sees the same splits.

    `X` is one feature matrix, or a mapping name -> matrix (then a mapping of scores).
    """
    y = np.asarray(y, np.float64).ravel()
    single = not isinstance(X, Mapping)
    Xs = {"_": X} if single else dict(X)
    Xs = {k: _as_2d(v) for k, v in Xs.items()}
    for k, v in Xs.items():
        if len(v) != len(y):
            raise VineError(f"model {k}: {len(v)} feature rows for {len(y)} weights")
        if not np.isfinite(v).all():
            raise VineError(f"model {k}: features hold NaN or infinite values")
    if not np.isfinite(y).all():
        raise VineError("pruning weights hold NaN or infinite values")
    splits = split_indices(len(y), folds, test_size, seed)
    proto = model if model is not None else VigorModel()
    out = {}
    for name, Xm in Xs.items():
        r2, rmse, models = [], [], []
        pred_sum, pred_n = np.zeros(len(y)), np.zeros(len(y))
        for tr, te in splits:
            m = clone(proto).fit(Xm[tr], y[tr])
            p = m.predict(Xm[te])
            r2.append(r2_score(y[te], p))
            rmse.append(math.sqrt(mean_squared_error(y[te], p)))
            pred_sum[te] += p
            pred_n[te] += 1
            if keep_models:
                models.append(m)
        with np.errstate(invalid="ignore", divide="ignore"):
            oof = np.where(pred_n > 0, pred_sum / np.maximum(pred_n, 1), np.nan)
        out[name] = SplitScores(np.array(r2), np.array(rmse), oof, models)
    return out["_"] if single else out


def drop_one(X: np.ndarray, y: np.ndarray, names: Sequence[str], folds: int = 100,
             test_size: float = 0.3, seed: int = 0) -> dict[str, SplitScores]:
    """Fig. 8: the model with all features, and with each one left out, on the same splits."""
    X = _as_2d(X)
    if X.shape[1] != len(names):
        raise VineError(f"{X.shape[1]} feature columns for {len(names)} names")
    variants = {"all": X}
    for j, name in enumerate(names):
        variants[f"without {name}"] = np.delete(X, j, axis=1)
    return evaluate_splits(variants, y, folds, test_size, seed)


# ---- features per vine ----------------------------------------------------------------------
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


def skeleton_length_of(points: np.ndarray, scan_id: str, skeletons: str | os.PathLike | None,
                       method: str = "graph", params: dict | None = None) -> float:
    """Sum of segment lengths of the vine's skeleton: from a skeletons file, or computed."""
    if skeletons is not None:
        from skeleton.io import load_batch_skeleton

        # the export's length function, so both hold the same number
        sk = load_batch_skeleton(skeletons, scan_id, method)
        return skeleton_length_m(sk.nodes, sk.edges)
    if len(points) == 0:
        return 0.0
    from skeleton.graph import GraphSkeletonizer

    return GraphSkeletonizer(**(params or {})).run(points).length_m


def vine_features(cane: np.ndarray, cordon: np.ndarray, pole_distance_m: float,
                  skeleton_length: float, masks: Mapping[str, np.ndarray]) -> np.ndarray:
    """The five features of paper §IV-D, in FEATURES order."""
    return np.array([voxel_count(cane, VOXEL_M), voxel_count(cordon, VOXEL_M),
                     pole_distance_m, skeleton_length, cane_pixel_count(masks)], np.float64)


def feature_table(dataset: str | os.PathLike, clouds: str | os.PathLike,
                  skeletons: str | os.PathLike | None = None,
                  masks: str | os.PathLike | None = None, method: str = "graph",
                  skeleton_params: dict | None = None,
                  progress: Callable | None = None) -> FeatureTable:
    """Features of every vine with a known pruning weight and a cloud.

    `masks` None: cane pixels (and Kicherer's area) from the true masks; else from that
    predicted masks file. Cane and cordon voxels come from `clouds` as given.
    """
    from vinedata.clouds.fusion import cloud_scan_ids, open_clouds, read_scan_cloud
    from vinedata.store import VineFile

    ds = VineFile(dataset)
    clouds = Path(clouds)
    cf = open_clouds(clouds)  # once for all vines
    if masks is not None:
        from vinedata.masks import masks_scan_ids

        masks = Path(masks)
        masked = set(masks_scan_ids(masks))  # also checks that it is a masks file
    try:
        have = set(cloud_scan_ids(clouds))
        ids = [s for s in ds.scan_ids
               if s in have and np.isfinite(ds.scan(s).pruning_weight_kg)]
        if not ids:
            raise VineError(f"{clouds}: no scan of {ds.path} has both a cloud and a pruning weight")
        rows, ys, areas = [], [], []
        it = progress(ids, desc="vigor features", unit="vine") if progress else ids
        for sid in it:
            scan = ds.scan(sid)
            cloud = read_scan_cloud(cf, sid, clouds)
            cane, cordon = cloud.select(F.CANE), cloud.select(F.CORDON)
            if masks is not None and sid not in masked:
                raise VineError(f"{masks}: no masks for scan {sid!r}")
            m = scan_masks(scan, masks)
            if not m:
                raise VineError(f"{ds.path}: scan {sid}: no true masks (truth or labels); "
                                "give --masks")
            length = skeleton_length_of(np.concatenate([cane, cordon]), sid, skeletons,
                                        method, skeleton_params)
            pole = scan.pole_distance_m
            if not np.isfinite(pole):
                raise VineError(f"{ds.path}: scan {sid}: no {F.A_POLE_DISTANCE} attribute")
            rows.append(vine_features(cane, cordon, pole, length, m))
            disp, cams = {}, {}
            for pair in m:
                disp[pair], cams[pair] = scan_disparity(scan, pair), scan.camera(pair)
            areas.append(cane_surface_area_m2(m, disp, cams))
            ys.append(scan.pruning_weight_kg)
    finally:
        cf.close()
    inputs = {"dataset": str(ds.path), "clouds": str(clouds),
              "skeletons": str(skeletons) if skeletons else f"computed ({method})",
              "masks": str(masks) if masks else "true"}
    ds.close()
    return FeatureTable(ids, np.array(rows), np.array(ys), np.array(areas), inputs)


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
                     length[own].sum(), pixels], np.float64)


def true_feature_table(dataset: str | os.PathLike, scan_ids: Sequence[str]) -> np.ndarray:
    """(n, 5) TRUE_FEATURES of the given scans."""
    from vinedata.store import VineFile

    with VineFile(dataset) as ds:
        return np.stack([true_features(ds.scan(s)) for s in scan_ids])


# ---- the Table I analogue ------------------------------------------------------------------
def _subset(t: FeatureTable, ids: Sequence[str]) -> FeatureTable:
    keep = [t.scan_ids.index(s) for s in ids]
    return FeatureTable(list(ids), t.X[keep], t.y[keep], t.cane_area_m2[keep], t.inputs, t.names)


def _check_inputs(dataset, clouds, skeletons, masks, predicted_clouds) -> None:
    """Open every input and count the usable vines before minutes of feature work start."""
    from vinedata.clouds.fusion import check_clouds_of, cloud_scan_ids
    from vinedata.skeleton_store import open_skeletons
    from vinedata.store import VineFile

    ds = VineFile(dataset, kind="dataset")
    have = set(cloud_scan_ids(clouds))
    check_clouds_of(clouds, dataset)
    for c in [predicted_clouds] if predicted_clouds else []:
        cloud_scan_ids(c)
    for s in skeletons:
        if s is not None:
            open_skeletons(s).close()
    if masks is not None:
        from vinedata.masks import masks_scan_ids

        masks_scan_ids(masks)
    n = sum(1 for s in ds.scan_ids if s in have and np.isfinite(ds.scan(s).pruning_weight_kg))
    if n < 4:
        raise VineError(f"{dataset}: need at least 4 vines with a pruning weight and a cloud "
                        f"in {clouds} to split (got {n})")


def vigor_report(dataset: str | os.PathLike, clouds: str | os.PathLike,
                 skeletons: str | os.PathLike | None = None,
                 masks: str | os.PathLike | None = None, source: str | None = None,
                 predicted_clouds: str | os.PathLike | None = None,
                 predicted_skeletons: str | os.PathLike | None = None,
                 folds: int = 100, test_size: float = 0.3, seed: int = 0, method: str = "graph",
                 out_dir: str | os.PathLike | None = None,
                 progress: Callable | None = None) -> dict[str, Any]:
    """Table I (ours vs both baselines), Fig. 8 (drop-one) and the true-feature ceiling.

    `source` "truth": cane pixels and area from the true masks, 3D features from `clouds`;
    "predicted": from the `masks` file, 3D features from `predicted_clouds` (else `clouds`);
    "both": each, on the same vines and splits. Default: "both" with masks, else "truth".
    """
    source = source or ("both" if masks else "truth")
    if source not in ("truth", "predicted", "both"):
        raise VineError(f"unknown --source {source!r} (truth, predicted or both)")
    if source != "truth" and masks is None:
        raise VineError(f"--source {source} needs --masks MASKS.h5 (predicted masks)")
    _check_inputs(dataset, clouds, [skeletons, predicted_skeletons], masks, predicted_clouds)
    tables: dict[str, FeatureTable] = {}
    if source in ("truth", "both"):
        tables["truth"] = feature_table(dataset, clouds, skeletons, None, method,
                                        progress=progress)
    if source in ("predicted", "both"):
        tables["predicted"] = feature_table(
            dataset, predicted_clouds or clouds,
            predicted_skeletons or (skeletons if predicted_clouds is None else None),
            masks, method, progress=progress)
    # the same vines in every table, so every row of the report sees the same splits
    common = [s for s in next(iter(tables.values())).scan_ids
              if all(s in t.scan_ids for t in tables.values())]
    tables = {k: _subset(t, common) for k, t in tables.items()}
    report: dict[str, Any] = {"n_vines": len(common), "folds": folds, "test_size": test_size,
                              "seed": seed, "features": list(FEATURES), "sources": {},
                              "figures": []}
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    for name, t in tables.items():
        scores = evaluate_splits(t.models(), t.y, folds, test_size, seed)
        drops = drop_one(t.X, t.y, t.names, folds, test_size, seed)
        full = VigorModel().fit(t.X, t.y)
        report["sources"][name] = {
            "inputs": t.inputs,
            "models": {k: v.summary() for k, v in scores.items()},
            "drop_one": {k: v.summary() for k, v in drops.items()},
            "coef_z": dict(zip(t.names, map(float, full.coef_))),
            "feature_mean": dict(zip(t.names, map(float, t.X.mean(axis=0)))),
        }
        if out is not None:
            report["figures"].append(str(plot_drop_one(
                drops, out / f"drop_one_{name}.png",
                f"Drop one feature ({name} masks, {len(t.y)} vines, {folds} splits)")))
            report["figures"].append(str(plot_predicted(
                t.y, {k: v.oof_mean for k, v in scores.items()}, out / f"predicted_{name}.png",
                f"Pruning weight, {name} masks ({len(t.y)} vines)")))
    y = next(iter(tables.values())).y
    report["pruning_weight_kg"] = {"mean": float(y.mean()), "std": float(y.std()),
                                   "min": float(y.min()), "max": float(y.max())}
    report["ceiling"] = None
    from vinedata.store import VineFile

    with VineFile(dataset) as ds:
        synthetic = all(ds.scan(s).has_truth for s in common)
    if synthetic:
        Xt = true_feature_table(dataset, common)
        c = evaluate_splits({CEILING: Xt, "true cane volume alone": Xt[:, :1]}, y,
                            folds, test_size, seed)
        report["ceiling"] = {"features": list(TRUE_FEATURES),
                             "models": {k: v.summary() for k, v in c.items()}}
    return report


# ---- figures --------------------------------------------------------------------------------
def plot_drop_one(results: Mapping[str, SplitScores], path: str | os.PathLike,
                  title: str = "") -> Path:
    """Fig. 8-style bars: test R² and RMSE (mean ± std) with each feature dropped."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = []
    for k in results:
        name = k.removeprefix("without ")
        labels.append("all five" if k == "all" else f"no {FEATURE_LABELS.get(name, name)}")
    s = [r.summary() for r in results.values()]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    x = np.arange(len(s))
    colors = ["#2a7" if k == "all" else "#48c" for k in results]
    for ax, key, name in ((axes[0], "r2", "test R²"), (axes[1], "rmse", "test RMSE (kg)")):
        ax.bar(x, [v[f"{key}_mean"] for v in s], yerr=[v[f"{key}_std"] for v in s],
               color=colors, capsize=3)
        ax.set_xticks(x, labels, rotation=30, ha="right")
        ax.set_ylabel(name)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title or "Dropping one feature (same splits)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_predicted(y: np.ndarray, series: Mapping[str, np.ndarray], path: str | os.PathLike,
                   title: str = "") -> Path:
    """Predicted (mean over the test splits a vine fell in) against measured pruning weight."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    for (name, pred), marker in zip(series.items(), "os^vD"):
        ok = np.isfinite(pred)
        ax.scatter(y[ok], pred[ok], s=18, marker=marker, alpha=0.75, label=name)
    lo, hi = float(np.nanmin(y)), float(np.nanmax(y))
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="predicted = measured")
    ax.set_xlabel("measured pruning weight (kg)")
    ax.set_ylabel("predicted pruning weight (kg)")
    ax.set_title(title or "Pruning weight on test splits")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


__all__ = ["CEILING", "FEATURES", "KICHERER", "MILLAN", "OURS", "TRUE_FEATURES", "FeatureTable",
           "SplitScores", "VigorModel", "drop_one", "evaluate_splits", "feature_table",
           "vigor_report",
           "plot_drop_one", "plot_predicted", "skeleton_length_of", "split_indices",
           "true_feature_table", "true_features", "vine_features"]
