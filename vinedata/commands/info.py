"""`vine data info FILE.h5 [--json]`: what a vinedata file (any kind) holds."""

from __future__ import annotations

import argparse
import math

from vinedata import format as F
from vinedata.cli_util import add_json, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="vinedata file (.h5): dataset, masks, clouds, skeletons or "
                                "pruning-weight export")
    add_json(p)


def _dataset(s: dict) -> None:
    pw = s["pruning_weight_kg"]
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
        w = sc["attrs"].get(F.A_PRUNING_WEIGHT)
        known = isinstance(w, (int, float)) and math.isfinite(w)
        print(f"  {sc['scan_id']}: {sizes}; pruning weight "
              + (f"{w:.3f} kg" if known else "unknown"))


def _masks(s: dict) -> None:
    print(f"  scans: {s['n_scans']}; images: {s['images']}; probabilities: "
          f"{'yes' if s['with_probabilities'] else 'no'}")
    for sc in s["scans"]:
        print(f"  {sc['scan_id']}: " + "; ".join(
            f"{p} {v['positions']} x {v['image_size'][1]}x{v['image_size'][0]}"
            + (" (+probabilities)" if v["probabilities"] else "") for p, v in sc["pairs"].items()))


def _clouds(s: dict) -> None:
    print(f"  scans: {s['n_scans']}; points: {s['n_points']}")
    for sc in s["scans"]:
        cls = ", ".join(f"{k} {v}" for k, v in sc["classes"].items())
        print(f"  {sc['scan_id']}: {sc['n_points']} points ({cls}); poses of "
              f"{', '.join(sc['pairs']) or 'no pair'}")


def _skeletons(s: dict) -> None:
    print(f"  scans: {s['n_scans']}; methods: {', '.join(s['methods'])}")
    for sc in s["scans"]:
        print(f"  {sc['scan_id']}: " + "; ".join(
            f"{m} {v['segments']} segments, {v['clusters']} clusters"
            + (f", {v['length_m']:.2f} m" if v["length_m"] is not None else "")
            for m, v in sc["methods"].items()))


def _pruning_weight(s: dict) -> None:
    print(f"  vines: {s['n_scans']} ({s['with_weight']} with a pruning weight); "
          f"{s['n_points']} points each; features: {', '.join(s['feature_names'])}")
    print(f"  clouds: {s['clouds']}; skeletons: {s['skeletons'] or 'none'}")


def _canes(s: dict) -> None:
    print(f"  scans: {s['n_scans']} (method {s['method']} of {s['skeletons']})"
          + (f"; {len(s['failed'])} failed: {', '.join(s['failed'])}" if s["failed"] else ""))
    for sc in s["scans"]:
        print(f"  {sc['scan_id']}: {sc['own_canes']} canes of this vine, {sc['neighbour_canes']} "
              f"of neighbours; {sc['cuts']} cuts, {sc['kept_nodes']} nodes kept")


PRINTERS = {F.KIND_DATASET: _dataset, F.KIND_MASKS: _masks, F.KIND_CLOUDS: _clouds,
            F.KIND_SKELETONS: _skeletons, F.KIND_PRUNING_WEIGHT: _pruning_weight,
            F.KIND_CANES: _canes}


def run(args: argparse.Namespace) -> int:
    from vinedata.info import summarize

    s = summarize(args.file)
    if args.json:
        print_json(s)
        return 0
    made = f" from {s['dataset']}" if s.get("dataset") else ""
    print(f"{s['file']}: {s['kind']} file, {s['format']} v{s['version']}, source {s['source']}"
          f"{made}, {s['size_mb']:.1f} MB")
    if s["kind"] in PRINTERS:
        PRINTERS[s["kind"]](s)
    else:
        print(f"  a {s['kind']!r} file: not a kind this version knows ({', '.join(PRINTERS)})")
    return 0
