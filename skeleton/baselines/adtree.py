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
One step is adapted to vines: the root and the trunk radius come from the trunk
(`find_trunk`), not from the lowest points, which on a vine are drooping cane tips.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import Delaunay, QhullError, cKDTree

from vinedata.geometry import clean_points, voxel_centroids

from skeleton.baselines import subsample
from skeleton.model import Skeleton
from skeleton.skeletonizer import Skeletonizer

__all__ = ["AdTreeSkeletonizer", "delaunay_graph", "shortest_path_tree", "subtree_lengths",
           "keep_main_skeleton", "merge_collapsed_edges", "centralize_points", "circle_fit",
           "trunk_slices", "find_trunk", "root_cylinder_radius", "allometric_radii",
           "TRUNK_MIN_RADIUS_M"]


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


# A vine's trunk is 15-40 mm in radius, its canes 2-6 mm: a "trunk" thinner than this is a
# cane, and the cloud holds no trunk (a cloud of canes alone).
TRUNK_MIN_RADIUS_M = 0.008


def circle_fit(xy: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Algebraic (Kasa) least-squares circle through 2-D points: centre, radius, RMS residual."""
    xy = np.asarray(xy, np.float64)
    (d, e, f), *_ = np.linalg.lstsq(np.c_[xy, np.ones(len(xy))], -(xy ** 2).sum(1), rcond=None)
    centre = -0.5 * np.array([d, e])
    r2 = float(centre @ centre - f)
    if r2 <= 0:
        return centre, math.nan, math.inf
    r = math.sqrt(r2)
    return centre, r, float(np.sqrt(np.mean((np.linalg.norm(xy - centre, axis=1) - r) ** 2)))


def trunk_slices(points: np.ndarray, slice_m: float, link_m: float = 0.012,
                 min_points: int = 10) -> list[tuple[int, np.ndarray, float, np.ndarray]]:
    """Round cross-sections of horizontal slices: (slice index, centre, radius, member indices).

    Each slice is split into connected pieces (points within `link_m`); a piece counts when
    a circle fits its x-y footprint (RMS under a fifth of the radius) and the circle is as
    wide as the piece (radius 0.3-0.8 of its extent: a half circle, which is what a camera
    sees of a stem, spans 2r). A cane's slice is too small to fit, a horizontal cordon's is
    a long strip, a curtain of hanging canes a scatter of small pieces: none of them fits.
    """
    z = points[:, 2]
    k = np.floor((z - z.min()) / slice_m).astype(np.int64)
    out = []
    order = np.argsort(k, kind="stable")
    bounds = np.flatnonzero(np.diff(k[order])) + 1
    for idx in np.split(order, bounds):
        if len(idx) < min_points:
            continue
        pairs = cKDTree(points[idx]).query_pairs(link_m, output_type="ndarray")
        g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                          shape=(len(idx), len(idx)))
        _, label = connected_components(g, directed=False)
        for lab in np.unique(label):
            mem = idx[label == lab]
            if len(mem) < min_points:
                continue
            xy = points[mem, :2]
            extent = float((xy.max(0) - xy.min(0)).max())
            centre, r, rms = circle_fit(xy)
            if math.isfinite(r) and 0.3 * extent <= r <= 0.8 * extent and rms < 0.2 * r:
                out.append((int(k[mem[0]]), centre, r, mem))
    return out


def find_trunk(points: np.ndarray, slice_m: float = 0.03, min_length_m: float = 0.12,
               voxel_m: float = 0.004) -> tuple[np.ndarray, float] | None:
    """The trunk: the thickest vertical column of round slices; its base point and radius.

    AdTree roots a tree at its lowest point and reads the trunk radius from the lowest
    slice. A vine's lowest points are the tips of canes drooping below the part of the
    trunk the cameras see (a 2 % slice held tips spread over 0.9 m on one scan, a single
    cane on another), so the root and radius come from the trunk itself instead: round
    slices stacked over at least `min_length_m` (centres within a radius plus a slice of
    each other, radii within a factor 1.6), the column with the largest summed radius
    (the largest visible stem area). Its radius is the median of its slices' circles,
    its base the lowest point of its lowest slice. None when no such column exists.
    """
    p = voxel_centroids(points, voxel_m)[0] if voxel_m > 0 else np.asarray(points)
    fits = trunk_slices(p, slice_m)
    if not fits:
        return None
    n = len(fits)
    ii, jj = [], []
    for a in range(n):
        for b in range(n):
            gap = fits[b][0] - fits[a][0]
            if 1 <= gap <= 3:
                ra, rb = fits[a][2], fits[b][2]
                near = np.linalg.norm(fits[a][1] - fits[b][1]) < max(ra, rb) + gap * slice_m
                if near and max(ra, rb) / min(ra, rb) < 1.6:
                    ii.append(a)
                    jj.append(b)
    g = sp.coo_matrix((np.ones(len(ii)), (ii, jj)), shape=(n, n))
    _, label = connected_components(g, directed=False)
    best, best_score = None, 0.0
    for lab in np.unique(label):
        col = [fits[i] for i in np.flatnonzero(label == lab)]
        ks = [f[0] for f in col]
        if (max(ks) - min(ks) + 1) * slice_m < min_length_m:
            continue
        score = sum(f[2] for f in col)
        if score > best_score:
            best, best_score = col, score
    if best is None:
        return None
    low = min(best, key=lambda f: f[0])[3]
    base = p[low[np.argmin(p[low, 2])]]
    return np.asarray(base, np.float64), float(np.median([f[2] for f in best]))


def root_cylinder_radius(points: np.ndarray, root: int, reach_m: float = 0.03) -> float:
    """Radius of a cylinder fitted to the root's neighbourhood (axis: its principal direction)."""
    nb = points[np.linalg.norm(points - points[root], axis=1) < reach_m]
    if len(nb) < 8:
        return 1e-3
    c = nb - nb.mean(0)
    _, v = np.linalg.eigh(c.T @ c)
    r = circle_fit(np.c_[c @ v[:, 0], c @ v[:, 1]])[1]
    return float(r) if math.isfinite(r) and r < reach_m else 1e-3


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
        trunk_slice_m: height of the horizontal slices the trunk is found in (30 mm).
        trunk_min_length_m: the trunk is a column of round slices at least this tall
            (120 mm); `find_trunk` says why the root is not AdTree's lowest point.
        seed: for the random cap.
    """

    method = "adtree"
    positive = ("max_points", "trunk_slice_m")

    def __init__(self, voxel_m: float = 0.01, max_points: int = 15000,
                 subtree_ratio: float = 0.019, cos_max_angle: float = 0.9,
                 exponent: float = 1.1, trunk_slice_m: float = 0.03,
                 trunk_min_length_m: float = 0.12, seed: int = 0):
        self.voxel_m = voxel_m
        self.max_points = max_points
        self.subtree_ratio = subtree_ratio
        self.cos_max_angle = cos_max_angle
        self.exponent = exponent
        self.trunk_slice_m = trunk_slice_m
        self.trunk_min_length_m = trunk_min_length_m
        self.seed = seed

    def run(self, points) -> Skeleton:
        """Delaunay graph, shortest-path tree from the trunk's base, simplify, allometric radii."""
        self.check_params()
        params = self.recorded_params()
        full = np.asarray(clean_points(points), np.float64)
        p = subsample(full, self.voxel_m, self.max_points, self.seed)
        if len(p) < 5:
            return Skeleton.empty(params)
        # the trunk is measured on the full cloud: 10 mm voxels leave a stem a few points wide
        trunk = find_trunk(full, self.trunk_slice_m, self.trunk_min_length_m)
        if trunk is not None:
            base, r_trunk = trunk
            root = int(np.argmin(np.linalg.norm(p - base, axis=1)))
            if r_trunk < TRUNK_MIN_RADIUS_M:
                warnings.warn(f"adtree: no trunk in the cloud (its thickest vertical stem is "
                              f"{r_trunk * 1000:.1f} mm, a cane): radii scale down from it "
                              "(give cane and cordon points)", RuntimeWarning, stacklevel=2)
        else:
            root = int(np.argmin(p[:, 2]))
            r_trunk = root_cylinder_radius(full, int(np.argmin(full[:, 2])))
            warnings.warn("adtree: no trunk in the cloud (no round vertical part "
                          f"{self.trunk_min_length_m * 1000:.0f} mm tall): rooted at the lowest "
                          f"point, trunk radius {r_trunk * 1000:.1f} mm fitted there; radii "
                          "scale down from it (give cane and cordon points)", RuntimeWarning,
                          stacklevel=2)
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
        params["trunk_found"] = trunk is not None and r_trunk >= TRUNK_MIN_RADIUS_M
        return Skeleton.from_graph(pts[used], edges, [radius[int(c)] for c in child], params)
