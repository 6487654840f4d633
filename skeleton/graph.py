"""The paper's graph-and-refine skeletonizer (§IV-C), one plain function per step.

    points ─ clean_points ─ voxel_downsample ─ radius_graph ─ spanning_forest ─ close_cycles
           ─ detect_loops ─ remove_barbs ─ topology ─ split_segments ─ assign_points
           ─ fit_lines ─ estimate_radii ─> Skeleton

Data between steps are plain arrays and scipy sparse matrices. All lengths are metres.

The paper describes the MST as a directed graph (loop points have two incoming edges and the
shorter loop half is reversed so a collapsed loop spans junction to junction). Here the
graph stays undirected: a chain of degree-2 nodes between two junctions is a topological
edge whichever way it runs, so a closed loop between junctions A and C becomes two A–C
topological edges, which is exactly what the reversal achieves, without choosing a root.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy.sparse import coo_matrix, csc_matrix, csr_matrix, diags
from scipy.sparse.csgraph import connected_components, dijkstra, minimum_spanning_tree
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from skeleton.model import Skeleton

# A vine is a few metres across; a cloud spanning more than this many "metres" was almost
# certainly written in millimetres (the real release's raw clouds are), and every
# parameter here would then be a thousand times too small.
MILLIMETRE_EXTENT = 50.0
# scipy's sparse graphs treat a stored 0 as "no edge", so zero lengths are nudged up.
_EPS = 1e-9
SHEET_RATIO, SHEET_NEIGHBOURS = 0.5, 7
_CHUNK = 1 << 18  # points per block when summing the normal equations


class ScaleWarning(UserWarning):
    """The cloud's extent suggests millimetres, not metres."""


# ---- input --------------------------------------------------------------------------------
def clean_points(points) -> np.ndarray:
    """Drop non-finite rows (with a warning) and warn when the cloud looks like millimetres."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        from vinedata.errors import VineError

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
                          "skeleton parameters are metres; divide the coordinates by 1000",
                          ScaleWarning, stacklevel=3)
    return p


# ---- §IV-C1 locally connected graph and MST path ------------------------------------------
def voxel_downsample(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel downsampling: the centroid and point count of every occupied voxel."""
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    lo = points.min(axis=0).astype(np.float64)
    dims = np.floor((points.max(axis=0) - lo) / voxel_m).astype(np.int64) + 1
    # One int64 key per voxel, built a column at a time and sorted once: numpy's sort is
    # the O(n log n) part, and memory stays at a few arrays of N int64 even for 10M points.
    key = np.zeros(len(points), np.int64)
    for d in range(3):
        key *= dims[d]
        key += np.floor((points[:, d] - lo[d]) / voxel_m).astype(np.int64)
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    del key
    centroids = np.stack([np.bincount(inverse, weights=points[:, d], minlength=len(counts))
                          for d in range(3)], axis=1) / counts[:, None]
    return centroids, counts


def radius_graph(nodes: np.ndarray, radius_m: float) -> csr_matrix:
    """Connect components: every pair of nodes closer than r_s, found with a KD-tree."""
    n = len(nodes)
    if n < 2:
        return csr_matrix((n, n))
    pairs = cKDTree(nodes).query_pairs(radius_m, output_type="ndarray")
    w = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1) + _EPS
    return coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()


def sheet_nodes(nodes: np.ndarray, graph: csr_matrix, ratio: float = 0.5,
                min_neighbours: int = 7) -> np.ndarray:
    """Nodes whose local-graph neighbourhood spreads in two directions (a surface, not a line)."""
    sym = (graph + graph.T).tocsr()
    sym.data[:] = 1.0
    A = sym + diags(np.ones(len(nodes)))
    n = np.asarray(A.sum(axis=1)).ravel()
    m1 = (A @ nodes) / n[:, None]
    outer = np.einsum("ni,nj->nij", nodes, nodes).reshape(len(nodes), 9)
    cov = ((A @ outer) / n[:, None]).reshape(-1, 3, 3) - np.einsum("ni,nj->nij", m1, m1)
    lam = np.linalg.eigvalsh(cov)  # ascending
    return (n >= min_neighbours) & (lam[:, 1] > ratio * np.maximum(lam[:, 2], 1e-18))


def smooth_nodes(nodes: np.ndarray, counts: np.ndarray, graph: csr_matrix,
                 iterations: int) -> tuple[np.ndarray, csr_matrix]:
    """Smooth graph: fold the visible half-shell of thick wood onto a line.

    Stereo sees the camera-facing half-shell of thick wood (a 2 cm cordon, a 3.5 cm
    trunk): its voxels tile a curved sheet several voxels wide, whose MST runs parallel
    zig-zag paths that are too long to be barbs. Nodes whose neighbourhood is a surface
    (`sheet_nodes`) move a few times to the point-weighted mean of their local-graph
    neighbours, which folds each cross-section onto one line; nodes on lines (canes,
    thinner than a voxel, and canes running side by side) stay where they are.
    Edge lengths are recomputed.
    """
    if iterations <= 0 or graph.nnz == 0:
        return nodes, graph
    sheet = sheet_nodes(nodes, graph, SHEET_RATIO, SHEET_NEIGHBOURS)
    if not sheet.any():
        return nodes, graph
    sym = (graph + graph.T).tocsr()
    sym.data[:] = 1.0
    W = (sym + diags(np.ones(len(nodes)))) @ diags(counts.astype(float))
    W = diags(1.0 / np.asarray(W.sum(axis=1)).ravel()) @ W
    fixed = diags((~sheet).astype(float))
    W = (diags(sheet.astype(float)) @ W + fixed).tocsr()
    x = nodes
    for _ in range(iterations):
        x = W @ x
    c = graph.tocoo()
    w = np.linalg.norm(x[c.row] - x[c.col], axis=1) + _EPS
    return x, coo_matrix((w, (c.row, c.col)), shape=graph.shape).tocsr()


