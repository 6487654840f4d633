"""Summaries of dataset files (what `vine data info` prints)."""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from vinedata import format as F
from vinedata.store import VineFile


def summarize(path: str | os.PathLike) -> dict[str, Any]:
    """A JSON-ready summary of a dataset file."""
    vf = VineFile(path)
    attrs = vf.attrs
    scans = []
    for s in vf.scans():
        pairs = {}
        for pair in s.pairs:
            pairs[pair] = {
                "positions": int(vf.h5[F.image_path(s.scan_id, pair, "left")].shape[0]),
                "image_size": list(s.image_shape(pair)),
                "labelled_images": int(s.labelled(pair).sum()),
                "disparity": s.has_disparity(pair),
                "calibrated": s.has_camera(pair),
            }
        a = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in s.attrs.items()}
        scans.append({"scan_id": s.scan_id, "pairs": pairs, "truth": s.has_truth, "attrs": a})
    pw = [s["attrs"].get(F.A_PRUNING_WEIGHT, math.nan) for s in scans]
    pw_known = [w for w in pw if not math.isnan(w)]
    return {
        "file": str(path),
        "format": attrs.get(F.A_FORMAT), "version": int(attrs.get(F.A_VERSION)),
        "source": attrs.get(F.A_SOURCE), "classes": attrs.get(F.A_CLASSES),
        "params": attrs.get(F.A_PARAMS), "created_by": attrs.get(F.A_CREATED_BY, ""),
        "n_scans": len(scans),
        "pairs": sorted({p for s in scans for p in s["pairs"]}, key=F.PAIRS.index),
        "positions": sorted({v["positions"] for s in scans for v in s["pairs"].values()}),
        "labelled_images": sum(v["labelled_images"] for s in scans for v in s["pairs"].values()),
        "pruning_weight_kg": {
            "known": len(pw_known),
            "min": min(pw_known) if pw_known else None,
            "mean": float(np.mean(pw_known)) if pw_known else None,
            "max": max(pw_known) if pw_known else None,
        },
        "size_mb": os.path.getsize(path) / 1e6,
        "scans": scans,
    }
