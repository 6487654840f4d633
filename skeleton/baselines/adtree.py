"""Baseline 2: AdTree-style skeletons (a re-implementation of the steps of Du et al. 2019).

AdTree models a tree from its lowest point upward: a Delaunay graph of the points, the
shortest-path spanning tree from the root (edge weights are squared lengths, as in the
AdTree code, which favours short hops), the main skeleton kept by the ratio of each
child's subtree length to its parent's, collapsed edges merged (near-collinear mid-vertices
removed, near-parallel sibling branches fused), and allometric radii
r = r_trunk * (w / w_trunk)^1.1 where w is an edge's subtree length. Every point is
connected to the root, so the result is always one cluster: the property the vine paper
criticises (§V-A), since neighbouring vines' canes get joined to this vine's cordon.

This is "AdTree-style": it follows the published steps, not AdTree's C++ code, and leaves
out the Hermite smoothing and leaf generation, which do not change the evaluated geometry.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import Delaunay, QhullError, cKDTree

from vinedata.geometry import clean_points

from skeleton.baselines import subsample
from skeleton.model import Skeleton
from skeleton.skeletonizer import Skeletonizer

__all__ = ["AdTreeSkeletonizer", "delaunay_graph", "shortest_path_tree", "subtree_lengths",
           "keep_main_skeleton", "merge_collapsed_edges", "centralize_points", "trunk_radius", "allometric_radii"]


def delaunay_graph(points: np.ndarray) -> sp.csr_matrix:
    """Edges of the 3-D Delaunay tetrahedralisation, weighted by squared length."""
    n = len(points)
    try:
        tets = Delaunay(points).simplices
    except QhullError:  # flat or degenerate clouds: joggle the input
        tets = Delaunay(points, qhull_options="QJ").simplices
    pairs = np.concatenate([tets[:, [i, j]] for i in range(4) for j in range(i + 1, 4)])
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    w = ((points[pairs[:, 0]] - points[pairs[:, 1]]) ** 2).sum(1)
    # Zero weights would read as missing edges in a sparse matrix.
    w = np.maximum(w, 1e-18)
    g = sp.coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return (g + g.T).tocsr()


def shortest_path_tree(graph: sp.csr_matrix, root: int) -> tuple[np.ndarray, np.ndarray]:
    """Dijkstra from the root: parent of each vertex (-1 at the root/unreached), distances."""
    dist, pred = dijkstra(graph, directed=False, indices=root, return_predecessors=True)
    parent = np.where(pred < 0, -1, pred).astype(np.int64)
    parent[root] = -1
    return parent, dist


def _order_from_root(parent: np.ndarray, root: int) -> np.ndarray:
    """Vertices reachable from the root, each after its parent (breadth first)."""
    children = _children(parent)
    order, frontier = [root], [root]
    while frontier:
        nxt = [c for v in frontier for c in children.get(v, ())]
        order.extend(nxt)
        frontier = nxt
    return np.asarray(order, np.int64)


def _children(parent: np.ndarray) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for v, p in enumerate(parent):
        if p >= 0:
            out.setdefault(int(p), []).append(v)
    return out


def subtree_lengths(points: np.ndarray, parent: np.ndarray, root: int,
                    longest: bool = False) -> np.ndarray:
    """Per vertex, the summed edge length below it (or the longest path below, `longest`)."""
    sub = np.zeros(len(points))
    for v in _order_from_root(parent, root)[::-1]:
        p = parent[v]
        if p >= 0:
            child = sub[v] + np.linalg.norm(points[v] - points[p])
            sub[p] = max(sub[p], child) if longest else sub[p] + child
    return sub


def keep_main_skeleton(points: np.ndarray, parent: np.ndarray, root: int,
                       ratio: float) -> np.ndarray:
    """Keep a child branch when (its subtree + its edge) / parent's subtree >= ratio."""
    sub = subtree_lengths(points, parent, root)
    kept_parent = np.full(len(points), -2, np.int64)  # -2: dropped
    kept_parent[root] = -1
    children = _children(parent)
    stack = [root]
    while stack:
        v = stack.pop()
        for c in children.get(v, ()):
            edge = np.linalg.norm(points[c] - points[v])
            if sub[v] > 0 and (sub[c] + edge) / sub[v] >= ratio:
                kept_parent[c] = v
                stack.append(c)
    return kept_parent


