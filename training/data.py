"""The LightningDataModule over a dataset file's labelled images (paper §IV-B1).

The labelled images are split at random from a seed into train/validation/test (the paper's
70/20/10, by image; `split_by="scan"` keeps every image of a scan in one part, which is the
stricter test on synthetic scans whose seven positions overlap). The split is written to
`split.json` in the run's log folder and saved in every checkpoint (`state_dict`), and a
resumed run refuses a different split. Images are downscaled by `scale` on reading and
training crops are `crop` pixels square, which is what makes CPU training feasible.

Rare classes (post, cordon, leaf, sign: a few per cent of the pixels or less) are seen in
few random crops; with `rare_crops` = p a training crop is, with probability p, placed
around a random pixel of one of the `rare_classes` present in the image (the class drawn
uniformly among them), so every batch shows their edges.
"""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import numpy as np
import torch
import torch.nn.functional as Fn
from torch.utils.data import DataLoader, Dataset, Subset

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.store import VineFile
from vinedata.torch_data import ImageRef, LabelledImages, ScanImages, labelled_images

from training.augment import PRESETS, apply, first_crop_size, train_transform

STAGES = ("train", "val", "test")


def split_images(refs: list[ImageRef], fractions=(0.7, 0.2, 0.1), seed: int = 0,
                 by: str = "image") -> dict[str, list[ImageRef]]:
    """Seeded random train/val/test split of images, by image or by whole scan."""
    if by not in ("image", "scan"):
        raise VineError(f"split_by must be 'image' or 'scan', got {by!r}")
    if len(fractions) != 3 or min(fractions) < 0 or abs(sum(fractions) - 1) > 1e-6:
        raise VineError(f"split fractions must be three non-negative numbers summing to 1, "
                        f"got {list(fractions)}")
    units = sorted({r.scan_id for r in refs}) if by == "scan" else list(refs)
    n = len(units)
    if n < 3:
        raise VineError(f"need at least 3 {by}s with labels to split, found {n}")
    order = np.random.default_rng(seed).permutation(n)
    n_val = max(1, round(fractions[1] * n)) if fractions[1] > 0 else 0
    n_test = max(1, round(fractions[2] * n)) if fractions[2] > 0 else 0
    n_train = n - n_val - n_test
    if n_train < 1:
        raise VineError(f"too few {by}s ({n}) for a {list(fractions)} split")
    parts = {"train": order[:n_train], "val": order[n_train:n_train + n_val],
             "test": order[n_train + n_val:]}
    if by == "image":
        return {k: sorted((units[i] for i in idx), key=str) for k, idx in parts.items()}
    return {k: [r for r in refs if r.scan_id in {units[i] for i in idx}] for k, idx in parts.items()}


def crop_around(image: torch.Tensor, mask: torch.Tensor, classes: list[int], size: int,
                keep: int, generator: torch.Generator | None = None):
    """A `size` x `size` window of image (3,H,W) and mask (H,W) holding a random pixel of one
    of `classes` (drawn uniformly among those present) within its central `keep` x `keep`
    part (what a later centre crop keeps); padded with 0 / 255 at the image border. None
    when no pixel of `classes` is in the mask."""
    present = [c for c in classes if bool((mask == c).any())]
    if not present:
        return None
    c = present[int(torch.randint(len(present), (1,), generator=generator))]
    ys, xs = torch.nonzero(mask == c, as_tuple=True)
    k = int(torch.randint(len(ys), (1,), generator=generator))
    # the pixel lands uniformly inside the kept centre: offset in [-(keep-1)/2, (keep-1)/2]
    off = torch.randint(keep, (2,), generator=generator) - (keep - 1) // 2
    y0 = int(ys[k]) - size // 2 + int(off[0])
    x0 = int(xs[k]) - size // 2 + int(off[1])
    h, w = mask.shape
    pad = (max(0, -x0), max(0, x0 + size - w), max(0, -y0), max(0, y0 + size - h))
    if any(pad):
        image = Fn.pad(image, pad, value=0)
        mask = Fn.pad(mask, pad, value=F.UNLABELLED)
        y0, x0 = y0 + pad[2], x0 + pad[0]
    return image[:, y0:y0 + size, x0:x0 + size], mask[y0:y0 + size, x0:x0 + size]


