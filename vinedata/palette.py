"""The one class palette: every figure, preview and class-coloured PLY uses these colours."""

from __future__ import annotations

import numpy as np

from . import format as F

# RGB per class id, in format.CLASSES order.
CLASS_COLOURS = np.array([
    [70, 70, 70],     # background
    [255, 60, 40],    # cane
    [40, 120, 255],   # cordon
    [250, 220, 40],   # post
    [60, 220, 90],    # leaf
    [230, 60, 230],   # sign
], np.uint8)
UNKNOWN_COLOUR = np.array([180, 180, 180], np.uint8)  # unlabelled (255) and any other id
assert len(CLASS_COLOURS) == len(F.CLASSES)


def class_colours(classes: np.ndarray) -> np.ndarray:
    """A display colour (N, 3) uint8 per class id (grey for unknown ids)."""
    classes = np.asarray(classes)
    out = np.tile(UNKNOWN_COLOUR, (classes.size, 1)).reshape(classes.shape + (3,))
    ok = (classes >= 0) & (classes < len(CLASS_COLOURS))
    out[ok] = CLASS_COLOURS[classes[ok]]
    return out


def legend_handles(classes=None, unknown_label: str = "unknown"):
    """matplotlib legend patches for the class ids drawn (all classes by default), in class
    order; ids outside the class table (255 unlabelled, dilation's discards) share one grey
    entry named `unknown_label`, last."""
    from matplotlib.patches import Patch

    ids = range(len(F.CLASSES)) if classes is None else sorted({int(c) for c in classes})
    handles = [Patch(color=CLASS_COLOURS[c] / 255.0, label=F.CLASSES[c])
               for c in ids if 0 <= c < len(F.CLASSES)]
    if any(not 0 <= c < len(F.CLASSES) for c in ids):
        handles.append(Patch(color=UNKNOWN_COLOUR / 255.0, label=unknown_label))
    return handles


__all__ = ["CLASS_COLOURS", "UNKNOWN_COLOUR", "class_colours", "legend_handles"]
