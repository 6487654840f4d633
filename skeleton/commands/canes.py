"""`vine skeleton canes SKELETONS.h5 OUT.h5|OUT.json`: canes, source vine and cut points per scan.

Every selected scan of a skeletons file (`vine skeleton batch`) becomes a per-cane model
(`skeleton.canes`): the cordon and trunk, the canes with their parent, base, tip, length,
diameters, node count and source vine, and the cut points of a pruning rule. Edge classes
come from the labelled points of the clouds file the skeletons were computed from (its
path is recorded in the skeletons file; `--clouds` names another copy, `--no-labels` uses
thickness alone).

A scan the model cannot read (no cordon, a single unbranched cluster, a damaged group)
gets one line on stderr and is left out; the others are still written, and the command
exits 0 when at least one scan was. `--strict` makes the first such scan fail the run
(exit 1, nothing written). `--rule balanced` needs each vine's predicted pruning weight:
`--pruning-weights` reads the JSON of `vine vigor evaluate --json` (each vine's mean
out-of-split prediction), a JSON object scan -> kg, or a CSV with columns scan and
pruning_weight_kg; `--pruning-weight-kg` gives one value for every scan.
"""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, add_overwrite, add_scans, add_workers, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("skeletons", help="skeletons file (output of 'vine skeleton batch')")
    p.add_argument("out", help="canes file to write: .h5 (vine data check reads it) or .json")
    p.add_argument("--method", default="graph", help="skeleton group to read (default graph)")
    lab = p.add_mutually_exclusive_group()
    lab.add_argument("--clouds", help="clouds file with the labelled points (default: the one "
                                      "the skeletons file records)")
    lab.add_argument("--no-labels", action="store_true",
                     help="tell cordon from cane by thickness alone")
    p.add_argument("--rule", choices=("spur", "balanced"), default="spur",
                   help="pruning rule (default spur)")
    p.add_argument("--nodes", type=int, default=2, help="spur: nodes kept per cane (default 2)")
    p.add_argument("--first-pound-nodes", type=int, default=30,
                   help="balanced: nodes for the first pound of prunings (default 30)")
    p.add_argument("--per-pound-nodes", type=int, default=10,
                   help="balanced: nodes per further pound (default 10)")
    p.add_argument("--nodes-per-cane", type=int, default=5,
                   help="balanced: nodes kept on each retained cane (default 5)")
    p.add_argument("--rank", choices=("length", "diameter"), default="length",
                   help="balanced: keep the nodes on the longest canes (default) or the "
                        "thickest")
    pw = p.add_mutually_exclusive_group()
    pw.add_argument("--pruning-weights", metavar="FILE",
                    help="balanced: predicted pruning weight per scan (.json or .csv)")
    pw.add_argument("--pruning-weight-kg", type=float,
                    help="balanced: one predicted pruning weight (kg) for every scan")
    p.add_argument("--internode-m", type=float, default=None,
                   help="internode length for node counts (default 0.10 m, Concord)")
    p.add_argument("--vine-spacing-m", type=float, default=None,
                   help="in-row vine spacing (default 2.44 m: 8 ft)")
    p.add_argument("--figures", metavar="DIR", help="write one PNG per scan there")
    p.add_argument("--strict", action="store_true",
                   help="fail on the first scan the model cannot read")
    add_scans(p)
    add_workers(p)
    add_overwrite(p)
    add_json(p)


def read_pruning_weights(path) -> dict[str, float]:
    """Scan id -> predicted pruning weight (kg) from a vigor report, a JSON object or a CSV."""
    import csv
    import json
    import math
    from pathlib import Path

    from vinedata.errors import VineError

    path = Path(path)
    if not path.is_file():
        raise VineError(f"{path}: no such file")
    text = path.read_text()
    out: dict[str, float] = {}
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
            if isinstance(doc, dict) and "sources" in doc:  # `vine vigor evaluate --json`
                src = doc["sources"]
                doc = (src.get("predicted") or src.get("truth") or next(iter(src.values())))["predicted_kg"]
            out = {str(k): float(v) for k, v in doc.items()}
        else:
            rows = list(csv.DictReader(text.splitlines()))
            col = next((c for c in ("pruning_weight_kg", "predicted_kg") if rows and c in rows[0]), None)
            if not rows or "scan" not in rows[0] or col is None:
                raise ValueError("expected columns scan and pruning_weight_kg")
            out = {r["scan"]: float(r[col]) for r in rows}
    except (ValueError, TypeError, KeyError, AttributeError, StopIteration) as e:
        raise VineError(f"{path}: not a pruning-weight file ({e})") from None
    # a linear model may predict below zero for a weak vine: the rule keeps its first pound's
    # nodes then, so only non-numbers are refused
    bad = [k for k, v in out.items() if not math.isfinite(v)]
    if bad:
        raise VineError(f"{path}: scan {bad[0]}: pruning weight {out[bad[0]]!r} is not a number")
    return out


