"""`vine skeleton evaluate DATASET.h5 CLOUDS.h5 [--masks MASKS.h5] --methods ...`.

Reprojection IoU and cluster count per scan and method (paper §V-A, Fig. 6-7), with
ground-truth precision/recall/F1, radius curve and junction recall where truth exists.
"""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, add_overwrite, add_scans, add_workers, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset file (.h5) with cameras and labels (and truth)")
    p.add_argument("clouds", help="clouds file (.h5) from `vine data clouds`")
    p.add_argument("--masks", default=None,
                   help="predicted masks file (.h5) to compare with instead of the true labels")
    p.add_argument("--methods", default="graph,graph-paper,graph-nocycles,laplacian,adtree",
                   help="comma-separated: graph, graph-paper, graph-nocycles, laplacian, adtree, truth "
                        "(default: all but truth)")
    add_scans(p)
    add_workers(p)
    p.add_argument("--out", default=None,
                   help="folder for evaluation.json, per_scan.csv, per_image.csv, "
                        "comparison.png and overlays/")
    p.add_argument("--overlays", type=int, default=1,
                   help="Fig. 6-style overlay PNGs per scan and method (with --out; default 1)")
    p.add_argument("--poses", choices=("refined", "initial", "truth"), default="refined",
                   help="camera poses to render with: the clouds file's refined poses (the "
                        "paper's setting), the dataset's initial ones, or synthetic true ones")
    p.add_argument("--skeletons", default=None,
                   help="skeletons file (vine skeleton batch): methods stored there are read, "
                        "not run again (graph-nocycles = batch --no-close-cycles)")
    p.add_argument("--canes", action="store_true",
                   help="also score the per-cane model (canes, source vine, spur cut points) "
                        "against the true canes: cane_* columns (synthetic scans)")
    p.add_argument("--means-only", action="store_true", help="print only the mean table")
    add_json(p)
    add_overwrite(p)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vinedata.errors import VineError

    from skeleton.evaluate.runner import evaluate, format_table, parse_methods, write_outputs

    methods = parse_methods(args.methods)
    for path, what in ((args.dataset, "dataset"), (args.clouds, "clouds"), (args.masks, "masks"),
                       (args.skeletons, "skeletons")):
        if path is not None and not Path(path).is_file():
            raise VineError(f"{path}: no such {what} file")
    if args.overlays < 0:
        raise VineError("--overlays must be >= 0")
    if args.out is not None:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise VineError(f"--out {out}: exists and is not a folder")
        if not out.parent.is_dir():
            raise VineError(f"--out {out}: parent folder {out.parent} does not exist")
    # existing outputs in --out are refused there, before the long work
    ev = evaluate(args.dataset, args.clouds, methods, masks_path=args.masks, scans=args.scans,
                  out_dir=args.out, n_overlays=args.overlays if args.out else 0,
                  poses=args.poses, overwrite=args.overwrite, skeletons_path=args.skeletons,
                  workers=args.workers, canes=args.canes)
    written = write_outputs(ev, args.out, overwrite=args.overwrite) if args.out else {}
    if args.json:
        doc = ev.as_dict()
        doc["written"] = written
        if args.means_only:
            doc.pop("images")
            doc.pop("scans")
        print_json(doc)
        return 0
    print(format_table(ev, per_scan=not args.means_only))
    for k, v in written.items():
        print(f"wrote {k}: {v}")
    if ev.overlays:
        print(f"wrote {len(ev.overlays)} overlay PNGs under {Path(args.out) / 'overlays'}")
    return 0
