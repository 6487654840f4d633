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
    ok = classes < len(CLASS_COLOURS)
    out[ok] = CLASS_COLOURS[classes[ok]]
    return out


def legend_handles(classes=None):
    """matplotlib legend patches for the given class ids (all classes by default)."""
    from matplotlib.patches import Patch

    ids = range(len(F.CLASSES)) if classes is None else classes
    return [Patch(color=CLASS_COLOURS[int(c)] / 255.0, label=F.CLASSES[int(c)]) for c in ids]


__all__ = ["CLASS_COLOURS", "UNKNOWN_COLOUR", "class_colours", "legend_handles"]
