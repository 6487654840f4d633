"""Skeleton evaluation over a clouds file (vine paper §V-A, Fig. 6-7, plus ground truth).

For every scan of a clouds file and every method: skeletonize the scan's cane + cordon
points, count clusters, render the skeleton into the scan's labelled images for the
reprojection IoU (`skeleton.evaluate.reproject`), and, where the dataset holds a true skeleton,
score it against the truth (`skeleton.evaluate.truth`). Results are one row per scan and
method, means per method, a Fig. 7-style figure and Fig. 6-style overlay pictures.

Method names: the registry's (`skeleton.methods`: `graph`, `graph-paper` — the graph method
with the paper's own choices —, `graph-nocycles` — without MST cycle closure —,
`laplacian`, `adtree`) and `truth` (the dataset's true skeleton rendered
the same way: the ceiling the masks allow).
"""

from __future__ import annotations

import csv
import glob
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from vinedata import format as F
from vinedata.atomic import atomic_path
from vinedata.errors import VineError
from vinedata.scans import select_scans

from skeleton.evaluate.truth import ground_truth_metrics, truth_to_skeleton
from skeleton.evaluate.visible import camera_visible, truth_views
from skeleton.methods import METHODS, get_method
from skeleton.model import Skeleton
from skeleton.evaluate.reproject import DEFAULT_MASK_CLASSES, overlay, render_skeleton, reprojection_iou, scan_views

__all__ = ["parse_methods", "evaluate", "summarize", "format_table", "plot_comparison", "Evaluation"]

TRUTH = "truth"
DEFAULT_METHODS = ("graph", "graph-paper", "graph-nocycles", "laplacian", "adtree")


def parse_methods(text: str | Sequence[str]) -> list[str]:
    """'graph,laplacian' -> ['graph', 'laplacian'], checking each name."""
    names = [m.strip() for m in (text.split(",") if isinstance(text, str) else text) if m.strip()]
    if not names:
        raise VineError("no methods given (e.g. --methods graph,laplacian,adtree)")
    for m in names:
        if m not in METHODS and m != TRUTH:
            raise VineError(f"unknown method {m!r}; choose from {', '.join([*METHODS, TRUTH])}")
    return list(dict.fromkeys(names))


@dataclass
class Evaluation:
    """Rows (one per scan and method), per-image IoU rows, means per method."""

    rows: list[dict]
    images: list[dict]
    summary: dict[str, dict]
    methods: list[str]
    params: dict = field(default_factory=dict)
    overlays: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"methods": self.methods, "summary": self.summary, "scans": self.rows,
                "images": self.images, "params": self.params, "overlays": self.overlays}


