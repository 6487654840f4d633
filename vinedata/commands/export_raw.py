"""`vine data export-raw DATASET.h5 OUTDIR`: a dataset in the lab's raw layout (the
converter's fixture, with known truth)."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, add_overwrite, add_scans, add_workers, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset file (.h5), e.g. from vine data synth")
    p.add_argument("outdir", help="folder to write (must not exist, or be empty)")
    p.add_argument("--naming", choices=("nested", "flat"), default="nested",
                   help="nested: <scan>/stage1_extraction/000/rectified_camN_images/<idx>.png; "
                        "flat: flat/<scan>_camN_<idx>.png (default nested)")
    p.add_argument("--labels", choices=("coco", "labelme", "colour"), default="coco",
                   help="annotation form written under annotations/ (default coco)")
    p.add_argument("--pruning-key", choices=("vine", "scan"), default="vine",
                   help="pruning.csv keyed by vine id (with scans.csv mapping scans to vines) "
                        "or by scan id (default vine)")
    p.add_argument("--pair-cameras", default=None, metavar="SPEC",
                   help="raw camera numbers of each pair, e.g. 'side=0,1 down=2,3' (default)")
    add_scans(p)
    add_workers(p)
    add_overwrite(p)
    add_json(p)


def run(args: argparse.Namespace) -> int:
    from vinedata.commands.convert import parse_pair_cameras
    from vinedata.parallel import install_interrupt_handlers
    from vinedata.release.export import export_raw

    install_interrupt_handlers()
    out = export_raw(args.dataset, args.outdir, naming=args.naming, labels=args.labels,
                     pruning_key=args.pruning_key,
                     pair_cameras=parse_pair_cameras(args.pair_cameras),
                     overwrite=args.overwrite, scans=args.scans, workers=args.workers)
    n = sum(1 for p in out.rglob("*") if p.is_file())
    if args.json:
        print_json({"out": str(out), "files": n, "naming": args.naming,
                    "labels": args.labels})
    else:
        print(f"{out}: {n} files ({args.naming} naming, {args.labels} labels)")
    return 0
