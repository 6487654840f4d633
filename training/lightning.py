"""The LightningCLI of `vine train fit|validate|test|predict`, as a library: the CLI class with
the masks-file options of predict, the checkpoints every fit keeps, and the checks that turn
bad inputs into one `VineError` line before LightningCLI builds (and logs) a trainer.

Used by the command (`training.commands.lightning`) and by the comparison study
(`training.compare`), which builds the same trainer without running it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI, SaveConfigCallback

from vinedata.errors import VineError

SUBCOMMANDS = ("fit", "validate", "test", "predict")


def default_callbacks() -> list:
    """Checkpoints kept by every fit: the best by validation macro F1, and the last."""
    # Two callbacks: since Lightning 2.6 `save_last=True` refreshes last.ckpt only in epochs
    # where a top-k checkpoint was written, i.e. not after an epoch that did not improve.
    return [ModelCheckpoint(monitor="val/macro_f1", mode="max", save_top_k=1,
                            filename="best-{epoch:03d}", auto_insert_metric_name=False),
            ModelCheckpoint(monitor=None, save_top_k=1, filename="last")]


class VineCLI(LightningCLI):
    """LightningCLI over `SegModule` and `VineDataModule`; predict writes a masks file."""

    masks_writer = None  # the predict run's MasksFileWriter (what it wrote), else None

    def _prepare_subcommand_parser(self, klass, subcommand, **kwargs):
        parser = super()._prepare_subcommand_parser(klass, subcommand, **kwargs)
        if subcommand == "predict":
            # The masks file options; every other predict option is LightningCLI's.
            parser.add_argument("--out", type=str, required=True,
                                help="masks file to write (.h5)")
            parser.add_argument("--dilate", type=float, default=0.0,
                                help="dilation for precision cutoff in pixels (0 = off)")
            parser.add_argument("--probabilities", type=bool, default=False,
                                help="also store float16 class probabilities")
            parser.add_argument("--overwrite", type=bool, default=False,
                                help="replace an existing masks file")
        return parser

    def before_instantiate_classes(self) -> None:
        # Two CPU threads by default: the machines this runs on are shared (set
        # VINE_TORCH_THREADS to change it); GPUs are unaffected.
        torch.set_num_threads(int(os.environ.get("VINE_TORCH_THREADS", "2")))

    def before_predict(self) -> None:
        from training.predict import MasksFileWriter

        cfg = self.config["predict"]
        self.masks_writer = MasksFileWriter(cfg["out"], self.datamodule.path,
                                            dilate_px=cfg["dilate"],
                                            probabilities=cfg["probabilities"],
                                            overwrite=cfg["overwrite"],
                                            params={"ckpt": cfg.get("ckpt_path"),
                                                    "arch": self.model.hparams.arch})
        self.trainer.callbacks.append(self.masks_writer)


def run_lightning(argv: list[str], run: bool = True) -> VineCLI:
    """Run LightningCLI on `argv` (subcommand first; none when `run` is False, which only
    builds the model, datamodule and trainer); returns the CLI object."""
    from training.data import VineDataModule
    from training.module import SegModule

    if argv and argv[0] == "predict":
        # Predicting needs no logger folder or checkpoints.
        defaults = {"logger": False, "enable_checkpointing": False}
    else:
        defaults = {"callbacks": default_callbacks()}
    saved, sys.argv = sys.argv, sys.argv[:1]  # argv is given explicitly; silence the warning
    try:
        # Only a fit needs its config saved beside its checkpoints; for the other
        # subcommands LightningCLI would drop a config.yaml into the working directory.
        fit = bool(argv) and argv[0] == "fit"
        return VineCLI(SegModule, VineDataModule, args=argv, run=run, trainer_defaults=defaults,
                       save_config_callback=SaveConfigCallback if fit else None,
                       save_config_kwargs={"overwrite": True},
                       parser_kwargs={"prog": "vine train"}, seed_everything_default=0)
    finally:
        sys.argv = saved


def check_dataset(path: str | os.PathLike) -> None:
    """A dataset file with at least one scan, or one VineError line."""
    from vinedata.store import VineFile

    with VineFile(path, kind="dataset") as vf:
        if not vf.scan_ids:
            raise VineError(f"{path}: the dataset has no scans")


def check_checkpoint(path: str | os.PathLike) -> None:
    """A readable Lightning checkpoint, or one VineError line (LightningCLI's own loader
    answers a corrupt file with an unpickler traceback)."""
    if not Path(path).is_file():
        raise VineError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # corrupt, truncated or foreign files fail in many ways
        raise VineError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(ck, dict) or "state_dict" not in ck:
        raise VineError(f"{path}: not a Lightning checkpoint (no state_dict)")
