"""COCO run-length masks (CVAT's mask shapes), through pycocotools.

COCO RLE runs go down columns (column-major), starting with a run of background; `counts`
is either a list of run lengths (uncompressed, as CVAT writes) or pycocotools' compressed
string. `size` is [height, width].
"""

from __future__ import annotations

import warnings

import numpy as np
from pycocotools import mask as coco_mask


def decode_rle(seg: dict) -> np.ndarray:
    """COCO RLE (uncompressed `counts` list or compressed string) to a bool (H, W) mask.

    Raises ValueError when the runs do not cover the mask exactly.
    """
    h, w = (int(v) for v in seg["size"])
    counts = seg["counts"]
    if isinstance(counts, (str, bytes)):
        rle = {"size": [h, w], "counts": counts.encode("ascii") if isinstance(counts, str) else counts}
    else:
        runs = [int(c) for c in counts]
        # pycocotools leaves pixels after the last run unwritten (not zero): check first
        if any(c < 0 for c in runs) or sum(runs) != h * w:
            raise ValueError(f"run lengths sum to {sum(runs)}, the mask has {h}x{w} = "
                             f"{h * w} pixels")
        rle = coco_mask.frPyObjects({"size": [h, w], "counts": runs}, h, w)
    with warnings.catch_warnings():
        # pycocotools 2.0.x's mask array predates numpy 2's `copy` keyword; harmless
        warnings.filterwarnings("ignore", "__array__ implementation", DeprecationWarning)
        m = coco_mask.decode(rle)  # ValueError if the runs overrun the mask
    # a compressed string cannot be checked before decoding: runs that stop short leave
    # unwritten bytes, which show as values other than 0/1 or more pixels than the runs hold
    if m.max(initial=0) > 1 or int(np.count_nonzero(m)) != int(coco_mask.area(rle)):
        raise ValueError("run lengths do not cover the mask")
    return m.astype(bool)


def encode_rle(mask: np.ndarray) -> dict:
    """COCO RLE of a bool (H, W) mask, in pycocotools' compressed form (JSON-ready)."""
    rle = coco_mask.encode(np.asfortranarray(np.asarray(mask, np.uint8)))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}


__all__ = ["decode_rle", "encode_rle"]
