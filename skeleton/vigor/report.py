"""The vigor report (paper §V-B): Table I, Fig. 8 (drop one feature) and the true-feature ceiling.

Table I: our five-feature model against the prior-work baselines, each a linear fit on one
feature with the same splits: cane pixel count (Millan 2019) and visible cane surface area
from depth (Kicherer 2017). On synthetic data also the ceiling, the same model on features
read from the ground truth.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from vinedata.errors import VineError

from skeleton.vigor.features import (FEATURE_LABELS, FEATURES, OURS, TRUE_FEATURES,
                                     FeatureTable, feature_table, true_feature_table)
from skeleton.vigor.model import SplitScores, VigorModel, drop_one, evaluate_splits, splitter

CEILING = "ceiling: true features"
# Oracle rows of the ceiling on synthetic field weights (vinedata.synth.weights): the vine's
# whole one-year wood at its own density (what the density spread leaves of volume), and
# the mass the crew weighed before the scale's noise (what pruning and misassigned canes
# leave of it); the rest of the gap to R² 1 is the scale.
ORACLE_WEIGHT_PARTS = {"true cane mass alone (own density)": "true_cane_mass_kg",
                       "weighed mass before scale noise": "pruned_mass_kg"}


# Below this many vines in a test split the split's R² is noise: with 2-3 test vines of
# nearly equal weight its denominator is close to zero, and one split reaches R² -10^5
# (`vine vigor evaluate` on 6 vines printed "ours -19969.799 ± 42476.556"). The paper's
# Table I has 144 vines, 44 per test split.
MIN_TEST_VINES = 10


def _check_inputs(dataset, clouds, skeletons, masks, predicted_clouds, folds, test_size,
                  seed, scans=None) -> int:
    """Open every input, check provenance, count the usable vines and check the splits
    before minutes of work; returns the number of vines."""
    from vinedata.clouds.file import cloud_scan_ids
    from vinedata.provenance import check_derived_of
    from vinedata.scans import select_scans
    from vinedata.store import VineFile

    from skeleton.io import check_skeletons_of

    with VineFile(dataset, kind="dataset") as ds:
        have = set(select_scans(cloud_scan_ids(clouds), scans, where=str(clouds)))
        # every file beside the dataset must come from it: scan ids alone cannot tell
        check_derived_of(clouds, dataset)
        for c in [predicted_clouds] if predicted_clouds else []:
            cloud_scan_ids(c)
            check_derived_of(c, dataset)
        for s, c in skeletons:
            if s is not None:
                check_skeletons_of(s, dataset, c)
        if masks is not None:
            from vinedata.masks import masks_scan_ids

            masks_scan_ids(masks)
            check_derived_of(masks, dataset)
        n = sum(1 for s in ds.scan_ids
                if s in have and np.isfinite(ds.scan(s).pruning_weight_kg))
    if n < 4:
        raise VineError(f"{dataset}: need at least 4 vines with a pruning weight and a cloud "
                        f"in {clouds} to split (got {n})")
    splitter(n, folds, test_size, seed)
    return n


def small_sample_warning(n: int, test_size: float) -> str | None:
    """The warning for a test split too small to carry an R², or None."""
    n_test = int(np.ceil(test_size * n))
    if n_test >= MIN_TEST_VINES:
        return None
    need = n
    while int(np.ceil(test_size * need)) < MIN_TEST_VINES:  # ShuffleSplit's test size
        need += 1
    return (f"only {n_test} test vines per split ({n} vines at --test-size {test_size:g}): "
            f"an R² over fewer than {MIN_TEST_VINES} vines is noise (one split of nearly "
            f"equal weights can reach R² -10^4); read RMSE and the pooled R², or use at "
            f"least {need} vines")


def figure_names(out_dir: str | os.PathLike, sources: Sequence[str]) -> list[Path]:
    """The figures `vigor_report` writes into `out_dir` for the given mask sources."""
    out = Path(out_dir)
    return [out / f"{kind}_{name}.png" for name in sources for kind in ("drop_one", "predicted")]


def vigor_report(dataset: str | os.PathLike, clouds: str | os.PathLike,
                 skeletons: str | os.PathLike | None = None,
                 masks: str | os.PathLike | None = None, source: str | None = None,
                 predicted_clouds: str | os.PathLike | None = None,
                 predicted_skeletons: str | os.PathLike | None = None,
                 folds: int = 100, test_size: float = 0.3, seed: int = 0, method: str = "graph",
                 out_dir: str | os.PathLike | None = None,
                 progress: Callable | None = None, scans: str | Sequence[str] | None = None,
                 workers: int = 1, overwrite: bool = False, pole: str = "measured",
                 scheduler: str | None = None) -> dict[str, Any]:
    """Table I (ours vs both baselines), Fig. 8 (drop-one) and the true-feature ceiling.

    `source` "truth": cane pixels and area from the true masks, 3D features from `clouds`;
    "predicted": from the `masks` file, 3D features from `predicted_clouds` (else `clouds`);
    "both": each, on the same vines and splits. Default: "both" with masks, else "truth".
    Figures already in `out_dir` are refused before any work unless `overwrite`.
    `scheduler` runs the per-vine feature pass on Dask (`feature_table`). A test
    split of fewer than MIN_TEST_VINES vines is warned about (`warnings`, and the
    report's "warnings" list), not refused: the small sets of the demo and of a first
    try still give RMSE and the pooled R², and the run says plainly what R² is worth.
    """
    import warnings

    from vinedata.parallel import check_workers

    check_workers(workers)
    source = source or ("both" if masks else "truth")
    if source not in ("truth", "predicted", "both"):
        raise VineError(f"unknown --source {source!r} (truth, predicted or both)")
    if source != "truth" and masks is None:
        raise VineError(f"--source {source} needs --masks MASKS.h5 (predicted masks)")
    predicted_skel = predicted_skeletons or (skeletons if predicted_clouds is None else None)
    _check_inputs(dataset, clouds, [(skeletons, clouds),
                                    (predicted_skeletons, predicted_clouds or clouds)],
                  masks, predicted_clouds, folds, test_size, seed, scans)
    names = [n for n in ("truth", "predicted") if source in (n, "both")]
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        from vinedata.atomic import check_outputs

        if out.exists() and not out.is_dir():
            raise VineError(f"--out {out}: exists and is not a folder")
        check_outputs(figure_names(out, names), overwrite)
    tables: dict[str, FeatureTable] = {}
    if "truth" in names:
        tables["truth"] = feature_table(dataset, clouds, skeletons, None, method,
                                        progress=progress, scans=scans, workers=workers,
                                        pole=pole, scheduler=scheduler)
    if "predicted" in names:
        tables["predicted"] = feature_table(dataset, predicted_clouds or clouds, predicted_skel,
                                            masks, method, progress=progress, scans=scans,
                                            workers=workers, pole=pole, scheduler=scheduler)
    # the same vines in every table, so every row of the report sees the same splits
    common = [s for s in next(iter(tables.values())).scan_ids
              if all(s in t.scan_ids for t in tables.values())]
    tables = {k: t.subset(common) for k, t in tables.items()}
    n_test = int(np.ceil(test_size * len(common)))
    report: dict[str, Any] = {"n_vines": len(common), "n_test": n_test, "folds": folds,
                              "test_size": test_size, "seed": seed, "features": list(FEATURES),
                              "scans": common, "sources": {}, "figures": [], "warnings": []}
    small = small_sample_warning(len(common), test_size)
    if small:
        report["warnings"].append(small)
        warnings.warn(small, SmallSampleWarning, stacklevel=2)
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
            # each vine's mean prediction while it was in a test split (never fitted on it):
            # what `vine skeleton canes --rule balanced --pruning-weights` reads
            "predicted_kg": {sid: float(v) for sid, v in zip(t.scan_ids, scores[OURS].oof_mean)
                             if np.isfinite(v)},
            "feature_mean": dict(zip(t.names, map(float, t.X.mean(axis=0)))),
        }
        if out is not None:
            note = f", {n_test} test vines: R² is noise" if small else ""
            report["figures"].append(str(plot_drop_one(
                drops, out / f"drop_one_{name}.png",
                f"Drop one feature ({name} masks, {len(t.y)} vines, {folds} splits{note})",
                overwrite=overwrite)))
            report["figures"].append(str(plot_predicted(
                t.y, {k: v.oof_mean for k, v in scores.items()}, out / f"predicted_{name}.png",
                f"Pruning weight, {name} masks ({len(t.y)} vines)", overwrite=overwrite)))
    y = next(iter(tables.values())).y
    report["pruning_weight_kg"] = {"mean": float(y.mean()), "std": float(y.std()),
                                   "min": float(y.min()), "max": float(y.max())}
    report["ceiling"] = None
    from vinedata.store import VineFile

    with VineFile(dataset) as ds:
        synthetic = all(ds.scan(s).has_truth for s in common)
        # what the weight is made of, as the generator recorded it (field weights)
        made_of = {name: np.array([ds.scan(s).attrs.get(key, np.nan) for s in common], float)
                   for name, key in ORACLE_WEIGHT_PARTS.items()} if synthetic else {}
    if synthetic:
        Xt = true_feature_table(dataset, common)
        c = evaluate_splits({CEILING: Xt, "true cane volume alone": Xt[:, :1],
                             **{k: v[:, None] for k, v in made_of.items()
                                if np.isfinite(v).all()}}, y, folds, test_size, seed)
        report["ceiling"] = {"features": list(TRUE_FEATURES),
                             "models": {k: v.summary() for k, v in c.items()}}
    return report


class SmallSampleWarning(UserWarning):
    """The test splits hold too few vines for their R² to mean anything."""


# ---- figures --------------------------------------------------------------------------------
R2_AXIS = (-1.0, 1.0)  # below -1 a model is far worse than the mean: no need to see how far


def _save(fig, path: str | os.PathLike, overwrite: bool) -> Path:
    from vinedata.figures import save_png

    return save_png(fig, path, overwrite, dpi=120)


def clip_r2(mean: np.ndarray, std: np.ndarray, axis: tuple[float, float] = R2_AXIS
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R² bars on a bounded axis: heights, (2, n) error bar lengths, indices that were cut.

    A bar is cut when its mean or its mean - std lies beyond the axis.
    """
    lo, hi = axis
    mean, std = np.asarray(mean, float), np.asarray(std, float)
    shown = np.clip(mean, lo, hi)
    err = np.stack([shown - np.clip(mean - std, lo, hi), np.clip(mean + std, lo, hi) - shown])
    cut = np.flatnonzero((mean < lo) | (mean > hi) | (mean - std < lo) | (mean + std > hi))
    return shown, err, cut


def rmse_error_bars(mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(2, n) error bar lengths of mean ± std, the lower one stopping at 0 kg."""
    mean, std = np.asarray(mean, float), np.asarray(std, float)
    return np.stack([np.minimum(std, mean), std])


def plot_drop_one(results: Mapping[str, SplitScores], path: str | os.PathLike,
                  title: str = "", overwrite: bool = True) -> Path:
    """Fig. 8-style bars: test R² and RMSE (mean ± std) with each feature dropped."""
    from skeleton.figures import method_colour

    labels = []
    for k in results:
        name = k.removeprefix("without ")
        labels.append("all five" if k == "all" else f"no {FEATURE_LABELS.get(name, name)}")
    full, dropped = method_colour(OURS), method_colour("drop one")
    colors = [full if k == "all" else dropped for k in results]
    return plot_split_bars(results, path, labels, colors,
                           {"all five features": full, "one feature dropped": dropped},
                           title or "Dropping one feature (same splits)", overwrite)


def plot_split_bars(results: Mapping[str, SplitScores], path: str | os.PathLike,
                    labels: Sequence[str], colors: Sequence, legend: Mapping[str, Any],
                    title: str, overwrite: bool = True) -> Path:
    """Bars of test R² and RMSE (mean ± std over the same splits), one per result.

    R² is drawn on [-1, 1]: a bar or error bar beyond is cut at the axis and its value
    written on it; RMSE error bars stop at 0 kg (an RMSE is never negative). `legend`:
    label -> colour.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    s = [r.summary() for r in results.values()]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    x = np.arange(len(s))
    lo_axis, hi_axis = R2_AXIS
    # R²: bars and error bars clipped to the axis, clipped values written out
    mean = np.array([v["r2_mean"] for v in s])
    std = np.array([v["r2_std"] for v in s])
    shown, err, clipped = clip_r2(mean, std)
    low = shown - err[0]
    ax = axes[0]
    ax.bar(x, shown, color=colors)
    ax.errorbar(x, shown, yerr=err, fmt="none", ecolor="k", capsize=3)
    for i in clipped:
        ax.annotate(f"{mean[i]:.3g}\n± {std[i]:.3g}", (x[i], shown[i]), fontsize=7,
                    ha="center", va="bottom" if shown[i] < 0 else "top",
                    xytext=(0, 3 if shown[i] < 0 else -3), textcoords="offset points")
    bottom = max(lo_axis, min(0.0, float(low.min())) - 0.05)
    ax.set_ylim(bottom, hi_axis)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_ylabel("test R²")
    if len(clipped):
        ax.set_title(f"R² axis clipped to [{lo_axis:g}, {hi_axis:g}]: {len(clipped)} bars "
                     "reach beyond (values written)", fontsize=8)
    # RMSE: error bars clipped at zero
    rm = np.array([v["rmse_mean"] for v in s])
    rs = np.array([v["rmse_std"] for v in s])
    axes[1].bar(x, rm, color=colors)
    axes[1].errorbar(x, rm, yerr=rmse_error_bars(rm, rs), fmt="none", ecolor="k", capsize=3)
    axes[1].set_ylim(bottom=0)
    axes[1].set_ylabel("test RMSE (kg)")
    for a in axes:
        a.set_xticks(x, labels, rotation=30, ha="right")
        a.grid(axis="y", alpha=0.3)
    axes[1].legend(handles=[Patch(color=c, label=lab) for lab, c in legend.items()],
                   fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, overwrite)


def plot_predicted(y: np.ndarray, series: Mapping[str, np.ndarray], path: str | os.PathLike,
                   title: str = "", overwrite: bool = True) -> Path:
    """Predicted (mean over the test splits a vine fell in) against measured pruning weight.

    The axes span the measured weights with a margin on both sides; a prediction beyond
    them is drawn on the border (hollow marker) and counted in the title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from skeleton.figures import method_colour

    lo, hi = float(np.nanmin(y)), float(np.nanmax(y))
    pad = max(0.25 * (hi - lo), 0.1 * max(abs(hi), 1e-3))
    a, b = lo - pad, hi + pad
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    outside = 0
    for (name, pred), marker in zip(series.items(), "os^vD"):
        ok = np.isfinite(pred)
        inside = ok & (pred >= a) & (pred <= b)
        colour = method_colour(name)
        ax.scatter(y[inside], pred[inside], s=18, marker=marker, alpha=0.75, label=name,
                   color=colour)
        out = ok & ~inside
        if out.any():
            ax.scatter(y[out], np.clip(pred[out], a, b), s=30, marker=marker,
                       facecolors="none", edgecolors=colour, linewidths=1.2)
            outside += int(out.sum())
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="predicted = measured")
    ax.set_xlim(a, b)
    ax.set_ylim(a, b)
    ax.set_xlabel("measured pruning weight (kg)")
    ax.set_ylabel("predicted pruning weight (kg)")
    head = title or "Pruning weight on test splits"
    if outside:
        head += f"\n{outside} predictions beyond the axes, drawn hollow on the border"
    ax.set_title(head, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path, overwrite)


__all__ = ["CEILING", "MIN_TEST_VINES", "SmallSampleWarning", "clip_r2", "figure_names",
           "plot_drop_one", "plot_split_bars", "rmse_error_bars",
           "plot_predicted", "small_sample_warning", "vigor_report"]
