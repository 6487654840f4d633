"""`vine data synth OUT.h5 --scans N --seed S [--preset small|full|test]
[--weights field|volume] [--sign-rate P] [--workers K]`."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, add_overwrite, add_workers, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", help="output dataset file (.h5)")
    # here --scans is a count (scans are made, not chosen), as in `vine data synth` since v1
    p.add_argument("--scans", type=int, default=8, metavar="N",
                   help="number of scans to render (default 8)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--preset", default="small", choices=["small", "full", "test"],
                   help="image size and mesh detail: small 612x512 (default), full 2448x2048, "
                        "test (tiny, for unit tests)")
    p.add_argument("--weights", default="field", choices=["field", "volume"],
                   help="what the pruning weight holds: field (default: the pruned part, "
                        "per-vine density, canes weighed with the wrong vine, scale noise) or "
                        "volume (every one-year cane x one density + scale noise; generator "
                        "version 2); dataset_cards/vine-synth.md")
    p.add_argument("--sign-rate", type=float, default=0.3, metavar="P",
                   help="share of vines with a row sign on the post (default 0.3); a "
                        "segmentation training set may want more of the rarest class")
    add_workers(p)
    p.add_argument("--labelled-fraction", type=float, default=1.0,
                   help="fraction of images carrying labels (the real release: 91 of its "
                        "images); the others get mask 255 and no polygons (default 1)")
    add_overwrite(p)
    add_json(p)


def run(args: argparse.Namespace) -> int:
    import time

    from vinedata.parallel import install_interrupt_handlers
    from vinedata.synth import synthesize

    install_interrupt_handlers()

    t0 = time.perf_counter()
    out = synthesize(args.out, args.scans, args.seed, preset=args.preset, workers=args.workers,
                     overwrite=args.overwrite, labelled_fraction=args.labelled_fraction,
                     progress=True, weight_model=args.weights, sign_rate=args.sign_rate)
    dt = time.perf_counter() - t0
    if args.json:
        print_json({"out": str(out), "scans": args.scans, "seed": args.seed,
                    "preset": args.preset, "seconds": dt, "seconds_per_scan": dt / args.scans})
    else:
        print(f"wrote {out}: {args.scans} scans, preset {args.preset}, seed {args.seed} "
              f"({dt:.1f} s, {dt / args.scans:.2f} s/scan)")
    return 0
