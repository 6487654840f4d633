"""`vine data show FILE --scan ID --out DIR`: PNG figures of one scan."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, add_overwrite, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="dataset file (.h5)")
    p.add_argument("--scan", default=None, help="scan id (default: the first)")
    p.add_argument("--out", required=True,
                   help="folder for the PNGs (created); existing figures of the scan are "
                        "refused unless --overwrite")
    p.add_argument("--position", type=int, default=3, help="slider position shown large (0-6)")
    add_overwrite(p)
    add_json(p)


def run(args: argparse.Namespace) -> int:
    from vinedata import format as F
    from vinedata.errors import VineError
    from vinedata.figures import scan_figures
    from vinedata.store import VineFile

    scan = args.scan
    if scan is None:
        ids = VineFile(args.file, kind=F.KIND_DATASET).scan_ids
        if not ids:
            raise VineError(f"{args.file}: no scans")
        scan = ids[0]
    paths = scan_figures(args.file, scan, args.out, position=args.position,
                         overwrite=args.overwrite)
    if args.json:
        print_json({"scan": scan, "figures": [str(p) for p in paths]})
    else:
        for p in paths:
            print(p)
    return 0
