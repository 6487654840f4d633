"""Cloud accuracy against synthetic truth: each point's distance to the true cane surface."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from vinedata import format as F
from vinedata.geometry import edge_samples


def skeleton_samples(skeleton: dict, edge_classes: Sequence[int] = (F.CANE,),
                     spacing_m: float = 0.0005) -> tuple[np.ndarray, np.ndarray]:
    """Points at most `spacing_m` apart along the truth skeleton's edges of the given classes
    (ends included), and the radius of each one's edge."""
    keep = np.isin(np.asarray(skeleton["edge_class"]), edge_classes)
    samples, edge = edge_samples(skeleton["nodes"], np.asarray(skeleton["edges"])[keep], spacing_m)
    return samples, np.asarray(skeleton["radius"], float)[keep][edge]


def surface_distance(points: np.ndarray, skeleton: dict,
                     edge_classes: Sequence[int] = (F.CANE,)) -> np.ndarray:
    """Per point |distance to the nearest truth skeleton segment - its radius| (metres)."""
    from scipy.spatial import cKDTree

    samples, radii = skeleton_samples(skeleton, edge_classes)
    if not len(samples) or not len(points):
        return np.full(len(points), np.nan)
    d, i = cKDTree(samples).query(np.asarray(points, float), workers=1)
    return np.abs(d - radii[i])


__all__ = ["skeleton_samples", "surface_distance"]
