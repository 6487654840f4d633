"""Class masks: the §IV-B2 dilation for precision, and reading and writing masks files.

A masks file (written by `vine train predict`) is a derived vinedata file with root attr
`kind="masks"` holding `/scans/<id>/masks/<pair>` uint8 (7, H, W) class ids and optionally
`/scans/<id>/probabilities/<pair>` float16 (7, C, H, W) (DESIGN.md, "File formats").
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import h5py
import numpy as np

from vinedata import format as F
from vinedata.atomic import sha256_file
from vinedata.errors import FormatError, VineError

KIND = "masks"


# --- §IV-B2 dilation for precision -------------------------------------------------------

def dilate_for_precision(cane_mask: np.ndarray, cutoff_px: float) -> np.ndarray:
    """Dilation for precision (§IV-B2): the mask's 2-D skeleton grown by `cutoff_px`, within the mask."""
    from skimage.morphology import disk, skeletonize
    from scipy import ndimage

    mask = np.asarray(cane_mask, bool)
    if mask.ndim != 2:
        raise VineError(f"cane mask must be 2-D (H, W), got shape {mask.shape}")
    if cutoff_px < 0:
        raise VineError(f"dilation cutoff must be >= 0 pixels, got {cutoff_px}")
    if not mask.any():
        return mask.copy()
    skel = skeletonize(mask)
    r = int(np.floor(cutoff_px))
    # Dilation by a disk of radius r (skimage's disk: x^2 + y^2 <= r^2), done with scipy's
    # binary dilation, which is several times faster than skimage's on full-size images.
    grown = ndimage.binary_dilation(skel, structure=disk(r).astype(bool)) if r > 0 else skel
    # The intersection keeps the result inside the original mask: the step only discards
    # edge pixels, it never adds any (the paper's point: errors sit at cane edges).
    return grown & mask


def apply_dilation(classes: np.ndarray, cutoff_px: float, cane: int = F.CANE,
                   discarded: int = F.UNLABELLED) -> np.ndarray:
    """Dilation for precision on a class mask (H, W): cane pixels it discards become `discarded`."""
    classes = np.asarray(classes)
    cane_mask = classes == cane
    keep = dilate_for_precision(cane_mask, cutoff_px)
    out = classes.copy()
    # Discarded cane edges are not claimed as background: they are marked unknown (255), so
    # they leave the cane cloud without entering any other class's.
    out[cane_mask & ~keep] = discarded
    return out


def precision(pred: np.ndarray, truth: np.ndarray) -> float:
    """Precision of a boolean prediction against a boolean truth (NaN when nothing predicted)."""
    pred = np.asarray(pred, bool)
    n = int(pred.sum())
    return float((pred & np.asarray(truth, bool)).sum() / n) if n else float("nan")


def recall(pred: np.ndarray, truth: np.ndarray) -> float:
    """Recall of a boolean prediction against a boolean truth (NaN when the truth is empty)."""
    truth = np.asarray(truth, bool)
    n = int(truth.sum())
    return float((np.asarray(pred, bool) & truth).sum() / n) if n else float("nan")


def degrade_edges(mask: np.ndarray, rng: np.random.Generator, offset_px: float = 1.0,
                  amplitude_px: float = 1.5, smooth_px: float = 3.0) -> np.ndarray:
    """A boolean mask with segmentation-like errors at its edges (centres kept correct).

    The boundary moves outwards by `offset_px` plus a smooth random field (standard deviation
    `amplitude_px`, correlation length about `smooth_px`), so edges wobble, bulge and thin as
    a network's predictions do, while pixels deep inside stay right. Used to measure the
    dilation step's precision gain on synthetic masks whose truth is known.
    """
    from scipy import ndimage

    mask = np.asarray(mask, bool)
    if not mask.any():
        return mask.copy()
    signed = ndimage.distance_transform_edt(~mask) - ndimage.distance_transform_edt(mask)
    field = ndimage.gaussian_filter(rng.standard_normal(mask.shape), smooth_px)
    field /= max(float(field.std()), 1e-12)
    return signed <= offset_px + amplitude_px * field