def evaluate(dataset_path, clouds_path, methods: Sequence[str] = DEFAULT_METHODS,
             masks_path=None, scans: str | None = None, out_dir=None, n_overlays: int = 1,
             mask_classes: Sequence[int] = DEFAULT_MASK_CLASSES, method_params=None,
             poses: str = "refined", show_progress: bool = True,
             overwrite: bool = False, skeletons_path=None, workers: int = 1,
             canes: bool = False) -> Evaluation:
    """Run and score every method on every selected scan; optionally write overlays.

    `poses`: the cameras skeletons are rendered with: "refined" (the clouds file's, which
    the cloud was fused with: the paper's setting), "initial" (the dataset's) or "truth"
    (synthetic true poses: isolates skeleton error from registration error).
    `skeletons_path`: a skeletons file (`vine skeleton batch`); methods stored there for a
    scan are read instead of run again (their seconds are then NaN).
    `out_dir`: every output there (tables, figure, overlays of the chosen scans and
    methods) is refused before any work if it exists, unless `overwrite`.
    Scans run in `workers` processes (`vinedata.parallel.map_jobs`).
    `canes`: also score the per-cane model (`skeleton.canes`, spur rule) of every method's
    skeleton against the true canes (synthetic scans): columns `cane_*`.
    """
    from vinedata.atomic import check_outputs
    from vinedata.clouds.file import cloud_scan_ids
    from vinedata.parallel import map_jobs
    from vinedata.progress import progress
    from vinedata.provenance import check_derived_of
    from vinedata.store import VineFile

    from vinedata.parallel import check_workers

    check_workers(workers)
    methods = parse_methods(methods)
    if poses not in POSE_SOURCES:
        raise VineError(f"poses must be one of {', '.join(POSE_SOURCES)}, got {poses!r}")
    method_params = method_params or {}
    # bad parameter names fail here, before any work
    runners = {m: get_method(m, **method_params.get(m, {})) for m in methods if m != TRUTH}
    with VineFile(dataset_path, kind="dataset") as ds:
        dataset_ids = set(ds.scan_ids)
    cloud_ids = cloud_scan_ids(clouds_path)
    # files of another dataset share its scan ids: scores against the wrong scans otherwise
    check_derived_of(clouds_path, dataset_path)
    stored: dict[str, list[str]] = {}
    if skeletons_path is not None:
        from skeleton.io import check_skeletons_of, skeleton_methods

        stored = skeleton_methods(skeletons_path)
        check_skeletons_of(skeletons_path, dataset_path, clouds_path)
    chosen = select_scans(cloud_ids, scans, where=str(clouds_path))
    missing = [s for s in chosen if s not in dataset_ids]
    if missing:
        raise VineError(f"{clouds_path}: scan {missing[0]!r} is not in {dataset_path}")
    if masks_path is not None:
        from vinedata.masks import masks_scan_ids

        have = set(masks_scan_ids(masks_path))
        check_derived_of(masks_path, dataset_path)
        lacking = [s for s in chosen if s not in have]
        if lacking:
            raise VineError(f"{masks_path}: no masks for scan {lacking[0]!r}")
    overlay_dir = None
    if out_dir is not None:
        old = []
        if n_overlays > 0:
            overlay_dir = Path(out_dir) / "overlays"
            old = [p for s in chosen for m in methods
                   for p in sorted(overlay_dir.glob(f"{glob.escape(s)}_{glob.escape(m)}_*.png"))]
        check_outputs([*output_names(out_dir), *old], overwrite)
        if overlay_dir is not None:
            overlay_dir.mkdir(parents=True, exist_ok=True)

    jobs = [ScanJob(str(dataset_path), str(clouds_path), sid, methods, method_params,
                    None if masks_path is None else str(masks_path), tuple(mask_classes), poses,
                    None if skeletons_path is None else str(skeletons_path),
                    tuple(m for m in methods if m in stored.get(sid, ())),
                    None if overlay_dir is None else str(overlay_dir), n_overlays, overwrite,
                    canes)
            for sid in chosen]
    rows, images, overlays = [], [], []
    for r, im, ov in progress(map_jobs(evaluate_scan, jobs, workers), total=len(jobs),
                              desc=f"evaluate ({len(methods)} methods)", unit="scan",
                              disable=not show_progress):
        rows.extend(r)
        images.extend(im)
        overlays.extend(ov)
    params = {"dataset": str(dataset_path), "clouds": str(clouds_path),
              "masks": None if masks_path is None else str(masks_path),
              "mask_classes": [F.CLASSES[c] for c in mask_classes], "scans": chosen,
              "poses": poses, "skeletons": None if skeletons_path is None else str(skeletons_path),
              "method_params": {m: r.get_params() for m, r in runners.items()}}
    return Evaluation(rows=rows, images=images, summary=summarize(rows, methods),
                      methods=methods, params=params, overlays=overlays)


@dataclass(frozen=True)
class ScanJob:
    """Everything one worker needs to evaluate one scan (plain values: it is pickled)."""

    dataset: str
    clouds: str
    scan_id: str
    methods: list[str]
    method_params: dict
    masks: str | None
    mask_classes: tuple[int, ...]
    poses: str
    skeletons: str | None
    stored: tuple[str, ...]  # methods read from `skeletons` for this scan
    overlay_dir: str | None
    n_overlays: int
    overwrite: bool
    canes: bool = False


