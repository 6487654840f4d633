"""`vine train quantize CKPT CALIBRATION.h5 OUT.ckpt`: int8 observers for CPU prediction
(training.quantize)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from vinedata.cli_util import add_overwrite

    p.add_argument("ckpt", help="checkpoint (a file or a shipped name such as unet-synth)")
    p.add_argument("data", help="calibration dataset (.h5): images of the training "
                                "distribution, not the scans to be scored")
    p.add_argument("out", help="output checkpoint (.ckpt)")
    p.add_argument("--images", type=int, default=32,
                   help="calibration images, spread evenly over the file (default 32)")
    p.add_argument("--scans", nargs="+", help="only these scans of the calibration file")
    add_overwrite(p)


def run(args: argparse.Namespace) -> int:
    import sys

    from training.quantize import quantize_checkpoint

    quantize_checkpoint(args.ckpt, args.data, args.out, args.images, args.scans,
                        args.overwrite)
    sys.stderr.write(f"wrote {args.out}: int8 observers from {args.images} images of "
                     f"{args.data}\n")
    return 0
