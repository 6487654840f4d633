"""The LightningModule: any registered architecture, a named loss, F1/IoU per class.

Losses (`loss`, a named option of every config), all ignoring unlabelled (255) pixels:
`ce` cross-entropy; `focal` (Lin et al. 2017, gamma `focal_gamma`); `dice` soft Dice over
the batch, one score per class averaged (Milletari et al. 2016); `ce+dice` their sum.
Class imbalance (the post and cordon are a few per cent of the pixels, leaves well under
one) is met by `class_weights`: a list, one per class, or `"auto"` — 1/sqrt of each class's
pixel share in the training split, at most `MAX_AUTO_WEIGHT` times the smallest, scaled to
mean 1 over the classes seen — used by `ce` and `focal` per pixel and by `dice` per class.

Metrics come from one torchmetrics `MulticlassStatScores` per stage (tp, fp, fn per class,
summed over the epoch and over devices): F1 = 2tp / (2tp + fp + fn), IoU = tp / (tp + fp +
fn). A class absent from both prediction and truth in the whole epoch (tp + fp + fn = 0)
has no F1; it is logged as NaN and left out of the macro mean rather than counted as 0 —
counting it as 0 would punish a model for a class the test images simply do not contain.
"""

from __future__ import annotations

import math
from pathlib import Path

import lightning as L
import torch
import torch.nn as nn
import torch.nn.functional as Fn
from torchmetrics.classification import MulticlassStatScores

from vinedata import format as F
from vinedata.errors import VineError

from training.models import create_model

STAGES = ("fit_", "val_", "test_")  # ModuleDict keys ("train" is a Module attribute)
STAGE_KEY = {"train": "fit_", "val": "val_", "test": "test_"}
MEAN, STD = 0.5, 0.25  # of uint8/255 images; fixed so a checkpoint needs no dataset statistics
LOSSES = ("ce", "focal", "dice", "ce+dice")
AUTO_WEIGHTS = "auto"
TRAIN_WIDTH_KEY = "train_image_width"  # the checkpoint entry
MAX_AUTO_WEIGHT = 10.0


def auto_class_weights(counts) -> list[float]:
    """Per-class weights from training pixel counts: 1/sqrt(share), at most MAX_AUTO_WEIGHT
    times the smallest (a class of a few hundred pixels must not drown the others), then
    mean 1 over the classes seen; a class never seen gets 1 (it has no pixel to weigh)."""
    c = torch.as_tensor(counts, dtype=torch.float64)
    seen = c > 0
    if not seen.any():
        return [1.0] * len(c)
    w = torch.ones_like(c)
    raw = (c[seen] / c[seen].sum()).rsqrt()
    raw = raw.clamp(max=MAX_AUTO_WEIGHT * raw.min())
    w[seen] = raw / raw.mean()
    return [round(float(v), 4) for v in w]


def focal_loss(logits: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None,
               gamma: float, ignore: int = F.UNLABELLED) -> torch.Tensor:
    """Mean focal loss -w_c (1 - p_t)^gamma log p_t over the labelled pixels."""
    valid = mask != ignore
    target = torch.where(valid, mask, 0)
    logp = Fn.log_softmax(logits, 1).gather(1, target[:, None])[:, 0]
    loss = -((1 - logp.exp()) ** gamma) * logp
    w = weight[target] if weight is not None else torch.ones_like(loss)
    w = w * valid
    return (loss * w).sum() / w.sum().clamp(min=1e-8)


def dice_loss(logits: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None,
              ignore: int = F.UNLABELLED, smooth: float = 1.0) -> torch.Tensor:
    """1 - soft Dice per class over the labelled pixels of the batch, (weighted) mean over
    classes; `smooth` keeps a class absent from the batch near 1 when it is not predicted."""
    c = logits.shape[1]
    valid = (mask != ignore)[:, None]
    prob = logits.softmax(1) * valid
    onehot = Fn.one_hot(torch.where(valid[:, 0], mask, 0), c).permute(0, 3, 1, 2) * valid
    inter = (prob * onehot).sum((0, 2, 3))
    denom = prob.sum((0, 2, 3)) + onehot.sum((0, 2, 3))
    dice = (2 * inter + smooth) / (denom + smooth)
    w = weight if weight is not None else torch.ones_like(dice)
    return ((1 - dice) * w).sum() / w.sum()


