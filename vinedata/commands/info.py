"""`vine data info FILE.h5 [--json]`: what a dataset file holds."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="dataset file (.h5)")
    add_json(p)


def run(args: argparse.Namespace) -> int:
    from vinedata.info import summarize

    s = summarize(args.file)
    if args.json:
        print_json(s)
        return 0
    pw = s["pruning_weight_kg"]
    print(f"{s['file']}: {s['format']} v{s['version']}, source {s['source']}, {s['size_mb']:.1f} MB")
    print(f"  scans: {s['n_scans']}; pairs: {', '.join(s['pairs'])}; positions: {s['positions']}")
    print(f"  classes: {', '.join(s['classes'])}")
    print(f"  labelled images: {s['labelled_images']}")
    if pw["known"]:
        print(f"  pruning weight (kg): {pw['known']} known, min {pw['min']:.3f}, "
              f"mean {pw['mean']:.3f}, max {pw['max']:.3f}")
    else:
        print("  pruning weight: none known")
    for sc in s["scans"]:
        sizes = "; ".join(f"{p} {v['image_size'][1]}x{v['image_size'][0]} "
                          f"({v['labelled_images']} labelled)" for p, v in sc["pairs"].items())
        w = sc["attrs"].get("pruning_weight_kg")
        print(f"  {sc['scan_id']}: {sizes}; pruning weight {w:.3f} kg")
    return 0
