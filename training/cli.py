"""`vine train ...`: fit | validate | test | predict through LightningCLI, and compare.

    vine train fit --config training/configs/unet-quick.yaml --data.path DATA.h5
    vine train fit --config ... --ckpt_path runs/unet-quick/version_0/checkpoints/last.ckpt
    vine train test --config ... --ckpt_path .../best.ckpt
    vine train predict --ckpt_path checkpoints/unet-synth.ckpt --data.path DATA.h5 \
        --out MASKS.h5 [--dilate 3] [--probabilities true] [--overwrite true]
    vine train compare DATA.h5 OUTDIR [--models ...] [--augment ...]

Every `--trainer.*` option (devices, strategy, num_nodes, accelerator, precision, ...) goes
to Lightning's Trainer unchanged, so DDP is `--trainer.strategy ddp --trainer.devices N
--trainer.num_nodes M`. For predict, the model's architecture and training scale come from
the checkpoint (LightningCLI reads its hyper-parameters), so no config is needed.
"""

from __future__ import annotations

import sys
from typing import Sequence

LIGHTNING = ("fit", "validate", "test", "predict")

HELP = """usage: vine train {fit,validate,test,predict,compare} ...

Segmentation models (FCN, UNet, BiSeNet V1, Segformer-B0) on a dataset file.

commands:
  fit        train (LightningCLI; --config training/configs/MODEL-quick.yaml --data.path FILE.h5)
  validate   validation metrics of a checkpoint (--ckpt_path)
  test       test-split metrics of a checkpoint (--ckpt_path)
  predict    masks file from a checkpoint (--ckpt_path CKPT --data.path FILE.h5 --out MASKS.h5
             [--dilate PX])
  compare    train every model x augmentation preset; table and grouped bar figure

Run 'vine train COMMAND --help' for a command's options.
"""


def default_callbacks() -> list:
    """Checkpoints kept by every fit: the best by validation macro F1, and the last."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    # Two callbacks: since Lightning 2.6 `save_last=True` refreshes last.ckpt only in epochs
    # where a top-k checkpoint was written, i.e. not after an epoch that did not improve.
    return [ModelCheckpoint(monitor="val/macro_f1", mode="max", save_top_k=1,
                            filename="best-{epoch:03d}", auto_insert_metric_name=False),
            ModelCheckpoint(monitor=None, save_top_k=1, filename="last")]


def make_cli_class():
    import torch
    from lightning.pytorch.cli import LightningCLI

    from training.predict import MasksFileWriter

    class VineCLI(LightningCLI):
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
            import os
            torch.set_num_threads(int(os.environ.get("VINE_TORCH_THREADS", "2")))

        def before_predict(self) -> None:
            cfg = self.config["predict"]
            writer = MasksFileWriter(cfg["out"], self.datamodule.path, dilate_px=cfg["dilate"],
                                     probabilities=cfg["probabilities"],
                                     overwrite=cfg["overwrite"],
                                     params={"ckpt": cfg.get("ckpt_path"),
                                             "arch": self.model.hparams.arch})
            self.trainer.callbacks.append(writer)
            self._writer = writer

        def after_predict(self) -> None:
            n = len(self._writer.written)
            sys.stderr.write(f"wrote {self._writer.out}: masks of {n} scan pairs"
                             f"{f', dilated {self._writer.dilate_px:g} px' if self._writer.dilate_px else ''}\n")

    return VineCLI


def run_lightning(argv: list[str], run: bool = True):
    """Run LightningCLI on `argv` (subcommand first; none when `run` is False, which only
    builds the model, datamodule and trainer); returns the CLI object."""
    from lightning.pytorch.cli import SaveConfigCallback

    from training.data import VineDataModule
    from training.module import SegModule

    VineCLI = make_cli_class()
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


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        sys.stdout.write(HELP)
        return 0 if argv else 2
    if argv[0] == "compare":
        from training.compare import main as compare_main
        return compare_main(argv[1:])
    if argv[0] not in LIGHTNING:
        sys.stderr.write(HELP.splitlines()[0] + f"\nvine train: error: unknown command {argv[0]!r}\n")
        return 2
    _check_ckpt(argv)
    _check_data(argv)
    if argv[0] == "predict":
        _check_out(argv)
    run_lightning(argv)
    return 0


def _flag(argv: list[str], name: str) -> str | None:
    for i, a in enumerate(argv):
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
        if a == name and i + 1 < len(argv):
            return argv[i + 1]
    return None


def _check_data(argv: list[str]) -> None:
    """A bad --data.path is one line before LightningCLI builds (and logs) a trainer."""
    from vinedata.errors import VineError
    from vinedata.store import VineFile

    p = _flag(argv, "--data.path")
    if p is None:
        return
    with VineFile(p, kind="dataset") as vf:
        if not vf.scan_ids:
            raise VineError(f"{p}: the dataset has no scans")


def _check_out(argv: list[str]) -> None:
    """predict's output refused (exists, or no folder) before a trainer is built."""
    from vinedata.atomic import check_writable

    out = _flag(argv, "--out")
    if out is not None:
        overwrite = str(_flag(argv, "--overwrite")).lower() in ("true", "1", "yes")
        check_writable(out, overwrite)


def _check_ckpt(argv: list[str]) -> None:
    """A clear error for a missing or unreadable checkpoint before LightningCLI loads it
    (its own loader would answer a corrupt file with an unpickler traceback)."""
    from pathlib import Path

    import torch

    from vinedata.errors import VineError

    p = _flag(argv, "--ckpt_path")
    if p is not None:
        if not Path(p).is_file():
            raise VineError(f"{p}: no such checkpoint")
        try:
            ck = torch.load(p, map_location="cpu", weights_only=False)
        except Exception as e:  # corrupt, truncated or foreign files fail in many ways
            raise VineError(f"{p}: not a readable checkpoint ({type(e).__name__})") from None
        if not isinstance(ck, dict) or "state_dict" not in ck:
            raise VineError(f"{p}: not a Lightning checkpoint (no state_dict)")
