"""Clouds against synthetic truth: registration, point accuracy, overlap filter, dilation.

    .venv/bin/python benchmarks/eval_clouds.py [--dataset SYN.h5 | --scans 3 --preset small]
        [--masks MASKS.h5] [--json OUT.json]

Prints, side by side in one run:
  1. registration: translation / rotation error of the 14 cameras per scan against
     truth/poses, for the stored (perturbed) poses and the ICP-refined ones; absolute, and
     relative (after the best common rigid motion: what ICP can fix);
  2. point accuracy: median and 95th percentile of |distance to the true cane skeleton -
     radius| of cane points (classes from truth/classes), with the stored (= true)
     disparity and with SGBM, each with and without the overlap filter;
  3. §IV-B2 dilation for precision: cane precision / recall of edge-degraded truth masks
     (and of predicted masks, with --masks) before and after dilation, cutoffs 1-5 px.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vinedata import format as F  # noqa: E402
from vinedata.clouds.accuracy import surface_distance  # noqa: E402
from vinedata.clouds.dilation import degrade_edges, dilation_precision_curve  # noqa: E402
from vinedata.clouds.fusion import scan_cloud  # noqa: E402
from vinedata.clouds.params import CloudParams  # noqa: E402
from vinedata.masks import read_masks  # noqa: E402
from vinedata.clouds.registration import common_motion, registration_errors  # noqa: E402
from vinedata.store import VineFile  # noqa: E402

VARIANTS = {
    "true disparity (oracle), overlap filter": dict(disparity="truth"),
    "true disparity (oracle), no filter": dict(disparity="truth", overlap_ratio=None),
    "SGBM, overlap filter": dict(disparity="sgbm"),
    "SGBM, no filter": dict(disparity="sgbm", overlap_ratio=None),
    "SGBM, overlap filter, dilate 1 px": dict(disparity="sgbm", dilate_px=1),
}


def evaluate(dataset: str, masks: str | None = None, variants=VARIANTS, cutoffs=(1, 2, 3, 4, 5),
             seed: int = 0) -> dict:
    """All three evaluations on every scan of a synthetic dataset."""
    vf = VineFile(dataset)
    reg = {"initial": [], **{k: [] for k in variants}}
    acc = {k: [] for k in variants}
    acc_rel = {k: [] for k in variants}
    seconds = {k: [] for k in variants}
    for sid in vf.scan_ids:
        sc = vf.scan(sid)
        true = {p: sc.truth_poses(p) for p in F.PAIRS}
        reg["initial"].append(registration_errors({p: sc.camera(p).poses for p in F.PAIRS}, true))
        skel = sc.truth_skeleton()
        for name, kw in variants.items():
            t = time.perf_counter()
            res = scan_cloud(dataset, sid, CloudParams(labels="truth", **kw))
            seconds[name].append(time.perf_counter() - t)
            reg[name].append(registration_errors(res["poses"], true))
            cane = res["points"][res["classes"] == F.CANE]
            acc[name].append(surface_distance(cane, skel, (F.CANE,)))
            # the world frame's error (the stored poses' common error) taken out
            G = common_motion(res["poses"], true)
            acc_rel[name].append(surface_distance(cane @ G[:3, :3].T + G[:3, 3], skel, (F.CANE,)))
            print(f"  {sid} {name}: {len(res['points'])} points, {len(cane)} cane, "
                  f"{seconds[name][-1]:.1f} s", file=sys.stderr, flush=True)
    out = {"dataset": dataset, "n_scans": len(vf.scan_ids), "registration": {}, "accuracy": {},
           "seconds_per_scan": {k: float(np.mean(v)) for k, v in seconds.items()}}
    for name, errs in reg.items():
        if not errs or name not in variants and name != "initial":
            continue
        cat = {k: np.concatenate([e[k] for e in errs]) for k in errs[0]}
        out["registration"][name] = {k: {"mean": float(v.mean()), "median": float(np.median(v)),
                                         "max": float(v.max())} for k, v in cat.items()}
    for name, ds in acc.items():
        d = np.concatenate(ds)
        dr = np.concatenate(acc_rel[name])
        out["accuracy"][name] = {"n": int(d.size), "median_mm": float(np.median(d) * 1e3),
                                 "p95_mm": float(np.percentile(d, 95) * 1e3),
                                 "frame_corrected_median_mm": float(np.median(dr) * 1e3),
                                 "frame_corrected_p95_mm": float(np.percentile(dr, 95) * 1e3)}
    # §IV-B2 on masks degraded at the edges (truth known), and on predicted masks
    rng = np.random.default_rng(seed)
    preds, truths = [], []
    for sid in vf.scan_ids:
        for pair in F.PAIRS:
            tc = vf.scan(sid).truth_classes(pair)
            for pos in range(F.N_POSITIONS):
                truths.append(tc[pos])
                preds.append(degrade_edges(tc[pos] == F.CANE, rng))
    out["dilation_degraded"] = dilation_precision_curve(preds, truths, cutoffs)
    if masks:
        preds, truths = [], []
        for sid in vf.scan_ids:
            for pair in F.PAIRS:
                pm = read_masks(masks, sid, pair)
                tc = vf.scan(sid).truth_classes(pair)
                preds += list(pm)
                truths += list(tc)
        out["dilation_predicted"] = dilation_precision_curve(preds, truths, cutoffs)
    vf.close()
    return out


def report(r: dict) -> str:
    lines = [f"dataset {r['dataset']}: {r['n_scans']} scans, 14 cameras each", "",
             "1. registration against truth/poses (mean over all cameras)",
             f"   {'poses':<34}{'abs t mm':>9}{'abs r deg':>10}{'rel t mm':>9}{'rel r deg':>10}"]
    for name, e in r["registration"].items():
        lines.append(f"   {name:<34}{e['translation_m']['mean'] * 1e3:>9.2f}"
                     f"{e['rotation_deg']['mean']:>10.3f}"
                     f"{e['relative_translation_m']['mean'] * 1e3:>9.2f}"
                     f"{e['relative_rotation_deg']['mean']:>10.3f}")
    lines += ["", "2. cane points: |distance to true cane axis - radius| (mm); 'frame-corrected':"
              " the cloud moved by its poses' common error against truth",
              f"   {'variant':<36}{'points':>8}{'median':>8}{'p95':>8}{'fc median':>10}"
              f"{'fc p95':>8}{'s/scan':>8}"]
    for name, a in r["accuracy"].items():
        lines.append(f"   {name:<36}{a['n']:>8}{a['median_mm']:>8.2f}{a['p95_mm']:>8.2f}"
                     f"{a['frame_corrected_median_mm']:>10.2f}{a['frame_corrected_p95_mm']:>8.2f}"
                     f"{r['seconds_per_scan'][name]:>8.1f}")
    for key, title in (("dilation_degraded", "edge-degraded truth masks"),
                       ("dilation_predicted", "predicted masks")):
        if key not in r:
            continue
        c = r[key]
        lines += ["", f"3. dilation for precision, {title} ({c['original']['precision']['n']} images)",
                  f"   {'cutoff':<10}{'precision':>18}{'recall':>10}"]
        for k, v in c.items():
            lines.append(f"   {k:<10}{v['precision']['mean']:>10.3f} ± {v['precision']['std']:.3f}"
                         f"{v['recall']['mean']:>10.3f}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", help="synthetic dataset (default: synthesize one)")
    ap.add_argument("--scans", type=int, default=3)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--masks", help="predicted masks file for the dataset")
    ap.add_argument("--json", help="write the results as JSON here")
    ap.add_argument("--dilation-only", action="store_true",
                    help="only part 3 (no clouds built): the dilation precision curves")
    a = ap.parse_args()
    dataset = a.dataset
    if dataset is None:
        from vinedata.synth import synthesize

        dataset = os.path.join(tempfile.mkdtemp(prefix="eval_clouds_"), "syn.h5")
        synthesize(dataset, a.scans, seed=a.seed, preset=a.preset)
    r = evaluate(dataset, a.masks, variants={} if a.dilation_only else VARIANTS)
    print(report(r))
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
