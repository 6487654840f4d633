"""§IV-B2 dilation for precision: keep only the cane pixels near the cane mask's centre line.

Segmentation errors sit at cane edges, so the 2-D skeleton of the cane mask grown by a
cutoff (and kept within the mask) is more precise than the mask itself; the clouds use
it (`vine data clouds --dilate PX`), and so does mask prediction (`vine train predict`).
`degrade_edges` and `dilation_precision_curve` measure the gain on masks of known truth.
"""

from __future__ import annotations

import numpy as np

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.scores import precision, recall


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


__all__ = ["apply_dilation", "degrade_edges", "dilate_for_precision", "dilation_precision_curve"]
