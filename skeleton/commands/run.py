"""`vine skeleton run CLOUD OUT [--method ...]`: one point cloud file to one skeleton file."""

from __future__ import annotations

import argparse
import sys

from vinedata.cli_util import add_json, add_overwrite, print_json

from skeleton.commands._common import add_method_args


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("cloud", help="point cloud in metres: .npy (N, 3) or a file open3d reads (.ply, .pcd, .xyz)")
    p.add_argument("out", help="skeleton file to write: .npz (canonical), .ply or .json")
    add_method_args(p)
    add_overwrite(p)
    add_json(p)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import numpy as np

    from vinedata.atomic import check_writable
    from vinedata.errors import VineError

    from skeleton.io import read_cloud
    from skeleton.commands._common import collected_warnings, make_method, method_params, warning_lines

    out = Path(args.out)
    if out.suffix.lower() not in (".npz", ".ply", ".json"):
        raise VineError(f"{out}: skeleton output must end in .npz, .ply or .json")
    check_writable(out, args.overwrite)
    params = method_params(args)
    method = make_method(args.method, params)
    pts = read_cloud(args.cloud)
    if len(pts) == 0:
        raise VineError(f"{args.cloud}: the cloud has no points")
    finite = np.isfinite(pts).all(axis=1)
    if not finite.any():
        raise VineError(f"{args.cloud}: no point has finite coordinates")
    if np.ptp(pts[finite], axis=0).max() == 0:
        raise VineError(f"{args.cloud}: all {int(finite.sum())} points are the same point: "
                        "no shape to skeletonize")
    t0 = time.perf_counter()
    with collected_warnings() as caught:
        sk = method.run(pts)
    seconds = time.perf_counter() - t0
    warns = warning_lines(caught)
    if len(sk.edges) == 0:
        # one line with the reason (and the scale hint, where that is the cause); no file
        raise VineError(f"{args.cloud}: " + "; ".join(reversed(warns or ["no skeleton"])))
    for w in warns:
        sys.stderr.write(f"vine skeleton run: warning: {w}\n")
    sk.save(out, overwrite=args.overwrite)
    summary = {"cloud": str(args.cloud), "out": str(out), "method": args.method,
               "points": int(len(pts)), "nodes": int(len(sk.nodes)), "segments": int(len(sk.edges)),
               "clusters": sk.n_clusters, "length_m": round(sk.length_m, 4),
               "median_radius_mm": round(float(np.median(sk.radius)) * 1e3, 3) if len(sk.radius) else None,
               "seconds": round(seconds, 3), "warnings": warns}
    if args.json:
        print_json(summary)
    else:
        mr = summary["median_radius_mm"]
        print(f"{out}: {summary['segments']} segments, {summary['clusters']} clusters, "
              f"{summary['length_m']:.2f} m, median radius "
              f"{'-' if mr is None else f'{mr:.1f} mm'} from {summary['points']} points "
              f"in {seconds:.2f} s ({args.method})")
    return 0