def evaluate_scan(job: ScanJob) -> tuple[list[dict], list[dict], list[str]]:
    """Rows, per-image rows and overlay paths of every method on one scan (a worker's job)."""
    from vinedata.clouds.file import load_scan_cloud
    from vinedata.store import VineFile

    from skeleton.canes.decompose import model_inputs
    from skeleton.io import skeleton_input

    sid = job.scan_id
    rows, images, overlays = [], [], []
    with VineFile(job.dataset, kind="dataset") as ds:
        scan = ds.scan(sid)
        cloud = load_scan_cloud(job.clouds, sid)
        # the skeleton's input, with the cane model's classes and cameras of the same points
        points, point_classes, point_cams = (model_inputs(cloud) if job.canes
                                             else (skeleton_input(cloud), None, None))
        views = list(scan_views(scan, poses=_poses(scan, cloud, job.poses), masks_path=job.masks,
                                mask_classes=job.mask_classes,
                                with_images=job.overlay_dir is not None))
        truth_arrays = scan.truth_skeleton() if scan.has_truth else None
        truth = truth_to_skeleton(truth_arrays) if truth_arrays is not None else None
        tv = truth_views(scan) if truth is not None else None
        visible = camera_visible(truth, tv) if tv is not None else None
    for m in job.methods:
        t0 = time.perf_counter()
        if m == TRUTH:
            if truth is None:
                continue
            skel = truth
        elif m in job.stored:
            from skeleton.io import load_batch_skeleton

            skel = load_batch_skeleton(job.skeletons, sid, m)
        else:
            runner = get_method(m, **job.method_params.get(m, {}))
            skel = runner.run(points) if len(points) else Skeleton.empty()
        seconds = math.nan if m in job.stored else time.perf_counter() - t0
        rep = reprojection_iou(skel, views)
        row = {"scan": sid, "method": m, "iou": rep.iou, "mean_image_iou": rep.mean_image_iou,
               "clusters": skel.n_clusters, "segments": int(len(skel.edges)),
               "length_m": skel.length_m, "seconds": seconds, "n_points": int(len(points)),
               "n_images": len(views),
               "median_radius_mm": float(np.median(skel.radius) * 1000) if len(skel.radius) else math.nan}
        if truth is not None:
            row.update(ground_truth_metrics(skel, truth, cloud=points,
                                            edge_class=truth_arrays.get("edge_class"),
                                            visible=visible).as_dict())
            if job.canes and m != TRUTH:
                row.update(_cane_columns(skel, points, point_classes, truth_arrays, point_cams))
        rows.append(row)
        images.extend({"scan": sid, "method": m, **r} for r in rep.per_image)
        if job.overlay_dir is not None:
            overlays.extend(_write_overlays(Path(job.overlay_dir), sid, m, skel, views,
                                            job.n_overlays, job.overwrite))
    return rows, images, overlays


CANE_KEYS = ("f1", "precision", "recall", "attribution_accuracy", "median_length_error",
             "median_diameter_error_mm", "median_cut_error_m", "cut_recall", "n_pred", "n_true",
             "n_matched", "junction_precision", "junction_recall", "seconds")


def _cane_columns(skel: Skeleton, points, classes, truth_arrays, views=None) -> dict:
    """The per-cane model's scores as `cane_*` columns (NaN where no model could be made)."""
    from skeleton.canes.decompose import CaneError
    from skeleton.canes.truth import score_canes

    try:
        scores, _ = score_canes(skel, points, classes, truth_arrays, views=views)
    except CaneError as e:
        warnings.warn(f"cane model: {e}", stacklevel=2)
        return {f"cane_{k}": math.nan for k in CANE_KEYS}
    return {f"cane_{k}": scores[k] for k in CANE_KEYS}


POSE_SOURCES = ("refined", "initial", "truth")