def dilation_precision_curve(pred_masks, true_masks, cutoffs=(1, 2, 3, 4, 5),
                             cane: int = F.CANE) -> dict:
    """Cane precision and recall before and after dilation for each cutoff, per image and mean.

    `pred_masks` and `true_masks` are iterables of (H, W) class masks (or boolean cane masks).
    Pixels that are unlabelled (255) in the truth are left out of both.
    """
    rows = {"original": [], **{int(c): [] for c in cutoffs}}
    rec = {"original": [], **{int(c): [] for c in cutoffs}}
    for pred, true in zip(pred_masks, true_masks):
        pred, true = np.asarray(pred), np.asarray(true)
        if pred.shape != true.shape:
            raise VineError(f"predicted mask {pred.shape} and truth {true.shape} differ in size")
        known = true != F.UNLABELLED if true.dtype != bool else np.ones(true.shape, bool)
        p = (pred == cane if pred.dtype != bool else pred) & known
        t = (true == cane if true.dtype != bool else true) & known
        rows["original"].append(precision(p, t))
        rec["original"].append(recall(p, t))
        for c in cutoffs:
            d = dilate_for_precision(p, c)
            rows[int(c)].append(precision(d, t))
            rec[int(c)].append(recall(d, t))

    def _stats(v):
        v = np.asarray(v, float)
        v = v[np.isfinite(v)]
        return {"mean": float(v.mean()) if v.size else float("nan"),
                "std": float(v.std()) if v.size else float("nan"), "n": int(v.size)}

    return {str(k): {"precision": _stats(rows[k]), "recall": _stats(rec[k])} for k in rows}


# --- masks files --------------------------------------------------------------------------

def _open_masks(path: str | os.PathLike) -> h5py.File:
    from vinedata.store import open_derived

    return open_derived(path, KIND, "expected a file from 'vine train predict'")


def masks_scan_ids(path: str | os.PathLike) -> list[str]:
    """Scan ids held by a masks file."""
    with _open_masks(path) as f:
        return sorted(f[F.SCANS].keys()) if F.SCANS in f else []


def read_masks(path: str | os.PathLike, scan_id: str, pair: str) -> np.ndarray:
    """One pair's predicted class masks (7, H, W) uint8 from a masks file."""
    with _open_masks(path) as f:
        p = F.mask_path(scan_id, pair)
        if p not in f:
            raise VineError(f"{path}: no masks for scan {scan_id} pair {pair!r}")
        m = f[p][()]
    if m.ndim != 3 or m.shape[0] != F.N_POSITIONS:
        raise FormatError(f"{path}: scan {scan_id} pair {pair}: masks have shape {m.shape}, "
                          f"expected ({F.N_POSITIONS}, H, W)")
    return m.astype(np.uint8, copy=False)


def read_probabilities(path: str | os.PathLike, scan_id: str, pair: str) -> np.ndarray | None:
    """One pair's class probabilities (7, C, H, W) float16, or None when not stored."""
    with _open_masks(path) as f:
        p = F.probabilities_path(scan_id, pair)
        return f[p][()] if p in f else None


class MasksWriter:
    """Write a masks file atomically, one (scan, pair) at a time (for datasets too big to hold).

    with MasksWriter("masks.h5", "dataset.h5", params={...}) as w:
        w.add("scan000", "side", masks_7hw)

    Every mask is checked against its image in the dataset (same scan, pair and size), so a
    masks file always lines up pixel for pixel with the dataset it names.
    """

    def __init__(self, out: str | os.PathLike, dataset_path: str | os.PathLike, params: dict,
                 overwrite: bool = False, created_by: str = "vine train predict"):
        self.out = Path(out)
        self.dataset_path = Path(dataset_path)
        self.params = params
        self.overwrite = overwrite
        self.created_by = created_by
        self._cm = None
        self._f: h5py.File | None = None
        self._ds = None

    def __enter__(self) -> "MasksWriter":
        from vinedata.store import VineFile, atomic_h5, write_root_attrs

        self._ds = VineFile(self.dataset_path)
        digest = sha256_file(self.dataset_path)
        self._cm = atomic_h5(self.out, self.overwrite)
        self._f = self._cm.__enter__()
        write_root_attrs(self._f, source=self._ds.source, params=self.params,
                         created_by=self.created_by,
                         extra={F.A_KIND: KIND, F.A_DATASET: str(self.dataset_path),
                                F.A_DATASET_SHA256: digest})
        return self

    def add(self, scan_id: str, pair: str, masks: np.ndarray,
            probabilities: np.ndarray | None = None) -> None:
        """Check one pair's masks (7, H, W) (and probabilities (7, C, H, W)) and write them."""
        assert self._f is not None and self._ds is not None, "writer is not open"
        if scan_id not in set(self._ds.scan_ids):
            raise VineError(f"masks for scan {scan_id}: no such scan in {self.dataset_path}")
        sc = self._ds.scan(scan_id)
        if pair not in sc.pairs:
            raise VineError(f"masks for scan {scan_id} pair {pair!r}: the dataset has no "
                            f"images for that pair")
        h, w = sc.image_shape(pair)
        m = np.asarray(masks)
        if m.shape != (F.N_POSITIONS, h, w):
            raise VineError(f"masks for scan {scan_id} pair {pair}: shape {m.shape} differs "
                            f"from the images' ({F.N_POSITIONS}, {h}, {w})")
        if m.dtype.kind not in "ui" or (m.size and (int(m.max()) > 255 or int(m.min()) < 0)):
            raise VineError(f"masks for scan {scan_id} pair {pair}: expected class ids 0..255, "
                            f"got dtype {m.dtype}")
        m = m.astype(np.uint8)
        from vinedata.store import ensure_room

        ensure_room(self._f, m.nbytes + (0 if probabilities is None else
                                          np.asarray(probabilities).size * 2))
        self._f.create_dataset(F.mask_path(scan_id, pair), data=m,
                               chunks=F.image_chunks(m.shape), compression=F.COMPRESSION)
        if probabilities is not None:
            pr = np.asarray(probabilities)
            if pr.ndim != 4 or pr.shape[0] != F.N_POSITIONS or pr.shape[2:] != (h, w):
                raise VineError(f"probabilities for scan {scan_id} pair {pair}: shape "
                                f"{pr.shape}, expected ({F.N_POSITIONS}, C, {h}, {w})")
            pr = pr.astype(np.float16)
            self._f.create_dataset(F.probabilities_path(scan_id, pair), data=pr,
                                   chunks=F.image_chunks(pr.shape), compression=F.COMPRESSION)

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._ds is not None:
            self._ds.close()
        assert self._cm is not None, "writer is not open"
        cm, self._cm, self._f = self._cm, None, None
        return bool(cm.__exit__(exc_type, exc, tb))


