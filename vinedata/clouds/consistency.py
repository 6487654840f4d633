"""Multi-view consistency of a fused cloud: keep the points the other cameras agree with.

Block matching smears a thin cane into what lies behind it: a cane pixel takes the
background's disparity and becomes a point tens of centimetres behind the cane, still
labelled cane by its own image's mask. The other 13 images of the scan see that point from
elsewhere on the slider (and from the other pair); a real cane point falls on a plant pixel
in each of them (on the cane itself, or on whatever stands in front of it), a smeared
point falls on background. So:

    silhouette_votes   per point: in how many other images it lands inside the frame
                       (`seen`) and on a non-background pixel of that image's class map
                       (`hits`, the map dilated by `dilate_px` for pose and mask error)
    silhouette_filter  keep points of the plant classes with hits >= share * seen (points
                       no other image sees, and background points, are kept)

The class maps are the same the points' classes come from (predicted masks, labels or
truth), so the filter needs nothing a real user lacks; unlabelled images (255) abstain.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from vinedata import format as F


def _plant_map(classes: np.ndarray, dilate_px: int) -> np.ndarray | None:
    """Non-background pixels of one class map, dilated; None for an unlabelled image."""
    classes = np.asarray(classes)
    known = classes != F.UNLABELLED
    if not known.any():
        return None
    fg = (known & (classes != F.BACKGROUND)).astype(np.uint8)
    if dilate_px > 0:
        import cv2

        k = 2 * int(dilate_px) + 1
        fg = cv2.dilate(fg, np.ones((k, k), np.uint8))
    return fg.astype(bool)


def silhouette_votes(points: np.ndarray, provenance: np.ndarray,
                     poses: Mapping[str, np.ndarray], cameras: Mapping[str, F.Camera],
                     class_maps: Mapping[str, Sequence[np.ndarray]], dilate_px: int = 1,
                     min_depth_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(hits, seen) per point over every image but the point's own (see the module doc).

    `provenance[:, :2]` = pair index (into `format.PAIRS`) and position of each point's
    image; `poses[pair]` (7, 4, 4) camera-to-world; `class_maps[pair][pos]` (H, W).
    """
    pts = np.asarray(points, np.float64)
    n = len(pts)
    hits = np.zeros(n, np.int32)
    seen = np.zeros(n, np.int32)
    for pair, maps in class_maps.items():
        pi = F.PAIRS.index(pair)
        K = np.asarray(cameras[pair].K, np.float64)
        for pos, cls in enumerate(maps):
            fg = _plant_map(cls, dilate_px)
            if fg is None:
                continue
            h, w = fg.shape
            T = np.linalg.inv(np.asarray(poses[pair][pos], np.float64))
            q = pts @ T[:3, :3].T + T[:3, 3]
            z = q[:, 2]
            front = z > min_depth_m
            u = np.full(n, -1, np.int64)
            v = np.full(n, -1, np.int64)
            u[front] = np.rint(K[0, 0] * q[front, 0] / z[front] + K[0, 2])
            v[front] = np.rint(K[1, 1] * q[front, 1] / z[front] + K[1, 2])
            inside = front & (u >= 0) & (v >= 0) & (u < w) & (v < h)
            inside &= ~((provenance[:, 0] == pi) & (provenance[:, 1] == pos))
            idx = np.flatnonzero(inside)
            seen[idx] += 1
            hits[idx] += fg[v[idx], u[idx]]
    return hits, seen


def silhouette_filter(points: np.ndarray, classes: np.ndarray, provenance: np.ndarray,
                      poses: Mapping[str, np.ndarray], cameras: Mapping[str, F.Camera],
                      class_maps: Mapping[str, Sequence[np.ndarray]], share: float = 0.75,
                      dilate_px: int = 1) -> np.ndarray:
    """Keep mask: plant-class points that at least `share` of the other images see on a plant
    pixel; background points and points no other image sees are kept."""
    plant = (np.asarray(classes) != F.BACKGROUND) & (np.asarray(classes) != F.UNLABELLED)
    keep = np.ones(len(points), bool)
    if not plant.any():
        return keep
    idx = np.flatnonzero(plant)
    hits, seen = silhouette_votes(np.asarray(points)[idx], np.asarray(provenance)[idx], poses,
                                  cameras, class_maps, dilate_px)
    keep[idx] = (seen == 0) | (hits >= share * seen)
    return keep


__all__ = ["silhouette_filter", "silhouette_votes"]
