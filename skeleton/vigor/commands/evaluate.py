"""`vine vigor evaluate DATASET.h5 --clouds CLOUDS.h5 ...`: Table I, Fig. 8 and the ceiling."""

from __future__ import annotations

import argparse

from vinedata.cli_util import (add_json, add_overwrite, add_scans, add_scheduler, add_workers,
                               print_json)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset file (.h5) with pruning weights")
    p.add_argument("--clouds", required=True,
                   help="clouds file (vine data clouds) of the dataset: cane/cordon voxels")
    p.add_argument("--skeletons", help="skeletons file (vine skeleton batch); without it the "
                   "graph skeleton of each vine is computed")
    p.add_argument("--method", default="graph", help="skeleton method in the skeletons file")
    p.add_argument("--masks", help="predicted masks file (vine train predict)")
    p.add_argument("--source", choices=("truth", "predicted", "both"),
                   help="masks feeding the cane-pixel and area features: true, predicted "
                   "(--masks), or both side by side (default: both with --masks, else truth)")
    p.add_argument("--predicted-clouds", help="clouds built from the predicted masks, for the "
                   "3D features of the 'predicted' source (default: --clouds)")
    p.add_argument("--predicted-skeletons", help="skeletons of --predicted-clouds")
    p.add_argument("--pole", choices=("measured", "truth"), default="measured",
                   help="pole distance: measured from the post points of the clouds (vine data "
                        "clouds records it), or the dataset's pole_distance_m attribute (the "
                        "synthetic generator's true value: an oracle ablation) (default: measured)")
    p.add_argument("--folds", type=int, default=100, help="random 70/30 splits (default 100)")
    p.add_argument("--test-size", type=float, default=0.3, help="test fraction (default 0.3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the splits")
    p.add_argument("--out", help="folder for the figures (drop-one bars, predicted vs measured)")
    add_scans(p)
    add_workers(p)
    add_scheduler(p)
    add_overwrite(p)
    add_json(p)


def _row(name: str, s: dict) -> str:
    pooled = s.get("r2_pooled")
    pooled = "     -" if pooled is None or pooled != pooled else f"{pooled:6.3f}"
    return (f"  {name:<36} {s['r2_mean']:9.3f} ± {s['r2_std']:<9.3f} {pooled:>9}   "
            f"{s['rmse_mean']:6.3f} ± {s['rmse_std']:.3f}")


def run(args: argparse.Namespace) -> int:
    import sys

    from vinedata.progress import progress

    from skeleton.commands._common import collected_warnings, warning_lines
    from skeleton.vigor.report import vigor_report

    with collected_warnings() as caught:
        r = vigor_report(args.dataset, args.clouds, args.skeletons, args.masks, args.source,
                         args.predicted_clouds, args.predicted_skeletons, args.folds,
                         args.test_size, args.seed, args.method, args.out, progress,
                         scans=args.scans, workers=args.workers, overwrite=args.overwrite,
                         pole=args.pole, scheduler=args.scheduler)
    # notes go to stderr (stdout holds the table, or the one JSON document)
    for w in dict.fromkeys([*r["warnings"], *warning_lines(caught)]):
        sys.stderr.write(f"vine vigor evaluate: WARNING: {w}\n")
    if args.json:
        print_json(r)
        return 0
    pw = r["pruning_weight_kg"]
    print(f"{r['n_vines']} vines, {r['folds']} random splits "
          f"({1 - r['test_size']:.0%}/{r['test_size']:.0%}), seed {r['seed']}; pruning weight "
          f"{pw['mean']:.3f} ± {pw['std']:.3f} kg ({pw['min']:.3f}-{pw['max']:.3f})")
    head = (f"  {'method':<36} {'R² per split (mean ± std)':>25} {'pooled R²':>9}   "
            f"{'RMSE kg (mean ± std)':>20}")
    if r["warnings"]:
        print(f"R² unreliable: {r['n_test']} test vines per split (see the warning on stderr)")
    for name, s in r["sources"].items():
        inp = s["inputs"]
        print(f"\n{name} masks: masks {inp['masks']}; clouds {inp['clouds']}; "
              f"skeletons {inp['skeletons']}")
        print(head)
        for model, v in s["models"].items():
            print(_row(model, v))
        print("  drop one feature:")
        for model, v in s["drop_one"].items():
            print(_row("  " + model, v))
    if r["ceiling"]:
        print(f"\nceiling (true features: {', '.join(r['ceiling']['features'])}):")
        print(head)
        for model, v in r["ceiling"]["models"].items():
            print(_row(model, v))
    for f in r["figures"]:
        print(f"wrote {f}")
    return 0