def _edge_weights(points, parent, root):
    """AdTree's edge weight: the mean longest-path subtree length of its two ends."""
    sub = subtree_lengths(points, np.where(parent >= -1, parent, -1), root, longest=True)
    child = np.flatnonzero(parent >= 0)
    return child, 0.5 * (sub[child] + sub[parent[child]])


def allometric_radii(points, parent, root, r_trunk: float, exponent: float) -> dict[int, float]:
    """r = r_trunk (w / w_trunk)^exponent per edge (keyed by its child vertex)."""
    child, w = _edge_weights(points, parent, root)
    if len(child) == 0:
        return {}
    trunk = np.flatnonzero(parent[child] == root)
    w_trunk = w[trunk].max() if len(trunk) else w.max()
    r = r_trunk * (np.maximum(w, 0) / max(w_trunk, 1e-12)) ** exponent
    return dict(zip(child.tolist(), r.tolist()))


def merge_collapsed_edges(points: np.ndarray, parent: np.ndarray, root: int, r_trunk: float,
                          exponent: float, cos_max_angle: float = 0.9,
                          max_rounds: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Remove near-collinear mid-vertices and fuse near-parallel siblings (AdTree §2.3)."""
    pts = points.copy()
    par = parent.copy()
    for _ in range(max_rounds):
        changed = False
        radius = allometric_radii(pts, par, root, r_trunk, exponent)
        sub = subtree_lengths(pts, np.where(par >= -1, par, -1), root, longest=True)
        children = _children(np.where(par >= 0, par, -1))
        for v in _order_from_root(np.where(par >= 0, par, -1), root):
            if par[v] == -2:
                continue
            kids = [c for c in children.get(int(v), ()) if par[c] == v]
            p = par[v]
            if len(kids) == 1 and p >= 0:
                # A mid-vertex closer to its parent-child chord than the edge's radius adds
                # nothing to the model: drop it.
                c = kids[0]
                chord = pts[c] - pts[p]
                n = np.linalg.norm(chord)
                d = np.linalg.norm(np.cross(pts[v] - pts[p], pts[v] - pts[c])) / max(n, 1e-12)
                if d < radius.get(int(v), 0.0):
                    par[c] = p
                    par[v] = -2
                    children.setdefault(int(p), []).append(int(c))
                    changed = True
            elif len(kids) >= 2:
                best, pair = 1.0, None
                for i in range(len(kids)):
                    for j in range(i + 1, len(kids)):
                        a, b = kids[i], kids[j]
                        da, db = pts[a] - pts[v], pts[b] - pts[v]
                        la, lb = np.linalg.norm(da), np.linalg.norm(db)
                        if la == 0 or lb == 0 or not 0.5 <= la / lb <= 2:
                            continue
                        cos = float(da @ db / (la * lb))
                        if cos <= cos_max_angle:
                            continue
                        sin = np.sqrt(max(0.0, 1 - cos * cos))
                        for s, t, ls in ((a, b, la), (b, a, lb)):
                            value = ls * sin / max(radius.get(int(t), 1e-12), 1e-12)
                            if value <= best:
                                best, pair = value, (s, t)
                if pair is not None:
                    s, t = pair
                    ws, wt = max(sub[s], 1e-9), max(sub[t], 1e-9)
                    pts[t] = (ws * pts[s] + wt * pts[t]) / (ws + wt)
                    moved = [c for c in children.get(int(s), ()) if par[c] == s]
                    par[moved] = t
                    children.setdefault(int(t), []).extend(moved)
                    par[s] = -2
                    changed = True
        if not changed:
            break
    return pts, par


def centralize_points(points: np.ndarray, root: int, r_trunk: float,
                      reach: float = 0.5) -> np.ndarray:
    """Pull points near the root to their neighbours' centroid (AdTree's first step).

    The query radius shrinks linearly from the trunk radius at the root to zero at the
    farthest point; points beyond `reach` of that distance stay put. Surface points of thick
    wood then lie near its axis, so the spanning tree runs inside the trunk, not over it.
    """
    d = np.linalg.norm(points - points[root], axis=1)
    far = d.max()
    if far <= 0:
        return points
    radius = r_trunk * (1 - d / far)
    sel = np.flatnonzero((d < reach * far) & (radius > 0))
    out = points.copy()
    tree = cKDTree(points)
    for i, nb in zip(sel, tree.query_ball_point(points[sel], radius[sel])):
        if len(nb) > 1:
            out[i] = points[nb].mean(0)
    return out


def trunk_radius(points: np.ndarray, height_fraction: float) -> float:
    """AdTree's initial trunk radius: half the XY extent of the lowest slice of points."""
    z = points[:, 2]
    h = z.max() - z.min()
    low = points[z - z.min() <= height_fraction * h]
    ext = low[:, :2].max(0) - low[:, :2].min(0)
    return float(max(ext.max() / 2.0, 1e-4))


