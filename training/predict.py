"""Predicted masks to a masks file (DESIGN.md): `/scans/<id>/masks/<pair>` uint8 (7, H, W),
optionally probabilities and the §IV-B2 dilation for precision on the cane class.

The writer is a Lightning prediction callback that hands each (scan, pair) to
`vinedata.masks.MasksWriter` as soon as its seven images are predicted, so memory holds one
scan at a time whatever the dataset's size, and the file appears (atomically) only when
every image is done.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from lightning.pytorch.callbacks import BasePredictionWriter

from vinedata import format as F
from vinedata.atomic import check_writable
from vinedata.errors import VineError
from vinedata.clouds.dilation import apply_dilation
from vinedata.masks import MasksWriter
from vinedata.torch_data import parse_ref


def check_scale(scale: float | str) -> float | str:
    """`--scale`: "auto" or a positive number (the resize applied before the network)."""
    if scale == "auto":
        return scale
    try:
        v = float(scale)
    except (TypeError, ValueError):
        v = float("nan")
    if not (v > 0 and v <= 4):
        raise VineError(f"--scale must be 'auto' or a number in (0, 4], got {scale!r}")
    return v


class MasksFileWriter(BasePredictionWriter):
    """Collect predict_step outputs per (scan, pair) and write them through MasksWriter."""

    def __init__(self, out: str | os.PathLike, dataset: str | os.PathLike, dilate_px: float = 0,
                 probabilities: bool = False, overwrite: bool = False, params: dict | None = None,
                 int8: bool = True, scale: float | str = "auto"):
        super().__init__(write_interval="batch")
        self.int8 = int8
        self.scale = check_scale(scale)
        if dilate_px < 0:
            raise VineError(f"--dilate must be >= 0 pixels, got {dilate_px}")
        self.out, self.dataset = Path(out), Path(dataset)
        self.dilate_px, self.probabilities, self.overwrite = dilate_px, probabilities, overwrite
        self.params = dict(params or {}, dilate_px=dilate_px)
        check_writable(self.out, overwrite)
        self._w: MasksWriter | None = None
        self._buf: dict[tuple[str, str], dict] = {}
        self.written: list[tuple[str, str]] = []

    def on_predict_start(self, trainer, pl_module) -> None:
        if trainer.world_size > 1:
            raise VineError("vine train predict writes one file: run it on one device "
                            "(--trainer.devices 1)")
        pl_module.return_probabilities = self.probabilities
        # recorded in the masks file: whether these masks came from the int8 network
        pl_module.int8 = pl_module.int8 and self.int8
        self.params["int8"] = bool(pl_module.use_int8())
        if self.params["int8"]:
            self.params["int8_engine"] = pl_module.int8_engine
        pl_module.predict_scale = self.scale
        self.params["scale"] = self.scale
        self.params["train_image_width"] = getattr(pl_module, "train_image_width", None)
        self._w = MasksWriter(self.out, self.dataset, self.params, overwrite=self.overwrite)
        self._w.__enter__()

    def write_on_batch_end(self, trainer, pl_module, prediction, batch_indices, batch,
                           batch_idx, dataloader_idx=0) -> None:
        probs = prediction.get("prob")
        for i, ref in enumerate(prediction["ref"]):
            r = parse_ref(ref)
            mask = prediction["mask"][i].cpu().numpy()
            if self.dilate_px > 0:
                mask = apply_dilation(mask, self.dilate_px)
            key = (r.scan_id, r.pair)
            if key not in self._buf:
                n = self._w._ds.h5[F.image_path(r.scan_id, r.pair, "left")].shape[0]
                self._buf[key] = {"mask": np.zeros((n, *mask.shape), np.uint8), "done": set(),
                                  "prob": None}
            b = self._buf[key]
            b["mask"][r.pos] = mask
            if probs is not None:
                if b["prob"] is None:
                    b["prob"] = np.zeros((b["mask"].shape[0], *probs.shape[1:]), np.float16)
                b["prob"][r.pos] = probs[i].cpu().numpy()
            b["done"].add(r.pos)
            if len(b["done"]) == b["mask"].shape[0]:
                self._w.add(r.scan_id, r.pair, b["mask"], b["prob"])
                self.written.append(key)
                del self._buf[key]

    def on_predict_end(self, trainer, pl_module) -> None:
        if self._buf:
            key = next(iter(self._buf))
            self._close(VineError, VineError(f"scan {key[0]} pair {key[1]}: not every image "
                                             f"was predicted"))
            raise VineError(f"{self.out}: scan {key[0]} pair {key[1]}: not every image was "
                            f"predicted (restricted --data.pairs?)")
        self._close(None, None)

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        self._close(type(exception), exception)

    def _close(self, et, ev) -> None:
        if self._w is not None:
            w, self._w = self._w, None
            w.__exit__(et, ev, None)


def predict_file(ckpt_path: str | os.PathLike, dataset: str | os.PathLike, out: str | os.PathLike,
                 dilate_px: float = 0, probabilities: bool = False, overwrite: bool = False,
                 scans: list[str] | None = None, progress: bool = True,
                 int8: bool = True, scale: float | str = "auto") -> Path:
    """Masks for every image of `dataset` from a checkpoint (the library form of
    `vine train predict`, used by `vine demo`); `int8=False` predicts in float32 even from a
    quantized checkpoint; `scale` is `--scale` ("auto": the training pixel scale)."""
    import lightning as L

    from training.data import VineDataModule
    from training.shipped import resolve_checkpoint

    ckpt_path = resolve_checkpoint(ckpt_path)
    model = load_model(ckpt_path, int8)
    dm = VineDataModule(str(dataset), predict_scans=scans)
    writer = MasksFileWriter(out, dataset, dilate_px, probabilities, overwrite,
                             params={"ckpt": str(ckpt_path), "arch": model.hparams.arch},
                             int8=int8, scale=scale)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, callbacks=[writer],
                        enable_progress_bar=progress, enable_model_summary=False)
    trainer.predict(model, datamodule=dm, return_predictions=False)
    return Path(out)


def load_model(ckpt_path: str | os.PathLike, int8: bool = True):
    """A SegModule from a checkpoint (a file, or a shipped one by name), in eval mode, on the
    CPU; with `int8` (and int8 observers in the checkpoint) it predicts int8 once
    `use_int8()` or a Trainer's predict has built its int8 network."""
    from training.module import SegModule
    from training.shipped import resolve_checkpoint

    from vinedata.lightning_cli import check_checkpoint

    ckpt_path = resolve_checkpoint(ckpt_path)
    check_checkpoint(ckpt_path)  # one line for a missing, corrupt or foreign file
    try:
        model = SegModule.load_from_checkpoint(str(ckpt_path), map_location="cpu")
    except (RuntimeError, KeyError, EOFError, OSError) as e:
        raise VineError(f"{ckpt_path}: not a readable segmentation checkpoint: {e}") from None
    model.int8 = bool(int8)
    return model.float().eval()
