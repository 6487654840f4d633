"""`vine skeleton show SKELETON [--cloud CLOUD] --out PNG`: a skeleton over its cloud."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_overwrite


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("skeleton", help="skeleton file (.npz/.ply/.json) or skeletons file (.h5, "
                                    "with --scan and --method)")
    p.add_argument("--cloud", help="cloud to draw under it: .npy/.ply/.pcd/.xyz, or a clouds file "
                                   "(.h5; its scan's cane and cordon points)")
    p.add_argument("--scan", help="scan id, for .h5 inputs (default: the first scan)")
    p.add_argument("--method", default="graph", help="method group in a skeletons file (default graph)")
    p.add_argument("--out", required=True, help="PNG to write")
    add_overwrite(p)


def _is_h5(path: str) -> bool:
    return path.lower().endswith((".h5", ".hdf5"))


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vinedata.atomic import check_writable
    from vinedata.errors import VineError

    from skeleton.figures import skeleton_png
    from skeleton.io import load_batch_skeleton, read_cloud, scan_input, skeleton_methods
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
    cloud = None
    if args.cloud:
        if _is_h5(args.cloud):
            from vinedata.clouds.file import cloud_scan_ids

            scan = scan or next(iter(cloud_scan_ids(args.cloud)), None)
            if scan is None:
                raise VineError(f"{args.cloud}: holds no scans")
            cloud = scan_input(args.cloud, scan)
        else:
            cloud = read_cloud(args.cloud)
    skeleton_png(sk, out, cloud=cloud, title=title, overwrite=args.overwrite)
    print(f"{out}: {len(sk.edges)} segments, {sk.n_clusters} clusters"
          + (f" over {len(cloud)} points" if cloud is not None else ""))
    return 0
