"""Post-training static int8 quantization of a segmentation network, for CPU prediction.

A checkpoint carries, beside its float weights, the activation ranges its network saw on a
few dozen calibration images (`int8_observers`: the FX observers' state, a few hundred kB).
On the CPU, `SegModule` then predicts with an int8 copy of its network built from the float
weights and those ranges: per-channel int8 weights, int8 activations, oneDNN/FBGEMM kernels
(the `x86` engine). The float network is unchanged, and training, validation and test use
it; only prediction runs int8, and `vine train predict --int8 false` turns that off.

    vine train quantize CKPT CALIBRATION.h5 OUT.ckpt [--images 32] [--scans ...]

Calibrate on images of the training distribution (the shipped checkpoint: its own training
seed), not on the scans to be scored. Measured side by side (`benchmarks/seg_checkpoint.py`,
docs/training.md): 51.7 against 116.4 ms per 612x512 image on this 2-core CPU (2.25x),
the held-out F1 within a few thousandths of the float model's.

This is torch's FX graph-mode quantization (`torch.ao.quantization.quantize_fx`), which
torch marks as moving to `torchao`; it is what the pinned torch ships, and nothing else of
the project depends on it.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path
from typing import Iterable

import torch
import torch.nn as nn

from vinedata.errors import VineError

OBSERVERS_KEY = "int8_observers"  # the checkpoint entry
ENGINE = "x86"
_OBSERVER = "activation_post_process"


def available() -> bool:
    """Whether this torch build has the int8 CPU kernels (`x86`: FBGEMM + oneDNN)."""
    return ENGINE in torch.backends.quantized.supported_engines


def _prepared(net: nn.Module, example: torch.Tensor) -> nn.Module:
    from torch.ao.quantization import get_default_qconfig_mapping
    from torch.ao.quantization.quantize_fx import prepare_fx

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch's notice that FX quantization moves to torchao
        return prepare_fx(copy.deepcopy(net).float().eval(),
                          get_default_qconfig_mapping(ENGINE), (example,))


def calibrate(net: nn.Module, batches: Iterable[torch.Tensor]) -> dict[str, torch.Tensor]:
    """Observer state (activation ranges and histograms) of `net` over `batches` of
    normalised network inputs, (B, 3, H, W) float; the network itself is not changed."""
    it = iter(batches)
    first = next(it, None)
    if first is None:
        raise VineError("int8 calibration needs at least one image")
    prepared = _prepared(net, first)
    with torch.no_grad():
        prepared(first)
        for x in it:
            prepared(x)
    return {k: v.detach().clone() for k, v in prepared.state_dict().items() if _OBSERVER in k}


def int8_network(net: nn.Module, observers: dict[str, torch.Tensor],
                 example: torch.Tensor) -> nn.Module:
    """An int8 copy of `net` (float in, float logits out) from `calibrate`'s state."""
    from torch.ao.quantization.quantize_fx import convert_fx

    if not available():
        raise VineError(f"this torch has no {ENGINE!r} int8 engine "
                        f"(has {', '.join(torch.backends.quantized.supported_engines)})")
    prepared = _prepared(net, example)
    wanted = {k for k in prepared.state_dict() if _OBSERVER in k}
    if wanted != set(observers):
        raise VineError(f"the checkpoint's int8 observers do not match its network "
                        f"({len(wanted - set(observers))} missing, "
                        f"{len(set(observers) - wanted)} unexpected); quantize it again")
    prepared.load_state_dict(observers, strict=False)
    torch.backends.quantized.engine = ENGINE
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return convert_fx(prepared).eval()


def calibration_inputs(model, dataset, images: int = 32, scans: list[str] | None = None):
    """`images` left images spread evenly over `dataset` (every scan, pair and position in
    file order), each resized, normalised and padded as `model`'s predict does before its
    network."""
    from vinedata.torch_data import ScanImages

    ds = ScanImages(dataset, scans)
    n = max(1, min(images, len(ds)))
    for i in torch.linspace(0, len(ds) - 1, n).round().long().unique().tolist():
        yield model.network_input(model.scaled(ds[i]["image"][None]))


def _dataset_attrs(dataset) -> dict:
    """What says how the calibration file was made (its writer and parameters)."""
    import h5py

    with h5py.File(dataset, "r") as f:
        return {k: str(f.attrs[k]) for k in ("created_by", "source", "params") if k in f.attrs}


def quantize_checkpoint(src, dataset, dst, images: int = 32, scans: list[str] | None = None,
                        overwrite: bool = False):
    """Write `dst`: checkpoint `src` with the int8 observers calibrated on `dataset`."""
    from training.predict import load_model
    from training.shipped import resolve_checkpoint
    from vinedata.atomic import atomic_path, check_writable

    if images < 1:
        raise VineError(f"--images must be >= 1, got {images}")
    check_writable(dst, overwrite)
    src = resolve_checkpoint(src)
    model = load_model(src)
    observers = calibrate(model.net, calibration_inputs(model, dataset, images, scans))
    ck = torch.load(src, map_location="cpu", weights_only=False)
    ck[OBSERVERS_KEY] = observers
    card = dict(ck.get("vineskel_card") or {})
    card["int8_calibration"] = {"dataset": Path(dataset).name, "images": images,
                                "scans": list(scans) if scans else None,
                                "dataset_attrs": _dataset_attrs(dataset)}
    ck["vineskel_card"] = card
    with atomic_path(dst, overwrite) as tmp:
        torch.save(ck, tmp)
    return dst
