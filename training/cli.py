"""`vine train ...`: segmentation commands (fit | validate | test | predict through
LightningCLI, quantize and compare)."""

from __future__ import annotations

import sys
from typing import Sequence

from vinedata.cli_util import run_group

LIGHTNING = "training.commands.lightning"

COMMANDS = {
    "fit": (LIGHTNING, "train (LightningCLI; --config MODEL-quick --data.path FILE.h5)"),
    "validate": (LIGHTNING, "validation metrics of a checkpoint (--ckpt_path)"),
    "test": (LIGHTNING, "test-split metrics of a checkpoint (--ckpt_path)"),
    "predict": (LIGHTNING, "masks file from a checkpoint (--ckpt_path CKPT --data.path FILE.h5 "
                           "--out MASKS.h5)"),
    "quantize": ("training.commands.quantize",
                 "int8 observers for a checkpoint's CPU prediction, calibrated on a dataset"),
    "compare": ("training.commands.compare",
                "train every model x augmentation preset; table and grouped bar figure"),
}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and COMMANDS.get(argv[0], ("",))[0] == LIGHTNING:
        # LightningCLI parses its own command line (and answers its own --help).
        from training.commands.lightning import main as lightning_main

        return lightning_main(argv)
    return run_group("vine train", "Segmentation models (FCN, UNet, BiSeNet V1, Segformer-B0) "
                     "on a dataset file. CKPT and CFG may name a shipped checkpoint or config "
                     "(unet-synth, unet-quick, ...).", COMMANDS, argv)
