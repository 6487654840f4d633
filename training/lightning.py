"""The LightningCLI of `vine train fit|validate|test|predict`, as a library: the CLI class with
the masks-file options of predict, the checkpoints every fit keeps (and the line that names
their folder), and the checks that turn bad inputs, the parser's errors included, into one
`VineError` line before LightningCLI builds (and logs) a trainer (those checks and the CLI
base class live in `vinedata.lightning_cli`, shared with `vine vigor`).

Used by the command (`training.commands.lightning`) and by the comparison study
(`training.compare`), which builds the same trainer without running it.
"""

from __future__ import annotations

import os

from lightning.pytorch.callbacks import ModelCheckpoint
from jsonargparse import ActionYesNo

from vinedata.errors import VineError
# the shared LightningCLI machinery (`vine train` and `vine vigor`); names kept here for callers
from vinedata.lightning_cli import (SUBCOMMANDS, base_cli, check_checkpoint, check_devices,
                                    error_line, one_line_errors, run_cli)


def default_callbacks() -> list:
    """Checkpoints kept by every fit: the best by validation macro F1, and the last."""
    # Two callbacks: since Lightning 2.6 `save_last=True` refreshes last.ckpt only in epochs
    # where a top-k checkpoint was written, i.e. not after an epoch that did not improve.
    return [ModelCheckpoint(monitor="val/macro_f1", mode="max", save_top_k=1,
                            filename="best-{epoch:03d}", auto_insert_metric_name=False),
            ModelCheckpoint(monitor=None, save_top_k=1, filename="last")]


class VineCLI(base_cli()):
    """LightningCLI over `SegModule` and `VineDataModule`; predict writes a masks file."""

    prog = "vine train"
    masks_writer = None  # the predict run's MasksFileWriter (what it wrote), else None

    @staticmethod
    def config_names() -> list[str]:
        from training.shipped import config_names

        return config_names()

    def _prepare_subcommand_parser(self, klass, subcommand, **kwargs):
        parser = super()._prepare_subcommand_parser(klass, subcommand, **kwargs)
        if subcommand == "predict":
            # The masks file options; every other predict option is LightningCLI's.
            parser.add_argument("--out", type=str, required=True,
                                help="the masks file to write (.h5)")
            parser.add_argument("--dilate", type=float, default=0.0,
                                help="dilation for precision cutoff in pixels (0 = off)")
            # Flags as in every other vine command: a bare `--overwrite` is true (LightningCLI's
            # own booleans take a value; `--overwrite true` is accepted too).
            parser.add_argument("--probabilities", action=ActionYesNo, nargs="?", default=False,
                                help="also store float16 class probabilities")
            parser.add_argument("--overwrite", action=ActionYesNo, nargs="?", default=False,
                                help="replace an existing masks file")
            parser.add_argument("--scale", type=str, default="auto",
                                help="resize before the network: 'auto' (the default) "
                                     "shrinks wider images to the pixel scale the checkpoint "
                                     "was trained at (a model trained on 612-px images reads "
                                     "2448-px ones at 0.25), or a factor")
            parser.add_argument("--int8", action=ActionYesNo, nargs="?", default=True,
                                help="predict with the int8 network on the CPU when the "
                                     "checkpoint is quantized (vine train quantize); "
                                     "--int8 false: float32")
        return parser

    def parse_arguments(self, parser, args) -> None:
        from vinedata.atomic import check_writable

        super().parse_arguments(parser, args)
        if self.config.get("subcommand") == "predict":
            cfg = self.config["predict"]
            check_writable(cfg["out"], cfg["overwrite"])  # before anything is built or logged
            from training.predict import check_scale

            check_scale(cfg["scale"])

    def before_predict(self) -> None:
        from training.predict import MasksFileWriter

        cfg = self.config["predict"]
        self.masks_writer = MasksFileWriter(cfg["out"], self.datamodule.path,
                                            dilate_px=cfg["dilate"],
                                            probabilities=cfg["probabilities"],
                                            overwrite=cfg["overwrite"],
                                            int8=cfg["int8"], scale=cfg["scale"],
                                            params={"ckpt": cfg.get("ckpt_path"),
                                                    "arch": self.model.hparams.arch})
        self.trainer.callbacks.append(self.masks_writer)


def run_lightning(argv: list[str], run: bool = True, relaunch: list[str] | None = None) -> VineCLI:
    """Run LightningCLI on `argv` (subcommand first; none when `run` is False, which only
    builds the model, datamodule and trainer); returns the CLI object. `relaunch`: the `vine`
    arguments that reproduce this run, for a DDP fit's other ranks (`run_cli`).
    """
    from training.data import VineDataModule
    from training.module import SegModule

    if argv and argv[0] == "predict":
        # Predicting needs no logger folder or checkpoints.
        defaults = {"logger": False, "enable_checkpointing": False}
    else:
        defaults = {"callbacks": default_callbacks()}
    return run_cli(VineCLI, SegModule, VineDataModule, argv, "vine train", defaults, run=run,
                   relaunch=relaunch)


def check_dataset(path: str | os.PathLike) -> None:
    """A dataset file with at least one scan, or one VineError line."""
    from vinedata.store import VineFile

    with VineFile(path, kind="dataset") as vf:
        if not vf.scan_ids:
            raise VineError(f"{path}: the dataset has no scans")


__all__ = ["SUBCOMMANDS", "VineCLI", "check_checkpoint", "check_dataset", "check_devices",
           "default_callbacks", "error_line", "one_line_errors", "run_lightning"]
