"""The vigor report (paper §V-B): Table I, Fig. 8 (drop one feature) and the true-feature ceiling.

Table I: our five-feature model against the prior-work baselines, each a linear fit on one
feature with the same splits: cane pixel count (Millan 2019) and visible cane surface area
from depth (Kicherer 2017). On synthetic data also the ceiling, the same model on features
read from the ground truth.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from vinedata.errors import VineError

from skeleton.vigor.features import (FEATURE_LABELS, FEATURES, TRUE_FEATURES, FeatureTable,
                                     feature_table, true_feature_table)
from skeleton.vigor.model import SplitScores, VigorModel, drop_one, evaluate_splits, splitter

CEILING = "ceiling: true features"


def _check_inputs(dataset, clouds, skeletons, masks, predicted_clouds, folds, test_size,
                  seed) -> None:
    """Open every input, count the usable vines and check the splits before minutes of work."""
    from vinedata.clouds.file import check_clouds_of, cloud_scan_ids
    from vinedata.store import VineFile

    from skeleton.io import open_skeletons

    with VineFile(dataset, kind="dataset") as ds:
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
        n = sum(1 for s in ds.scan_ids
                if s in have and np.isfinite(ds.scan(s).pruning_weight_kg))
    if n < 4:
        raise VineError(f"{dataset}: need at least 4 vines with a pruning weight and a cloud "
                        f"in {clouds} to split (got {n})")
    splitter(n, folds, test_size, seed)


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
    _check_inputs(dataset, clouds, [skeletons, predicted_skeletons], masks, predicted_clouds,
                  folds, test_size, seed)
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
    tables = {k: t.subset(common) for k, t in tables.items()}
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


__all__ = ["CEILING", "plot_drop_one", "plot_predicted", "vigor_report"]
