"""Baseline 1: Laplacian-based contraction of a point cloud (Cao et al. 2010).

The cloud is contracted by repeatedly solving the least-squares system

    [ W_L L ] P'  =  [ 0     ]
    [ W_H   ]        [ W_H P ]

where L is the point-cloud Laplacian (`robust_laplacian.point_cloud_laplacian`, the
intrinsic-Delaunay cotangent Laplacian of Sharp & Crane 2020), W_L the contraction weight
and W_H the per-point attraction weight. As in Cao et al. W_L grows by a factor s_L each
iteration and W_H is set to W_H0 * sqrt(A0 / A), with A a point's one-ring area (the
Laplacian's lumped mass), so points already contracted hold still. The loop stops when the
total one-ring area has shrunk below a ratio of its start, when it stops shrinking, or at a
maximum iteration count.

Laplacian contraction returns points only. The vine paper evaluated it by connecting each
contracted point to its two nearest neighbours and giving every segment one fixed radius
(§V-A); `LaplacianSkeletonizer` does the same by default (`graph="two-nearest"`), after
merging contracted points that fall into one grid cell (contraction piles hundreds of
points on top of each other). `graph="mst"` builds the skeleton graph the way the public
LBC implementation (pc-skeletor) does: farthest-point samples of a tenth of the contracted
points, joined by the minimum spanning tree of their 15-nearest-neighbour graph — one tree
per connected part instead of hundreds of 2-NN fragments.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree

from vinedata.errors import VineError
from vinedata.geometry import clean_points

from skeleton.baselines import subsample
from skeleton.model import Skeleton
from skeleton.skeletonizer import Skeletonizer

__all__ = ["LaplacianSkeletonizer", "laplacian_and_areas", "contract",
           "merge_contracted", "two_nearest_links", "farthest_points", "knn_mst_links"]
GRAPHS = ("two-nearest", "mst")


def laplacian_and_areas(points: np.ndarray, n_neighbors: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """Cotangent point-cloud Laplacian L (weak form) and one-ring areas (its lumped mass)."""
    import robust_laplacian

    L, M = robust_laplacian.point_cloud_laplacian(points, mollify_factor=1e-5,
                                                  n_neighbors=min(n_neighbors, len(points) - 1))
    return sp.csr_matrix(L), np.asarray(M.diagonal(), np.float64)


def contract(points: np.ndarray, *, initial_contraction: float, contraction_gain: float,
             initial_attraction: float, max_contraction: float, max_attraction: float,
             termination_ratio: float, max_iterations: int, n_neighbors: int,
             recompute_laplacian: bool = True) -> tuple[np.ndarray, list[float]]:
    """Iterated Laplacian contraction (Cao 2010 §3); returns contracted points, area ratios."""
    P = points.copy()
    L, area0 = laplacian_and_areas(P, n_neighbors)
    area0 = np.maximum(area0, 1e-30)
    total0 = area0.sum()
    # W_L in the units of L (pc-skeletor's convention): 10³ √(mean one-ring area), so
    # the contraction does not depend on the cloud's point spacing
    wl = initial_contraction * 1e3 * np.sqrt(area0.mean())
    wh = np.full(len(P), initial_attraction)
    ratios = [1.0]
    for _ in range(max_iterations):
        # Normal equations of the stacked system: (L W_L^2 L + W_H^2) P' = W_H^2 P.
        A = (L.T @ L) * (wl * wl) + sp.diags(wh * wh)
        try:
            P_new = sla.splu(A.tocsc()).solve(wh[:, None] ** 2 * P)
        except RuntimeError:  # singular factor: the cloud has collapsed as far as it can
            break
        if not np.isfinite(P_new).all():
            break
        P = P_new
        L_new, area = laplacian_and_areas(P, n_neighbors)
        if recompute_laplacian:
            L = L_new
        ratio = float(area.sum() / total0)
        shrink = ratio / ratios[-1]
        ratios.append(ratio)
        # Stopping rule: the one-ring area (the point-cloud stand-in for Cao's volume) is
        # nearly gone, or has stopped shrinking (more iterations only slide points along).
        if ratio < termination_ratio or shrink > 0.99:
            break
        wl = min(wl * contraction_gain, max_contraction)
        wh = np.minimum(initial_attraction * np.sqrt(area0 / np.maximum(area, 1e-30)), max_attraction)
    return P, ratios


def merge_contracted(points: np.ndarray, merge_m: float) -> np.ndarray:
    """Merge contracted points sharing a grid cell of `merge_m` (their centroid)."""
    if merge_m <= 0:
        return np.unique(points, axis=0)
    return subsample(points, merge_m, len(points) + 1)


def two_nearest_links(points: np.ndarray, k: int, max_link_m: float) -> np.ndarray:
    """Edges from each point to its k nearest neighbours (the paper's evaluation of LC)."""
    if len(points) < 2:
        return np.zeros((0, 2), np.int64)
    k = min(k, len(points) - 1)
    d, idx = cKDTree(points).query(points, k=k + 1)
    src = np.repeat(np.arange(len(points)), k)
    dst = idx[:, 1:].reshape(-1)
    keep = d[:, 1:].reshape(-1) <= max_link_m
    e = np.sort(np.stack([src[keep], dst[keep]], 1), axis=1)
    return np.unique(e, axis=0).astype(np.int64)


def farthest_points(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Indices of `n` farthest-point samples (greedy: each the farthest from those chosen)."""
    n = min(n, len(points))
    if n <= 0:
        return np.zeros(0, np.int64)
    out = np.empty(n, np.int64)
    out[0] = np.random.default_rng(seed).integers(len(points))
    d = np.linalg.norm(points - points[out[0]], axis=1)
    for i in range(1, n):
        out[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(points - points[out[i]], axis=1))
    return out


def knn_mst_links(points: np.ndarray, k: int, max_link_m: float) -> np.ndarray:
    """Edges of the minimum spanning forest of the k-nearest-neighbour graph (no edge
    longer than `max_link_m`)."""
    from scipy.sparse.csgraph import minimum_spanning_tree

    if len(points) < 2:
        return np.zeros((0, 2), np.int64)
    k = min(k, len(points) - 1)
    d, idx = cKDTree(points).query(points, k=k + 1)
    src = np.repeat(np.arange(len(points)), k)
    dst, w = idx[:, 1:].reshape(-1), d[:, 1:].reshape(-1)
    keep = (w <= max_link_m) & (w > 0)
    g = sp.coo_matrix((w[keep], (src[keep], dst[keep])), shape=(len(points),) * 2).tocsr()
    t = minimum_spanning_tree(g.maximum(g.T)).tocoo()
    return np.sort(np.stack([t.row, t.col], 1), axis=1).astype(np.int64)


class LaplacianSkeletonizer(Skeletonizer):
    """Laplacian contraction (Cao et al. 2010) evaluated as in the vine paper (§V-A).

    Parameters (lengths in metres):
        voxel_m: grid size of the first subsampling (3 mm: coarser grids leave too few
            points around a 4 mm cane for a surface Laplacian).
        max_points: cap on points after subsampling (20000, a random subset; the solves
            are O(N^1.5)). At 6000 a 4 mm cane keeps too few points across for the
            Laplacian: F1 0.30 instead of 0.46 on synthetic stereo scans (docs/evaluation.md).
        n_neighbors: neighbours used to build the point-cloud Laplacian (30).
        initial_contraction: W_L at the first iteration, in units of 10³ √(mean one-ring
            area) (pc-skeletor's convention, where it is 1; here 0.25: of 0.25, 0.5, 1 and
            2, the best F1 on both tube vines and synthetic stereo scans).
        contraction_gain: s_L, the factor W_L grows by per iteration (5.0, pc-skeletor's
            value for 10⁴-10⁵ points; Cao's 3 contracts too little in 20 iterations).
        initial_attraction: W_H0 (0.5, pc-skeletor's).
        max_contraction, max_attraction: caps on W_L and W_H (2048, 1024: pc-skeletor's).
            These weights, with the 20000-point cap, match pc-skeletor 1.0.0's
            contraction on the same clouds (`benchmarks/public_baselines.py`).
        termination_ratio: stop once the one-ring area is below this fraction of its start.
        max_iterations: iteration cap (20).
        merge_m: contracted points within one grid cell of this size are merged (10 mm);
            0 merges only exact duplicates.
        n_links: each contracted point joins its n nearest neighbours (2, as the paper).
        max_link_m: no link is longer than this (50 mm), so far-apart fragments stay apart.
        radius_m: the fixed radius every segment gets (5 mm, the paper's radius prior).
        recompute_laplacian: rebuild L on the contracted points each iteration (True, as
            Cao et al.); False keeps the first Laplacian (worse on vine clouds).
        graph: "two-nearest" (the vine paper's evaluation: each merged contracted point to
            its `n_links` nearest) or "mst" (pc-skeletor's: farthest-point samples of a
            tenth of the contracted points, at least 15, joined by the MST of their
            15-NN graph; no link over `max_link_m`).
        seed: for the random cap.
    """

    method = "laplacian"
    positive = ("max_points", "n_neighbors", "n_links", "max_link_m", "radius_m")

    def __init__(self, voxel_m: float = 0.003, max_points: int = 20000, n_neighbors: int = 30,
                 initial_contraction: float = 0.25, contraction_gain: float = 5.0,
                 initial_attraction: float = 0.5, max_contraction: float = 2048.0,
                 max_attraction: float = 1024.0, termination_ratio: float = 1e-3,
                 max_iterations: int = 20, merge_m: float = 0.01, n_links: int = 2,
                 max_link_m: float = 0.05, radius_m: float = 0.005,
                 recompute_laplacian: bool = True, graph: str = "two-nearest", seed: int = 0):
        self.voxel_m = voxel_m
        self.max_points = max_points
        self.n_neighbors = n_neighbors
        self.initial_contraction = initial_contraction
        self.contraction_gain = contraction_gain
        self.initial_attraction = initial_attraction
        self.max_contraction = max_contraction
        self.max_attraction = max_attraction
        self.termination_ratio = termination_ratio
        self.max_iterations = max_iterations
        self.merge_m = merge_m
        self.n_links = n_links
        self.max_link_m = max_link_m
        self.radius_m = radius_m
        self.recompute_laplacian = recompute_laplacian
        self.graph = graph
        self.seed = seed

    def check_params(self) -> None:
        if self.graph not in GRAPHS:
            raise VineError(f"graph must be one of {', '.join(GRAPHS)}, got {self.graph!r}")
        super().check_params()

    def run(self, points) -> Skeleton:
        """Contract the cloud, link contracted points to their two nearest, fixed radius."""
        self.check_params()
        params = self.recorded_params()
        # float64 throughout: the contraction's solves need it, whatever the cloud's dtype
        p = np.asarray(clean_points(points), np.float64)
        p = subsample(p, self.voxel_m, self.max_points, self.seed)
        # The Laplacian needs a few neighbours per point; tinier clouds have no skeleton.
        if len(p) < 8:
            return Skeleton.empty(params)
        contracted, ratios = contract(
            p, initial_contraction=self.initial_contraction,
            contraction_gain=self.contraction_gain, initial_attraction=self.initial_attraction,
            max_contraction=self.max_contraction, max_attraction=self.max_attraction,
            termination_ratio=self.termination_ratio, max_iterations=self.max_iterations,
            n_neighbors=self.n_neighbors, recompute_laplacian=self.recompute_laplacian)
        if self.graph == "mst":
            nodes = contracted[farthest_points(contracted, max(15, len(contracted) // 10), self.seed)]
            edges = knn_mst_links(nodes, 15, self.max_link_m)
        else:
            nodes = merge_contracted(contracted, self.merge_m)
            edges = two_nearest_links(nodes, self.n_links, self.max_link_m)
        used = np.unique(edges)
        remap = np.full(len(nodes), -1, np.int64)
        remap[used] = np.arange(len(used))
        params["iterations"] = len(ratios) - 1
        params["area_ratio"] = ratios[-1]
        return Skeleton.from_graph(nodes[used], remap[edges], self.radius_m, params)