def scan_job(job):
    """The cane model of one scan (runs in a worker process): (scan, model or None, error)."""
    from vinedata.errors import VineError

    from skeleton.canes import CaneModel, make_rule
    from skeleton.io import load_batch_skeleton

    skeletons, sid, method, clouds, model_params, rule_name, rule_params, pw, want_points = job
    try:
        import time

        sk = load_batch_skeleton(skeletons, sid, method)
        pts = cls = views = None
        if clouds is not None:
            from vinedata.clouds.file import load_scan_cloud

            from skeleton.canes.decompose import model_inputs

            pts, cls, views = model_inputs(load_scan_cloud(clouds, sid))
        t0 = time.perf_counter()
        vc = CaneModel(**model_params).run(sk, pts, cls, scan_id=sid, views=views)
        vc = make_rule(rule_name, **rule_params).apply(vc, pw)
        # the points travel back to the main process only to be drawn
        return sid, vc, None, time.perf_counter() - t0, pts if want_points else None
    except VineError as e:
        return sid, None, str(e), 0.0, None


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    import numpy as np

    from vinedata import format as F
    from vinedata.atomic import check_outputs, sha256_file
    from vinedata.errors import VineError
    from vinedata.parallel import check_workers, map_jobs
    from vinedata.progress import progress
    from vinedata.scans import select_scans
    from vinedata.store import atomic_h5, write_root_attrs

    from skeleton.canes import CaneModel, make_rule
    from skeleton.canes.figures import plot_canes
    from skeleton.canes.io import canes_document, write_canes_json, write_scan_canes
    from skeleton.io import open_skeletons, skeleton_methods

    skeletons, out = Path(args.skeletons), Path(args.out)
    check_workers(args.workers)
    if out.suffix.lower() not in (".h5", ".hdf5", ".json"):
        raise VineError(f"{out}: the output must end in .h5 or .json")
    if out.resolve() == skeletons.resolve():
        raise VineError(f"{out}: the output would replace the skeletons file")
    model_params = {k: v for k, v in (("internode_m", args.internode_m),
                                      ("vine_spacing_m", args.vine_spacing_m)) if v is not None}
    CaneModel(**model_params)  # out-of-range values fail before any work
    if args.rule == "spur":
        rule_params = {"nodes": args.nodes}
    else:
        rule_params = {"first_pound_nodes": args.first_pound_nodes,
                       "per_pound_nodes": args.per_pound_nodes,
                       "nodes_per_cane": args.nodes_per_cane, "rank": args.rank}
        if args.pruning_weights is None and args.pruning_weight_kg is None:
            raise VineError("--rule balanced needs --pruning-weights FILE or --pruning-weight-kg X "
                            "(the vine's predicted pruning weight)")
    make_rule(args.rule, **rule_params)
    weights = read_pruning_weights(args.pruning_weights) if args.pruning_weights else {}
    with open_skeletons(skeletons) as f:
        # skeletons files of the older layout named their clouds file where the dataset is now
        legacy = F.A_CLOUDS_SHA256 not in f.attrs
        recorded = str(f.attrs.get(F.A_DATASET if legacy else F.A_CLOUDS, ""))
    methods = skeleton_methods(skeletons)
    ids = select_scans(sorted(methods), args.scans, where=str(skeletons))
    clouds = None
    if not args.no_labels:
        clouds = args.clouds or recorded or None
        if clouds is not None and not Path(clouds).is_file():
            if args.clouds:
                raise VineError(f"{clouds}: no such clouds file")
            sys.stderr.write(f"vine skeleton canes: note: the recorded clouds file {clouds} is not "
                             "there; classes from thickness alone (--clouds names it)\n")
            clouds = None
    if args.clouds and clouds is not None:
        # another dataset's clouds file shares its scan ids: its labels would be the wrong vine's
        from vinedata.provenance import check_derived_of, recorded_dataset

        _, dataset, digest = recorded_dataset(skeletons)
        if digest:
            check_derived_of(clouds, dataset, dataset_sha256=digest)
    fig_dir = Path(args.figures) if args.figures else None
    outputs = [out] + ([fig_dir / f"{sid}_canes.png" for sid in ids] if fig_dir else [])
    check_outputs(outputs, args.overwrite)
    failed: dict[str, str] = {}
    jobs = []
    for sid in ids:
        if args.method not in methods[sid]:
            failed[sid] = (f"no skeleton of method {args.method!r} "
                           f"(has {', '.join(methods[sid]) or 'none'})")
            continue
        pw = args.pruning_weight_kg if args.pruning_weight_kg is not None else weights.get(sid)
        if args.rule == "balanced" and pw is None:
            failed[sid] = f"no predicted pruning weight in {args.pruning_weights}"
            continue
        jobs.append((str(skeletons), sid, args.method, clouds, model_params, args.rule,
                     rule_params, pw, fig_dir is not None))
    models, seconds = [], []
    if fig_dir:
        fig_dir.mkdir(parents=True, exist_ok=True)
    for sid, vc, err, sec, pts in progress(map_jobs(scan_job, jobs, args.workers),
                                           total=len(jobs), desc="canes", unit="scan"):
        if err is not None:
            failed[sid] = err
            continue
        models.append(vc)
        seconds.append(sec)
        if fig_dir:
            plot_canes(vc, fig_dir / f"{sid}_canes.png", pts, overwrite=args.overwrite)
    for sid in ids:
        if sid in failed:
            sys.stderr.write(f"vine skeleton canes: scan {sid}: {failed[sid]}\n")
    if failed and args.strict:
        raise VineError(f"{len(failed)} scan(s) failed (--strict): nothing written")
    if not models:
        raise VineError(f"{skeletons}: no scan gave a cane model")
    models.sort(key=lambda m: m.scan_id)
    if out.suffix.lower() == ".json":
        write_canes_json(out, canes_document(models, str(skeletons), args.method, failed),
                         overwrite=args.overwrite)
    else:
        with open_skeletons(skeletons) as f:
            source = str(f.attrs.get(F.A_SOURCE, ""))
            dataset = str(f.attrs.get(F.A_DATASET, ""))
            dataset_sha256 = str(f.attrs.get(F.A_DATASET_SHA256, ""))
        with atomic_h5(out, overwrite=args.overwrite) as f:
            write_root_attrs(f, source=source, created_by="vine skeleton canes",
                             params={"method": args.method, "model": CaneModel(**model_params).get_params(),
                                     "rule": make_rule(args.rule, **rule_params).get_params(),
                                     "clouds": clouds, "scans": [m.scan_id for m in models]},
                             extra={F.A_KIND: F.KIND_CANES, F.A_DATASET: dataset,
                                    F.A_DATASET_SHA256: dataset_sha256,
                                    F.A_SKELETONS: str(skeletons),
                                    F.A_SKELETONS_SHA256: sha256_file(skeletons),
                                    F.A_METHOD: args.method,
                                    F.A_FAILED: F.encode_json(failed, strict=True)})
            for vc in models:
                write_scan_canes(f, vc)
    summary = {"out": str(out), "rule": args.rule, "scans": [m.summary() for m in models],
               "failed": failed, "seconds_per_scan": float(np.mean(seconds)) if seconds else None}
    if args.json:
        print_json({**summary, "models": [m.as_dict() for m in models]}
                   if len(models) == 1 else summary)
        return 0
    for s in summary["scans"]:
        print(f"  {s['scan']}: {s['own_canes']} canes of this vine ({s['laterals']} laterals, "
              f"{s['fragments']} fragments), {s['neighbour_canes']} of neighbours; "
              f"{s['cuts']} cuts, {s['kept_nodes']} nodes kept")
    print(f"{out}: {len(models)} scans, rule {args.rule}"
          + (f", {len(failed)} failed" if failed else "")
          + f", {summary['seconds_per_scan']:.2f} s per scan")
    return 0