class Transformed(Dataset):
    """A LabelledImages dataset with a v2 transform applied to image and mask together;
    with `rare_crops` > 0, that share of items is first cut around a rare-class pixel to the
    size of the transform's first random crop (`pre_crop`, which then has nothing to move)."""

    def __init__(self, ds: LabelledImages, transform=None, rare_crops: float = 0.0,
                 rare_classes: list[int] = (), pre_crop: int = 0, keep: int = 0):
        self.ds, self.transform = ds, transform
        self.rare_crops, self.rare_classes = float(rare_crops), list(rare_classes)
        self.pre_crop, self.keep = int(pre_crop), int(keep or pre_crop)

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> dict:
        item = self.ds[i]
        if self.rare_crops > 0 and self.pre_crop and float(torch.rand(())) < self.rare_crops:
            cut = crop_around(item["image"], item["mask"], self.rare_classes, self.pre_crop,
                              self.keep)
            if cut is not None:
                item["image"], item["mask"] = cut
        item["image"], item["mask"] = apply(self.transform, item["image"], item["mask"])
        return item


def pad_collate(items: list[dict]) -> dict:
    """Stack items, padding images with 0 and masks with 255 to the largest size."""
    h = max(it["image"].shape[-2] for it in items)
    w = max(it["image"].shape[-1] for it in items)
    out = {"ref": [it["ref"] for it in items],
           "size": torch.tensor([it["image"].shape[-2:] for it in items])}
    out["image"] = torch.stack([Fn.pad(it["image"], (0, w - it["image"].shape[-1],
                                                     0, h - it["image"].shape[-2])) for it in items])
    if "mask" in items[0]:
        out["mask"] = torch.stack([Fn.pad(it["mask"], (0, w - it["mask"].shape[-1],
                                                       0, h - it["mask"].shape[-2]),
                                          value=F.UNLABELLED) for it in items])
    return out


