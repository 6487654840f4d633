"""`vine data convert RAWDIR OUT.h5`: the lab's raw layout into a v1 dataset file."""

from __future__ import annotations

import argparse
import sys

from vinedata.cli_util import (add_json, add_overwrite, add_scans, add_scheduler, add_workers,
                               print_json)
from vinedata.errors import VineError


def parse_pair_cameras(spec: str | None) -> dict[str, tuple[int, int]] | None:
    """'side=0,1 down=2,3' -> {"side": (0, 1), "down": (2, 3)}."""
    if not spec:
        return None
    from vinedata.format import PAIRS

    out = {}
    for item in spec.replace(";", " ").split():
        try:
            pair, cams = item.split("=")
            left, right = (int(c) for c in cams.split(","))
        except ValueError:
            raise VineError(f"--pair-cameras {spec!r}: expected e.g. 'side=0,1 down=2,3'") from None
        if pair not in PAIRS:
            raise VineError(f"--pair-cameras: unknown pair {pair!r} ({', '.join(PAIRS)})")
        out[pair] = (left, right)
    return out


def _mapping(spec: str | None, what: str) -> dict[str, str]:
    out = {}
    for item in (spec or "").split(","):
        if item.strip():
            if "=" not in item:
                raise VineError(f"{what} item {item!r}: expected KEY=VALUE")
            k, v = item.split("=", 1)
            out[k.strip()] = v.strip()
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("raw", help="raw-data folder (nested or flat naming)")
    p.add_argument("out", help="dataset file to write (.h5)")
    p.add_argument("--labels", nargs="+", default=None, metavar="FILE",
                   help="annotation files or folders: COCO JSON, labelme JSONs, colour table "
                        ".txt with its mask PNGs (default: RAWDIR/annotations if present)")
    p.add_argument("--label-map", default=None, metavar="NAME=CLASS,...",
                   help="extra label names, e.g. 'Shoot=cane,Wire=background' (vine=cane and "
                        "trunk=cordon are built in; case-insensitive)")
    p.add_argument("--pruning", default=None, metavar="CSV",
                   help="pruning-weight table, keyed by scan or vine id (default RAWDIR/pruning.csv)")
    p.add_argument("--scans-table", default=None, metavar="CSV",
                   help="per-scan table (scan, vine, ... columns; other columns become scan "
                        "attributes) (default RAWDIR/scans.csv)")
    p.add_argument("--pruning-columns", default=None, metavar="ROLE=COLUMN,...",
                   help="name the pruning table's columns, roles scan, vine, weight, unit, e.g. "
                        "'vine=Plant No,weight=PW'")
    p.add_argument("--pruning-unit", choices=("kg", "lb", "g"), default=None,
                   help="unit of the weight column (default: from its header, else kg)")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="rig calibration, our YAML/JSON format (docs/real-data.md) "
                        "(default RAWDIR/calibration.yaml if present)")
    g = p.add_argument_group("calibration from options (both pairs alike), instead of a file")
    g.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY")
    g.add_argument("--baseline-m", type=float, default=None)
    g.add_argument("--image-size", default="2448x2048", metavar="WxH")
    g.add_argument("--slider-step-m", type=float, default=0.2,
                   help="spacing of the 7 slider positions (initial poses; ICP refines them)")
    g.add_argument("--camera-height-m", type=float, default=1.2)
    g.add_argument("--standoff-m", type=float, default=1.0,
                   help="distance from the cameras to the vine's row")
    p.add_argument("--pair-cameras", default=None, metavar="SPEC",
                   help="raw camera numbers of each pair (left,right); default 'side=0,1 down=2,3'")
    p.add_argument("--source", default="vine-stereo-144", help="root attribute 'source'")
    p.add_argument("--images", choices=("png", "pixels"), default="png",
                   help="png (default): store each camera PNG's own bytes, checked but not "
                        "decoded (fast conversion, the release's size); pixels: decode to RGB "
                        "with Zstd (3x faster image reads, e.g. for training)")
    add_scans(p)
    add_workers(p)
    add_scheduler(p)
    p.add_argument("--strict", action="store_true",
                   help="stop at the first problem instead of skipping bad scans")
    add_overwrite(p)
    add_json(p)


def run(args: argparse.Namespace) -> int:
    from vinedata.release.calibration import calibration_from_options
    from vinedata.release.convert import convert

    cal = args.calibration
    pair_cameras = parse_pair_cameras(args.pair_cameras)
    if args.intrinsics or args.baseline_m:
        if cal:
            raise VineError("give either --calibration or --intrinsics/--baseline-m, not both")
        if not (args.intrinsics and args.baseline_m):
            raise VineError("--intrinsics and --baseline-m go together")
        try:
            K = tuple(float(v) for v in args.intrinsics.split(","))
            w, h = (int(v) for v in args.image_size.lower().split("x"))
            assert len(K) == 4
        except (ValueError, AssertionError):
            raise VineError("--intrinsics FX,FY,CX,CY and --image-size WxH expected") from None
        cal = calibration_from_options(K, args.baseline_m, w, h, args.slider_step_m,
                                       args.camera_height_m, args.standoff_m, pair_cameras)
    res = convert(args.raw, args.out, labels=args.labels, pruning=args.pruning,
                  scans_table=args.scans_table, calibration=cal, pair_cameras=pair_cameras,
                  label_map=_mapping(args.label_map, "--label-map"),
                  pruning_columns=_mapping(args.pruning_columns, "--pruning-columns"),
                  pruning_unit=args.pruning_unit, source=args.source, workers=args.workers,
                  scans=args.scans, strict=args.strict, overwrite=args.overwrite,
                  images=args.images, scheduler=args.scheduler)
    for p in res.problems:
        sys.stderr.write(f"warning: {p}\n")
    for n in res.notes:
        sys.stderr.write(f"note: {n}\n")
    summary = {"out": str(res.out), "scans": len(res.scans), "scan_ids": res.scans,
               "resumed": len(res.resumed), "failed": res.failed,
               "problems": [str(p) for p in res.problems], "notes": list(res.notes),
               "input_mb": res.input_bytes / 1e6, "calibration": res.has_calibration}
    if args.json:
        print_json(summary)
    else:
        print(f"{res.out}: {len(res.scans)} scan(s) converted"
              + (f" ({len(res.resumed)} resumed from an earlier run)" if res.resumed else "")
              + (f"; {len(res.failed)} skipped: {', '.join(res.failed)}" if res.failed else "")
              + f"; {len(res.problems)} problem(s) reported")
    return 0
