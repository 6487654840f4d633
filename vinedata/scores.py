"""Pixel scores of class masks: precision and recall of a boolean mask, and per-class scores of
a masks file against the dataset's labels (precision, recall and F1 by scikit-learn)."""

from __future__ import annotations

import os

import numpy as np

from vinedata import format as F
from vinedata.errors import VineError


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


def confusion(truth: np.ndarray, pred: np.ndarray, n_classes: int = len(F.CLASSES)) -> np.ndarray:
    """(C, C) pixel counts, truth x prediction, over pixels whose ids are both below C."""
    truth, pred = np.asarray(truth), np.asarray(pred)
    ok = (truth < n_classes) & (pred < n_classes)  # 255 (unlabelled, discarded) in either
    return np.bincount(truth[ok].astype(np.int64) * n_classes + pred[ok],
                       minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def class_scores(conf: np.ndarray, names=F.CLASSES) -> dict[str, dict]:
    """Per-class precision, recall, F1 and true pixel count from a confusion matrix, and the
    macro F1 over the classes present (in the truth or the prediction).

    The counts are handed to `sklearn.metrics.precision_recall_fscore_support` as one
    weighted sample per (truth, prediction) cell, so a scan's millions of pixels are
    scored exactly without being passed one by one; a class absent from both gets NaN.
    """
    from sklearn.metrics import precision_recall_fscore_support

    conf = np.asarray(conf, np.int64)
    n = len(names)
    t, p = np.divmod(np.arange(n * n), n)
    w = conf.reshape(-1)
    if not w.any():  # sklearn refuses an all-zero weighting
        nan = float("nan")
        out = {c: {"precision": nan, "recall": nan, "f1": nan, "pixels": 0} for c in names}
        out["macro"] = {"f1": nan}
        return out
    prec, rec, f1, _ = precision_recall_fscore_support(
        t, p, labels=np.arange(n), sample_weight=w, average=None, zero_division=np.nan)
    pixels = conf.sum(axis=1)
    out = {name: {"precision": float(prec[i]), "recall": float(rec[i]), "f1": float(f1[i]),
                  "pixels": int(pixels[i])} for i, name in enumerate(names)}
    present = [v["f1"] for v in out.values() if not np.isnan(v["f1"])]
    out["macro"] = {"f1": float(np.mean(present)) if present else float("nan")}
    return out


def mask_scores(dataset_path: str | os.PathLike, masks_path: str | os.PathLike) -> dict[str, dict]:
    """Per-class precision, recall and F1 of a masks file against the dataset's labels.

    Counted over every labelled pixel of every scan in the masks file (255 in either is
    left out). A class absent from both prediction and truth gets NaN and is left out of
    the macro mean, as in training's metrics.
    """
    from vinedata.masks import masks_scan_ids, read_masks
    from vinedata.provenance import check_derived_of
    from vinedata.store import VineFile

    check_derived_of(masks_path, dataset_path)  # another dataset's masks score nonsense
    n = len(F.CLASSES)
    conf = np.zeros((n, n), np.int64)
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
                conf += confusion(truth, pred, n)
    return class_scores(conf)


__all__ = ["class_scores", "confusion", "mask_scores", "precision", "recall"]
