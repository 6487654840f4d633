"""The per-cane model against truth, per input row, in one run (issue 16).

    .venv/bin/python benchmarks/canes.py [--work DIR] [--preset small] [--scans 12]
        [--seed 4242] [--rows realistic,depth,oracle] [--folds 100] [--workers 2]
        [--steps] [--model JSON] [--json OUT.json]

Rows (what the clouds and skeletons were built from, as in benchmarks/realistic.py):

    realistic   estimated depth + predicted masks (shipped UNet) + measured pole distance
    depth       estimated depth + true labels
    oracle      true depth + true labels (an oracle ablation: the skeleton at its best)

Per row, over every scan: cane instance precision / recall / F1 (a predicted cane
matches a true one when >= 50 % of its length lies within 1 cm of it, one to one),
attribution accuracy (this vine / neighbours) of matched canes, median length error
against the observed and against the full true length, median diameter error, and the
median cut-point error of the spur rule (2 nodes) and of the "30 + 10" balanced rule with
each vine's predicted pruning weight (the five-feature model's mean out-of-split
prediction), its nodes on the thickest canes (`rank="diameter"`) and on the longest
(`rank="length"`, the default), each against the same rule applied to the true canes, and the longest
against the thickest true canes (the pruner's criterion on the truth); the Spearman
rank correlation of measured and true base diameters of the matched canes (median over
scans: whether the diameters can rank canes at all); the median error of attached canes'
base positions and of their surface offsets (`Cane.base_offset_m`); seconds per scan of the cane model
on top of the skeleton. A second table: junction precision / recall (3 cm) against the
observed true skeleton's junctions, of the skeleton graph's junctions (every crossing and
contact of canes among them) and of the cane model's branchings (`VineCanes.branchings`:
trunk top, cane bases, lateral bases), pooled over the scans. A third: what the median
length error is made of — the matched canes by kind (attached to the cordon, laterals on a
parent cane, fragments with neither), each kind's median length error, the signed median
(negative: canes measured short) — and the branchings' recall by kind of true junction
(`skeleton.canes.truth.junction_kinds`), with the number of true junctions of each kind.
Every table above scores against the part of the truth the row's own cloud shows; a fourth
scores cane P / R / F1, length error and branchings against the part the cameras see
(`skeleton.evaluate.visible`: true poses and depth), the same truth for every row, where
canes the row's depth or masks lose count as missed.

Vigor: the five-feature model against the same five plus an attributed-cane feature
(`skeleton.canes.vigor.pruned_cane_volume_m3`: Σ π r² L over this vine's canes beyond the
spur rule's cuts; `pruned_cane_length_m`: Σ L of the same wood) on the same `--folds`
random 70/30 splits: mean test R² of each, the per-split difference (mean ± std) and the
pooled R². Beside it, as oracle ablations, the
same feature computed from the true canes: all of this vine's wood, and only the parts the
cloud shows (what a perfect cane model could measure) — the feature's ceiling.

`--steps` adds, per row, the cane scores with each of the model's tracing steps
(`adopt_fragments`, `duplicate_tracks`, `stubs`, fragments chained, hidden bases
(`root_fragments`)) on and off, on the same skeletons.

`--model '{"max_diameter_m": 0.03}'` scores a `CaneModel` with those parameters instead of its
defaults (every row and `--steps`; the parameters go into the JSON).

Files: `--work DIR` holds (or receives) synth.h5, masks.h5, clouds_<row>.h5 and
skeletons_<row>.h5; files already there are reused (benchmarks/realistic.py --keep DIR
writes the same names).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from realistic import ROWS as REALISTIC_ROWS  # noqa: E402  (one home for rows and inputs)
from realistic import dataset_and_masks, parse_rows, row_files  # noqa: E402
from vinedata import format as F  # noqa: E402

# the rows of benchmarks/realistic.py this issue reports (oracle: an ablation, labelled so)
ROWS = {r: REALISTIC_ROWS[r] for r in ("realistic", "depth", "oracle")}


def run_row(work: Path, row: str, folds: int, seed: int, workers: int,
            model_params: dict | None = None) -> dict:
    from skeleton.canes import BalancedRule, CaneModel, SpurRule
    from skeleton.canes.decompose import model_inputs
    from skeleton.canes.truth import (rule_metrics, score_canes, summarize_cane_metrics, true_canes,
                                      truth_metrics)
    from skeleton.canes.vigor import own_cane_volume_m3, pruned_cane_length_m, pruned_cane_volume_m3
    from skeleton.evaluate.truth import (graph_junctions, junction_matches, true_junctions,
                                         truth_to_skeleton)
    from skeleton.evaluate.visible import truth_views, visible_edges
    from skeleton.io import load_batch_skeleton
    from skeleton.vigor.features import feature_table
    from skeleton.vigor.model import evaluate_splits
    from vinedata.clouds.file import load_scan_cloud
    from vinedata.store import VineFile

    spec = ROWS[row]
    dataset, clouds, skels = work / "synth.h5", work / f"clouds_{row}.h5", work / f"skeletons_{row}.h5"
    table = feature_table(dataset, clouds, skels, work / "masks.h5" if spec["masks"] else None,
                          "graph", workers=workers, pole=spec["pole"])
    y = table.y
    pred = evaluate_splits(table.X, y, folds, 0.3, seed).oof_mean if folds else np.full(len(y), np.nan)
    predicted = dict(zip(table.scan_ids, pred))
    model = CaneModel(**(model_params or {}))
    spur, balanced, by_length = SpurRule(), BalancedRule(rank="diameter"), BalancedRule(rank="length")
    spur_rows, bal_rows, len_rows, cross_rows, aligned_rows, feat = [], [], [], [], [], {}
    visible_rows = []
    graph_counts = []
    with VineFile(dataset) as vf:
        for sid in table.scan_ids:
            truth = vf.scan(sid).truth_skeleton()
            pts, cls, views = model_inputs(load_scan_cloud(clouds, sid))
            sk = load_batch_skeleton(skels, sid, "graph")
            s, vc = score_canes(sk, pts, cls, truth, model, spur, scan_id=sid, views=views)
            # the skeleton graph's own junctions against the same true ones
            gj = graph_junctions(sk)
            tsk = truth_to_skeleton(truth)
            tj = true_junctions(tsk, pts)
            n_gp, n_gt = junction_matches(gj, tj)
            graph_counts.append((n_gp, len(gj), n_gt, len(tj)))
            spur_rows.append({"scan": sid, **s})
            aligned_rows.append(aligned_cane_metrics(sk, vc, pts, truth, model.internode_m, spur))
            tv = truth_views(vf.scan(sid))
            if tv is not None:  # against what the cameras see (the same truth for every row)
                visible_rows.append(truth_metrics(vc, truth, visible_edges(tsk, tv),
                                                  model.internode_m, spur))
            feat[sid] = (pruned_cane_volume_m3(vc), own_cane_volume_m3(vc),
                         *true_cane_feature(truth, pts, model.internode_m, spur),
                         pruned_cane_length_m(vc))
            if np.isfinite(predicted[sid]):
                # the same cane model under the balanced rule's variants (traced once)
                pw = max(float(predicted[sid]), 0.0)
                tc, seen = true_canes(truth, model.internode_m, pts)
                bal_rows.append(rule_metrics(vc, tc, seen, balanced, pw))
                len_rows.append(rule_metrics(vc, tc, seen, by_length, pw))
                cross_rows.append(rule_metrics(vc, tc, seen, by_length, pw, truth_rule=balanced))
    g = np.sum(graph_counts, axis=0) if graph_counts else np.zeros(4)
    out = {"row": row, "scans": len(spur_rows), "model_params": dict(model_params or {}),
           "graph_junction_precision": g[0] / g[1] if g[1] else float("nan"),
           "graph_junction_recall": g[2] / g[3] if g[3] else float("nan"),
           "graph_junctions": int(g[1]),
           "canes": summarize_cane_metrics(spur_rows),
           "canes_aligned": summarize_cane_metrics(aligned_rows),
           "canes_visible": summarize_cane_metrics(visible_rows),
           "seconds_per_scan": float(np.mean([r["seconds"] for r in spur_rows])),
           "seconds_per_scan_max": float(np.max([r["seconds"] for r in spur_rows])),
           "balanced_median_cut_error_m": summarize_cane_metrics(bal_rows).get("median_cut_error_m")
           if bal_rows else None,
           "balanced_length_median_cut_error_m":
           summarize_cane_metrics(len_rows).get("median_cut_error_m") if len_rows else None,
           "balanced_length_vs_thickest_median_cut_error_m":
           summarize_cane_metrics(cross_rows).get("median_cut_error_m") if cross_rows else None,
           "per_scan": spur_rows}
    if folds:
        f2 = np.array([feat[s] for s in table.scan_ids])
        x6 = np.column_stack([table.X, f2[:, 0]])
        x6w = np.column_stack([table.X, f2[:, 1]])
        x6t = np.column_stack([table.X, f2[:, 2]])
        x6s = np.column_stack([table.X, f2[:, 3]])
        x6l = np.column_stack([table.X, f2[:, 4]])
        sc = evaluate_splits({"five": table.X, "five + attributed canes": x6,
                              "five + attributed canes (whole)": x6w,
                              "attributed canes alone": x6[:, -1:],
                              "attributed canes (whole) alone": x6w[:, -1:],
                              "cane voxels alone": table.X[:, :1],
                              LENGTH: x6l, "attributed cane length alone": x6l[:, -1:],
                              TRUE_ALL: x6t, TRUE_SEEN: x6s,
                              "true canes, seen parts alone (oracle)": x6s[:, -1:]},
                             y, folds, 0.3, seed)
        out["vigor"] = {k: v.summary() for k, v in sc.items()}
        for name, key in (("five + attributed canes", "r2_gain"),
                          ("five + attributed canes (whole)", "r2_gain_whole"),
                          (LENGTH, "r2_gain_length"),
                          (TRUE_ALL, "r2_gain_true_all"), (TRUE_SEEN, "r2_gain_true_seen")):
            d = sc[name].r2 - sc["five"].r2
            out["vigor"][f"{key}_mean"] = float(d.mean())
            out["vigor"][f"{key}_std"] = float(d.std())
            out["vigor"][f"{key}_splits_positive"] = float(np.mean(d > 0))
    return out


def aligned_cane_metrics(sk, vc, points: np.ndarray, truth: dict, internode_m: float, rule) -> dict:
    """The cane metrics with the scan's registration offset taken out (an oracle alignment,
    a diagnostic): the canes and the cloud moved by the rigid motion that best lays the
    skeleton on the observed truth (`skeleton.evaluate.truth.rigid_offset`)."""
    from dataclasses import replace

    from skeleton.canes.truth import cane_metrics, true_canes
    from skeleton.evaluate.samples import observed, sample_skeleton
    from skeleton.evaluate.truth import apply_rigid, rigid_offset, truth_to_skeleton

    seen_truth = observed(truth_to_skeleton(truth), points)
    G = rigid_offset(sample_skeleton(sk)[0], sample_skeleton(seen_truth)[0])
    moved = replace(vc, canes=[replace(c, polyline=apply_rigid(G, c.polyline)) for c in vc.canes],
                    cuts=[replace(c, position=apply_rigid(G, c.position[None])[0]) for c in vc.cuts])
    tc, seen = true_canes(truth, internode_m, apply_rigid(G, points))
    return cane_metrics(moved, rule.apply(tc), seen).as_dict()


# the feature's ceiling: the same feature from the true canes (oracle ablations), every true
# cane of this vine, and only the parts the cloud shows (what a perfect cane model could see)
LENGTH = "five + attributed cane length"
TRUE_ALL = "five + true canes (oracle: all wood)"
TRUE_SEEN = "five + true canes, seen parts (oracle)"


def true_cane_feature(truth: dict, points: np.ndarray, internode_m: float, rule) -> tuple[float, float]:
    """`pruned_cane_volume_m3` of the true canes under `rule`: all of their wood, and only
    the segments the cloud shows (an unseen segment's radius set to 0)."""
    from dataclasses import replace

    from skeleton.canes.truth import true_canes
    from skeleton.canes.vigor import pruned_cane_volume_m3
    from skeleton.evaluate.samples import observed_edges
    from skeleton.evaluate.truth import truth_to_skeleton

    tc = rule.apply(true_canes(truth, internode_m)[0])
    seen = observed_edges(truth_to_skeleton(truth), points)
    shown = replace(tc, canes=[replace(c, radius=c.radius * seen[c.edges]) for c in tc.canes])
    return pruned_cane_volume_m3(tc), pruned_cane_volume_m3(shown)


# the cane model's tracing steps, each on and off (docs/canes.md): those of 2026-12-22, then
# those of 2026-12-24; the values turned on are the defaults
_NEW_OFF = {"chain_m": 0.0, "hidden_base_m": 0.0}
_OFF = {"adopt_m": 0.0, "dup_share": 1.0, "stub_m": 0.0, **_NEW_OFF}
STEP_VARIANTS = {"none": _OFF,
                 "adopt_fragments": {**_OFF, "adopt_m": 0.10},
                 "duplicate_tracks": {**_OFF, "dup_share": 0.3},
                 "stubs": {**_OFF, "stub_m": 0.2},
                 "adopt_fragments + duplicate_tracks": {**_NEW_OFF, "stub_m": 0.0},
                 "the three of 2026-12-22": _NEW_OFF,
                 "+ fragments chained": {"hidden_base_m": 0.0},
                 "+ hidden bases": {"chain_m": 0.0},
                 "all (the default)": {}}


def step_ablation(work: Path, row: str, model_params: dict | None = None) -> dict:
    """Cane instance scores of the model with each tracing step on and off, on one row."""
    from skeleton.canes import CaneModel
    from skeleton.canes.decompose import model_inputs
    from skeleton.canes.truth import score_canes, summarize_cane_metrics
    from skeleton.io import load_batch_skeleton
    from vinedata.clouds.file import cloud_scan_ids, load_scan_cloud
    from vinedata.store import VineFile

    clouds, skels = work / f"clouds_{row}.h5", work / f"skeletons_{row}.h5"
    inputs = []
    with VineFile(work / "synth.h5") as vf:
        for sid in cloud_scan_ids(clouds):
            pts, cls, views = model_inputs(load_scan_cloud(clouds, sid))
            inputs.append((sid, load_batch_skeleton(skels, sid, "graph"), pts, cls,
                           vf.scan(sid).truth_skeleton(), views))
    return {name: summarize_cane_metrics([
        score_canes(sk, pts, cls, truth, CaneModel(**{**(model_params or {}), **kw}), scan_id=sid,
                    views=views)[0]
        for sid, sk, pts, cls, truth, views in inputs]) for name, kw in STEP_VARIANTS.items()}


def parse_model(ap: argparse.ArgumentParser, text: str) -> dict:
    """`--model`'s JSON object of `CaneModel` parameters, checked by building the model."""
    import json

    from skeleton.canes import CaneModel
    from vinedata.errors import VineError

    try:
        params = json.loads(text)
    except json.JSONDecodeError as e:
        ap.error(f"--model is not JSON ({e})")
    if not isinstance(params, dict):
        ap.error(f"--model must be a JSON object of CaneModel parameters, got {text!r}")
    try:
        CaneModel(**params)  # an unknown name (TypeError) or a value out of range (VineError)
    except (TypeError, VineError) as e:
        ap.error(f"--model: {e}")
    return params


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", help="folder of the input files (made when missing)")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--scans", type=int, default=12)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--folds", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", action="store_true",
                    help="also score the cane model with each tracing step on and off")
    ap.add_argument("--model", default="{}",
                    help="JSON of CaneModel parameters scored instead of its defaults, e.g. "
                         "'{\"max_diameter_m\": 0.03}'")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    rows = parse_rows(ap, a.rows, ROWS)
    model_params = parse_model(ap, a.model)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.work) if a.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        dataset, masks = dataset_and_masks(work, rows, None, None, a.scans, a.seed, a.preset,
                                           a.workers, reuse=True)
        for r in rows:
            row_files(r, ROWS[r], dataset, masks, work, a.workers, reuse=True)
        print(f"inputs ready in {time.perf_counter() - t0:.0f} s ({work})", file=sys.stderr)
        res = {r: run_row(work, r, a.folds, a.seed, a.workers, model_params) for r in rows}
        if a.steps:
            for r in rows:
                res[r]["steps"] = step_ablation(work, r, model_params)
    head = ("| row | scans | cane P | cane R | cane F1 | cane F1 aligned* | attribution | length err (seen) | "
            "length err (full) | length err (attached) | diameter err mm | spur cut err cm | cut recall | "
            "balanced cut err cm (thickest / longest / longest vs thickest on the truth) | diameter rank ρ | "
            "base err mm | surface offset err mm | s/scan | vigor R² five | five + canes | gain (mean ± std) | "
            "canes alone | + canes (whole): gain | whole alone | cane voxels alone |")
    if model_params:
        print("cane model: CaneModel(" + ", ".join(f"{k}={v!r}" for k, v in model_params.items())
              + ")\n")
    print(head)
    print("|" + " --- |" * (head.count("|") - 1))
    for r, v in res.items():
        c, g = v["canes"], v.get("vigor")
        bal, bal_len = v["balanced_median_cut_error_m"], v["balanced_length_median_cut_error_m"]
        bal_x = v["balanced_length_vs_thickest_median_cut_error_m"]
        label = r + (" (oracle ablation)" if r == "oracle" else "")
        print(f"| {label} | {v['scans']} | {c['precision']:.3f} | {c['recall']:.3f} | {c['f1']:.3f} | "
              f"{v['canes_aligned']['f1']:.3f} | "
              f"{c['attribution_accuracy']:.3f} | {c['median_length_error']:.1%} | "
              f"{c['median_length_error_full']:.1%} | {c['median_length_error_attached']:.1%} | "
              f"{c['median_diameter_error_mm']:.2f} | "
              f"{c['median_cut_error_m'] * 100:.1f} | {c['cut_recall']:.2f} | "
              f"{'-' if bal is None else f'{bal * 100:.1f} / {bal_len * 100:.1f} / {bal_x * 100:.1f}'} | "
              f"{c['base_diameter_rank_corr']:.2f} | {c['median_base_error_mm']:.1f} | "
              f"{c['median_base_offset_error_mm']:.1f} | {v['seconds_per_scan']:.2f} | "
              + (f"{g['five']['r2_mean']:.3f} | {g['five + attributed canes']['r2_mean']:.3f} | "
                 f"{g['r2_gain_mean']:+.3f} ± {g['r2_gain_std']:.3f} | "
                 f"{g['attributed canes alone']['r2_mean']:.3f} | "
                 f"{g['r2_gain_whole_mean']:+.3f} ± {g['r2_gain_whole_std']:.3f} | "
                 f"{g['attributed canes (whole) alone']['r2_mean']:.3f} | "
                 f"{g['cane voxels alone']['r2_mean']:.3f} |" if g else "- | - | - | - | - | - | - |"))
    print("\n* oracle alignment, a diagnostic: the canes and the cloud moved by the rigid motion "
          "that best lays the scan's skeleton on the truth (the stored poses' calibration error; "
          "docs/evaluation.md)")
    print("\n| row | true junctions | skeleton junctions | skeleton junction P | R | "
          "cane-model branchings | branching P | R |")
    print("|" + " --- |" * 8)
    for r, v in res.items():
        c = v["canes"]
        print(f"| {r}{' (oracle ablation)' if r == 'oracle' else ''} | {c['n_true_junctions']} | "
              f"{v['graph_junctions']} | {v['graph_junction_precision']:.3f} | "
              f"{v['graph_junction_recall']:.3f} | {c['n_branchings']} | "
              f"{c['junction_precision']:.3f} | {c['junction_recall']:.3f} |")
    if any(v["canes_visible"] for v in res.values()):
        print("\n| row | against the truth the cameras see†: cane P | R | F1 | length err (seen) | "
              "branchings P | R |")
        print("|" + " --- |" * 7)
        for r, v in res.items():
            if c := v["canes_visible"]:
                print(f"| {r}{' (oracle ablation)' if r == 'oracle' else ''} | "
                      f"{c['precision']:.3f} | {c['recall']:.3f} | {c['f1']:.3f} | "
                      f"{c['median_length_error']:.1%} | {c['junction_precision']:.3f} | "
                      f"{c['junction_recall']:.3f} |")
        print("\n† the true canes and junctions on the edges some image sees "
              "(skeleton.evaluate.visible, true poses and depth): the same truth for every row; "
              "the tables above take the part of the truth each row's own cloud shows, so canes "
              "its depth or masks lose are not counted as missed there")
    from skeleton.canes.truth import JUNCTION_KINDS

    print("\n| row | matched canes: attached / laterals / fragments | length err: attached | "
          "laterals | fragments | length bias (signed median) | junction recall: cane bases on "
          "the old wood | lateral bases | forks of the old wood |")
    print("|" + " --- |" * 9)
    for r, v in res.items():
        c = v["canes"]
        jr = " | ".join(f"{c[f'junction_recall_{k}']:.3f} ({c[f'n_true_junctions_{k}']})"
                        for k in JUNCTION_KINDS)
        print(f"| {r}{' (oracle ablation)' if r == 'oracle' else ''} | "
              f"{c['n_matched_attached']} / {c['n_matched_lateral']} / {c['n_matched_fragment']} | "
              f"{c['median_length_error_attached']:.1%} | {c['median_length_error_lateral']:.1%} | "
              f"{c['median_length_error_fragment']:.1%} | {c['median_length_bias']:+.1%} | {jr} |")
    if any(v.get("vigor") for v in res.values()):
        print("\n| row | vigor R² five | + attributed cane length: gain | length alone | "
              "+ true canes, all wood (oracle): gain | "
              "+ true canes, seen parts (oracle): gain | seen parts alone |")
        print("|" + " --- |" * 7)
        for r, v in res.items():
            if g := v.get("vigor"):
                print(f"| {r} | {g['five']['r2_mean']:.3f} | "
                      f"{g['r2_gain_length_mean']:+.3f} ± {g['r2_gain_length_std']:.3f} | "
                      f"{g['attributed cane length alone']['r2_mean']:.3f} | "
                      f"{g['r2_gain_true_all_mean']:+.3f} ± {g['r2_gain_true_all_std']:.3f} | "
                      f"{g['r2_gain_true_seen_mean']:+.3f} ± {g['r2_gain_true_seen_std']:.3f} | "
                      f"{g['true canes, seen parts alone (oracle)']['r2_mean']:.3f} |")
    if a.steps:
        print("\n| row | tracing steps | cane P | cane R | cane F1 | length err (seen) | "
              "length err (attached) | cut recall | branching R |")
        print("|" + " --- |" * 9)
        for r, v in res.items():
            for name, c in v["steps"].items():
                print(f"| {r} | {name} | {c['precision']:.3f} | {c['recall']:.3f} | {c['f1']:.3f} | "
                      f"{c['median_length_error']:.1%} | {c['median_length_error_attached']:.1%} | "
                      f"{c['cut_recall']:.3f} | {c['junction_recall']:.3f} |")
    if a.json:
        Path(a.json).write_text(F.encode_json(res, strict=True, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