def scores_from_stats(stats: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-class F1 and IoU (NaN where a class is in neither prediction nor truth) and their
    macro means over the classes present."""
    tp, fp, fn = stats[:, 0].double(), stats[:, 1].double(), stats[:, 3].double()
    denom = tp + fp + fn
    present = denom > 0
    nan = torch.full_like(tp, math.nan)
    f1 = torch.where(present, 2 * tp / (2 * tp + fp + fn).clamp(min=1), nan)
    iou = torch.where(present, tp / denom.clamp(min=1), nan)
    macro_f1 = f1[present].mean() if present.any() else torch.tensor(math.nan)
    miou = iou[present].mean() if present.any() else torch.tensor(math.nan)
    return {"f1": f1, "iou": iou, "macro_f1": macro_f1, "miou": miou}


def class_ids(logits: torch.Tensor) -> torch.Tensor:
    """The arg-max class of (B, C, H, W) logits: `max(1).indices`, which on the CPU is ~10x
    faster than `argmax(1)` over the channels of an NCHW tensor (4 against 51 ms on a 612x512
    image); ties go to the lowest class id in both."""
    return logits.max(1).indices


class SegModule(L.LightningModule):
    """Semantic segmentation of vine images.

    Args:
        arch: registered architecture (unet, fcn, bisenet, segformer).
        num_classes: output classes (the dataset's six).
        arch_kwargs: extra arguments of the architecture (e.g. {"base": 16}).
        lr: AdamW learning rate (cosine-annealed over max_epochs).
        weight_decay: AdamW weight decay.
        loss: one of LOSSES (ce, focal, dice, ce+dice).
        class_weights: a weight per class, or "auto" (from the training split's pixel
            counts, at the start of a fit); None = unweighted.
        focal_gamma: the focal loss's focusing exponent.
        input_scale: the downscaling the model was trained at; predict applies it to
            full-size images and upsamples the logits back.
        class_names: names for the logs (the vinedata classes by default).
        init_weights: start from the network weights of this checkpoint (a path or a shipped
            name such as "unet-synth"; same architecture and classes) instead of random
            ones: fine-tuning our own model, never a download.

    Prediction on the CPU runs an int8 copy of the network when the checkpoint carries int8
    observers (`vine train quantize`, training.quantize) and the `int8` attribute is true
    (the default; `vine train predict --int8 false`, `load_model(..., int8=False)`).
    """

    def __init__(self, arch: str = "unet", num_classes: int = len(F.CLASSES),
                 arch_kwargs: dict | None = None, lr: float = 2e-3, weight_decay: float = 1e-4,
                 loss: str = "ce", class_weights: list[float] | str | None = None,
                 focal_gamma: float = 2.0, input_scale: float = 0.5,
                 class_names: list[str] | None = None, init_weights: str | None = None):
        super().__init__()
        if loss not in LOSSES:
            raise VineError(f"unknown loss {loss!r}; choose from {', '.join(LOSSES)}")
        if isinstance(class_weights, str) and class_weights != AUTO_WEIGHTS:
            raise VineError(f"class_weights must be a list of {num_classes} numbers or "
                            f"{AUTO_WEIGHTS!r}, got {class_weights!r}")
        if isinstance(class_weights, (list, tuple)):
            if len(class_weights) != num_classes:
                raise VineError(f"class_weights has {len(class_weights)} values for "
                                f"{num_classes} classes")
            if not all(math.isfinite(v) and v >= 0 for v in class_weights) \
                    or not any(v > 0 for v in class_weights):
                raise VineError(f"class_weights must be finite, non-negative and not all "
                                f"zero, got {list(class_weights)}")
        if not (math.isfinite(focal_gamma) and focal_gamma >= 0):
            raise VineError(f"focal_gamma must be >= 0, got {focal_gamma}")
        self.save_hyperparameters()
        # channels-last convolutions: 2x faster inference and ~15 % faster training on CPU
        # (oneDNN), the same numbers; the state dict does not change
        self.net = create_model(arch, num_classes, **(arch_kwargs or {})).to(
            memory_format=torch.channels_last)
        # init_weights is read when a run starts (`on_fit_start`, ...), never when a checkpoint is
        # loaded: a checkpoint's own weights replace initial ones, and the file it started
        # from is a path on the machine it was trained on (`weights_set` says it is done)
        self.weights_set = False
        self.stride = int(getattr(self.net, "stride", 32))
        self.class_names = list(class_names or (F.CLASSES if num_classes == len(F.CLASSES)
                                                else [f"class{i}" for i in range(num_classes)]))
        w = (torch.tensor(class_weights, dtype=torch.float32)
             if isinstance(class_weights, (list, tuple)) else None)
        # "auto" weights are set by setup("fit") from the training split
        self.register_buffer("class_weights", w, persistent=False)
        self.stats = nn.ModuleDict({s: MulticlassStatScores(num_classes, average=None,
                                                             ignore_index=F.UNLABELLED)
                                    for s in STAGES})
        self.return_probabilities = False
        self.last_scores: dict[str, dict] = {}
        # int8 prediction (training.quantize): the observers come with a quantized
        # checkpoint; the int8 network is built on the first prediction on the CPU and kept
        # out of the state dict (a plain attribute, not a submodule)
        self.int8 = True
        # the full-size width of the training images (saved with the checkpoint): predict
        # at `predict_scale="auto"` resizes other images to the pixel scale trained at
        self.train_image_width: int | None = None
        self.predict_scale: float | str = "auto"
        self.int8_observers: dict | None = None
        self.__dict__["_int8_net"] = None

    def load_initial_weights(self) -> None:
        """The network weights of `init_weights` (a path or a shipped name), once: at the
        start of the first run of a module not restored from a checkpoint (strategies that
        restore after `on_fit_start`, FSDP and DeepSpeed, still read it first)."""
        from training.shipped import resolve_checkpoint

        name = self.hparams.init_weights
        if self.weights_set or not name:
            return
        path = resolve_checkpoint(name)
        if not Path(path).is_file():
            raise VineError(f"init_weights {name}: no such checkpoint")
        try:
            ck = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as e:  # corrupt, truncated or foreign files fail in many ways
            raise VineError(f"init_weights {name}: not a readable checkpoint "
                            f"({type(e).__name__})") from None
        sd = {k.removeprefix("net."): v.float() for k, v in ck.get("state_dict", {}).items()
              if k.startswith("net.")}
        own = self.net.state_dict()
        missing, unexpected = own.keys() - sd.keys(), sd.keys() - own.keys()
        wrong = [k for k in own.keys() & sd.keys() if own[k].shape != sd[k].shape]
        if missing or unexpected or wrong or not sd:  # checked here: load_state_dict would
            # raise a RuntimeError listing every tensor
            why = (f": {wrong[0]} is {tuple(sd[wrong[0]].shape)}, here "
                   f"{tuple(own[wrong[0]].shape)} (other arch_kwargs?)" if wrong else "")
            raise ValueError(f"init_weights {name}: its network does not match this "
                             f"{self.hparams.arch} ({len(missing)} missing, {len(unexpected)} "
                             f"unexpected, {len(wrong)} other-shaped tensors){why}")
        self.net.load_state_dict(sd)
        self.weights_set = True

    # -- the network --------------------------------------------------------------------------
    def network_input(self, image: torch.Tensor) -> torch.Tensor:
        """What the network sees of uint8 (0..255) or float (0..1) images (B, 3, H, W):
        normalised, padded to a multiple of the stride, channels-last."""
        x = image.float() / 255.0 if image.dtype == torch.uint8 else image
        x = (x - MEAN) / STD
        h, w = x.shape[-2:]
        ph, pw = (-h) % self.stride, (-w) % self.stride
        if ph or pw:  # every architecture downsamples by `stride`; pad, then crop the logits
            x = Fn.pad(x, (0, pw, 0, ph), mode="replicate")
        return x.contiguous(memory_format=torch.channels_last)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Logits (B, C, H, W) of uint8 (0..255) or float (0..1) images (B, 3, H, W), any
        size; by the int8 network once `use_int8()` has built it and the module is in eval
        mode."""
        h, w = image.shape[-2:]
        net = self._int8_net if self._int8_net is not None and not self.training else self.net
        out = net(self.network_input(image))
        return out[..., :h, :w].contiguous()

    # -- int8 prediction (training.quantize) ------------------------------------------------
    def use_int8(self, engine: str | None = None) -> bool:
        """Build the int8 network if this checkpoint is quantized, `int8` is on and the module
        is on the CPU with int8 kernels; whether prediction now runs int8 (after `int8` is
        set false, it does not). `engine` packs it for those kernels (default
        `quantize.kernel_engine()`; a benchmark times the others beside it)."""
        from training import quantize

        if not self.int8:
            self.__dict__["_int8_net"] = None
        elif self._int8_net is None and self.int8_observers \
                and self.device.type == "cpu" and quantize.available():
            example = torch.zeros(1, 3, self.stride, self.stride).contiguous(
                memory_format=torch.channels_last)
            self.__dict__["_int8_net"] = quantize.int8_network(self.net, self.int8_observers,
                                                               example, engine)
        return self._int8_net is not None

    @property
    def int8_engine(self) -> str | None:
        """The kernel engine the int8 network was packed for (None: predicting float)."""
        return getattr(self._int8_net, "int8_engine", None)

    def scaled(self, image: torch.Tensor) -> torch.Tensor:
        """Float (0..1) images resized by `scale_for` their width, as predict feeds them."""
        x = image.float() / 255.0 if image.dtype == torch.uint8 else image
        s = self.scale_for(int(image.shape[-1]))
        if s != 1.0:
            x = Fn.interpolate(x, scale_factor=s, mode="area" if s < 1 else "bilinear",
                               recompute_scale_factor=False)
        return x

    def scale_for(self, width: int) -> float:
        """The resize predict applies to an image `width` pixels wide: `predict_scale` when a
        number; with "auto", the training scale (`input_scale`), times training width over
        `width` where the image is wider than the training images, so that a model trained on
        612-pixel images sees a 2448-pixel image at its training pixel scale. Narrower
        images are not enlarged: on 204-pixel `test` scans the shipped UNet scores cordon
        F1 0.933 as they are and 0.556 enlarged 3x (enlarging blurs the edges it learned)."""
        s = self.predict_scale
        if s != "auto":
            return float(s)
        s = float(self.hparams.input_scale)
        if self.train_image_width and width > self.train_image_width:
            return s * self.train_image_width / width
        return s

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        from training.quantize import OBSERVERS_KEY

        if self.int8_observers:
            checkpoint[OBSERVERS_KEY] = self.int8_observers
        if self.train_image_width:
            checkpoint[TRAIN_WIDTH_KEY] = int(self.train_image_width)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        from training.quantize import OBSERVERS_KEY

        self.int8_observers = checkpoint.get(OBSERVERS_KEY)
        self.train_image_width = checkpoint.get(TRAIN_WIDTH_KEY)
        self.weights_set = True  # the checkpoint's weights, not init_weights
        self.__dict__["_int8_net"] = None

    # A run's start hooks come after the Trainer restored a --ckpt_path checkpoint (which
    # sets `weights_set`): only a run without one starts from init_weights.
    def on_predict_start(self) -> None:
        self.load_initial_weights()
        self.use_int8()

    def on_test_start(self) -> None:
        self.load_initial_weights()

    def on_validation_start(self) -> None:
        self.load_initial_weights()

    def on_fit_start(self) -> None:
        self.load_initial_weights()
        # training changes the weights the observers were calibrated on: a checkpoint of
        # this fit is float until it is quantized again; it records the training images'
        # width for predict's "auto" scale
        self.int8_observers = None
        self.__dict__["_int8_net"] = None
        dm = self._trainer.datamodule if self._trainer is not None else None
        if dm is not None and hasattr(dm, "image_width"):
            self.train_image_width = dm.image_width()

    def setup(self, stage: str) -> None:
        if stage == "fit" and self.hparams.class_weights == AUTO_WEIGHTS:
            dm = self.trainer.datamodule if self.trainer is not None else None
            if dm is None or not hasattr(dm, "class_pixel_counts"):
                raise ValueError('class_weights "auto" needs a datamodule with class_pixel_counts')
            w = auto_class_weights(dm.class_pixel_counts("train", len(self.class_names)))
            self.class_weights = torch.tensor(w, dtype=torch.float32, device=self.device)

    def loss(self, logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        if not (mask != F.UNLABELLED).any():  # a crop with no labelled pixel: nothing to learn
            return logits.sum() * 0.0
        kind, w = self.hparams.loss, self.class_weights
        if kind == "focal":
            return focal_loss(logits, mask, w, self.hparams.focal_gamma)
        if kind == "dice":
            return dice_loss(logits, mask, w)
        ce = Fn.cross_entropy(logits, mask, weight=w, ignore_index=F.UNLABELLED)
        return ce + dice_loss(logits, mask, w) if kind == "ce+dice" else ce

    # -- steps --------------------------------------------------------------------------------
    def _step(self, batch: dict, stage: str) -> torch.Tensor:
        logits = self(batch["image"])
        loss = self.loss(logits, batch["mask"])
        self.stats[STAGE_KEY[stage]].update(class_ids(logits), batch["mask"])
        self.log(f"{stage}/loss", loss, on_step=stage == "train", on_epoch=True,
                 prog_bar=True, batch_size=len(batch["image"]), sync_dist=stage != "train")
        return loss

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        return self._step(batch, "train")

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._step(batch, "val")

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._step(batch, "test")

    def _epoch_end(self, stage: str) -> None:
        # torchmetrics' compute() already sums the pixel counts of every DDP rank, so each
        # rank holds the same scores; sync_dist averages equal values (and tells Lightning so)
        s = scores_from_stats(self.stats[STAGE_KEY[stage]].compute())
        self.stats[STAGE_KEY[stage]].reset()
        self.log(f"{stage}/macro_f1", s["macro_f1"].float(), prog_bar=stage != "train",
                 sync_dist=True)
        self.log(f"{stage}/miou", s["miou"].float(), sync_dist=True)
        for i, name in enumerate(self.class_names):
            self.log(f"{stage}/f1_{name}", s["f1"][i].float(), sync_dist=True)
            self.log(f"{stage}/iou_{name}", s["iou"][i].float(), sync_dist=True)
        self.last_scores[stage] = {"macro_f1": float(s["macro_f1"]), "miou": float(s["miou"]),
                                   **{f"f1_{n}": float(s["f1"][i]) for i, n in enumerate(self.class_names)},
                                   **{f"iou_{n}": float(s["iou"][i]) for i, n in enumerate(self.class_names)}}

    def on_train_epoch_end(self) -> None:
        self._epoch_end("train")

    def on_validation_epoch_end(self) -> None:
        self._epoch_end("val")

    def on_test_epoch_end(self) -> None:
        self._epoch_end("test")

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        """Class ids (and optionally probabilities) at the full size of each input image."""
        image = batch["image"]
        size = image.shape[-2:]
        logits = self(self.scaled(image))
        if logits.shape[-2:] != size:
            logits = Fn.interpolate(logits, size=size, mode="bilinear", align_corners=False)
        out = {"ref": batch["ref"], "mask": class_ids(logits).to(torch.uint8)}
        if self.return_probabilities:
            out["prob"] = logits.softmax(1).to(torch.float16)
        return out

    def configure_optimizers(self):
        from vinedata.lightning_cli import adamw_cosine

        return adamw_cosine(self)
