"""`vine data clouds DATASET.h5 OUT.h5 [--masks MASKS.h5] ...`: fused, class-labelled clouds."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_dask, add_json, add_overwrite, add_scans, add_workers, print_json
from vinedata.clouds.params import DISPARITY_SOURCES, LABEL_SOURCES, CloudParams

PLY_SUBSETS = ("all", "cane", "cordon")
# every default below is CloudParams' (one home; `cloud_params` maps the options back)
D = CloudParams()


def _nonneg_float(s: str) -> float:
    v = float(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s}")
    return v


def _count_and_number(s: str) -> tuple[int, float]:
    """"K,X": a count >= 0 and a positive number (an outlier test's two parameters)."""
    parts = s.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        k, x = int(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COUNT,NUMBER (e.g. 20,2.0), got {s!r}")
    if k < 0 or not x > 0:
        raise argparse.ArgumentTypeError(f"the count must be >= 0 and the number > 0, got {s!r}")
    return k, x


def _off(value, off):
    """An option's value for a CloudParams field whose None switches its step off."""
    return off if value is None else value


def cloud_params(args: argparse.Namespace) -> dict:
    """The CloudParams fields the options set (0 / -1 switching a check off is None there)."""
    return dict(labels=args.labels, disparity=args.disparity, dilate_px=args.dilate,
                voxel_m=args.voxel, pixel_step=args.pixel_step,
                overlap_ratio=args.overlap_ratio if args.overlap_ratio > 0 else None,
                silhouette_share=args.silhouette if args.silhouette > 0 else None,
                free_space_violations=args.free_space if args.free_space >= 0 else None,
                fragment_min_points=args.min_fragment,
                statistical_neighbours=args.statistical_outliers[0],
                statistical_std=args.statistical_outliers[1],
                radius_min_points=args.radius_outliers[0],
                radius_outlier_m=args.radius_outliers[1],
                multiview_average=not args.no_average,
                relabel_post=not args.no_post_geometry,
                register=not args.no_icp)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset file (.h5)")
    p.add_argument("out", help="clouds file to write (.h5)")
    p.add_argument("--masks", metavar="MASKS.h5",
                   help="predicted masks file (vine train predict); classes come from it")
    p.add_argument("--labels", choices=LABEL_SOURCES, default=D.labels,
                   help="class source without --masks: the dataset's labels (255 where "
                        f"unlabelled) or synthetic truth/classes (default: {D.labels})")
    p.add_argument("--disparity", choices=DISPARITY_SOURCES, default=D.disparity,
                   help="stored disparity (a release's, or the matcher's that vine data synth "
                        "stores), the project's matcher run on the images now (sgbm), stored "
                        "where present else sgbm (auto), or the synthetic TRUE disparity from "
                        f"truth/depth (truth: an oracle ablation, never a result) (default: "
                        f"{D.disparity})")
    p.add_argument("--dilate", type=_nonneg_float, metavar="PX", default=D.dilate_px,
                   help="§IV-B2 dilation for precision: keep only cane pixels within PX of "
                        "the cane mask's 2-D skeleton")
    p.add_argument("--voxel", type=_nonneg_float, metavar="M", default=D.voxel_m,
                   help="voxel size in metres, one point per voxel and class; 0 keeps all "
                        f"(default: {D.voxel_m})")
    p.add_argument("--overlap-ratio", type=float, default=_off(D.overlap_ratio, 0), metavar="R",
                   help="drop points from cameras R times farther than the nearest camera "
                        f"seeing the region; 0 disables (default: {_off(D.overlap_ratio, 0)})")
    p.add_argument("--silhouette", type=_nonneg_float, default=_off(D.silhouette_share, 0),
                   metavar="SHARE",
                   help="keep cane/cordon/post points that at least SHARE of the scan's other "
                        "images see on a plant pixel of their class map (drops block matching's "
                        f"smeared cane pixels); 0 disables (default: {_off(D.silhouette_share, 0)})")
    p.add_argument("--free-space", type=int, default=_off(D.free_space_violations, -1),
                   metavar="N",
                   help="... and that float in front of the surface at most N other images "
                        "see there (their own disparity says they saw through the point); "
                        f"-1 disables (default: {_off(D.free_space_violations, -1)})")
    p.add_argument("--min-fragment", type=int, default=D.fragment_min_points, metavar="N",
                   help="drop isolated pieces of plant points (1 cm-connected) with fewer than "
                        f"N points; 0 keeps all (default: {D.fragment_min_points})")
    stat = (D.statistical_neighbours, D.statistical_std)
    p.add_argument("--statistical-outliers", type=_count_and_number, default=stat,
                   metavar="K,STD",
                   help="open3d statistical outlier removal on the plant points: drop points "
                        "whose mean distance to their K nearest exceeds the mean by STD "
                        f"standard deviations; K 0 disables (default: {stat[0]},{stat[1]}"
                        f"{', off' if stat[0] == 0 else ''})")
    rad = (D.radius_min_points, D.radius_outlier_m)
    p.add_argument("--radius-outliers", type=_count_and_number, default=rad,
                   metavar="N,M",
                   help="open3d radius outlier removal on the plant points: drop points with "
                        "fewer than N other plant points within M metres; N 0 disables "
                        f"(default: {rad[0]},{rad[1]}{', off' if rad[0] == 0 else ''})")
    p.add_argument("--no-average", action="store_true",
                   help="keep each plant point where its own image put it (default: moved to "
                        "the mean of the other images' observations that agree with it)")
    p.add_argument("--no-post-geometry", action="store_true",
                   help="where the masks have no post, keep the cordon points of the post that "
                        "the pole measurement found by geometry as cordon (default: relabelled "
                        "post, so they stay out of the skeleton input)")
    p.add_argument("--no-icp", action="store_true",
                   help="keep the stored initial poses (no ICP refinement)")
    p.add_argument("--pixel-step", type=int, default=D.pixel_step, metavar="N",
                   help=f"use every N-th pixel row and column (default: {D.pixel_step})")
    add_workers(p)
    add_scans(p)
    add_dask(p)
    p.add_argument("--ply-dir", metavar="DIR", default=None,
                   help="also write SCAN_{all,cane,cordon}.ply files into DIR (created)")
    p.add_argument("--ply-color", choices=("class", "image"), default="class",
                   help="colour of the PLY points: the class palette of every figure, or the "
                        "camera image's colour (default: class)")
    p.add_argument("--preview", metavar="DIR", default=None,
                   help="also write a SCAN_cloud.png preview per scan into DIR (created)")
    add_overwrite(p)
    add_json(p)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vinedata import format as F
    from vinedata.atomic import check_outputs
    from vinedata.clouds.export import export_ply, preview_png
    from vinedata.clouds.file import cloud_scan_ids, load_scan_cloud
    from vinedata.clouds.fusion import build_clouds
    from vinedata.distributed import check_options
    from vinedata.errors import VineError
    from vinedata.parallel import install_interrupt_handlers
    from vinedata.scans import select_scans
    from vinedata.store import VineFile

    install_interrupt_handlers()
    check_options(args.scheduler, args.shards, args.keep_shards)
    folders = [Path(d) for d in (args.ply_dir, args.preview) if d is not None]
    for d in folders:
        # PLY and preview folders are created (after the build), like `vine data show
        # --out`; a missing parent is an error (a typo should not build a tree elsewhere)
        if d.exists() and not d.is_dir():
            raise VineError(f"{d}: exists and is not a folder")
        if not d.exists() and not d.absolute().parent.is_dir():
            raise VineError(f"{d}: not a folder, and its parent does not exist")
    if folders:
        # every output is known before any work: one refusal, the same rule as the clouds file
        with VineFile(args.dataset) as vf:
            ids = select_scans(vf.scan_ids, args.scans, where=str(args.dataset))
        named = [Path(args.out)]
        for sid in ids:
            named += [Path(args.ply_dir) / f"{sid}_{subset}.ply"
                      for subset in PLY_SUBSETS] if args.ply_dir else []
            named += [Path(args.preview) / f"{sid}_cloud.png"] if args.preview else []
        check_outputs(named, args.overwrite)
    out = build_clouds(args.dataset, args.out, masks=args.masks, scans=args.scans,
                       workers=args.workers, overwrite=args.overwrite,
                       scheduler=args.scheduler, shards=args.shards,
                       keep_shards=args.keep_shards, **cloud_params(args))
    for d in folders:
        d.mkdir(exist_ok=True)
    summary = {"out": str(out), "scans": []}
    for sid in cloud_scan_ids(out):
        c = load_scan_cloud(out, sid)
        files = []
        if args.ply_dir:
            for subset in PLY_SUBSETS:
                files.append(str(export_ply(c, Path(args.ply_dir) / f"{sid}_{subset}.ply",
                                            subset, color_by=args.ply_color,
                                            overwrite=args.overwrite)))
        if args.preview:
            files.append(str(preview_png(c, Path(args.preview) / f"{sid}_cloud.png",
                                         overwrite=args.overwrite)))
        reg = c.info.get("registration", {})
        accepted = sum(bool(i.get("accepted")) for v in reg.get("horizontal", {}).values()
                       for i in v)
        summary["scans"].append({"scan_id": sid, "n_points": len(c),
                                 "classes": c.info.get("class_counts", {}),
                                 "n_image_points": c.info.get("n_image_points"),
                                 "n_after_silhouette": c.info.get("n_after_silhouette"),
                                 "n_after_overlap": c.info.get("n_after_overlap"),
                                 "pole_distance_m": c.pole.get(F.A_POLE_DISTANCE),
                                 "n_post_points": c.pole.get("n_post_points"),
                                 "icp_accepted": accepted,
                                 "vertical_accepted": bool((reg.get("vertical") or {}).get("accepted")),
                                 "files": files})
    if args.json:
        print_json(summary)
        return 0
    print(f"{out}: {len(summary['scans'])} scans")
    for s in summary["scans"]:
        cls = ", ".join(f"{k} {v}" for k, v in s["classes"].items())
        pole = s["pole_distance_m"]
        pole = (f"pole distance {pole:.3f} m from {s['n_post_points']} post points"
                if pole is not None and pole == pole else
                f"pole distance not measured ({s['n_post_points']} post points)")
        print(f"  {s['scan_id']}: {s['n_points']} points ({cls}); silhouette filter kept "
              f"{s['n_after_silhouette']}/{s['n_image_points']}, overlap filter "
              f"{s['n_after_overlap']}; ICP accepted {s['icp_accepted']} horizontal, vertical "
              f"{'yes' if s['vertical_accepted'] else 'no'}; {pole}")
        for fpath in s["files"]:
            print(f"    wrote {fpath}")
    return 0
