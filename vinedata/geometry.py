"""Point and segment geometry every stage shares: checked clouds, one voxel grid, sampling
along segments. Each idea has this one home (clouds, skeletons, baselines, vigor, synth).
"""

from __future__ import annotations

import warnings

import numpy as np

from vinedata.errors import VineError

# A vine is a few metres across; a cloud spanning more than this many "metres" was almost
# certainly written in millimetres (the real release's raw clouds are), and every
# parameter in metres would then be a thousand times too small.
MILLIMETRE_EXTENT = 50.0


class ScaleWarning(UserWarning):
    """The cloud's extent suggests millimetres, not metres."""


def clean_points(points) -> np.ndarray:
    """(N, 3) finite points: NaN/inf rows dropped with a warning, a warning for millimetres."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise VineError(f"points must have shape (N, 3), got {p.shape}")
    # float32 clouds stay float32: a 10M-point cloud is then 120 MB, not 240 MB
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    ok = np.isfinite(p).all(axis=1)
    if not ok.all():
        warnings.warn(f"dropped {int((~ok).sum())} of {len(p)} points with NaN/inf coordinates",
                      RuntimeWarning, stacklevel=3)
        p = p[ok]
    if len(p):
        extent = float(np.max(p.max(axis=0) - p.min(axis=0)))
        if extent > MILLIMETRE_EXTENT:
            warnings.warn(f"the cloud spans {extent:.0f} units: it looks like millimetres, but "
                          "parameters are metres; divide the coordinates by 1000",
                          ScaleWarning, stacklevel=3)
    return p


# ---- the voxel grid ------------------------------------------------------------------------
def voxel_keys(points: np.ndarray, voxel_m: float, classes: np.ndarray | None = None,
               origin: np.ndarray | None = None) -> np.ndarray:
    """One int64 key per point naming its voxel (and class, when given).

    Voxels are cubes of edge `voxel_m` aligned to `origin` (the world origin by default).
    Keys sort like the voxels' (i, j, k) indices, so `np.unique` over keys lists voxels in
    lexicographic order whatever the packing.
    """
    p = np.asarray(points).reshape(-1, 3)
    o = np.zeros(3) if origin is None else np.asarray(origin, np.float64).reshape(3)

    def cell(x, d):
        return np.floor((np.asarray(x, np.float64) - o[d]) / voxel_m).astype(np.int64)

    # Rounding is monotonic, so the extreme coordinates give the extreme voxel indices, and
    # the key is built a column at a time: a few arrays of N, not of 3N (10M-point clouds).
    if len(p):
        lo = np.array([cell(p[:, d].min(), d) for d in range(3)])
        span = np.array([cell(p[:, d].max(), d) for d in range(3)]) - lo + 1
    else:
        lo, span = np.zeros(3, np.int64), np.ones(3, np.int64)
    bits = [int(np.ceil(np.log2(max(int(s), 2)))) for s in span]
    if sum(bits) + (8 if classes is not None else 0) > 63:
        raise VineError(f"cloud spans {span.tolist()} voxels of {voxel_m} m: too large to hash "
                        f"(bad poses or depths?)")
    key = np.zeros(len(p), np.int64)
    for d in range(3):
        key <<= bits[d]
        key |= cell(p[:, d], d) - lo[d]
    if classes is not None:
        key = key << 8 | np.asarray(classes, np.int64)
    return key


def voxel_centroids(points: np.ndarray, voxel_m: float, origin: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel downsampling: centroid and point count of every occupied voxel, and each point's voxel."""
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    key = voxel_keys(points, voxel_m, origin=origin)
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    del key
    inverse = inverse.reshape(-1)
    centroids = np.stack([np.bincount(inverse, weights=points[:, d], minlength=len(counts))
                          for d in range(3)], axis=1) / counts[:, None]
    return centroids, counts, inverse


