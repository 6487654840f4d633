"""The baselines the paper compares against (§V-A): Laplacian contraction, AdTree-style.

Both start from the same input: the cloud checked by `vinedata.geometry.clean_points`,
voxel centroids (`vinedata.geometry.voxel_centroids`), then a random cap on the count.
"""

from __future__ import annotations

import numpy as np

from vinedata.geometry import voxel_centroids


def subsample(points: np.ndarray, voxel_m: float, max_points: int, seed: int = 0) -> np.ndarray:
    """Voxel-grid centroids, then a random cap: the baselines' cost grows with the point count."""
    if voxel_m > 0 and len(points):
        # the grid starts at the cloud's corner, as the baselines' published code does
        points = voxel_centroids(points, voxel_m, origin=points.min(0))[0]
    if len(points) > max_points:
        rng = np.random.default_rng(seed)
        points = points[np.sort(rng.choice(len(points), max_points, replace=False))]
    return points