class VineDataModule(L.LightningDataModule):
    """Labelled images of one dataset file for fit/validate/test; all images for predict.

    Args:
        path: the dataset file (.h5).
        scale: downscaling applied on reading (0.5 = half width and height).
        crop: side of the square random training crop, in scaled pixels (0 = whole image).
        augment: augmentation preset for training: none, geometric, photometric or both.
        batch_size: training batch size (validation/test/predict use whole images, one by one
            unless they share a size).
        num_workers: DataLoader worker processes.
        seed: seed of the split.
        split: train/val/test fractions.
        split_by: "image" (the paper) or "scan".
        pairs: which camera pairs' images to use.
        predict_scans: scans to predict (all when empty).
        rare_crops: share of training crops placed around a pixel of a rare class (0..1).
        rare_classes: the classes those crops look for (names).
        cache_mb: MB of decoded, scaled images each DataLoader worker keeps for the next
            epochs (0 = read every image every time).
    """

    def __init__(self, path: str, scale: float = 0.5, crop: int = 128, augment: str = "geometric",
                 batch_size: int = 8, num_workers: int = 0, seed: int = 0,
                 split: tuple[float, float, float] = (0.7, 0.2, 0.1), split_by: str = "image",
                 pairs: tuple[str, ...] = F.PAIRS, predict_scans: list[str] | None = None,
                 rare_crops: float = 0.0,
                 rare_classes: tuple[str, ...] = ("cordon", "post", "leaf", "sign"),
                 cache_mb: float = 256.0):
        super().__init__()
        if not 0 <= rare_crops <= 1:
            raise VineError(f"rare_crops must be a share in [0, 1], got {rare_crops}")
        unknown = [c for c in rare_classes if c not in F.CLASSES]
        if unknown:
            raise VineError(f"unknown class {unknown[0]!r} in rare_classes; choose from "
                            f"{', '.join(F.CLASSES)}")
        if augment not in PRESETS:
            raise VineError(f"unknown augmentation preset {augment!r}; choose from {', '.join(PRESETS)}")
        bad = [p for p in pairs if p not in F.PAIRS]
        if bad:
            raise VineError(f"unknown camera pair {bad[0]!r}; choose from {', '.join(F.PAIRS)}")
        self.save_hyperparameters()
        self.path = str(path)
        self.scale, self.crop, self.augment = float(scale), int(crop), augment
        self.batch_size, self.num_workers, self.seed = int(batch_size), int(num_workers), int(seed)
        self.fractions, self.split_by, self.pairs = tuple(split), split_by, tuple(pairs)
        self.predict_scans = list(predict_scans or [])
        self.rare_crops = float(rare_crops)
        self.rare_classes = [F.CLASSES.index(c) for c in rare_classes]
        if not cache_mb >= 0:
            raise VineError(f"cache_mb must be >= 0, got {cache_mb}")
        self.cache_mb = float(cache_mb)
        self.split: dict[str, list[ImageRef]] | None = None
        self._restored: dict | None = None

    # -- the split ------------------------------------------------------------------------
    def make_split(self) -> dict[str, list[ImageRef]]:
        if self.split is None:
            with VineFile(self.path) as vf:
                refs = labelled_images(vf, self.pairs)
            if not refs:
                raise VineError(f"{self.path}: no labelled images to train on")
            self.split = split_images(refs, self.fractions, self.seed, self.split_by)
        return self.split

    def split_record(self) -> dict:
        split = self.make_split()
        return {"dataset": self.path, "seed": self.seed, "fractions": list(self.fractions),
                "split_by": self.split_by, **{k: [str(r) for r in v] for k, v in split.items()}}

    def state_dict(self) -> dict:
        return {"split": self.split_record()} if self.split is not None else {}

    def load_state_dict(self, state: dict) -> None:
        """Called on resume (after setup): the checkpoint's split must be this run's split."""
        self._restored = state.get("split")
        if self._restored is not None and self.split is not None:
            self._check_restored()

    def _check_restored(self) -> None:
        rec = self.split_record()
        for k in STAGES:
            if self._restored.get(k) != rec[k]:
                raise VineError(f"{self.path}: the {k} split differs from the one in the "
                                f"checkpoint (other seed, fractions or dataset?)")

    def image_width(self) -> int:
        """Width in pixels of the file's full-size images (of its first labelled image)."""
        with VineFile(self.path) as vf:
            refs = labelled_images(vf, self.pairs)
            if not refs:
                raise VineError(f"{self.path}: no labelled images")
            return int(vf.scan(refs[0].scan_id).image_shape(refs[0].pair)[1])

    def setup(self, stage: str) -> None:
        if stage == "predict":
            self.predict_set = ScanImages(self.path, self.predict_scans or None, self.pairs)
            return
        split = self.make_split()
        rec = self.split_record()
        if self._restored is not None:
            self._check_restored()
        kw = dict(path=self.path, scale=self.scale)
        self.sets = {
            "train": Transformed(LabelledImages(refs=split["train"], cache_mb=self.cache_mb, **kw),
                                 train_transform(self.augment, self.crop),
                                 rare_crops=self.rare_crops, rare_classes=self.rare_classes,
                                 pre_crop=first_crop_size(self.augment, self.crop),
                                 keep=self.crop),
            "val": Transformed(LabelledImages(refs=split["val"], **kw)) if split["val"] else None,
            "test": Transformed(LabelledImages(refs=split["test"], **kw)) if split["test"] else None,
        }
        log_dir = getattr(self.trainer, "log_dir", None) if self.trainer else None
        if log_dir and (self.trainer is None or self.trainer.is_global_zero):
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            (Path(log_dir) / "split.json").write_text(json.dumps(rec, indent=1))

    def class_pixel_counts(self, stage: str = "train", num_classes: int = len(F.CLASSES)) -> list[int]:
        """Labelled pixels per class in one part of the split (at the training scale)."""
        counts = np.zeros(num_classes, np.int64)
        ds = LabelledImages(self.path, refs=self.make_split()[stage], scale=self.scale)
        for ref in ds.refs:
            _, mask = ds.read(ref)
            m = mask[mask != F.UNLABELLED]
            counts += np.bincount(m.ravel(), minlength=num_classes)[:num_classes]
        return counts.tolist()

    # -- loaders ----------------------------------------------------------------------------
    def _loader(self, ds, batch_size: int, shuffle: bool) -> DataLoader:
        return DataLoader(ds, batch_size=batch_size, shuffle=shuffle, num_workers=self.num_workers,
                          collate_fn=pad_collate, persistent_workers=self.num_workers > 0,
                          drop_last=False)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.sets["train"], self.batch_size, True)

    def val_dataloader(self) -> DataLoader:
        if self.sets["val"] is None:
            raise VineError(f"{self.path}: the split has no validation images")
        return self._loader(Subset(self.sets["val"], self.val_order()), 1, False)

    def val_order(self) -> list[int]:
        """The validation images in a seeded spread order: a `--trainer.limit_val_batches N`
        validates on N images from every validation scan. (In split order, scan by scan,
        the shipped configs' 20 batches were the first scan and a half of five, and no
        sign pixel among them.)"""
        n = len(self.sets["val"])
        return np.random.default_rng([int(self.seed), 0x7A1]).permutation(n).tolist()

    def test_dataloader(self) -> DataLoader:
        if self.sets["test"] is None:
            raise VineError(f"{self.path}: the split has no test images")
        return self._loader(self.sets["test"], 1, False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader(self.predict_set, 1, False)