def spanning_forest(graph: csr_matrix) -> tuple[csr_matrix, np.ndarray]:
    """MST per connected cluster (Kruskal, Euclidean weights) and each node's cluster label."""
    _, labels = connected_components(graph, directed=False)
    # scipy's minimum_spanning_tree is Kruskal's algorithm; on a disconnected graph it
    # returns the MST of every connected cluster at once.
    return minimum_spanning_tree(graph).tocsr(), labels


def cluster_keep(nodes: np.ndarray, counts: np.ndarray, labels: np.ndarray,
                 min_points: int, min_extent_m: float) -> np.ndarray:
    """Drop clusters with fewer than `min_points` cloud points or a smaller extent."""
    if len(nodes) == 0:
        return np.zeros(0, bool)
    n = labels.max() + 1
    pts = np.bincount(labels, weights=counts, minlength=n)
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    np.minimum.at(lo, labels, nodes)
    np.maximum.at(hi, labels, nodes)
    extent = np.linalg.norm(hi - lo, axis=1)
    good = (pts >= min_points) & (extent >= min_extent_m)
    return good[labels]


def _sym(edges: np.ndarray, w: np.ndarray, n: int) -> csr_matrix:
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    return coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(n, n)).tocsr()


def _upper_edges(adj: csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    c = adj.tocoo()
    m = c.row < c.col
    return np.stack([c.row[m], c.col[m]], 1).astype(np.int64), c.data[m]


def _tree_distance(tree: csr_matrix, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Path length in a forest between node pairs (a, b) of the same tree (binary lifting)."""
    n = tree.shape[0]
    sym = tree + tree.T
    _, comp = connected_components(sym, directed=False)
    first = np.unique(comp, return_index=True)[1]
    # a super-root tied to one node per tree turns the forest into one rooted tree
    rows = np.r_[sym.tocoo().row, np.full(len(first), n)]
    cols = np.r_[sym.tocoo().col, first]
    vals = np.r_[sym.tocoo().data, np.full(len(first), _EPS)]
    g = coo_matrix((vals, (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    depth, parent = dijkstra(g, directed=True, indices=n, return_predecessors=True)
    hops = dijkstra(g, directed=True, indices=n, unweighted=True).astype(np.int64)
    parent = np.where(parent < 0, n, parent)
    levels = max(1, int(np.ceil(np.log2(max(hops.max(), 1) + 1))) + 1)
    up = [parent]
    for _ in range(1, levels):
        up.append(up[-1][up[-1]])
    x, y = a.copy(), b.copy()
    swap = hops[x] < hops[y]
    x[swap], y[swap] = y[swap], x[swap]
    diff = hops[x] - hops[y]
    for k in range(levels):
        sel = (diff >> k) & 1 == 1
        x[sel] = up[k][x[sel]]
    for k in reversed(range(levels)):
        sel = up[k][x] != up[k][y]
        x[sel], y[sel] = up[k][x[sel]], up[k][y[sel]]
    lca = np.where(x == y, x, parent[x])
    return depth[a] + depth[b] - 2 * depth[lca]


def close_cycles(tree: csr_matrix, graph: csr_matrix, min_loop_m: float) -> np.ndarray:
    """Close MST cycles: join two MST leaves one local-graph step apart but ≥ δ_l apart on the MST."""
    sym = tree + tree.T
    deg = np.diff(sym.indptr)
    leaf = deg == 1
    e, w = _upper_edges(graph)
    cand = leaf[e[:, 0]] & leaf[e[:, 1]]
    e, w = e[cand], w[cand]
    if len(e) == 0:
        return np.zeros((0, 2), np.int64)
    far = _tree_distance(tree, e[:, 0], e[:, 1]) >= min_loop_m
    e, w = e[far], w[far]
    # each leaf is joined once, to its nearest qualifying leaf
    used = np.zeros(len(deg), bool)
    out = []
    for i in np.argsort(w, kind="stable"):
        u, v = e[i]
        if not used[u] and not used[v]:
            used[u] = used[v] = True
            out.append((u, v))
    return np.asarray(out, np.int64).reshape(-1, 2)


# ---- §IV-C2 skeletal centerlines from topology --------------------------------------------
def detect_loops(adj: csr_matrix) -> np.ndarray:
    """Detect loop points: nodes on a cycle or between cycles (the graph's 2-core)."""
    e, _ = _upper_edges(adj)
    n = adj.shape[0]
    deg = np.bincount(e.ravel(), minlength=n)
    alive = deg > 0
    live = np.ones(len(e), bool)
    # peel leaves until none is left; what remains lies on loops and is never a barb
    while True:
        peel = alive & (deg <= 1)
        if not peel.any():
            return alive
        alive &= ~peel
        hit = live & (peel[e[:, 0]] | peel[e[:, 1]])
        live &= ~hit
        deg -= np.bincount(e[hit].ravel(), minlength=n)


@dataclass
class Topology:
    """Topological edges as node paths: `path_nodes[path_start[i]:path_start[i+1]]` is edge i."""

    path_nodes: np.ndarray  # (P,) node ids, junction/leaf ... junction/leaf per edge
    path_start: np.ndarray  # (T+1,) offsets
    lengths: np.ndarray  # (T,) arc length of each topological edge

    @property
    def ends(self) -> np.ndarray:
        return np.stack([self.path_nodes[self.path_start[:-1]],
                         self.path_nodes[self.path_start[1:] - 1]], 1)


def topology(adj: csr_matrix, nodes: np.ndarray) -> Topology:
    """Get topology: collapse mid-nodes so each edge runs junction/leaf to junction/leaf."""
    adj = adj.tocsr()
    n = adj.shape[0]
    deg = np.diff(adj.indptr)
    alive = deg > 0
    topo = alive & (deg != 2)
    # a closed loop with no junction still needs one node to start and end at
    _, comp = connected_components(adj, directed=False)
    has = np.zeros(comp.max() + 1 if n else 0, bool)
    has[comp[topo]] = True
    lonely = alive & ~has[comp]
    if lonely.any():
        first = np.unique(comp[lonely], return_index=True)[1]
        topo[np.flatnonzero(lonely)[first]] = True
    e, w = _upper_edges(adj)
    direct = topo[e[:, 0]] & topo[e[:, 1]]
    mid = alive & ~topo
    mm = mid[e[:, 0]] & mid[e[:, 1]]
    chains_nodes = np.zeros(0, np.int64)
    chains_start = np.zeros(1, np.int64)
    if mid.any():
        # chains of mid-nodes: components of the mid-node subgraph, each hung off two
        # attachment edges to junctions/leaves
        msub = _sym(e[mm], w[mm], n)
        _, clab = connected_components(msub, directed=False)
        att = (mid[e[:, 0]] & topo[e[:, 1]]) | (topo[e[:, 0]] & mid[e[:, 1]])
        ea = e[att]
        m_of = np.where(mid[ea[:, 0]], ea[:, 0], ea[:, 1])
        t_of = np.where(mid[ea[:, 0]], ea[:, 1], ea[:, 0])
        order = np.argsort(clab[m_of], kind="stable")
        m_of, t_of = m_of[order], t_of[order]
        chain = clab[m_of]
        # each chain has exactly two attachments: the first starts it, the second ends it
        first = np.r_[True, chain[1:] != chain[:-1]]
        starts_m, starts_t = m_of[first], t_of[first]
        ends_t = t_of[~first]
        ch_ids = chain[first]
        # arc length from each chain's start, for all chains at once: one Dijkstra from a
        # super-root tied to every chain's first mid-node
        mc = msub.tocoo()
        g = coo_matrix((np.r_[mc.data, np.full(len(starts_m), _EPS)],
                        (np.r_[mc.row, np.full(len(starts_m), n)], np.r_[mc.col, starts_m])),
                       shape=(n + 1, n + 1)).tocsr()
        dist = dijkstra(g, directed=True, indices=n)[:n]
        mids = np.flatnonzero(mid)
        mids = mids[np.lexsort((dist[mids], clab[mids]))]
        # assemble [start topo, mids..., end topo] per chain
        cnt = np.bincount(clab[mids], minlength=clab.max() + 1)[ch_ids]
        off = np.r_[0, np.cumsum(cnt + 2)]
        out = np.empty(off[-1], np.int64)
        out[off[:-1]] = starts_t
        out[off[1:] - 1] = ends_t
        pos = np.ones(off[-1], bool)
        pos[off[:-1]] = False
        pos[off[1:] - 1] = False
        # mids are sorted by chain label, and chains listed in label order (ch_ids rises)
        out[pos] = mids
        chains_nodes, chains_start = out, off
    de = e[direct]
    d_nodes = de.ravel()
    d_start = np.arange(0, 2 * len(de) + 1, 2)
    path_nodes = np.r_[chains_nodes, d_nodes].astype(np.int64)
    path_start = np.r_[chains_start[:-1], chains_start[-1] + d_start].astype(np.int64)
    step = np.linalg.norm(np.diff(nodes[path_nodes], axis=0), axis=1) if len(path_nodes) else np.zeros(0)
    inside = np.ones(max(len(path_nodes) - 1, 0), bool)
    inside[path_start[1:-1] - 1] = False  # the step from one path's end to the next's start
    csum = np.r_[0, np.cumsum(np.where(inside, step, 0.0))]
    lengths = csum[path_start[1:] - 1] - csum[path_start[:-1]]
    return Topology(path_nodes, path_start, lengths)


def remove_barbs(adj: csr_matrix, nodes: np.ndarray, min_barb_m: float,
                 keep: np.ndarray | None = None, max_rounds: int = 20) -> csr_matrix:
    """Remove barbs: leaf branches whose downstream length is below δ_b, never loop nodes."""
    adj = adj.tocsr()
    keep = detect_loops(adj) if keep is None else keep
    for _ in range(max_rounds):
        deg = np.diff(adj.indptr)
        t = topology(adj, nodes)
        if len(t.lengths) == 0:
            break
        ends = t.ends
        leaf0, leaf1 = deg[ends[:, 0]] == 1, deg[ends[:, 1]] == 1
        # a barb hangs off a junction; a leaf-to-leaf chain is a whole cane and stays
        barb = (leaf0 ^ leaf1) & (t.lengths < min_barb_m)
        if not barb.any():
            break
        # every node of a barb's path but its junction end
        pid, first, last = path_positions(t)
        junction_end = np.where(leaf1[pid], first, last)
        drop = np.zeros(len(nodes), bool)
        drop[t.path_nodes[barb[pid] & ~junction_end]] = True
        drop &= ~keep
        if not drop.any():
            break
        keepm = diags((~drop).astype(float))
        adj = (keepm @ adj @ keepm).tocsr()
        adj.eliminate_zeros()
    return adj


def split_segments(topo: Topology, nodes: np.ndarray, segment_m: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split each topological edge into segments of about the target length.

    Returns endpoints (E, 3), segments (S, 2) into endpoints, and each segment's
    topological edge. Junction/leaf nodes become endpoints shared by all their edges.
    """
    T = len(topo.lengths)
    if T == 0:
        return np.zeros((0, 3)), np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    ends = topo.ends
    n_seg = np.maximum(1, np.rint(topo.lengths / segment_m).astype(np.int64))
    # a self-loop needs 3 segments to stay a loop; parallel edges between the same two
    # junctions (a collapsed loop) need 2 each so they do not become the same segment
    key = np.sort(ends, axis=1)
    _, kinv, kcnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    n_seg = np.where(kcnt[kinv.ravel()] > 1, np.maximum(n_seg, 2), n_seg)
    n_seg = np.where(ends[:, 0] == ends[:, 1], np.maximum(n_seg, 3), n_seg)
    tnodes, tid = np.unique(ends.ravel(), return_inverse=True)
    tid = tid.reshape(-1, 2)
    # arc-length interpolation along all paths at once: each path gets its own stretch
    # of a global arc-length axis, with a gap so that paths do not blend
    pn = topo.path_nodes
    step = np.linalg.norm(np.diff(nodes[pn], axis=0), axis=1)
    brk = topo.path_start[1:-1] - 1
    step[brk] = 1.0 + segment_m  # gap between consecutive paths
    s = np.r_[0, np.cumsum(step)]
    s0 = s[topo.path_start[:-1]]
    n_inner = n_seg - 1
    which = np.repeat(np.arange(T), n_inner)
    k = np.arange(n_inner.sum()) - np.repeat(np.cumsum(n_inner) - n_inner, n_inner) + 1
    q = s0[which] + topo.lengths[which] * k / n_seg[which]
    inner = np.stack([np.interp(q, s, nodes[pn, d]) for d in range(3)], 1)
    endpoints = np.r_[nodes[tnodes], inner]
    inner_id = len(tnodes) + np.arange(len(inner))
    # per path: [start, inner..., end]
    seq_len = n_seg + 1
    off = np.r_[0, np.cumsum(seq_len)]
    seq = np.empty(off[-1], np.int64)
    seq[off[:-1]] = tid[:, 0]
    seq[off[1:] - 1] = tid[:, 1]
    mask = np.ones(off[-1], bool)
    mask[off[:-1]] = False
    mask[off[1:] - 1] = False
    seq[mask] = inner_id
    a = np.ones(off[-1], bool)
    a[off[1:] - 1] = False
    segments = np.stack([seq[a], seq[np.r_[False, a[:-1]]]], 1)
    return endpoints, segments, np.repeat(np.arange(T), n_seg)


def redundant_edges(topo: Topology, adj: csr_matrix, endpoints: np.ndarray,
                    segments: np.ndarray, seg_topo: np.ndarray, radius: np.ndarray,
                    tol_m: float, step_m: float = 0.005) -> np.ndarray:
    """Topological edges that run inside another branch's fitted tube (half-shell artefacts).

    On thick wood the MST of the visible half-shell runs several paths side by side; after
    the joint fit the main one sits on the axis with the wood's radius, and the others lie
    inside its tube; barb tips closed into loops there run alongside too. An edge is
    redundant when nearly all of it lies within (radius + tol) of a *longer* edge's
    segments: the longest of a mutually redundant group always survives. Leaf edges go
    freely; of the others, only those whose removal keeps every cluster connected (a
    union–find pass re-admits the longest edges that reconnect what the cut would split).
    """
    T = len(topo.lengths)
    if T < 2 or len(segments) == 0:
        return np.zeros(T, bool)
    deg = np.diff(adj.indptr)
    ends = topo.ends
    leafy = (deg[ends[:, 0]] == 1) | (deg[ends[:, 1]] == 1)
    cand = np.ones(T, bool)
    samples, sid = sample_segments(endpoints, segments, step_m)
    own = seg_topo[sid]
    # rank by length: an edge can only be explained away by a longer one
    rank = np.empty(T, np.int64)
    rank[np.lexsort((np.arange(T), topo.lengths))] = np.arange(T)
    q = np.flatnonzero(cand[own])
    k = min(16, len(samples))
    d, j = cKDTree(samples).query(samples[q], k=k, workers=-1)
    d, j = d.reshape(len(q), k), j.reshape(len(q), k)
    other = own[j]
    ok = (other != own[q][:, None]) & (rank[other] > rank[own[q]][:, None]) & \
        (d <= radius[sid[j]] + tol_m)
    inside = np.zeros(len(samples), bool)
    inside[q] = ok.any(axis=1)
    frac = np.bincount(own[q], weights=inside[q], minlength=T) / np.maximum(
        np.bincount(own[q], minlength=T), 1)
    red = frac >= 0.9
    inner = red & ~leafy
    if inner.any():
        # keep connectivity: join everything that stays, then re-admit redundant inner
        # edges, longest first, wherever one joins two otherwise separate parts
        parent = np.arange(adj.shape[0])

        def find(x):
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        stay = ~red
        _, lab = connected_components(_sym(ends[stay], np.ones(stay.sum()), adj.shape[0]),
                                      directed=False)
        rep = np.zeros(lab.max() + 1, np.int64)
        rep[lab[::-1]] = np.arange(len(lab))[::-1]  # the first node of each part
        parent[:] = rep[lab]
        for i in np.flatnonzero(inner)[np.argsort(-topo.lengths[inner])]:
            a, b = find(ends[i, 0]), find(ends[i, 1])
            if a != b:
                parent[a] = b
                red[i] = False
    return red


def path_positions(topo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per entry of `topo.path_nodes`: its topological edge, and whether it is that path's
    first or last node (a path runs from one junction or leaf to the next)."""
    plen = np.diff(topo.path_start)
    pid = np.repeat(np.arange(len(plen)), plen)
    first = np.zeros(len(pid), bool)
    first[topo.path_start[:-1]] = True
    last = np.zeros(len(pid), bool)
    last[topo.path_start[1:] - 1] = True
    return pid, first, last


def drop_edges(adj: csr_matrix, topo: Topology, which: np.ndarray) -> csr_matrix:
    """The graph without the given topological edges (their interior nodes and links)."""
    if not which.any():
        return adj
    pid, first, last = path_positions(topo)
    n = adj.shape[0]
    drop = np.zeros(n, bool)
    drop[topo.path_nodes[which[pid] & ~first & ~last]] = True
    e, w = _upper_edges(adj)
    keep = ~drop[e[:, 0]] & ~drop[e[:, 1]]
    # an edge of two nodes has no interior: drop the link itself
    direct = which & (np.diff(topo.path_start) == 2)
    if direct.any():
        de = np.sort(topo.ends[direct], axis=1)
        dkey = set(map(tuple, de.tolist()))
        keep &= np.array([tuple(x) not in dkey for x in np.sort(e, axis=1).tolist()], bool) \
            if len(e) else keep
    return _sym(e[keep], w[keep], n)


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Distance from points to segments a–b, the projection parameter and the closest point."""
    u = b - a
    uu = np.maximum(np.einsum("ij,ij->i", u, u), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", p - a, u) / uu, 0.0, 1.0)
    c = a + t[:, None] * u
    d = np.linalg.norm(p - c, axis=1)
    return d, t, c


def sample_segments(endpoints: np.ndarray, segments: np.ndarray,
                    step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every `step_m` along each segment, both ends included, and their segment ids."""
    a, b = endpoints[segments[:, 0]], endpoints[segments[:, 1]]
    L = np.linalg.norm(b - a, axis=1)
    ns = np.maximum(2, np.ceil(L / step_m).astype(np.int64) + 1)
    sid = np.repeat(np.arange(len(segments)), ns)
    t = (np.arange(ns.sum()) - np.repeat(np.cumsum(ns) - ns, ns)) / (ns[sid] - 1)
    return a[sid] + t[:, None] * (b - a)[sid], sid


def assign_points(points: np.ndarray, endpoints: np.ndarray, segments: np.ndarray,
                  max_dist_m: float, step_m: float = 0.004) -> np.ndarray:
    """Associate each point with its nearest segment (−1 beyond `max_dist_m`)."""
    if len(segments) == 0 or len(points) == 0:
        return np.full(len(points), -1, np.int64)
    samples, sid = sample_segments(endpoints, segments, step_m)
    # the nearest dense sample is within step/2 of the nearest segment point: close enough
    # to pick the segment, and the fit below uses the exact point-to-segment distance
    d, j = cKDTree(samples).query(points, distance_upper_bound=max_dist_m, workers=-1)
    out = np.full(len(points), -1, np.int64)
    ok = np.isfinite(d)
    out[ok] = sid[j[ok]]
    return out


def fit_lines(points: np.ndarray, seg: np.ndarray, endpoints: np.ndarray, segments: np.ndarray,
              joint: bool = True, huber_m: float = 0.002, iterations: int = 8,
              anchor: float = 1e-4, radius_range_m: tuple[float, float] = (0.001, 0.06),
              tol: float = 1e-3, max_per_segment: int | None = 48) -> tuple[np.ndarray, np.ndarray]:
    """Get lines along topology: fit all segment endpoints jointly, shared endpoints shared.

    Minimises Σ ρ(d_k − r_s)² over points k of segment s (joint axis+radius, `joint=True`)
    or Σ ρ(d_k)² (pure point-to-line), ρ Huber, by Levenberg–Marquardt on the sparse
    normal equations. A weak anchor to the starting endpoints (weight `anchor` per point)
    pins what the points leave free (an endpoint's slide along its line).
    Returns endpoints and per-segment radii (the radii are NaN when `joint=False`).
    """
    E, S = len(endpoints), len(segments)
    m = seg >= 0
    if max_per_segment:
        # a random `max_per_segment` points per segment fix a 6 cm line and its radius to
        # a fraction of a millimetre; more only cost time, so the fit's cost follows the
        # skeleton's length, not the cloud's density
        idx = np.flatnonzero(m)
        key = np.random.default_rng(0).random(len(idx))
        order = np.lexsort((key, seg[idx]))
        ss = seg[idx][order]
        start = np.r_[0, np.flatnonzero(np.diff(ss)) + 1]
        rank = np.arange(len(ss)) - np.repeat(start, np.diff(np.r_[start, len(ss)]))
        m = np.zeros(len(seg), bool)
        m[idx[order][rank < max_per_segment]] = True
    p, s = points[m], seg[m]
    ia, ib = segments[s, 0], segments[s, 1]
    n_seg = np.bincount(s, minlength=S).astype(float)
    n_end = np.bincount(segments.ravel(), weights=np.repeat(n_seg, 2), minlength=E)
    wa = np.sqrt(anchor * np.maximum(n_end, 1.0))
    nr = S if joint else 0
    X0 = endpoints.copy()
    X = X0.copy()
    d0 = segment_distance(p, X[ia], X[ib])[0]
    r0 = np.bincount(s, weights=d0, minlength=S) / np.maximum(n_seg, 1)
    lo, hi = radius_range_m
    r = np.clip(np.where(n_seg > 0, r0, lo), lo, hi)
    # a faint radius prior keeps segments with almost no points from running off
    wr = np.sqrt(1e-3 * np.maximum(n_seg, 1.0))
    r_init = r.copy()

    def cost_terms(X, r):
        d, t, c = segment_distance(p, X[ia], X[ib])
        res = d - r[s] if joint else d
        a = np.abs(res)
        rho = np.where(a <= huber_m, 0.5 * res**2, huber_m * (a - 0.5 * huber_m))
        cost = rho.sum() + 0.5 * ((wa[:, None] * (X - X0)) ** 2).sum()
        if joint:
            cost += 0.5 * ((wr * (r - r_init)) ** 2).sum()
        return cost, res, d, t, c

    n_unk = 3 * E + nr
    # Gauss–Newton normal equations assembled per segment: every point of segment s has
    # the same 6 (7 with the radius) unknowns, so JᵀJ is a sum of small dense 7×7 blocks,
    # summed per segment by one sparse product (several times faster than np.add.reduceat
    # and than forming J and JᵀJ as sparse matrices)
    segs, grp = np.unique(s, return_inverse=True)
    group = csc_matrix((np.ones(len(s)), (grp.ravel(), np.arange(len(s)))), shape=(len(segs), len(s)))
    var = np.concatenate([3 * segments[segs, 0][:, None] + np.arange(3),
                          3 * segments[segs, 1][:, None] + np.arange(3)]
                         + ([3 * E + segs[:, None]] if joint else []), axis=1)
    nv = var.shape[1]
    rows_blk = np.repeat(var, nv, axis=1).ravel()
    cols_blk = np.tile(var, (1, nv)).ravel()
    cost, res, d, t, c = cost_terms(X, r)
    mu = 1e-3
    for _ in range(iterations):
        w = np.where(np.abs(res) <= huber_m, 1.0, np.sqrt(huber_m / np.maximum(np.abs(res), 1e-12)))
        g = (c - p) / np.maximum(d, 1e-12)[:, None]
        q = np.concatenate([(w * (1 - t))[:, None] * g, (w * t)[:, None] * g]
                           + ([-w[:, None]] if joint else []), axis=1)
        # in chunks: the (points, 49) products of a 10M-point row would take a gigabyte
        blk = sum(group[:, i:i + _CHUNK] @ np.einsum("ni,nj->nij", q[i:i + _CHUNK], q[i:i + _CHUNK]
                                                      ).reshape(-1, nv * nv)
                  for i in range(0, len(q), _CHUNK))
        gblk = group @ (q * (w * res)[:, None])
        H = coo_matrix((blk.ravel(), (rows_blk, cols_blk)), shape=(n_unk, n_unk)).tocsr()
        grad = np.bincount(var.ravel(), weights=gblk.ravel(), minlength=n_unk)
        hd = np.r_[np.repeat(wa**2, 3), wr**2 if joint else np.zeros(0)]
        grad = grad + np.r_[(wa[:, None] ** 2 * (X - X0)).ravel(),
                            wr**2 * (r - r_init) if joint else np.zeros(0)]
        H = H + diags(hd)
        converged = False
        while True:
            A = H + diags(mu * H.diagonal() + 1e-12)
            step = spsolve(A.tocsc(), -grad)
            Xn = X + step[: 3 * E].reshape(E, 3)
            rn = np.clip(r + step[3 * E:], lo, hi) if joint else r
            new = cost_terms(Xn, rn)
            if new[0] <= cost:
                X, r = Xn, rn
                converged = cost - new[0] < tol * cost
                cost, res, d, t, c = new
                mu = max(mu / 3, 1e-7)
                break
            mu *= 10
            if mu > 1e4:
                break
        if mu > 1e4 or converged:
            break
    return X, (r if joint else np.full(S, np.nan))


def estimate_radii(dist: np.ndarray, seg: np.ndarray, segments: np.ndarray, n_endpoints: int,
                   prior_m: float = 0.005, prior_factor: float = 1.0, smooth_factor: float = 0.1,
                   radius_range_m: tuple[float, float] = (0.001, 0.06),
                   weights: np.ndarray | None = None) -> np.ndarray:
    """Radius estimation: joint linear least squares of prior, smoothing and point fitting.

    Minimises Σ_k w_k (r_{s_k} − δ_k)² + γ_p Σ_i (r_i − r_prior)² + γ_s Σ_{i~j} (r_i − r_j)²,
    with γ_p = prior_factor·k, γ_s = smooth_factor·k, k = points per radius, i~j for
    segments sharing an endpoint. The system is block-diagonal over clusters, so one
    sparse solve is the per-cluster solves at once. Radii are clamped to `radius_range_m`.
    """
    S = len(segments)
    if S == 0:
        return np.zeros(0)
    m = seg >= 0
    w = np.ones(m.sum()) if weights is None else weights[m]
    s = seg[m]
    n = np.bincount(s, weights=w, minlength=S)
    k = max(n.sum() / S, 1.0)
    gp, gs = prior_factor * k, smooth_factor * k
    # segments sharing an endpoint: pairs within each endpoint's incidence list
    inc_end = segments.ravel()
    inc_seg = np.repeat(np.arange(S), 2)
    M = coo_matrix((np.ones(2 * S), (inc_end, inc_seg)), shape=(n_endpoints, S)).tocsr()
    adj = (M.T @ M).tocoo()
    off = adj.row != adj.col
    Adj = coo_matrix((np.ones(off.sum()), (adj.row[off], adj.col[off])), shape=(S, S)).tocsr()
    L = diags(np.asarray(Adj.sum(axis=1)).ravel()) - Adj
    A = diags(n + gp) + gs * L
    b = np.bincount(s, weights=w * dist[m], minlength=S) + gp * prior_m
    r = spsolve(A.tocsc(), b)
    return np.clip(np.atleast_1d(r), *radius_range_m)


def _compact(endpoints: np.ndarray, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inv = np.unique(segments.ravel(), return_inverse=True)
    return endpoints[used], inv.reshape(-1, 2)


# ---- the method ---------------------------------------------------------------------------
@dataclass
class GraphSkeletonizer:
    """The paper's graph-and-refine skeletonizer (§IV-C). Lengths in metres.

    voxel_m: voxel downsampling size. neighbour_radius_m: r_s of the locally connected
    graph (the paper's starting point is 25 mm; 35 mm joins the gaps stereo leaves in
    occluded canes, halving clusters on fused synthetic stereo clouds at equal F1).
    barb_length_m: δ_b, shorter leaf branches are removed. loop_length_m: δ_l, the MST
    distance two leaves need before a cycle between them is closed. segment_m: target
    segment length along a topological edge. min_cluster_points / min_cluster_m: smaller
    clusters (cloud points, extent; skeleton length at the end) are dropped.
    close_cycles: close the loops the MST broke (False: the graph-nocycles variant).
    smooth_iterations: optional sheet smoothing (`smooth_nodes`; off: it costs cane recall).
    prune_redundant: drop topological edges that run inside a thicker branch's fitted tube.
    fit: "joint" (axis and radius, (d − r)²) or "line" (point-to-line only; on half-shell
    stereo points it pulls a 2 cm cordon's axis ~1 cm toward the camera: F1 0.70 vs 0.98).
    radius_prior_m, prior_factor, smooth_factor: radius regression (γ_p = prior_factor·k,
    γ_s = smooth_factor·k). The paper's γ_p = k halves the gap between a cordon's radius
    and the 5 mm prior (median radius error 0.8 mm on synthetic vines); 0.05·k keeps the
    prior for segments with few points and gives 0.4 mm. radius_min_m / radius_max_m:
    physical radius range. assign_m: points farther than this from every segment are not
    fitted. fit_points_per_segment: the line and radius fits use a random subset of the
    cloud of this many points per segment on average (a 6 cm line and its radius are fixed
    to a fraction of a millimetre by a few dozen points; the fit's cost then follows the
    skeleton's length, not the cloud's density). fit_iterations: Levenberg–Marquardt steps.
    huber_m: robust-loss scale of the fit. seed: the fit subset's random draw.
    """

    voxel_m: float = 0.015
    neighbour_radius_m: float = 0.035
    barb_length_m: float = 0.03
    loop_length_m: float = 0.22
    segment_m: float = 0.06
    min_cluster_points: int = 8
    min_cluster_m: float = 0.04
    close_cycles: bool = True
    smooth_iterations: int = 0
    prune_redundant: bool = True
    fit: str = "joint"
    radius_prior_m: float = 0.005
    prior_factor: float = 0.05
    smooth_factor: float = 0.1
    radius_min_m: float = 0.001
    radius_max_m: float = 0.06
    assign_m: float = 0.03
    fit_points_per_segment: int = 48
    fit_iterations: int = 5
    huber_m: float = 0.002
    seed: int = 0

    def __post_init__(self):
        from vinedata.errors import VineError

        if self.fit not in ("joint", "line"):
            raise VineError(f"fit must be 'joint' or 'line', got {self.fit!r}")
        for name in ("voxel_m", "neighbour_radius_m", "segment_m", "assign_m"):
            if not float(getattr(self, name)) > 0:
                raise VineError(f"{name} must be positive, got {getattr(self, name)}")

    def run(self, points, timings: dict | None = None) -> Skeleton:
        """Skeleton of a cloud of cane/cordon points (N, 3) in metres."""
        return skeletonize(points, self, timings)


class _Laps:
    """Seconds per pipeline step (wall and CPU), for benchmarks; a no-op without a dict."""

    def __init__(self, out: dict | None):
        import time

        self.out, self.time = out, time
        self.t, self.c = time.perf_counter(), time.process_time()

    def __call__(self, name: str) -> None:
        if self.out is None:
            return
        t, c = self.time.perf_counter(), self.time.process_time()
        wall, cpu = self.out.setdefault(name, [0.0, 0.0])
        self.out[name] = [wall + t - self.t, cpu + c - self.c]
        self.t, self.c = t, c


def skeletonize(points, p: GraphSkeletonizer, timings: dict | None = None) -> Skeleton:
    """The §IV-C pipeline, step by step (`timings`, if given, gets seconds per step)."""
    params = {"method": "graph", **asdict(p)}
    lap = _Laps(timings)
    pts = clean_points(points)
    nodes, counts = voxel_downsample(pts, p.voxel_m)
    lap("voxel_downsample")
    # §IV-C1: locally connected graph, MST per cluster, closing the cycles it broke
    graph = radius_graph(nodes, p.neighbour_radius_m)
    lap("radius_graph")
    nodes, graph = smooth_nodes(nodes, counts, graph, p.smooth_iterations)
    tree, labels = spanning_forest(graph)
    lap("spanning_forest")
    keep = cluster_keep(nodes, counts, labels, p.min_cluster_points, p.min_cluster_m)
    closing = close_cycles(tree, graph, p.loop_length_m) if p.close_cycles \
        else np.zeros((0, 2), np.int64)
    e, w = _upper_edges(tree + tree.T)
    cw = np.linalg.norm(nodes[closing[:, 0]] - nodes[closing[:, 1]], axis=1) + _EPS
    e, w = np.r_[e, closing], np.r_[w, cw]
    ok = keep[e[:, 0]] & keep[e[:, 1]]
    adj = _sym(e[ok], w[ok], len(nodes))
    lap("close_cycles")
    # §IV-C2: loops, barbs, topology
    adj = remove_barbs(adj, nodes, p.barb_length_m, keep=detect_loops(adj))
    lap("remove_barbs")
    rng_m = (p.radius_min_m, p.radius_max_m)
    joint = p.fit == "joint"
    fit_pts = pts

    def lines(adj):
        """Topology, segments, assigned points and one joint fit."""
        nonlocal fit_pts
        topo = topology(adj, nodes)
        endpoints, segments, seg_topo = split_segments(topo, nodes, p.segment_m)
        lap("topology")
        n_fit = p.fit_points_per_segment * max(len(segments), 1)
        if len(fit_pts) > n_fit:
            fit_pts = fit_pts[np.random.default_rng(p.seed).choice(len(fit_pts), n_fit, replace=False)]
        if len(segments) == 0:
            return topo, endpoints, segments, seg_topo, np.zeros(len(fit_pts), np.int64) - 1, np.zeros(0)
        seg = assign_points(fit_pts, endpoints, segments, p.assign_m)
        lap("assign_points")
        endpoints, r = fit_lines(fit_pts, seg, endpoints, segments, joint=joint,
                                 huber_m=p.huber_m, iterations=p.fit_iterations, radius_range_m=rng_m,
                                 max_per_segment=p.fit_points_per_segment)
        lap("fit_lines")
        return topo, endpoints, segments, seg_topo, seg, r

    topo, endpoints, segments, seg_topo, seg, r = lines(adj)
    if len(segments) == 0:
        _warn_empty(len(pts), len(nodes))
        return Skeleton.empty(params)
    if p.prune_redundant:
        if not joint:  # the tube test needs radii: take the mean point distance
            m = seg >= 0
            dd = segment_distance(fit_pts[m], endpoints[segments[seg[m], 0]],
                                  endpoints[segments[seg[m], 1]])[0]
            r = np.bincount(seg[m], weights=dd, minlength=len(segments)) / np.maximum(
                np.bincount(seg[m], minlength=len(segments)), 1)
        extra = redundant_edges(topo, adj, endpoints, segments, seg_topo, r, p.voxel_m / 2)
        lap("prune_redundant")
        if extra.any():
            adj = remove_barbs(drop_edges(adj, topo, extra), nodes, p.barb_length_m)
            lap("remove_barbs")
            topo, endpoints, segments, seg_topo, seg, r = lines(adj)
    # the fit moved lines onto their axes; points are re-associated with the moved lines
    # (crossing canes trade points) and the fit refined
    seg = assign_points(fit_pts, endpoints, segments, p.assign_m)
    lap("assign_points")
    endpoints, _ = fit_lines(fit_pts, seg, endpoints, segments, joint=joint, huber_m=p.huber_m,
                             iterations=max(2, p.fit_iterations // 2), radius_range_m=rng_m,
                             max_per_segment=p.fit_points_per_segment)
    lap("fit_lines")
    m = seg >= 0
    dist = np.zeros(len(fit_pts))
    dist[m] = segment_distance(fit_pts[m], endpoints[segments[seg[m], 0]],
                               endpoints[segments[seg[m], 1]])[0]
    radius = estimate_radii(dist, seg, segments, len(endpoints), p.radius_prior_m,
                            p.prior_factor, p.smooth_factor, rng_m)
    lap("estimate_radii")
    endpoints, segments = _compact(endpoints, segments)
    sk = _drop_short_clusters(Skeleton.from_graph(endpoints, segments, radius, params),
                              p.min_cluster_m)
    if len(sk.edges) == 0:
        _warn_empty(len(pts), len(nodes))
    return sk


def _warn_empty(n_points: int, n_voxels: int) -> None:
    warnings.warn(f"no skeleton: no cluster of {n_points} points ({n_voxels} voxels) is big "
                  "enough to keep", RuntimeWarning, stacklevel=4)


def _drop_short_clusters(sk: Skeleton, min_m: float) -> Skeleton:
    """Clusters whose skeleton is shorter than `min_m` carry no cane worth planning on."""
    if len(sk.edges) == 0:
        return sk
    L = np.bincount(sk.cluster, weights=sk.segment_lengths())
    good = L[sk.cluster] >= min_m
    if good.all():
        return sk
    nodes, edges = _compact(sk.nodes, sk.edges[good]) if good.any() else (np.zeros((0, 3)), np.zeros((0, 2), np.int64))
    return Skeleton.from_graph(nodes, edges, sk.radius[good], sk.params)
