"""The realistic path against its oracle ablations, in one run (issue 13).

    .venv/bin/python benchmarks/realistic.py [--preset small] [--scans 8] [--seed 4242]
        [--dataset SYN.h5 --masks MASKS.h5] [--rows oracle,depth,masks,realistic]
        [--workers 2] [--folds 100] [--json OUT.json] [--keep DIR]

Rows (what `vine data clouds` is given; everything after it is the same commands):

    oracle      true disparity (--disparity truth), true labels (--labels truth),
                the generator's pole distance (vine vigor --pole truth)    the ceiling
    depth       the stored disparity (the project's matcher, as a release stores the
                lab's), true labels, true pole distance
    masks       true disparity, masks predicted by the shipped UNet (unet-synth),
                true pole distance
    realistic   stored disparity, predicted masks, pole distance measured from the post
                points of the fused cloud: what a user with real scans has

Columns: GT F1 / precision / recall at 1 cm against the true skeleton (the part the row's
own cloud shows), F1 and recall against the part the cameras see (the same truth for every
row: what the row's depth and masks lose counts as missed), the F1 after the
rigid motion that best lays the skeleton on the truth and how far that moves it (an oracle
alignment, a diagnostic of the stored poses' calibration error), reprojection IoU
(against the masks the row was given), clusters against true clusters, junction precision
and recall, median radius error, cane points' median / p95 distance from the true surface
and their share within 5 mm, the pole-distance error (median |measured - true|, measured on
every row), and the vigor model's mean R² over `--folds` random 70/30 splits, its pooled R²
and RMSE (with few vines only the last two mean anything).

Without --dataset, `vine data synth` renders `--scans` scans of `--preset` (seed
`--seed`) and `vine train predict` writes their masks, in a temporary folder (or
`--keep DIR`).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vinedata import format as F  # noqa: E402

ROWS = {
    "oracle": dict(disparity="truth", masks=False, pole="truth"),
    "depth": dict(disparity="stored", masks=False, pole="truth"),
    "masks": dict(disparity="truth", masks=True, pole="truth"),
    "realistic": dict(disparity="stored", masks=True, pole="measured"),
}
LABELS = {"oracle": "true depth + true labels (oracle)",
          "depth": "estimated depth + true labels",
          "masks": "true depth + predicted masks",
          "realistic": "estimated depth + predicted masks (realistic)"}


def vine(*argv) -> str:
    """Run one `vine` command in this process; its stdout, or SystemExit on failure."""
    from vine.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main([str(a) for a in argv])
    if rc:
        raise SystemExit(f"vine {' '.join(map(str, argv))}: exit {rc}")
    return buf.getvalue()


def cane_surface_stats(dataset: str, clouds: str) -> dict:
    """Median / p95 distance (mm) of the cloud's cane points from the true cane surface."""
    from vinedata.clouds.accuracy import surface_distance
    from vinedata.clouds.file import cloud_scan_ids, load_scan_cloud
    from vinedata.store import VineFile

    errs = []
    with VineFile(dataset) as vf:
        for sid in cloud_scan_ids(clouds):
            c = load_scan_cloud(clouds, sid)
            errs.append(surface_distance(c.select(F.CANE), vf.scan(sid).truth_skeleton()))
    e = np.concatenate(errs) * 1000 if errs else np.zeros(0)
    if not len(e):
        return {"cane_median_mm": float("nan"), "cane_p95_mm": float("nan"), "cane_within_5mm": float("nan")}
    return {"cane_median_mm": float(np.median(e)), "cane_p95_mm": float(np.percentile(e, 95)),
            "cane_within_5mm": float(np.mean(e < 5.0))}


def pole_errors(dataset: str, clouds: str) -> np.ndarray:
    """Measured - true pole distance (m) per scan of a clouds file."""
    from vinedata.clouds.file import cloud_scan_ids, load_scan_cloud
    from vinedata.store import VineFile

    out = []
    with VineFile(dataset) as vf:
        for sid in cloud_scan_ids(clouds):
            measured = load_scan_cloud(clouds, sid).pole.get(F.A_POLE_DISTANCE, np.nan)
            out.append(measured - vf.scan(sid).pole_distance_m)
    return np.asarray(out, float)


def row_files(name: str, spec: dict, dataset: str, masks: str | None, work: Path, workers: int,
              cloud_params: dict | None = None, reuse: bool = False) -> tuple[Path, Path, float]:
    """A row's clouds and graph skeletons in `work` (clouds_<row>.h5, skeletons_<row>.h5),
    and the seconds the clouds took; `reuse` keeps files already there."""
    from vinedata.clouds.fusion import build_clouds

    clouds, skels = work / f"clouds_{name}.h5", work / f"skeletons_{name}.h5"
    t0 = time.perf_counter()
    if not (reuse and clouds.exists()):
        kw = {"disparity": spec["disparity"], "labels": "labels" if spec["masks"] else "truth",
              **(cloud_params or {})}
        build_clouds(dataset, clouds, masks=masks if spec["masks"] else None, workers=workers,
                     overwrite=True, progress=False, **kw)
    seconds = time.perf_counter() - t0
    if not (reuse and skels.exists()):
        vine("skeleton", "batch", clouds, skels, "--method", "graph", "--workers", workers,
             "--overwrite")
    return clouds, skels, seconds