class AdTreeSkeletonizer(Skeletonizer):
    """AdTree-style skeleton (Du et al. 2019): Delaunay, shortest-path tree, allometric radii.

    Parameters (lengths in metres):
        voxel_m: grid size of the subsampling (10 mm).
        max_points: cap on points after subsampling (15000); Delaunay is O(N log N) but the
            tree simplification is Python.
        subtree_ratio: keep a child branch if its subtree length is at least this fraction
            of its parent's (0.019, AdTree's value).
        cos_max_angle: siblings closer in direction than this cosine may be fused (0.9,
            i.e. about 25 degrees, AdTree's value).
        exponent: allometric exponent of the radius in the subtree length (1.1).
        trunk_height_fraction: points within this fraction of the height above the lowest
            point give the trunk radius (0.02, AdTree's value).
        seed: for the random cap.
    """

    method = "adtree"
    positive = ("max_points",)

    def __init__(self, voxel_m: float = 0.01, max_points: int = 15000,
                 subtree_ratio: float = 0.019, cos_max_angle: float = 0.9,
                 exponent: float = 1.1, trunk_height_fraction: float = 0.02, seed: int = 0):
        self.voxel_m = voxel_m
        self.max_points = max_points
        self.subtree_ratio = subtree_ratio
        self.cos_max_angle = cos_max_angle
        self.exponent = exponent
        self.trunk_height_fraction = trunk_height_fraction
        self.seed = seed

    def run(self, points) -> Skeleton:
        """Delaunay graph, shortest-path tree from the lowest point, simplify, allometric radii."""
        self.check_params()
        params = self.recorded_params()
        p = np.asarray(clean_points(points), np.float64)
        p = subsample(p, self.voxel_m, self.max_points, self.seed)
        if len(p) < 5:
            return Skeleton.empty(params)
        r_trunk = trunk_radius(p, self.trunk_height_fraction)
        root = int(np.argmin(p[:, 2]))
        # The graph is built on the original points; its vertices move to the centralized
        # positions (as in AdTree's build_delaunay).
        graph = delaunay_graph(p)
        p = centralize_points(p, root, r_trunk)
        parent, _ = shortest_path_tree(graph, root)
        kept = keep_main_skeleton(p, parent, root, self.subtree_ratio)
        pts, par = merge_collapsed_edges(p, kept, root, r_trunk, self.exponent, self.cos_max_angle)
        radius = allometric_radii(pts, par, root, r_trunk, self.exponent)
        child = np.flatnonzero(par >= 0)
        if len(child) == 0:
            return Skeleton.empty(params)
        used = np.unique(np.concatenate([child, par[child]]))
        remap = np.full(len(pts), -1, np.int64)
        remap[used] = np.arange(len(used))
        edges = np.stack([remap[par[child]], remap[child]], 1)
        params["trunk_radius_m"] = r_trunk
        return Skeleton.from_graph(pts[used], edges, [radius[int(c)] for c in child], params)
