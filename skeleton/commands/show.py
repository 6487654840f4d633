"""`vine skeleton show SKELETON [--cloud CLOUD] --out PNG`: a skeleton over its cloud."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, add_overwrite, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("skeleton", help="skeleton file (.npz/.ply/.json) or skeletons file (.h5, "
                                    "with --scan and --method)")
    p.add_argument("--cloud", help="cloud to draw under it: .npy/.ply/.pcd/.xyz, or a clouds file "
                                   "(.h5; its scan's cane and cordon points)")
    p.add_argument("--scan", help="scan id, for .h5 inputs (default: the first scan)")
    p.add_argument("--method", default="graph", help="method group in a skeletons file (default graph)")
    p.add_argument("--out", required=True, help="PNG to write")
    add_overwrite(p)
    add_json(p)


def _is_h5(path: str) -> bool:
    return path.lower().endswith((".h5", ".hdf5"))


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vinedata.atomic import check_writable
    from vinedata.errors import VineError

    from skeleton.figures import skeleton_png
    import numpy as np

    from skeleton.io import load_batch_skeleton, read_cloud, skeleton_methods
    from skeleton.model import Skeleton

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise VineError(f"{out}: the picture must be a .png")
    check_writable(out, args.overwrite)
    scan = args.scan
    if _is_h5(args.skeleton):
        scans = skeleton_methods(args.skeleton)
        if not scans:
            raise VineError(f"{args.skeleton}: holds no scans")
        scan = scan or next(iter(scans))
        sk = load_batch_skeleton(args.skeleton, scan, args.method)
        title = f"{scan} / {args.method}"
    else:
        sk = Skeleton.load(args.skeleton)
        title = Path(args.skeleton).name
    cloud = classes = None
    if args.cloud:
        if _is_h5(args.cloud):
            from vinedata import format as F
            from vinedata.clouds.file import cloud_scan_ids, load_scan_cloud

            scan = scan or next(iter(cloud_scan_ids(args.cloud)), None)
            if scan is None:
                raise VineError(f"{args.cloud}: holds no scans")
            # the skeleton's input (cane and cordon points), drawn in the class palette
            c = load_scan_cloud(args.cloud, scan)
            keep = np.isin(c.classes, (F.CANE, F.CORDON))
            cloud, classes = c.points[keep], c.classes[keep]
        else:
            cloud = read_cloud(args.cloud)
    skeleton_png(sk, out, cloud=cloud, title=title, overwrite=args.overwrite,
                 cloud_classes=classes)
    if args.json:
        from vinedata import format as F

        counts = None if classes is None else {
            F.CLASSES[c]: int(n) for c, n in zip(*np.unique(classes, return_counts=True))}
        print_json({"out": str(out), "skeleton": str(args.skeleton), "scan": scan,
                    "segments": int(len(sk.edges)), "clusters": sk.n_clusters,
                    "length_m": round(sk.length_m, 4),
                    "points": None if cloud is None else int(len(cloud)),
                    "classes": counts})
        return 0
    print(f"{out}: {len(sk.edges)} segments, {sk.n_clusters} clusters"
          + (f" over {len(cloud)} points" if cloud is not None else ""))
    return 0