def write_masks_file(out: str | os.PathLike, dataset_path: str | os.PathLike,
                     masks: Mapping[str, Mapping[str, np.ndarray]], params: dict,
                     probabilities: Mapping[str, Mapping[str, np.ndarray]] | None = None,
                     overwrite: bool = False, created_by: str = "vine train predict") -> Path:
    """Write a masks file atomically: masks[scan_id][pair] -> uint8 (7, H, W) class ids."""
    with MasksWriter(out, dataset_path, params, overwrite=overwrite,
                     created_by=created_by) as w:
        for sid in sorted(masks):
            for pair, m in masks[sid].items():
                pr = ((probabilities or {}).get(sid) or {}).get(pair)
                w.add(sid, pair, m, pr)
    return Path(out)


__all__ = ["KIND", "dilate_for_precision", "apply_dilation", "precision", "recall",
           "degrade_edges", "dilation_precision_curve", "masks_scan_ids", "read_masks",
           "read_probabilities", "MasksWriter", "write_masks_file"]


def mask_scores(dataset_path: str | os.PathLike, masks_path: str | os.PathLike) -> dict[str, dict]:
    """Per-class precision, recall and F1 of a masks file against the dataset's labels.

    Counted over every labelled pixel of every scan in the masks file (255 in either is
    left out). A class absent from both prediction and truth gets NaN and is left out of
    the macro mean, as in training's metrics.
    """
    from vinedata.store import VineFile

    n = len(F.CLASSES)
    conf = np.zeros((n, n), np.int64)  # truth x prediction
    with VineFile(dataset_path) as vf:
        for sid in masks_scan_ids(masks_path):
            scan = vf.scan(sid)
            for pair in scan.pairs:
                if not scan.has_labels(pair):
                    continue
                truth = scan.labels(pair)
                pred = read_masks(masks_path, sid, pair)
                if pred.shape != truth.shape:
                    raise VineError(f"{masks_path}: scan {sid} pair {pair}: masks {pred.shape} "
                                    f"differ from the labels {truth.shape}")
                ok = (truth < n) & (pred < n)
                conf += np.bincount(truth[ok].astype(np.int64) * n + pred[ok],
                                    minlength=n * n).reshape(n, n)
    tp = np.diag(conf).astype(float)
    pred_n, true_n = conf.sum(0).astype(float), conf.sum(1).astype(float)
    out: dict[str, dict] = {}
    with np.errstate(invalid="ignore", divide="ignore"):
        p, r = tp / pred_n, tp / true_n
        f1 = 2 * tp / (pred_n + true_n)
    for i, name in enumerate(F.CLASSES):
        out[name] = {"precision": float(p[i]), "recall": float(r[i]), "f1": float(f1[i]),
                     "pixels": int(true_n[i])}
    present = [v["f1"] for v in out.values() if not np.isnan(v["f1"])]
    out["macro"] = {"f1": float(np.mean(present)) if present else float("nan")}
    return out