def dataset_and_masks(work: Path, rows, dataset: str | None, masks: str | None, scans: int,
                      seed: int, preset: str, workers: int, reuse: bool = False
                      ) -> tuple[str, str | None]:
    """The synthetic set (`vine data synth`) and, where a row needs them, its masks predicted
    by the shipped UNet, in `work` unless given; `reuse` keeps files already there."""
    if dataset is None:
        dataset = str(work / "synth.h5")
        if not (reuse and Path(dataset).exists()):
            vine("data", "synth", dataset, "--scans", scans, "--seed", seed, "--preset",
                 preset, "--workers", workers, "--overwrite")
    if masks is None and any(ROWS[r]["masks"] for r in rows):
        masks = str(work / "masks.h5")
        if not (reuse and Path(masks).exists()):
            vine("train", "predict", "--ckpt_path", "unet-synth", "--data.path", dataset,
                 "--out", masks, "--overwrite")
    return dataset, masks


def parse_rows(ap: argparse.ArgumentParser, text: str, allowed) -> list[str]:
    rows = [r.strip() for r in text.split(",") if r.strip()]
    bad = [r for r in rows if r not in allowed]
    if bad:
        ap.error(f"unknown row(s) {bad}; choose from {', '.join(allowed)}")
    return rows


def run_row(name: str, spec: dict, dataset: str, masks: str, work: Path, workers: int,
            folds: int, cloud_params: dict | None = None) -> dict:
    from skeleton.evaluate.runner import evaluate

    clouds, skels, seconds_clouds = row_files(name, spec, dataset, masks, work, workers,
                                              cloud_params)
    ev = evaluate(dataset, clouds, methods=["graph"], masks_path=masks if spec["masks"] else None,
                  skeletons_path=skels, show_progress=False, workers=workers)
    s = ev.summary["graph"]
    row = {k: s.get(k, float("nan")) for k in (
        "f1", "precision", "recall", "iou", "clusters", "true_clusters", "junction_precision",
        "junction_recall", "median_radius_error_mm", "f1_aligned", "registration_offset_mm",
        "f1_visible", "recall_visible")}
    row["seconds_clouds"] = round(seconds_clouds, 1)
    row.update(cane_surface_stats(dataset, str(clouds)))
    pe = pole_errors(dataset, str(clouds))
    row["pole_error_median_cm"] = float(np.nanmedian(np.abs(pe)) * 100) if np.isfinite(pe).any() \
        else float("nan")
    row["vigor_r2"] = row["vigor_r2_pooled"] = row["vigor_rmse_kg"] = float("nan")
    if folds <= 0:
        return row
    vg = json.loads(vine("vigor", "evaluate", dataset, "--clouds", clouds, "--skeletons", skels,
                         *(["--masks", masks, "--source", "predicted"] if spec["masks"] else []),
                         "--pole", spec["pole"],
                         "--folds", folds, "--json", "--workers", workers))
    src = next(iter(vg["sources"].values()))
    ours = src["models"]["ours"]
    # with few vines the mean of per-split R² is noise (vine vigor says so); the pooled R²
    # (each vine's mean test prediction) and the RMSE are what such a set can carry
    row["vigor_r2"], row["vigor_r2_pooled"], row["vigor_rmse_kg"] = (
        ours["r2_mean"], ours["r2_pooled"], ours["rmse_mean"])
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--scans", type=int, default=8)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--dataset")
    ap.add_argument("--masks")
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--folds", type=int, default=100, help="vigor splits (0: no vigor)")
    ap.add_argument("--cloud-params", default="{}", help="JSON of CloudParams overrides")
    ap.add_argument("--json")
    ap.add_argument("--keep", help="folder for the generated files (kept)")
    a = ap.parse_args(argv)
    rows = parse_rows(ap, a.rows, ROWS)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.keep) if a.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        dataset, masks = dataset_and_masks(work, rows, a.dataset, a.masks, a.scans, a.seed,
                                           a.preset, a.workers)
        out = {"dataset": dataset, "masks": masks, "rows": {}}
        for r in rows:
            t = time.perf_counter()
            out["rows"][r] = run_row(r, ROWS[r], dataset, masks, work, a.workers, a.folds,
                                     json.loads(a.cloud_params))
            print(f"  {r} ({time.perf_counter() - t:.0f} s): "
                  + json.dumps({k: round(v, 3) for k, v in out["rows"][r].items()}),
                  file=sys.stderr, flush=True)
    cols = [("f1", "GT F1", 3), ("precision", "P", 3), ("recall", "R", 3),
            ("f1_visible", "F1 visible†", 3), ("recall_visible", "R visible†", 3),
            ("f1_aligned", "F1 aligned*", 3), ("registration_offset_mm", "offset* mm", 1),
            ("iou", "IoU", 3),
            ("clusters", "clusters", 1), ("true_clusters", "true", 1),
            ("junction_precision", "junct P", 2), ("junction_recall", "junct R", 2),
            ("median_radius_error_mm", "radius mm", 2), ("cane_median_mm", "cane med mm", 2),
            ("cane_p95_mm", "cane p95 mm", 1), ("cane_within_5mm", "≤5 mm", 3),
            ("pole_error_median_cm", "pole err cm", 2), ("vigor_r2", "vigor R²", 3),
            ("vigor_r2_pooled", "pooled R²", 3), ("vigor_rmse_kg", "RMSE kg", 3)]
    print(f"| inputs ({Path(dataset).name}) | " + " | ".join(c[1] for c in cols) + " |")
    print("| --- " * (len(cols) + 1) + "|")
    for r, v in out["rows"].items():
        print(f"| {LABELS[r]} | " + " | ".join(f"{v[k]:.{d}f}" for k, _, d in cols) + " |")
    print("\n* oracle alignment, a diagnostic: F1 after the rigid motion that best lays the "
          "skeleton on the truth, and how far it moves it (the stored poses' calibration error; "
          "docs/evaluation.md)")
    print("† against the truth the cameras see (skeleton.evaluate.visible: true poses and depth), "
          "the same for every row; GT F1, P and R score each row against the truth its own "
          "cloud shows, so wood the row's depth or masks lose is not counted as missed there")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
