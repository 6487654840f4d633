"""Post-training static int8 quantization of a segmentation network, for CPU prediction.

A checkpoint carries, beside its float weights, the activation ranges its network saw on a
few dozen calibration images (`int8_observers`: the FX observers' state, a few hundred kB).
On the CPU, `SegModule` then predicts with an int8 copy of its network built from the float
weights and those ranges: per-channel int8 weights, int8 activations (torch's `x86` qconfig),
packed for oneDNN's kernels (`KERNEL_ENGINES`; torch's `x86` engine where a build has no
oneDNN). The float network is unchanged, and training, validation and test use
it; only prediction runs int8, and `vine train predict --int8 false` turns that off.

    vine train quantize CKPT CALIBRATION.h5 OUT.ckpt [--images 32] [--scans ...]

Calibrate on images of the training distribution (the shipped checkpoint: its own training
seed), not on the scans to be scored. Measured side by side (`benchmarks/seg_checkpoint.py`,
docs/training.md), per 612x512 image on 2 CPU cores: 51.7 against 116.4 ms float32 (2.25x) on
an AVX512-VNNI host with the `x86` engine; on an AVX2 host without VNNI the `x86` engine
(FBGEMM) was no faster than float32, oneDNN's kernels took 0.62x its time with the same
predictions. The held-out F1 is within a few thousandths of the float model's.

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
# The observers (and so every quantized checkpoint) follow torch's `x86` qconfig: per-channel
# int8 weights, activations in 7 bits (`reduce_range`), which keeps the u8 x s8 products of
# CPUs without VNNI from saturating.
QCONFIG = "x86"
# The kernels the int8 network is packed for, first supported wins. Same qconfig, same
# numbers: on the AVX2 host of 2026-12-22 oneDNN's predictions equal torch's `x86` engine's
# (FBGEMM there) pixel for pixel, at 0.62x its time (`benchmarks/seg_checkpoint.py`).
KERNEL_ENGINES = ("onednn", "x86")
_OBSERVER = "activation_post_process"


def kernel_engine() -> str | None:
    """The int8 kernel engine this torch build offers (`KERNEL_ENGINES` order), or None."""
    have = torch.backends.quantized.supported_engines
    return next((e for e in KERNEL_ENGINES if e in have), None)


def available() -> bool:
    """Whether this torch build has int8 CPU kernels (oneDNN, or `x86`: FBGEMM + oneDNN)."""
    return kernel_engine() is not None


def _prepared(net: nn.Module, example: torch.Tensor) -> nn.Module:
    from torch.ao.quantization import get_default_qconfig_mapping
    from torch.ao.quantization.quantize_fx import prepare_fx

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch's notice that FX quantization moves to torchao
        return prepare_fx(copy.deepcopy(net).float().eval(),
                          get_default_qconfig_mapping(QCONFIG), (example,))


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
                 example: torch.Tensor, engine: str | None = None) -> nn.Module:
    """An int8 copy of `net` (float in, float logits out) from `calibrate`'s state, its
    weights packed for `engine` (default `kernel_engine()`). The packing decides the
    kernels; torch's global engine setting is left as it was."""
    from torch.ao.quantization.quantize_fx import convert_fx

    engine = engine or kernel_engine()
    have = torch.backends.quantized.supported_engines
    if engine not in have:
        raise VineError(f"this torch has no {engine or KERNEL_ENGINES[0]!r} int8 engine "
                        f"(has {', '.join(have)})")
    prepared = _prepared(net, example)
    wanted = {k for k in prepared.state_dict() if _OBSERVER in k}
    if wanted != set(observers):
        raise VineError(f"the checkpoint's int8 observers do not match its network "
                        f"({len(wanted - set(observers))} missing, "
                        f"{len(set(observers) - wanted)} unexpected); quantize it again")
    prepared.load_state_dict(observers, strict=False)
    before = torch.backends.quantized.engine
    torch.backends.quantized.engine = engine
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            net8 = interpolation_in_float(convert_fx(prepared)).eval()
            net8.int8_engine = engine  # what a masks file records
            return net8
    finally:
        torch.backends.quantized.engine = before


def interpolate_in_float(x: torch.Tensor, *args, **kwargs) -> torch.Tensor:
    """`F.interpolate` of a per-tensor quantized tensor through float32, requantized to its
    own scale and zero point (what the quantized kernel keeps too); a float tensor as is.
    torch's quantized bilinear kernel took 2.4-3.5x the time of this on the UNet's upsampling
    (612x512 image, 16 channels at full size; `benchmarks/seg_checkpoint.py`), and the two
    differ by at most one int8 step (rounding)."""
    import torch.nn.functional as F

    if not x.is_quantized or x.qscheme() != torch.per_tensor_affine:
        return F.interpolate(x, *args, **kwargs)
    y = F.interpolate(x.dequantize(), *args, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch's notice that quantized tensors move to torchao
        return torch.quantize_per_tensor(y, x.q_scale(), x.q_zero_point(), x.dtype)


def interpolation_in_float(gm: torch.fx.GraphModule) -> torch.fx.GraphModule:
    """A converted int8 network with every `F.interpolate` call run by
    `interpolate_in_float`."""
    import torch.nn.functional as F

    hits = 0
    for node in gm.graph.nodes:
        if node.op == "call_function" and node.target is F.interpolate:
            node.target = interpolate_in_float
            hits += 1
    if hits:
        gm.recompile()
    return gm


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