def _poses(scan, cloud, source: str) -> dict[str, np.ndarray] | None:
    """Camera poses per pair for rendering (None: the dataset's initial poses)."""
    if source == "initial":
        return None
    if source == "truth":
        if not scan.has_truth:
            raise VineError(f"scan {scan.scan_id}: --poses truth needs a synthetic dataset")
        return {p: scan.truth_poses(p) for p in scan.pairs}
    return cloud.poses or None


def _write_overlays(folder: Path, sid: str, method: str, skel: Skeleton, views, n: int,
                    overwrite: bool) -> list[str]:
    """Fig. 6-style PNGs for the `n` views of a scan with the most cane pixels."""
    import cv2

    from skeleton.figures import overlay_legend

    order = sorted(range(len(views)), key=lambda i: -int(views[i].cane.sum()))[:n]
    out = []
    for i in order:
        v = views[i]
        model = render_skeleton(skel, v.K, v.pose, v.shape)
        rgb = overlay_legend(overlay(v.image, model, v.cane, v.valid))
        ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        path = folder / f"{sid}_{method}_{v.pair}{v.pos}.png"
        with atomic_path(path, overwrite=overwrite) as tmp:
            tmp.write_bytes(buf.tobytes())
        out.append(str(path))
    return out


_MEAN_KEYS = ("iou", "mean_image_iou", "clusters", "true_clusters", "precision", "recall", "f1",
              "radius_auc", "median_radius_error_mm", "junction_recall", "junction_precision",
              "radius_bias_cane_mm", "radius_bias_cordon_mm", "f1_aligned",
              "registration_offset_mm", "precision_visible", "recall_visible", "f1_visible",
              "median_radius_mm", "segments",
              "seconds", "cane_f1", "cane_precision", "cane_recall", "cane_attribution_accuracy",
              "cane_median_length_error", "cane_median_diameter_error_mm", "cane_median_cut_error_m",
              "cane_cut_recall", "cane_junction_precision", "cane_junction_recall", "cane_seconds")


def summarize(rows: list[dict], methods: Sequence[str]) -> dict[str, dict]:
    """Mean of each metric per method over scans (NaNs skipped), with the scan count."""
    out = {}
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        s = {"scans": len(mine)}
        for k in _MEAN_KEYS:
            vals = np.array([r[k] for r in mine if k in r], float)
            vals = vals[np.isfinite(vals)]
            s[k] = float(vals.mean()) if len(vals) else math.nan
        out[m] = s
    return out


_TABLE_COLUMNS = (("iou", "IoU", "{:.3f}"), ("clusters", "clusters", "{:.1f}"),
                  ("true_clusters", "true cl.", "{:.1f}"), ("f1", "F1@1cm", "{:.3f}"),
                  ("precision", "P", "{:.3f}"), ("recall", "R", "{:.3f}"),
                  ("f1_aligned", "F1 aligned", "{:.3f}"),
                  ("f1_visible", "F1 visible", "{:.3f}"), ("recall_visible", "R visible", "{:.3f}"),
                  ("radius_auc", "r-AUC", "{:.3f}"), ("median_radius_error_mm", "r err mm", "{:.2f}"),
                  ("junction_recall", "junct. R", "{:.2f}"), ("junction_precision", "junct. P", "{:.2f}"),
                  ("radius_bias_cordon_mm", "cordon r bias mm", "{:+.1f}"),
                  ("cane_f1", "cane F1", "{:.3f}"), ("cane_attribution_accuracy", "attrib.", "{:.3f}"),
                  ("cane_median_length_error", "len err", "{:.1%}"),
                  ("cane_median_cut_error_m", "cut err m", "{:.3f}"),
                  ("cane_junction_recall", "branch. R", "{:.2f}"),
                  ("cane_junction_precision", "branch. P", "{:.2f}"), ("seconds", "s", "{:.2f}"))


