"""Augmentation presets (paper §IV-B1): torchvision.transforms.v2 over image and mask together.

- `geometric`: random blur, rotation, resizing and perspective warping;
- `photometric`: random brightness, contrast, saturation and hue;
- `both`: geometric then photometric; `none`: neither.

Geometric transforms move image and mask together; pixels that come from outside the image
get mask 255 (unlabelled, ignored by the loss) and black in the image. Photometric ones and
the blur touch only the image (v2 passes `tv_tensors.Mask` through them unchanged).
"""

from __future__ import annotations

import torch
from torchvision import tv_tensors
from torchvision.transforms import v2

from vinedata.errors import VineError
from vinedata.format import UNLABELLED

PRESETS = ("none", "geometric", "photometric", "both")
FILL = {tv_tensors.Image: 0, tv_tensors.Mask: UNLABELLED}


def geometric() -> list[v2.Transform]:
    """Blur, rotation, resizing, perspective warping."""
    return [
        v2.RandomApply([v2.GaussianBlur(5, sigma=(0.1, 1.5))], p=0.3),
        v2.RandomAffine(degrees=15, scale=(0.75, 1.33), fill=FILL),
        v2.RandomPerspective(distortion_scale=0.2, p=0.5, fill=FILL),
    ]


def photometric() -> list[v2.Transform]:
    """Brightness, contrast, saturation, hue."""
    return [v2.ColorJitter(brightness=0.3, contrast=0.3, saturation=0.3, hue=0.05)]


def preset(name: str) -> list[v2.Transform]:
    """The transforms of a named preset (without cropping)."""
    if name not in PRESETS:
        raise VineError(f"unknown augmentation preset {name!r}; choose from {', '.join(PRESETS)}")
    return {"none": [], "geometric": geometric(), "photometric": photometric(),
            "both": geometric() + photometric()}[name]


def _warps(ts: list) -> bool:
    return bool(ts) and any(not isinstance(t, v2.ColorJitter) for t in ts)


def first_crop_size(name: str, crop: int | None) -> int:
    """The side of the first random crop `train_transform(name, crop)` takes (0: none)."""
    if not crop:
        return 0
    return int(1.5 * crop) if _warps(preset(name)) else int(crop)


def train_transform(name: str, crop: int | None) -> v2.Compose:
    """A random crop of `crop` x `crop` (padded with 255 where the image is smaller) with the
    preset applied.

    The crop is taken in two steps, a random 1.5x crop first and the centre after the
    preset, so the warps work on a small patch instead of the whole image (18x cheaper on
    612x512 images) while a rotated or zoomed-out view still has real pixels in its corners.
    """
    ts = preset(name)
    if crop:
        if _warps(ts):
            ts = [v2.RandomCrop(first_crop_size(name, crop), pad_if_needed=True, fill=FILL), *ts,
                  v2.CenterCrop(crop)]
        else:
            ts.append(v2.RandomCrop(crop, pad_if_needed=True, fill=FILL))
    return v2.Compose(ts or [v2.Identity()])


def apply(transform: v2.Transform | None, image: torch.Tensor, mask: torch.Tensor):
    """Run a v2 transform on a uint8 (3,H,W) image and its (H,W) mask, as plain tensors."""
    if transform is None:
        return image, mask
    img, m = transform(tv_tensors.Image(image), tv_tensors.Mask(mask))
    return img.as_subclass(torch.Tensor), m.as_subclass(torch.Tensor)