def voxel_count(points: np.ndarray, voxel_m: float) -> int:
    """Number of filled voxels of edge `voxel_m` (world-aligned grid) holding any point."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return 0
    if not np.isfinite(pts).all():
        raise VineError("cloud holds NaN or infinite coordinates")
    return int(len(np.unique(voxel_keys(pts, voxel_m))))


# ---- segments ------------------------------------------------------------------------------
def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Distance from points to segments a–b, the projection parameter and the closest point."""
    u = b - a
    uu = np.maximum(np.einsum("ij,ij->i", u, u), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", p - a, u) / uu, 0.0, 1.0)
    c = a + t[:, None] * u
    d = np.linalg.norm(p - c, axis=1)
    return d, t, c


def sample_segments(a: np.ndarray, b: np.ndarray, step_m: float, *, midpoints: bool = False
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Points at most `step_m` apart along each segment a[i]–b[i], and their segment ids.

    By default both ends are included (ceil(L/step) pieces, ≥ 1). With `midpoints` each
    sample is the middle of one of the equal pieces, so every sample stands for the same
    length: the form length-weighted scores (precision, recall) need.
    """
    a = np.asarray(a, np.float64).reshape(-1, 3)
    b = np.asarray(b, np.float64).reshape(-1, 3)
    if len(a) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    pieces = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step_m).astype(np.int64))
    ns = pieces if midpoints else pieces + 1
    sid = np.repeat(np.arange(len(a)), ns)
    k = np.arange(ns.sum()) - np.repeat(np.cumsum(ns) - ns, ns)
    t = (k + 0.5) / pieces[sid] if midpoints else k / pieces[sid]
    return a[sid] + t[:, None] * (b - a)[sid], sid


def edge_samples(nodes: np.ndarray, edges: np.ndarray, step_m: float, *, midpoints: bool = False
                 ) -> tuple[np.ndarray, np.ndarray]:
    """`sample_segments` over the edges of a graph (node indices), with each sample's edge id."""
    nodes = np.asarray(nodes, np.float64).reshape(-1, 3)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    return sample_segments(nodes[edges[:, 0]], nodes[edges[:, 1]], step_m, midpoints=midpoints)


def polyline_length(nodes: np.ndarray, edges: np.ndarray) -> float:
    """Sum of a graph's segment lengths (metres)."""
    nodes = np.asarray(nodes, np.float64).reshape(-1, 3)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    if len(edges) == 0:
        return 0.0
    return float(np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1).sum())


def arc_lengths(points: np.ndarray) -> np.ndarray:
    """Cumulative length (metres) at each vertex of a polyline (n, 3): 0 at the first."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def points_at_arc(points: np.ndarray, s) -> np.ndarray:
    """Points at arc lengths `s` (scalar or array, clipped to the polyline) along a polyline."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    acc = arc_lengths(p)
    s = np.clip(np.asarray(s, np.float64), 0.0, acc[-1])
    return np.stack([np.interp(s, acc, p[:, k]) for k in range(3)], axis=-1)


def image_pixels(pts: np.ndarray, pose: np.ndarray, K: np.ndarray, shape: tuple[int, int],
                 min_depth_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """World points (N, 3) in one pinhole image (camera-to-world `pose`, intrinsics `K`,
    (H, W) `shape`): their nearest pixel's columns and rows, their camera depth, and which
    lie more than `min_depth_m` in front of the camera and inside the frame."""
    n = len(pts)
    T = np.linalg.inv(np.asarray(pose, np.float64))
    q = np.asarray(pts, np.float64) @ T[:3, :3].T + T[:3, 3]
    z = q[:, 2]
    front = z > min_depth_m
    u = np.full(n, -1, np.int64)
    v = np.full(n, -1, np.int64)
    u[front] = np.rint(K[0, 0] * q[front, 0] / z[front] + K[0, 2])
    v[front] = np.rint(K[1, 1] * q[front, 1] / z[front] + K[1, 2])
    h, w = shape
    return u, v, z, front & (u >= 0) & (v >= 0) & (u < w) & (v < h)


__all__ = ["MILLIMETRE_EXTENT", "ScaleWarning", "clean_points", "voxel_keys", "voxel_centroids",
           "voxel_count", "segment_distance", "sample_segments", "edge_samples",
           "polyline_length", "arc_lengths", "points_at_arc", "image_pixels"]