def _fmt(fmt: str, v) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def format_table(ev: Evaluation, per_scan: bool = True) -> str:
    """Plain-text tables: per scan and method, then the means per method."""
    cols = [c for c in _TABLE_COLUMNS if any(c[0] in r for r in ev.rows)]
    head = ["scan", "method"] + [c[1] for c in cols]
    lines = []
    body = []
    if per_scan:
        for r in ev.rows:
            body.append([r["scan"], r["method"]] + [_fmt(f, r.get(k)) for k, _, f in cols])
    mean_rows = [["mean", m] + [_fmt(f, ev.summary[m].get(k)) for k, _, f in cols]
                 for m in ev.methods if ev.summary[m]["scans"]]
    widths = [max(len(x) for x in col) for col in zip(head, *body, *mean_rows)]

    def line(cells):
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    lines.append(line(head))
    lines.extend(line(b) for b in body)
    if body:
        lines.append("-" * len(lines[0]))
    lines.extend(line(b) for b in mean_rows)
    return "\n".join(lines)


def plot_comparison(ev: Evaluation, path, overwrite: bool = False) -> Path:
    """Fig. 7-style PNG: per-scan IoU and cluster count per method (box + points).

    Each method has its colour of `skeleton.figures.METHOD_COLOURS`, named in the legend.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from skeleton.figures import method_colour, method_legend

    methods = [m for m in ev.methods if ev.summary[m]["scans"]]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.9))
    for ax, key, label in ((axes[0], "iou", "reprojection IoU"), (axes[1], "clusters", "clusters")):
        data = [[r[key] for r in ev.rows if r["method"] == m and math.isfinite(r[key])]
                for m in methods]
        box = ax.boxplot(data, showfliers=False, patch_artist=True)
        for patch, m in zip(box["boxes"], methods):
            patch.set_facecolor(method_colour(m))
            patch.set_alpha(0.45)
        ax.set_xticks(range(1, len(methods) + 1), methods)
        rng = np.random.default_rng(0)
        for i, (d, m) in enumerate(zip(data, methods), 1):
            ax.scatter(i + rng.uniform(-0.12, 0.12, len(d)), d, s=12, alpha=0.8,
                       color=method_colour(m), edgecolors="k", linewidths=0.3)
        if key == "clusters" and any(max(d, default=0) > 30 for d in data):
            ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.tick_params(axis="x", labelrotation=20)
        ax.grid(axis="y", alpha=0.3)
    n = max(ev.summary[m]["scans"] for m in methods) if methods else 0
    axes[0].set_ylim(0, 1)
    if methods:
        axes[1].legend(handles=method_legend(methods), fontsize=7, loc="best")
    fig.suptitle(f"Skeletons across methods ({n} scans; a dot per scan)")
    fig.tight_layout()
    from vinedata.figures import save_png

    return save_png(fig, path, overwrite, dpi=130)


def write_outputs(ev: Evaluation, out_dir, overwrite: bool = False) -> dict[str, str]:
    """evaluation.json, per_scan.csv, per_image.csv and comparison.png into out_dir."""
    from vinedata.format import encode_json

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    p = out_dir / "evaluation.json"
    with atomic_path(p, overwrite=overwrite) as tmp:
        tmp.write_text(json.dumps(json.loads(encode_json(ev.as_dict())), indent=1))
    paths["json"] = str(p)
    for name, rows in (("per_scan.csv", ev.rows), ("per_image.csv", ev.images)):
        p = out_dir / name
        keys = list(dict.fromkeys(k for r in rows for k in r))
        with atomic_path(p, overwrite=overwrite) as tmp:
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=keys)
                w.writeheader()
                w.writerows(rows)
        paths[name.split(".")[0]] = str(p)
    paths["figure"] = str(plot_comparison(ev, out_dir / "comparison.png", overwrite))
    return paths


def output_names(out_dir) -> list[Path]:
    """The fixed output files `write_outputs` creates (checked before the long work)."""
    d = Path(out_dir)
    return [d / "evaluation.json", d / "per_scan.csv", d / "per_image.csv", d / "comparison.png"]
