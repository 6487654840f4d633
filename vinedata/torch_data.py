"""PyTorch Datasets over a vinedata file: labelled images with their masks, and every image
of every scan (for prediction). Files are opened lazily, so both work in DataLoader workers.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.store import VineFile


@dataclass(frozen=True)
class ImageRef:
    """One image of a scan: the left image of `pair` at slider position `pos`."""

    scan_id: str
    pair: str
    pos: int

    def __str__(self) -> str:
        return f"{self.scan_id}/{self.pair}/{self.pos}"


def labelled_images(vf: VineFile, pairs: tuple[str, ...] = F.PAIRS) -> list[ImageRef]:
    """Every labelled image of the file, in scan, pair, position order."""
    refs = []
    for scan in vf.scans():
        for pair in scan.pairs:
            if pair in pairs:
                refs += [ImageRef(scan.scan_id, pair, int(p)) for p in np.flatnonzero(scan.labelled(pair))]
    return refs


def all_images(vf: VineFile, scan_ids: list[str] | None = None,
               pairs: tuple[str, ...] = F.PAIRS) -> list[ImageRef]:
    """Every left image of the chosen scans (all scans by default)."""
    refs = []
    for sid in scan_ids or vf.scan_ids:
        scan = vf.scan(sid)
        for pair in scan.pairs:
            if pair in pairs:
                n = vf.h5[F.image_path(sid, pair, "left")].shape[0]
                refs += [ImageRef(sid, pair, p) for p in range(n)]
    return refs


def resize_pair(image: np.ndarray, mask: np.ndarray | None, scale: float):
    """Downscale an image (area averaging) and its mask (nearest, so ids stay ids)."""
    if scale == 1.0:
        return image, mask
    h, w = image.shape[:2]
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    image = cv2.resize(image, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    if mask is not None:
        mask = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
    return image, mask


class LabelledImages(Dataset):
    """Labelled images and masks: item = {"image": uint8 (3,H,W), "mask": int64 (H,W), "ref"}.

    `scale` downsizes both on reading (CPU training); 255 stays 255 (ignored by the loss).
    `cache_mb`: each process (each DataLoader worker) keeps up to this many MB of images
    read, decoded and scaled, least recently used dropped first; training reads every image
    once per epoch, so from the second epoch on a cached image costs no read or PNG decode.
    """

    def __init__(self, path: str | os.PathLike, refs: list[ImageRef] | None = None,
                 scale: float = 1.0, pairs: tuple[str, ...] = F.PAIRS, cache_mb: float = 0.0):
        if not cache_mb >= 0:
            raise VineError(f"cache_mb must be >= 0, got {cache_mb}")
        self.cache_bytes = int(cache_mb * 2**20)
        self._cache: OrderedDict[ImageRef, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._cached = 0
        self.vf = VineFile(path)
        self.refs = list(refs) if refs is not None else labelled_images(self.vf, pairs)
        if not self.refs:
            raise VineError(f"{path}: no labelled images")
        if not 0 < scale <= 4:
            raise VineError(f"scale must be in (0, 4], got {scale}")
        self.scale = float(scale)

    def __len__(self) -> int:
        return len(self.refs)

    def read(self, ref: ImageRef) -> tuple[np.ndarray, np.ndarray]:
        hit = self._cache.get(ref)
        if hit is not None:
            self._cache.move_to_end(ref)
            return hit
        image, mask = self._read(ref)
        size = image.nbytes + mask.nbytes
        if size <= self.cache_bytes:
            while self._cached + size > self.cache_bytes:
                _, (i, m) = self._cache.popitem(last=False)
                self._cached -= i.nbytes + m.nbytes
            self._cache[ref] = (image, mask)
            self._cached += size
        return image, mask

    def _read(self, ref: ImageRef) -> tuple[np.ndarray, np.ndarray]:
        scan = self.vf.scan(ref.scan_id)
        image = scan.image(ref.pair, "left", ref.pos)
        mask = scan.labels(ref.pair, ref.pos)
        if image.ndim != 3 or image.shape[2] != 3:
            raise VineError(f"{self.vf.path}: image {ref}: expected (H, W, 3), got {image.shape}")
        if mask.shape != image.shape[:2]:
            raise VineError(f"{self.vf.path}: image {ref}: mask {mask.shape} does not match "
                            f"image {image.shape[:2]}")
        bad = (mask >= len(F.CLASSES)) & (mask != F.UNLABELLED)
        if bad.any():
            raise VineError(f"{self.vf.path}: image {ref}: mask holds class id "
                            f"{int(mask[bad][0])}, not one of 0..{len(F.CLASSES) - 1} or 255")
        return resize_pair(image, mask, self.scale)

    def __getitem__(self, i: int) -> dict:
        ref = self.refs[i]
        image, mask = self.read(ref)
        return {"image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))),
                "mask": torch.from_numpy(mask.astype(np.int64)), "ref": str(ref)}


class ScanImages(Dataset):
    """Every left image of the chosen scans at full size, for prediction:
    item = {"image": uint8 (3,H,W), "ref": "scan/pair/pos"}."""

    def __init__(self, path: str | os.PathLike, scan_ids: list[str] | None = None,
                 pairs: tuple[str, ...] = F.PAIRS):
        self.vf = VineFile(path)
        missing = [s for s in scan_ids or [] if s not in self.vf.scan_ids]
        if missing:
            raise VineError(f"{path}: no scan {missing[0]!r}")
        self.refs = all_images(self.vf, scan_ids, pairs)
        if not self.refs:
            raise VineError(f"{path}: no images")

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, i: int) -> dict:
        ref = self.refs[i]
        image = self.vf.scan(ref.scan_id).image(ref.pair, "left", ref.pos)
        if image.ndim != 3 or image.shape[2] != 3:
            raise VineError(f"{self.vf.path}: image {ref}: expected (H, W, 3), got {image.shape}")
        return {"image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))),
                "ref": str(ref)}


def parse_ref(s: str) -> ImageRef:
    scan_id, pair, pos = s.rsplit("/", 2)
    return ImageRef(scan_id, pair, int(pos))


__all__ = ["ImageRef", "LabelledImages", "ScanImages", "all_images", "labelled_images",
           "parse_ref", "resize_pair"]
