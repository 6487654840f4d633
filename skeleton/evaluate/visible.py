"""The part of a true skeleton the cameras see: the truth a whole pipeline is scored on.

`skeleton.evaluate.samples.observed` keeps the true edges *the skeleton's own cloud* shows:
the right truth for a skeletonizer, which cannot find wood its cloud lacks. For the path
from images to skeleton it hides what stereo, masks and the cloud's filters lose: wood
they drop leaves the truth as well, so dropping it costs no recall (a filter that removes
true points even scores better). `camera_visible` keeps the true edges that at least one of
the scan's images sees, from the synthetic truth alone (true poses, true depth), whatever
the cloud holds: the same truth for every input row of a benchmark.
"""

from __future__ import annotations

from typing import Iterable, Iterator

import numpy as np

from vinedata.geometry import image_pixels, sample_segments

from skeleton.evaluate.samples import edge_subset
from skeleton.model import Skeleton

__all__ = ["visible_edges", "camera_visible", "truth_views"]


def truth_views(scan) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
    """(K, true camera-to-world pose, true depth) of every image of a synthetic scan (the
    left camera of each pair at each slider position, as its disparity and classes), read
    one image at a time as they are used (14 `full` depth maps are 280 MB); None for a scan
    without true depth or poses (a converted release, an older file)."""
    from vinedata import format as F

    if not scan.pairs or not all(scan.has_truth_views(pair) for pair in scan.pairs):
        return None

    def views():
        for pair in scan.pairs:
            K = np.asarray(scan.camera(pair).K, np.float64)
            poses = np.asarray(scan.truth_poses(pair), np.float64)
            for pos in range(F.N_POSITIONS):
                yield K, poses[pos], scan.truth_depth(pair, pos)
    return views()


def visible_edges(truth: Skeleton, views: Iterable, margin_m: float = 0.01,
                  step_m: float = 0.005) -> np.ndarray:
    """Flags of the true edges some image sees: a sample of the edge (every `step_m`) that
    projects into the image where the image's true depth lies within the edge's radius plus
    `margin_m` of the sample's depth (the surface seen there is this wood, not something in
    front of it). `views`: (K (3, 3), camera-to-world pose (4, 4), true z-depth (H, W)) per
    image."""
    n = len(truth.edges)
    seen = np.zeros(n, bool)
    if n == 0:
        return seen
    pts, edge = sample_segments(truth.nodes[truth.edges[:, 0]], truth.nodes[truth.edges[:, 1]],
                                step_m, midpoints=True)
    r = np.asarray(truth.radius, np.float64)[edge]
    for K, pose, depth in views:
        u, v, z, inside = image_pixels(pts, pose, K, depth.shape, 1e-6)
        i = np.flatnonzero(inside & ~seen[edge])
        if not len(i):
            continue
        dz = np.asarray(depth)[v[i], u[i]].astype(np.float64)
        hit = np.isfinite(dz) & (np.abs(dz - z[i]) <= r[i] + margin_m)
        seen[np.unique(edge[i[hit]])] = True
    return seen


def camera_visible(truth: Skeleton, views, margin_m: float = 0.01) -> Skeleton:
    """The part of a true skeleton the images see (`visible_edges`), as a Skeleton."""
    return edge_subset(truth, visible_edges(truth, views, margin_m))
